"""The second wide-angle scattering of the volume light (issue 10, ADR 0006 step 5).

The all-orders model's backscatter had one wide-angle scattering, b1 p1, with the orders
beyond it in the similarity closure c2 (ADR 0006): light scattered at a wide angle was
kept going the lamp's way (share kappa g1) or lost. Along long lines of sight most of the
volume light the camera sees has scattered at wide angles twice: out of the lamps' beams
sideways, and back into the line of sight (reftrace's tag 5, double backscatter). The
closure cannot send that light back: it was 10 % short of reftrace's orders beyond the
first in open water and 20 % short at camera ranges c D > 4.

Here that order is explicit. At nodes x along a camera ray, the once-scattered radiance
arriving from every direction d is the single-scattering airlight of the ray from x
along d (:func:`uwlab.model.components.backscatter_rays` with the lamps moved by -x, up
to the surface's tangent plane), and

    L2 = int_0^T b1 exp(-c2 t) int_{4 pi} p1(d . d_cam) L1(x(t), d) dOmega dt.

The once-scattered legs are attenuated by c2 (the closure of the third and higher
orders). The field is smooth over the image: it is evaluated on a coarse grid of pixels
and interpolated (:func:`~uwlab.model.components.interpolate_smooth`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from uwlab.model import kernels
from uwlab.model.components import Quadrature, interpolate_smooth
from uwlab.model.geometry import Geometry
from uwlab.model.tables import LightTable
from uwlab.optics.phase import PhaseTable
from uwlab.optics.water import Water

#: directions of the inner sphere quadrature (a spherical Fibonacci lattice)
N_DIRECTIONS = 384
#: optical-depth panel edges (in units of 1 / min c) of the outer integral along the ray
PANEL_EDGES = (0.0, 0.1, 0.3, 0.7, 1.5, 3.0, 6.0, 12.0)
#: Gauss-Legendre nodes per panel of the outer integral
PANEL_NODES = 4
#: coarse grid of the field over the image: about this many grid pixels across
GRID_ACROSS = 9


def fibonacci_sphere(n: int, turn: float = 0.0) -> NDArray[np.float64]:
    """``n`` unit vectors (n, 3) of a spherical Fibonacci lattice (equal areas 4 pi / n),
    rotated by ``turn`` [rad] about the z axis."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i + turn
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _tangent_range(
    x: NDArray[np.float64],
    dirs: NDArray[np.float64],
    p: NDArray[np.float64],
    n: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Distance from ``x`` along ``dirs`` (M, 3) to the plane through ``p`` with normal
    ``n`` (inf where the ray leaves it)."""
    den = dirs @ n
    num = float((p - x) @ n)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den
    return np.where((den * np.sign(num) > 1e-12) & (t > 0), t, np.inf)


def double_backscatter_rays(
    dirs: NDArray[np.float64],
    tmax: NDArray[np.float64],
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    water: Water,
    lights: LightTable,
    *,
    quad: Quadrature | None = None,
    n_directions: int = N_DIRECTIONS,
) -> NDArray[np.float64]:
    """L2 (N, C) along camera rays ``dirs`` (N, 3) up to ``tmax`` (N,) (inf: open water).

    ``points``/``normals`` (N, 3): the surface point each ray meets and its normal (the
    once-scattered light is taken from the volume in front of that tangent plane; ignored
    where ``tmax`` is inf). ``water``: b1, p1 and the extinction of the scattered legs.
    """
    quad = Quadrature() if quad is None else quad
    n, nc = dirs.shape[0], water.n_channels
    out = np.zeros((n, nc))
    b = np.asarray(water.scattering, dtype=np.float64)
    c = np.asarray(water.extinction, dtype=np.float64)
    if lights.n_lights == 0 or n == 0 or not np.any(b > 0):
        return out
    pt = PhaseTable.log_uniform(water.phase)
    bx, bw = np.polynomial.legendre.leggauss(quad.bs_nodes)
    gx, gw = np.polynomial.legendre.leggauss(PANEL_NODES)
    unit = 1.0 / max(float(np.min(c)), 1e-6)
    for i in range(n):
        d_cam = dirs[i]
        t_end = min(float(tmax[i]), PANEL_EDGES[-1] * unit)
        edges = np.array([e * unit for e in PANEL_EDGES if e * unit < t_end] + [t_end])
        lo, hi = edges[:-1, None], edges[1:, None]
        half = 0.5 * (hi - lo)
        ts = (lo + half * (1.0 + gx[None, :])).ravel()
        ws = (half * gw[None, :]).ravel()
        acc = np.zeros(nc)
        for j, (t, wt) in enumerate(zip(ts, ws, strict=True)):
            x = t * d_cam
            omega = fibonacci_sphere(n_directions, turn=2.399963 * (i * ts.size + j))
            if np.isfinite(tmax[i]):
                s_max = _tangent_range(x, omega, points[i], normals[i])
            else:
                s_max = np.full(n_directions, np.inf)
            moved = replace(lights, position=lights.position - x[None, :])
            l1 = kernels.backscatter_rays(
                np.ascontiguousarray(omega),
                np.ascontiguousarray(s_max),
                b,
                c,
                moved.position,
                moved.axis,
                moved.intensity,
                moved.profile,
                moved.support,
                moved.kink,
                pt.log_psi0,
                pt.dlog,
                pt.log_p,
                bx,
                bw,
                quad.bs_max_width,
            )  # (M, C): light arriving at x from -omega's side, travelling along -omega
            psi = np.arccos(np.clip(omega @ d_cam, -1.0, 1.0))
            p = np.asarray(water.phase.at_angle(psi), dtype=np.float64)
            src = (4.0 * np.pi / n_directions) * (p @ l1)  # int p1 L1 dOmega, (C,)
            acc += wt * b * np.exp(-c * t) * src
        out[i] = acc
    return out


def double_backscatter(
    geom: Geometry, water: Water, *, quad: Quadrature | None = None
) -> NDArray[np.float64]:
    """L2 (N, C) of every pixel, from a coarse grid of about :data:`GRID_ACROSS` pixels
    across the image, interpolated (evaluated directly where the range jumps)."""
    quad = Quadrature() if quad is None else quad
    h, w = geom.shape
    step = max(1, int(np.ceil(max(h, w) / (GRID_ACROSS - 1))))
    pts = np.where(geom.valid[:, None], geom.points, 0.0)
    nrm = geom.hit.normal

    def evaluate(idx: NDArray[np.intp]) -> NDArray[np.float64]:
        return double_backscatter_rays(
            geom.rays[idx], geom.range[idx], pts[idx], nrm[idx], water, geom.lights, quad=quad
        )

    return interpolate_smooth(
        geom, step, evaluate, water.n_channels, surface_only=False, range_tol=0.25
    )


__all__ = ["double_backscatter", "double_backscatter_rays", "fibonacci_sphere"]
