"""The coarse-grid interpolation of illumination scatter (ADR 0003) against the same
quadrature evaluated at every pixel (the `exact` path's point-wise evaluation)."""

from __future__ import annotations

import numpy as np

from uwlab.model import components as comp
from uwlab.model.geometry import trace
from uwlab.optics import HenyeyGreenstein, Water
from uwlab.scene import Camera, Light, Plane, Rig, Scene, SpotProfile

#: interpolated vs point-wise E_sc on a lit plane tilted by 30 degrees
TILTED_P90_TOL = 0.01
TILTED_MAX_TOL = 0.03


def tilted_scene(width: int = 48, height: int = 32) -> Scene:
    f = 45.0 * width / 48
    cam = Camera(width, height, f, f, (width - 1) / 2, (height - 1) / 2)
    spot = SpotProfile(np.radians(25.0), np.radians(40.0))
    lights = [
        Light((s * 0.25, 0.0, 0.0), (-s * 0.25, 0.0, 1.5), (25.0,) * 3, spot) for s in (-1, 1)
    ]
    a = np.radians(30.0)
    plane = Plane(
        center=[0.0, 0.0, 1.5],
        u_axis=[np.cos(a), 0.0, np.sin(a)],
        v_axis=[0.0, 1.0, 0.0],
        size=(6.0, 4.0),
        albedo=np.array([0.5, 0.5, 0.5]),
    )
    water = Water(np.array([0.35, 0.12, 0.10]), np.array([0.2, 0.25, 0.3]), HenyeyGreenstein(0.9))
    return Scene(Rig(cam, lights, None), water, [plane])


def test_tilted_plane_interpolates_from_the_grid_alone():
    scene = tilted_scene()
    geom = trace(scene)
    calls: list[int] = []

    def counting(idx: np.ndarray) -> np.ndarray:
        calls.append(idx.size)
        return comp.scatter_irradiance_points(
            geom.points[idx], geom.hit.normal[idx], scene.water, geom.lights
        )

    h, w = geom.shape
    step = max(2, int(np.ceil(np.sqrt(h * w / comp.Quadrature().isc_points))))
    fast = comp.interpolate_smooth(geom, step, counting, 3, surface_only=True)

    # every pixel sees the plane: the grid is evaluated, nothing else
    def axis(n: int) -> int:
        return np.unique(np.arange(0, n + step - 1, step).clip(max=n - 1)).size

    assert calls == [axis(h) * axis(w)]
    ref = comp.scatter_irradiance(geom, scene.water, quad=comp.Quadrature(isc_points=0))
    err = np.abs(fast - ref) / ref
    assert np.quantile(err, 0.9) < TILTED_P90_TOL
    assert err.max() < TILTED_MAX_TOL
