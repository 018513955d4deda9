"""What each pixel sees: ray, range, surface point, normal, albedo, emission, and the
unattenuated light geometry at that point. Water-independent, so it is computed once and
reused (calibration evaluates the model for many waters on one geometry).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from uwlab.model.tables import LightTable
from uwlab.scene.camera import Camera
from uwlab.scene.footprint import has_map, pixel_corners, plane_footprint
from uwlab.scene.scene import Scene
from uwlab.scene.surfaces import DepthMap, Plane, Surface, SurfaceHit


@dataclass
class LightGeometry:
    """Per light k and pixel: distance s [m] and G = (I/I0)(theta) max(0, n.l) / s^2 [1/m^2].

    The unattenuated irradiance of channel ch is ``I0[k, ch] * G[k]``; in water it is
    multiplied by exp(-c s).
    """

    s: NDArray[np.float64]  # (K, N)
    g: NDArray[np.float64]  # (K, N)

    def irradiance(
        self, intensity: NDArray[np.float64], c: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """E (N, C) = sum_k I_k G_k exp(-c s_k) [W/m^2]."""
        return _irradiance(  # type: ignore[no-any-return]
            np.ascontiguousarray(self.s, dtype=np.float64),
            np.ascontiguousarray(self.g, dtype=np.float64),
            np.ascontiguousarray(np.atleast_2d(intensity), dtype=np.float64),
            np.ascontiguousarray(c, dtype=np.float64).reshape(-1),
        )


@nb.njit(parallel=True, cache=True)
def _irradiance(s, g, intensity, c):  # type: ignore[no-untyped-def]
    """:meth:`LightGeometry.irradiance` in one pass over the points."""
    nk, n = s.shape
    nc = c.size
    out = np.zeros((n, nc))
    for i in nb.prange(n):
        for k in range(nk):
            gk = g[k, i]
            if gk == 0.0:
                continue
            for ch in range(nc):
                out[i, ch] += (gk * intensity[k, ch]) * math.exp(-s[k, i] * c[ch])
    return out


@nb.njit(parallel=True, cache=True)
def _light_geometry(points, normals, pos, axis, prof):  # type: ignore[no-untyped-def]
    """:func:`light_geometry` in one pass over the points (the profile interpolated
    linearly in theta on its uniform grid, as ``np.interp``)."""
    n = points.shape[0]
    nk = pos.shape[0]
    nt = prof.shape[1]
    s = np.zeros((nk, n))
    g = np.zeros((nk, n))
    for i in nb.prange(n):
        for k in range(nk):
            vx = pos[k, 0] - points[i, 0]
            vy = pos[k, 1] - points[i, 1]
            vz = pos[k, 2] - points[i, 2]
            dist = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-12)
            cos_inc = (normals[i, 0] * vx + normals[i, 1] * vy + normals[i, 2] * vz) / dist
            cos_t = -(vx * axis[k, 0] + vy * axis[k, 1] + vz * axis[k, 2]) / dist
            cos_t = min(max(cos_t, -1.0), 1.0)
            x = math.acos(cos_t) / math.pi * (nt - 1)
            j = int(x)
            if j >= nt - 1:
                rel = prof[k, nt - 1]
            else:
                f = x - j
                rel = prof[k, j] * (1.0 - f) + prof[k, j + 1] * f
            s[k, i] = dist
            g[k, i] = rel * max(cos_inc, 0.0) / (dist * dist)
    return s, g


def light_geometry(
    points: NDArray[np.float64], normals: NDArray[np.float64], lights: LightTable
) -> LightGeometry:
    """Light distances and geometric factors at surface points (N, 3)."""
    s, g = _light_geometry(
        np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(normals, dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(lights.position, dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(lights.axis, dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(lights.profile, dtype=np.float64),
    )
    return LightGeometry(s, g)


@dataclass
class Geometry:
    """Per-pixel geometry of a scene, flattened over the H*W pixels (row-major)."""

    shape: tuple[int, int]
    rays: NDArray[np.float64]  # (N, 3) unit
    solid_angle: NDArray[np.float64]  # (N,) sr
    hit: SurfaceHit  # t = range D (inf: open water)
    lights: LightTable
    light_geom: LightGeometry

    def __post_init__(self) -> None:
        self._irradiance_cache: dict[tuple[float, ...], NDArray[np.float64]] = {}

    def irradiance(self, c: NDArray[np.float64]) -> NDArray[np.float64]:
        """Direct irradiance E (N, C) in water of extinction ``c`` (memoised per c)."""
        key = tuple(float(x) for x in c)
        if key not in self._irradiance_cache:
            self._irradiance_cache.clear()
            self._irradiance_cache[key] = self.light_geom.irradiance(self.lights.intensity, c)
        return self._irradiance_cache[key]

    def attenuation(self, c: NDArray[np.float64]) -> NDArray[np.float64]:
        """exp(-c D) (N, C) along each pixel's ray to its surface (1 where none; memoised
        per c, read-only)."""
        key = tuple(float(x) for x in c)
        cache = self.__dict__.setdefault("_attenuation_cache", {})
        if key not in cache:
            cache.clear()
            d = np.where(self.valid, self.range, 0.0)
            att = np.exp(-d[:, None] * np.asarray(c, dtype=np.float64)[None, :])
            att.setflags(write=False)
            cache[key] = att
        return cache[key]  # type: ignore[no-any-return]

    @property
    def n_pixels(self) -> int:
        return self.rays.shape[0]

    @property
    def valid(self) -> NDArray[np.bool_]:
        return np.isfinite(self.hit.t)

    @property
    def range(self) -> NDArray[np.float64]:
        return self.hit.t

    @property
    def points(self) -> NDArray[np.float64]:
        d = np.where(self.valid, self.hit.t, 0.0)
        return self.rays * d[:, None]


def intersect_all(scene: Scene, dirs: NDArray[np.float64], *, pixel_rays: bool) -> SurfaceHit:
    """Nearest hit over all surfaces for rays from the pinhole (N, 3)."""
    nc = scene.n_channels
    surfaces = [s for s in scene.surfaces if pixel_rays or not isinstance(s, DepthMap)]
    if len(surfaces) == 1:
        return surfaces[0].intersect(dirs, nc)
    hit = SurfaceHit.empty(dirs.shape[0], nc)
    for surf in scene.surfaces:
        if isinstance(surf, DepthMap) and not pixel_rays:
            continue  # depth maps exist only along the camera's own pixel rays
        hit.merge_nearest(surf.intersect(dirs, nc))
    return hit


def footprint_textures(
    camera: Camera, surfaces: Sequence[Surface], hit: SurfaceHit, owner: NDArray[np.intp]
) -> None:
    """Replace, in place, the point-sampled albedo and radiance maps of the planes the
    pixels of ``camera`` see by their means over each pixel's footprint (a box filter
    over the pixel, :mod:`uwlab.scene.footprint`): the mean over the part of the pixel on
    the plane that its centre ray meets (``owner``: index into ``surfaces``, -1 none).
    Uniform planes and depth maps (whose maps are per pixel already) are left as they
    are."""
    corners = None
    for k, surf in enumerate(surfaces):
        if not isinstance(surf, Plane) or not has_map(surf):
            continue
        pix = np.flatnonzero(owner == k)
        if pix.size == 0:
            continue
        if corners is None:
            corners = pixel_corners(camera)
        fp = plane_footprint(surf, camera, pix, corners=corners)
        ok = np.isfinite(fp.cover) & (fp.cover > 0)  # else: the point sample stays
        target = hit.albedo if surf.albedo is not None else hit.emission
        if pix.size == target.shape[0] and ok.all():
            target[:] = fp.mean
        else:
            target[pix[ok]] = fp.mean[ok]


def trace_surfaces(
    camera: Camera, surfaces: Sequence[Surface], lights: LightTable, channels: int
) -> Geometry:
    """Trace every pixel's centre ray to the nearest of ``surfaces`` and precompute the
    light geometry.

    The albedo and radiance of textured planes are the means over each pixel's footprint
    (:func:`footprint_textures`), what a camera records; range, normal and the light
    geometry are those of the centre ray.
    """
    rays = camera.rays().reshape(-1, 3)
    omega = camera.pixel_solid_angle().reshape(-1)
    hit = SurfaceHit.empty(rays.shape[0], channels)
    owner = np.full(rays.shape[0], -1, dtype=np.intp)
    for k, surf in enumerate(surfaces):
        other = surf.intersect(rays, channels)
        owner[other.t < hit.t] = k
        if k == 0:
            hit = other
        else:
            hit.merge_nearest(other)
    footprint_textures(camera, surfaces, hit, owner)
    valid = np.isfinite(hit.t)
    pts = rays * np.where(valid, hit.t, 0.0)[:, None]
    lg = light_geometry(pts, hit.normal, lights)
    lg.g[:, ~valid] = 0.0
    return Geometry(camera.shape, rays, omega, hit, lights, lg)


def trace(scene: Scene) -> Geometry:
    """:func:`trace_surfaces` of the scene's camera, surfaces and lights."""
    return trace_surfaces(
        scene.camera, scene.surfaces, LightTable.of(scene.lights), scene.n_channels
    )
