"""What each pixel sees: ray, range, surface point, normal, albedo, emission, and the
unattenuated light geometry at that point. Water-independent, so it is computed once and
reused (calibration evaluates the model for many waters on one geometry).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uwlab.model.tables import LightTable
from uwlab.scene.scene import Scene
from uwlab.scene.surfaces import DepthMap, SurfaceHit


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
        n = self.s.shape[1]
        out = np.zeros((n, c.size))
        for k in range(self.s.shape[0]):
            out += (self.g[k][:, None] * intensity[k][None, :]) * np.exp(
                -self.s[k][:, None] * c[None, :]
            )
        return out


def light_geometry(
    points: NDArray[np.float64], normals: NDArray[np.float64], lights: LightTable
) -> LightGeometry:
    """Light distances and geometric factors at surface points (N, 3)."""
    n = points.shape[0]
    s = np.zeros((lights.n_lights, n))
    g = np.zeros((lights.n_lights, n))
    theta = np.linspace(0.0, np.pi, lights.profile.shape[1])
    for k in range(lights.n_lights):
        v = lights.position[k] - points  # surface -> light
        dist = np.linalg.norm(v, axis=1)
        dist = np.maximum(dist, 1e-12)
        cos_inc = np.einsum("ij,ij->i", normals, v) / dist
        cos_t = np.clip(-(v @ lights.axis[k]) / dist, -1.0, 1.0)
        rel = np.interp(np.arccos(cos_t), theta, lights.profile[k])
        s[k] = dist
        g[k] = rel * np.maximum(cos_inc, 0.0) / dist**2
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


def trace(scene: Scene) -> Geometry:
    """Trace every pixel's centre ray and precompute the light geometry."""
    cam = scene.camera
    rays = cam.rays().reshape(-1, 3)
    omega = cam.pixel_solid_angle().reshape(-1)
    hit = intersect_all(scene, rays, pixel_rays=True)
    lights = LightTable.of(scene.lights)
    valid = np.isfinite(hit.t)
    pts = rays * np.where(valid, hit.t, 0.0)[:, None]
    lg = light_geometry(pts, hit.normal, lights)
    lg.g[:, ~valid] = 0.0
    return Geometry(cam.shape, rays, omega, hit, lights, lg)
