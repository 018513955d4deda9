"""Visibility range: closed forms without scattering, and `uwlab simulate` at three ranges."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import tifffile
from scipy import integrate
from scipy.optimize import brentq
from scipy.special import j0

from uwlab.cli.main import main
from uwlab.design import (
    Target,
    Visibility,
    blur_mtf,
    posterior_bracket,
    supports_orders,
    visibility,
    visibility_range,
)
from uwlab.optics import HenyeyGreenstein, Water
from uwlab.scene import Camera, IsotropicProfile, Light, Rig
from uwlab.sensor import SensorParams

#: float32 components against closed forms
CLOSED_REL = 2e-5
#: log-log interpolation of the range between grid points (smooth SNR curve)
RANGE_REL = 5e-3
#: the 9x9 probe window against the full render of the same target
SIMULATE_REL = 5e-3
#: the same with the volume light's second order (the model's default): its inner sphere
#: quadrature (384 directions per grid ray, the lattice turned from ray to ray) is within
#: about 5 % of L2 per pixel (tests/model/test_double_backscatter.py), and the window's
#: grid rays are not the full frame's, so the two differ by that much of L2 (measured
#: 0.62 % of the signal at 1.5 m, G)
SIMULATE_REL_SECOND_ORDER = 1e-2
#: independent quadrature of the blur MTF integral
MTF_ABS = 2e-3

SENSOR = SensorParams(
    black_level=256,
    white_level=16383,
    gain_e=0.25,
    read_noise_dn=2.0,
    k=np.array([1.2e6, 1.5e6, 1.0e6]),
    exposure_s=0.01,
)


def clear_rig(sensor: SensorParams | None = SENSOR) -> Rig:
    cam = Camera(64, 48, 60.0, 60.0, 31.5, 23.5)
    light = Light(
        np.array([0.2, -0.1, 0.0]),
        np.array([0.0, 0.0, 1.0]),
        np.array([2.0, 3.0, 4.0]),
        IsotropicProfile(),
        "iso",
    )
    return Rig(cam, [light], sensor)


def direct_closed_form(rig: Rig, a: np.ndarray, d: float) -> np.ndarray:
    """Radiance of a fronto-parallel plane of albedo 1 on the axis, b = 0 (model.md 1)."""
    light = rig.lights[0]
    x = np.array([0.0, 0.0, d])
    v = light.position - x
    s = np.linalg.norm(v)
    cos = (v @ np.array([0.0, 0.0, -1.0])) / s
    return light.intensity * cos / s**2 * np.exp(-a * s) * np.exp(-a * d) / np.pi


def test_no_scattering_contrast_constant_snr_beer_lambert():
    a = np.array([0.3, 0.1, 0.2])
    water = Water(a, np.zeros(3), HenyeyGreenstein(0.9))
    rig = clear_rig()
    d = np.geomspace(0.5, 40.0, 14)
    target = Target(np.array([0.8]), np.array([0.2]))
    vis = visibility(rig, water, target=target, distances=d, orders="single")
    # contrast is the albedo contrast at every range
    np.testing.assert_allclose(vis.contrast, (0.8 - 0.2) / 0.2, rtol=CLOSED_REL)
    for name in ("blur", "backscatter", "illumination_scatter"):
        assert np.all(vis.components[name] == 0.0)
    d = vis.distances  # the grid and the ranges added at the crossings
    l1 = np.array([direct_closed_form(rig, a, x) for x in d])
    np.testing.assert_allclose(vis.components["direct"], l1, rtol=CLOSED_REL)

    # SNR of the sensor model, written out: mean DN difference over the background noise
    def snr_closed(x: float, ch: int) -> float:
        l_one = direct_closed_form(rig, a, x)[ch]
        e = SENSOR.k[ch] * SENSOR.exposure_s
        dn_t = min(256 + 0.25 * e * 0.8 * l_one, 16383)
        dn_b = min(256 + 0.25 * e * 0.2 * l_one, 16383)
        var = 0.25**2 * e * 0.2 * l_one + 2.0**2 + 1 / 12
        return (dn_t - dn_b) / np.sqrt(var)

    want = np.array([[snr_closed(x, ch) for ch in range(3)] for x in d])
    np.testing.assert_allclose(vis.snr, want, rtol=1e-4)
    # contrast never fails: the range is where SNR = 3, found by root finding
    for ch in range(3):
        r = brentq(lambda x, ch=ch: snr_closed(x, ch) - 3.0, 1.0, 40.0)
        assert vis.limited_by[ch] == "snr"
        assert vis.range_m[ch] == pytest.approx(r, rel=RANGE_REL)
        assert vis.optical_depth()[ch] == pytest.approx(a[ch] * vis.range_m[ch], rel=1e-12)
    assert vis.range_best_m == pytest.approx(np.nanmax(vis.range_m))
    assert vis.model["orders"] == "single"


def test_no_sensor_range_from_contrast_only():
    water = Water(np.zeros(1), np.zeros(1), HenyeyGreenstein(0.9), ("G",))
    cam = Camera(64, 48, 60.0, 60.0, 31.5, 23.5)
    light = Light(
        np.array([0.2, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.array([2.0]), IsotropicProfile()
    )
    vis = visibility(Rig(cam, [light], None), water, distances=[1.0, 2.0])
    assert vis.snr is None and "no [sensor]" in vis.notes[0]
    assert vis.limited_by == ["beyond-grid"]
    np.testing.assert_allclose(vis.contrast, (0.8 - 0.18) / 0.18, rtol=CLOSED_REL)


def test_range_interpolation_of_power_laws():
    d = np.array([1.0, 2.0, 4.0, 8.0])
    contrast = np.stack([0.5 * d**-3.0, np.full(4, 1.0)], axis=1)
    snr = np.stack([np.full(4, 100.0), 50.0 * d**-2.0], axis=1)
    rng, why = visibility_range(d, contrast, snr, contrast_threshold=0.02, snr_threshold=3.0)
    assert why == ["contrast", "snr"]
    np.testing.assert_allclose(rng, [(0.5 / 0.02) ** (1 / 3), (50 / 3.0) ** 0.5], rtol=1e-12)
    rng, why = visibility_range(d, contrast * 0 + 1e-3, None)
    assert why == ["never", "never"] and np.all(np.isnan(rng))


def test_blur_mtf_against_independent_quadrature():
    water = Water(np.array([0.2]), np.array([0.3]), HenyeyGreenstein(0.8), ("G",))
    c, dist = 0.5, 2.0
    hg = HenyeyGreenstein(0.8)

    def blur(k: float) -> float:
        def inner(h: float) -> float:
            def f(t):
                return (
                    2
                    * np.pi
                    * hg(np.cos(t))
                    * j0(2 * np.pi * k * h * np.tan(t))  # noqa: E731
                    * np.exp(-c * h / np.cos(t))
                    * np.sin(t)
                )

            return integrate.quad(f, 0, np.pi / 2, limit=400, points=[0.01, 0.1])[0]

        return integrate.quad(lambda h: np.exp(-c * (dist - h)) * inner(h), 0, dist)[0]

    ks = [0.5, 3.0]
    got = blur_mtf(water, dist, ks)[:, 0]
    want = [blur(k) / blur(0.0) for k in ks]
    np.testing.assert_allclose(got, want, atol=MTF_ABS)
    assert 1.0 > got[0] > got[1] > 0.0


RIG_TOML = """schema = "uwlab.rig/1"
[camera]
width = 40
height = 30
fx = 37.5
fy = 37.5
cx = 19.5
cy = 14.5
[sensor]
black_level = 256
white_level = 16383
gain_e = 0.25
read_noise_dn = 2.0
k = [1.2e6, 1.5e6, 1.0e6]
exposure_s = 0.01
[[lights]]
name = "port"
position = [-0.25, 0.0, 0.0]
direction = [0.25, 0.0, 1.5]
intensity = [25.0, 25.0, 25.0]
profile = { model = "spot", beam_deg = 25.0, cutoff_deg = 40.0 }
[[lights]]
name = "starboard"
position = [0.25, 0.0, 0.0]
direction = [-0.25, 0.0, 1.5]
intensity = [25.0, 25.0, 25.0]
profile = { model = "spot", beam_deg = 25.0, cutoff_deg = 40.0 }
"""

WATER_TOML = """schema = "uwlab.water/1"
absorption = [0.35, 0.12, 0.10]
scattering = [0.20, 0.25, 0.30]
phase = { model = "hg", g = 0.9 }
"""

SCENE_TOML = """schema = "uwlab.scene/1"
rig = "rig.toml"
water = "water.toml"
[[surfaces]]
type = "plane"
center = [0.0, 0.0, {d}]
u_axis = [1.0, 0.0, 0.0]
v_axis = [0.0, 1.0, 0.0]
size_m = [400.0, 400.0]
albedo = [{a}, {a}, {a}]
"""


@pytest.mark.parametrize("second_order", [False, True], ids=["one-volume-order", "default"])
def test_against_uwlab_simulate_at_three_ranges(tmp_path: Path, monkeypatch, second_order):
    """The curve's contrast and SNR at 0.8, 1.5 and 3 m equal those of `uwlab simulate`
    renders of the target and of its background (pixel (20, 15), noise-free image.tif: raw DN),
    with and without the volume light's second order."""
    import uwlab.model.multiple as mm

    monkeypatch.setattr(mm, "DOUBLE_BACKSCATTER", second_order)
    rel = SIMULATE_REL_SECOND_ORDER if second_order else SIMULATE_REL
    (tmp_path / "rig.toml").write_text(RIG_TOML)
    (tmp_path / "water.toml").write_text(WATER_TOML)
    ranges = [0.8, 1.5, 3.0]
    rows = []
    for d in ranges:
        vals = {}
        for name, a in (("t", 0.8), ("b", 0.2)):
            scene = tmp_path / f"scene_{d}_{name}.toml"
            scene.write_text(SCENE_TOML.replace("{d}", str(d)).replace("{a}", str(a)))
            out = tmp_path / f"out_{d}_{name}"
            assert main(["simulate", str(scene), "--out", str(out), "--no-noise", "--quiet"]) == 0
            total = np.load(out / "total.npy")[15, 20].astype(np.float64)
            dn = tifffile.imread(out / "image.tif")[15, 20]  # raw DN, RGB order
            vals[name] = (total, dn.astype(np.float64))
        rows.append(vals)
    from uwlab.optics import load_water
    from uwlab.scene import load_rig

    rig = load_rig(tmp_path / "rig.toml")
    water = load_water(tmp_path / "water.toml")
    vis = visibility(
        rig,
        water,
        target=Target(np.array([0.8]), np.array([0.2])),
        pixel=(20.0, 15.0),
        distances=ranges,
        refine=0,
    )
    # the API's default order is the one `uwlab simulate` renders the same rig with
    assert vis.model["orders"] == ("multiple" if supports_orders() else "single")
    k = np.array([1.2e6, 1.5e6, 1.0e6]) * 0.01
    for i, vals in enumerate(rows):
        (lt, dn_t), (lb, dn_b) = vals["t"], vals["b"]
        np.testing.assert_allclose(vis.contrast[i], (lt - lb) / lb, rtol=rel)
        sigma = np.sqrt(0.25**2 * k * lb + 4.0 + 1 / 12)
        # image.tif is rounded to whole DN: allow 1 DN in the difference
        np.testing.assert_allclose(
            vis.snr[i], (dn_t - dn_b) / sigma, rtol=rel, atol=1.0 / sigma.min()
        )


