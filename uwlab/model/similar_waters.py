"""The similar waters of the all-orders model (ADR 0006; :mod:`uwlab.model.multiple`).

The phase function is split at ``psi_c``: the forward peak (psi < psi_c, probability f)
is treated as no scattering, the rest (the truncated phase p1, b1 = b (1 - f)) as
wide-angle scatterings; the legs after the explicit ones (one; two for the volume light
with ``uwlab.model.multiple.DOUBLE_BACKSCATTER``: :mod:`uwlab.model.double_backscatter`)
are attenuated by c2 = a + b1 (1 - kappa g1), kappa :data:`KAPPA` (one) or
:data:`KAPPA_TWO_ORDERS` (two).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.optics.phase import PhaseFunction, psi_from_mu
from uwlab.optics.water import Water

#: truncation angle of the forward peak [rad]
PSI_C = 0.5
#: share of the mean cosine of the wide-angle part kept forward by scattered light (the
#: closure) when the volume light has one explicit wide-angle scattering (ADR 0006)
KAPPA = 0.9
#: the closure when the volume light's second wide-angle scattering is explicit
#: (``uwlab.model.multiple.DOUBLE_BACKSCATTER``; ADR 0006 step 5): chosen on
#: fronto-hg-tau1, fronto-ff-tau1 and fronto-hg-tau3 (scan 0-0.9 by 0.1, least sum of
#: |median error|), every other reference held out
KAPPA_TWO_ORDERS = 0.5

_GX, _GW = np.polynomial.legendre.leggauss(16)


def _tail_probability(phase: PhaseFunction, psi_c: float) -> float:
    """2 pi int_{psi_c}^{pi} p sin psi dpsi (smooth there: composite Gauss-Legendre)."""
    edges = np.unique(np.concatenate([np.geomspace(psi_c, 0.5, 24), np.linspace(0.5, np.pi, 24)]))
    edges = edges[edges >= psi_c]
    lo, hi = edges[:-1, None], edges[1:, None]
    half = 0.5 * (hi - lo)
    x = (lo + half * (1.0 + _GX[None, :])).ravel()
    w = (half * _GW[None, :]).ravel()
    return float(2.0 * np.pi * np.sum(w * np.sin(x) * phase.at_angle(x)))


class TruncatedPhase(PhaseFunction):
    """The phase function with its forward peak psi < psi_c cut to p(psi_c), renormalised.

    Parameters
    ----------
    base : PhaseFunction
    psi_c : float
        Truncation angle [rad], 0 < psi_c < pi.

    Attributes
    ----------
    fraction : float
        f = P(psi < psi_c) - 2 pi p(psi_c) (1 - cos psi_c), the probability removed.

    Notes
    -----
    p1(psi) = min-cap(p)(psi) / (1 - f): b1 p1 = b p at every psi >= psi_c, so the
    volume scattering function at wide angles is unchanged.

    Examples
    --------
    >>> from uwlab.optics import HenyeyGreenstein
    >>> round(TruncatedPhase(HenyeyGreenstein(0.9), 0.5).fraction, 4)
    0.7304
    """

    model = "truncated"

    def __init__(self, base: PhaseFunction, psi_c: float):
        if not 0.0 < psi_c < np.pi:
            raise ValueError(f"`psi_c` must be in (0, pi), got {psi_c}")
        self.base = base
        self.psi_c = float(psi_c)
        self.p_c = float(base.at_angle(np.array(self.psi_c)))
        cap = 2.0 * np.pi * self.p_c * (1.0 - np.cos(self.psi_c))
        self.fraction = float(1.0 - _tail_probability(base, self.psi_c) - cap)

    def params(self) -> dict[str, Any]:
        return {"base": repr(self.base), "psi_c": self.psi_c}

    def _breakpoints(self) -> NDArray[np.float64]:
        return np.array([self.psi_c])

    def at_angle(self, psi: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(psi, dtype=np.float64)
        p = np.where(x < self.psi_c, self.p_c, self.base.at_angle(np.maximum(x, self.psi_c)))
        return np.asarray(p / (1.0 - self.fraction), dtype=np.float64)

    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        return self.at_angle(psi_from_mu(mu))


@dataclass(frozen=True)
class EffectiveWater(Water):
    """A water with a given extinction: the legs of light that scattered at a wide angle.

    ``extinction`` returns ``attenuation`` (c2), not a + b; ``scattering`` is b1 and
    ``phase`` p1. It may be below b1 (the closure keeps part of the scattered light).
    """

    attenuation: NDArray[np.float64] = field(default_factory=lambda: np.zeros(1))

    def __post_init__(self) -> None:
        super().__post_init__()
        att = np.atleast_1d(np.asarray(self.attenuation, dtype=np.float64))
        if att.shape != self.absorption.shape or not np.all(np.isfinite(att)) or np.any(att < 0):
            raise ValueError(f"`attenuation` must be (C,) finite and >= 0, got {att.tolist()}")
        object.__setattr__(self, "attenuation", att)

    @property
    def extinction(self) -> NDArray[np.float64]:
        return np.asarray(self.attenuation, dtype=np.float64)


@dataclass(frozen=True)
class SimilarWaters:
    """The two waters of the all-orders model (see the module docstring).

    Attributes
    ----------
    direct : Water
        a, b1 = b (1 - f), p1: its extinction c1 = a + b1 attenuates quasi-direct light.
    scattered : EffectiveWater
        b1, p1, extinction c2 = a + b1 (1 - kappa g1): one wide-angle scattering and the
        legs after it.
    """

    direct: Water
    scattered: EffectiveWater

    @classmethod
    def of(cls, water: Water, *, psi_c: float = PSI_C, kappa: float = KAPPA) -> SimilarWaters:
        """The similar waters of ``water``.

        Examples
        --------
        >>> from uwlab.optics import HenyeyGreenstein, Water
        >>> sw = SimilarWaters.of(Water([0.2], [0.5], HenyeyGreenstein(0.9), ("G",)))
        >>> [round(float(x), 4) for x in (sw.direct.extinction[0], sw.scattered.extinction[0])]
        [0.3348, 0.2534]
        """
        tp = TruncatedPhase(water.phase, psi_c)
        b1 = water.scattering * (1.0 - tp.fraction)
        w1 = Water(water.absorption, b1, tp, water.channels)
        c2 = water.absorption + b1 * (1.0 - kappa * tp.mean_cosine())
        w2 = EffectiveWater(water.absorption, b1, tp, water.channels, attenuation=c2)
        return cls(w1, w2)


def scaled_water(water: Water, psi_c: float = PSI_C) -> Water:
    """The similar water of one truncation: b' = b (1 - f), c' = a + b', phase truncated."""
    tp = TruncatedPhase(water.phase, psi_c)
    return Water(water.absorption, water.scattering * (1.0 - tp.fraction), tp, water.channels)


__all__ = [
    "KAPPA",
    "KAPPA_TWO_ORDERS",
    "PSI_C",
    "EffectiveWater",
    "SimilarWaters",
    "TruncatedPhase",
    "scaled_water",
]
