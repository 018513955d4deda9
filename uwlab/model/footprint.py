"""Direct radiance of pixels that straddle a silhouette, by their footprints on the planes.

A pixel across a plane's edge records the plane's radiance over the part of its area
that sees the plane (a box filter). Each pixel is split into n x n cells; for each cell
and plane :func:`uwlab.scene.footprint.quad_footprint` gives the exact fraction of the
cell on the plane, the mean albedo (or emitted radiance) over that part and its centroid,
where the light geometry and the attenuation are evaluated (one-point quadrature of a
smooth factor over the covered part, exact for a linear one). Where several planes cover
one cell they are composited nearest first (the nearer plane's cover is taken whole,
the next fills what remains), exact when a cell meets one plane, and a cell-sized
approximation where the silhouettes of two planes cross inside a pixel.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uwlab.model.geometry import light_geometry
from uwlab.model.tables import LightTable
from uwlab.scene.footprint import Footprint, quad_footprint
from uwlab.scene.scene import Scene
from uwlab.scene.surfaces import Plane


def cell_quads(scene: Scene, pixels: NDArray[np.intp], n: int) -> NDArray[np.float64]:
    """Undistorted normalised corners (M * n * n, 4, 2) of the n x n cells of ``pixels``
    (cells row-major inside each pixel, corners around each cell)."""
    cam = scene.camera
    w = cam.shape[1]
    v, u = np.divmod(np.asarray(pixels, np.intp), w)
    o = np.arange(n + 1) / n - 0.5
    gu = u[:, None, None] + o[None, None, :]
    gv = v[:, None, None] + o[None, :, None]
    xy = cam.normalised(*np.broadcast_arrays(gu, gv))  # (M, n + 1, n + 1, 2)
    quads = np.stack(
        [xy[:, :-1, :-1], xy[:, :-1, 1:], xy[:, 1:, 1:], xy[:, 1:, :-1]], axis=3
    )  # (M, n, n, 4, 2)
    return quads.reshape(-1, 4, 2)


def _point_fallback(plane: Plane, quads: NDArray[np.float64], fp: Footprint, nc: int) -> None:
    """Cells crossing the plane's horizon: the plane as its centre ray sees it."""
    bad = np.flatnonzero(~np.isfinite(fp.cover))
    if bad.size == 0:
        return
    c = quads[bad].mean(axis=1)
    d = np.concatenate([c, np.ones((bad.size, 1))], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit = plane.intersect(d, nc)
    ok = np.isfinite(hit.t)
    fp.cover[bad] = ok.astype(np.float64)
    fp.mean[bad] = hit.emission if plane.emissive else hit.albedo
    fp.centroid[bad] = d * np.where(ok, hit.t, 1.0)[:, None]


def footprint_direct(scene: Scene, pixels: NDArray[np.intp], n: int) -> NDArray[np.float64]:
    """Box-filtered direct radiance (M, C) of ``pixels`` of a scene of planes.

    Parameters
    ----------
    scene : Scene
        Planes only (depth maps are defined at pixel centres).
    pixels : (M,) int ndarray
        Flat row-major pixel indices.
    n : int
        Cells per pixel side.
    """
    water = scene.water
    nc = scene.n_channels
    c = water.extinction
    quads = cell_quads(scene, pixels, n)
    q = quads.shape[0]
    lights = LightTable.of(scene.lights)
    covers = []
    radiances = []
    ranges = []
    for surf in scene.surfaces:
        assert isinstance(surf, Plane)
        fp = quad_footprint(surf, quads)
        _point_fallback(surf, quads, fp, nc)
        dist = np.linalg.norm(fp.centroid, axis=1)
        if surf.emissive:
            lout = fp.mean
        else:
            normals = np.broadcast_to(surf.normal, (q, 3))
            lg = light_geometry(fp.centroid, normals, lights)
            lout = fp.mean * lg.irradiance(lights.intensity, c) / np.pi
        covered = fp.cover > 0
        rad = np.where(covered[:, None], lout * np.exp(-dist[:, None] * c[None, :]), 0.0)
        covers.append(np.where(covered, fp.cover, 0.0))
        radiances.append(rad)
        ranges.append(np.where(covered, dist, np.inf))
    out = np.zeros((q, nc))
    remaining = np.ones(q)
    order = np.argsort(np.stack(ranges), axis=0)  # (S, Q) nearest first
    cov = np.stack(covers)
    rad_all = np.stack(radiances)
    cols = np.arange(q)
    for rank in range(order.shape[0]):
        k = order[rank]
        take = np.minimum(cov[k, cols], remaining)
        out += take[:, None] * rad_all[k, cols]
        remaining -= take
    return out.reshape(len(pixels), n * n, nc).mean(axis=1)
