"""The volume light's second wide-angle scattering (uwlab.model.double_backscatter)."""

from __future__ import annotations

import numpy as np

from uwlab.model.double_backscatter import double_backscatter, double_backscatter_rays
from uwlab.model.geometry import trace
from uwlab.optics import HenyeyGreenstein, Water
from uwlab.scene import Camera, Light, Plane, Rig, Scene, SpotProfile


def _scene(b: list[float], c: list[float]) -> Scene:
    cam = Camera(20, 14, 18.0, 18.0, 9.5, 6.5)
    lights = [
        Light([0.2, 0.0, 0.0], [-0.1, 0.0, 1.0], [10.0, 8.0], SpotProfile(0.5, 0.7)),
        Light([-0.2, 0.05, 0.0], [0.1, 0.0, 1.0], [6.0, 9.0], SpotProfile(0.4, 0.6)),
    ]
    a = np.radians(25.0)
    plane = Plane([0, 0, 1.4], [np.cos(a), 0, np.sin(a)], [0, 1, 0], (2.0, 2.0), albedo=[0.5, 0.5])
    water = Water(np.subtract(c, b), b, HenyeyGreenstein(0.8), ("G", "B"))
    return Scene(Rig(cam, lights), water, [plane])


def test_second_order_scales_as_b_squared_at_fixed_extinction():
    """Two wide-angle scatterings: at fixed c and phase, L2 is b^2 times a function of the
    geometry and c alone (every node, direction and panel is chosen from c): exact to
    rounding (the water fit's surrogate tabulates L2 / b^2)."""
    c = [0.9, 1.3]
    base = _scene([0.3, 0.5], c)
    geom = trace(base)
    l2 = double_backscatter(geom, base.water)
    assert np.all(l2 > 0)
    for s in (0.25, 1.7):
        other = _scene([0.3 * s, 0.5 * s], c)
        got = double_backscatter(trace(other), other.water)
        np.testing.assert_allclose(got, s * s * l2, rtol=1e-10)


def test_grid_field_matches_rays_evaluated_on_their_own():
    """The interpolated field of the coarse grid (384 directions per node) against four
    pixels evaluated each on its own with 6144 directions: measured -6.7 to +4.8 %, mean
    -2 % (one ray at 384 directions alone is up to 20 % off: the grid's bilinear mean of
    four rays, each with its own turn of the lattice, averages that noise)."""
    scene = _scene([0.5, 0.7], [0.9, 1.2])
    geom = trace(scene)
    field = double_backscatter(geom, scene.water)
    idx = np.array([3 * 20 + 4, 7 * 20 + 10, 11 * 20 + 16, 6 * 20 + 2])
    own = double_backscatter_rays(
        geom.rays[idx],
        geom.range[idx],
        geom.points[idx],
        geom.hit.normal[idx],
        scene.water,
        geom.lights,
        n_directions=6144,
    )
    e = field[idx] / own - 1
    assert np.all(np.abs(e) < 0.12), e
    assert abs(np.mean(e)) < 0.05, e
