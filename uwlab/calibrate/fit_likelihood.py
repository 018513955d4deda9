"""Likelihood of the water fit: the sensor noise model and the robust Student-t.

Per observation (a block mean of ``n_eff`` raw pixels) the expected DN above black is the
surrogate radiance times ``k``, gain, exposure and the light scale. The variance is the
sensor noise of the mean (shot ``gain * mu``, read and quantisation noise, divided by
``n_eff``) plus two relative error terms: a per-pixel one, independent from pixel to pixel
(pixel response non-uniformity, texture and renderer noise below the block scale), that
averages over the block like the sensor noise, ``(pixel_error * mu)^2 / n_eff``, and a
model error coherent over the block (the model's and the surrogate's own error, smooth
over the image), that does not, ``(model_error * mu)^2``. Both are estimated from the
residuals (:func:`estimate_noise_terms`): the blocks' sizes (2 .. 64 pixels, board and
open water) tell them apart. One coherent term alone would be too large for the big
open-water blocks and too small for the small board blocks at the albedo edges, and the
intervals 5-10 % too narrow (docs/explanation/water-fit.md, SBC). The residual enters
a Student-t of ``nu`` degrees of freedom (outlying blocks weigh little) whose squared
scale is that variance times :func:`t_scales`' ``info``: the scale at which the t's
curvature equals the variance of its score for Gaussian residuals (the block means of
many pixels are Gaussian), so that the posterior is as wide as the scatter of its mode
(0.820 at nu = 5; the Fisher information of the t itself, ``(nu + 1) / (nu + 3)`` = 0.75,
made the intervals 3.5 % too narrow). The noise terms are estimated at the t's own
maximum-likelihood scale of Gaussian residuals (``ml``, 0.734 at nu = 5), which finds
their variance without bias. The prior is uniform inside the bounds of the sampling
coordinates (:class:`~uwlab.calibrate.fit_parameters.ParameterSpace`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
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


@functools.lru_cache(maxsize=8)
def t_scales(nu: float) -> tuple[float, float]:
    """(ml, info): squared Student-t scales, per unit variance of Gaussian residuals, of
    the t's maximum-likelihood fit to them (``E[(nu + 1) r^2 / (nu s^2 + r^2)] = 1``) and
    of information equality (``E[psi'] = E[psi^2]``, psi the t's score: the curvature of
    the log likelihood equals the variance of its gradient, so a posterior of this t is
    as wide as the scatter of its mode)."""
    from scipy import integrate, optimize

    def gauss(f: Callable[[float], float]) -> float:
        g = lambda r: f(r) * math.exp(-0.5 * r * r) / math.sqrt(2 * math.pi)  # noqa: E731
        return float(integrate.quad(g, -60.0, 60.0)[0])

    def ml(s2: float) -> float:
        return gauss(lambda r: (nu + 1) * r * r / (nu * s2 + r * r)) - 1.0

    def info(s2: float) -> float:
        d = gauss(lambda r: (nu + 1) * (nu * s2 - r * r) / (nu * s2 + r * r) ** 2)
        return d - gauss(lambda r: ((nu + 1) * r / (nu * s2 + r * r)) ** 2)

    return (
        float(optimize.brentq(ml, 0.05, 20.0)),
        float(optimize.brentq(info, 0.05, 20.0)),
    )


@dataclass
class Likelihood:
    """log posterior over sampling coordinates (vectorised over walkers)."""

    space: ParameterSpace
    surrogate: Surrogate
    obs: ObservationSet
    frames: Sequence[FrameData]
    nu: float = STUDENT_NU
    model_error: float = MODEL_ERROR
    #: relative error per raw pixel, independent between pixels (averages over n_eff)
    pixel_error: float = 0.0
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
        #: squared t scales per unit noise variance: the sampled likelihood's (information
        #: equality for Gaussian residuals) and the noise-term estimate's (ML)
        self.ml_scale2, self.scale2 = t_scales(float(nu))

    def noise_var(
        self, mu: NDArray[np.float64], rows: NDArray[np.intp] | None = None
    ) -> NDArray[np.float64]:
        """Variance (before the t scale) of observations with expected DN ``mu`` (..., M', C):
        sensor noise of the mean plus the per-pixel and the coherent relative errors;
        ``rows`` picks the M' observations (default: all M)."""
        sel = slice(None) if rows is None else rows
        n = self.n_eff[sel][:, None]
        rel2 = self.model_error**2 + self.pixel_error**2 / n
        return np.asarray(
            self.gain[sel][:, None] * np.maximum(mu, 0.0) / n
            + self.const_var[sel][:, None]
            + rel2 * mu**2,
            np.float64,
        )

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
            float(self.pixel_error),
            float(self.scale2),
            float(self.nu),
            float(self.t_norm),
        )
        idx = np.flatnonzero(ok)[inside]
        out[idx] = vals
        return out

    def __call__(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.log_prob(theta)


#: smallest coherent relative model error the estimate returns (the surrogate's own
#: accuracy against direct renders: 0.01-0.02 % rms at the SBC's single scattering, the
#: multiple-scattering tables less exact)
MODEL_ERROR_FLOOR = 0.0005
#: largest relative error (either term) the estimate considers
MODEL_ERROR_CEIL = 0.5
#: smallest per-pixel relative error on the estimate's grid (below: 0, none)
PIXEL_ERROR_MIN = 0.001


def _t_loglik(
    lik: Likelihood,
    mu: NDArray[np.float64],
    var0: NDArray[np.float64],
    r2: NDArray[np.float64],
    eps_b: NDArray[np.float64],
    eps_p: NDArray[np.float64],
    n: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Student-t log likelihood (less constants) at (eps_b, eps_p) pairs (G,); mu, var0
    (sensor variance), r2 (squared residuals) and n (pixel counts) (M, C)."""
    nu = lik.nu
    rel2 = eps_b[:, None, None] ** 2 + eps_p[:, None, None] ** 2 / n[None]
    var = (var0[None] + rel2 * mu[None] ** 2) * lik.ml_scale2
    ll = -0.5 * np.log(var) - 0.5 * (nu + 1) * np.log1p(r2[None] / (var * nu))
    return np.asarray(np.sum(ll, axis=(1, 2)), np.float64)


def estimate_noise_terms(lik: Likelihood, theta: NDArray[np.float64]) -> tuple[float, float]:
    """The coherent model error and the per-pixel relative error, estimated from the
    residuals at ``theta`` (the MAP point): (model_error, pixel_error).

    Their maximum-likelihood values in the fit's Student-t (at the scale that finds the
    variance of Gaussian residuals, :func:`t_scales`' ``ml``) of the sensor variance plus
    ``(model_error^2 + pixel_error^2 / n_eff) mu^2``, with every other parameter held at
    ``theta``, over the observations in ``lik.use``: a 2-D search
    on a grid in log model_error (:data:`MODEL_ERROR_FLOOR` .. :data:`MODEL_ERROR_CEIL`)
    and log pixel_error (0, then :data:`PIXEL_ERROR_MIN` ..), 25 % steps, then 2.5 % steps
    around the best. The two are told apart by the observations' pixel counts (a board
    block of 2 .. 16 pixels, an open-water block of up to 64): the per-pixel term
    shrinks with the count, the coherent one does not.
    """
    mu = lik.expected_dn(np.atleast_2d(theta))[0]  # (M, C)
    n = np.broadcast_to(lik.n_eff[:, None], mu.shape)
    var0 = lik.gain[:, None] * np.maximum(mu, 0.0) / lik.n_eff[:, None] + lik.const_var[:, None]
    r2 = (lik.obs.observed - mu) ** 2
    if lik.use is not None:
        mu, var0, r2, n = mu[lik.use], var0[lik.use], r2[lik.use], n[lik.use]
    lb, hb = math.log(MODEL_ERROR_FLOOR), math.log(MODEL_ERROR_CEIL)
    lp = math.log(PIXEL_ERROR_MIN)
    gb = np.exp(np.arange(lb, hb, 0.25))
    gp = np.r_[0.0, np.exp(np.arange(lp, hb, 0.25))]
    best = (-np.inf, float(gb[0]), 0.0)
    for ep in gp:  # one row of the grid at a time (memory: G x M x C)
        ll = _t_loglik(lik, mu, var0, r2, gb, np.full(gb.size, ep), n)
        i = int(np.argmax(ll))
        if ll[i] > best[0]:
            best = (float(ll[i]), float(gb[i]), float(ep))
    _, eb, ep = best
    fine = np.arange(-0.25, 0.2501, 0.025)
    fb = np.clip(eb * np.exp(fine), MODEL_ERROR_FLOOR, MODEL_ERROR_CEIL)
    fp = [0.0] if ep == 0.0 else [float(v) for v in np.clip(ep * np.exp(fine), 0, MODEL_ERROR_CEIL)]
    if ep != 0.0 and ep * math.exp(-0.25) <= PIXEL_ERROR_MIN:
        fp = [0.0, *fp]
    for e in fp:
        ll = _t_loglik(lik, mu, var0, r2, fb, np.full(fb.size, e), n)
        i = int(np.argmax(ll))
        if ll[i] > best[0]:
            best = (float(ll[i]), float(fb[i]), float(e))
    return best[1], best[2]
