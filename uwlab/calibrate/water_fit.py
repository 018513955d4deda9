"""Bayesian fit of the water (a, b per channel, phase parameter), k and the light scale.

Pipeline (docs/explanation/water-fit.md):

1. :func:`prepare_frames`: board pose on each full-resolution frame (ChArUco, or a given
   pose), then binning to the fit resolution (intrinsics scaled) and registration there
   (:func:`uwlab.calibrate.registration.register_frame`): board pixels away from albedo
   edges and open-water pixels; saturated bins masked.
2. :func:`uwlab.calibrate.surrogate.build_observations`: block means of those pixels.
3. A first estimate of c per channel from the white-minus-black contrast (direct
   attenuation), which sets the window of the surrogate table
   (:func:`uwlab.calibrate.surrogate.build_surrogate`, the model of :mod:`uwlab.model`).
4. The posterior: bounded priors (:data:`PRIOR_BOUNDS`), a Student-t likelihood whose
   scale is the sensor noise (shot + read + quantisation, in DN) plus a small relative
   model-error term; maximum a posteriori start, then ``emcee.EnsembleSampler`` with a
   seeded generator and convergence diagnostics.

Parameters (names used in files and ``--fix``): ``c_<ch>`` extinction [1/m], ``w_<ch>``
single-scattering albedo, ``g`` (HG) or ``B`` (Fournier-Forand backscatter fraction),
``k_<ch>`` [electrons per (W m^-2 sr^-1 s)], ``light_scale``. ``a = c (1 - w)``,
``b = c w`` are derived.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.charuco import detect
from uwlab.calibrate.registration import (
    BoardNotFoundError,
    Pose,
    SkippedFrame,
    estimate_pose,
    register_frame,
)
from uwlab.calibrate.surrogate import (
    PHASE_RANGES,
    FrameData,
    ObservationSet,
    Surrogate,
    build_observations,
    build_surrogate,
    light_groups,
    phase_of,
    phase_to_x,
    x_to_phase,
)
from uwlab.errors import CalibrationError, InputError
from uwlab.optics.water import Water
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera
from uwlab.scene.lights import Light
from uwlab.sensor.params import SensorParams

#: prior bounds (uniform in the sampling coordinate: log c, w, atanh g | log B, log k,
#: log light_scale). c: the Jerlov effective RGB range (0.03 .. 4.7 1/m, types I .. 9C),
#: widened; w: Jerlov types span 0.007 .. 0.87.
PRIOR_BOUNDS: dict[str, tuple[float, float]] = {
    "c": (0.02, 6.0),
    "w": (0.002, 0.99),
    "g": PHASE_RANGES["hg"],
    "B": PHASE_RANGES["ff"],
    "k_factor": (0.01, 100.0),  # k / k_rig
    "light_scale": (0.1, 10.0),
}
#: Student-t degrees of freedom of the robust likelihood
STUDENT_NU = 5.0
#: default relative model error added (in quadrature) to the sensor noise
MODEL_ERROR = 0.01
#: the chain should be at least this many autocorrelation times long
MIN_TAU_MULTIPLE = 50.0
QUANT_VAR = 1.0 / 12.0


class ShortChainWarning(UserWarning):
    """The chain is shorter than ``MIN_TAU_MULTIPLE`` integrated autocorrelation times."""


# ----------------------------------------------------------------------------- frames
def bin_camera(camera: Camera, factor: int) -> Camera:
    """The camera of ``factor`` x ``factor`` binned images (pixel centres at the bin centres)."""
    if factor == 1:
        return camera
    w, h = camera.width // factor, camera.height // factor
    return Camera(
        w,
        h,
        camera.fx / factor,
        camera.fy / factor,
        (camera.cx + 0.5) / factor - 0.5,
        (camera.cy + 0.5) / factor - 0.5,
        tuple(camera.dist),
    )


def bin_image(image: NDArray[Any], factor: int) -> NDArray[np.float64]:
    """Mean over ``factor`` x ``factor`` blocks (the image cropped to a multiple)."""
    img = np.asarray(image, np.float64)
    if img.ndim == 2:
        img = img[..., None]
    if factor == 1:
        return img
    h, w = img.shape[0] // factor, img.shape[1] // factor
    img = img[: h * factor, : w * factor]
    return img.reshape(h, factor, w, factor, img.shape[2]).mean(axis=(1, 3))


def bin_mask_any(mask: NDArray[np.bool_], factor: int) -> NDArray[np.bool_]:
    if factor == 1:
        return mask
    h, w = mask.shape[0] // factor, mask.shape[1] // factor
    m = mask[: h * factor, : w * factor]
    return np.asarray(m.reshape(h, factor, w, factor).any(axis=(1, 3)), np.bool_)


@dataclass
class FrameInput:
    """A frame as captured: image in DN (black level included) and its settings."""

    name: str
    image: NDArray[Any]  # (H, W, C)
    exposure_s: float
    gain_e: float
    lights: list[Light]  # intensities as applied (rig intensity x relative output)
    pose: Pose | None = None  # known pose (skips detection)


def auto_bin(camera: Camera, target_width: int = 160) -> int:
    return max(1, int(round(camera.width / target_width)))


def prepare_frames(
    inputs: Sequence[FrameInput],
    board: Board,
    camera: Camera,
    sensor: SensorParams,
    *,
    bin_factor: int | None = None,
    margin_px: float = 1.5,
) -> tuple[list[FrameData], list[SkippedFrame], Camera]:
    """Pose, bin and register every frame; frames without the board are listed and skipped.

    Returns
    -------
    frames : list of FrameData
        At the fit resolution.
    skipped : list of SkippedFrame
    fit_camera : Camera
    """
    s = auto_bin(camera) if bin_factor is None else int(bin_factor)
    if s < 1:
        raise InputError(f"`bin_factor` must be >= 1, got {bin_factor}")
    cam_fit = bin_camera(camera, s)
    frames: list[FrameData] = []
    skipped: list[SkippedFrame] = []
    flat = None
    if sensor.flat is not None:
        fl = np.asarray(sensor.flat, np.float64)
        flat = bin_image(fl if fl.ndim == 3 else fl[..., None], s)
    for fin in inputs:
        img = np.asarray(fin.image)
        if img.ndim == 2:
            img = img[..., None]
        if img.shape[:2] != camera.shape:
            raise InputError(
                f"{fin.name}: image is {img.shape[:2]} (H, W), the rig camera {camera.shape}"
            )
        if img.shape[2] == 1 and sensor.bayer:
            raise InputError(
                f"{fin.name}: Bayer mosaic frames are not supported by the water fit; "
                "give demosaiced (H, W, 3) frames"
            )
        pose = fin.pose
        if pose is None:
            try:
                det = detect(img, board, name=fin.name)
                pose = estimate_pose(det, board, camera)
            except BoardNotFoundError as exc:
                skipped.append(SkippedFrame(fin.name, str(exc)))
                continue
        sat = np.any(img.astype(np.float64) >= sensor.white_level - 0.5, axis=-1)
        small = bin_image(img, s)
        sat_b = bin_mask_any(sat, s)
        reg = register_frame(
            small, board, cam_fit, fin.lights, pose=pose, margin_px=margin_px, name=fin.name
        )
        frames.append(
            FrameData(
                name=fin.name,
                registration=reg,
                image=small,
                saturated=sat_b,
                lights=list(fin.lights),
                exposure_s=float(fin.exposure_s),
                gain_e=float(fin.gain_e),
                black_level=float(sensor.black_level),
                white_level=float(sensor.white_level),
                read_noise_dn=float(sensor.read_noise_dn),
                npix=s * s,
                flat=flat,
            )
        )
    return frames, skipped, cam_fit


# ----------------------------------------------------------------------- parameters
@dataclass
class ParameterSpace:
    """Names, fixed values and the sampling transform of the fit parameters."""

    channels: tuple[str, ...]
    phase: str
    k_ref: NDArray[np.float64]  # (C,) reference k (rig) for the k prior
    fixed: dict[str, float] = field(default_factory=dict)

    @property
    def phase_name(self) -> str:
        return "g" if self.phase == "hg" else "B"

    @property
    def all_names(self) -> list[str]:
        ch = self.channels
        return (
            [f"c_{c}" for c in ch]
            + [f"w_{c}" for c in ch]
            + [self.phase_name]
            + [f"k_{c}" for c in ch]
            + ["light_scale"]
        )

    @property
    def free(self) -> list[str]:
        return [n for n in self.all_names if n not in self.fixed]

    def bounds(self, name: str) -> tuple[float, float]:
        """Bounds of the sampling coordinate of parameter ``name``."""
        kind = name.split("_")[0] if name != "light_scale" else "light_scale"
        if kind == "c":
            lo, hi = PRIOR_BOUNDS["c"]
            return math.log(lo), math.log(hi)
        if kind == "w":
            return PRIOR_BOUNDS["w"]
        if kind in ("g", "B"):
            lo, hi = PRIOR_BOUNDS[kind]
            return float(phase_to_x(self.phase, lo)), float(phase_to_x(self.phase, hi))
        if kind == "k":
            ref = float(self.k_ref[self.channels.index(name[2:])])
            lo, hi = PRIOR_BOUNDS["k_factor"]
            return math.log(ref * lo), math.log(ref * hi)
        lo, hi = PRIOR_BOUNDS["light_scale"]
        return math.log(lo), math.log(hi)

    def to_coord(self, name: str, value: float) -> float:
        kind = name.split("_")[0] if name != "light_scale" else "light_scale"
        if kind in ("c", "k", "light_scale"):
            return math.log(value)
        if kind in ("g", "B"):
            return float(phase_to_x(self.phase, value))
        return float(value)

    def from_coord(self, name: str, x: NDArray[np.float64]) -> NDArray[np.float64]:
        kind = name.split("_")[0] if name != "light_scale" else "light_scale"
        if kind in ("c", "k", "light_scale"):
            return np.exp(x)
        if kind in ("g", "B"):
            return x_to_phase(self.phase, x)
        return np.asarray(x, np.float64)

    def unpack(self, theta: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        """Physical values (W,) of every parameter for sampling coordinates (W, n_free)."""
        theta = np.atleast_2d(theta)
        out: dict[str, NDArray[np.float64]] = {}
        free = self.free
        for name in self.all_names:
            if name in self.fixed:
                out[name] = np.full(theta.shape[0], self.fixed[name])
            else:
                out[name] = self.from_coord(name, theta[:, free.index(name)])
        return out


def parse_fix(
    items: Sequence[str], channels: Sequence[str], phase: str, k_rig: NDArray[np.float64] | None
) -> dict[str, float]:
    """``--fix`` values: ``name=value`` with name a parameter (``c_R``, ``g``, ...) or a
    per-channel family (``c``, ``w``, ``k``) given one value or one per channel
    (comma-separated); ``k=rig`` takes the rig's k."""
    out: dict[str, float] = {}
    pname = "g" if phase == "hg" else "B"
    for item in items:
        if "=" not in item:
            raise InputError(f"--fix {item!r}: expected name=value")
        name, _, val = item.partition("=")
        name = name.strip()
        val = val.strip()
        if name in ("c", "w", "k"):
            if name == "k" and val == "rig":
                if k_rig is None:
                    raise InputError("--fix k=rig: the rig has no [sensor] k")
                vals = [float(v) for v in k_rig]
            else:
                try:
                    vals = [float(v) for v in val.split(",")]
                except ValueError:
                    raise InputError(f"--fix {item!r}: not a number") from None
            if len(vals) == 1:
                vals = vals * len(channels)
            if len(vals) != len(channels):
                raise InputError(f"--fix {item!r}: give 1 or {len(channels)} values")
            for ch, v in zip(channels, vals, strict=True):
                out[f"{name}_{ch}"] = v
            continue
        valid = {f"{f}_{c}" for f in ("c", "w", "k") for c in channels} | {pname, "light_scale"}
        if name not in valid:
            raise InputError(
                f"--fix {item!r}: unknown parameter (one of {', '.join(sorted(valid))}, c, w, k)"
            )
        try:
            out[name] = float(val)
        except ValueError:
            raise InputError(f"--fix {item!r}: not a number") from None
    for name, v in out.items():
        if not math.isfinite(v):
            raise InputError(f"--fix {name}={v}: must be finite")
        if name.startswith(("c_", "k_")) or name == "light_scale":
            if v <= 0:
                raise InputError(f"--fix {name}={v}: must be > 0")
        if name.startswith("w_") and not 0 <= v < 1:
            raise InputError(f"--fix {name}={v}: must be in [0, 1)")
        if name in ("g", "B"):
            lo, hi = PHASE_RANGES[phase]
            if not lo <= v <= hi:
                raise InputError(f"--fix {name}={v}: the fit supports [{lo}, {hi}]")
    return out


