"""Pixel footprints on planes (issue 10 item 6) against closed forms and dense sampling."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.scene import Camera, Plane
from uwlab.scene.footprint import pixel_corners, plane_footprint, quad_footprint


def _moebius_box_mean(tex1d: np.ndarray, a: float, size_u: float, x0: float, x1: float) -> float:
    """Closed form: mean over image x in [x0, x1] (normalised coordinates) of the
    bilinear (here linear) texture ``tex1d`` on the plane through (0, 0, 1) with
    u = (cos a, 0, sin a), v = (0, 1, 0), extent ``size_u`` along u.

    On that plane the texture coordinate is a Moebius function of x alone:
    X(x) = A g(x) + B with A, B constants, g = (x cos a + sin a) / (cos a - x sin a), and
    int g dx = -cot(a) x - ln(cos a - x sin a) / sin(a)^2, so each linear piece of the
    texture integrates in closed form between the breakpoints X = texel centres.
    """
    wt = tex1d.size
    ca, sa = np.cos(a), np.sin(a)
    # X = s_m / size_u * wt - 0.5, s_m = cos(a) g(x) - sin a + size_u / 2
    A = ca * wt / size_u
    B = (-sa + size_u / 2) * wt / size_u - 0.5

    def X(x: float) -> float:
        return A * (x * ca + sa) / (ca - x * sa) + B

    def x_of(xt: float) -> float:
        g = (xt - B) / A
        return (g * ca - sa) / (ca + g * sa)

    def int_g(x: float) -> float:
        return -ca / sa * x - np.log(ca - x * sa) / sa**2

    xs = [x0, x1]
    for k in range(wt):
        xk = x_of(float(k))
        if x0 < xk < x1:
            xs.append(xk)
    xs.sort()
    total = 0.0
    for lo, hi in zip(xs[:-1], xs[1:], strict=True):
        mid = X(0.5 * (lo + hi))
        k = int(np.clip(np.floor(mid), 0, wt - 2))
        if mid <= 0:
            total += tex1d[0] * (hi - lo)
            continue
        if mid >= wt - 1:
            total += tex1d[-1] * (hi - lo)
            continue
        # f = T_k + (T_{k+1} - T_k) (X - k), X = A g + B
        beta = tex1d[k + 1] - tex1d[k]
        alpha = tex1d[k] - beta * k
        total += alpha * (hi - lo) + beta * (A * (int_g(hi) - int_g(lo)) + B * (hi - lo))
    return total / (x1 - x0)


@pytest.mark.parametrize("tilt_deg", [10.0, 40.0])
def test_stripes_on_tilted_plane_match_closed_form(tilt_deg: float) -> None:
    """Fine stripes (0.1 / 0.8, 2 texels each, ~0.7 pixel per texel) on a plane tilted
    about the vertical: the footprint mean of each pixel is the closed-form box integral;
    the pixel-centre sample is far off."""
    a = np.radians(tilt_deg)
    f = 1000.0
    cam = Camera(64, 4, f, f, 31.5, 1.5)
    wt = 512
    tex1d = np.where((np.arange(wt) // 2) % 2 == 0, 0.1, 0.8)
    size_u = 0.36
    tex = np.broadcast_to(tex1d[None, :, None], (3, wt, 1)).copy()
    plane = Plane(
        center=np.array([0.0, 0.0, 1.0]),
        u_axis=np.array([np.cos(a), 0.0, np.sin(a)]),
        v_axis=np.array([0.0, 1.0, 0.0]),
        size=(size_u, 0.2),
        albedo=tex,
    )
    row = 2 * cam.width + np.arange(cam.width)  # a row of whole pixels on the plane
    fp = plane_footprint(plane, cam, row)
    ref = np.array(
        [
            _moebius_box_mean(tex1d, a, size_u, (u - 0.5 - cam.cx) / f, (u + 0.5 - cam.cx) / f)
            for u in range(cam.width)
        ]
    )
    np.testing.assert_array_equal(fp.cover, 1.0)
    # uniform in plane area vs uniform in image area: 3 tan(a) / f relative weight slope
    err = np.max(np.abs(fp.mean[:, 0] - ref))
    assert err < 2.0 * np.tan(a) / f * 0.7
    point = plane.intersect(cam.rays().reshape(-1, 3)[row], 1).albedo[:, 0]
    assert np.mean(np.abs(point - ref)) > 0.05  # what point sampling got wrong


def test_cover_of_fronto_square_is_product_of_overlaps() -> None:
    """A fronto-parallel rectangle with edges off the pixel grid: the cover of each pixel
    is the product of the 1-D overlaps of the pixel with the rectangle's image."""
    f = 100.0
    cam = Camera(12, 10, f, f, 5.5, 4.5)
    z = 2.0
    lo_u, hi_u, lo_v, hi_v = 2.3, 7.85, 1.6, 6.2  # image extent in pixel coordinates
    cx_m = ((lo_u + hi_u) / 2 - cam.cx) / f * z
    cy_m = ((lo_v + hi_v) / 2 - cam.cy) / f * z
    plane = Plane(
        center=np.array([cx_m, cy_m, z]),
        u_axis=np.array([1.0, 0.0, 0.0]),
        v_axis=np.array([0.0, 1.0, 0.0]),
        size=((hi_u - lo_u) / f * z, (hi_v - lo_v) / f * z),
        radiance=np.ones(3),
    )
    fp = plane_footprint(plane, cam)
    u = np.arange(cam.width)
    v = np.arange(cam.height)
    ou = np.clip(np.minimum(u + 0.5, hi_u) - np.maximum(u - 0.5, lo_u), 0, 1)
    ov = np.clip(np.minimum(v + 0.5, hi_v) - np.maximum(v - 0.5, lo_v), 0, 1)
    np.testing.assert_allclose(fp.cover.reshape(cam.shape), ov[:, None] * ou[None, :], atol=1e-9)
    on = fp.cover > 0
    np.testing.assert_allclose(fp.mean[on], 1.0, atol=1e-12)