POSTERIOR = """
[posterior.c_R]
median = 0.55
p16 = 0.45
p84 = 0.65
[posterior.c_G]
median = 0.37
p16 = 0.30
p84 = 0.44
[posterior.c_B]
median = 0.40
p16 = 0.33
p84 = 0.47
"""


def test_posterior_bracket_moves_c_keeps_w():
    water = Water(np.array([0.35, 0.12, 0.10]), np.array([0.20, 0.25, 0.30]))
    post = {"c_G": {"median": 0.37, "p16": 0.3, "p84": 0.44}}
    clear, turbid = posterior_bracket(water, post)
    assert clear.extinction[1] == pytest.approx(0.30)
    assert turbid.extinction[1] == pytest.approx(0.44)
    assert clear.albedo[1] == pytest.approx(water.albedo[1])
    np.testing.assert_array_equal(clear.extinction[[0, 2]], water.extinction[[0, 2]])
    with pytest.raises(ValueError, match="posterior"):
        posterior_bracket(water, {"g": {"median": 0.9, "p16": 0.8, "p84": 0.95}})


def test_cli_fitted_water_gives_interval(tmp_path: Path, capsys):
    (tmp_path / "rig.toml").write_text(RIG_TOML)
    (tmp_path / "water.toml").write_text(WATER_TOML + POSTERIOR)
    out = tmp_path / "vis"
    argv = [
        "visibility",
        str(tmp_path / "rig.toml"),
        "--water",
        str(tmp_path / "water.toml"),
        "--distances",
        "1:12:3",
        "--refine",
        "0",
        "--json",
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    lo, hi = rep["range_interval_m"]
    assert lo < rep["range_m"] < hi
    ch = rep["range_channel"]
    c = {"R": 0.55, "G": 0.37, "B": 0.40}[ch]
    assert rep["optical_depth_at_range"] == pytest.approx(c * rep["range_m"], rel=1e-5)
    assert rep["model"]["orders"] in ("single", "multiple")
    for name in ("visibility.json", "visibility.png", "rig.resolved.toml", "water.resolved.toml"):
        assert (out / name).is_file()
    assert main(argv) == 2  # outputs exist, no --overwrite
    assert "exists" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--target", "0.8"], "--target"),
        (["--target", "0.8,1.5"], "albedo"),
        (["--distances", "5:1:3"], "--distances"),
        (["--pixel", "a,b"], "--pixel"),
    ],
)
def test_cli_bad_input_exit_2(tmp_path: Path, capsys, extra, message):
    (tmp_path / "rig.toml").write_text(RIG_TOML)
    argv = ["visibility", str(tmp_path / "rig.toml"), "--water", "jerlov-II", *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_cli_unknown_water_and_orders(tmp_path: Path, capsys):
    (tmp_path / "rig.toml").write_text(RIG_TOML)
    rig = str(tmp_path / "rig.toml")
    assert main(["visibility", rig, "--water", "jerlov-XX"]) == 2
    assert "preset" in capsys.readouterr().err
    if not supports_orders():
        argv = ["visibility", rig, "--water", "jerlov-II", "--orders", "multiple"]
        assert main(argv) == 2
        assert "issue 10" in capsys.readouterr().err


def test_report_gaps_and_json_keys():
    """A target saturated at 0.5 m (SNR 0) between visible ranges is reported as a gap."""
    from uwlab.design.report import visibility_report

    d = np.array([0.2, 0.5, 1.0, 2.0, 4.0])
    contrast = np.full((5, 1), 1.0)
    snr = np.array([[10.0], [0.0], [10.0], [5.0], [1.0]])
    rng, why = visibility_range(d, contrast, snr)
    vis = Visibility(
        distances=d,
        channels=("G",),
        gain=np.ones((5, 1)),
        components={"direct": np.ones((5, 1))},
        contrast=contrast,
        snr=snr,
        detail_m=np.full((5, 1), np.nan),
        range_m=rng,
        limited_by=why,
        extinction=np.array([0.5]),
        thresholds={"contrast": 0.02, "snr": 3.0},
        model={"orders": "single"},
        target=Target(np.array([0.8]), np.array([0.2])),
        pixel=(0.0, 0.0),
    )
    rep = visibility_report(vis)
    assert rep["channels"]["G"]["gaps_m"] == [[0.5, 0.5]]
    assert rep["channels"]["G"]["near_m"] == 0.2
    want = np.exp(np.log(2.0) + np.log(5 / 3) / np.log(5) * np.log(2.0))
    assert rep["range_m"] == pytest.approx(want, rel=1e-5)
    assert rep["optical_depth_at_range"] == pytest.approx(0.5 * want, rel=1e-5)
    assert rep["range_interval_m"] is None


def test_multiple_scattering_term_plugs_in(monkeypatch):
    """A renderer with an ``orders`` option and a mixed ``multiple`` component (here 0.3 of
    the albedo-carrying light plus 0.2 of the backscatter, as issue 10's term mixes both):
    the tools use it, split it by linearity and say so."""
    import uwlab.design.models as models

    real = models.render

    def fake(scene, *, components=None, orders="single"):
        want = list(components) if components is not None else None
        single = [c for c in (want or models.COMPONENTS) if c != "multiple"] or ["direct"]
        base = real(scene, components=list(models.COMPONENTS))
        s = base["total"] - base["backscatter"]
        out = {k: base[k] for k in single}
        if orders == "multiple" and (want is None or "multiple" in want):
            out["multiple"] = 0.3 * s + 0.2 * base["backscatter"]
        if want is not None and "multiple" in want and len(want) == 1:
            out = {"multiple": out["multiple"]}
        out["total"] = sum(out.values())
        return out

    monkeypatch.setattr(models, "render", fake)
    assert models.supports_orders() and models.check_orders(None) == "multiple"
    rig = load_tank_rig()
    water = Water(np.array([0.35, 0.12, 0.10]), np.array([0.20, 0.25, 0.30]))
    target = Target(np.array([0.8]), np.array([0.2]))
    one = visibility(rig, water, target=target, distances=[1.0, 3.0], orders="single")
    many = visibility(rig, water, target=target, distances=[1.0, 3.0], orders="multiple")
    assert many.model["orders"] == "multiple" and "multiple" in many.components
    g, b = one.gain, one.components["backscatter"]
    want = 0.6 * 1.3 * g / (0.2 * 1.3 * g + 1.2 * b)
    np.testing.assert_allclose(many.contrast, want, rtol=1e-5)


def load_tank_rig() -> Rig:
    from uwlab.scene import load_rig

    return load_rig(Path(__file__).resolve().parents[2] / "calib/examples/tank/rig.toml")


def test_cli_board_target(tmp_path: Path, capsys):
    """A board.toml target: its white and black albedo, and its squares as the chart detail."""
    (tmp_path / "rig.toml").write_text(RIG_TOML)
    board = Path(__file__).resolve().parents[2] / "calib/boards/charuco_7x5.toml"
    argv = [
        "visibility",
        str(tmp_path / "rig.toml"),
        "--water",
        "jerlov-II",
        "--target",
        str(board),
        "--distances",
        "1:4:2",
        "--refine",
        "0",
        "--json",
        "--quiet",
    ]
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    from uwlab.scene import load_board

    b = load_board(board)
    assert rep["target"]["detail_m"] == pytest.approx(b.square_m)
    assert rep["target"]["albedo"] == pytest.approx(list(b.albedo_white))
    # 40 x 30 px at f = 37.5: one pixel covers 27 mm at 1 m, so 40 mm bars resolve there
    assert rep["channels"]["G"]["chart_resolved_to_m"] == pytest.approx(1.0)
