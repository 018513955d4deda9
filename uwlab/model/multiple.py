"""Multiple scattering by similarity: the forward peak of the phase function is taken as
unscattered light, the rest scatters once (prototype, issue 10)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.optics.phase import PhaseFunction, psi_from_mu
from uwlab.optics.water import Water

_GX, _GW = np.polynomial.legendre.leggauss(16)


def _tail_probability(phase: PhaseFunction, psi_c: float) -> float:
    """2 pi int_{psi_c}^{pi} p sin psi dpsi (smooth there: composite Gauss-Legendre)."""
    edges = np.unique(np.concatenate([np.geomspace(psi_c, 0.5, 24), np.linspace(0.5, np.pi, 24)]))
    lo, hi = edges[:-1, None], edges[1:, None]
    half = 0.5 * (hi - lo)
    x = (lo + half * (1.0 + _GX[None, :])).ravel()
    w = (half * _GW[None, :]).ravel()
    return float(2.0 * np.pi * np.sum(w * np.sin(x) * phase.at_angle(x)))


class TruncatedPhase(PhaseFunction):
    """The phase function with its forward peak psi < psi_c cut to p(psi_c), renormalised.

    ``fraction`` is the probability removed, f = P(psi < psi_c) - 2 pi p(psi_c)(1 - cos psi_c).
    """

    model = "truncated"

    def __init__(self, base: PhaseFunction, psi_c: float):
        self.base = base
        self.psi_c = float(psi_c)
        self.p_c = float(base.at_angle(np.array(self.psi_c)))
        cap = 2.0 * np.pi * self.p_c * (1.0 - np.cos(self.psi_c))
        self.fraction = 1.0 - _tail_probability(base, self.psi_c) - cap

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


def scaled_water(water: Water, psi_c: float) -> Water:
    """The similar water: b' = b (1 - f), c' = a + b', phase truncated at ``psi_c``."""
    tp = TruncatedPhase(water.phase, psi_c)
    return Water(water.absorption, water.scattering * (1.0 - tp.fraction), tp, water.channels)


# ----------------------------------------------------------------------------- prototype
from dataclasses import dataclass, field, replace  # noqa: E402


@dataclass(frozen=True)
class EffectiveWater(Water):
    """A water whose extinction is given (the legs of once-scattered light)."""

    attenuation: NDArray[np.float64] = field(default_factory=lambda: np.zeros(1))

    @property
    def extinction(self) -> NDArray[np.float64]:
        return np.asarray(self.attenuation, dtype=np.float64)


def similar_waters(water: Water, psi_c: float, kappa: float) -> tuple[Water, Water]:
    sw = scaled_water(water, psi_c)
    g2 = sw.phase.mean_cosine()
    att = sw.absorption + sw.scattering * (1.0 - kappa * g2)
    w2 = EffectiveWater(sw.absorption, sw.scattering, sw.phase, sw.channels, attenuation=att)
    return sw, w2


def similar_components(scene, psi_c: float, kappa: float):  # type: ignore[no-untyped-def]
    from uwlab.model import components as comp
    from uwlab.model.geometry import trace
    from uwlab.model.render import _outside_hits, make_blur_operator

    w1, w2 = similar_waters(scene.water, psi_c, kappa)
    s1 = replace(scene, water=w1)
    s2 = replace(scene, water=w2)
    geom = trace(s1)
    alb = geom.hit.albedo
    e1 = geom.irradiance(w1.extinction)
    out = {}
    out["direct"] = alb * comp.direct_gain(geom, w1) + comp.emission_direct(geom, w1)
    out["backscatter"] = comp.backscatter(geom, w2)
    esc = comp.scatter_irradiance(geom, w2)
    d = np.where(geom.valid, geom.range, 0.0)
    att = np.exp(-d[:, None] * w1.extinction[None, :])  # return leg of surface light: c'
    out["illumination_scatter"] = alb * esc / np.pi * att * geom.valid[:, None]
    op = make_blur_operator(s2, geom)
    lout = alb * (e1 + esc) / np.pi + geom.hit.emission
    lout[~geom.valid] = 0.0
    outside = outside_range = None
    if op.enabled and op.extend == "none":
        hits = [_outside_hits(s1, r) for r in op.outside_rays()]
        outside = [h[0] for h in hits]
        outside_range = [h[1] for h in hits]
    out["blur"] = op.forward(lout * geom.solid_angle[:, None], outside, outside_range)
    h, w = geom.shape
    return {k: v.reshape(h, w, -1) for k, v in out.items()}
