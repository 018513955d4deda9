"""Texture and depth readers: scaling, channel order, broadcasting, millimetre PNG depth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import tifffile

from uwlab.errors import InputError
from uwlab.io import read_depth, read_texture


def test_8bit_rgb_png_is_linear_and_in_rgb_order(tmp_path):
    rgb = np.zeros((2, 3, 3), np.uint8)
    rgb[0, 0] = (255, 0, 0)  # red top-left texel
    rgb[1, 2] = (10, 128, 51)
    cv2.imwrite(str(tmp_path / "t.png"), rgb[..., ::-1])  # OpenCV writes B, G, R
    tex = read_texture(tmp_path / "t.png", channels=3)
    assert tex.shape == (2, 3, 3)
    np.testing.assert_array_equal(tex[0, 0], [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(tex[1, 2], [10 / 255, 128 / 255, 51 / 255])


def test_16bit_grey_png_scales_by_65535_and_broadcasts(tmp_path):
    grey = np.array([[0, 65535], [32768, 1]], np.uint16)
    cv2.imwrite(str(tmp_path / "g.png"), grey)
    tex = read_texture(tmp_path / "g.png", channels=4)
    assert tex.shape == (2, 2, 4)
    np.testing.assert_array_equal(tex[..., 2], grey / 65535.0)
    np.testing.assert_array_equal(tex[..., 0], tex[..., 3])


def test_npy_texture_as_stored_and_channel_mismatch(tmp_path):
    arr = np.random.default_rng(0).random((3, 4, 2))
    np.save(tmp_path / "a.npy", arr)
    np.testing.assert_array_equal(read_texture(tmp_path / "a.npy"), arr)
    with pytest.raises(InputError, match="2 channels, the scene has 3"):
        read_texture(tmp_path / "a.npy", channels=3)


@pytest.mark.parametrize(
    ("name", "arr", "match"),
    [
        ("rgba.png", np.zeros((2, 2, 4), np.uint8), "alpha"),
        ("int.npy", np.zeros((2, 2), np.int32), "dtype int32"),
        ("nan.npy", np.full((2, 2), np.nan), "non-finite"),
        ("t.jpg", None, "unsupported file type"),
        ("vec.npy", np.zeros(3), "shape"),
    ],
)
def test_bad_textures(tmp_path, name, arr, match):
    p = tmp_path / name
    if arr is None:
        p.write_bytes(b"x")
    elif name.endswith(".png"):
        cv2.imwrite(str(p), arr)
    else:
        np.save(p, arr)
    with pytest.raises(InputError, match=match):
        read_texture(p, channels=3)


def test_depth_png_millimetres_to_metres_zero_is_no_surface(tmp_path):
    mm = np.array([[1500, 0, 65535], [1, 2750, 1000]], np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), mm)
    z = read_depth(tmp_path / "d.png")
    assert z.dtype == np.float64
    assert np.isnan(z[0, 1])
    np.testing.assert_allclose(z[~np.isnan(z)], [1.5, 65.535, 0.001, 2.75, 1.0], rtol=1e-15, atol=0)


def test_depth_npy_and_float_tiff_in_metres(tmp_path):
    z = np.array([[1.25, 0.0], [np.nan, 2.0]], np.float32)
    np.save(tmp_path / "d.npy", z)
    tifffile.imwrite(tmp_path / "d.tif", z)
    for p in (tmp_path / "d.npy", tmp_path / "d.tif"):
        got = read_depth(p)
        assert got[0, 0] == 1.25 and got[1, 1] == 2.0
        assert np.isnan(got[0, 1]) and np.isnan(got[1, 0])


def test_bad_depth_maps(tmp_path):
    cv2.imwrite(str(tmp_path / "d8.png"), np.full((2, 2), 100, np.uint8))
    with pytest.raises(InputError, match="16-bit millimetres"):
        read_depth(tmp_path / "d8.png")
    np.save(tmp_path / "neg.npy", np.array([[1.0, -1.0]]))
    with pytest.raises(InputError, match=">= 0"):
        read_depth(tmp_path / "neg.npy")
    np.save(tmp_path / "rgb.npy", np.ones((2, 2, 3)))
    with pytest.raises(InputError, match=r"\(H, W\)"):
        read_depth(tmp_path / "rgb.npy")
    with pytest.raises(InputError, match="not found"):
        read_depth(tmp_path / "missing.npy")
