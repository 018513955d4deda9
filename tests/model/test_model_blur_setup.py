"""The blur operator's set-up: the compiled cell means against numpy's interpolation, and
the geometry kept between operators of one frame (issue 12: operator build)."""

from __future__ import annotations

import numpy as np

from uwlab.model import blur_geometry
from uwlab.model import blur_kernels as bk
from uwlab.model.assembly import make_blur_operator
from uwlab.model.blur import BlurOperator
from uwlab.model.geometry import trace
from uwlab.optics import HenyeyGreenstein, Water
from uwlab.scene import Camera, Light, Plane, Rig, Scene, SpotProfile


def _scene(water: Water, w: int = 40, h: int = 30) -> Scene:
    f = 0.9 * w
    cam = Camera(w, h, f, f, (w - 1) / 2, (h - 1) / 2)
    spot = SpotProfile(np.radians(30), np.radians(45))
    lights = [Light([0.2, 0, 0], [-0.1, 0, 1], [20.0, 18.0, 16.0], spot, "l")]
    plane = Plane(
        [0, 0, 1.4], [np.cos(0.4), 0.0, np.sin(0.4)], [0, 1, 0], (3.0, 2.0), albedo=[0.5] * 3
    )
    return Scene(Rig(cam, lights), water, [plane])


def _taper(r, r1, r2):
    t = np.clip((r - r1) / (r2 - r1), 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * t))


def test_cell_means_match_numpy_interpolation():
    """Far cells: np.interp of each table row times the window; near cells: the mean of
    the 4x4 sub-samples (written out here with numpy)."""
    rng = np.random.default_rng(5)
    la = np.log(np.geomspace(1e-7, 1.5, 200))
    tabs = rng.random((5, la.size))
    off = np.arange(-12, 13, dtype=np.float64)
    oy, ox = (o.ravel() for o in np.meshgrid(off, off, indexing="ij"))
    cell_angle, cell_px, r1, r2 = 0.02, 3.0, 10.0, 30.0
    for mode in (0, 1, 2):
        got = bk.cell_means(oy, ox, cell_angle, cell_px, mode, r1, r2, la, tabs.T.copy(), 1e-7, 3)

        def window(r, mode=mode):
            w = _taper(r, r1, r2)
            return (w, 1.0 - w, np.ones_like(r))[mode]

        r = np.hypot(oy, ox)
        lr = np.log(np.maximum(r * cell_angle, 1e-7))
        want = np.stack([np.interp(lr, la, t) for t in tabs], axis=1) * window(r * cell_px)[:, None]
        sub = (np.arange(4) + 0.5) / 4 - 0.5
        near = np.nonzero((np.abs(oy) <= 3) & (np.abs(ox) <= 3))[0]
        for m in near:
            rr = np.hypot(oy[m] + sub[:, None], ox[m] + sub[None, :]).ravel()
            lrr = np.log(np.maximum(rr * cell_angle, 1e-7))
            want[m] = [np.mean(np.interp(lrr, la, t) * window(rr * cell_px)) for t in tabs]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


def _water(g: float, c_scale: float = 1.0) -> Water:
    return Water(
        np.array([0.3, 0.1, 0.06]) * c_scale, np.array([0.3, 0.3, 0.3]), HenyeyGreenstein(g)
    )


def test_operators_of_one_frame_share_the_geometry_and_equal_fresh_builds():
    """A second operator of the same frame (other water) reuses the first's geometry and
    is the operator a fresh build gives; changed ranges are not served from the cache."""
    blur_geometry.clear_cache()
    scene = _scene(_water(0.9))
    geom = trace(scene)
    first = make_blur_operator(scene, geom)
    other = Scene(scene.rig, _water(0.8, 1.3), scene.surfaces)
    second = make_blur_operator(other, geom)
    assert second.fine.cell_flat is first.fine.cell_flat  # shared, not rebuilt
    assert second.fine.k_hat is not first.fine.k_hat  # each operator its own kernels
    blur_geometry.clear_cache()
    fresh = make_blur_operator(other, geom)
    x = np.random.default_rng(1).random(fresh.amp.shape)
    np.testing.assert_array_equal(second.forward(x), fresh.forward(x))
    np.testing.assert_array_equal(second.adjoint(x), fresh.adjoint(x))
    # the first operator's kernels are untouched by the second's
    blur_geometry.clear_cache()
    again = make_blur_operator(scene, geom)
    np.testing.assert_array_equal(first.forward(x), again.forward(x))
    # other ranges (same arrays' shapes): a new geometry
    cam = scene.camera
    rng2 = geom.range * 1.1
    moved = BlurOperator(
        geom.rays, geom.solid_angle, geom.shape, rng2, scene.water,
        float(np.sqrt(cam.fx * cam.fy)), cam.project, normals=geom.hit.normal,
    )  # fmt: skip
    assert moved.levels[0] > again.levels[0] * 1.09
    blur_geometry.clear_cache()
    moved_fresh = BlurOperator(
        geom.rays, geom.solid_angle, geom.shape, rng2, scene.water,
        float(np.sqrt(cam.fx * cam.fy)), cam.project, normals=geom.hit.normal,
    )  # fmt: skip
    np.testing.assert_array_equal(moved.forward(x), moved_fresh.forward(x))
