"""Phase functions p(cos psi) [1/sr], normalised so that 2 pi * int_{-1}^{1} p(mu) dmu = 1.

psi is the angle between the propagation directions before and after scattering
(psi = 0: straight on). The volume scattering function is beta(psi) = b * p(psi).

Every phase function is evaluable two ways: ``p(mu)`` with mu = cos psi (the ABC's
``__call__``) and ``p.at_angle(psi)`` with psi in radians (more accurate near psi = 0,
where mu = cos psi loses digits). For the renderer, :meth:`PhaseFunction.tabulate_psi`
and :meth:`PhaseFunction.lookup_table` give plain float64 arrays on a geometric psi grid
with O(1) index arithmetic (see :class:`PhaseTable`).

Moments (normalisation, mean cosine, backscatter fraction) are computed by composite
Gauss-Legendre quadrature in psi on panels that are geometric near psi = 0 and psi = pi
and linear in between, with the cone psi < 1e-8 rad added analytically from the local power law
(see ``docs/explanation/optics.md``), unless a subclass knows them in closed form.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from uwlab.errors import ConfigError

FOUR_PI = 4.0 * np.pi

#: smallest psi [rad] of the quadrature panels; the cone below is added analytically
QUAD_PSI_MIN = 1e-8
#: Gauss-Legendre order per panel
QUAD_ORDER = 10
#: first non-zero psi [rad] of :meth:`PhaseFunction.tabulate_psi`
TABLE_PSI_MIN = 1e-5

_GL_X, _GL_W = np.polynomial.legendre.leggauss(QUAD_ORDER)


def _panel_edges(extra: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    fine = np.geomspace(QUAD_PSI_MIN, 0.1, 113)
    coarse = np.linspace(0.1, np.pi - 0.1, 61)
    back = np.pi - np.geomspace(0.1, 1e-6, 57)  # backward peaks (HG with g < 0)
    edges = np.concatenate([fine, coarse, back, [np.pi / 2, np.pi]])
    if extra is not None and extra.size:
        extra = extra[(extra > QUAD_PSI_MIN) & (extra < np.pi)]
        edges = np.concatenate([edges, extra])
    edges = np.unique(edges)
    # drop panels narrower than a few ulps (breakpoints that coincide with grid edges)
    keep = np.concatenate([[True], np.diff(edges) > 1e-12 * edges[1:]])
    return edges[keep]


def _gauss_nodes(edges: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Nodes and weights of composite Gauss-Legendre on the panels ``edges``."""
    lo, hi = edges[:-1, None], edges[1:, None]
    half = 0.5 * (hi - lo)
    nodes = (lo + half * (1.0 + _GL_X[None, :])).ravel()
    weights = (half * _GL_W[None, :]).ravel()
    return nodes, weights


def psi_from_mu(mu: ArrayLike) -> NDArray[np.float64]:
    """Scattering angle psi = arccos(mu) [rad], accurate near mu = 1.

    Uses psi = 2 arcsin(sqrt((1 - mu) / 2)); ``mu`` is clipped to [-1, 1].
    """
    m = np.clip(np.asarray(mu, dtype=np.float64), -1.0, 1.0)
    return 2.0 * np.arcsin(np.sqrt(0.5 * (1.0 - m)))


