"""Composite Gauss-Legendre quadrature in psi for the moments of a phase function.

Panels are geometric near psi = 0 and psi = pi and linear in between (ADR 0011); the cone
psi < QUAD_PSI_MIN is added analytically by :class:`~uwlab.optics.phase.PhaseFunction`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["QUAD_ORDER", "QUAD_PSI_MIN", "gauss_nodes", "panel_edges"]

#: smallest psi [rad] of the quadrature panels; the cone below is added analytically
QUAD_PSI_MIN = 1e-8
#: Gauss-Legendre order per panel
QUAD_ORDER = 10
#: Gauss-Legendre nodes and weights on [-1, 1]
GL_X, GL_W = np.polynomial.legendre.leggauss(QUAD_ORDER)


def panel_edges(extra: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Panel edges [rad] from QUAD_PSI_MIN to pi, with the angles ``extra`` added."""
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


def gauss_nodes(edges: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Nodes and weights of composite Gauss-Legendre on the panels ``edges``."""
    lo, hi = edges[:-1, None], edges[1:, None]
    half = 0.5 * (hi - lo)
    nodes = (lo + half * (1.0 + GL_X[None, :])).ravel()
    weights = (half * GL_W[None, :]).ravel()
    return nodes, weights
