"""Plane texture mapping, depth-map normals and the camera's rays / solid angles,
checked against hand computations and closed forms."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uwlab.scene import Camera, DepthMap, Plane, load_scene

#: tolerance for quantities that are exact up to rounding
EXACT = 1e-12


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ------------------------------------------------------------------ plane mapping


def test_plane_texel_centres_hand_computation():
    # 2 m x 1 m plane at z = 2, texture 2 rows x 4 columns with values 10 j + i
    tex = (10.0 * np.arange(2)[:, None] + np.arange(4)[None, :])[..., None] / 100.0
    plane = Plane([0.1, -0.05, 2.0], [1, 0, 0], [0, 1, 0], (2.0, 1.0), albedo=tex)
    # by hand: corner = center - u w/2 - v h/2 = (-0.9, -0.55, 2);
    # texel (i=1, j=0) centre = corner + u * 2 * 1.5/4 + v * 1 * 0.5/2 = (-0.15, -0.30, 2)
    # texel (i=3, j=1) centre = corner + u * 2 * 3.5/4 + v * 1 * 1.5/2 = (0.85, 0.20, 2)
    points = np.array(
        [
            [-0.15, -0.30, 2.0],  # texel (1, 0): 0.01
            [0.85, 0.20, 2.0],  # texel (3, 1): 0.13
            [0.10, -0.30, 2.0],  # halfway between texels (1, 0) and (2, 0): 0.015
            [-0.15, -0.05, 2.0],  # halfway between rows 0 and 1 at column 1: 0.06
            [-0.89, -0.54, 2.0],  # inside the corner texel, outside the centres: clamped 0.00
        ]
    )
    hit = plane.intersect(_unit(points), 1)
    np.testing.assert_allclose(hit.albedo[:, 0], [0.01, 0.13, 0.015, 0.06, 0.0], atol=EXACT)
    np.testing.assert_allclose(hit.t, np.linalg.norm(points, axis=1), rtol=EXACT)
    np.testing.assert_allclose(hit.normal, np.tile([0.0, 0.0, -1.0], (5, 1)), atol=EXACT)
    # just outside the extent (x = 1.1 + 1e-6): no hit
    miss = plane.intersect(_unit([[1.1 + 1e-6, 0.0, 2.0]]), 1)
    assert np.isinf(miss.t[0])


def test_plane_mapping_on_a_tilted_rotated_plane():
    rng = np.random.default_rng(3)
    # u, v = R e_x, R e_y for a rotation R tilting the plane by ~30 deg about two axes
    a, b, c = np.radians([25.0, -30.0, 40.0])
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    rot = rz @ ry @ rx
    u, v = rot[:, 0], rot[:, 1]
    center = np.array([0.2, -0.1, 2.0])
    h_t, w_t = 5, 7
    tex = rng.random((h_t, w_t, 3))
    size = (0.7, 0.5)
    plane = Plane(center, u, v, size, albedo=tex)
    corner = center - u * size[0] / 2 - v * size[1] / 2
    ii, jj = np.meshgrid(np.arange(w_t), np.arange(h_t))
    pts = (
        corner
        + u * (size[0] * (ii.ravel()[:, None] + 0.5) / w_t)
        + v * (size[1] * (jj.ravel()[:, None] + 0.5) / h_t)
    )
    hit = plane.intersect(_unit(pts), 3)
    assert np.all(np.isfinite(hit.t))
    np.testing.assert_allclose(hit.albedo, tex[jj.ravel(), ii.ravel()], atol=1e-9)
    # the front normal faces the pinhole
    assert np.all(hit.normal @ (-center) > 0)


def test_png_top_left_pixel_is_texel_at_corner(tmp_path):
    rgb = np.full((4, 6, 3), 100, np.uint8)
    rgb[0, 0] = (255, 0, 0)
    cv2.imwrite(str(tmp_path / "tex.png"), rgb[..., ::-1])
    (tmp_path / "s.toml").write_text(
        """schema = "uwlab.scene/1"
