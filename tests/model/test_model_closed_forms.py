"""The closed-form checks of spec/model.md, computed here independently of the model code."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from uwlab.model import render
from uwlab.model.components import Quadrature, backscatter_rays, scatter_irradiance_points
from uwlab.model.geometry import trace
from uwlab.model.tables import LightTable
from uwlab.optics import HenyeyGreenstein, Isotropic, Water
from uwlab.scene import Camera, IsotropicProfile, Light, Plane, Rig, Scene, SpotProfile

SUN_REL_TOL = 1e-4
BLUR_REL_TOL = 0.01


def sun_airlight(beta: float, d_sv: float, gamma: float, d_vp: float) -> float:
    """Sun, Ramamoorthi, Narasimhan & Nayar (2005) single-scattering airlight, I0 = 1."""
    t_sv, t_vp = beta * d_sv, beta * d_vp
    a0 = beta**2 * np.exp(-t_sv * np.cos(gamma)) / (2 * np.pi * t_sv * np.sin(gamma))
    a1 = t_sv * np.sin(gamma)

    def F(u: float, v: float) -> float:
        return quad(lambda x: np.exp(-u * np.tan(x)), 0, v, epsabs=0, epsrel=1e-13, limit=200)[0]

    upper = np.pi / 4 + 0.5 * np.arctan((t_vp - t_sv * np.cos(gamma)) / (t_sv * np.sin(gamma)))
    return float(a0 * (F(a1, upper) - F(a1, gamma / 2)))


SUN_CASES = [
    (0.5, 2.0, 0.3, 5.0, 0.04560572776),
    (1.0, 3.0, 1.2, 2.0, 4.745658001e-4),
    (0.2, 1.0, 2.5, 10.0, 8.254192179e-3),
    (2.0, 1.5, 0.05, 4.0, 0.2508208352),
]


@pytest.mark.parametrize("beta,d_sv,gamma,d_vp,published", SUN_CASES)
def test_sun_reference_values_reproduced_by_the_oracle(beta, d_sv, gamma, d_vp, published):
    assert sun_airlight(beta, d_sv, gamma, d_vp) == pytest.approx(published, rel=1e-8)


def _light_at(d_sv: float, gamma: float, intensity: float = 1.0) -> LightTable:
    pos = d_sv * np.array([np.sin(gamma), 0.0, np.cos(gamma)])
    return LightTable.of([Light(pos, [0, 0, 1], [intensity], IsotropicProfile())])


@pytest.mark.parametrize("quality", ["fast", "exact"])
@pytest.mark.parametrize("beta,d_sv,gamma,d_vp,published", SUN_CASES)
def test_backscatter_matches_sun_airlight(beta, d_sv, gamma, d_vp, published, quality):
    water = Water([0.0], [beta], Isotropic(), ("G",))
    got = backscatter_rays(
        np.array([[0.0, 0.0, 1.0]]),
        np.array([d_vp]),
        water,
        _light_at(d_sv, gamma),
        quad=Quadrature.named(quality),
    )[0, 0]
    assert got == pytest.approx(published, rel=SUN_REL_TOL)


def test_backscatter_with_absorption_is_albedo_times_sun():
    a, b = 0.3, 0.5
    water = Water([a], [b], Isotropic(), ("G",))
    got = backscatter_rays(
        np.array([[0.0, 0.0, 1.0]]), np.array([4.0]), water, _light_at(2.0, 0.7)
    )[0, 0]
    assert got == pytest.approx(b / (a + b) * sun_airlight(a + b, 2.0, 0.7, 4.0), rel=SUN_REL_TOL)


@pytest.mark.parametrize("quality,tol", [("exact", SUN_REL_TOL), ("fast", 5e-3)])
def test_open_water_pixels_integrate_to_infinity(quality, tol):
    """Rendered open-water backscatter equals Sun's airlight with D_vp -> inf (the fast
    path interpolates between every third pixel)."""
    cam = Camera(40, 30, 40.0, 40.0, 19.5, 14.5)
    light = Light([0.3, -0.1, 0.2], [0, 0, 1], [2.0], IsotropicProfile())
    water = Water([0.1], [0.4], Isotropic(), ("G",))
    scene = Scene(Rig(cam, [light]), water, [])
    img = render(scene, components=["backscatter"], quality=quality)["backscatter"][..., 0]
    rays = cam.rays()
    beta = 0.5
    for v, u in [(0, 0), (15, 20), (29, 39), (5, 33)]:
        d = rays[v, u]
        d_sv = np.linalg.norm(light.position)
        gamma = np.arccos(d @ light.position / d_sv)
        want = 2.0 * (0.4 / beta) * sun_airlight(beta, d_sv, gamma, 200.0)
        assert img[v, u] == pytest.approx(want, rel=tol)


def _point_light_plane_scene(b: float):
    cam = Camera(64, 48, 60.0, 60.0, 31.5, 23.5)
    light = Light([0.2, -0.1, 0.1], [0, 0, 1], [5.0, 6.0, 7.0], IsotropicProfile())
    plane = Plane([0, 0, 1.2], [1, 0, 0], [0, 1, 0], (6.0, 6.0), albedo=[0.3, 0.5, 0.7])
    water = Water([0.2, 0.1, 0.05], [b, b, b], HenyeyGreenstein(0.8))
    return Scene(Rig(cam, [light]), water, [plane]), cam, light, plane, water


def test_no_scattering_leaves_only_beer_lambert_direct():
    scene, cam, light, plane, water = _point_light_plane_scene(0.0)
    out = render(scene)
    for name in ("blur", "backscatter", "illumination_scatter"):
        assert np.all(out[name] == 0.0), name
    rays = cam.rays()
    c = water.extinction
    for v, u in [(0, 0), (24, 32), (47, 63), (10, 50)]:
        d = rays[v, u]
        x = d * 1.2 / d[2]
        D = np.linalg.norm(x)
        to_light = light.position - x
        s = np.linalg.norm(to_light)
        cos_inc = (to_light @ np.array([0, 0, -1.0])) / s
        want = (
            np.array([0.3, 0.5, 0.7])
            / np.pi
            * light.intensity
            * cos_inc
            / s**2
            * np.exp(-c * (s + D))
        )
        np.testing.assert_allclose(out["direct"][v, u], want, rtol=1e-5)


def uniform_plane_closed_form(b: float, c: float, phase, d: float) -> float:
    """model.md: b int_0^D exp(-c (D - z)) [2 pi int_0^1 p(mu) exp(-c z / mu) dmu] dz."""

    def inner(z: float) -> float:
        return (
            2
            * np.pi
            * quad(
                lambda mu: float(phase(mu)) * np.exp(-c * z / mu),
                1e-12,
                1,
                limit=300,
                points=[0.9, 0.99],
            )[0]
        )

    return b * quad(lambda z: np.exp(-c * (d - z)) * inner(z), 0, d, limit=300)[0]


@pytest.mark.parametrize("g", [0.0, 0.9])
def test_uniform_plane_blur_of_the_central_pixel(g):
    """Blur of a uniform, infinite, fronto-parallel emissive plane at the image centre."""
    cam = Camera(320, 240, 300.0, 300.0, 159.5, 119.5)
    phase = HenyeyGreenstein(g) if g else Isotropic()
    water = Water([0.15, 0.3], [0.35, 0.2], phase, ("A", "B"))
    plane = Plane([0, 0, 1.5], [1, 0, 0], [0, 1, 0], (600.0, 600.0), radiance=[1.0, 1.0])
    blur = render(Scene(Rig(cam, []), water, [plane]), components=["blur"])["blur"]
    for ch in range(2):
        want = uniform_plane_closed_form(water.scattering[ch], water.extinction[ch], phase, 1.5)
        got = 0.25 * blur[119:121, 159:161, ch].sum()
        assert got == pytest.approx(want, rel=BLUR_REL_TOL)


def test_exact_blur_path_matches_the_closed_form():
    from uwlab.model.exact import exact_blur

    cam = Camera(32, 24, 30.0, 30.0, 15.5, 11.5)
    water = Water([0.2], [0.4], HenyeyGreenstein(0.9), ("G",))
    scene = Scene(
        Rig(cam, []),
        water,
        [Plane([0, 0, 1.5], [1, 0, 0], [0, 1, 0], (600.0, 600.0), radiance=[1.0])],
    )
    geom = trace(scene)
    centre = 12 * 32 + 16
    got = exact_blur(scene, geom, pixels=np.array([centre]))[centre, 0]
    # the centre pixel ray is 0.5 px off axis: negligible against the tolerance
    assert got == pytest.approx(uniform_plane_closed_form(0.4, 0.6, water.phase, 1.5), rel=2e-3)


def test_illumination_scatter_against_independent_quadrature():
    """E_sc at a surface point vs adaptive scipy quadrature of model.md's volume integral
    written directly in spherical coordinates around the point (distance q along each
    direction, no change of variables)."""
    from scipy.integrate import dblquad

    x = np.array([0.1, 0.05, 1.0])
    n = np.array([0.0, 0.0, -1.0])
    xi = np.array([-0.2, 0.0, 0.0])
    b, c = 0.4, 0.6
    phase = HenyeyGreenstein(0.7)
    water = Water([c - b], [b], phase, ("G",))
    lights = LightTable.of([Light(xi, [0, 0, 1], [1.0], IsotropicProfile())])
    L = np.linalg.norm(xi - x)
    w = (xi - x) / L
    e1 = np.cross(w, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(w, e1)

    def along(gam: float, ph: float) -> float:
        om = np.cos(gam) * w + np.sin(gam) * (np.cos(ph) * e1 + np.sin(ph) * e2)
        cos_n = om @ n
        if cos_n <= 0:
            return 0.0

        def f(q: float) -> float:
            v = x + q * om - xi
            s = np.linalg.norm(v)
            return b * float(phase((v / s) @ (-om))) * np.exp(-c * (s + q)) / s**2

        q_star = L * np.cos(gam)
        val = quad(f, 0, q_star, limit=400)[0] if q_star > 0 else 0.0
        val += quad(f, max(q_star, 0.0), np.inf, limit=400)[0]
        return val * cos_n * np.sin(gam)

    want = dblquad(lambda ph, gam: along(gam, ph), 0, np.pi, 0, 2 * np.pi, epsrel=1e-4)[0]
    for quality, tol in (("fast", 3e-3), ("exact", 1e-4)):
        got = scatter_irradiance_points(
            x[None], n[None], water, lights, quad=Quadrature.named(quality)
        )[0, 0]
        assert got == pytest.approx(want, rel=tol), quality


def test_spot_light_backscatter_is_confined_to_its_beam():
    """Rays that never cross a narrow spot's cone get no backscatter from it."""
    water = Water([0.1], [0.4], HenyeyGreenstein(0.8), ("G",))
    spot = LightTable.of(
        [Light([0.0, 0.0, 0.0], [1, 0, 0], [1.0], SpotProfile(np.radians(5), np.radians(10)))]
    )
    rays = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    out = backscatter_rays(rays, np.array([5.0, 5.0, 5.0]), water, spot)[:, 0]
    assert out[0] == 0.0 and out[1] == 0.0
    assert out[2] > 0.0


