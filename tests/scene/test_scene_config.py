"""rig.toml / water.toml / scene.toml loaders: examples, round trip, every validation error."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from uwlab.errors import ConfigError, GeometryError
from uwlab.scene import (
    Plane,
    SpotProfile,
    TabulatedProfile,
    dump_rig,
    dump_scene,
    dump_water,
    dumps_toml,
    load_rig,
    load_scene,
    load_water,
    load_water_file,
)

ROOT = Path(__file__).resolve().parents[2]
TANK = ROOT / "calib" / "examples" / "tank"

RIG: dict[str, Any] = {
    "schema": "uwlab.rig/1",
    "camera": {
        "width": 16,
        "height": 12,
        "fx": 20.0,
        "fy": 20.0,
        "cx": 7.5,
        "cy": 5.5,
        "dist": [0.0, 0.0, 0.0, 0.0, 0.0],
    },
    "sensor": {
        "black_level": 256,
        "white_level": 16383,
        "gain_e": 0.5,
        "read_noise_dn": 2.0,
        "k": [1.0e4, 1.2e4, 0.9e4],
        "exposure_s": 0.01,
        "bayer": "RGGB",
    },
    "lights": [
        {
            "name": "port",
            "position": [-0.25, 0.0, 0.0],
            "direction": [0.3, 0.0, 1.0],
            "intensity": [20.0, 20.0, 20.0],
            "profile": {"model": "spot", "beam_deg": 30.0, "cutoff_deg": 45.0},
        },
        {
            "name": "starboard",
            "position": [0.25, 0.0, 0.0],
            "direction": [-0.3, 0.0, 1.0],
            "intensity": [20.0, 20.0, 20.0],
            "profile": {"model": "cosine", "exponent": 2.0},
        },
    ],
}

WATER: dict[str, Any] = {
    "schema": "uwlab.water/1",
    "channels": ["R", "G", "B"],
    "absorption": [0.35, 0.08, 0.06],
    "scattering": [0.25, 0.27, 0.30],
    "phase": {"model": "hg", "g": 0.9},
}

SCENE: dict[str, Any] = {
    "schema": "uwlab.scene/1",
    "rig": "rig.toml",
    "water": "water.toml",
    "surfaces": [
        {
            "type": "plane",
            "center": [0.0, 0.0, 1.5],
            "u_axis": [1.0, 0.0, 0.0],
            "v_axis": [0.0, 1.0, 0.0],
            "size_m": [3.0, 2.0],
            "albedo": [0.5, 0.5, 0.5],
        }
    ],
}


def write(path: Path, table: dict[str, Any]) -> Path:
    path.write_text(dumps_toml(table))
    return path


def write_all(tmp: Path, rig=RIG, water=WATER, scene=SCENE) -> Path:  # type: ignore[no-untyped-def]
    write(tmp / "rig.toml", rig)
    write(tmp / "water.toml", water)
    return write(tmp / "scene.toml", scene)


def setkey(table: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    """Copy of ``table`` with ``a.b[1].c`` set (``value is DELETE`` removes it)."""
    out = copy.deepcopy(table)
    node: Any = out
    parts = dotted.replace("]", "").replace("[", ".").split(".")
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node[p]
    last = parts[-1]
    if value is DELETE:
        del node[last]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return out


DELETE = object()


# ------------------------------------------------------------------ examples


def test_tank_example_loads_with_formats_values():
    scene = load_scene(TANK / "scene.toml")
    cam = scene.camera
    assert (cam.width, cam.height, cam.fx, cam.fy) == (640, 480, 600.0, 600.0)
    assert len(scene.lights) == 2
    xs = sorted(light.position[0] for light in scene.lights)
    assert xs == [-0.25, 0.25]
    for light in scene.lights:
        assert np.linalg.norm(light.direction) == pytest.approx(1.0, abs=1e-12)
        assert isinstance(light.profile, SpotProfile)
        assert light.profile.cutoff == pytest.approx(math.radians(40.0))
    # optical depth at the back wall <= 1 in every channel (the model's stated range)
    plane = scene.surfaces[0]
    assert isinstance(plane, Plane)
    assert np.all(scene.water.extinction * plane.center[2] <= 1.0)
    # the texture is the 8-bit PNG scaled by 1/255, in R, G, B order
    png = cv2.imread(str(TANK / "target.png"), cv2.IMREAD_UNCHANGED)[..., ::-1]
    assert plane.albedo is not None
    np.testing.assert_array_equal(plane.albedo, png / 255.0)
    assert scene.rig.sensor is not None and scene.rig.sensor.k is not None
    assert scene.rig.sensor.k.shape == (3,)


def test_sample_rig_loads():
    rig = load_rig(ROOT / "calib" / "rigs" / "rov_1280x800.toml")
    assert rig.camera.shape == (800, 1280)
    assert rig.camera.distorted
    assert rig.sensor is not None and rig.sensor.bayer == "RGGB"
    prof = rig.lights[0].profile
    assert isinstance(prof, TabulatedProfile)
    # 30 deg off axis: tabulated 0.76; 35 deg: halfway between 0.76 and 0.52
    assert prof.relative(np.cos(np.radians(30.0))) == pytest.approx(0.76)
    assert prof.relative(np.cos(np.radians(35.0))) == pytest.approx(0.64)


def test_board_example_matches_formats_and_builds_in_opencv():
    with (ROOT / "calib" / "boards" / "charuco_7x5.toml").open("rb") as fh:
        board = tomllib.load(fh)
    assert board["schema"] == "uwlab.board/1"
    assert set(board) == {
        "schema",
        "type",
        "squares",
        "square_m",
        "marker_m",
        "dictionary",
        "legacy_pattern",
        "albedo_white",
        "albedo_black",
    }
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board["dictionary"]))
    cb = cv2.aruco.CharucoBoard(
        tuple(board["squares"]), board["square_m"], board["marker_m"], dictionary
    )
    # a 7 x 5 ChArUco board has 17 markers (half the squares, rounded down) and 24 corners
    assert len(cb.getIds()) == 17
    assert cb.getChessboardCorners().shape == (24, 3)


# ------------------------------------------------------------------ round trips


def test_rig_water_scene_round_trip(tmp_path):
    scene_file = write_all(tmp_path)
    scene = load_scene(scene_file)
    out = dump_scene(scene, tmp_path / "out" / "resolved.toml")
    again = load_scene(out)
    assert again.camera == scene.camera
    for a, b in zip(scene.lights, again.lights, strict=True):
        np.testing.assert_allclose(a.position, b.position, rtol=0, atol=0)
        np.testing.assert_allclose(a.direction, b.direction, rtol=0, atol=1e-15)
        np.testing.assert_allclose(a.intensity, b.intensity, rtol=0, atol=0)
        assert type(a.profile) is type(b.profile)
    assert again.lights[0].profile.beam == pytest.approx(math.radians(30.0), rel=1e-14)  # type: ignore[attr-defined]
    np.testing.assert_array_equal(again.water.absorption, scene.water.absorption)
    assert again.water.phase.mean_cosine() == 0.9
    s1, s2 = scene.rig.sensor, again.rig.sensor
    assert s1 is not None and s2 is not None
    for attr in ("black_level", "white_level", "gain_e", "read_noise_dn", "exposure_s", "bayer"):
        assert getattr(s1, attr) == getattr(s2, attr), attr
    np.testing.assert_array_equal(s1.k, s2.k)  # type: ignore[arg-type]
    assert (s2.black_level, s2.bayer) == (256.0, "RGGB")


def test_round_trip_of_tank_example_keeps_texture(tmp_path):
    scene = load_scene(TANK / "scene.toml")
    out = dump_scene(scene, tmp_path / "scene.resolved.toml")
    again = load_scene(out)
    assert isinstance(again.surfaces[0], Plane)
    np.testing.assert_array_equal(again.surfaces[0].albedo, scene.surfaces[0].albedo)  # type: ignore[union-attr]
    assert (tmp_path / "scene.resolved.back_wall.albedo.npy").is_file()


def test_dump_rig_and_water_files(tmp_path):
    rig = load_rig(write(tmp_path / "rig.toml", RIG))
    dump_rig(rig, tmp_path / "rig2.toml")
    assert load_rig(tmp_path / "rig2.toml").camera == rig.camera
    posterior = {
        "chain": "chain.npy",
        "walkers": 32,
        "absorption_median": [0.3, 0.1, 0.05],
        "g": {"median": 0.9, "p16": 0.88, "p84": 0.92},
    }
    water = load_water(write(tmp_path / "water.toml", WATER))
    dump_water(water, tmp_path / "fit.toml", posterior=posterior)
    w2, post = load_water_file(tmp_path / "fit.toml")
    assert post == posterior
    np.testing.assert_array_equal(w2.scattering, water.scattering)
    assert load_water_file(tmp_path / "water.toml")[1] is None


def test_inline_rig_and_water_and_wavelengths(tmp_path):
    rig = setkey(RIG, "lights[0].intensity", [1.0, 2.0])
    rig = setkey(rig, "lights[1].intensity", [1.0, 2.0])
    rig = setkey(rig, "sensor.k", [1.0, 1.0])
    water = {
        "wavelengths_nm": [450.0, 550.0],
        "absorption": [0.02, 0.06],
        "scattering": [0.1, 0.1],
        "phase": {"model": "isotropic"},
    }
    scene = setkey(SCENE, "rig", {k: v for k, v in rig.items() if k != "schema"})
    scene = setkey(scene, "water", water)
    scene = setkey(scene, "surfaces[0].albedo", [0.2, 0.3])
    s = load_scene(write(tmp_path / "scene.toml", scene))
    assert s.water.channels == ("450nm", "550nm")
    assert s.water.phase.backscatter_fraction() == 0.5
    out = dump_scene(s, tmp_path / "o" / "s.toml")
    assert load_scene(out).water.channels == ("450nm", "550nm")


def test_toml_emitter_reads_back():
    table = {
        "schema": "x",
        "a": 1,
        "b": [1.0e-5, 2.5, -0.0],
        "s": 'quo"te\n',
        "flag": True,
        "sec": {"x": 0.1, "inline": {"model": "hg", "g": 0.9}, "deep": {"t": {"u": 1}}},
        "arr": [{"name": "a", "p": {"m": "spot"}}, {"name": "b"}],
    }
    assert tomllib.loads(dumps_toml(table)) == table


# ------------------------------------------------------------------ validation errors

RIG_ERRORS = [
    # (dotted key, bad value, key expected in the message, text expected)
    ("schema", "uwlab.rig/2", "schema", "uwlab.rig/2"),
    ("camera.width", 640.5, "camera.width", "640.5"),
    ("camera.width", 0, "camera.width", "0"),
    ("camera.fx", -600.0, "camera.fx", "-600.0"),
    ("camera.cx", "319.5", "camera.cx", "'319.5'"),
    ("camera.fy", math.nan, "camera.fy", "nan"),
    ("camera.dist", [0.1, 0.0, 0.0], "camera.dist", "[0.1, 0.0, 0.0]"),
    ("camera.fov", 60.0, "camera.fov", "60.0"),
    ("camera.height", DELETE, "camera.height", "missing"),
    ("sensor.k", [1.0, -2.0, 1.0], "sensor.k[1]", "-2.0"),
    ("sensor.k", [1.0, 1.0], "sensor.k", "[1.0, 1.0]"),
    ("sensor.gain_e", 0.0, "sensor.gain_e", "0.0"),
    ("sensor.white_level", 100, "sensor.white_level", "100"),
    ("sensor.bayer", "RGBG", "sensor.bayer", "'RGBG'"),
    ("sensor.exposure_s", math.inf, "sensor.exposure_s", "inf"),
    ("lights[1].profile.cutoff_deg", 200.0, "lights[1].profile.exponent", "missing"),
    ("lights[0].profile.cutoff_deg", 200.0, "lights[0].profile.cutoff_deg", "200.0"),
    ("lights[0].profile.beam_deg", 50.0, "lights[0].profile.beam_deg", "50.0"),
    ("lights[0].profile.model", "gobo", "lights[0].profile.model", "'gobo'"),
    ("lights[0].profile.cutoff_deg", DELETE, "lights[0].profile.cutoff_deg", "missing"),
    ("lights[1].profile.exponent", -1.0, "lights[1].profile.exponent", "-1.0"),
    ("lights[0].position", [0.0, 0.0], "lights[0].position", "[0.0, 0.0]"),
    ("lights[0].direction", [0.0, 0.0, 0.0], "lights[0].direction", "[0.0, 0.0, 0.0]"),
    ("lights[0].intensity", [20.0, -1.0, 20.0], "lights[0].intensity[1]", "-1.0"),
    ("lights[1].intensity", [20.0, 20.0], "lights[1].intensity", "[20.0, 20.0]"),
    ("lights[1].name", "port", "lights[1].name", "'port'"),
    ("lights[0].colour", "red", "lights[0].colour", "'red'"),
    ("lights[0].profile", "spot", "lights[0].profile", "'spot'"),
    ("lights[0].position", [0.0, True, 1.0], "lights[0].position[1]", "True"),
]


@pytest.mark.parametrize(("dotted", "value", "key", "text"), RIG_ERRORS)
def test_rig_errors_name_file_key_value(tmp_path, dotted, value, key, text):
    if dotted.startswith("lights[1].profile.cutoff"):
        table = setkey(RIG, "lights[1].profile", {"model": "cosine"})
    else:
        table = setkey(RIG, dotted, value)
    f = write(tmp_path / "myrig.toml", table)
    with pytest.raises(ConfigError) as info:
        load_rig(f)
    msg = str(info.value)
    assert str(f) in msg
    assert f"{key}: " in msg, msg
    assert text in msg, msg
    assert info.value.key == key
    assert info.value.file == str(f)


def test_tabulated_profile_errors(tmp_path):
    bad = {"model": "tabulated", "angles_deg": [0.0, 30.0, 20.0], "relative": [1.0, 0.5, 0.1]}
    f = write(tmp_path / "r.toml", setkey(RIG, "lights[1].profile", bad))
    with pytest.raises(ConfigError, match=r"lights\[1\]\.profile\.angles_deg: .*30\.0, 20\.0"):
        load_rig(f)
    bad = {"model": "tabulated", "angles_deg": [0.0, 30.0], "relative": [1.0]}
    f = write(tmp_path / "r.toml", setkey(RIG, "lights[1].profile", bad))
    with pytest.raises(ConfigError, match=r"lights\[1\]\.profile\.relative: must have 2"):
        load_rig(f)


WATER_ERRORS = [
    ("schema", "uwlab.rig/1", "schema", "'uwlab.rig/1'"),
    ("absorption", [0.35, -0.08, 0.06], "absorption[1]", "-0.08"),
    ("scattering", [0.25, 0.27], "scattering", "[0.25, 0.27]"),
    ("scattering", [0.25, math.inf, 0.3], "scattering[1]", "inf"),
    ("phase.g", 1.0, "phase.g", "1.0"),
    ("phase.g", -1.5, "phase.g", "-1.5"),
    ("phase", 0.9, "phase", "0.9"),
    ("phase", DELETE, "phase", "missing"),
    ("channels", ["R", "G"], "channels", "2"),
    ("channels", ["R", "R", "B"], "channels", "['R', 'R', 'B']"),
    ("turbidity", 3.0, "turbidity", "3.0"),
    ("absorption", "0.3", "absorption", "'0.3'"),
]


@pytest.mark.parametrize(("dotted", "value", "key", "text"), WATER_ERRORS)
def test_water_errors_name_file_key_value(tmp_path, dotted, value, key, text):
    f = write(tmp_path / "w.toml", setkey(WATER, dotted, value))
    with pytest.raises(ConfigError) as info:
        load_water(f)
    msg = str(info.value)
    assert msg.startswith(f"{f}: {key}: "), msg
    assert text in msg, msg


def test_water_preset_excludes_coefficients(tmp_path):
    table = setkey(WATER, "preset", "jerlov-II")
    f = write(tmp_path / "w.toml", table)
    with pytest.raises(ConfigError, match=r"w\.toml: absorption: give either preset"):
        load_water(f)


def _texture(tmp: Path, name: str, arr: np.ndarray) -> str:
    p = tmp / name
    if name.endswith(".npy"):
        np.save(p, arr)
    else:
        cv2.imwrite(str(p), arr)
    return name


def test_scene_errors_name_file_key_value(tmp_path):
    write(tmp_path / "rig.toml", RIG)
    write(tmp_path / "water.toml", WATER)
    cases = [
        ("surfaces[0].albedo", [0.5, 1.2, 0.5], "surfaces[0].albedo[1]", "1.2"),
        ("surfaces[0].albedo", [0.5, 0.5], "surfaces[0].albedo", "[0.5, 0.5]"),
        ("surfaces[0].size_m", [3.0, -2.0], "surfaces[0].size_m[1]", "-2.0"),
        ("surfaces[0].center", [0.0, 1.5], "surfaces[0].center", "[0.0, 1.5]"),
        ("surfaces[0].v_axis", [1.0, 1.0, 0.0], "surfaces[0].v_axis", "[1.0, 1.0, 0.0]"),
        ("surfaces[0].type", "sphere", "surfaces[0].type", "'sphere'"),
        ("surfaces[0].roughness", 0.1, "surfaces[0].roughness", "0.1"),
        ("surfaces[0].albedo_map", "nothere.png", "surfaces[0]", "albedo, albedo_map"),
        ("rig", "missing.toml", "rig", "'missing.toml'"),
        ("water", 3, "water", "3"),
        ("schema", "uwlab.scene/0", "schema", "'uwlab.scene/0'"),
    ]
    for dotted, value, key, text in cases:
        f = write(tmp_path / "scene.toml", setkey(SCENE, dotted, value))
        with pytest.raises(ConfigError) as info:
            load_scene(f)
        msg = str(info.value)
        assert msg.startswith(f"{f}: {key}: "), (dotted, msg)
        assert text in msg, (dotted, msg)


def test_scene_channel_mismatch_names_rig_file(tmp_path):
    water = setkey(WATER, "channels", ["R", "G", "B", "NIR"])
    water = setkey(water, "absorption", [0.3, 0.1, 0.1, 1.0])
    water = setkey(water, "scattering", [0.3, 0.1, 0.1, 0.2])
    f = write_all(tmp_path, water=water, scene=setkey(SCENE, "surfaces[0].albedo", [0.5] * 4))
    with pytest.raises(ConfigError) as info:
        load_scene(f)
    assert str(info.value).startswith(f"{tmp_path / 'rig.toml'}: lights[0].intensity: has 3")


def test_texture_channel_mismatch_and_range(tmp_path):
    write(tmp_path / "rig.toml", RIG)
    write(tmp_path / "water.toml", WATER)
    surf = {k: v for k, v in SCENE["surfaces"][0].items() if k != "albedo"}
    two = _texture(tmp_path, "two.npy", np.full((4, 5, 2), 0.5))
    f = write(tmp_path / "scene.toml", setkey(SCENE, "surfaces[0]", {**surf, "albedo_map": two}))
    with pytest.raises(
        ConfigError, match=r"surfaces\[0\]\.albedo_map: .*2 channels, the scene has 3"
    ):
        load_scene(f)
    hot = _texture(tmp_path, "hot.npy", np.full((4, 5, 3), 1.5))
    f = write(tmp_path / "scene.toml", setkey(SCENE, "surfaces[0]", {**surf, "albedo_map": hot}))
    with pytest.raises(ConfigError, match=r"albedo_map: albedo must lie in \[0, 1\].*1\.5"):
        load_scene(f)
    # a radiance map may exceed 1; a grey 16-bit PNG broadcasts to 3 channels
    grey = _texture(tmp_path, "g.png", np.full((4, 5), 65535, np.uint16))
    f = write(tmp_path / "scene.toml", setkey(SCENE, "surfaces[0]", {**surf, "radiance_map": grey}))
    s = load_scene(f)
    assert s.surfaces[0].radiance.shape == (4, 5, 3)  # type: ignore[attr-defined]
    assert np.all(s.surfaces[0].radiance == 1.0)  # type: ignore[attr-defined]


# ------------------------------------------------------------------ geometry errors


def _scene_with(tmp: Path, surface: dict[str, Any], rig: dict[str, Any] = RIG) -> Path:
    return write_all(tmp, rig=rig, scene=setkey(SCENE, "surfaces[0]", surface))


def test_plane_through_pinhole_is_geometry_error(tmp_path):
    surf = setkey(SCENE["surfaces"][0], "center", [1.0, 0.0, 0.0])
    surf["u_axis"] = [0.0, 0.0, 1.0]
    surf["v_axis"] = [1.0, 0.0, 0.0]  # the plane y = 0 contains the origin
    f = _scene_with(tmp_path, surf)
    with pytest.raises(
        GeometryError, match=r"scene\.toml: surfaces\[0\]: .*contains the camera pinhole"
    ):
        load_scene(f)


def test_light_on_plane_is_geometry_error(tmp_path):
    surf = setkey(SCENE["surfaces"][0], "center", [0.0, 0.0, 1.5])
    rig = setkey(RIG, "lights[1].position", [0.5, 0.2, 1.5])
    f = _scene_with(tmp_path, surf, rig)
    with pytest.raises(GeometryError, match=r"lights\[1\]: light 'starboard' .*lies on surface"):
        load_scene(f)


def test_plane_facing_away_from_all_lights_is_geometry_error(tmp_path):
    # both lights sit behind the wall (z = 2 > 1.5): its front side (towards the camera)
    # gets no light
    rig = setkey(RIG, "lights[0].position", [-0.2, 0.0, 2.0])
    rig = setkey(rig, "lights[1].position", [0.2, 0.0, 2.0])
    f = _scene_with(tmp_path, SCENE["surfaces"][0], rig)
    with pytest.raises(GeometryError, match=r"surfaces\[0\]: plane 'plane0' faces away"):
        load_scene(f)
    # one light in front is enough; an emissive plane needs no light at all
    rig1 = setkey(rig, "lights[1].position", [0.2, 0.0, 0.0])
    assert load_scene(_scene_with(tmp_path, SCENE["surfaces"][0], rig1))
    emissive = {k: v for k, v in SCENE["surfaces"][0].items() if k != "albedo"}
    emissive["radiance"] = [1.0, 1.0, 1.0]
    assert load_scene(_scene_with(tmp_path, emissive, rig))


def test_light_inside_depth_map_surface_is_geometry_error(tmp_path):
    depth = np.full((12, 16), 1.0)
    np.save(tmp_path / "d.npy", depth)
    surf = {"type": "depth_map", "depth": "d.npy", "albedo": [0.5, 0.5, 0.5]}
    rig = setkey(RIG, "lights[0].position", [0.0, 0.0, 1.2])  # behind the surface at Z = 1
    with pytest.raises(GeometryError, match=r"lights\[0\]: .*inside depth-map surface"):
        load_scene(_scene_with(tmp_path, surf, rig))
    rig = setkey(RIG, "lights[0].position", [0.0, 0.0, 0.8])
    s = load_scene(_scene_with(tmp_path, surf, rig))
    assert s.surfaces[0].depth.shape == (12, 16)  # type: ignore[attr-defined]


def test_depth_map_size_must_match_camera(tmp_path):
    np.save(tmp_path / "d.npy", np.ones((12, 15)))
    surf = {"type": "depth_map", "depth": "d.npy", "albedo": [0.5, 0.5, 0.5]}
    with pytest.raises(ConfigError, match=r"surfaces\[0\]\.depth: must be \(12, 16\).*\(12, 15\)"):
        load_scene(_scene_with(tmp_path, surf))


# ------------------------------------------------------------------ phase models and presets


@pytest.mark.parametrize(
    "phase",
    [
        {"model": "fournier-forand", "n": 1.10, "mu": 3.5835},
        {"model": "fournier-forand", "backscatter_fraction": 0.01831},
        {"model": "two-term-hg", "g1": 0.9, "g2": -0.3, "alpha": 0.95},
        {"model": "petzold"},
    ],
)
def test_water_phase_models_load_and_round_trip(tmp_path, phase):
    w = load_water(write(tmp_path / "w.toml", setkey(WATER, "phase", phase)))
    assert w.phase.model == phase["model"]
    assert w.phase.normalisation() == pytest.approx(1.0, rel=1e-3)
    dump_water(w, tmp_path / "w2.toml")
    w2 = load_water(tmp_path / "w2.toml")
    assert w2.phase.mean_cosine() == pytest.approx(w.phase.mean_cosine(), rel=1e-12)


def test_fournier_forand_by_n_mu_gives_published_backscatter_fraction(tmp_path):
    table = setkey(WATER, "phase", {"model": "fournier-forand", "n": 1.10, "mu": 3.5835})
    w = load_water(write(tmp_path / "w.toml", table))
    assert w.phase.backscatter_fraction() == pytest.approx(0.01831, rel=2e-3)  # model.md


def test_inline_water_error_key_is_dotted_from_scene(tmp_path):
    water = setkey({k: v for k, v in WATER.items() if k != "schema"}, "phase.g", 1.2)
    write(tmp_path / "rig.toml", RIG)
    f = write(tmp_path / "scene.toml", setkey(SCENE, "water", water))
    with pytest.raises(ConfigError) as info:
        load_scene(f)
    assert str(info.value).startswith(f"{f}: water.phase.g: ")
    assert "1.2" in str(info.value)
    rig = setkey({k: v for k, v in RIG.items() if k != "schema"}, "lights[1].profile.exponent", -2)
    write(tmp_path / "water.toml", WATER)
    f = write(tmp_path / "scene.toml", setkey(SCENE, "rig", rig))
    with pytest.raises(
        ConfigError, match=r"scene\.toml: rig\.lights\[1\]\.profile\.exponent: .*-2"
    ):
        load_scene(f)


def test_water_preset_and_unknown_preset(tmp_path):
    w = load_water(write(tmp_path / "w.toml", {"schema": "uwlab.water/1", "preset": "jerlov-II"}))
    assert w.n_channels == 3 and np.all(w.extinction > 0)
    spectral = {"schema": "uwlab.water/1", "preset": "jerlov-IB", "wavelengths_nm": [450, 550]}
    w = load_water(write(tmp_path / "w.toml", spectral))
    assert w.channels == ("450nm", "550nm")
    f = write(tmp_path / "w.toml", {"schema": "uwlab.water/1", "preset": "jerlov-XX"})
    with pytest.raises(ConfigError, match=r"w\.toml: preset: .*'jerlov-XX'"):
        load_water(f)


def test_sensor_flat_field_relative_to_rig_file(tmp_path):
    flat = np.linspace(0.8, 1.0, 12 * 16).reshape(12, 16)
    (tmp_path / "cal").mkdir()
    np.save(tmp_path / "cal" / "flat.npy", flat)
    rig = setkey(RIG, "sensor.flat_field", "flat.npy")
    r = load_rig(write(tmp_path / "cal" / "rig.toml", rig))
    assert r.sensor is not None
    np.testing.assert_array_equal(r.sensor.flat, flat)
    dump_rig(r, tmp_path / "out" / "rig.toml")
    r2 = load_rig(tmp_path / "out" / "rig.toml")
    np.testing.assert_array_equal(r2.sensor.flat, flat)  # type: ignore[union-attr]
    np.save(tmp_path / "cal" / "flat.npy", flat[:, :15])
    with pytest.raises(ConfigError, match=r"sensor\.flat_field: must be \(12, 16\)"):
        load_rig(tmp_path / "cal" / "rig.toml")


def test_toml_syntax_error_names_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('schema = "uwlab.rig/1"\n[camera\nwidth = 3\n')
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_rig(f)
    with pytest.raises(ConfigError, match=r"nothere\.toml: file not found"):
        load_rig(tmp_path / "nothere.toml")


def test_table_source_uses_file_for_messages_and_paths(tmp_path):
    write(tmp_path / "rig.toml", RIG)
    write(tmp_path / "water.toml", WATER)
    table = tomllib.loads(dumps_toml(SCENE))
    scene = load_scene(table, file=tmp_path / "virtual.toml")
    assert scene.camera.width == 16
    with pytest.raises(ConfigError, match=r"virtual\.toml: surfaces\[0\]\.albedo\[0\]: .*-0\.5"):
        load_scene(
            setkey(table, "surfaces[0].albedo", [-0.5, 0.5, 0.5]), file=tmp_path / "virtual.toml"
        )
