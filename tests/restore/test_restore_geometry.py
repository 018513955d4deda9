"""Per-image geometry: nav CSV seafloor plane (formats.md) and depth maps beside images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import tifffile

from uwlab.errors import InputError
from uwlab.io import read_depth as read_depth_io
from uwlab.restore.geometry import (
    find_depth_file,
    plane_depth,
    read_depth,
    read_nav,
    seafloor_normal,
)
from uwlab.scene.camera import Camera

CAM = Camera(width=40, height=30, fx=35.0, fy=35.0, cx=19.5, cy=14.5)
ATOL = 1e-9


def _world_z(nav_alt, roll, pitch):
    """Independent route: rays to the world (NED, z down), floor at z = altitude."""
    r, p = np.radians(roll), np.radians(pitch)
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    C = np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    d = CAM.rays()
    world = d @ (Ry @ Rx @ C.T).T  # camera -> body (C^T) -> world (R)
    t = nav_alt / world[..., 2]
    return t * d[..., 2]


def test_level_vehicle_sees_floor_at_altitude():
    from uwlab.restore.geometry import NavRecord

    z = plane_depth(CAM, NavRecord("a.png", 2.5, 0.0, 0.0))
    np.testing.assert_allclose(z, 2.5, atol=ATOL)
    np.testing.assert_allclose(seafloor_normal(0, 0), [0, 0, -1], atol=ATOL)


@pytest.mark.parametrize(("roll", "pitch"), [(10.0, 0.0), (0.0, 12.0), (-7.0, 5.0)])
def test_attitude_matches_world_construction(roll, pitch):
    from uwlab.restore.geometry import NavRecord

    z = plane_depth(CAM, NavRecord("a.png", 3.0, roll, pitch))
    np.testing.assert_allclose(z, _world_z(3.0, roll, pitch), rtol=1e-9)


def test_attitude_signs():
    from uwlab.restore.geometry import NavRecord

    # bow up: the camera looks forward = image up (y = aft), so the top rows are farther
    z = plane_depth(CAM, NavRecord("a", 2.0, 0.0, 10.0))
    assert z[0].mean() > z[-1].mean()
    # starboard down: image x = starboard comes closer
    z = plane_depth(CAM, NavRecord("a", 2.0, 10.0, 0.0))
    assert z[:, -1].mean() < z[:, 0].mean()


def test_read_nav(tmp_path):
    p = tmp_path / "nav.csv"
    p.write_text(
        "image,altitude_m,roll_deg,pitch_deg\ndive/IMG_1.png,2.0,1.5,-2\nIMG_2.dng,3,0,0\n"
    )
    nav = read_nav(p)
    assert nav["IMG_1.png"].altitude_m == 2.0 and nav["IMG_1"].roll_deg == 1.5
    assert nav["IMG_2"].pitch_deg == 0.0
    bad = tmp_path / "bad.csv"
    bad.write_text("image,altitude_m,roll_deg\nx,1,2\n")
    with pytest.raises(InputError, match="pitch_deg"):
        read_nav(bad)
    neg = tmp_path / "neg.csv"
    neg.write_text("image,altitude_m,roll_deg,pitch_deg\nx,-1,0,0\n")
    with pytest.raises(InputError, match="altitude"):
        read_nav(neg)


def test_depth_files_and_units(tmp_path):
    z = np.full((30, 40), 1.5)
    z[0, 0] = 0.0
    np.save(tmp_path / "a.depth.npy", z)
    got = read_depth(find_depth_file(tmp_path / "a.png", tmp_path), (30, 40))
    assert np.isnan(got[0, 0]) and got[1, 1] == 1.5
    cv2.imwrite(str(tmp_path / "b.depth.png"), (z * 1000).astype(np.uint16))
    got = read_depth(find_depth_file("b.dng", tmp_path), (30, 40))
    assert got[1, 1] == pytest.approx(1.5) and np.isnan(got[0, 0])
    tifffile.imwrite(tmp_path / "c.depth.tif", z.astype(np.float32))
    assert read_depth(tmp_path / "c.depth.tif", (30, 40))[2, 2] == pytest.approx(1.5)


def test_depth_reader_is_the_scene_one(tmp_path):
    """Batch restoration reads depth like a depth_map surface (uwlab.io.read_depth):
    uint16 TIFF in millimetres is accepted, negative depth is an error, not a hole."""
    z_mm = np.full((30, 40), 1500, np.uint16)
    z_mm[3, 4] = 0
    tifffile.imwrite(tmp_path / "d.depth.tif", z_mm)
    got = read_depth(tmp_path / "d.depth.tif", (30, 40))
    np.testing.assert_array_equal(got, read_depth_io(tmp_path / "d.depth.tif"))
    assert got[0, 0] == pytest.approx(1.5) and np.isnan(got[3, 4])
    neg = np.full((30, 40), 1.5)
    neg[1, 1] = -0.2
    np.save(tmp_path / "neg.depth.npy", neg)
    with pytest.raises(InputError, match=">= 0"):
        read_depth(tmp_path / "neg.depth.npy", (30, 40))


def test_depth_errors(tmp_path):
    np.save(tmp_path / "mm.depth.npy", np.full((30, 40), 1500.0))
    with pytest.raises(InputError, match="millimetres"):
        read_depth(tmp_path / "mm.depth.npy", (30, 40))
    np.save(tmp_path / "size.depth.npy", np.ones((30, 41)))
    with pytest.raises(InputError, match=r"\(30, 40\)"):
        read_depth(tmp_path / "size.depth.npy", (30, 40))
    cv2.imwrite(str(tmp_path / "u8.depth.png"), np.ones((30, 40), np.uint8))
    with pytest.raises(InputError, match="16-bit"):
        read_depth(tmp_path / "u8.depth.png", (30, 40))
    (tmp_path / "bad.depth.npy").write_bytes(b"not numpy")
    with pytest.raises(InputError, match="cannot read"):
        read_depth(tmp_path / "bad.depth.npy", (30, 40))
    with pytest.raises(InputError, match="no depth map"):
        find_depth_file("missing.png", tmp_path)