rig = { camera = { width = 8, height = 6, fx = 10.0, fy = 10.0, cx = 3.5, cy = 2.5 } }
[water]
absorption = [0.1, 0.1, 0.1]
scattering = [0.1, 0.1, 0.1]
phase = { model = "isotropic" }

[[surfaces]]
type = "plane"
center = [0.0, 0.0, 1.0]
u_axis = [-1.0, 0.0, 0.0]
v_axis = [0.0, -1.0, 0.0]
size_m = [0.6, 0.4]
albedo_map = "tex.png"
"""
    )
    plane = load_scene(tmp_path / "s.toml").surfaces[0]
    # with u = -x and v = -y the corner texel lies at (+0.3, +0.2) - half a texel inwards
    corner_texel = np.array([0.3 - 0.05, 0.2 - 0.05, 1.0])
    hit = plane.intersect(_unit(corner_texel[None]), 3)
    np.testing.assert_allclose(hit.albedo[0], [1.0, 0.0, 0.0], atol=EXACT)


# ------------------------------------------------------------------ depth maps


def _tilted_plane_depth(cam: Camera, n: np.ndarray, d: float) -> np.ndarray:
    """Z of the plane n . X = -d along each pixel ray (n faces the camera)."""
    rays = cam.rays()
    t = -d / (rays @ n)
    return t * rays[..., 2]


def test_depth_map_normals_of_tilted_plane_are_analytic():
    cam = Camera(40, 30, 30.0, 32.0, 19.5, 14.5)
    n = _unit([0.3, -0.2, -1.0])  # towards the camera
    z = _tilted_plane_depth(cam, n, 1.5)
    z[10:13, 20:22] = 0.0  # a hole: 0 means no surface
    dm = DepthMap(z, cam.rays(), albedo=np.array([0.5]))
    ok = np.isfinite(dm.depth)
    assert ok.sum() == 40 * 30 - 6
    # chords of a plane lie in the plane, so the normal is exact, also next to the hole
    np.testing.assert_allclose(dm.normals[ok], np.broadcast_to(n, (ok.sum(), 3)), atol=1e-9)
    # the points lie on the plane
    np.testing.assert_allclose(dm.points[ok] @ n, -1.5, atol=1e-12)


def test_depth_map_png_through_loader_metres(tmp_path):
    cam = Camera(16, 12, 20.0, 20.0, 7.5, 5.5)
    mm = np.full((12, 16), 1500, np.uint16)
    mm[0, 0] = 0
    mm[5, 7] = 1234
    cv2.imwrite(str(tmp_path / "d.png"), mm)
    (tmp_path / "s.toml").write_text(
        """schema = "uwlab.scene/1"
rig = { camera = { width = 16, height = 12, fx = 20.0, fy = 20.0, cx = 7.5, cy = 5.5 } }

[water]
channels = ["G"]
absorption = [0.1]
scattering = [0.1]
phase = { model = "hg", g = 0.5 }

