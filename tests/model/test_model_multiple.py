"""The multiple-scattering term: similarity truncation (closed forms) and all orders (reftrace)."""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import pytest

import uwlab.model.multiple as mm
from uwlab.model import build_operator, render
from uwlab.model.components import Quadrature
from uwlab.model.geometry import trace
from uwlab.model.linops import dottest
from uwlab.model.multiple import TruncatedPhase, scaled_water
from uwlab.optics import FournierForand, HenyeyGreenstein, Water
from uwlab.optics.phase import Petzold
from uwlab.scene import Camera, DepthMap, Light, Plane, Rig, Scene, SpotProfile, load_scene


def hg_forward_probability(g: float, psi: float) -> float:
    """P(scattering angle < psi) for Henyey-Greenstein, in closed form."""
    return (1 - g * g) / (2 * g) * (1 / (1 - g) - 1 / np.sqrt(1 + g * g - 2 * g * np.cos(psi)))


@pytest.mark.parametrize("g,psi_c", [(0.9, 0.05), (0.9, 0.2), (0.8, 0.4), (0.95, 0.1)])
def test_truncated_fraction_matches_hg_closed_form(g, psi_c):
    hg = HenyeyGreenstein(g)
    cap = 2 * np.pi * float(hg.at_angle(np.array(psi_c))) * (1 - np.cos(psi_c))
    assert TruncatedPhase(hg, psi_c).fraction == pytest.approx(
        hg_forward_probability(g, psi_c) - cap, rel=1e-9
    )


@pytest.mark.parametrize("phase", [HenyeyGreenstein(0.9), FournierForand(1.10, 3.5835), Petzold()])
def test_truncated_phase_is_normalised_and_keeps_the_wide_angles(phase):
    tp = TruncatedPhase(phase, 0.2)
    assert tp.normalisation() == pytest.approx(1.0, abs=2e-5)  # table knots of Petzold
    psi = np.array([0.3, 1.0, 2.0, 3.0])
    # b' p' = b p beyond the cut: the wide-angle volume scattering function is unchanged
    np.testing.assert_allclose(
        (1 - tp.fraction) * tp.at_angle(psi), phase.at_angle(psi), rtol=1e-12
    )
    water = Water([0.1, 0.2], [0.5, 0.3], phase, ("G", "B"))
    sw = scaled_water(water, 0.2)
    np.testing.assert_allclose(sw.scattering, water.scattering * (1 - tp.fraction))
    np.testing.assert_allclose(sw.absorption, water.absorption)


# --------------------------------------------------------------------------- the model term

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "multiple"
BLOCK = 8
#: issue 10: total image vs all orders on 8x8 block means (median, 90th percentile);
#: tau 2 is held to the tau 3 target
TARGETS = {0.3: (0.03, 0.08), 1.0: (0.03, 0.08), 2.0: (0.05, 0.12), 3.0: (0.05, 0.12)}