def test_uniform_plane_blur_off_axis():
    """Off-axis pixels see the plane obliquely: compare with the oblique-incidence closed
    form (a 3-D quadrature of model.md's integral for an infinite uniform plane)."""
    from uwlab.model.blur import oblique_plane_blur

    cam = Camera(320, 240, 300.0, 300.0, 159.5, 119.5)
    water = Water([0.2], [0.4], HenyeyGreenstein(0.9), ("G",))
    plane = Plane([0, 0, 1.5], [1, 0, 0], [0, 1, 0], (400.0, 400.0), radiance=[1.0])
    blur = render(Scene(Rig(cam, []), water, [plane]), components=["blur"])["blur"][..., 0]
    rays = cam.rays()
    for u in (224, 272, 300):
        d = rays[120, u]
        want = oblique_plane_blur(water, np.array([1.5 / d[2]]), np.array([np.arccos(d[2])]))[
            0, 0, 0
        ]
        assert blur[120, u] == pytest.approx(want, rel=0.02)


def test_oblique_plane_oracle_reduces_to_the_closed_form():
    from uwlab.model.blur import oblique_plane_blur

    water = Water([0.2], [0.4], HenyeyGreenstein(0.9), ("G",))
    got = oblique_plane_blur(water, np.array([1.5]), np.array([0.0]))[0, 0, 0]
    assert got == pytest.approx(uniform_plane_closed_form(0.4, 0.6, water.phase, 1.5), rel=1e-4)