[[surfaces]]
type = "depth_map"
depth = "d.png"
albedo = [0.5]
"""
    )
    dm = load_scene(tmp_path / "s.toml").surfaces[0]
    assert isinstance(dm, DepthMap)
    assert np.isnan(dm.depth[0, 0])
    assert dm.depth[5, 7] == pytest.approx(1.234, abs=EXACT)
    assert dm.depth[3, 3] == pytest.approx(1.5, abs=EXACT)
    # the 3-D point of pixel (u=7, v=5): Z = 1.234, X = (7 - 7.5)/20 Z, Y = (5 - 5.5)/20 Z
    np.testing.assert_allclose(dm.points[5, 7], [-0.025 * 1.234, -0.025 * 1.234, 1.234], atol=1e-12)
    assert cam.shape == dm.depth.shape


# ------------------------------------------------------------------ camera


def _rect_solid_angle(x1, x2, y1, y2):
    """Solid angle of the rectangle [x1, x2] x [y1, y2] on the plane z = 1 (closed form)."""

    def f(x, y):
        return np.arctan(x * y / np.sqrt(1.0 + x * x + y * y))

    return f(x2, y2) - f(x1, y2) - f(x2, y1) + f(x1, y1)


def test_pixel_solid_angles_sum_to_image_rectangle():
    cam = Camera(64, 48, 50.0, 55.0, 30.0, 25.0)  # off-centre principal point, wide field
    omega = cam.pixel_solid_angle()
    x1, x2 = (-0.5 - cam.cx) / cam.fx, (cam.width - 0.5 - cam.cx) / cam.fx
    y1, y2 = (-0.5 - cam.cy) / cam.fy, (cam.height - 0.5 - cam.cy) / cam.fy
    exact = _rect_solid_angle(x1, x2, y1, y2)
    assert omega.sum() == pytest.approx(exact, rel=1e-4)
    # per pixel against the exact solid angle of the pixel's own rectangle
    u, v = 5, 40
    px = _rect_solid_angle(
        (u - 0.5 - cam.cx) / cam.fx,
        (u + 0.5 - cam.cx) / cam.fx,
        (v - 0.5 - cam.cy) / cam.fy,
        (v + 0.5 - cam.cy) / cam.fy,
    )
    assert omega[v, u] == pytest.approx(px, rel=1e-4)


def test_undistorted_rays_closed_form():
    cam = Camera(8, 6, 10.0, 12.0, 3.5, 2.5)
    r = cam.rays()
    d = np.array([(5 - 3.5) / 10.0, (1 - 2.5) / 12.0, 1.0])
    np.testing.assert_allclose(r[1, 5], d / np.linalg.norm(d), atol=EXACT)


def test_distorted_rays_reproject_with_cv2_projectpoints():
    dist = (-0.25, 0.08, 0.001, -0.0015, 0.0)
    cam = Camera(80, 60, 70.0, 70.0, 39.5, 29.5, dist)
    rays = cam.rays()
    uv, _ = cv2.projectPoints(
        rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, np.asarray(dist)
    )
    v, u = np.mgrid[0:60, 0:80]
    np.testing.assert_allclose(uv.reshape(60, 80, 2)[..., 0], u, atol=1e-6)
    np.testing.assert_allclose(uv.reshape(60, 80, 2)[..., 1], v, atol=1e-6)
    # undistortion is not the identity here (the test would be empty otherwise)
    plain = Camera(80, 60, 70.0, 70.0, 39.5, 29.5).rays()
    assert np.max(np.linalg.norm(rays - plain, axis=-1)) > 1e-2


def _triangle_solid_angle(a, b, c):
    """Van Oosterom & Strackee (1983): solid angle of the spherical triangle of unit a, b, c."""
    num = abs(np.einsum("...i,...i", a, np.cross(b, c)))
    den = (
        1.0
        + np.einsum("...i,...i", a, b)
        + np.einsum("...i,...i", b, c)
        + np.einsum("...i,...i", c, a)
    )
    return 2.0 * np.arctan2(num, den)


def test_distorted_pixel_solid_angle_against_corner_rays():
    dist = (-0.25, 0.08, 0.001, -0.0015, 0.0)
    cam = Camera(80, 60, 70.0, 70.0, 39.5, 29.5, dist)
    omega = cam.pixel_solid_angle()
    v, u = np.mgrid[0:60:7, 0:80:9].astype(float)
    c00 = cam.rays_at(u - 0.5, v - 0.5)
    c10 = cam.rays_at(u + 0.5, v - 0.5)
    c11 = cam.rays_at(u + 0.5, v + 0.5)
    c01 = cam.rays_at(u - 0.5, v + 0.5)
    quad = _triangle_solid_angle(c00, c10, c11) + _triangle_solid_angle(c00, c11, c01)
    np.testing.assert_allclose(omega[v.astype(int), u.astype(int)], quad, rtol=2e-3)
