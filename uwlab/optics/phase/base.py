"""The phase-function ABC: evaluation, moments by quadrature, tables for the renderer.

See :mod:`uwlab.optics.phase` for the conventions (normalisation, psi, the tables).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.errors import ConfigError
from uwlab.optics.phase.quadrature import QUAD_PSI_MIN, gauss_nodes, panel_edges
from uwlab.optics.phase.table import TABLE_PSI_MIN, PhaseTable

__all__ = ["FOUR_PI", "PhaseFunction", "psi_from_mu"]

FOUR_PI = 4.0 * np.pi


def psi_from_mu(mu: ArrayLike) -> NDArray[np.float64]:
    """Scattering angle psi = arccos(mu) [rad], accurate near mu = 1.

    Uses psi = 2 arcsin(sqrt((1 - mu) / 2)); ``mu`` is clipped to [-1, 1].
    """
    m = np.clip(np.asarray(mu, dtype=np.float64), -1.0, 1.0)
    return 2.0 * np.arcsin(np.sqrt(0.5 * (1.0 - m)))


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
        edges = panel_edges(self._breakpoints())
        psi, w = gauss_nodes(edges)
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
        >>> from uwlab.optics.phase import HenyeyGreenstein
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
        return PhaseTable.from_samples(psi, p, psi_min=TABLE_PSI_MIN)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params().items())
        return f"{type(self).__name__}({args})"