@dataclass(frozen=True)
class PhaseTable:
    """A phase function tabulated on a geometric psi grid, for fast interpolation.

    Grid: ``psi[0] = 0`` and ``psi[i] = psi_min * exp((i - 1) * log_step)`` for
    ``i = 1 .. n-1`` with ``psi[n-1] = pi``. Interpolation rule (what :meth:`__call__`
    does, and what a numba kernel should do with the same arrays):

    - ``psi >= psi_min``: ``t = log(psi / psi_min) / log_step``, ``i = min(floor(t), n-3)``,
      ``f = t - i``; ``log p = (1 - f) * log_p[i + 1] + f * log_p[i + 2]`` (log p linear in
      log psi);
    - ``0 <= psi < psi_min``: p linear in psi between ``p[0]`` and ``p[1]``.

    ``p[0]`` is the value at psi = 0 where it is finite (HG, isotropic...). For
    forward-singular functions (Fournier-Forand, Petzold: p ~ psi^k, -2 < k < 0) it is a
    finite stand-in chosen so that the linear segment on [0, psi_min] carries the cone's
    exact probability 2 pi p(psi_min) psi_min^2 / (2 + k) (0.3 % of all scattering for the
    Petzold-fit FF, which a flat or truncated table would lose).

    Attributes
    ----------
    psi : (n,) ndarray
        Angles [rad], increasing, ``psi[0] = 0``, ``psi[-1] = pi``.
    p : (n,) ndarray
        Phase function [1/sr] at ``psi``.
    log_p : (n,) ndarray
        ``log(p)`` (``-inf`` where p = 0).
    psi_min : float
        ``psi[1]`` [rad].
    log_step : float
        ``log(psi[i + 1] / psi[i])`` for i >= 1.
    """

    psi: NDArray[np.float64]
    p: NDArray[np.float64]
    log_p: NDArray[np.float64]
    psi_min: float
    log_step: float

    def __call__(self, psi: ArrayLike) -> NDArray[np.float64]:
        """Interpolated p at angles ``psi`` [rad] (any shape, clipped to [0, pi])."""
        x = np.clip(np.asarray(psi, dtype=np.float64), 0.0, np.pi)
        n = self.psi.size
        with np.errstate(divide="ignore"):
            t = np.log(np.maximum(x, self.psi_min) / self.psi_min) / self.log_step
        i = np.minimum(np.floor(t).astype(np.int64), n - 3)
        f = t - i
        with np.errstate(invalid="ignore"):
            out = np.exp((1.0 - f) * self.log_p[i + 1] + f * self.log_p[i + 2])
        near = x < self.psi_min
        if np.any(near):
            w = x[near] / self.psi_min
            out[near] = (1.0 - w) * self.p[0] + w * self.p[1]
        return out


