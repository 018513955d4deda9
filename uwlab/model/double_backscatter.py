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
along d (the integral of :func:`uwlab.model.kernels.backscatter_rays`, lamps moved by -x,
up to the surface's tangent plane), and

    L2 = int_0^T b1 exp(-c2 t) int_{4 pi} p1(d . d_cam) L1(x(t), d) dOmega dt.

The once-scattered legs are attenuated by c2 (the closure of the third and higher
orders). The field is smooth over the image: it is evaluated along a coarse grid of rays,
as a function of the range, and interpolated (:func:`double_backscatter`).

Cost: every node of every grid ray and every direction are one compiled, parallel pass
(:func:`_second_scattering`). The airlight of each direction needs no panels graded
towards small scattering angles (the kernels' single scattering grades them for the
forward peak; p1 is flat below psi_c) and :data:`INNER_NODES` Gauss-Legendre nodes per
panel of at most :data:`INNER_MAX_WIDTH`. The result is linear in b1 twice (once per
wide-angle scattering) at fixed c2 and phase: every node, direction and panel depends
on c, the geometry and the lamps only.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

from uwlab.model.components import Quadrature
from uwlab.model.geometry import Geometry
from uwlab.model.kernels import HALF_PI, airlight_edges, airlight_node, phase_at
from uwlab.model.tables import LightTable
from uwlab.optics.phase import PhaseTable
from uwlab.optics.water import Water

#: directions of the inner sphere quadrature (a spherical Fibonacci lattice, turned
#: about z by a different angle at every node)
N_DIRECTIONS = 384
#: optical-depth panel edges (in units of 1 / min c) of the outer integral along the ray
PANEL_EDGES = (0.0, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 9.0, 12.0)
#: Gauss-Legendre nodes per panel of the outer integral
PANEL_NODES = 2
#: coarse grid of the field over the image: about this many grid pixels across
GRID_ACROSS = 9
#: Gauss-Legendre nodes per panel of each direction's airlight, panels split at the
#: lamps' cones and at most :data:`INNER_MAX_WIDTH` wide in the angle phi (times
#: ``quad.bs_max_width`` / 0.7: narrower with ``quality = "exact"``); 2 nodes on 1.2 rad
#: give the field of 5 on 0.7 to 0.03 % of the image (p90, four scenes)
INNER_NODES = 2
INNER_MAX_WIDTH = 1.2
#: golden angle [rad]: the lattice's turn from one node to the next
_TURN = 2.399963


def fibonacci_sphere(n: int, turn: float = 0.0) -> NDArray[np.float64]:
    """``n`` unit vectors (n, 3) of a spherical Fibonacci lattice (equal areas 4 pi / n),
    rotated by ``turn`` [rad] about the z axis."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i + turn
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@nb.njit(parallel=True, cache=True)
def _second_scattering(  # type: ignore[no-untyped-def]
    x,
    dcam,
    occ_p,
    occ_n,
    occ_on,
    turn,
    n_dir,
    b,
    c,
    lpos,
    laxis,
    lint,
    lprof,
    lsupport,
    lkink,
    lp0,
    dl,
    logp,
    gx,
    gw,
    max_width,
):
    """int_{4 pi} p1(d . dcam) L1(x, d) dOmega (P, C) at points ``x`` (P, 3).

    L1(x, d): the single-scattering airlight of the ray from x along d (lamps ``lpos``
    moved by -x) up to the plane (``occ_p``, ``occ_n``) where ``occ_on``, else to
    infinity; the same phi substitution and cone splits as
    :func:`uwlab.model.kernels.backscatter_rays`, without its grading towards small
    scattering angles. Directions: the Fibonacci lattice of ``n_dir`` points turned by
    ``turn[p]`` about z (:func:`fibonacci_sphere`); ``b``, ``c`` (C,), ``logp`` the log
    table of p1.
    """
    n = x.shape[0]
    nc = b.size
    nk = lpos.shape[0]
    ng = gx.size
    out = np.zeros((n, nc))
    golden = math.pi * (3.0 - math.sqrt(5.0))
    dw = 4.0 * math.pi / n_dir
    for i in nb.prange(n):
        brk = np.empty(64)
        phis = np.empty(80)
        d = np.empty(3)
        xi = np.empty(3)
        acc = np.zeros(nc)
        tot = np.zeros(nc)
        for j in range(n_dir):
            z = 1.0 - 2.0 * (j + 0.5) / n_dir
            r = math.sqrt(max(1.0 - z * z, 0.0))
            az = golden * (j + 0.5) + turn[i]
            d[0] = r * math.cos(az)
            d[1] = r * math.sin(az)
            d[2] = z
            cam = d[0] * dcam[i, 0] + d[1] * dcam[i, 1] + d[2] * dcam[i, 2]
            if cam > 1.0:
                cam = 1.0
            elif cam < -1.0:
                cam = -1.0
            pcam = phase_at(math.acos(cam), lp0, dl, logp)
            T = math.inf
            if occ_on[i]:
                den = d[0] * occ_n[i, 0] + d[1] * occ_n[i, 1] + d[2] * occ_n[i, 2]
                num = (
                    (occ_p[i, 0] - x[i, 0]) * occ_n[i, 0]
                    + (occ_p[i, 1] - x[i, 1]) * occ_n[i, 1]
                    + (occ_p[i, 2] - x[i, 2]) * occ_n[i, 2]
                )
                sg = 1.0 if num > 0 else (-1.0 if num < 0 else 0.0)
                if den * sg > 1e-12 and den != 0.0:
                    tt = num / den
                    if tt > 0:
                        T = tt
            for ch in range(nc):
                acc[ch] = 0.0
            for k in range(nk):
                xi[0] = lpos[k, 0] - x[i, 0]
                xi[1] = lpos[k, 1] - x[i, 1]
                xi[2] = lpos[k, 2] - x[i, 2]
                ax = laxis[k]
                m, ts, h, _ = airlight_edges(d, xi, ax, T, lsupport[k], lkink[k], brk, phis)
                edges = np.sort(phis[:m])
                for e in range(m - 1):
                    a0 = edges[e]
                    a1 = edges[e + 1]
                    if a1 - a0 <= 1e-15:
                        continue
                    nsub = int(math.ceil((a1 - a0) / max_width))
                    wsub = (a1 - a0) / nsub
                    half = 0.5 * wsub
                    for sidx in range(nsub):
                        mid = a0 + sidx * wsub + half
                        for q in range(ng):
                            phi = mid + half * gx[q]
                            t, s, rel = airlight_node(phi, ts, h, d, xi, ax, lprof[k])
                            if rel <= 0.0:
                                continue
                            base = half * gw[q] * rel / h * phase_at(phi + HALF_PI, lp0, dl, logp)
                            for ch in range(nc):
                                acc[ch] += base * lint[k, ch] * math.exp(-c[ch] * (s + t))
            for ch in range(nc):
                tot[ch] += pcam * acc[ch]
        for ch in range(nc):
            out[i, ch] = dw * b[ch] * tot[ch]
    return out


def _panels(
    t_surface: float, t_end: float, c: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Panel edges (E,) of one camera ray up to ``t_end`` (:data:`PANEL_EDGES` in units of
    1 / min c, plus ``t_surface`` as an edge) and its outer nodes (t, weight) ((E-1) *
    PANEL_NODES each, panel by panel)."""
    unit = 1.0 / max(float(np.min(c)), 1e-6)
    t_end = min(t_end, PANEL_EDGES[-1] * unit)
    cut = [e * unit for e in PANEL_EDGES if e * unit < t_end] + [t_end]
    if np.isfinite(t_surface) and 0.0 < t_surface < t_end:
        cut.append(t_surface)
    edges = np.unique(np.asarray(cut, dtype=np.float64))
    gx, gw = np.polynomial.legendre.leggauss(PANEL_NODES)
    half = 0.5 * np.diff(edges)
    t = (edges[:-1] + half)[:, None] + half[:, None] * gx[None, :]
    return edges, t.reshape(-1), (half[:, None] * gw[None, :]).reshape(-1)


def _rays_cumulative(
    d_cam: NDArray[np.float64],
    t_surface: NDArray[np.float64],
    t_end: NDArray[np.float64],
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    water: Water,
    lights: LightTable,
    quad: Quadrature,
    n_directions: int,
    seeds: NDArray[np.int64],
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """(edges, cum) of :func:`cumulative_double_backscatter` for R rays at once: every
    node of every ray in one call of the compiled kernel."""
    b = np.asarray(water.scattering, dtype=np.float64)
    c = np.asarray(water.extinction, dtype=np.float64)
    nc = water.n_channels
    panels = [_panels(float(ts), float(te), c) for ts, te in zip(t_surface, t_end, strict=True)]
    if lights.n_lights == 0 or not np.any(b > 0):
        return [(e, np.zeros((e.size, nc))) for e, _, _ in panels]
    counts = np.array([t.size for _, t, _ in panels])
    ray = np.repeat(np.arange(len(panels)), counts)
    t = np.concatenate([t for _, t, _ in panels]) if panels else np.zeros(0)
    wt = np.concatenate([w for _, _, w in panels]) if panels else np.zeros(0)
    k = np.concatenate([np.arange(n) for n in counts]) if panels else np.zeros(0, dtype=int)
    turn = _TURN * (seeds[ray] + k).astype(np.float64)
    # in front of the ray's own surface: its tangent plane
    occ_on = (t < t_surface[ray]) & np.isfinite(t_surface[ray])
    pt = PhaseTable.log_uniform(water.phase)
    gx, gw = np.polynomial.legendre.leggauss(INNER_NODES)
    src = _second_scattering(
        np.ascontiguousarray(t[:, None] * d_cam[ray]),
        np.ascontiguousarray(d_cam[ray]),
        np.ascontiguousarray(points[ray]),
        np.ascontiguousarray(normals[ray]),
        np.ascontiguousarray(occ_on),
        np.ascontiguousarray(turn),
        int(n_directions),
        b,
        c,
        lights.position,
        lights.axis,
        lights.intensity,
        lights.profile,
        lights.support,
        lights.kink,
        pt.log_psi0,
        pt.dlog,
        pt.log_p,
        gx,
        gw,
        INNER_MAX_WIDTH * quad.bs_max_width / 0.7,
    )
    contrib = (wt[:, None] * b[None, :]) * np.exp(-c[None, :] * t[:, None]) * src
    out = []
    start = 0
    for edges, tt, _ in panels:
        part = contrib[start : start + tt.size].reshape(edges.size - 1, PANEL_NODES, nc)
        cum = np.zeros((edges.size, nc))
        cum[1:] = np.cumsum(part.sum(axis=1), axis=0)
        out.append((edges, cum))
        start += tt.size
    return out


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
    if occluder is None:  # a zero normal: no plane stops the once-scattered light
        p = n = np.zeros(3)
    else:
        p, n = (np.asarray(v, dtype=np.float64) for v in occluder)
    return _rays_cumulative(
        np.asarray(d_cam, dtype=np.float64)[None, :],
        np.array([t_surface], dtype=np.float64),
        np.array([t_end], dtype=np.float64),
        p[None, :],
        n[None, :],
        water,
        lights,
        quad,
        n_directions,
        np.array([seed], dtype=np.int64),
    )[0]


@nb.njit(parallel=True, cache=True)
def _interpolate(idx, wgt, rng, edges, cum, n_edges, out):  # type: ignore[no-untyped-def]
    """out[p] += sum over corners q of wgt[q, p] * cum[idx[q, p]] interpolated linearly
    in the range at min(rng[p], the ray's last edge)."""
    nq, n = idx.shape
    nc = cum.shape[2]
    for p in nb.prange(n):
        for q in range(nq):
            w = wgt[q, p]
            if w <= 0.0:
                continue
            g = idx[q, p]
            ne = n_edges[g]
            t = min(rng[p], edges[g, ne - 1])
            e = 0
            while e < ne - 2 and edges[g, e + 1] < t:
                e += 1
            lo, hi = edges[g, e], edges[g, e + 1]
            f = (t - lo) / (hi - lo) if hi > lo else 1.0
            f = min(max(f, 0.0), 1.0)
            for ch in range(nc):
                out[p, ch] += w * ((1.0 - f) * cum[g, e, ch] + f * cum[g, e + 1, ch])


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
    idx, wgt = [], []  # per corner: grid ray of each pixel (H * W,), its weight
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            ky = np.minimum(y0 + dy, gy.size - 1)
            kx = np.minimum(x0 + dx, gxs.size - 1)
            idx.append((ky[:, None] * gxs.size + kx[None, :]).reshape(-1))
            wgt.append((wy[:, None] * wx[None, :]).reshape(-1))
    idx_a, wgt_a = np.stack(idx), np.stack(wgt)
    n_grid = gy.size * gxs.size
    t_far = np.full(n_grid, -np.inf)
    flat_rng = rng.reshape(-1)
    for q in range(4):
        sel = wgt_a[q] > 0
        np.maximum.at(t_far, idx_a[q][sel], flat_rng[sel])
    served = np.nonzero(t_far > -np.inf)[0]
    flat = (gy[served // gxs.size] * w + gxs[served % gxs.size]).astype(np.int64)
    t_k = flat_rng[flat]
    found = np.isfinite(t_k)
    res = _rays_cumulative(
        np.ascontiguousarray(geom.rays[flat]),
        np.where(found, t_k, np.inf),
        t_far[served],
        np.where(found[:, None], geom.points[flat], 0.0),
        np.where(found[:, None], geom.hit.normal[flat], 0.0),
        water,
        geom.lights,
        quad,
        N_DIRECTIONS,
        flat,
    )
    n_e = max((e.size for e, _ in res), default=1)
    edges = np.zeros((n_grid, n_e))
    cum = np.zeros((n_grid, n_e, nc))
    n_edges = np.ones(n_grid, dtype=np.int64)
    for g, (e, cu) in zip(served, res, strict=True):
        edges[g, : e.size], cum[g, : e.size], n_edges[g] = e, cu, e.size
    out = np.zeros((h * w, nc))
    _interpolate(idx_a, wgt_a, flat_rng, edges, cum, n_edges, out)
    return out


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
    quad = Quadrature() if quad is None else quad
    tmax = np.asarray(tmax, dtype=np.float64)
    res = _rays_cumulative(
        np.asarray(dirs, dtype=np.float64),
        tmax,
        tmax,
        np.where(np.isfinite(tmax)[:, None], points, 0.0),
        np.where(np.isfinite(tmax)[:, None], normals, 0.0),
        water,
        lights,
        quad,
        n_directions,
        np.arange(tmax.size, dtype=np.int64),
    )
    if not res:
        return np.zeros((0, water.n_channels))
    return np.stack([cum[-1] for _, cum in res])


__all__ = [
    "cumulative_double_backscatter",
    "double_backscatter",
    "double_backscatter_rays",
    "fibonacci_sphere",
]
