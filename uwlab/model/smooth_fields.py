"""Smooth fields on the image: a field evaluated on a subset of pixels and interpolated
to the rest (:func:`interpolate_smooth`, every few pixels, directly at range
discontinuities; :func:`interpolate_surface_adaptive`, an error-controlled grid on the
surfaces). Used by :mod:`uwlab.model.components` for the backscatter and the
illumination scatter.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

from uwlab.model.geometry import Geometry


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
    surface_only: bool = True,
) -> NDArray[np.float64]:
    """A field smooth over each surface (0 off surfaces), on an error-controlled grid.

    ``surface_only=False``: a field defined on every pixel (the backscatter), smooth over
    each surface and over open water; open-water pixels are evaluated and interpolated
    like the others (a cell holding both kinds is split down to single pixels).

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
    steps = geom.__dict__.get("_range_steps")  # water-independent: kept on the geometry
    if steps is None:
        steps = geom.__dict__["_range_steps"] = _range_steps(geom)
    steps = steps.copy()
    if not surface_only:  # a silhouette splits open water's side of it too
        pv = np.pad(valid, 1, mode="edge")
        for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            steps |= pv[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] != valid
    steps = steps.astype(np.int64)
    sat_bad = np.zeros((h + 1, w + 1), dtype=np.int64)
    sat_bad[1:, 1:] = bad.cumsum(0).cumsum(1)
    sat_step = np.zeros((h + 1, w + 1), dtype=np.int64)
    sat_step[1:, 1:] = steps.cumsum(0).cumsum(1)
    vals = np.zeros((h * w, n_out))
    known = np.zeros(h * w, dtype=bool)
    vflat = valid.reshape(-1) if surface_only else np.ones(h * w, dtype=bool)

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
        if surface_only:
            keep = n_bad < area  # cells of open water only stay 0
            y0, y1, x0, x1 = y0[keep], y1[keep], x0[keep], x1[keep]
            mixed = (n_bad[keep] > 0) | (n_step[keep] > 0)
        else:
            mixed = ((n_bad > 0) & (n_bad < area)) | (n_step > 0)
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
        _fill_cells(grid, a0, a1, b0, b1, out)
    flat = out.reshape(-1, n_out)
    flat[known] = vals[known]
    flat[~vflat] = 0.0
    return flat


@nb.njit(cache=True)
def _fill_cells(grid, y0, y1, x0, x1, out):  # type: ignore[no-untyped-def]
    """Bilinear interpolation of ``grid`` (H, W, C) over each inclusive cell
    [y0, y1] x [x0, x1] from its four corners, into ``out``."""
    nc = grid.shape[2]
    for k in range(y0.size):
        ya, yb, xa, xb = y0[k], y1[k], x0[k], x1[k]
        dy = max(yb - ya, 1)
        dx = max(xb - xa, 1)
        for yy in range(ya, yb + 1):
            ty = (yy - ya) / dy
            for xx in range(xa, xb + 1):
                tx = (xx - xa) / dx
                for ch in range(nc):
                    top = grid[ya, xa, ch] * (1 - tx) + grid[ya, xb, ch] * tx
                    bot = grid[yb, xa, ch] * (1 - tx) + grid[yb, xb, ch] * tx
                    out[yy, xx, ch] = top * (1 - ty) + bot * ty
