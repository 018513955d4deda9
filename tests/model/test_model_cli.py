"""`uwlab simulate`: outputs of formats.md and one-line errors with exit status 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwlab.cli.main import main

ROOT = Path(__file__).resolve().parents[2]

RIG = """schema = "uwlab.rig/1"
[camera]
width = 48
height = 36
fx = 45.0
fy = 45.0
cx = 23.5
cy = 17.5
[[lights]]
name = "port"
position = [-0.25, 0.0, 0.0]
direction = [0.2, 0.0, 1.0]
intensity = [20.0, 20.0, 20.0]
profile = { model = "spot", beam_deg = 30.0, cutoff_deg = 45.0 }
"""

WATER = """schema = "uwlab.water/1"
channels = ["R", "G", "B"]
absorption = [0.35, 0.08, 0.06]
scattering = [0.25, 0.27, 0.30]
phase = { model = "hg", g = 0.9 }
"""

PLANE = """schema = "uwlab.scene/1"
rig = "rig.toml"
water = "water.toml"
[[surfaces]]
type = "plane"
center = [0.0, 0.0, {z}]
u_axis = [1.0, 0.0, 0.0]
v_axis = [0.0, 1.0, 0.0]
size_m = [3.0, 2.0]
albedo = [0.5, 0.5, 0.5]
"""


def _write(
    tmp: Path, *, rig: str = RIG, water: str = WATER, scene: str = PLANE.replace("{z}", "1.5")
) -> Path:
    (tmp / "rig.toml").write_text(rig)
    (tmp / "water.toml").write_text(water)
    (tmp / "scene.toml").write_text(scene)
    return tmp / "scene.toml"


def test_outputs_follow_formats_md(tmp_path):
    scene = _write(tmp_path)
    out = tmp_path / "out"
    assert main(["simulate", str(scene), "--out", str(out), "--quiet"]) == 0
    parts = {}
    names = ("direct", "blur", "backscatter", "illumination_scatter", "multiple")
    for name in (*names, "total"):
        arr = np.load(out / f"{name}.npy")
        assert arr.dtype == np.float32 and arr.shape == (36, 48, 3), name
        assert np.all(np.isfinite(arr)) and np.all(arr >= 0), name
        parts[name] = arr
    # orders = "multiple" by default: total.npy includes multiple.npy
    np.testing.assert_allclose(parts["total"], sum(parts[n] for n in names), rtol=1e-5)
    import tifffile

    rgb = tifffile.imread(out / "image.tif")  # raw DN, RGB order
    assert rgb.dtype == np.uint16 and rgb.shape == (36, 48, 3)
    # image.png is a display rendering (8-bit sRGB), brighter than the raw data
    disp = cv2.imread(str(out / "image.png"), cv2.IMREAD_UNCHANGED)
    assert disp.dtype == np.uint8 and disp.shape[1] == 48 and disp.shape[2] == 3
    assert np.percentile(disp[:36], 99) > 200
    meta = json.loads((out / "meta.json").read_text())
    assert meta["shape"] == [36, 48, 3] and meta["image"]["mode"] == "linear"
    # the linear scaling recorded in meta.json maps radiance to the PNG (RGB order)
    scale = meta["image"]["dn_per_radiance"]
    rgb = rgb.astype(float)
    mid = parts["total"][18, 24]
    np.testing.assert_allclose(rgb[18, 24], np.clip(np.rint(mid * scale), 0, 65535), atol=1)
    assert "total" in meta["timing_s"]


def test_components_subset_and_no_overwrite(tmp_path):
    scene = _write(tmp_path)
    out = tmp_path / "out"
    assert (
        main(
            [
                "simulate",
                str(scene),
                "--out",
                str(out),
                "--components",
                "direct,backscatter",
                "--quiet",
            ]
        )
        == 0
    )
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["direct.npy", "backscatter.npy", "total.npy", "image.tif", "image.png", "meta.json"]
    )
    total = np.load(out / "total.npy")
    np.testing.assert_allclose(
        total, np.load(out / "direct.npy") + np.load(out / "backscatter.npy"), rtol=1e-6
    )
    assert (
        main(["simulate", str(scene), "--out", str(out), "--components", "direct", "--quiet"]) == 2
    )
    assert (
        main(
            [
                "simulate",
                str(scene),
                "--out",
                str(out),
                "--components",
                "direct",
                "--quiet",
                "--overwrite",
            ]
        )
        == 0
    )


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "uwlab", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )


@pytest.mark.parametrize(
    "edit,needle",
    [
        ({"scene": "missing"}, "not found"),
        ({"water": WATER.replace("phase =", "colour = 3\nphase =")}, "colour"),
        ({"water": WATER.replace("[0.25, 0.27, 0.30]", "[0.25, -0.27, 0.30]")}, "scattering"),
        ({"water": WATER.replace("g = 0.9", "g = 1.2")}, "g"),
        ({"scene": PLANE.replace("{z}", "0.0")}, "pinhole"),
        (
            {"rig": RIG.replace("position = [-0.25, 0.0, 0.0]", "position = [-0.25, 0.0, 3.0]")},
            "light",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, edit, needle):
    if edit.get("scene") == "missing":
        path = tmp_path / "nope.toml"
    else:
        path = _write(tmp_path, **edit)
    res = _cli("simulate", str(path), "--out", str(tmp_path / "o"))
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert needle in lines[0]
    assert not (tmp_path / "o").exists()


def test_example_scene_renders(tmp_path):
    """The README's first command, on the built-in example."""
    res = _cli("simulate", "calib/examples/tank/scene.toml", "--out", str(tmp_path / "out"))
    assert res.returncode == 0, res.stderr
    total = np.load(tmp_path / "out" / "total.npy")
    assert total.shape == (480, 640, 3) and np.all(np.isfinite(total))
    meta = json.loads((tmp_path / "out" / "meta.json").read_text())
    assert meta["image"]["mode"] == "sensor"
