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
orders). The field is smooth over the image: it is evaluated along a coarse grid of rays,
as a function of the range, and interpolated (:func:`double_backscatter`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uwlab.model import kernels
from uwlab.model.components import Quadrature
from uwlab.model.geometry import Geometry
from uwlab.model.tables import LightTable
from uwlab.optics.phase import PhaseTable
from uwlab.optics.water import Water

#: directions of the inner sphere quadrature (a spherical Fibonacci lattice)
N_DIRECTIONS = 384
#: optical-depth panel edges (in units of 1 / min c) of the outer integral along the ray
PANEL_EDGES = (0.0, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 9.0, 12.0)
#: Gauss-Legendre nodes per panel of the outer integral
PANEL_NODES = 2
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


def _source(
    x: NDArray[np.float64],
    d_cam: NDArray[np.float64],
    occluder: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    water: Water,
    lights: LightTable,
    pt: PhaseTable,
    quad: Quadrature,
    n_directions: int,
    turn: float,
) -> NDArray[np.float64]:
    """int_{4 pi} p1(d . d_cam) L1(x, d) dOmega (C,): the once-scattered radiance arriving
    at ``x`` from every direction d (the airlight of the ray from x along d, lamps moved
    by -x, up to the ``occluder`` plane (point, normal) or to infinity), weighted by the
    phase function of the turn towards the camera."""
    omega = fibonacci_sphere(n_directions, turn=turn)
    if occluder is None:
        s_max = np.full(n_directions, np.inf)
    else:
        s_max = _tangent_range(x, omega, occluder[0], occluder[1])
    bx, bw = np.polynomial.legendre.leggauss(quad.bs_nodes)
    l1 = kernels.backscatter_rays(
        np.ascontiguousarray(omega),
        np.ascontiguousarray(s_max),
        np.asarray(water.scattering, dtype=np.float64)[None, :],  # one water (W = 1)
        np.asarray(water.extinction, dtype=np.float64)[None, :],
        np.ascontiguousarray(lights.position - x[None, :]),
        lights.axis,
        lights.intensity,
        lights.profile,
        lights.support,
        lights.kink,
        pt.log_psi0,
        pt.dlog,
        pt.log_p[None, :],
        bx,
        bw,
        quad.bs_max_width,
    )[:, 0]  # (M, C): light arriving at x from the side of omega, travelling along -omega
    psi = np.arccos(np.clip(omega @ d_cam, -1.0, 1.0))
    p = np.asarray(water.phase.at_angle(psi), dtype=np.float64)
    return np.asarray((4.0 * np.pi / n_directions) * (p @ l1), dtype=np.float64)


def cumulative_double_backscatter(
    d_cam: NDArray[np.float64],
    t_surface: float,
    t_end: float,
    occluder: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    water: Water,
    lights: LightTable,
    *,
    quad: Quadrature | None = None,
    n_directions: int = N_DIRECTIONS,
    seed: int = 0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """L2 along the camera ray ``d_cam`` integrated from 0 to each panel edge.

    The panels are :data:`PANEL_EDGES` (optical depth of the clearest channel) up to
    ``t_end``, plus ``t_surface`` (the ray's own surface; inf: open water) as an edge;
    before ``t_surface`` the once-scattered light comes from the volume in front of the
    ``occluder`` plane, beyond it from all around.

    Returns
    -------
    edges : (E,) ndarray
        Ranges [m], 0 first.
    cum : (E, C) ndarray
        int_0^edge of b1 exp(-c2 t) int p1 L1 dOmega dt [W m^-2 sr^-1].
    """
    quad = Quadrature() if quad is None else quad
    b = np.asarray(water.scattering, dtype=np.float64)
    c = np.asarray(water.extinction, dtype=np.float64)
    unit = 1.0 / max(float(np.min(c)), 1e-6)
    t_end = min(t_end, PANEL_EDGES[-1] * unit)
    cut = [e * unit for e in PANEL_EDGES if e * unit < t_end] + [t_end]
    if np.isfinite(t_surface) and 0.0 < t_surface < t_end:
        cut.append(t_surface)
    edges = np.unique(np.asarray(cut, dtype=np.float64))
    cum = np.zeros((edges.size, water.n_channels))
    if lights.n_lights == 0 or not np.any(b > 0):
        return edges, cum
    pt = PhaseTable.log_uniform(water.phase)
    gx, gw = np.polynomial.legendre.leggauss(PANEL_NODES)
    k = 0
    for e in range(edges.size - 1):
        lo, hi = edges[e], edges[e + 1]
        half = 0.5 * (hi - lo)
        acc = np.zeros(water.n_channels)
        for q in range(PANEL_NODES):
            t = lo + half * (1.0 + gx[q])
            occ = occluder if t < t_surface else None
            src = _source(
                t * d_cam, d_cam, occ, water, lights, pt, quad, n_directions, 2.399963 * (seed + k)
            )
            acc += half * gw[q] * b * np.exp(-c * t) * src
            k += 1
        cum[e + 1] = cum[e] + acc
    return edges, cum


def double_backscatter(
    geom: Geometry, water: Water, *, quad: Quadrature | None = None
) -> NDArray[np.float64]:
    """L2 (N, C) of every pixel.

    The field is smooth over the image except for its growth with the range: it is
    evaluated along a coarse grid of rays, about :data:`GRID_ACROSS` across the image
    (each ray's integral up to every panel edge, :func:`cumulative_double_backscatter`,
    as far as the farthest pixel it serves), and each pixel takes the bilinear mean of
    its four grid rays' integrals up to its own range (linear in the range within a
    panel). No pixel is evaluated on its own, so the cost is the grid's on planes, depth
    maps and open water alike.
    """
    quad = Quadrature() if quad is None else quad
    h, w = geom.shape
    nc = water.n_channels
    step = max(1, int(np.ceil(max(h, w) / (GRID_ACROSS - 1))))
    gy = np.unique(np.arange(0, h + step - 1, step).clip(max=h - 1))
    gxs = np.unique(np.arange(0, w + step - 1, step).clip(max=w - 1))
    yy = np.interp(np.arange(h), gy, np.arange(gy.size))
    xx = np.interp(np.arange(w), gxs, np.arange(gxs.size))
    y0 = np.minimum(np.floor(yy).astype(int), max(gy.size - 2, 0))
    x0 = np.minimum(np.floor(xx).astype(int), max(gxs.size - 2, 0))
    fy, fx = yy - y0, xx - x0
    rng = np.where(geom.valid, geom.range, np.inf).reshape(h, w)
    corners = []  # (grid row, grid column, weight (H, W))
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            ky = np.minimum(y0 + dy, gy.size - 1)
            kx = np.minimum(x0 + dx, gxs.size - 1)
            corners.append((ky[:, None], kx[None, :], wy[:, None] * wx[None, :]))
    out = np.zeros((h, w, nc))
    for i in range(gy.size):
        for j in range(gxs.size):
            served = np.zeros((h, w), dtype=bool)
            for ky, kx, wgt in corners:
                served |= (ky == i) & (kx == j) & (wgt > 0)
            if not np.any(served):
                continue
            flat = int(gy[i] * w + gxs[j])
            t_k = float(rng[gy[i], gxs[j]])
            t_far = float(np.max(rng[served]))
            occ = (geom.points[flat], geom.hit.normal[flat]) if np.isfinite(t_k) else None
            edges, cum = cumulative_double_backscatter(
                geom.rays[flat],
                t_k,
                t_far,
                occ,
                water,
                geom.lights,
                quad=quad,
                seed=flat,
            )
            for ky, kx, wgt in corners:
                sel = (ky == i) & (kx == j) & (wgt > 0)
                if not np.any(sel):
                    continue
                t_pix = np.minimum(rng[sel], edges[-1])
                for ch in range(nc):
                    out[..., ch][sel] += wgt[sel] * np.interp(t_pix, edges, cum[:, ch])
    return out.reshape(h * w, nc)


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
    """L2 (N, C) along camera rays ``dirs`` (N, 3) up to ``tmax`` (N,) (inf: open water),
    each evaluated on its own; ``points``/``normals`` (N, 3): the surface point each ray
    meets and its normal (the once-scattered light comes from the volume in front of
    that tangent plane; ignored where ``tmax`` is inf)."""
    out = np.zeros((dirs.shape[0], water.n_channels))
    for i in range(dirs.shape[0]):
        t = float(tmax[i])
        occ = (points[i], normals[i]) if np.isfinite(t) else None
        edges, cum = cumulative_double_backscatter(
            dirs[i], t, t, occ, water, lights, quad=quad, n_directions=n_directions, seed=i
        )
        out[i] = cum[-1]
    return out


__all__ = [
    "cumulative_double_backscatter",
    "double_backscatter",
    "double_backscatter_rays",
    "fibonacci_sphere",
]