# ------------------------------------------------------------------------ posterior
@dataclass
class Likelihood:
    """log posterior over sampling coordinates (vectorised over walkers)."""

    space: ParameterSpace
    surrogate: Surrogate
    obs: ObservationSet
    frames: Sequence[FrameData]
    nu: float = STUDENT_NU
    model_error: float = MODEL_ERROR
    n_calls: int = 0

    def __post_init__(self) -> None:
        f = self.obs.frame
        self.gain = np.array([fr.gain_e for fr in self.frames])[f]  # (M,)
        self.expo = np.array([fr.exposure_s for fr in self.frames])[f]
        read = np.array([fr.read_noise_dn for fr in self.frames])[f]
        self.const_var = (read**2 + QUANT_VAR) / self.obs.n_eff  # (M,)
        self.n_eff = self.obs.n_eff
        self.lo = np.array([self.space.bounds(n)[0] for n in self.space.free])
        self.hi = np.array([self.space.bounds(n)[1] for n in self.space.free])
        nu = self.nu
        from scipy.special import gammaln

        self.t_norm = float(gammaln((nu + 1) / 2) - gammaln(nu / 2) - 0.5 * math.log(nu * math.pi))

    def physical(self, theta: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        return self.space.unpack(theta)

    def expected_dn(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """Expected mean DN above black (W, M, C)."""
        p = self.physical(theta)
        ch = self.space.channels
        c = np.stack([p[f"c_{x}"] for x in ch], axis=1)
        w = np.stack([p[f"w_{x}"] for x in ch], axis=1)
        k = np.stack([p[f"k_{x}"] for x in ch], axis=1)
        x = phase_to_x(self.space.phase, p[self.space.phase_name])
        rad = self.surrogate.radiance(c, c * w, x)  # (W, M, C)
        scale = (
            (self.gain * self.expo)[None, :, None] * k[:, None, :] * p["light_scale"][:, None, None]
        )
        return rad * scale

    def log_prob(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        theta = np.atleast_2d(np.asarray(theta, np.float64))
        self.n_calls += theta.shape[0]
        out = np.full(theta.shape[0], -np.inf)
        ok = np.all((theta >= self.lo) & (theta <= self.hi), axis=1) & np.all(
            np.isfinite(theta), axis=1
        )
        if not np.any(ok):
            return out
        th = theta[ok]
        p = self.physical(th)
        ch = self.space.channels
        c = np.stack([p[f"c_{x}"] for x in ch], axis=1)
        x = phase_to_x(self.space.phase, p[self.space.phase_name])
        inside = self.surrogate.inside(c, x)
        if not np.any(inside):
            return out
        mu = self.expected_dn(th[inside])  # (W, M, C)
        g = self.gain[None, :, None]
        var = (g * np.maximum(mu, 0.0)) / self.n_eff[None, :, None] + self.const_var[None, :, None]
        var = var + (self.model_error * mu) ** 2
        r2 = (self.obs.observed[None] - mu) ** 2 / var
        nu = self.nu
        ll = self.t_norm - 0.5 * np.log(var) - 0.5 * (nu + 1) * np.log1p(r2 / nu)
        vals = ll.sum(axis=(1, 2))
        idx = np.flatnonzero(ok)[inside]
        out[idx] = vals
        return out

    def __call__(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.log_prob(theta)


# -------------------------------------------------------------------- first estimate
def contrast_estimate(
    frames: Sequence[FrameData],
    obs: ObservationSet,
    board: Board,
    camera: Camera,
    sensor_k: NDArray[np.float64] | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """First estimate of c and k per channel from the white-minus-black contrast.

    In one image block the backscatter is common to the white and black pixels, so the
    difference of their means is (A_w - A_b) k gain t (direct + the small albedo-
    proportional scatter). Fitting k exp(...) with the direct component alone over all
    blocks and frames (a 1-D search in c, k by least squares in log) gives c to within
    the scatter's share -- enough to place the surrogate's window.
    """
    from uwlab.calibrate.surrogate import (
        _basis_plane,
        _block_mean,
        _frame_geometry,
        _grid_water,
        _unit_lights,
    )
    from uwlab.model import components as comp
    from uwlab.optics.phase import HenyeyGreenstein

    nc = obs.observed.shape[1]
    c_nodes = np.geomspace(PRIOR_BOUNDS["c"][0], PRIOR_BOUNDS["c"][1], 90)
    pairs_obs: list[NDArray[np.float64]] = []  # (P, C) contrast
    pairs_pred: list[NDArray[np.float64]] = []  # (P, n) direct per unit albedo
    pairs_dalb: list[NDArray[np.float64]] = []  # (P, C)
    pairs_scale: list[NDArray[np.float64]] = []  # (P,) gain * t
    for fi, f in enumerate(frames):
        sel = np.flatnonzero((obs.frame == fi) & (obs.kind == 1))
        if sel.size < 2:
            continue
        members = [obs.members[i] for i in sel]
        plane = _basis_plane(board, f.registration)
        dsum = np.zeros((sel.size, c_nodes.size, nc))
        for members_l, q in light_groups(f.lights):
            lt = _unit_lights(members_l, c_nodes.size)
            geom = _frame_geometry(camera, plane, lt)
            dg = comp.direct_gain(geom, _grid_water(c_nodes, HenyeyGreenstein(0.0)))
            dsum += _block_mean(dg, members)[:, :, None] * q[None, None, :]
        h, w = f.registration.image_shape
        bw = obs.block
        key = np.array(
            [
                (int(obs.centroid_uv[i, 1]) // bw) * (w // bw + 1)
                + int(obs.centroid_uv[i, 0]) // bw
                for i in sel
            ]
        )
        alb = obs.albedo[sel]
        bright = alb.mean(axis=1)
        for kv in np.unique(key):
            j = np.flatnonzero(key == kv)
            if j.size < 2:
                continue
            hi_i, lo_i = j[np.argmax(bright[j])], j[np.argmin(bright[j])]
            if bright[hi_i] - bright[lo_i] < 0.1:
                continue
            pairs_obs.append(obs.observed[sel[hi_i]] - obs.observed[sel[lo_i]])
            pairs_pred.append(0.5 * (dsum[hi_i] + dsum[lo_i]))
            pairs_dalb.append(alb[hi_i] - alb[lo_i])
            pairs_scale.append(np.array(f.gain_e * f.exposure_s))
    if len(pairs_obs) < 4:
        raise CalibrationError(
            f"too few white/black block pairs ({len(pairs_obs)}) for a first estimate of c; "
            "the board is too small in the images"
        )
    o = np.array(pairs_obs)
    d = np.array(pairs_pred)
    a = np.array(pairs_dalb)
    sc = np.array(pairs_scale)
    c_est = np.empty(nc)
    k_est = np.empty(nc)
    for ch in range(nc):
        good = o[:, ch] > 0
        y = np.log(o[good, ch] / (a[good, ch] * sc[good]))
        best = (np.inf, 0.0, 0.0)
        for jn, cv in enumerate(c_nodes):
            z = np.log(np.maximum(d[good, jn, ch], 1e-300))
            logk = float(np.median(y - z))
            res = float(np.median(np.abs(y - z - logk)))
            if res < best[0]:
                best = (res, cv, logk)
        c_est[ch] = best[1]
        k_est[ch] = math.exp(best[2])
    return c_est, k_est


# ----------------------------------------------------------------------------- result
@dataclass
class WaterFit:
    """Result of :func:`fit_water`."""

    space: ParameterSpace
    chain: NDArray[np.float64]  # (steps, walkers, n_free) sampling coordinates
    log_prob: NDArray[np.float64]  # (steps, walkers)
    burn_in: int
    acceptance: NDArray[np.float64]  # (walkers,)
    tau: NDArray[np.float64]  # (n_free,)
    map_theta: NDArray[np.float64]  # (n_free,)
    seed: int | None
    seconds: dict[str, float]
    surrogate: Surrogate
    likelihood: Likelihood
    warnings: list[str] = field(default_factory=list)
    walker_spread: NDArray[np.float64] | None = None  # (n_free,) std over walkers, last step
    windows: list[Any] = field(default_factory=list)  # surrogate windows tried, MAP c, position

    @property
    def samples(self) -> NDArray[np.float64]:
        """Post-burn-in samples (n, n_free) in sampling coordinates."""
        return self.chain[self.burn_in :].reshape(-1, self.chain.shape[-1])

    def physical_samples(self) -> dict[str, NDArray[np.float64]]:
        """Post-burn-in samples of every parameter, plus derived a_<ch>, b_<ch>."""
        p = self.space.unpack(self.samples)
        for ch in self.space.channels:
            p[f"a_{ch}"] = p[f"c_{ch}"] * (1 - p[f"w_{ch}"])
            p[f"b_{ch}"] = p[f"c_{ch}"] * p[f"w_{ch}"]
        return p

    def summary(self) -> dict[str, dict[str, float]]:
        """median, p16, p84, p2.5, p97.5 per parameter (physical units)."""
        out: dict[str, dict[str, float]] = {}
        for name, v in self.physical_samples().items():
            q = np.percentile(v, [2.5, 16, 50, 84, 97.5])
            out[name] = {
                "median": float(q[2]),
                "p16": float(q[1]),
                "p84": float(q[3]),
                "p2_5": float(q[0]),
                "p97_5": float(q[4]),
            }
        return out

    def water(self) -> Water:
        """The posterior-median water."""
        s = self.summary()
        ch = self.space.channels
        a = np.array([s[f"a_{x}"]["median"] for x in ch])
        b = np.array([s[f"b_{x}"]["median"] for x in ch])
        return Water(a, b, phase_of(self.space.phase, s[self.space.phase_name]["median"]), ch)

    @property
    def n_steps(self) -> int:
        return int(self.chain.shape[0])


def _optimize(
    lik: Likelihood,
    x0: NDArray[np.float64],
    *,
    h: float = 1e-5,
    lo: NDArray[np.float64] | None = None,
    hi: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Maximum a posteriori by L-BFGS-B; the finite-difference gradient is one vectorised
    call of the likelihood (all coordinates perturbed at once)."""
    from scipy.optimize import minimize

    n = x0.size
    eye = np.eye(n) * h

    def fg(x: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        pts = np.vstack([x[None], x[None] + eye])
        v = lik.log_prob(pts)
        if not np.isfinite(v[0]):
            return 1e300, np.zeros(n)
        fwd = np.where(np.isfinite(v[1:]), v[1:], v[0])
        return float(-v[0]), -(fwd - v[0]) / h

    lo = lik.lo if lo is None else np.maximum(lo, lik.lo)
    hi = lik.hi if hi is None else np.minimum(hi, lik.hi)
    bounds = list(zip(lo + 1e-9, hi - 1e-9, strict=True))
    x = np.clip(x0, lo + 1e-9, hi - 1e-9)
    for _ in range(3):
        r = minimize(
            fg,
            x,
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxiter": 500, "ftol": 1e-12, "gtol": 1e-6},
        )
        if np.allclose(r.x, x, atol=1e-7):
            break
        x = np.asarray(r.x)
    return x


def fit_water(
    frames: Sequence[FrameData],
    board: Board,
    camera: Camera,
    *,
    channels: Sequence[str] | None = None,
    phase: str = "hg",
    fixed: Mapping[str, float] | None = None,
    k_ref: NDArray[np.float64] | None = None,
    walkers: int = 32,
    steps: int = 3000,
    burn_in: int | None = None,
    seed: int | None = 0,
    block: int | None = None,
    model_error: float = MODEL_ERROR,
    min_frames: int = 2,
    c_window_factor: float = 1.3,
    progress: Callable[[int, int], None] | None = None,
    n_x: int = 8,
    n_c_scatter: int = 7,
    free_light_scale: bool = False,
) -> WaterFit:
    """Fit the water to registered frames by MCMC (emcee).

    Parameters
    ----------
    frames : sequence of FrameData
        From :func:`prepare_frames` (fit resolution).
    board : Board
    camera : Camera
        The fit-resolution camera.
    channels : sequence of str, optional
        Channel names (default R, G, B or c0..).
    phase : {"hg", "ff"}
        Henyey-Greenstein (parameter g) or Fournier-Forand (backscatter fraction B).
    fixed : mapping, optional
        Parameter values to hold fixed (see :func:`parse_fix`).
    free_light_scale : bool
        Fit the light-intensity scale (default: fixed, 1 unless ``fixed`` says otherwise).
        k and the light scale are degenerate: this needs every ``k_<ch>`` fixed.
    k_ref : (C,) array, optional
        Reference k (the rig's) centring the k prior (+/- a factor 100); default from the
        contrast estimate.
    walkers, steps, burn_in, seed
        emcee settings; ``burn_in`` default: ``steps // 4``.
    block : int, optional
        Side of the pixel blocks averaged into one observation (default: width / 27).
    model_error : float
        Relative model error added in quadrature to the sensor noise.

    Returns
    -------
    WaterFit
    """
    import emcee

    t0 = time.perf_counter()
    secs: dict[str, float] = {}
    if len(frames) < min_frames:
        raise CalibrationError(
            f"{len(frames)} usable frames, the water fit needs at least {min_frames}"
        )
    if phase not in PHASE_RANGES:
        raise InputError(f"`phase` must be 'hg' or 'ff', got {phase!r}")
    if walkers < 2:
        raise InputError(f"`walkers` must be >= 2, got {walkers}")
    if steps < 10:
        raise InputError(f"`steps` must be >= 10, got {steps}")
    nch = frames[0].image.shape[-1]
    chans = (
        tuple(channels)
        if channels is not None
        else (("R", "G", "B") if nch == 3 else tuple(f"c{i}" for i in range(nch)))
    )
    if len(chans) != nch:
        raise InputError(f"{len(chans)} channel names for {nch}-channel images")
    if board.n_channels != nch:
        raise InputError(f"board albedo has {board.n_channels} channels, the images {nch}")
    blk = block if block is not None else max(2, int(round(camera.width / 27)))
    obs = build_observations(frames, block=blk)
    secs["observations"] = time.perf_counter() - t0
    fixed_d = dict(fixed or {})
    k_fixed = all(f"k_{c}" in fixed_d for c in chans)
    if free_light_scale:
        if not k_fixed:
            raise CalibrationError(
                "k and light_scale are degenerate: fix k (all channels) to free light_scale"
            )
        fixed_d.pop("light_scale", None)
    else:
        fixed_d.setdefault("light_scale", 1.0)
    # first estimate of c and k
    t1 = time.perf_counter()
    first_window = (3.5, 1.25)
    first_extra = 2
    warn_early: list[str] = []
    try:
        c_est, k_est = contrast_estimate(frames, obs, board, camera, k_ref)
    except CalibrationError as exc:
        # no usable white/black pairs: start from the middle of the prior with a wide
        # first table (coarser, more nodes) and k from the rig
        if k_ref is None:
            raise
        warn_early.append(f"first estimate from the prior ({exc})")
        c_est = np.full(nch, 0.3)
        k_est = np.asarray(k_ref, np.float64).copy()
        first_window = (8.0, 8.0)
        first_extra = 8
    secs["first_estimate"] = time.perf_counter() - t1
    for i, ch in enumerate(chans):
        if f"c_{ch}" in fixed_d:
            c_est[i] = fixed_d[f"c_{ch}"]
    kref = np.asarray(k_ref, np.float64) if k_ref is not None else k_est
    space = ParameterSpace(chans, phase, kref, fixed_d)
    lo, hi = PRIOR_BOUNDS["c"]
    warn_list: list[str] = list(warn_early)
    plo, phi = PHASE_RANGES[phase]
    x_window = (float(phase_to_x(phase, plo)), float(phase_to_x(phase, phi)))
    if space.phase_name in fixed_d:
        xv = float(phase_to_x(phase, fixed_d[space.phase_name]))
        x_window = (max(x_window[0], xv - 0.2), min(x_window[1], xv + 0.2))
        if x_window[1] - x_window[0] < 0.4:
            x_window = (xv - 0.2, xv + 0.2)
    x_prior = x_window
    x_half = 0.25  # half-width of the refined phase window (atanh g | log B)
    centre = c_est.copy()
    x0 = None
    window_log: list[Any] = []
    for attempt in range(3):
        # the contrast estimate is low (it ignores the albedo-proportional scatter, up to
        # a factor ~2.5 in clear-ish forward-scattering water): the first window reaches
        # further up
        up, down = first_window if attempt == 0 else (c_window_factor, c_window_factor)
        windows = [(max(lo * 0.9, cc / down), min(hi * 1.1, cc * up)) for cc in centre]
        t1 = time.perf_counter()
        sur = build_surrogate(
            frames,
            obs,
            board,
            camera,
            phase=phase,
            c_windows=windows,
            x_window=x_window if attempt > 0 else x_prior,
            n_x=n_x if attempt > 0 else 5,
            n_c_scatter=n_c_scatter + (first_extra if attempt == 0 else 0),
        )
        secs[f"surrogate_{attempt}"] = time.perf_counter() - t1
        lik = Likelihood(space, sur, obs, frames, model_error=model_error)
        # start: centre c, w = 0.5, phase mid-range, k from the estimate
        if x0 is None:
            start = {f"c_{c}": float(centre[i]) for i, c in enumerate(chans)}
            start |= {f"w_{c}": 0.5 for c in chans}
            start[space.phase_name] = 0.85 if phase == "hg" else 0.02
            start |= {f"k_{c}": float(k_est[i]) for i, c in enumerate(chans)}
            start["light_scale"] = 1.0
            x0 = np.array([space.to_coord(n, start[n]) for n in space.free])
        else:
            for i, c in enumerate(chans):
                nm = f"c_{c}"
                if nm in space.free:
                    x0[space.free.index(nm)] = math.log(centre[i])
        t1 = time.perf_counter()
        # a few starts in w and phase; keep the best
        cands = [x0]
        for wv, pv in ((0.2, 0.7), (0.8, 0.93), (0.5, 0.6)):
            xc = x0.copy()
            for c in chans:
                if f"w_{c}" in space.free:
                    xc[space.free.index(f"w_{c}")] = wv
            if space.phase_name in space.free:
                xc[space.free.index(space.phase_name)] = float(
                    phase_to_x(
                        phase, pv if phase == "hg" else {0.7: 0.01, 0.93: 0.004, 0.6: 0.04}[pv]
                    )
                )
            cands.append(xc)
        vals = lik.log_prob(np.array(cands))
        order = np.argsort(-vals)
        best_x, best_v = cands[int(order[0])], -np.inf
        blo = np.array([lik.lo[i] for i in range(len(space.free))])
        bhi = np.array([lik.hi[i] for i in range(len(space.free))])
        for i, nm in enumerate(space.free):
            if nm.startswith("c_"):
                gsc = sur.c_scatter[chans.index(nm[2:])]
                blo[i], bhi[i] = gsc.lo + 1e-6, gsc.hi - 1e-6
            if nm == space.phase_name:
                blo[i], bhi[i] = sur.x.lo + 1e-6, sur.x.hi - 1e-6
        for j in order[:2]:
            xm = _optimize(lik, cands[int(j)], lo=blo, hi=bhi)
            v = float(lik.log_prob(xm[None])[0])
            if v > best_v:
                best_x, best_v = xm, v
        secs[f"map_{attempt}"] = time.perf_counter() - t1
        x0 = best_x
        p = space.unpack(x0[None])
        c_map = np.array([p[f"c_{c}"][0] for c in chans])
        lw = np.array([np.log(w[0]) for w in windows])
        hw = np.array([np.log(w[1]) for w in windows])
        pos = (np.log(c_map) - lw) / (hw - lw)
        xm_ = float(phase_to_x(phase, p[space.phase_name][0]))
        xpos = (xm_ - sur.x.lo) / (sur.x.hi - sur.x.lo)
        window_log.append((windows, c_map.tolist(), pos.tolist(), float(xpos)))
        # the first table is coarse (it only locates the MAP); later ones must hold the
        # MAP well inside
        if attempt > 0 and np.all((pos > 0.05) & (pos < 0.95)) and 0.05 < xpos < 0.95:
            break
        centre = c_map
        if space.phase_name not in fixed_d:
            x_window = (max(x_prior[0], xm_ - x_half), min(x_prior[1], xm_ + x_half))
    else:
        warn_list.append(
            "the MAP extinction is near the edge of the surrogate window after 3 builds"
        )
    # emcee
    assert x0 is not None
    ndim = len(space.free)
    rng = np.random.default_rng(seed)
    scale = np.full(ndim, 1e-3)
    p0 = x0[None, :] + scale[None, :] * rng.standard_normal((walkers, ndim))
    lp0 = lik.log_prob(p0)
    for _ in range(100):
        bad = ~np.isfinite(lp0)
        if not np.any(bad):
            break
        p0[bad] = x0 + scale * rng.standard_normal((int(bad.sum()), ndim))
        lp0[bad] = lik.log_prob(p0[bad])
    sampler = emcee.EnsembleSampler(
        walkers,
        ndim,
        lik.log_prob,
        vectorize=True,
        moves=[(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)],
    )
    rstate = np.random.RandomState(None if seed is None else int(seed) % (2**32)).get_state()
    sampler.random_state = rstate
    state = emcee.State(p0, log_prob=lp0, random_state=rstate)
    t1 = time.perf_counter()
    for i, _ in enumerate(sampler.sample(state, iterations=steps, skip_initial_state_check=True)):
        if progress is not None and (i % 50 == 0 or i == steps - 1):
            progress(i + 1, steps)
    secs["mcmc"] = time.perf_counter() - t1
    chain = sampler.get_chain()
    lp = sampler.get_log_prob()
    burn = steps // 4 if burn_in is None else int(burn_in)
    if not 0 <= burn < steps:
        raise InputError(f"`burn_in` must be in [0, steps), got {burn}")
    tau = np.asarray(emcee.autocorr.integrated_time(chain[burn:], quiet=True), np.float64)
    n_eff_steps = steps - burn
    if np.any(~np.isfinite(tau)) or n_eff_steps < MIN_TAU_MULTIPLE * float(np.nanmax(tau)):
        msg = (
            f"chain of {n_eff_steps} steps after burn-in is shorter than {MIN_TAU_MULTIPLE:g} "
            f"autocorrelation times (max tau {float(np.nanmax(tau)):.1f}); run more --steps"
        )
        warnings.warn(msg, ShortChainWarning, stacklevel=2)
        warn_list.append(msg)
    # posterior touching the surrogate window?
    fit = WaterFit(
        space=space,
        chain=chain,
        log_prob=lp,
        burn_in=burn,
        acceptance=np.asarray(sampler.acceptance_fraction, np.float64),
        tau=tau,
        map_theta=x0,
        seed=seed,
        seconds=secs,
        surrogate=sur,
        likelihood=lik,
        warnings=warn_list,
        walker_spread=chain[-1].std(axis=0),
        windows=window_log,
    )
    ps = fit.physical_samples()
    for ch in chans:
        cs = ps[f"c_{ch}"]
        g = sur.c_scatter[chans.index(ch)]
        if (
            np.mean(np.log(cs) < g.lo + 0.5 * g.dx) > 0.01
            or np.mean(np.log(cs) > g.hi - 0.5 * g.dx) > 0.01
        ):
            fit.warnings.append(f"c_{ch}: posterior reaches the edge of the tabulated window")
    if space.phase_name in space.free:
        xs = phase_to_x(phase, ps[space.phase_name])
        edge = (xs < sur.x.lo + 0.5 * sur.x.dx) | (xs > sur.x.hi - 0.5 * sur.x.dx)
        if np.mean(edge) > 0.01:
            fit.warnings.append(
                f"{space.phase_name}: posterior reaches the edge of the tabulated window"
            )
    secs["total"] = time.perf_counter() - t0
    return fit