class PhaseFunction(ABC):
    """A normalised, rotationally symmetric phase function.

    Subclasses implement :meth:`__call__` (and may override :meth:`at_angle` for
    accuracy near psi = 0). Mean cosine and backscatter fraction are computed by
    quadrature unless a subclass knows them in closed form.
    """

    #: short model name as in water.toml (``phase = { model = ... }``)
    model: str = ""

    @abstractmethod
    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        """p at cos(psi) = ``mu`` [1/sr]; same shape as ``mu``."""

    def at_angle(self, psi: ArrayLike) -> NDArray[np.float64]:
        """p at scattering angle ``psi`` [rad] [1/sr]; same shape as ``psi``."""
        return self(np.cos(np.asarray(psi, dtype=np.float64)))

    def params(self) -> dict[str, Any]:
        """Parameters as written in water.toml (without ``model``)."""
        return {}

    # -- quadrature ----------------------------------------------------------------------
    def _breakpoints(self) -> NDArray[np.float64]:
        """Angles [rad] where p has kinks (table knots); panel edges of the quadrature."""
        return np.empty(0)

    @cached_property
    def _quad(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        edges = _panel_edges(self._breakpoints())
        psi, w = _gauss_nodes(edges)
        p = self.at_angle(psi)
        return psi, w * 2.0 * np.pi * np.sin(psi) * p, p

    @cached_property
    def _forward_tail(self) -> float:
        """2 pi int_0^{QUAD_PSI_MIN} p sin psi dpsi from the local power law p ~ psi^k."""
        p1, p2 = self.at_angle(np.array([QUAD_PSI_MIN, 2.0 * QUAD_PSI_MIN]))
        if p1 <= 0.0:
            return 0.0
        k = float(np.log(p2 / p1) / np.log(2.0)) if p2 > 0 else 0.0
        if k <= -2.0:
            raise ConfigError(f"phase function not integrable at psi = 0 (p ~ psi^{k:.3f})")
        return float(2.0 * np.pi * p1 * QUAD_PSI_MIN**2 / (2.0 + k))

    def _moment(self, fn: Any, lo: float = 0.0, hi: float = np.pi) -> float:
        """2 pi int_lo^hi fn(cos psi) p(psi) sin psi dpsi (lo, hi must be panel edges)."""
        psi, w, _ = self._quad
        sel = (psi >= lo) & (psi <= hi)
        val = float(np.sum(w[sel] * fn(np.cos(psi[sel]))))
        if lo == 0.0:
            val += self._forward_tail * float(fn(np.array(1.0)))
        return val

    def normalisation(self) -> float:
        """2 pi int p dmu (1 for every phase function of this module)."""
        return self._moment(lambda m: np.ones_like(m))

    @cached_property
    def _mean_cosine(self) -> float:
        return self._moment(lambda m: m)

    def mean_cosine(self) -> float:
        """<cos psi> = 2 pi int mu p(mu) dmu."""
        return self._mean_cosine

    def backscatter_fraction(self) -> float:
        """B = 2 pi int_{-1}^{0} p(mu) dmu."""
        return self._moment(lambda m: np.ones_like(m), lo=np.pi / 2, hi=np.pi)

    # -- tables for the renderer -----------------------------------------------------------
    def tabulate_psi(self, n: int = 2048) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """p on a psi grid dense near 0, as plain float64 arrays (numba-friendly).

        Parameters
        ----------
        n : int
            Number of grid points (>= 4).

        Returns
        -------
        psi : (n,) ndarray
            ``[0, geomspace(TABLE_PSI_MIN, pi, n - 1)]`` [rad], increasing.
        p : (n,) ndarray
            p(psi) [1/sr] at the grid points; ``p[0]`` is p(0) where finite, else the
            cone-preserving stand-in described in :class:`PhaseTable`.

        Examples
        --------
        >>> psi, p = HenyeyGreenstein(0.9).tabulate_psi(512)
        >>> psi.shape, float(psi[-1]) == float(np.pi)
        ((512,), True)
        """
        n = int(n)
        if n < 4:
            raise ValueError(f"`n` must be >= 4, got {n}")
        psi = np.concatenate([[0.0], np.geomspace(TABLE_PSI_MIN, np.pi, n - 1)])
        psi[-1] = np.pi
        with np.errstate(divide="ignore", invalid="ignore"):
            p = np.asarray(self.at_angle(psi), dtype=np.float64).copy()
        if not np.isfinite(p[0]):
            # forward-singular: p ~ psi^k near 0. Pick p[0] so that p linear in psi on
            # [0, psi_1] carries the cone's exact probability 2 pi p_1 psi_1^2 / (2 + k):
            # psi_1^2 (p0 / 6 + p1 / 3) = p1 psi_1^2 / (2 + k)  =>  p0 = 2 p1 (1 - k) / (2 + k)
            p_half = float(self.at_angle(np.array(0.5 * psi[1])))
            k = float(np.log(p_half / p[1]) / np.log(0.5))
            if k <= -2.0:
                raise ConfigError(f"phase function not integrable at psi = 0 (p ~ psi^{k:.3f})")
            p[0] = p[1] * 2.0 * (1.0 - k) / (2.0 + k)
        return psi, p

    def lookup_table(self, n: int = 2048) -> PhaseTable:
        """:meth:`tabulate_psi` wrapped in a :class:`PhaseTable` (with log p, O(1) lookup)."""
        psi, p = self.tabulate_psi(n)
        with np.errstate(divide="ignore"):
            log_p = np.log(p)
        return PhaseTable(
            psi=psi,
            p=p,
            log_p=log_p,
            psi_min=float(psi[1]),
            log_step=float(np.log(np.pi / TABLE_PSI_MIN) / (n - 2)),
        )

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params().items())
        return f"{type(self).__name__}({args})"


class Isotropic(PhaseFunction):
    """p = 1 / (4 pi)."""

    model = "isotropic"

    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        return np.full(np.shape(mu), 1.0 / FOUR_PI)

    def mean_cosine(self) -> float:
        return 0.0

    def backscatter_fraction(self) -> float:
        return 0.5


def _check_g(g: float, key: str) -> float:
    g = float(g)
    if not np.isfinite(g) or abs(g) >= 1.0:
        raise ConfigError(f"|g| must be < 1, got {g}", key=key)
    return g


def _hg_backscatter(g: float) -> float:
    # (1 - g)/(2 g) [(1 + g)/r - 1] with r = sqrt(1 + g^2), rewritten without the
    # cancellation at small g: = (1 - g) / (r (1 + g + r))   (0.5 at g = 0)
    r = float(np.sqrt(1.0 + g * g))
    return (1.0 - g) / (r * (1.0 + g + r))


