"""The four components of model.md on precomputed geometry, per channel.

Everything here is a function of (geometry, water): nothing is re-traced, so the
calibration fit can call these for many waters on one geometry.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uwlab.model import kernels
from uwlab.model.geometry import Geometry, light_geometry
from uwlab.model.tables import LightTable
from uwlab.optics.phase import PhaseTable
from uwlab.optics.water import Water


@dataclass(frozen=True)
class Quadrature:
    """Node counts of the quadratures; ``fast`` is the default, ``exact`` the reference."""

    bs_nodes: int = 5  # Gauss-Legendre nodes per backscatter panel
    bs_max_width: float = 0.7  # widest backscatter panel in phi [rad]
    bs_step: int = 3  # backscatter evaluated every bs_step pixels, interpolated between
    isc_nodes: int = 3  # Gauss-Legendre nodes per illumination-scatter panel
    isc_phi: int = 10  # azimuths of the illumination-scatter directions
    isc_psi_ratio: float = 3.5  # growth of the graded psi panels
    isc_points: int = 300  # surface points of E_sc's first grid (then refined, interpolated)
    isc_tol: float = 2e-3  # relative interpolation error at which E_sc's grid stops refining

    @classmethod
    def named(cls, quality: str) -> Quadrature:
        if quality == "fast":
            return cls()
        if quality == "exact":
            return cls(
                bs_nodes=16,
                bs_max_width=0.2,
                bs_step=1,
                isc_nodes=6,
                isc_phi=24,
                isc_psi_ratio=2.0,
                isc_points=0,
            )
        raise ValueError(f"quality must be 'fast' or 'exact', got {quality!r}")


GAMMA_EDGES = np.array(
    [
        0.0,
        1e-4,
        3e-4,
        1e-3,
        3e-3,
        0.01,
        0.03,
        0.1,
        0.2,
        0.35,
        0.5,
        0.75,
        1.0,
        1.3,
        np.pi / 2,
        1.9,
        2.3,
        2.7,
        np.pi,
    ]
)


def direct_gain(geom: Geometry, water: Water) -> NDArray[np.float64]:
    """Diagonal of Gamma_dir (N, C): E / pi * exp(-c D); 0 where no surface."""
    c = water.extinction
    e = geom.irradiance(c)
    d = np.where(geom.valid, geom.range, 0.0)
    g = e / np.pi * np.exp(-d[:, None] * c[None, :])
    g[~geom.valid] = 0.0
    return g


def emission_direct(geom: Geometry, water: Water) -> NDArray[np.float64]:
    """Attenuated radiance of emissive surfaces, L_e exp(-c D) (N, C)."""
    c = water.extinction
    d = np.where(geom.valid, geom.range, 0.0)
    out = geom.hit.emission * np.exp(-d[:, None] * c[None, :])
    out[~geom.valid] = 0.0
    return out


def backscatter_rays(
    dirs: NDArray[np.float64],
    tmax: NDArray[np.float64],
    water: Water,
    lights: LightTable,
    *,
    quad: Quadrature = Quadrature(),
) -> NDArray[np.float64]:
    """Backscatter radiance (N, C) along rays from the pinhole up to range ``tmax`` (inf ok)."""
    return backscatter_rays_waters(dirs, tmax, [water], lights, quad=quad)[:, 0]


def backscatter_rays_waters(
    dirs: NDArray[np.float64],
    tmax: NDArray[np.float64],
    waters: Sequence[Water],
    lights: LightTable,
    *,
    quad: Quadrature = Quadrature(),
) -> NDArray[np.float64]:
    """Backscatter (N, W, C) of each of ``waters`` (the same channels) along the same rays,
    in one pass of the quadrature (the second water costs about half the first)."""
    nc = waters[0].n_channels
    if any(w.n_channels != nc for w in waters):
        raise ValueError("the waters must have the same channels")
    out = np.zeros((dirs.shape[0], len(waters), nc))
    live = [i for i, w in enumerate(waters) if np.any(w.scattering > 0)]
    if lights.n_lights == 0 or dirs.shape[0] == 0 or not live:
        return out
    tables = [PhaseTable.log_uniform(waters[i].phase) for i in live]
    gx, gw = np.polynomial.legendre.leggauss(quad.bs_nodes)
    out[:, live] = kernels.backscatter_rays(
        np.ascontiguousarray(dirs, dtype=np.float64),
        np.ascontiguousarray(tmax, dtype=np.float64),
        np.stack([np.asarray(waters[i].scattering, dtype=np.float64) for i in live]),
        np.stack([np.asarray(waters[i].extinction, dtype=np.float64) for i in live]),
        lights.position,
        lights.axis,
        lights.intensity,
        lights.profile,
        lights.support,
        lights.kink,
        tables[0].log_psi0,
        tables[0].dlog,
        np.stack([t.log_p for t in tables]),
        gx,
        gw,
        quad.bs_max_width,
    )
    return out


def backscatter(
    geom: Geometry, water: Water, *, quad: Quadrature = Quadrature()
) -> NDArray[np.float64]:
    """Backscatter (N, C) of every pixel's centre ray, up to its surface (or to infinity).

    Smooth wherever the range is: evaluated every ``quad.bs_step`` pixels and interpolated
    (:func:`interpolate_smooth`), directly at range discontinuities.
    """
    return backscatter_waters(geom, [water], quad=quad)[0]


def backscatter_waters(
    geom: Geometry, waters: Sequence[Water], *, quad: Quadrature = Quadrature()
) -> list[NDArray[np.float64]]:
    """:func:`backscatter` of each of ``waters``, in one pass on the same pixels (the grid
    and the pixels evaluated directly depend on the geometry only: each is what it is
    alone)."""
    nw, nc = len(waters), waters[0].n_channels

    def evaluate(idx: NDArray[np.intp]) -> NDArray[np.float64]:
        e = backscatter_rays_waters(geom.rays[idx], geom.range[idx], waters, geom.lights, quad=quad)
        return e.reshape(idx.size, nw * nc)

    if quad.bs_step <= 1:
        out = evaluate(np.arange(geom.n_pixels))
    else:
        out = interpolate_smooth(
            geom, quad.bs_step, evaluate, nw * nc, surface_only=False, range_tol=0.01
        )
    return [np.ascontiguousarray(out[:, i * nc : (i + 1) * nc]) for i in range(nw)]


def scatter_irradiance_points(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    water: Water,
    lights: LightTable,
    *,
    quad: Quadrature = Quadrature(),
) -> NDArray[np.float64]:
    """E_sc (N, C) [W/m^2]: irradiance at surface points from light scattered once in the water."""
    return scatter_irradiance_points_waters(points, normals, [water], lights, quad=quad)[:, 0]


def scatter_irradiance_points_waters(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    waters: Sequence[Water],
    lights: LightTable,
    *,
    quad: Quadrature = Quadrature(),
) -> NDArray[np.float64]:
    """E_sc (N, W, C) of each of ``waters`` (the same channels) at the same points, in one
    pass of the quadrature (its geometry shared: a second water costs about a third of
    the first)."""
    nc = waters[0].n_channels
    if any(w.n_channels != nc for w in waters):
        raise ValueError("the waters must have the same channels")
    out = np.zeros((points.shape[0], len(waters), nc))
    live = [i for i, w in enumerate(waters) if np.any(w.scattering > 0)]
    if lights.n_lights == 0 or points.shape[0] == 0 or not live:
        return out
    tables = [PhaseTable.log_uniform(waters[i].phase) for i in live]
    gx, gw = np.polynomial.legendre.leggauss(quad.isc_nodes)
    out[:, live] = kernels.illumination_scatter_points(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(normals, dtype=np.float64),
        np.stack([np.asarray(waters[i].scattering, dtype=np.float64) for i in live]),
        np.stack([np.asarray(waters[i].extinction, dtype=np.float64) for i in live]),
        lights.position,
        lights.axis,
        lights.intensity,
        lights.profile,
        tables[0].log_psi0,
        tables[0].dlog,
        np.stack([t.log_p for t in tables]),
        gx,
        gw,
        GAMMA_EDGES,
        quad.isc_phi,
        quad.isc_psi_ratio,
    )
    return out


def interpolate_smooth(
    geom: Geometry,
    step: int,
    evaluate,  # type: ignore[no-untyped-def]
    n_out: int,
    *,
    surface_only: bool,
    range_tol: float = 0.05,
) -> NDArray[np.float64]:
    """A field that is smooth over each surface, from a coarse grid of pixels.

    ``evaluate(indices) -> (len(indices), n_out)`` is called on every ``step``-th pixel
    (plus the last row and column); the others are interpolated bilinearly, except
    pixels whose four grid neighbours do not all see the same kind of thing (surface or
    open water) within ``range_tol`` relative range: those are evaluated directly.
    """
    h, w = geom.shape
    valid = geom.valid
    gy = np.unique(np.arange(0, h + step - 1, step).clip(max=h - 1))
    gxs = np.unique(np.arange(0, w + step - 1, step).clip(max=w - 1))
    grid_flat = (gy[:, None] * w + gxs[None, :]).reshape(-1)
    out = np.zeros((geom.n_pixels, n_out))
    gok = valid[grid_flat] if surface_only else np.ones(grid_flat.size, dtype=bool)
    gvals = np.zeros((grid_flat.size, n_out))
    gvals[gok] = evaluate(grid_flat[gok])
    gvals = gvals.reshape(gy.size, gxs.size, n_out)
    ginf = ~valid[grid_flat].reshape(gy.size, gxs.size)
    grange = np.where(ginf, 0.0, geom.range[grid_flat].reshape(gy.size, gxs.size))
    yy = np.interp(np.arange(h), gy, np.arange(gy.size))
    xx = np.interp(np.arange(w), gxs, np.arange(gxs.size))
    y0 = np.minimum(np.floor(yy).astype(int), max(gy.size - 2, 0))
    x0 = np.minimum(np.floor(xx).astype(int), max(gxs.size - 2, 0))
    y1 = np.minimum(y0 + 1, gy.size - 1)
    x1 = np.minimum(x0 + 1, gxs.size - 1)
    fy = (yy - y0)[:, None, None]
    fx = (xx - x0)[None, :, None]
    # separable bilinear interpolation: along x on the grid rows, then along y
    rows = gvals[:, x0] * (1 - fx) + gvals[:, x1] * fx  # (gy, W, C)
    out[:] = (rows[y0] * (1 - fy) + rows[y1] * fy).reshape(-1, n_out)

    # a pixel is smooth when its four grid neighbours see what it sees, at similar range
    def corners(a: NDArray) -> list[NDArray]:  # type: ignore[type-arg]
        r0, r1 = a[y0], a[y1]
        return [r0[:, x0], r0[:, x1], r1[:, x0], r1[:, x1]]

    pix_inf = ~valid.reshape(h, w)
    same = np.ones((h, w), dtype=bool)
    for ci in corners(ginf):
        same &= ci == pix_inf
    cr = corners(grange)
    rmax = np.maximum.reduce(cr)
    rmin = np.minimum.reduce(cr)
    rpix = np.where(pix_inf, 1.0, geom.range.reshape(h, w))
    smooth = same & ((rmax - rmin) <= range_tol * rpix)
    need = ~smooth.reshape(-1)
    if surface_only:
        need &= valid
    refine = np.nonzero(need)[0]
    if refine.size:
        out[refine] = evaluate(refine)
    if surface_only:
        out[~valid] = 0.0
    return out


def _range_steps(geom: Geometry, tol: float = 0.005) -> NDArray[np.bool_]:
    """(H, W) pixels next to a depth step or a silhouette: a 4-neighbour differs in kind
    (surface or open water), or the range's second difference along a row, column or
    diagonal exceeds ``tol`` of the range (a smooth surface at any obliquity does not)."""
    h, w = geom.shape
    valid = geom.valid.reshape(h, w)
    d = np.where(valid, geom.range.reshape(h, w), 0.0)
    pv = np.pad(valid, 1, mode="edge")
    pd = np.pad(d, 1, mode="reflect", reflect_type="odd")
    out = np.zeros((h, w), dtype=bool)
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        fwd = pd[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        bwd = pd[1 - dy : 1 - dy + h, 1 - dx : 1 - dx + w]
        out |= np.abs(fwd - 2 * d + bwd) > tol * np.maximum(d, 1e-12)
        out |= pv[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] != valid
        out |= pv[1 - dy : 1 - dy + h, 1 - dx : 1 - dx + w] != valid
    return out & valid


def _box_sums(table: NDArray[np.int64], y0, y1, x0, x1) -> NDArray[np.int64]:  # type: ignore[no-untyped-def]
    """Sums over the inclusive pixel boxes [y0, y1] x [x0, x1] of a summed-area ``table``
    (padded with a leading row and column of zeros)."""
    return table[y1 + 1, x1 + 1] - table[y0, x1 + 1] - table[y1 + 1, x0] + table[y0, x0]  # type: ignore[no-any-return]


def interpolate_surface_adaptive(
    geom: Geometry,
    step: int,
    evaluate,  # type: ignore[no-untyped-def]
    n_out: int,
    *,
    tol: float,
    floor: float = 0.05,
) -> NDArray[np.float64]:
    """A field smooth over each surface (0 off surfaces), on an error-controlled grid.

    ``evaluate(indices) -> (len(indices), n_out)`` is called on the pixels of a grid of
    ``step`` pixels, then per cell on the midpoints of its edges and its centre; a cell
    whose midpoints its bilinear interpolation misses by more than ``4 tol`` (relative,
    the error of the halved cells being about a quarter of it; values below ``floor`` of
    the field's largest grid value count at that floor) is split into four and checked
    again, down to cells of one pixel. Cells holding open water and surface, or a depth
    step (:func:`_range_steps`), are split down to single pixels, which are evaluated:
    no pixel is interpolated across a step or from another surface. The other pixels are
    interpolated bilinearly within their (smallest) cell.
    """
    h, w = geom.shape
    valid = geom.valid.reshape(h, w)
    bad = (~valid).astype(np.int64)
    steps = _range_steps(geom).astype(np.int64)
    sat_bad = np.zeros((h + 1, w + 1), dtype=np.int64)
    sat_bad[1:, 1:] = bad.cumsum(0).cumsum(1)
    sat_step = np.zeros((h + 1, w + 1), dtype=np.int64)
    sat_step[1:, 1:] = steps.cumsum(0).cumsum(1)
    vals = np.zeros((h * w, n_out))
    known = np.zeros(h * w, dtype=bool)
    vflat = valid.reshape(-1)

    def ensure(flat: NDArray[np.int64]) -> None:
        flat = np.unique(flat)
        flat = flat[~known[flat] & vflat[flat]]
        if flat.size:
            vals[flat] = evaluate(flat)
        known[flat] = True

    gy = np.unique(np.append(np.arange(0, h, step), h - 1))
    gxs = np.unique(np.append(np.arange(0, w, step), w - 1))
    y0, x0 = (a.reshape(-1) for a in np.meshgrid(gy[:-1], gxs[:-1], indexing="ij"))
    y1, x1 = (a.reshape(-1) for a in np.meshgrid(gy[1:], gxs[1:], indexing="ij"))
    if gy.size == 1 or gxs.size == 1:  # a single row or column of pixels
        idx = np.nonzero(vflat)[0]
        out = np.zeros((h * w, n_out))
        out[idx] = evaluate(idx)
        return out
    ensure((gy[:, None] * w + gxs[None, :]).reshape(-1))
    scale = np.maximum(np.abs(vals).max(axis=0) * floor, 1e-300)
    leaves: list[tuple[NDArray[np.int64], ...]] = []
    while y0.size:
        area = (y1 - y0 + 1) * (x1 - x0 + 1)
        n_bad = _box_sums(sat_bad, y0, y1, x0, x1)
        n_step = _box_sums(sat_step, y0, y1, x0, x1)
        keep = n_bad < area  # cells of open water only stay 0
        y0, y1, x0, x1 = y0[keep], y1[keep], x0[keep], x1[keep]
        mixed = (n_bad[keep] > 0) | (n_step[keep] > 0)
        ym = (y0 + y1) // 2
        xm = (x0 + x1) // 2
        mids = [ym * w + x0, ym * w + x1, y0 * w + xm, y1 * w + xm, ym * w + xm]
        ensure(np.concatenate(mids))
        # bilinear interpolation of the corners at the midpoints, smooth cells only
        fy = ((ym - y0) / np.maximum(y1 - y0, 1))[:, None]
        fx = ((xm - x0) / np.maximum(x1 - x0, 1))[:, None]
        c00, c01 = vals[y0 * w + x0], vals[y0 * w + x1]
        c10, c11 = vals[y1 * w + x0], vals[y1 * w + x1]
        preds = [
            c00 * (1 - fy) + c10 * fy,
            c01 * (1 - fy) + c11 * fy,
            c00 * (1 - fx) + c01 * fx,
            c10 * (1 - fx) + c11 * fx,
            (c00 * (1 - fx) + c01 * fx) * (1 - fy) + (c10 * (1 - fx) + c11 * fx) * fy,
        ]
        err = np.zeros(y0.size)
        for m, p in zip(mids, preds, strict=True):
            v = vals[m]
            e = np.abs(v - p) / np.maximum(np.abs(v), scale)
            err = np.maximum(err, e.max(axis=1))
        split = mixed | (err > 4 * tol)
        # children: halves in y and in x (a side of one pixel is not halved)
        cy = [(y0, ym), (ym, y1)]
        cx = [(x0, xm), (xm, x1)]
        ny0, ny1, nx0, nx1, nsplit = [], [], [], [], []
        for a0, a1 in cy:
            for b0, b1 in cx:
                ok = (a1 > a0) & (b1 > b0)
                ny0.append(a0[ok])
                ny1.append(a1[ok])
                nx0.append(b0[ok])
                nx1.append(b1[ok])
                nsplit.append(split[ok])
        y0, y1, x0, x1, sp = (np.concatenate(a) for a in (ny0, ny1, nx0, nx1, nsplit))
        # a cell of 2 x 2 pixels or less has all its pixels as corners
        tiny = ((y1 - y0) <= 1) & ((x1 - x0) <= 1)
        done = ~sp | tiny
        leaves.append((y0[done], y1[done], x0[done], x1[done]))
        if np.any(tiny & sp):
            t = tiny & sp
            ensure(np.concatenate([y0[t] * w + x0[t], y0[t] * w + x1[t], y1[t] * w + x0[t]]))
            ensure(y1[t] * w + x1[t])
        y0, y1, x0, x1 = y0[~done], y1[~done], x0[~done], x1[~done]
    out = np.zeros((h, w, n_out))
    grid = vals.reshape(h, w, n_out)
    for a0, a1, b0, b1 in leaves:
        for k in range(a0.size):
            ya, yb, xa, xb = int(a0[k]), int(a1[k]), int(b0[k]), int(b1[k])
            ty = (np.arange(ya, yb + 1) - ya) / max(yb - ya, 1)
            tx = (np.arange(xa, xb + 1) - xa) / max(xb - xa, 1)
            top = grid[ya, xa] * (1 - tx[:, None]) + grid[ya, xb] * tx[:, None]
            bot = grid[yb, xa] * (1 - tx[:, None]) + grid[yb, xb] * tx[:, None]
            out[ya : yb + 1, xa : xb + 1] = top[None] * (1 - ty[:, None, None]) + (
                bot[None] * ty[:, None, None]
            )
    flat = out.reshape(-1, n_out)
    flat[known] = vals[known]
    flat[~vflat] = 0.0
    return flat


def scatter_irradiance(
    geom: Geometry, water: Water, *, quad: Quadrature = Quadrature()
) -> NDArray[np.float64]:
    """E_sc (N, C) at every pixel's surface point.

    E_sc is smooth over a surface: it is evaluated on a coarse grid of about
    ``quad.isc_points`` pixels, refined where bilinear interpolation misses it by more
    than ``quad.isc_tol`` and at depth steps (:func:`interpolate_surface_adaptive`);
    ``isc_points = 0`` evaluates every pixel.
    """
    return scatter_irradiance_waters(geom, [water], quad=quad)[0]


def scatter_irradiance_waters(
    geom: Geometry, waters: Sequence[Water], *, quad: Quadrature = Quadrature()
) -> list[NDArray[np.float64]]:
    """:func:`scatter_irradiance` of each of ``waters`` on one grid: the points are
    evaluated for all waters at once (:func:`scatter_irradiance_points_waters`) and the
    grid is refined until every water's field meets ``quad.isc_tol``, so each is at least
    as accurate as alone."""
    h, w = geom.shape
    pts = geom.points
    nw, nc = len(waters), waters[0].n_channels

    def evaluate(idx: NDArray[np.intp]) -> NDArray[np.float64]:
        e = scatter_irradiance_points_waters(
            pts[idx], geom.hit.normal[idx], waters, geom.lights, quad=quad
        )
        return e.reshape(idx.size, nw * nc)

    if quad.isc_points <= 0 or h * w <= 4 * quad.isc_points:
        out = np.zeros((geom.n_pixels, nw * nc))
        idx = np.nonzero(geom.valid)[0]
        out[idx] = evaluate(idx)
    else:
        step = max(4, int(np.ceil(2 * np.sqrt(h * w / quad.isc_points))))
        out = interpolate_surface_adaptive(geom, step, evaluate, nw * nc, tol=quad.isc_tol)
    return [np.ascontiguousarray(out[:, i * nc : (i + 1) * nc]) for i in range(nw)]


def scatter_gain(
    geom: Geometry, water: Water, *, quad: Quadrature = Quadrature()
) -> NDArray[np.float64]:
    """Diagonal of Gamma_isc (N, C): E_sc / pi * exp(-c D)."""
    return scatter_gain_of(geom, water, scatter_irradiance(geom, water, quad=quad))


def scatter_gain_of(geom: Geometry, water: Water, e_sc: NDArray[np.float64]) -> NDArray[np.float64]:
    """Gamma_isc (N, C) = E_sc / pi * exp(-c D) of a given E_sc (N, C)."""
    c = water.extinction
    d = np.where(geom.valid, geom.range, 0.0)
    g = e_sc / np.pi * np.exp(-d[:, None] * c[None, :])
    g[~geom.valid] = 0.0
    return g


__all__ = [
    "Quadrature",
    "backscatter",
    "backscatter_rays",
    "backscatter_rays_waters",
    "backscatter_waters",
    "direct_gain",
    "emission_direct",
    "light_geometry",
    "scatter_gain",
    "scatter_irradiance",
    "scatter_irradiance_points",
    "scatter_irradiance_points_waters",
    "scatter_irradiance_waters",
    "scatter_gain_of",
]