def _block_means(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    t = img[: h // BLOCK * BLOCK, : w // BLOCK * BLOCK].astype(np.float64)
    return t.reshape(h // BLOCK, BLOCK, w // BLOCK, BLOCK, -1).mean(axis=(1, 3))


def _reference(name: str) -> tuple[np.ndarray, np.ndarray]:
    """reftrace block means (all orders, single-scattering tags 1-4) of a fixture scene."""
    tags = np.load(FIXTURES / name / "blocks.npy").astype(np.float64).mean(axis=0)
    return tags.sum(axis=2), tags[:, :, 1:5].sum(axis=2)


def _small_scene(water: Water, *, orders: str | None = None) -> Scene:
    cam = Camera(24, 18, 22.0, 22.0, 11.5, 8.5)
    light = Light([0.2, 0.0, 0.0], [-0.1, 0.0, 1.0], [10.0, 10.0], SpotProfile(0.5, 0.7))
    plane = Plane([0.0, 0.0, 1.2], [1, 0, 0], [0, 1, 0], (3.0, 3.0), albedo=[0.6, 0.3])
    return Scene(Rig(cam, [light]), water, [plane], orders=orders)


def test_no_scattering_no_multiple_term():
    water = Water([0.3, 0.5], [0.0, 0.0], HenyeyGreenstein(0.9), ("G", "B"))
    r = render(_small_scene(water))
    assert np.all(r["multiple"] == 0.0)


def test_orders_single_is_the_paper_model_and_multiple_adds_light():
    water = Water([0.2, 0.3], [0.5, 0.4], FournierForand(1.10, 3.5835), ("G", "B"))
    single = render(_small_scene(water, orders="single"))
    assert "multiple" not in single
    every = render(_small_scene(water))  # default: multiple
    for k in ("direct", "blur", "backscatter", "illumination_scatter"):
        np.testing.assert_array_equal(every[k], single[k])
    np.testing.assert_allclose(every["total"], single["total"] + every["multiple"], rtol=1e-5)
    assert np.all(every["multiple"] > 0)


@pytest.mark.parametrize("double", [False, True])
def test_render_shares_the_backscatter_pass_without_changing_the_volume_light(double, monkeypatch):
    """render() evaluates both models' backscatter in one pass: the all-orders model's
    volume light (with or without its explicit second order) is what its assembly
    computes alone."""
    render_module = importlib.import_module("uwlab.model.render")  # the function shadows it

    monkeypatch.setattr(mm, "DOUBLE_BACKSCATTER", double)
    water = Water([0.2, 0.3], [0.5, 0.4], HenyeyGreenstein(0.9), ("G", "B"))
    scene = _small_scene(water)
    shared = render(scene)
    monkeypatch.setattr(render_module, "_share_backscatter", lambda single, every: None)
    alone = render(scene)
    np.testing.assert_allclose(shared["multiple"], alone["multiple"], rtol=1e-6, atol=1e-12)
    parts = mm.AllOrdersAssembly(scene, trace(scene), Quadrature(), double_backscatter=double)
    assert parts.double_backscatter is double


@pytest.mark.parametrize("orders", ["single", "multiple"])
def test_operator_is_the_renderer_and_passes_the_dot_test(orders):
    water = Water([0.2, 0.3], [0.5, 0.4], Petzold(), ("G", "B"))
    scene = _small_scene(water, orders=orders)
    op = build_operator(scene)
    albedo = np.broadcast_to(np.array([0.6, 0.3]), op.shape).copy()
    np.testing.assert_allclose(op.apply(albedo), render(scene)["total"], rtol=1e-4)
    dottest(op.forward, op.adjoint, op.shape)


#: every reference of fixtures/multiple (20: fronto / tilted HG and FF, tank Petzold, tau 0.3-3)
REFERENCES = sorted(p.name for p in FIXTURES.iterdir() if (p / "blocks.npy").is_file())
#: the single-scattering model's median miss there is at least this (what the term is for)
SINGLE_MISS = {0.3: 0.04, 1.0: 0.3, 2.0: 0.3, 3.0: 0.3}
TILTED_HG_TAU3 = (
    "without DOUBLE_BACKSCATTER (off: the model before session 6) p90 13.2 % (target 12 %; "
    "median 5.5 %): the far columns of the 35 deg plane, camera range c D 4-7, where the "
    "volume light of one wide-angle scattering is 14 % low (black-plane reference); passes "
    "with it, the default (docs/explanation/validity.md)"
)


def _case(name: str, double: bool):  # type: ignore[no-untyped-def]
    if name == "fronto-ff-tau1":
        return pytest.param(name, double)
    marks = [pytest.mark.slow]
    if name == "tilted-hg-tau3" and not double:
        marks.append(pytest.mark.xfail(strict=True, reason=TILTED_HG_TAU3))
    return pytest.param(name, double, marks=marks)


@pytest.mark.parametrize("name,double", [_case(n, d) for d in (False, True) for n in REFERENCES])
def test_total_matches_every_order_of_the_path_tracer(name, double, monkeypatch):
    """uwlab's total against reftrace's all orders (fixtures/multiple, independent code),
    with the volume light's second wide-angle scattering explicit (``double`` True, the
    default ``DOUBLE_BACKSCATTER``, ADR 0006 step 5: every reference meets the targets)
    and without it (``double`` False, ``double_backscatter=False``: one wide-angle
    scattering and the closure kappa 0.9; tilted-hg-tau3 misses its p90 target)."""
    monkeypatch.setattr(mm, "DOUBLE_BACKSCATTER", double)
    scene = load_scene(FIXTURES / name / "scene.toml")
    ref_all, ref_single = _reference(name)
    r = render(scene)
    err = np.abs(_block_means(r["total"]) / ref_all - 1)
    tau = float(name.rsplit("tau", 1)[1])
    median_tol, p90_tol = TARGETS[tau]
    assert np.median(err) <= median_tol
    assert np.percentile(err, 90) <= p90_tol
    # the single-scattering model alone is far off there (what the term is for)
    single = _block_means(r["total"] - r["multiple"])
    assert np.median(np.abs(single / ref_all - 1)) > SINGLE_MISS[tau]
    assert np.median(np.abs(single / ref_single - 1)) < 0.03


def _volume_light(scene: Scene, double: bool) -> np.ndarray:
    """The all-orders model's backscatter (H, W, C), its volume light."""
    geom = trace(scene)
    parts = mm.AllOrdersAssembly(scene, geom, Quadrature(), double_backscatter=double)
    return parts.backscatter.reshape(*geom.shape, -1)


def test_volume_light_of_a_black_plane_matches_every_order():
    """The tilted HG plane at tau 3 made black (albedo 0; reftrace, 1024 spp, block noise
    1 %): only volume light reaches the camera, camera-to-plane c D 1.5-8. With the
    second wide-angle scattering explicit the model is 2.4 % low (median; p90 5 %), the
    same at every c D; with one (the closure sends no light back into the line of
    sight) it was 14 % low (docs/explanation/validity.md)."""
    scene = load_scene(FIXTURES / "tilted-hg-tau3" / "scene.toml")
    ref = np.load(FIXTURES / "tilted-hg-tau3" / "black_blocks.npy").astype(np.float64)
    ref = ref.mean(axis=0).sum(axis=2)
    e = _block_means(_volume_light(scene, True)) / ref - 1
    assert abs(np.median(e)) < 0.04 and np.percentile(np.abs(e), 90) < 0.08
    e1 = _block_means(_volume_light(scene, False)) / ref - 1
    assert np.median(e1) < -0.10


@pytest.mark.slow
def test_second_scattering_of_the_true_water_matches_the_double_backscatter_tag():
    """The second-order integral itself (uwlab.model.double_backscatter), evaluated with the
    true water (HG 0.9, both scatterings and every leg the water's own: no truncation, no
    closure) is reftrace's tag 5 (light -> medium -> medium -> camera) of the black tilted
    plane: on six blocks (mean of the 2 x 2 central pixels) measured -5 to +16 %, mean
    +2 %. The scatter is the direction quadrature's: 3072 directions resolve the HG 0.9
    peak of the second scattering only to about 10 % (an earlier version of the
    integral, other directions: -3 to +11 %); the model's own truncated p1 is smooth."""
    from uwlab.model.double_backscatter import double_backscatter_rays

    scene = load_scene(FIXTURES / "tilted-hg-tau3" / "scene.toml")
    tag5 = np.load(FIXTURES / "tilted-hg-tau3" / "black_blocks.npy").astype(np.float64)
    tag5 = tag5.mean(axis=0)[:, :, 5]
    geom = trace(scene)
    blocks = [(0, 0), (2, 3), (3, 4), (5, 7), (1, 6), (4, 1)]
    idx = np.array(
        [(8 * r + dy) * 64 + 8 * c + dx for r, c in blocks for dy in (3, 4) for dx in (3, 4)]
    )
    got = (
        double_backscatter_rays(
            geom.rays[idx],
            geom.range[idx],
            geom.points[idx],
            geom.hit.normal[idx],
            scene.water,
            geom.lights,
            n_directions=3072,
        )
        .reshape(len(blocks), 4, -1)
        .mean(axis=1)
    )
    e = got / np.array([tag5[r, c] for r, c in blocks]) - 1
    assert np.all(np.abs(e) < 0.2), e
    assert abs(np.mean(e)) < 0.06, e


SESSIONS = Path(__file__).resolve().parents[2] / "fixtures" / "reftrace_sessions"


@pytest.mark.parametrize("session", ["hg-9x6", pytest.param("ff-7x5", marks=pytest.mark.slow)])
def test_open_water_volume_light_matches_every_order(session):
    """The open-water frames of the two reftrace tank sessions (all orders, 8 / 16 spp;
    noise of the image means 0.15-0.27 %): per channel the image mean of the volume light
    within 1 % with the second wide-angle scattering explicit (measured -0.0 / -0.1 /
    -0.2 % HG, +0.4 / 0.0 / -0.1 % FF), 2-4 % low with one (-2.1 / -3.0 / -3.5 %,
    -2.2 / -3.2 / -3.6 %)."""
    z = np.load(SESSIONS / session / "frames.npz")
    i = list(z["all_names"]).index("open-water")
    ref = z["all_tags_blocks"][i][..., 8, :].astype(np.float64).mean(axis=(0, 1))
    scene = load_scene(SESSIONS / session / "open-water.toml")
    e = _block_means(_volume_light(scene, True)).mean(axis=(0, 1)) / ref - 1
    assert np.all(np.abs(e) < 0.01), e
    e1 = _block_means(_volume_light(scene, False)).mean(axis=(0, 1)) / ref - 1
    assert np.all(e1 < -0.015), e1


def test_depth_map_of_a_tilted_plane_gets_the_plane_multiple_term():
    """The same tilted plane as a depth map: the multiple term (smooth) agrees with the
    plane's away from the image border (where the depth map's replicated albedo and the
    plane's traced out-of-view surface differ)."""
    cam = Camera(32, 24, 30.0, 30.0, 15.5, 11.5)
    light = Light([0.2, 0.0, 0.0], [-0.1, 0.0, 1.0], [10.0], SpotProfile(0.6, 0.8))
    water = Water([0.2], [0.5], FournierForand(1.10, 3.5835), ("G",))
    a = np.radians(30.0)
    plane = Plane([0, 0, 1.5], [np.cos(a), 0, np.sin(a)], [0, 1, 0], (8.0, 8.0), albedo=[0.5])
    r_plane = render(Scene(Rig(cam, [light]), water, [plane]))
    rays = cam.rays()
    t = (plane.center @ plane.normal) / (rays @ plane.normal)
    depth = t * rays[..., 2]
    dm = DepthMap(depth, rays, albedo=[0.5])
    r_dm = render(Scene(Rig(cam, [light]), water, [dm]))
    inner = (slice(6, -6), slice(8, -8))
    m_plane, m_dm = r_plane["multiple"][inner], r_dm["multiple"][inner]
    assert np.median(np.abs(m_dm / m_plane - 1)) < 0.03


def test_model_table_selects_orders_scene_over_rig(tmp_path):
    import tomllib

    from uwlab.errors import ConfigError
    from uwlab.scene import dump_scene

    path = FIXTURES / "fronto-hg-tau1" / "scene.toml"
    table = tomllib.loads(path.read_text())
    assert load_scene(table, file=path).model_orders == "multiple"  # the default
    table["rig"]["model"] = {"orders": "single"}
    assert load_scene(table, file=path).model_orders == "single"  # the rig's
    table["model"] = {"orders": "multiple"}
    scene = load_scene(table, file=path)
    assert scene.model_orders == "multiple"  # the scene's wins
    back = load_scene(dump_scene(scene, tmp_path / "scene.toml"))
    assert (back.orders, back.rig.orders) == ("multiple", "single")
    table["model"] = {"orders": "double"}
    with pytest.raises(ConfigError, match="model.orders"):
        load_scene(table, file=path)


# ----------------------------------------------------------- the forward peak at sharp edges


def _checker_scene(water: Water) -> Scene:
    """A fronto-parallel checkerboard (0.9 / 0.05) at 1.5 m, 5 px squares (5 cm texels)."""
    cam = Camera(48, 36, 150.0, 150.0, 23.5, 17.5)
    light = Light([0.2, 0.0, 0.0], [-0.1, 0.0, 1.0], [30.0], SpotProfile(0.5, 0.7))
    j, i = np.mgrid[0:80, 0:80]
    tex = np.where((i + j) % 2 == 0, 0.9, 0.05)[..., None]
    plane = Plane([0.0, 0.0, 1.5], [1, 0, 0], [0, 1, 0], (4.0, 4.0), albedo=tex)
    return Scene(Rig(cam, [light]), water, [plane])


@pytest.mark.parametrize("phase", [HenyeyGreenstein(0.9), Petzold()], ids=["hg", "petzold"])
def test_multiple_term_is_never_negative_at_sharp_edges(phase):
    """Every order adds light: the multiple term is >= 0 next to a bright edge too (the
    forward peak's light is spread by its PSF, not kept on the bright side; keeping it
    there made 11 % of these pixels negative, down to -34 % of the total, with Petzold)."""
    water = Water([0.25], [0.12], phase, ("G",))  # tau = 0.55 on the axis, like the tank
    r = render(_checker_scene(water))
    m = r["multiple"]
    assert np.all(m >= 0.0), f"{np.mean(m < 0):.1%} of the pixels negative"
    # a real share of the image everywhere, dark squares included
    assert np.min(m / r["total"]) > 0.02


def _peak_psf_by_definition(phase, theta: float, psi_c: float = 0.5) -> float:
    """K(theta) = int_0^1 p_pk(theta / s) / s^2 ds (single peak scattering at a uniform
    fraction 1 - s of the leg; small angles), p_pk = (p - p(psi_c))+ / f."""
    from scipy.integrate import quad

    tp = TruncatedPhase(phase, psi_c)

    def integrand(s: float) -> float:
        psi = theta / s
        if psi >= psi_c:
            return 0.0
        return (float(phase.at_angle(np.array(psi))) - tp.p_c) / tp.fraction / s**2

    lo = theta / psi_c
    return quad(integrand, lo, 1.0, limit=200, points=[min(1.0, 10 * lo)])[0]


@pytest.mark.parametrize("phase", [HenyeyGreenstein(0.9), FournierForand(1.10, 3.5835)])
def test_peak_psf_matches_its_definition_and_holds_the_peak(phase):
    from uwlab.model.multiple import peak_kernel, peak_psf_profile

    theta, k = peak_psf_profile(phase)
    for t in (0.002, 0.02, 0.1, 0.3):
        assert np.interp(t, theta, k) == pytest.approx(_peak_psf_by_definition(phase, t), rel=0.02)
    # 2 pi int K theta dtheta = 1 (small angles: within 1 %)
    kt = k * theta
    assert 2 * np.pi * np.sum(0.5 * (kt[1:] + kt[:-1]) * np.diff(theta)) == pytest.approx(
        1.0, abs=0.01
    )
    ker = peak_kernel(phase, 60.0, 100)
    r = ker.shape[0] // 2
    assert r == 30 and ker.sum() == pytest.approx(1.0) and np.all(ker >= 0)
    np.testing.assert_allclose(ker, ker.T, atol=1e-15)  # radial
    np.testing.assert_allclose(ker, ker[::-1], atol=1e-15)


@pytest.mark.slow
def test_total_matches_mitsuba_every_order():
    """A second all-orders renderer: Mitsuba 3 volpath, max_depth -1, 8192 spp
    (fixtures/multiple/fronto-hg-tau1/mitsuba.json has the command). Its 8x8 blocks are
    noisy (2.4 % median from reftrace), so the check is on image means per channel: the
    two references agree within 0.7 %, uwlab's total is 2.4-2.9 % above Mitsuba (1.8-2.3 %
    above reftrace) and the single-scattering model 32-42 % below."""
    name = "fronto-hg-tau1"
    mitsuba = np.load(FIXTURES / name / "mitsuba_blocks.npy").astype(np.float64)
    ref_all, _ = _reference(name)
    r = render(load_scene(FIXTURES / name / "scene.toml"))
    total = _block_means(r["total"])
    single = _block_means(r["total"] - r["multiple"])

    def mean_ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return a.sum(axis=(0, 1)) / b.sum(axis=(0, 1)) - 1

    assert np.all(np.abs(mean_ratio(mitsuba, ref_all)) < 0.015)
    assert np.all(np.abs(mean_ratio(total, mitsuba)) < 0.04)
    assert np.all(mean_ratio(single, mitsuba) < -0.25)


@pytest.mark.slow
def test_multiple_term_is_never_negative_on_the_example_tank():
    """The example tank (checkerboard wall, two spots) at 160x120: keeping the peak's
    light on its pixel made 9 % of the pixels negative (down to -37 % of the total)."""
    from dataclasses import replace

    scene = load_scene(Path(__file__).resolve().parents[2] / "calib/examples/tank/scene.toml")
    c = scene.camera
    cam = Camera(160, 120, c.fx / 4, c.fy / 4, 79.5, 59.5)
    r = render(replace(scene, rig=Rig(cam, scene.rig.lights)))
    m = r["multiple"]
    assert np.all(m >= 0.0), f"{np.mean(m < 0):.1%} of the pixels negative"
    assert np.min(m / r["total"]) > 0.05


@pytest.mark.slow
@pytest.mark.parametrize("name", ["tilted-hg-tau1", "tilted-ff-tau3"])
def test_depth_map_of_a_reference_plane_gets_its_multiple_term_and_every_order(name):
    """A reftrace reference (fixtures/multiple: the 35 deg plane, every order tagged)
    re-expressed as a depth map (reftrace renders planes only): the depth-map path gives
    the plane path's multiple term within 5 % (median) / 8 % (p90) on the 8x8 blocks one
    block in from the border and meets the all-orders targets there. Measured: 2.4-4.0 %
    / 3.5-6.8 %, the depth map's term higher everywhere (+2-5 %, most at the left and
    right borders: it extends its image by replication where the plane traces its surface
    beyond the view; docs/explanation/validity.md)."""
    scene = load_scene(FIXTURES / name / "scene.toml")
    plane = scene.surfaces[0]
    cam = scene.camera
    rays = cam.rays()
    t = (np.asarray(plane.center) @ plane.normal) / (rays @ plane.normal)
    r_plane = render(scene)
    albedo = np.asarray(_plane_albedo(scene), dtype=np.float64)
    dm = DepthMap(t * rays[..., 2], rays, albedo=albedo)
    r_dm = render(Scene(scene.rig, scene.water, [dm]))
    inner = (slice(1, -1), slice(1, -1))
    m_plane = _block_means(r_plane["multiple"])[inner]
    m_dm = _block_means(r_dm["multiple"])[inner]
    e = np.abs(m_dm / m_plane - 1)
    assert np.median(e) < 0.05 and np.percentile(e, 90) < 0.08
    ref_all, _ = _reference(name)
    err = np.abs(_block_means(r_dm["total"])[inner] / ref_all[inner] - 1)
    median_tol, p90_tol = TARGETS[float(name.rsplit("tau", 1)[1])]
    assert np.median(err) <= median_tol and np.percentile(err, 90) <= p90_tol


def _plane_albedo(scene: Scene) -> np.ndarray:
    """The plane's albedo at each pixel centre (H, W, C), as the plane path samples it."""
    from uwlab.model.geometry import trace

    geom = trace(scene)
    h, w = geom.shape
    return geom.hit.albedo.reshape(h, w, -1)
