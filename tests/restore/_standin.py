"""Stand-in for ``uwlab.model.build_operator`` used by the restoration tests and bench.

Not part of the package. Same interface as the real operator: shape, forward, adjoint,
diagonal, offset, valid (and noise_variance when simulated through a sensor).

    Gamma x = d * x + sum_k a_k * G_k(d * x)

d: smooth illumination gain (diagonal), G_k: symmetric Gaussian blurs with zero padding
(so G_k^T = G_k exactly), a_k: space-variant mixing weights (wide blur on the right of
the image, narrow on the left). Adjoint: d * y + d * sum_k G_k(a_k * y).
"""

from __future__ import annotations

import cv2
import numpy as np


def _blur(x, sigma):
    out = cv2.GaussianBlur(
        np.ascontiguousarray(x, dtype=np.float32), (0, 0), sigma, borderType=cv2.BORDER_CONSTANT
    )
    return out.reshape(x.shape)


class StandInOperator:
    def __init__(
        self,
        h,
        w,
        c=3,
        *,
        blur_fraction=(0.5, 0.4, 0.3),
        sigmas=(1.5, 5.0),
        gain=(0.010, 0.014, 0.016),
        backscatter=(0.004, 0.008, 0.010),
        invalid_corner=True,
        uniform_light=False,
    ):
        self.shape = (h, w, c)
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        un = 2 * u / max(w - 1, 1) - 1
        vn = 2 * v / max(h - 1, 1) - 1
        light = np.exp(-((un - 0.2) ** 2 + vn**2) / 0.9)
        if uniform_light:
            light = np.ones_like(un)
        valid = np.ones((h, w), dtype=bool)
        if invalid_corner:
            valid[: h // 6, : w // 6] = False
        self.valid = valid
        g = np.asarray(gain)[:c]
        self.diagonal = (light[..., None] * g * valid[..., None]).astype(np.float32)
        bs = 0.6 + 0.4 * (1 - vn[..., None] ** 2) * np.exp(-0.5 * un[..., None] ** 2)
        self.offset = (bs * np.asarray(backscatter)[:c]).astype(np.float32)
        t = ((un + 1) / 2)[..., None]
        f = np.asarray(blur_fraction)[:c]
        self.sigmas = tuple(sigmas)
        self.mix = [
            (f * (1 - t) * valid[..., None]).astype(np.float32),
            (f * t * valid[..., None]).astype(np.float32),
        ]

    def forward(self, x):
        x = np.asarray(x, dtype=np.float32)
        dx = self.diagonal * x
        out = dx.copy()
        for a, s in zip(self.mix, self.sigmas, strict=True):
            out += a * _blur(dx, s)
        return out

    def adjoint(self, y):
        y = np.asarray(y, dtype=np.float32)
        acc = y.copy()
        for a, s in zip(self.mix, self.sigmas, strict=True):
            acc += _blur(a * y, s)
        return self.diagonal * acc

    def apply(self, x):
        return self.forward(x) + self.offset


def test_albedo(h, w, c=3, *, rng=0):
    """Piecewise-constant albedo with disks, bars and a gradient, in [0.05, 0.95]."""
    rng = np.random.default_rng(rng)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    base = 0.25 + 0.2 * u / w
    img = np.repeat(base[..., None], c, axis=2)
    for _ in range(12):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        r = rng.uniform(0.04, 0.15) * min(h, w)
        col = rng.uniform(0.05, 0.95, size=c)
        img[(u - cx) ** 2 + (v - cy) ** 2 < r * r] = col
    for k in range(4):
        x0 = int(w * (0.1 + 0.2 * k))
        img[int(0.7 * h) : int(0.9 * h), x0 : x0 + max(2, w // 60)] = 0.9
    return np.clip(img, 0.05, 0.95).astype(np.float32)


SENSOR = dict(black=256.0, white=16383.0, gain_e=0.5, read=2.0, t=0.01, k=(5.0e7, 5.0e7, 5.0e7))


def simulate(op, albedo, *, rng=0, sensor=SENSOR):
    """Noisy radiance through a sensor model, its variance and a saturation mask."""
    rng = np.random.default_rng(rng)
    L = op.apply(albedo).astype(np.float64)
    k = np.asarray(sensor["k"])[: L.shape[2]]
    e = rng.poisson(np.maximum(k * L * sensor["t"], 0))
    dn = sensor["black"] + sensor["gain_e"] * e + rng.normal(0, sensor["read"], L.shape)
    dn = np.clip(np.round(dn), 0, sensor["white"])
    sat = dn >= sensor["white"]
    Lhat = (dn - sensor["black"]) / (sensor["gain_e"] * k * sensor["t"])
    var = (
        np.maximum(Lhat, 0) / (k * sensor["t"])
        + (sensor["read"] ** 2 + 1 / 12) / (sensor["gain_e"] * k * sensor["t"]) ** 2
    )
    return Lhat.astype(np.float32), var.astype(np.float32), sat


BASE_GAIN = np.array([0.010, 0.014, 0.016])


def factory(scene):
    """Operator factory with the signature of ``uwlab.model.build_operator`` (ignores
    geometry; the gain falls with the water's extinction so posterior draws matter)."""
    h, w = scene.rig.camera.shape
    c = scene.water.extinction
    gain = (
        BASE_GAIN[: c.size]
        * np.exp(-2.0 * c)
        / np.exp(-2.0 * np.array([0.6, 0.35, 0.36]))[: c.size]
    )
    return StandInOperator(h, w, c.size, gain=tuple(gain), invalid_corner=False)
