"""The water-independent part of the blur operator (:class:`uwlab.model.blur.BlurOperator`):
range levels, the fine and coarse equidistant grids, the cells beyond the image.

It depends on the pixel rays, solid angles, ranges and normals, the focal length, the
projection and the operator's grid constants, not on the water: operators of one frame
that differ only in water (the water fit's surrogate builds one per phase node and frame)
share it through a small cache keyed by the content of those inputs (:func:`geometry`).
"""

from __future__ import annotations

import copy
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt

from uwlab.model.blur_grid import (
    GridConvolution,
    equidistant_coords,
    equidistant_rays,
    grid_reference,
    range_levels,
)

__all__ = ["BlurGeometry", "clear_cache", "geometry"]

#: operators of at most this many pixels keep their geometry for the next operator of the
#: same frame (the cache holds copies of the inputs: ~70 bytes a pixel each)
CACHE_PIXELS = 200_000
#: geometries kept
CACHE_SIZE = 2


@dataclass
class BlurGeometry:
    """What a blur operator needs of the frame; arrays are per pixel (N,) unless noted."""

    d_raw: NDArray[np.float64]  # range, open water filled from the nearest surface pixel
    d_eff: NDArray[np.float64]  # the same, 1 where it is 0
    levels: NDArray[np.float64]  # (L,) range levels
    lev0: NDArray[np.int64]  # lower range level
    levf: NDArray[np.float64]  # weight of the upper level
    level_weight_stack: NDArray[np.float64]  # (L, N)
    inv_d: NDArray[np.float64]
    grid_scale: NDArray[np.float64]  # theta / sin(theta) of the equidistant grid
    fine: GridConvolution  # without kernels
    coarse: GridConvolution
    #: per grid: cells beyond the image, their uncovered solid angle, nearest pixel
    outside: list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]]
    outside_d: list[NDArray[np.float64]]  # per grid: range of those cells' surface
    outside_rays: list[NDArray[np.float64]]  # per grid: unit rays (M, 3) of those cells

    def grids(self) -> tuple[GridConvolution, GridConvolution]:
        """Shallow copies of the two grids (each operator sets its own kernels on them)."""
        return copy.copy(self.fine), copy.copy(self.coarse)


def _outside_cells(
    grid: GridConvolution,
    omega: NDArray[np.float64],
    shape: tuple[int, int],
    project: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    focal: float,
) -> tuple[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]], NDArray[np.float64]]:
    """(cells beyond the image, their uncovered solid angle, nearest pixel), and the
    cells' unit rays (M, 3)."""
    h, w = shape
    cov = np.bincount(grid.cell_flat, weights=omega, minlength=grid.n_cells)
    dom = grid.cell_solid_angle()
    unc = np.maximum(dom - cov, 0.0)
    cand = np.nonzero(unc > 1e-3 * dom)[0]
    rays = equidistant_rays(grid.cell_xy(cand))
    uv = np.full((cand.size, 2), -1e9)
    front = rays[:, 2] > 1e-6
    uv[front] = project(rays[front])
    # a cell is fully inside (its pixels carry its flux) when its centre lies deeper in
    # the image than its own size; border cells are topped up to their solid angle
    m = 0.75 * grid.delta * focal + 0.5
    inside = (
        front
        & (uv[:, 0] >= m - 0.5)
        & (uv[:, 0] <= w - 0.5 - m)
        & (uv[:, 1] >= m - 0.5)
        & (uv[:, 1] <= h - 0.5 - m)
    )
    keep = ~inside & front
    cells = cand[keep]
    uv = uv[keep]
    px = np.clip(np.rint(uv), [0, 0], [w - 1, h - 1]).astype(np.int64)
    nearest = px[:, 1] * w + px[:, 0]
    return (cells, unc[cells], nearest), rays[keep]


