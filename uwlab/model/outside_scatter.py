"""The all-orders model's scattered irradiance on surfaces beyond the view.

The blur of the all-orders model (:mod:`uwlab.model.multiple`) needs the irradiance of
light scattered on the way to the surface (E_sc) at every blur cell outside the image; it
is smooth over a surface, so it is evaluated on a lattice of a quarter of the in-view
points and interpolated.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from uwlab.model import components as comp
from uwlab.model.components import Quadrature
from uwlab.model.tables import LightTable
from uwlab.optics.water import Water


def scatter_irradiance_along(
    rays: NDArray[np.float64],
    t: NDArray[np.float64],
    normals: NDArray[np.float64],
    water: Water,
    lights: LightTable,
    quad: Quadrature,
) -> NDArray[np.float64]:
    """E_sc (M, C) at the surface points ``rays * t`` (the blur's cells beyond the view).

    E_sc is smooth over a surface, as for the pixels (:func:`comp.scatter_irradiance`): it
    is evaluated at about ``quad.isc_points / 4`` of the points (as in view,
    :attr:`uwlab.model.multiple.AllOrdersAssembly.scatter_irradiance`), one per cell of a square
    lattice in the rays' equidistant (angle) coordinates, and interpolated between
    the four nearest (inverse squared distance); ``isc_points = 0`` evaluates every point.
    """
    pts = rays * t[:, None]
    m = rays.shape[0]
    n_eval = quad.isc_points // 4 if quad.isc_points > 0 else 0
    if n_eval <= 0 or m <= 2 * n_eval:
        return comp.scatter_irradiance_points(pts, normals, water, lights, quad=quad)
    theta = np.arccos(np.clip(rays[:, 2], -1.0, 1.0))
    rho = np.hypot(rays[:, 0], rays[:, 1])
    xy = rays[:, :2] * (theta / np.where(rho > 0, rho, 1.0))[:, None]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    cell = float(np.sqrt(np.prod(np.maximum(hi - lo, 1e-9)) / n_eval))
    key = np.floor((xy - lo) / cell).astype(np.int64)
    _, pick = np.unique(key[:, 0] * (key[:, 1].max() + 1) + key[:, 1], return_index=True)
    e = comp.scatter_irradiance_points(pts[pick], normals[pick], water, lights, quad=quad)
    # inverse-distance weights of the 4 nearest evaluated points (a triangulation's point
    # location is slow beyond the hull of these annular point sets)
    dist, idx = cKDTree(xy[pick]).query(xy, k=min(4, pick.size))
    dist, idx = np.atleast_2d(dist.T).T, np.atleast_2d(idx.T).T
    wgt = 1.0 / np.maximum(dist, 1e-12) ** 2
    exact = dist[:, 0] < 1e-12
    wgt[exact] = 0.0
    wgt[exact, 0] = 1.0
    wgt /= wgt.sum(axis=1, keepdims=True)
    return np.asarray(np.einsum("mk,mkc->mc", wgt, e[idx]), dtype=np.float64)
