"""Likelihood of the water fit: the sensor noise model and the robust Student-t.

Per observation (a block mean of ``n_eff`` raw pixels) the expected DN above black is the
surrogate radiance times ``k``, gain, exposure and the light scale. The variance is the
sensor noise of the mean (shot ``gain * mu``, read and quantisation noise, divided by
``n_eff``) plus a relative model-error term ``(model_error * mu)^2``; the residual enters
a Student-t of ``nu`` degrees of freedom whose squared scale is that variance times
``(nu + 1) / (nu + 3)``: the scale at which the t carries the Fisher information of a
normal of that variance, so that Gaussian residuals give intervals of the right width
(at scale = sigma the t would widen them by ``sqrt((nu + 3) / (nu + 1))``, 15 % at nu = 5)
while outlying blocks still weigh little. The prior is uniform inside the bounds of the
sampling coordinates (:class:`~uwlab.calibrate.fit_parameters.ParameterSpace`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.fit_frames import FrameData, ObservationSet
from uwlab.calibrate.fit_kernels import student_t_sum
from uwlab.calibrate.fit_parameters import ParameterSpace, phase_to_x
from uwlab.calibrate.surrogate_table import Surrogate

#: Student-t degrees of freedom of the robust likelihood
STUDENT_NU = 5.0
#: default relative model error added (in quadrature) to the sensor noise
MODEL_ERROR = 0.01
#: variance of the quantisation error of one DN
QUANT_VAR = 1.0 / 12.0


@dataclass
class Likelihood:
    """log posterior over sampling coordinates (vectorised over walkers)."""

    space: ParameterSpace
    surrogate: Surrogate
    obs: ObservationSet
    frames: Sequence[FrameData]
    nu: float = STUDENT_NU
    model_error: float = MODEL_ERROR
    #: (M,) observations that enter the likelihood (None: all); the others are held back
    #: for the report's posterior-predictive check
    use: NDArray[np.bool_] | None = None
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
        #: squared t scale per unit noise variance (Fisher information of the normal)
        self.scale2 = (nu + 1) / (nu + 3)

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
        w = np.stack([p[f"w_{x}"] for x in ch], axis=1)
        inside = self.surrogate.inside(c, x, c * w)
        if not np.any(inside):
            return out
        mu = self.expected_dn(th[inside])  # (W, M, C)
        use = np.ones(mu.shape[1], np.bool_) if self.use is None else self.use
        # the Student-t sum in one compiled pass per walker (fit_kernels)
        vals = student_t_sum(
            np.ascontiguousarray(mu, np.float64),
            np.ascontiguousarray(self.obs.observed, np.float64),
            np.ascontiguousarray(self.gain, np.float64),
            np.ascontiguousarray(self.n_eff, np.float64),
            np.ascontiguousarray(self.const_var, np.float64),
            np.ascontiguousarray(use, np.bool_),
            float(self.model_error),
            float(self.scale2),
            float(self.nu),
            float(self.t_norm),
        )
        idx = np.flatnonzero(ok)[inside]
        out[idx] = vals
        return out

    def __call__(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.log_prob(theta)


#: smallest relative model error the estimate returns (the surrogate's own accuracy)
MODEL_ERROR_FLOOR = 0.002
#: largest relative model error the estimate considers
MODEL_ERROR_CEIL = 0.5


def estimate_model_error(lik: Likelihood, theta: NDArray[np.float64]) -> float:
    """Relative model error estimated from the residuals at ``theta`` (the MAP point).

    The maximum-likelihood value of ``eps`` in the fit's own likelihood (the Student-t of
    the sensor variance plus ``(eps mu)^2``) with every other parameter held at
    ``theta``: a 1-D search on a grid in log eps (:data:`MODEL_ERROR_FLOOR` ..
    :data:`MODEL_ERROR_CEIL`, 2 % steps), over the observations in ``lik.use``. Unlike a
    median of the squared residuals less the noise, it is not biased low where the sensor
    noise and the model error are of the same size.
    """
    mu = lik.expected_dn(np.atleast_2d(theta))[0]  # (M, C)
    var0 = lik.gain[:, None] * np.maximum(mu, 0.0) / lik.n_eff[:, None] + lik.const_var[:, None]
    r2 = (lik.obs.observed - mu) ** 2
    if lik.use is not None:
        mu, var0, r2 = mu[lik.use], var0[lik.use], r2[lik.use]
    nu = lik.nu
    grid = np.exp(np.arange(np.log(MODEL_ERROR_FLOOR), np.log(MODEL_ERROR_CEIL), 0.02))
    best, best_ll = float(grid[0]), -np.inf
    for eps in grid:
        var = (var0 + (eps * mu) ** 2) * lik.scale2
        ll = float(np.sum(-0.5 * np.log(var) - 0.5 * (nu + 1) * np.log1p(r2 / (var * nu))))
        if ll > best_ll:
            best, best_ll = float(eps), ll
    return best