class HenyeyGreenstein(PhaseFunction):
    """Henyey-Greenstein: p(mu) = (1 - g^2) / (4 pi (1 + g^2 - 2 g mu)^{3/2}).

    Parameters
    ----------
    g : float
        Asymmetry parameter (mean cosine), -1 < g < 1.

    Notes
    -----
    Backscatter fraction B = (1 - g) / (2 g) [(1 + g) / sqrt(1 + g^2) - 1], evaluated as
    (1 - g) / (r (1 + g + r)), r = sqrt(1 + g^2), which has no cancellation near g = 0.

    Examples
    --------
    >>> round(HenyeyGreenstein(0.8).backscatter_fraction(), 5)
    0.0507
    """

    model = "hg"

    def __init__(self, g: float):
        self.g = _check_g(g, "phase.g")

    def params(self) -> dict[str, Any]:
        return {"g": self.g}

    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        mu = np.asarray(mu, dtype=np.float64)
        g = self.g
        return (1.0 - g * g) / (FOUR_PI * (1.0 + g * g - 2.0 * g * mu) ** 1.5)

    def at_angle(self, psi: ArrayLike) -> NDArray[np.float64]:
        # 1 + g^2 - 2 g cos psi = (1 - g)^2 + 4 g sin^2(psi/2): no cancellation near psi = 0
        s = np.sin(0.5 * np.asarray(psi, dtype=np.float64)) ** 2
        g = self.g
        return (1.0 - g * g) / (FOUR_PI * ((1.0 - g) ** 2 + 4.0 * g * s) ** 1.5)

    def mean_cosine(self) -> float:
        return self.g

    def backscatter_fraction(self) -> float:
        return _hg_backscatter(self.g)


class TwoTermHG(PhaseFunction):
    """Two-term Henyey-Greenstein: p = alpha HG(g1) + (1 - alpha) HG(g2).

    Parameters
    ----------
    g1, g2 : float
        Asymmetry parameters of the two lobes, each in (-1, 1).
    alpha : float
        Weight of the first lobe, in [0, 1].

    Notes
    -----
    Mean cosine alpha g1 + (1 - alpha) g2; backscatter fraction likewise the weighted sum
    of the HG fractions.
    """

    model = "two-term-hg"

    def __init__(self, g1: float, g2: float, alpha: float):
        self.g1 = _check_g(g1, "phase.g1")
        self.g2 = _check_g(g2, "phase.g2")
        alpha = float(alpha)
        if not np.isfinite(alpha) or not 0.0 <= alpha <= 1.0:
            raise ConfigError(f"must be in [0, 1], got {alpha}", key="phase.alpha")
        self.alpha = alpha
        self._h1 = HenyeyGreenstein(self.g1)
        self._h2 = HenyeyGreenstein(self.g2)

    def params(self) -> dict[str, Any]:
        return {"g1": self.g1, "g2": self.g2, "alpha": self.alpha}

    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        return self.alpha * self._h1(mu) + (1.0 - self.alpha) * self._h2(mu)

    def at_angle(self, psi: ArrayLike) -> NDArray[np.float64]:
        return self.alpha * self._h1.at_angle(psi) + (1.0 - self.alpha) * self._h2.at_angle(psi)

    def mean_cosine(self) -> float:
        return self.alpha * self.g1 + (1.0 - self.alpha) * self.g2

    def backscatter_fraction(self) -> float:
        return self.alpha * _hg_backscatter(self.g1) + (1.0 - self.alpha) * _hg_backscatter(self.g2)


#: Fournier-Forand slope parameter of the Petzold fit (Mobley et al. 2002)
FF_PETZOLD_MU = 3.5835
#: Fournier-Forand refractive index of the Petzold fit (Mobley et al. 2002)
FF_PETZOLD_N = 1.10
#: bracket of n searched by :meth:`FournierForand.from_backscatter_fraction`
FF_N_RANGE = (1.0 + 1e-4, 2.0)

#: |delta - 1| below which the bracket of the FF formula is evaluated by its series
_FF_SERIES_EPS = 0.02
_FF_SERIES_TERMS = 18


def _binom_series(a: float, eps: NDArray[np.float64], terms: int) -> NDArray[np.float64]:
    """sum_{j >= 2} binom(a, j) eps^(j - 2)  (= ((1+eps)^a - 1 - a eps) / eps^2)."""
    coef = a * (a - 1.0) / 2.0
    out = np.full_like(eps, coef)
    power = np.ones_like(eps)
    for j in range(3, terms + 3):
        coef *= (a - j + 1.0) / j
        power = power * eps
        out = out + coef * power
    return out


