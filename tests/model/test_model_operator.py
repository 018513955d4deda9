"""The affine operator: dot test, linearity in albedo, agreement with render()."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.model import build_operator, render
from uwlab.model.assembly import make_blur_operator
from uwlab.model.exact import exact_blur
from uwlab.model.geometry import trace
from uwlab.model.linops import dottest
from uwlab.optics import HenyeyGreenstein, Water
from uwlab.scene import Camera, DepthMap, Light, Plane, Rig, Scene, SpotProfile

DOT_TOL = 1e-5


def _lights():
    spot = SpotProfile(np.radians(30), np.radians(45))
    return [
        Light([-0.25, 0, 0], [0.2, 0, 1], [20.0, 18.0, 16.0], spot, "port"),
        Light([0.25, 0, 0], [-0.2, 0, 1], [20.0, 18.0, 16.0], spot, "starboard"),
    ]


def _checker(h: int, w: int, n: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return np.where(((yy // n + xx // n) % 2) == 0, 0.8, 0.1)[..., None] * np.ones(3)


def _plane_scene(w: int = 64, h: int = 48, tilt: float = 0.0) -> Scene:
    f = 0.9 * w
    cam = Camera(w, h, f, f, (w - 1) / 2, (h - 1) / 2)
    u = [np.cos(tilt), 0.0, np.sin(tilt)]
    plane = Plane([0, 0, 1.5], u, [0, 1, 0], (3.0, 2.0), albedo=_checker(20, 30, 2))
    water = Water([0.3, 0.1, 0.06], [0.3, 0.3, 0.3], HenyeyGreenstein(0.9))
    return Scene(Rig(cam, _lights()), water, [plane])


def _depth_scene(w: int = 64, h: int = 48) -> Scene:
    f = 0.9 * w
    cam = Camera(w, h, f, f, (w - 1) / 2, (h - 1) / 2)
    rays = cam.rays()
    yy, xx = np.mgrid[0:h, 0:w]
    depth = 1.2 + 0.4 * xx / w + 0.1 * np.sin(yy / 5.0)
    depth[:5, :8] = 0.0  # a hole (open water)
    water = Water([0.3, 0.1, 0.06], [0.3, 0.3, 0.3], HenyeyGreenstein(0.8))
    return Scene(Rig(cam, _lights()), water, [DepthMap(depth, rays, albedo=[0.5, 0.5, 0.5])])


@pytest.mark.parametrize("make", [_plane_scene, _depth_scene])
def test_dot_test(make):
    op = build_operator(make())
    dottest(op.forward, op.adjoint, op.shape, rng=3, rtol=DOT_TOL)


@pytest.mark.parametrize("stored", [True, False], ids=["stored-near", "on-the-fly-near"])
@pytest.mark.parametrize("make", [_plane_scene, _depth_scene])
def test_blur_operator_dot_test(make, stored):
    """The blur alone, on source flux (N, C), both near-field paths; replicate and none."""
    scene = make()
    blur = make_blur_operator(scene, trace(scene))
    assert blur.enabled
    if stored:
        assert blur.precompute_near()
    n, nc = blur.amp.shape
    dottest(blur.forward, blur.adjoint, (n, nc), rng=4, rtol=DOT_TOL)


def test_operator_is_linear():
    op = build_operator(_plane_scene())
    rng = np.random.default_rng(4)
    x, z = rng.random(op.shape), rng.random(op.shape)
    lhs = op.forward(2.0 * x - 0.5 * z)
    rhs = 2.0 * op.forward(x) - 0.5 * op.forward(z)
    # the blur's FFTs run in float32: compare against the image's scale
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-6 * np.abs(rhs).max())


def test_render_is_affine_in_albedo():
    scene = _plane_scene()
    full = render(scene)
    scene.surfaces[0].albedo = scene.surfaces[0].albedo * 0.5
    half = render(scene)
    for name in ("direct", "blur", "illumination_scatter"):
        scale = np.abs(full[name]).max()
        np.testing.assert_allclose(
            half[name], 0.5 * full[name], rtol=1e-5, atol=1e-6 * scale, err_msg=name
        )
    np.testing.assert_allclose(half["backscatter"], full["backscatter"], rtol=1e-6)


def test_operator_reproduces_render_inside_the_image():
    """op.apply(albedo seen by each pixel) = render total, away from supersampled edges."""
    scene = _plane_scene()
    out = render(scene)
    op = build_operator(scene)
    albedo = trace(scene).hit.albedo.reshape(op.shape)
    model = op.apply(albedo)
    inner = (slice(4, -4), slice(4, -4))
    np.testing.assert_allclose(model[inner], out["total"][inner], rtol=2e-4)


@pytest.mark.parametrize("tilt,median_tol,p90_tol", [(0.0, 0.025, 0.045), (0.5, 0.025, 0.045)])
def test_fast_blur_deviation_from_the_exact_path(tilt, median_tol, p90_tol):
    """Measured deviation of the fast blur operator from brute-force quadrature (ADR 0002)."""
    scene = _plane_scene(96, 72, tilt)
    fast = render(scene, components=["blur"])["blur"].reshape(-1, 3)
    geom = trace(scene)
    h, w = geom.shape
    pixels = np.concatenate(
        [(h // 2) * w + np.arange(2, w - 2, 6), np.arange(2, h - 2, 6) * w + w // 2]
    )
    exact = exact_blur(scene, geom, pixels=pixels)[pixels]
    rel = np.abs(fast[pixels] - exact) / exact
    assert np.median(rel) < median_tol
    assert np.percentile(rel, 90) < p90_tol
