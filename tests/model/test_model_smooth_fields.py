"""The error-controlled grid of illumination scatter (ADR 0007) against the same quadrature
evaluated at every pixel (the `exact` path's point-wise evaluation, ``isc_points = 0``)."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.model import components as comp
from uwlab.model.geometry import trace
from uwlab.optics import HenyeyGreenstein, Water
from uwlab.scene import Camera, Light, Plane, Rig, Scene, SpotProfile
from uwlab.scene.surfaces import DepthMap

#: interpolated vs point-wise E_sc (relative, where E_sc is above 1e-3 of its maximum)
P90_TOL = 3e-3
MAX_TOL = 1e-2


def _rig(width: int, height: int) -> tuple[Camera, list[Light]]:
    f = 90.0 * width / 96
    cam = Camera(width, height, f, f, (width - 1) / 2, (height - 1) / 2)
    spot = SpotProfile(np.radians(25.0), np.radians(40.0))
    lights = [
        Light(np.array([s * 0.25, 0, 0]), np.array([-s * 0.25, 0, 1.5]), np.full(3, 25.0), spot)
        for s in (-1, 1)
    ]
    return cam, lights


WATER = Water(np.array([0.35, 0.12, 0.10]), np.array([0.2, 0.25, 0.3]), HenyeyGreenstein(0.9))


def tilted_scene(width: int = 96, height: int = 64) -> Scene:
    cam, lights = _rig(width, height)
    a = np.radians(30.0)
    plane = Plane(
        center=np.array([0.0, 0.0, 1.5]),
        u_axis=np.array([np.cos(a), 0.0, np.sin(a)]),
        v_axis=np.array([0.0, 1.0, 0.0]),
        size=(6.0, 4.0),
        albedo=np.array([0.5, 0.5, 0.5]),
    )
    return Scene(Rig(cam, lights, None), WATER, [plane])


def step_scene(width: int = 96, height: int = 64) -> Scene:
    """A relief with a box in front of it: a 0.4 m depth step."""
    cam, lights = _rig(width, height)
    yy, xx = np.mgrid[0:height, 0:width]
    z = 1.5 + 0.3 * np.sin(xx / width * 6.0) * np.cos(yy / height * 4.0)
    z[(xx > width * 0.6) & (yy > height * 0.5)] = 1.1
    rays = cam.rays().reshape(height, width, 3)
    dm = DepthMap(depth=z, rays=rays, albedo=np.full(3, 0.5))
    return Scene(Rig(cam, lights, None), WATER, [dm])


def _fast_and_pointwise(scene: Scene) -> tuple[np.ndarray, np.ndarray, int, object]:
    geom = trace(scene)
    calls: list[int] = []
    orig = comp.scatter_irradiance_points_waters

    def counting(points, *a, **k):  # type: ignore[no-untyped-def]
        calls.append(points.shape[0])
        return orig(points, *a, **k)

    mp = pytest.MonkeyPatch()
    mp.setattr(comp, "scatter_irradiance_points_waters", counting)
    try:
        fast = comp.scatter_irradiance(geom, scene.water)
    finally:
        mp.undo()
    ref = comp.scatter_irradiance(geom, scene.water, quad=comp.Quadrature(isc_points=0))
    assert calls, "the point evaluations were not counted"
    return fast, ref, sum(calls), geom


def _rel(fast: np.ndarray, ref: np.ndarray) -> np.ndarray:
    lit = ref.max(axis=1) > 1e-3 * ref.max()
    err = np.abs(fast - ref) / np.maximum(ref, 1e-300)
    return np.where(lit[:, None], err, 0.0).max(axis=1)


def test_tilted_plane_needs_few_points_and_matches_pointwise():
    fast, ref, n_points, geom = _fast_and_pointwise(tilted_scene())
    err = _rel(fast, ref)
    assert np.quantile(err, 0.9) < P90_TOL, np.quantile(err, 0.9)
    assert err.max() < MAX_TOL, err.max()
    # the range-spread rule this replaces evaluated every pixel of a cell whose corners
    # spread by 5 % in range: on this plane about a quarter of the pixels
    assert n_points < 0.2 * fast.shape[0], n_points


def test_depth_step_is_not_interpolated_across():
    fast, ref, n_points, geom = _fast_and_pointwise(step_scene())
    err = _rel(fast, ref)
    h, w = geom.shape  # type: ignore[attr-defined]
    yy, xx = np.mgrid[0:h, 0:w]
    near_step = (
        ((np.abs(xx - w * 0.6) < 3) & (yy > h * 0.5 - 3))
        | ((np.abs(yy - h * 0.5) < 3) & (xx > w * 0.6 - 3))
    ).reshape(-1)
    # the reverted surface-aware interpolation was 21 % off at such a step
    assert err[near_step].max() < MAX_TOL, err[near_step].max()
    assert np.quantile(err, 0.9) < P90_TOL, np.quantile(err, 0.9)
    assert err.max() < MAX_TOL, err.max()
    assert n_points < fast.shape[0]


def test_two_waters_in_one_pass_are_each_what_they_are_alone():
    """render's depth maps evaluate single scattering's and the all-orders model's E_sc
    (and both backscatters) in one pass: the same points give the same numbers as each
    water alone, and the shared grid meets the tolerance for both."""
    from uwlab.model.similar_waters import SimilarWaters

    scene = step_scene()
    geom = trace(scene)
    other = SimilarWaters.of(WATER).scattered
    idx = np.nonzero(geom.valid)[0][::7]
    pts, nrm = geom.points[idx], geom.hit.normal[idx]
    both = comp.scatter_irradiance_points_waters(pts, nrm, [WATER, other], geom.lights)
    for i, w in enumerate((WATER, other)):
        alone = comp.scatter_irradiance_points(pts, nrm, w, geom.lights)
        np.testing.assert_allclose(both[:, i], alone, rtol=1e-13, atol=0)
        bs_alone = comp.backscatter_rays(geom.rays[idx], geom.range[idx], w, geom.lights)
        bs_both = comp.backscatter_rays_waters(
            geom.rays[idx], geom.range[idx], [WATER, other], geom.lights
        )[:, i]
        np.testing.assert_allclose(bs_both, bs_alone, rtol=1e-13, atol=0)
    assert np.any(np.abs(both[:, 0] - both[:, 1]) > 0.05 * both[:, 0])  # distinct waters
    fields = comp.scatter_irradiance_waters(geom, [WATER, other])
    for w, fast in zip((WATER, other), fields, strict=True):
        ref = comp.scatter_irradiance(geom, w, quad=comp.Quadrature(isc_points=0))
        err = _rel(fast, ref)
        assert np.quantile(err, 0.9) < P90_TOL, np.quantile(err, 0.9)
        assert err.max() < MAX_TOL, err.max()
