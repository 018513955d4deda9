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
