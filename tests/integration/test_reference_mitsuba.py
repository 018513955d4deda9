"""Self-tests of the Mitsuba 3 scene converter against closed forms computed here.

Each test renders a tiny image (<= 64 x 48) at low sample counts. The closed forms
(Beer-Lambert direct light, spot falloff, single-scattering backscatter by quadrature,
pinhole projection, formats.md texture mapping) are written out in the tests, not taken
from uwlab's model.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mitsuba")

from uwlab.optics import HenyeyGreenstein, Isotropic, PhaseFunction, Water  # noqa: E402
from uwlab.optics.phase import FournierForand  # noqa: E402
from uwlab.reference.mitsuba_scene import phase_dict, render_mitsuba  # noqa: E402
from uwlab.scene import (  # noqa: E402
    Camera,
    IsotropicProfile,
    Light,
    Plane,
    Rig,
    Scene,
    SpotProfile,
)

pytestmark = pytest.mark.reference

W, H, F = 64, 48, 60.0
BLOCK_TOL = 0.03  # 8x8-block Monte Carlo + discretisation tolerance (relative)
MEAN_TOL = 0.01  # tolerance of means over many pixels (relative)


def _pixel_rays(cam: Camera) -> np.ndarray:
    v, u = np.mgrid[0 : cam.height, 0 : cam.width].astype(float)
    d = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _blocks(img: np.ndarray, n: int = 8) -> np.ndarray:
    h, w = img.shape[0] // n * n, img.shape[1] // n * n
    x = img[:h, :w]
    return x.reshape(h // n, n, w // n, n, *x.shape[2:]).mean(axis=(1, 3))


def _fronto_scene(light: Light, a, b, *, depth: float = 1.5, albedo=(0.8, 0.5, 0.3), phase=None):
    cam = Camera(W, H, F, F, (W - 1) / 2, (H - 1) / 2)
    water = Water(np.asarray(a, float), np.asarray(b, float), phase or Isotropic())
    plane = Plane([0.0, 0.0, depth], (1, 0, 0), (0, 1, 0), (4.0, 3.0), albedo=np.asarray(albedo))
    return Scene(Rig(cam, [light]), water, [plane])


def _direct_closed_form(scene: Scene, depth: float) -> np.ndarray:
    """model.md component 1 for a fronto-parallel plane z = depth, normal -z."""
    cam, light = scene.camera, scene.lights[0]
    d = _pixel_rays(cam)
    x = d * (depth / d[..., 2])[..., None]
    rng = np.linalg.norm(x, axis=-1)
    to_l = light.position - x
    s = np.linalg.norm(to_l, axis=-1)
    cos_i = np.clip((to_l @ np.array([0.0, 0.0, -1.0])) / s, 0, None)
    ax = light.direction
    theta = np.arccos(np.clip(-(to_l @ ax) / s, -1, 1))
    prof = _mitsuba_spot(theta, light.profile) if isinstance(light.profile, SpotProfile) else 1.0
    c = scene.water.extinction
    albedo = np.asarray(scene.surfaces[0].albedo)
    e = (light.intensity * (prof * cos_i / s**2)[..., None]) * np.exp(-c * s[..., None])
    return albedo / np.pi * e * np.exp(-c * rng[..., None])


def _mitsuba_spot(theta: np.ndarray, p: SpotProfile) -> np.ndarray:
    """Mitsuba 3 spot: 1 inside beam_width, linear in angle to 0 at cutoff_angle."""
    ramp = (p.cutoff - theta) / (p.cutoff - p.beam)
    return np.where(theta <= p.beam, 1.0, np.where(theta < p.cutoff, ramp, 0.0))


def test_direct_b0_matches_beer_lambert():
    light = Light([0.1, -0.05, 0.0], [0, 0, 1], [2.0, 1.5, 1.0], IsotropicProfile())
    scene = _fronto_scene(light, a=[0.1, 0.3, 0.5], b=[0.0, 0.0, 0.0])
    imgs, sec = render_mitsuba(scene, spp=1024, components=["direct"])
    ref = _direct_closed_form(scene, 1.5)
    got = imgs["direct"].astype(float)
    assert imgs["direct"].shape == (H, W, 3) and imgs["direct"].dtype == np.float32
    rel_mean = got.sum(axis=(0, 1)) / ref.sum(axis=(0, 1)) - 1
    assert np.all(np.abs(rel_mean) < MEAN_TOL), rel_mean
    rel_block = _blocks(got) / _blocks(ref) - 1
    assert np.abs(rel_block).max() < BLOCK_TOL, np.abs(rel_block).max()
    assert sec > 0
    # b = 0: nothing but direct light (the same-seed differences cancel exactly)
    other = render_mitsuba(scene, spp=8, components=["backscatter", "blur_isc"])[0]
    assert np.all(other["backscatter"] == 0) and np.all(other["blur_isc"] == 0)


def test_spot_falloff_and_axis():
    # a tilted spot: the bright disc is off-centre, the ramp is Mitsuba's linear falloff
    prof = SpotProfile(np.radians(10.0), np.radians(25.0))
    light = Light([0.0, 0.0, 0.0], [0.15, -0.1, 1.0], [3.0, 3.0, 3.0], prof)
    scene = _fronto_scene(light, a=[0.05] * 3, b=[0.0] * 3, depth=1.0, albedo=(0.6, 0.6, 0.6))
    got = render_mitsuba(scene, spp=256, components=["direct"])[0]["direct"][..., 0]
    ref = _direct_closed_form(scene, 1.0)[..., 0]
    # compare away from the two kinks (beam and cutoff), where pixel means = centre values
    d = _pixel_rays(scene.camera)
    theta = np.arccos(np.clip(d @ light.direction, -1, 1))
    smooth = (np.abs(theta - prof.beam) > 0.02) & (np.abs(theta - prof.cutoff) > 0.02)
    ramp = smooth & (theta > prof.beam) & (theta < prof.cutoff)
    inside = smooth & (theta < prof.beam)
    for sel in (ramp, inside):
        assert sel.sum() > 30
        ratio = got[sel].sum() / ref[sel].sum()
        assert abs(ratio - 1) < MEAN_TOL, ratio
    assert np.all(got[theta > prof.cutoff + 0.02] == 0)
    # uwlab's own SpotProfile follows the same definition
    np.testing.assert_allclose(prof.relative(np.cos(theta)), _mitsuba_spot(theta, prof), atol=1e-12)


def _probe(img: np.ndarray, cam: Camera, p: np.ndarray) -> np.ndarray:
    u = cam.cx + cam.fx * p[0] / p[2]
    v = cam.cy + cam.fy * p[1] / p[2]
    return img[int(round(v)), int(round(u))]


@pytest.mark.parametrize(
    "u_axis, v_axis",
    [
        ((1, 0, 0), (0, 1, 0)),
        ((1, 0, 0), (0, -1, 0)),
        ((0, 1, 0), (1, 0, 0)),
        ((-1, 0, 1), (0, 1, 0)),
    ],
)
def test_texture_orientation_follows_formats_md(u_axis, v_axis):
    # 2 x 2 texture, four colours; texel (j, i) centre lies at
    # corner + u * w (i + 0.5) / 2 + v * h (j + 0.5) / 2, corner = center - u w/2 - v h/2
    tex = np.zeros((2, 2, 3))
    tex[0, 0], tex[0, 1], tex[1, 0], tex[1, 1] = (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)
    cam = Camera(W, H, F, F, (W - 1) / 2, (H - 1) / 2)
    light = Light([0.0, 0.0, 0.0], [0, 0, 1], [1.0, 1.0, 1.0], IsotropicProfile())
    center = np.array([0.0, 0.0, 2.0])
    size = (1.2, 0.9)
    plane = Plane(center, u_axis, v_axis, size, albedo=tex)
    scene = Scene(Rig(cam, [light]), Water([1e-3] * 3, [0.0] * 3, Isotropic()), [plane])
    img = render_mitsuba(scene, spp=16, components=["direct"])[0]["direct"]
    u = np.asarray(u_axis, float) / np.linalg.norm(u_axis)
    v = np.asarray(v_axis, float) / np.linalg.norm(v_axis)
    corner = center - u * size[0] / 2 - v * size[1] / 2
    for j in range(2):
        for i in range(2):
            p = corner + u * size[0] * (i + 0.5) / 2 + v * size[1] * (j + 0.5) / 2
            px = _probe(img, cam, p)
            colour = px / px.max()
            np.testing.assert_allclose(colour, tex[j, i], atol=0.1, err_msg=f"texel {(j, i)}")


@pytest.mark.parametrize("cx, cy", [(31.5, 23.5), (40.0, 20.0), (25.0, 30.0)])
def test_principal_point_offset(cx, cy):
    cam = Camera(W, H, F, F, cx, cy)
    p = np.array([0.3, -0.2, 2.0])
    light = Light([0.0, 0.0, 0.0], [0, 0, 1], [1.0, 1.0, 1.0], IsotropicProfile())
    marker = Plane(p, (1, 0, 0), (0, 1, 0), (0.1, 0.1), albedo=np.ones(3))
    scene = Scene(Rig(cam, [light]), Water([1e-3] * 3, [0.0] * 3, Isotropic()), [marker])
    img = render_mitsuba(scene, spp=256, components=["direct"])[0]["direct"][..., 0].astype(float)
    v, u = np.mgrid[0:H, 0:W]
    centroid = np.array([(img * u).sum(), (img * v).sum()]) / img.sum()
    expected = np.array([cx + F * p[0] / p[2], cy + F * p[1] / p[2]])
    np.testing.assert_allclose(centroid, expected, atol=0.03)


class _TabulatedHG(PhaseFunction):
    """HG behind a model name Mitsuba has no plugin for: forces the tabphase path."""

    model = "test-tabulated"

    def __init__(self, g: float):
        self.hg = HenyeyGreenstein(g)

    def __call__(self, mu):
        return self.hg(mu)


def _backscatter_quadrature(scene: Scene, dirs: np.ndarray, t_max: float) -> np.ndarray:
    """model.md component 2 along rays to open water (no surfaces), per channel."""
    light = scene.lights[0]
    water = scene.water
    t = np.concatenate([np.geomspace(1e-5, 1.0, 4000), np.linspace(1.0, t_max, 40000)[1:]])
    out = []
    for d in dirs:
        eta = t[:, None] * d
        rel = eta - light.position
        s = np.linalg.norm(rel, axis=-1)
        cos_psi = (rel / s[:, None]) @ (-d)
        p = water.phase(cos_psi)
        f = (
            water.scattering[None]
            * (p * light.intensity[0] / s**2)[:, None]
            * np.exp(-water.extinction[None] * (s + t)[:, None])
        )
        out.append(np.trapezoid(f, t, axis=0))
    return np.mean(out, axis=0)


@pytest.mark.parametrize("phase", [HenyeyGreenstein(0.8), _TabulatedHG(0.8), Isotropic()])
def test_backscatter_matches_quadrature(phase):
    # open water (no surface), light beside the camera; mean over a central 8 x 8 block
    cam = Camera(32, 24, 30.0, 30.0, 15.5, 11.5)
    light = Light([0.3, 0.0, 0.1], [0, 0, 1], [1.0, 1.0, 1.0], IsotropicProfile())
    water = Water(np.array([0.3, 0.1, 0.6]), np.array([0.2, 0.4, 0.3]), phase)
    scene = Scene(Rig(cam, [light]), water, [])
    img = render_mitsuba(scene, spp=1024, components=["backscatter"])[0]["backscatter"]
    block = img[8:16, 12:20].astype(float).mean(axis=(0, 1))
    rays = _pixel_rays(cam)[8:16, 12:20].reshape(-1, 3)
    ref = _backscatter_quadrature(scene, rays, t_max=60.0)
    np.testing.assert_allclose(block, ref, rtol=0.02)


def test_tabphase_table_is_normalised_and_forward():
    d = phase_dict(_TabulatedHG(0.9))
    vals = np.array([float(x) for x in d["values"].split(",")])
    mu = np.linspace(-1, 1, vals.size)
    assert d["type"] == "tabphase"
    # trapezoid mass 2 pi int p dmu = 1 (the last node carries the exact last-bin mass)
    assert abs(2 * np.pi * np.trapezoid(vals, mu) - 1) < 1e-3
    assert vals[-2] > vals[0] * 100  # mu = +1 is forward scattering in Mitsuba's table
    assert phase_dict(HenyeyGreenstein(0.5)) == {"type": "hg", "g": 0.5}


@pytest.mark.parametrize(
    "phase", [Isotropic(), HenyeyGreenstein(0.7), FournierForand(1.10, 3.5835)]
)
def test_emissive_plane_blur_matches_closed_form(phase):
    # model.md "Blur, uniform infinite fronto-parallel plane of radiance L0 at range D":
    # L_blur = L0 b int_0^D exp(-c (D - z)) [2 pi int_0^1 p(mu) exp(-c z / mu) dmu] dz
    depth, l0 = 1.0, np.array([1.0, 2.0, 0.5])
    a, b = np.array([0.2, 0.1, 0.3]), np.array([0.3, 0.5, 0.2])
    c = a + b
    cam = Camera(8, 6, 40.0, 40.0, 3.5, 2.5)
    light = Light([0.0, 0.0, 0.0], [0, 0, 1], [0.0, 0.0, 0.0], IsotropicProfile())
    panel = Plane([0.0, 0.0, depth], (1, 0, 0), (0, 1, 0), (60.0, 60.0), radiance=l0)
    scene = Scene(Rig(cam, [light]), Water(a, b, phase), [panel])
    imgs = render_mitsuba(scene, spp=4096, components=["direct", "blur_isc", "backscatter"])[0]
    # inner integral in psi (mu = cos psi), log-dense at psi = 0 for forward peaks
    psi = np.concatenate([[0.0], np.geomspace(1e-7, np.pi / 2 - 1e-4, 20000)])
    mu = np.cos(psi)
    with np.errstate(all="ignore"):
        pw = np.nan_to_num(phase(mu) * np.sin(psi), posinf=0.0)  # p(0) may be inf
    z = np.linspace(0.0, depth, 2001)
    inner = np.array(
        [2 * np.pi * np.trapezoid(pw * np.exp(-ci * z[:, None] / mu), psi, axis=1) for ci in c]
    )  # (C, Z)
    blur = l0 * b * np.trapezoid(np.exp(-c[:, None] * (depth - z)) * inner, z, axis=1)
    centre = (slice(1, 5), slice(2, 6))
    got_blur = imgs["blur_isc"][centre].astype(float).mean(axis=(0, 1))
    np.testing.assert_allclose(got_blur, blur, rtol=0.02)
    got_dir = imgs["direct"][centre].astype(float).mean(axis=(0, 1))
    rays = _pixel_rays(cam)[centre]
    np.testing.assert_allclose(
        got_dir, (l0 * np.exp(-c * depth / rays[..., 2:3])).mean(axis=(0, 1)), rtol=0.01
    )
    assert np.all(imgs["backscatter"] == 0)  # the only light source is off