class FournierForand(PhaseFunction):
    """Fournier-Forand phase function in the normalised form of Mobley et al. (2002).

    Parameters
    ----------
    n : float
        Real index of refraction of the particles relative to water, 1 < n <= 2.
    mu : float
        Slope of the hyperbolic (Junge) particle size distribution, 3 < mu < 5.

    Notes
    -----
    With nu = (3 - mu) / 2, delta = 4 sin^2(psi/2) / (3 (n - 1)^2), delta_180 = delta(pi)::

        p(psi) = 1 / (4 pi (1 - delta)^2 delta^nu)
                 * [nu (1 - delta) - (1 - delta^nu)
                    + (delta (1 - delta^nu) - nu (1 - delta)) / sin^2(psi/2)]
                 + (1 - delta_180^nu) / (16 pi (delta_180 - 1) delta_180^nu) (3 cos^2 psi - 1)

    (Fournier & Forand 1994; Fournier & Jonasz 1999; Mobley, Sundman & Boss 2002,
    Appl. Opt. 41:1035). The bracket vanishes like (1 - delta)^2 at delta = 1; there it is
    evaluated from its binomial series, |delta - 1| < 0.02. sin^2(psi/2) is taken from
    (1 - mu)/2 or from psi directly, so the forward peak p ~ psi^(mu - 5) keeps its digits.
    p(0) = inf.

    Backscatter fraction (closed form), delta_90 = delta(pi/2)::

        B = 1 - (1 - delta_90^(nu + 1) - 0.5 (1 - delta_90^nu)) / ((1 - delta_90) delta_90^nu)

    Examples
    --------
    >>> round(FournierForand(1.10, 3.5835).backscatter_fraction(), 5)
    0.01831
    """

    model = "fournier-forand"

    def __init__(self, n: float, mu: float):
        n, mu = float(n), float(mu)
        if not np.isfinite(n) or not 1.0 < n <= 2.0:
            raise ConfigError(f"must be in (1, 2], got {n}", key="phase.n")
        if not np.isfinite(mu) or not 3.0 < mu < 5.0:
            raise ConfigError(f"must be in (3, 5), got {mu}", key="phase.mu")
        self.n = n
        self.mu = mu
        self._from_b: float | None = None
        self._nu = 0.5 * (3.0 - mu)
        self._k = 4.0 / (3.0 * (n - 1.0) ** 2)
        d180 = self._k
        nu = self._nu
        self._c180 = (1.0 - d180**nu) / (16.0 * np.pi * (d180 - 1.0) * d180**nu)

    @classmethod
    def from_backscatter_fraction(
        cls, backscatter_fraction: float, *, mu: float = FF_PETZOLD_MU
    ) -> FournierForand:
        """The Fournier-Forand function with backscatter fraction B at slope ``mu``.

        Solves B(n; mu) = ``backscatter_fraction`` for n in ``FF_N_RANGE`` (B rises
        monotonically with n) by Brent's method, ``mu`` fixed (default 3.5835, the
        Petzold fit of Mobley et al. 2002).

        Raises
        ------
        ConfigError
            If B is outside the range reachable with this ``mu``.
        """
        b = float(backscatter_fraction)
        lo, hi = FF_N_RANGE
        mu = float(mu)
        if not np.isfinite(mu) or not 3.0 < mu < 5.0:
            raise ConfigError(f"must be in (3, 5), got {mu}", key="phase.mu")
        if not np.isfinite(b):
            raise ConfigError(f"must be finite, got {b}", key="phase.backscatter_fraction")
        b_lo = _ff_backscatter(lo, mu)
        b_hi = _ff_backscatter(hi, mu)
        if not b_lo < b < b_hi:
            raise ConfigError(
                f"must be in ({b_lo:.4g}, {b_hi:.4g}) for mu = {mu}, got {b}",
                key="phase.backscatter_fraction",
            )
        n = brentq(lambda x: _ff_backscatter(x, mu) - b, lo, hi, xtol=1e-14, rtol=1e-14)
        out = cls(float(n), mu)
        out._from_b = b
        return out

    def params(self) -> dict[str, Any]:
        if self._from_b is not None:
            return {"backscatter_fraction": self._from_b, "mu": self.mu}
        return {"n": self.n, "mu": self.mu}

    def _eval(self, s: NDArray[np.float64], cos_psi: NDArray[np.float64]) -> NDArray[np.float64]:
        """p from s = sin^2(psi/2) and cos psi."""
        nu, k = self._nu, self._k
        delta = k * s
        eps = delta - 1.0
        near = np.abs(eps) < _FF_SERIES_EPS
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # direct form, multiplied through by delta^-nu (no overflow at small delta)
            dmn = delta ** (-nu)
            a_term = nu * (1.0 - delta) * dmn - (dmn - 1.0)
            b_term = k * ((dmn - 1.0) - nu * (1.0 - delta) * dmn / delta)
            direct = (a_term + b_term) / (FOUR_PI * (1.0 - delta) ** 2)
        if np.any(near):
            e = eps[near]
            d = delta[near]
            a_s = _binom_series(nu, e, _FF_SERIES_TERMS)  # A / eps^2
            b_s = -_binom_series(nu + 1.0, e, _FF_SERIES_TERMS)  # B / eps^2
            direct[near] = (a_s + k * b_s / d) * d ** (-nu) / FOUR_PI
        out = direct + self._c180 * (3.0 * cos_psi**2 - 1.0)
        out = np.where(s <= 0.0, np.inf, out)
        return out

    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        m = np.clip(np.asarray(mu, dtype=np.float64), -1.0, 1.0)
        m1 = np.atleast_1d(m)
        return self._eval(0.5 * (1.0 - m1), m1).reshape(m.shape)

    def at_angle(self, psi: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(psi, dtype=np.float64)
        x1 = np.atleast_1d(x)
        return self._eval(np.sin(0.5 * x1) ** 2, np.cos(x1)).reshape(x.shape)

    def backscatter_fraction(self) -> float:
        return _ff_backscatter(self.n, self.mu)


def _ff_backscatter(n: float, mu: float) -> float:
    nu = 0.5 * (3.0 - mu)
    d90 = 2.0 / (3.0 * (n - 1.0) ** 2)  # 4 sin^2(45 deg) / (3 (n - 1)^2)
    num = 1.0 - d90 ** (nu + 1.0) - 0.5 * (1.0 - d90**nu)
    return float(1.0 - num / ((1.0 - d90) * d90**nu))


_INTERPOLATIONS = ("loglog", "linear")


class Tabulated(PhaseFunction):
    """A phase function from a user table, normalised on construction.

    Parameters
    ----------
    angles_deg : (K,) array_like
        Scattering angles [deg], strictly increasing, within [0, 180], K >= 2.
    values : (K,) array_like
        p (or beta, or any quantity proportional to p) at ``angles_deg``, >= 0 and
        not all 0; > 0 for ``interpolation="loglog"``. Scaled on construction so that
        2 pi int p sin psi dpsi = 1; the factor is :attr:`scale`.
    interpolation : {"loglog", "linear"}
        "loglog" (default): log p linear in log psi between knots (a power law per
        segment, the natural form for forward-peaked data); a segment starting at 0 deg is
        log p linear in psi. "linear": p linear in psi.
    forward_exponent : float, optional
        Below the first angle, p = p_0 (psi / psi_0)^forward_exponent (must be > -2).
        Default: p held constant at its first value. Above the last angle p is held at
        its last value.

    Raises
    ------
    ConfigError
        For a bad table; the key is ``phase.angles_deg``, ``phase.values`` or
        ``phase.interpolation``.
    """

    model = "tabulated"

    def __init__(
        self,
        angles_deg: ArrayLike,
        values: ArrayLike,
        *,
        interpolation: str = "loglog",
        forward_exponent: float | None = None,
    ):
        try:
            ang = np.asarray(angles_deg, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ConfigError(
                f"must be a list of numbers, got {angles_deg!r}", key="phase.angles_deg"
            ) from e
        try:
            val = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ConfigError(
                f"must be a list of numbers, got {values!r}", key="phase.values"
            ) from e
        if ang.ndim != 1 or ang.size < 2:
            raise ConfigError(
                f"must be a list of >= 2 angles, got {ang.tolist()}", key="phase.angles_deg"
            )
        if val.shape != ang.shape:
            raise ConfigError(
                f"must have as many entries as angles_deg ({ang.size}), got {val.size}",
                key="phase.values",
            )
        if not np.all(np.isfinite(ang)) or ang[0] < 0.0 or ang[-1] > 180.0:
            raise ConfigError(
                f"must be finite and within [0, 180], got {ang.tolist()}", key="phase.angles_deg"
            )
        if np.any(np.diff(ang) <= 0.0):
            raise ConfigError(
                f"must be strictly increasing, got {ang.tolist()}", key="phase.angles_deg"
            )
        if interpolation not in _INTERPOLATIONS:
            raise ConfigError(
                f"must be one of {_INTERPOLATIONS}, got {interpolation!r}",
                key="phase.interpolation",
            )
        if not np.all(np.isfinite(val)) or np.any(val < 0.0) or not np.any(val > 0.0):
            raise ConfigError(
                f"must be finite, >= 0 and not all 0, got {val.tolist()}", key="phase.values"
            )
        if interpolation == "loglog" and np.any(val <= 0.0):
            raise ConfigError(
                f"must be > 0 for interpolation 'loglog' (use 'linear'), got {val.tolist()}",
                key="phase.values",
            )
        if forward_exponent is not None:
            forward_exponent = float(forward_exponent)
            if not np.isfinite(forward_exponent) or forward_exponent <= -2.0:
                raise ConfigError(
                    f"must be > -2, got {forward_exponent}", key="phase.forward_exponent"
                )
        self.angles_deg = ang
        self.values = val
        self.interpolation = interpolation
        self.forward_exponent = forward_exponent
        self._psi = np.deg2rad(ang)
        self._scale = 1.0
        with np.errstate(divide="ignore"):
            self._log_psi = np.log(self._psi)
            self._log_val = np.log(val)
        total = self._moment(lambda m: np.ones_like(m))
        if not np.isfinite(total) or total <= 0.0:
            raise ConfigError(f"table integrates to {total}", key="phase.values")
        self._scale = 1.0 / total
        self.__dict__.pop("_quad", None)  # moments were cached with the unscaled table
        self.__dict__.pop("_forward_tail", None)

    @property
    def scale(self) -> float:
        """Factor applied to ``values`` so that the table is normalised."""
        return self._scale

    def params(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "angles_deg": self.angles_deg.tolist(),
            "values": self.values.tolist(),
        }
        if self.interpolation != "loglog":
            out["interpolation"] = self.interpolation
        return out

    def _breakpoints(self) -> NDArray[np.float64]:
        return self._psi

    def _interp(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        psi, val = self._psi, self.values
        x = np.clip(x, 0.0, np.pi)
        if self.interpolation == "linear":
            out = np.interp(x, psi, val)
        else:
            with np.errstate(divide="ignore"):
                lx = np.log(x)
            if psi[0] == 0.0:
                out = np.exp(np.interp(lx, self._log_psi[1:], self._log_val[1:]))
                first = x < psi[1]
                out[first] = np.exp(np.interp(x[first], psi[:2], self._log_val[:2]))
            else:
                out = np.exp(np.interp(lx, self._log_psi, self._log_val))
        if self.forward_exponent is not None and psi[0] > 0.0:
            below = x < psi[0]
            with np.errstate(divide="ignore"):
                out[below] = val[0] * (x[below] / psi[0]) ** self.forward_exponent
        return out * self._scale

    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        return self.at_angle(psi_from_mu(mu))

    def at_angle(self, psi: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(psi, dtype=np.float64)
        return self._interp(np.atleast_1d(x)).reshape(x.shape)


#: power-law index of the Petzold function below 0.1 deg (Mobley 1994)
PETZOLD_FORWARD_EXPONENT = -1.346


def _petzold_table() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    text = resources.files("uwlab").joinpath("data", "petzold_average_particle.txt").read_text()
    data = np.loadtxt(text.splitlines(), comments="#", dtype=np.float64)
    return data[:, 0], data[:, 1]


class Petzold(Tabulated):
    """Petzold's "average particle" phase function (Petzold 1972, tabulated by Mobley 1994).

    55 angles from 0.1 to 180 deg (``uwlab/data/petzold_average_particle.txt``),
    log p interpolated linearly in log psi, extended below 0.1 deg by the power law
    psi^-1.346 (the table ends at 180 deg). The table integrates to
    1 within 1e-3 with this interpolation; it is rescaled to exactly 1 (:attr:`scale`).
    Mean cosine about 0.924, backscatter fraction about 0.0183.
    """

    model = "petzold"

    def __init__(self) -> None:
        psi, p = _petzold_table()
        super().__init__(
            np.rad2deg(psi),
            p,
            interpolation="loglog",
            forward_exponent=PETZOLD_FORWARD_EXPONENT,
        )
        self.angles_deg = np.rad2deg(psi)

    def params(self) -> dict[str, Any]:
        return {}
