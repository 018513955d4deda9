"""Pixel footprints on planes: the box-filtered albedo and radiance a camera records.

A pixel integrates the light arriving over its whole area (a box filter over the pixel),
so what it sees of a textured plane is the mean of the texture over the pixel's
*preimage* on the plane, not the texture at the point its centre ray hits. Without
distortion the preimage of the pixel square is exactly a convex quadrilateral on the
plane (a perspective map sends lines to lines); with distortion the quad through the
preimages of the four corners (undistorted by the camera model) is used, exact to the
distortion's curvature over one pixel.

:func:`plane_footprint` returns, per pixel, the part of that quad on the plane's
rectangle (``cover``, 0 to 1), the exact mean of the bilinear texture over it (the
texture lookup of ``Plane``, clamped to the edge) and its centroid (a 3-D point on the
plane). The mean is uniform in plane area over the footprint; the box filter weights by
image area, which differs by the variation of the perspective Jacobian across one pixel
(relative ~ 3 x footprint / range x tan(tilt), below 0.4 % for a 1 mm footprint at 1.5 m
and 60 degrees of tilt), a second-order effect on the mean.

The kernels are in :mod:`uwlab.scene.footprint_kernels`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from uwlab.scene.camera import Camera
from uwlab.scene.footprint_kernels import footprint_grid, footprint_quads, pad_texture, row_prefix
from uwlab.scene.surfaces import Plane


@dataclass
class Footprint:
    """Pixel footprints on one plane, arrays over M pixels (or sub-pixel cells)."""

    plane: Plane
    cover: NDArray[np.float64]  # (M,) fraction of the pixel on the plane; NaN: horizon
    mean: NDArray[np.float64]  # (M, C) mean albedo (or radiance) over the covered part
    texel_centroid: NDArray[np.float64]  # (M, 2) padded texel coordinates of the centroid

    @cached_property
    def centroid(self) -> NDArray[np.float64]:
        """(M, 3) centroid of the covered part on the plane, camera frame [m]."""
        return _centroid_points(self.plane, self.texel_centroid)


def plane_frame(plane: Plane) -> NDArray[np.float64]:
    """The 13 numbers the kernels map rays to texel coordinates with."""
    f = np.empty(13)
    f[0:3] = plane.normal
    f[3] = float(plane.center @ plane.normal)
    f[4:7] = plane.corner
    f[7:10] = plane.u_axis / plane.size[0]
    f[10:13] = plane.v_axis / plane.size[1]
    return f


def _texture(plane: Plane) -> NDArray[np.float64]:
    tex = plane.albedo if plane.albedo is not None else plane.radiance
    assert tex is not None
    if tex.ndim == 1:
        return tex.reshape(1, 1, -1)
    return tex


def _tables(plane: Plane) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Padded texture and row prefix sums of ``plane``'s map (cached on the plane)."""
    tex = _texture(plane)
    cached = getattr(plane, "_footprint_tables", None)
    if cached is not None and cached[0] is tex:
        return cached[1], cached[2]
    padded = pad_texture(np.asarray(tex, np.float64))
    pref = row_prefix(padded)
    object.__setattr__(plane, "_footprint_tables", (tex, padded, pref))
    return padded, pref


def pixel_corners(camera: Camera) -> NDArray[np.float64]:
    """Undistorted normalised coordinates (H + 1, W + 1, 2) of every pixel corner.

    Pixel (u, v) spans [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5] (pixel centres at integer
    coordinates, as :class:`~uwlab.scene.camera.Camera` and a box-filtered renderer have
    them).
    """
    h, w = camera.shape
    v, u = np.mgrid[0 : h + 1, 0 : w + 1].astype(np.float64)
    return camera.normalised(u - 0.5, v - 0.5)


def _centroid_points(plane: Plane, cen: NDArray[np.float64]) -> NDArray[np.float64]:
    ht, wt = _texture(plane).shape[:2]
    # texture coordinates are projections on u and v (which need not be orthogonal)
    pu = (cen[:, 0] - 0.5) / wt * plane.size[0]
    pv = (cen[:, 1] - 0.5) / ht * plane.size[1]
    uv = float(plane.u_axis @ plane.v_axis)
    det = 1.0 - uv * uv
    a = (pu - uv * pv) / det
    b = (pv - uv * pu) / det
    return plane.corner + a[:, None] * plane.u_axis + b[:, None] * plane.v_axis


def plane_footprint(
    plane: Plane,
    camera: Camera,
    pixels: NDArray[np.intp] | None = None,
    *,
    corners: NDArray[np.float64] | None = None,
) -> Footprint:
    """Footprints of whole pixels of ``camera`` on ``plane``.

    Parameters
    ----------
    plane : Plane
    camera : Camera
    pixels : (M,) int ndarray, optional
        Flat row-major pixel indices (default: every pixel).
    corners : (H + 1, W + 1, 2) ndarray, optional
        :func:`pixel_corners` of ``camera``, when the caller has them already.

    Returns
    -------
    Footprint
        ``mean`` is of the albedo map, or of the radiance map for an emissive plane.
    """
    h, w = camera.shape
    pix = np.arange(h * w) if pixels is None else np.asarray(pixels, np.int64).reshape(-1)
    xy = pixel_corners(camera) if corners is None else corners
    padded, pref = _tables(plane)
    m = pix.size
    mean = np.zeros((m, padded.shape[2]))
    cover = np.zeros(m)
    cen = np.zeros((m, 2))
    if m:
        footprint_grid(
            np.ascontiguousarray(xy, np.float64),
            pix,
            plane_frame(plane),
            padded,
            pref,
            mean,
            cover,
            cen,
        )
    return Footprint(plane, cover, mean, cen)


def quad_footprint(plane: Plane, quads: NDArray[np.float64]) -> Footprint:
    """Footprints of arbitrary image quads (M, 4, 2) of undistorted normalised
    coordinates, corners in order around each quad (e.g. sub-pixel cells)."""
    q = np.ascontiguousarray(quads, np.float64).reshape(-1, 4, 2)
    padded, pref = _tables(plane)
    m = q.shape[0]
    mean = np.zeros((m, padded.shape[2]))
    cover = np.zeros(m)
    cen = np.zeros((m, 2))
    if m:
        footprint_quads(q, plane_frame(plane), padded, pref, mean, cover, cen)
    return Footprint(plane, cover, mean, cen)


def has_map(plane: Plane) -> bool:
    """The plane's albedo or radiance is a map (not uniform)."""
    return _texture(plane).shape[:2] != (1, 1)