def _dense(cam: Camera, plane: Plane, pixels: np.ndarray, n: int) -> tuple:
    """Box filter by n x n sub-rays through the camera model (cv2 undistortion) and the
    plane's own point lookup."""
    o = (np.arange(n) + 0.5) / n - 0.5
    cover, mean = [], []
    w = cam.width
    for p in pixels:
        v, u = divmod(int(p), w)
        uu, vv = np.meshgrid(u + o, v + o)
        hit = plane.intersect(cam.rays_at(uu.ravel(), vv.ravel()), 3)
        ok = np.isfinite(hit.t)
        cover.append(ok.mean())
        mean.append(hit.albedo[ok].mean(axis=0) if ok.any() else np.full(3, np.nan))
    return np.array(cover), np.array(mean)


def test_random_texture_distorted_tilted_against_dense_sampling() -> None:
    """A random texture on a plane tilted 50 deg (texels from 3 pixels down to 0.3 pixel
    wide), a camera with strong distortion: cover and mean against 300 x 300 sub-rays."""
    rng = np.random.default_rng(7)
    cam = Camera(48, 36, 300.0, 300.0, 23.2, 17.9, dist=(-0.3, 0.12, 0.001, -0.002, 0.0))
    a = np.radians(50.0)
    plane = Plane(
        center=np.array([0.01, -0.005, 0.5]),
        u_axis=np.array([np.cos(a), 0.1, np.sin(a)]),
        v_axis=np.array([0.0, 1.0, 0.05]),
        size=(0.09, 0.05),
        albedo=rng.random((40, 70, 3)),
    )
    fp = plane_footprint(plane, cam)
    pix = rng.choice(cam.width * cam.height, 80, replace=False)
    cover, mean = _dense(cam, plane, pix, 300)
    assert np.max(np.abs(fp.cover[pix] - cover)) < 4e-3  # 1 / (2 * 300) sampling + weight
    full = cover > 0.999
    assert full.sum() > 20
    assert np.max(np.abs(fp.mean[pix][full] - mean[full])) < 2e-3
    # centroids lie on the plane, inside the footprint's pixel
    on = fp.cover[pix] > 0
    uv = cam.project(fp.centroid[pix][on])
    v, u = np.divmod(pix[on], cam.width)
    assert np.max(np.abs(uv[:, 0] - u)) <= 0.5 + 1e-6
    assert np.max(np.abs(uv[:, 1] - v)) <= 0.5 + 1e-6


def test_quads_agree_with_whole_pixels_and_split_exactly() -> None:
    """The four quarter cells of a pixel add up to the pixel (cover and integral) on a
    fronto-parallel plane rotated in its plane, where plane area is proportional to image
    area: footprints from 1/3 texel to 4 texels wide, partly off the plane."""
    rng = np.random.default_rng(3)
    cam = Camera(20, 16, 80.0, 80.0, 9.3, 7.6)
    r = np.radians(23.0)
    plane = Plane(
        center=np.array([0.02, 0.0, 1.0]),
        u_axis=np.array([np.cos(r), np.sin(r), 0.0]),
        v_axis=np.array([-np.sin(r), np.cos(r), 0.0]),
        size=(0.2, 0.15),
        albedo=rng.random((60, 5, 3)),
    )
    whole = plane_footprint(plane, cam)
    xy = pixel_corners(cam)
    mid = 0.5 * (xy[:-1, :-1] + xy[1:, 1:])
    eu = 0.5 * (xy[:-1, :-1] + xy[:-1, 1:])  # top edge midpoints
    ed = 0.5 * (xy[1:, :-1] + xy[1:, 1:])
    el = 0.5 * (xy[:-1, :-1] + xy[1:, :-1])
    er = 0.5 * (xy[:-1, 1:] + xy[1:, 1:])
    tl, tr, br, bl = xy[:-1, :-1], xy[:-1, 1:], xy[1:, 1:], xy[1:, :-1]
    quads = [
        np.stack([tl, eu, mid, el], axis=2),
        np.stack([eu, tr, er, mid], axis=2),
        np.stack([mid, er, br, ed], axis=2),
        np.stack([el, mid, ed, bl], axis=2),
    ]
    parts = [quad_footprint(plane, q.reshape(-1, 4, 2)) for q in quads]
    cover = sum(p.cover for p in parts) / 4
    integral = sum(p.cover[:, None] * p.mean for p in parts) / 4
    np.testing.assert_allclose(cover, whole.cover, atol=1e-12)
    np.testing.assert_allclose(integral, whole.cover[:, None] * whole.mean, atol=1e-12)
