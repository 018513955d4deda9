"""Light placement: radiant power in closed form, the power budget, a search whose optimum
is known, the classic backscatter result, and `uwlab lights optimize`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate

from uwlab.cli.main import main
from uwlab.design.lights import (
    DEFAULT_BOUNDS,
    Placement,
    optimize_lights,
    parse_bounds,
    radiant_power,
    scaled_camera,
)
from uwlab.design.models import render_scene
from uwlab.optics import HenyeyGreenstein, Water, water_from_preset
from uwlab.scene import (
    Camera,
    CosinePowerProfile,
    IsotropicProfile,
    Light,
    Plane,
    Rig,
    Scene,
    SpotProfile,
)

#: trapezoid quadrature of the profile against closed forms
POWER_REL = 1e-5

ROOT = Path(__file__).resolve().parents[2]
TANK = ROOT / "calib" / "examples" / "tank"
TANK_WATER = Water(
    np.array([0.35, 0.12, 0.10]), np.array([0.20, 0.25, 0.30]), HenyeyGreenstein(0.9)
)


def light(profile, intensity=(2.0, 3.0, 4.0)) -> Light:
    return Light(np.zeros(3), np.array([0.0, 0.0, 1.0]), np.array(intensity), profile)


def test_radiant_power_closed_forms():
    i0 = np.array([2.0, 3.0, 4.0])
    np.testing.assert_allclose(
        radiant_power(light(IsotropicProfile())), 4 * np.pi * i0, rtol=POWER_REL
    )
    np.testing.assert_allclose(
        radiant_power(light(CosinePowerProfile(3.0))), 2 * np.pi * i0 / 4.0, rtol=POWER_REL
    )
    cut = np.radians(30.0)
    np.testing.assert_allclose(
        radiant_power(light(SpotProfile(cut, cut))), 2 * np.pi * (1 - np.cos(cut)) * i0, rtol=1e-3
    )
    beam, cut = np.radians(20.0), np.radians(40.0)
    ramp = integrate.quad(lambda t: (cut - t) / (cut - beam) * np.sin(t), beam, cut)[0]
    want = 2 * np.pi * ((1 - np.cos(beam)) + ramp) * i0
    np.testing.assert_allclose(radiant_power(light(SpotProfile(beam, cut))), want, rtol=POWER_REL)


def tank_lights() -> list[Light]:
    spot = SpotProfile(np.radians(25.0), np.radians(40.0))
    return [
        Light(np.array([-0.25, 0, 0]), np.array([0.25, 0, 1.5]), np.full(3, 25.0), spot, "port"),
        Light(np.array([0.25, 0, 0]), np.array([-0.25, 0, 1.5]), np.full(3, 25.0), spot, "stbd"),
    ]


def test_placement_round_trip_and_budget():
    lights = tank_lights()
    budget = float(sum(np.mean(radiant_power(li)) for li in lights))
    place = Placement(lights, dict(DEFAULT_BOUNDS), budget)
    x0, vals = place.start()
    back = place.to_lights(x0, x0)
    for a, b in zip(lights, back, strict=True):
        np.testing.assert_allclose(b.position, a.position, atol=1e-12)
        np.testing.assert_allclose(b.direction, a.direction, atol=1e-12)
        np.testing.assert_allclose(b.intensity, a.intensity, rtol=1e-9)
        assert b.profile.cutoff == pytest.approx(a.profile.cutoff)
    assert [v["share"] for v in vals] == pytest.approx([0.5, 0.5])
    rng = np.random.default_rng(3)
    for _ in range(5):
        new = place.to_lights(rng.uniform(0, 1, x0.size), x0)
        assert sum(np.mean(radiant_power(li)) for li in new) == pytest.approx(budget, rel=1e-9)
        for li in new:
            assert DEFAULT_BOUNDS["x"][0] <= li.position[0] <= DEFAULT_BOUNDS["x"][1]
            assert li.profile.beam / li.profile.cutoff == pytest.approx(25 / 40)


def test_parse_bounds_errors():
    assert parse_bounds("x=-0.3:0.3,beam_deg=10:30")["x"] == (-0.3, 0.3)
    for bad in ("q=0:1", "x=1:0", "x=0", "beam_deg=0:120", "aim_deg=-90:0"):
        with pytest.raises(ValueError, match="--bounds"):
            parse_bounds(bad)


def small_scene(lights: list[Light], water: Water, *, width: int = 32, sensor=None) -> Scene:
    cam = scaled_camera(Camera(640, 480, 600.0, 600.0, 319.5, 239.5), width)
    plane = Plane(
        np.array([0, 0, 1.5]),
        np.array([1.0, 0, 0]),
        np.array([0, 1.0, 0]),
        (3.0, 2.0),
        albedo=np.full(3, 0.5),
    )
    return Scene(Rig(cam, lights, sensor), water, [plane])


def test_search_drops_the_light_that_only_adds_backscatter():
    """Light 'cross' is aimed across the view near the camera: it adds backscatter and no
    light on the wall. With only the power shares free, the best contrast gives it the
    smallest share the bounds allow (0.05 against 1)."""
    spot = SpotProfile(np.radians(15.0), np.radians(20.0))
    good = Light(np.array([-0.3, 0, 0]), np.array([0.3, 0, 1.5]), np.full(3, 20.0), spot, "good")
    cross = Light(np.array([0.3, 0, 0]), np.array([-1.0, 0, 0.3]), np.full(3, 20.0), spot, "cross")
    scene = small_scene([good, cross], TANK_WATER)
    res = optimize_lights(
        scene,
        objective="contrast",
        vary=frozenset({"power"}),
        search_width=24,
        image_width=32,
        max_evals=40,
        starts=0,
        orders="single",
    )
    assert res.best[1]["share"] == pytest.approx(0.05 / 1.05, rel=0.05)
    assert res.after > res.before + 0.01  # full model
    total = sum(np.mean(radiant_power(li)) for li in res.rig.lights)
    assert total == pytest.approx(res.power_w, rel=1e-9)
    assert res.model["orders"] == "single"


@pytest.mark.parametrize(
    "water", [TANK_WATER, water_from_preset("jerlov-III")], ids=["tank", "III"]
)
def test_backscatter_falls_as_lights_move_apart(water):
    """The classic result: at fixed power and aim (the wall's centre at 1.5 m), the
    backscatter over the view falls and the contrast S / (S + B) rises with separation."""
    spot = SpotProfile(np.radians(25.0), np.radians(40.0))
    bs, contrast = [], []
    for sep in (0.1, 0.3, 0.6):
        lights = [
            Light(np.array([-sep / 2, 0, 0]), np.array([sep / 2, 0, 1.5]), np.full(3, 25.0), spot),
            Light(np.array([sep / 2, 0, 0]), np.array([-sep / 2, 0, 1.5]), np.full(3, 25.0), spot),
        ]
        r = render_scene(small_scene(lights, water, width=24), components=["direct", "backscatter"])
        bs.append(float(r["backscatter"].mean()))
        contrast.append(float((r["direct"] / r["total"]).mean()))
    assert bs[0] > bs[1] > bs[2]
    assert contrast[0] < contrast[1] < contrast[2]


RIG = (TANK / "rig.toml").read_text()


def test_cli_lights_optimize(tmp_path: Path, capsys):
    small = RIG.replace("width = 640", "width = 32").replace("height = 480", "height = 24")
    small = small.replace("fx = 600.0", "fx = 30.0").replace("fy = 600.0", "fy = 30.0")
    small = small.replace("cx = 319.5", "cx = 15.5").replace("cy = 239.5", "cy = 11.5")
    (tmp_path / "rig.toml").write_text(small)
    out = tmp_path / "new" / "rig_opt.toml"
    argv = [
        "lights",
        "optimize",
        str(tmp_path / "rig.toml"),
        "--water",
        str(TANK / "water.toml"),
        "--scene",
        str(TANK / "scene.toml"),
        "--objective",
        "snr",
        "--max-evals",
        "6",
        "--starts",
        "1",
        "--search-width",
        "16",
        "--out",
        str(out),
        "--json",
        "--quiet",
        "--bounds",
        "x=-0.4:0.4,z=-0.1:0",
    ]
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["objective"] == "snr"
    assert rep["improvement"] == pytest.approx(rep["after"] - rep["before"])
    assert rep["model"]["orders"] in ("single", "multiple")
    assert rep["bounds"]["x"] == [-0.4, 0.4]
    for name in ("rig_opt.toml", "rig_opt.before.png", "rig_opt.after.png", "rig_opt.json"):
        assert (out.parent / name).is_file()
    from uwlab.scene import load_rig

    new = load_rig(out)
    assert sum(np.mean(radiant_power(li)) for li in new.lights) == pytest.approx(
        rep["power_budget_w"], rel=1e-6
    )
    for li in new.lights:
        assert -0.4 <= li.position[0] <= 0.4 and -0.1 <= li.position[2] <= 0.0
    assert main(argv) == 2  # exists
    assert "exists" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--bounds", "x=1:0"], "--bounds"),
        (["--vary", "colour"], "--vary"),
        (["--power", "-1"], "--power"),
        (["--water", "jerlov-XX"], "preset"),
    ],
)
def test_cli_lights_bad_input(tmp_path: Path, capsys, extra, message):
    argv = [
        "lights",
        "optimize",
        str(TANK / "rig.toml"),
        "--water",
        str(TANK / "water.toml"),
        "--scene",
        str(TANK / "scene.toml"),
        "--objective",
        "contrast",
        "--out",
        str(tmp_path / "r.toml"),
        *extra,
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_snr_objective_needs_a_sensor():
    scene = small_scene(tank_lights(), TANK_WATER)
    with pytest.raises(ValueError, match=r"\[sensor\]"):
        optimize_lights(scene, objective="snr", max_evals=1, starts=0)
