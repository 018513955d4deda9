"""The example inputs the how-tos run on are what their pages say they are."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
DIVE = ROOT / "calib" / "examples" / "dive"


def _nav_rows() -> list[dict[str, str]]:
    lines = (DIVE / "nav.csv").read_text().splitlines()
    head = lines[0].split(",")
    return [dict(zip(head, ln.split(","), strict=True)) for ln in lines[1:]]


@pytest.mark.parametrize("row", _nav_rows(), ids=lambda r: r["image"])
def test_dive_frame_is_a_16bit_rggb_dng_of_the_rig_size(row):
    from uwlab.scene import load_rig
    from uwlab.sensor import read_image

    cam = load_rig(DIVE / "rig.toml").camera
    mosaic, info = read_image(DIVE / row["image"])
    assert mosaic.shape == (cam.height, cam.width) and mosaic.dtype == np.uint16
    assert info.bayer == "RGGB" and info.black_level == 256 and info.white_level == 16383
    # lit seafloor, not clipped: the frames are usable as the how-to says
    assert mosaic.min() > 256 and (mosaic >= 16383).mean() < 0.01


@pytest.mark.parametrize("row", _nav_rows(), ids=lambda r: r["image"])
def test_dive_depth_map_is_the_nav_plane(row):
    """Z on the optical axis is altitude / (cos roll cos pitch) (formats.md attitude)."""
    from uwlab.scene import load_rig

    cam = load_rig(DIVE / "rig.toml").camera
    stem = row["image"].rsplit(".", 1)[0]
    z = np.load(DIVE / "depth" / f"{stem}.depth.npy")
    assert z.shape == (cam.height, cam.width) and np.isfinite(z).all()
    r, p = math.radians(float(row["roll_deg"])), math.radians(float(row["pitch_deg"]))
    # the principal point (79.5, 59.5) lies between four pixels: their mean is the axis
    i, j = int(cam.cy), int(cam.cx)
    z_axis = float(z[i : i + 2, j : j + 2].mean())
    assert z_axis == pytest.approx(float(row["altitude_m"]) / (math.cos(r) * math.cos(p)), rel=2e-3)


@pytest.mark.slow
def test_dive_restores_to_the_seafloor_texture(tmp_path):
    """The how-to's --depth-dir restore gives the texture's albedo (about a minute)."""
    import importlib.util
    import sys

    import cv2

    from uwlab.cli.main import main
    from uwlab.restore.geometry import read_nav
    from uwlab.scene import load_rig

    sys.path.insert(0, str(ROOT / "fixtures" / "raw"))
    spec = importlib.util.spec_from_file_location("make_dive", DIVE / "make_dive.py")
    assert spec is not None and spec.loader is not None
    make_dive = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_dive)
    images = [str(DIVE / r["image"]) for r in _nav_rows()]
    out = tmp_path / "restored"
    argv = ["restore", *images, "--rig", str(DIVE / "rig.toml"), "--out", str(out), "--quiet"]
    argv += ["--water", str(ROOT / "calib/examples/tank/water.toml")]
    assert main([*argv, "--depth-dir", str(DIVE / "depth")]) == 0
    cam = load_rig(DIVE / "rig.toml").camera
    bgr = cv2.imread(str(ROOT / "calib/examples/tank/target.png"), cv2.IMREAD_COLOR)
    tex = bgr[..., ::-1].astype(np.float64) / 255.0
    for nav in {n.image: n for n in read_nav(DIVE / "nav.csv").values()}.values():
        stem = nav.image.rsplit(".", 1)[0]
        plane = make_dive.seafloor(nav, tex)
        z = np.load(DIVE / "depth" / f"{stem}.depth.npy")
        d = cam.rays()
        p = d * (z / d[..., 2])[..., None] - np.asarray(plane.center)
        col = ((p @ np.asarray(plane.u_axis) + 1.5) / 3.0 * tex.shape[1]).astype(int)
        row = ((p @ np.asarray(plane.v_axis) + 1.0) / 2.0 * tex.shape[0]).astype(int)
        truth = tex[np.clip(row, 0, tex.shape[0] - 1), np.clip(col, 0, tex.shape[1] - 1)]
        alb = np.load(out / f"{stem}.albedo.npy")
        ok = np.isfinite(alb)
        assert ok.mean() > 0.95
        # measured: ratio 0.986-0.988, RMSE 0.070-0.088 (texel detail finer than a pixel)
        assert np.median(alb[ok]) / np.median(truth[ok]) == pytest.approx(1.0, abs=0.03)
        assert np.sqrt(np.mean((alb[ok] - truth[ok]) ** 2)) < 0.12