def build(
    rays: NDArray[np.float64],
    omega: NDArray[np.float64],
    shape: tuple[int, int],
    rng: NDArray[np.float64],
    focal: float,
    project: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    normals: NDArray[np.float64] | None,
    n_levels: int,
    taper: tuple[float, float],
    coarse: int,
    margin: float,
) -> BlurGeometry:
    """The geometry of a frame with at least one finite range (no cache)."""
    h, w = shape
    valid = np.isfinite(rng)
    # open-water pixels take the range of the nearest surface pixel
    d_img = np.where(valid, rng, 0.0).reshape(h, w)
    if not np.all(valid):
        _, (iy, ix) = distance_transform_edt(~valid.reshape(h, w), return_indices=True)
        d_img = d_img[iy, ix]
    d_raw = d_img.reshape(-1)
    levels = range_levels(d_raw, n_levels)
    d_eff = np.where(d_raw > 0, d_raw, 1.0)
    ld = np.log(np.clip(d_raw, levels[0], levels[-1]))
    x = np.interp(ld, np.log(levels), np.arange(levels.size))
    lev0 = np.minimum(x.astype(np.int64), levels.size - 2)
    levf = x - lev0
    lws = np.ascontiguousarray(
        np.stack(
            [
                np.where(lev0 == k, 1 - levf, 0.0) + np.where(lev0 + 1 == k, levf, 0.0)
                for k in range(levels.size)
            ]
        )
    )
    xy = equidistant_coords(rays)
    # the equidistant grid stretches tangential distances by theta / sin(theta): a
    # shift-invariant kernel on it underestimates the local integral by that factor
    th = np.hypot(xy[:, 0], xy[:, 1])
    grid_scale = np.ascontiguousarray(
        np.divide(th, np.sin(th), out=np.ones_like(th), where=th > 1e-8)
    )
    delta = 1.0 / focal
    r2 = taper[1]
    fine = GridConvolution(
        xy, delta, grid_reference(shape, xy, 1), (r2 + 2) * delta, support=r2, bilinear=False
    )
    crs = GridConvolution(
        xy, coarse * delta, grid_reference(shape, xy, coarse), margin, support=None, bilinear=True
    )
    found = [_outside_cells(g, omega, shape, project, focal) for g in (fine, crs)]
    outside = [f[0] for f in found]
    outside_rays = [f[1] for f in found]
    # range of the surface beyond the image, continued from the nearest pixel's plane
    outside_d = []
    for (cells, _, nearest), rays_c in zip(outside, outside_rays, strict=True):
        d_near = d_eff[nearest]
        if normals is None or cells.size == 0:
            outside_d.append(d_near)
            continue
        nrm = normals[nearest]
        num = np.einsum("ij,ij->i", nrm, rays[nearest])
        den = np.einsum("ij,ij->i", nrm, rays_c)
        ok = (den < -0.05) & (num < 0)
        outside_d.append(np.where(ok, d_near * num / np.where(ok, den, 1.0), d_near))
    return BlurGeometry(
        d_raw,
        d_eff,
        levels,
        lev0,
        levf,
        lws,
        1.0 / d_eff,
        grid_scale,
        fine,
        crs,
        outside,
        outside_d,
        outside_rays,
    )


_cache: list[tuple[tuple[Any, ...], list[NDArray[Any] | None], BlurGeometry]] = []
_lock = threading.Lock()  # batch workers may build operators in threads


def clear_cache() -> None:
    """Forget the kept geometries."""
    with _lock:
        _cache.clear()


def _same(a: NDArray[Any] | None, b: NDArray[Any] | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def geometry(
    rays: NDArray[np.float64],
    omega: NDArray[np.float64],
    shape: tuple[int, int],
    rng: NDArray[np.float64],
    focal: float,
    project: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    normals: NDArray[np.float64] | None,
    n_levels: int,
    taper: tuple[float, float],
    coarse: int,
    margin: float,
) -> BlurGeometry:
    """:func:`build`, or the geometry kept from an operator of the same inputs (equal
    content: rays, solid angles, ranges and normals compared element by element, the
    projection by equality). Frames above :data:`CACHE_PIXELS` pixels are not kept."""
    n = omega.size
    key = (tuple(shape), float(focal), project, int(n_levels), tuple(taper), coarse, margin)
    arrays = [rays, omega, rng, normals]
    if n <= CACHE_PIXELS:
        with _lock:
            kept = list(_cache)
        for k, arrs, geo in kept:
            if k == key and all(_same(a, b) for a, b in zip(arrays, arrs, strict=True)):
                return geo
    geo = build(rays, omega, shape, rng, focal, project, normals, n_levels, taper, coarse, margin)
    if n <= CACHE_PIXELS:
        entry = (key, [None if a is None else np.array(a) for a in arrays], geo)
        with _lock:
            _cache.insert(0, entry)
            del _cache[CACHE_SIZE:]
    return geo
