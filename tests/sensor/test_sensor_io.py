"""Pixel I/O: DNG fixtures through rawpy, PNG/TIFF decoding, atomic writers, bad files.

The fixtures are made by fixtures/raw/make_fixtures.py from closed formulas that are
recomputed here independently (see that file's docstring).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

from uwlab.errors import InputError
from uwlab.sensor import SensorParams, load_radiance, read_image, write_float_tiff, write_png16

FIX = Path(__file__).resolve().parents[2] / "fixtures"
RAW = FIX / "raw"
IMG = FIX / "images"
H, W = 48, 64
K = np.array([1.0e4, 1.2e4, 0.9e4])
#: the rig used to interpret the fixtures; levels come from the DNG metadata
RIG = SensorParams(
    black_level=0, white_level=65535, gain_e=0.5, read_noise_dn=2.0, k=K, exposure_s=0.01
)


def _cfa(pattern: str, h: int = H, w: int = W) -> np.ndarray:
    tile = np.array(["RGB".index(ch) for ch in pattern]).reshape(2, 2)
    return np.tile(tile, (h // 2, w // 2))


def _gradient_signal() -> np.ndarray:
    """Per-channel DN above black of rggb16_gradient.dng, unrounded, (H, W, 3)."""
    i, j = np.mgrid[0:H, 0:W]
    a = np.array([260.0, 130.0, 90.0])
    b = np.array([40.0, 25.0, 10.0])
    return a * (j[..., None] + 0.5) + b * (i[..., None] + 0.5) - 200


def test_dng_mosaic_decodes_exactly_with_metadata_levels():
    raw, info = read_image(RAW / "rggb16_gradient.dng")
    sig = _gradient_signal()
    site = np.take_along_axis(sig, _cfa("RGGB")[..., None], 2)[..., 0]
    want = np.clip(512 + np.rint(site), 0, 16383)
    assert raw.dtype == np.uint16 and raw.shape == (H, W)
    np.testing.assert_array_equal(raw, want)
    assert info.format == "raw" and info.raw_mode == "mosaic" and info.bayer == "RGGB"
    assert info.black_level == 512 and info.white_level == 16383
    assert info.black_level_per_channel == (512.0,) * 4 and info.black_map is None
    # values below the black level are kept (no clipping of read noise at black)
    assert raw[0, 0] < 512


def test_dng_12bit_packed_and_bggr():
    raw, info = read_image(RAW / "bggr12_packed.dng")
    i, j = np.mgrid[0:H, 0:W]
    np.testing.assert_array_equal(raw, 200 + (64 * i + j) % 3840)
    assert info.bayer == "BGGR" and info.black_level == 256 and info.white_level == 4095


def test_dng_per_channel_black_levels():
    raw, info = read_image(RAW / "grbg16_black4.dng")
    blacks = np.array([256.0, 260.0, 258.0, 262.0])  # per 2x2 position, row-major
    i, j = np.mgrid[0:H, 0:W]
    bmap = blacks[(i % 2) * 2 + (j % 2)]
    np.testing.assert_array_equal(raw, bmap + np.array([1000, 2000, 3000])[_cfa("GRBG")])
    assert info.bayer == "GRBG"
    # LibRaw order R, G, B, G2: GRBG has G at (0,0), R at (0,1), B at (1,0), G2 at (1,1)
    assert info.black_level_per_channel == (260.0, 256.0, 258.0, 262.0)
    assert info.black_map is not None
    np.testing.assert_array_equal(info.black_map, bmap)
    # inversion with the per-photosite black: uniform radiance S_c / (gain k t), everywhere
    rad, sat, _ = load_radiance(RAW / "grbg16_black4.dng", RIG)
    want = np.array([1000.0, 2000.0, 3000.0]) / (0.5 * K * 0.01)
    np.testing.assert_allclose(rad, np.broadcast_to(want, (H, W, 3)), rtol=1e-6)
    assert not sat.any()


def test_dng_radiance_is_linear_and_saturation_masked():
    rad, sat, info = load_radiance(RAW / "rggb16_gradient.dng", RIG)
    assert rad.shape == (H, W, 3) and info.white_level == 16383
    sig = _gradient_signal()
    want = sig / (0.5 * K * 0.01)
    step = 1.0 / (0.5 * K * 0.01)  # radiance of one DN
    inner = (slice(1, -1), slice(1, -1))
    ok = ~sat[inner]
    # the fixture's rounding to integer DN (0.5 DN) is the only error (+ float32 slack)
    assert np.all((np.abs(rad - want)[inner] <= 0.501 * step)[ok])
    # red photosites reach 16383 where 512 + round(signal) >= 16383
    red_sat = np.zeros((H, W), bool)
    red_sat[0::2, 0::2] = (512 + np.rint(sig[0::2, 0::2, 0])) >= 16383
    assert red_sat.any()
    np.testing.assert_array_equal(sat[:, :, 0][red_sat], True)
    assert not sat[:, : W // 2].any()  # the left half is far from white
    assert not sat[:, :, 1:].any()  # G and B stay below white
    # the darkest corner keeps its negative excursion below black
    assert rad[0, 0, 0] < 0


def test_dng_postprocess_route_is_linear_dn_above_black():
    rgb, info = read_image(RAW / "rggb16_gradient.dng", raw_mode="postprocess")
    assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint16
    assert info.black_level == 0 and info.white_level == 16383 - 512
    raw, _ = read_image(RAW / "rggb16_gradient.dng")
    sig = raw.astype(np.int64) - 512
    # at each photosite its own colour is the native sample minus black, clipped at 0
    np.testing.assert_array_equal(rgb[0::2, 0::2, 0], np.clip(sig[0::2, 0::2], 0, None))
    np.testing.assert_array_equal(rgb[0::2, 1::2, 1], np.clip(sig[0::2, 1::2], 0, None))
    np.testing.assert_array_equal(rgb[1::2, 1::2, 2], np.clip(sig[1::2, 1::2], 0, None))
    # linear: agrees with the mosaic route where no photosite is saturated or below black
    a, sat_a, _ = load_radiance(RAW / "rggb16_gradient.dng", RIG)
    b, _, _ = load_radiance(RAW / "rggb16_gradient.dng", RIG, raw_mode="postprocess")
    step = 1.0 / (0.5 * K * 0.01)
    inner = (slice(2, -2), slice(4, W // 2))
    assert not sat_a[inner].any() and np.all(sig[2:-2, 3 : W // 2 + 1] > 0)
    # LibRaw rounds its interpolated samples to integers (0.5 DN); float32 slack
    assert np.all(np.abs(a - b)[inner] <= 0.5 * step * (1 + 1e-3))
    # below black, LibRaw clips at 0 while the mosaic route keeps the negative signal
    assert a[0, 0, 0] < 0 and b[0, 0, 0] == 0


def test_png_and_tiff_fixtures_decode_exactly():
    i, j = np.mgrid[0:24, 0:32]
    img, info = read_image(IMG / "rgb16.png")
    want = np.stack([1000 * i + j, 30000 + 7 * i + 11 * j, 65535 - 2000 * i - 3 * j], -1)
    assert img.dtype == np.uint16 and info.bits == 16 and info.format == "png"
    np.testing.assert_array_equal(img, want)  # RGB order, not OpenCV's BGR
    img, info = read_image(IMG / "rgb8.png")
    want8 = np.stack([(7 * i + 3 * j) % 256, (5 * i + j) % 256, (i * j) % 256], -1)
    assert img.dtype == np.uint8 and info.bits == 8
    np.testing.assert_array_equal(img, want8)
    img, _ = read_image(IMG / "gray16.png")
    np.testing.assert_array_equal(img, 2000 * i + 9 * j)
    img, info = read_image(IMG / "float.tif")
    c = np.arange(3)
    assert img.dtype == np.float32 and info.format == "tiff"
    np.testing.assert_array_equal(img, (0.5 * i[..., None] - 0.25 * j[..., None] + 0.125 * c))
    img, _ = read_image(IMG / "rgb16.tif")
    np.testing.assert_array_equal(img, 100 * i[..., None] + j[..., None] + 7 * c)
    assert info.black_level is None  # PNG/TIFF levels come from the rig


def test_png_radiance_uses_rig_levels():
    p = dataclasses.replace(RIG, black_level=1000, white_level=65535)
    rad, sat, _ = load_radiance(IMG / "rgb16.png", p)
    img, _ = read_image(IMG / "rgb16.png")
    np.testing.assert_allclose(rad, (img - 1000.0) / (0.5 * K * 0.01), rtol=1e-6)
    np.testing.assert_array_equal(sat, img >= 65535)
    assert sat[0, 0, 2]
    # an 8-bit PNG saturates at 255 even if the rig's white level is higher
    p8 = dataclasses.replace(RIG, black_level=0, white_level=16383)
    _, sat8, _ = load_radiance(IMG / "rgb8.png", p8)
    img8, _ = read_image(IMG / "rgb8.png")
    assert (img8 == 255).any()
    np.testing.assert_array_equal(sat8, img8 == 255)


@pytest.mark.parametrize("name", ["raw/corrupt.dng", "images/corrupt.png", "images/corrupt.tif"])
def test_corrupt_files_raise_input_error_naming_the_file(name):
    with pytest.raises(InputError, match=name.split("/")[1].replace(".", r"\.")) as err:
        read_image(FIX / name)
    assert err.value.exit_code == 2


def test_missing_and_unsupported_files(tmp_path):
    with pytest.raises(InputError, match="nope.png"):
        read_image(tmp_path / "nope.png")
    jpg = tmp_path / "photo.jpg"
    jpg.write_bytes(b"\xff\xd8\xff")
    with pytest.raises(InputError, match=r"photo\.jpg.*unsupported"):
        read_image(jpg)
    bogus = tmp_path / "bogus.nef"
    bogus.write_bytes(b"not a raw file" * 10)
    with pytest.raises(InputError, match=r"bogus\.nef"):
        read_image(bogus)
    with pytest.raises(InputError, match="raw_mode"):
        read_image(RAW / "bggr12_packed.dng", raw_mode="half")  # type: ignore[arg-type]


def test_write_png16_round_trip_and_atomic(tmp_path):
    rng = np.random.default_rng(0)
    arr = rng.integers(0, 65536, (5, 7, 3)).astype(np.uint16)
    out = tmp_path / "a.png"
    write_png16(out, arr)
    back, info = read_image(out)
    np.testing.assert_array_equal(back, arr)
    assert info.bits == 16
    gray = rng.integers(0, 65536, (4, 3))
    write_png16(out, gray)  # overwrite allowed by default; int64 in range accepted
    np.testing.assert_array_equal(read_image(out)[0], gray)
    with pytest.raises(InputError, match="exists"):
        write_png16(out, gray, overwrite=False)
    with pytest.raises(InputError, match=r"\[0, 65535\]"):
        write_png16(tmp_path / "b.png", np.full((2, 2), 70000))
    with pytest.raises(InputError, match="uint16"):
        write_png16(tmp_path / "b.png", np.zeros((2, 2)))
    assert sorted(os.listdir(tmp_path)) == ["a.png"]  # no temporary files left


def test_write_float_tiff_round_trip_and_failure_leaves_target(tmp_path, monkeypatch):
    arr = np.arange(24, dtype=np.float64).reshape(2, 4, 3) / 7.0
    arr[0, 0, 0] = np.nan
    out = tmp_path / "albedo.tif"
    write_float_tiff(out, arr)
    back, info = read_image(out)
    assert back.dtype == np.float32 and info.format == "tiff"
    np.testing.assert_array_equal(back, arr.astype(np.float32))
    write_float_tiff(tmp_path / "g.tif", arr[:, :, 0])
    np.testing.assert_array_equal(read_image(tmp_path / "g.tif")[0], arr[:, :, 0].astype("f4"))

    import tifffile

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(tifffile, "imwrite", boom)
    with pytest.raises(OSError, match="disk full"):
        write_float_tiff(out, np.zeros((2, 2)))
    monkeypatch.undo()
    np.testing.assert_array_equal(read_image(out)[0], arr.astype(np.float32))  # intact
    assert sorted(os.listdir(tmp_path)) == ["albedo.tif", "g.tif"]
