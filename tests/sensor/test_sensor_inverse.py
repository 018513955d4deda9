"""Inverse sensor model: DN -> radiance, saturation mask, Bayer demosaicing."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uwlab.errors import InputError
from uwlab.sensor import (
    SensorParams,
    cv2_bayer_code,
    demosaic,
    dn_to_radiance,
    expected_dn,
    mosaic,
    radiance_to_dn,
)

PATTERNS = ["RGGB", "BGGR", "GRBG", "GBRG"]
K = np.array([1.0e4, 1.2e4, 0.9e4])
RIG = SensorParams(
    black_level=256, white_level=16383, gain_e=0.5, read_noise_dn=2.0, k=K, exposure_s=0.01
)
#: float32 round-off of the chain (relative)
RTOL32 = 2e-6


def test_round_trip_through_expected_dn_is_exact():
    rng = np.random.default_rng(1)
    rad = rng.uniform(0.0, 5.0, (9, 7, 3))
    flat = rng.uniform(0.6, 1.0, (9, 7, 3))
    p = dataclasses.replace(RIG, flat=flat)
    back, sat = dn_to_radiance(expected_dn(rad, p), p)
    assert back.dtype == np.float32 and back.shape == rad.shape
    np.testing.assert_allclose(back, rad, rtol=RTOL32, atol=1e-6)
    assert sat.shape == rad.shape and not sat.any()
    # exposure override: twice the exposure -> half the radiance
    half, _ = dn_to_radiance(expected_dn(rad, p), p, exposure_s=0.02)
    np.testing.assert_allclose(half, rad / 2, rtol=RTOL32, atol=1e-6)
    # flat override replaces the rig's map
    other, _ = dn_to_radiance(expected_dn(rad, p), p, flat=np.ones((9, 7)))
    np.testing.assert_allclose(other, rad * flat, rtol=RTOL32, atol=1e-6)


def test_round_trip_through_integer_dn_within_half_a_dn():
    rng = np.random.default_rng(2)
    rad = rng.uniform(0.0, 5.0, (9, 7, 3))
    dn = radiance_to_dn(rad, RIG, noise=False)
    back, _ = dn_to_radiance(dn, RIG)
    step = 1.0 / (RIG.gain_e * K * RIG.exposure_s)  # radiance of one DN
    assert np.all(np.abs(back - rad) <= 0.5 * step + 1e-6)


def test_noisy_round_trip_is_unbiased():
    rad = np.full((128, 128, 3), 1.5)
    back, _ = dn_to_radiance(radiance_to_dn(rad, RIG, rng=11), RIG)
    lam = K * 1.5 * 0.01
    se = np.sqrt((0.25 * lam + 4 + 1 / 12) / back[:, :, 0].size) / (0.5 * K * 0.01)
    assert np.all(np.abs(back.reshape(-1, 3).mean(0) - 1.5) < 5 * se)


def test_saturation_mask_and_margin():
    dn = np.full((4, 4, 3), 1000, dtype=np.uint16)
    dn[1, 2, 0] = 16383
    dn[3, 3, 2] = 16380
    _, sat = dn_to_radiance(dn, RIG)
    assert sat.sum() == 1 and sat[1, 2, 0]
    _, sat = dn_to_radiance(dn, RIG, saturation_margin=5)
    assert sat.sum() == 2 and sat[3, 3, 2]
    # a clipped pixel of the simulator is flagged
    rad = np.full((4, 4, 3), 1.0)
    rad[0, 0] = 1e4
    _, sat = dn_to_radiance(radiance_to_dn(rad, RIG, rng=0), RIG)
    np.testing.assert_array_equal(sat.any(-1), rad[:, :, 0] > 100)


def test_single_channel_2d_input():
    p = SensorParams(black_level=10, gain_e=2.0, exposure_s=0.5)
    rad, sat = dn_to_radiance(np.array([[10, 20], [30, 65535]], dtype=np.uint16), p)
    np.testing.assert_allclose(rad[:, :, 0], [[0, 10], [20, 65525]])
    assert rad.shape == (2, 2, 1) and sat[1, 1, 0] and sat.sum() == 1


def test_opencv_bayer_naming_is_shifted():
    # Independent of uwlab: an RGGB sensor (red at (0, 0)) is "BayerBG" in OpenCV's
    # legacy naming; OpenCV 5's four-letter names use the top-left convention.
    raw = np.zeros((6, 8), np.uint16)
    raw[0::2, 0::2] = 1000  # red photosites of an RGGB sensor
    out = cv2.cvtColor(raw, cv2.COLOR_BayerBG2RGB)
    assert out[2, 2, 0] == 1000 and out[2, 2, 2] == 0
    out = cv2.cvtColor(raw, cv2.COLOR_BayerRG2RGB)
    assert out[2, 2, 0] == 0 and out[2, 2, 2] == 1000
    legacy = {"RGGB": "BG", "BGGR": "RG", "GRBG": "GB", "GBRG": "GR"}
    for pat in PATTERNS:
        assert cv2_bayer_code(pat) == getattr(cv2, f"COLOR_Bayer{legacy[pat]}2RGB")
        if hasattr(cv2, f"COLOR_Bayer{pat}2RGB"):
            assert getattr(cv2, f"COLOR_Bayer{pat}2RGB") == cv2_bayer_code(pat)


@pytest.mark.parametrize("pattern", PATTERNS)
@pytest.mark.parametrize("method", ["bilinear", "opencv", "ea", "half"])
def test_demosaic_flat_image_exact(pattern, method):
    rgb = np.broadcast_to(np.array([1000.0, 2000.0, 3000.0]), (8, 10, 3))
    raw = mosaic(rgb, pattern).astype(np.uint16)
    out = demosaic(raw, pattern, method=method)
    shape = (4, 5, 3) if method == "half" else (8, 10, 3)
    assert out.shape == shape
    np.testing.assert_array_equal(out, np.broadcast_to([1000.0, 2000.0, 3000.0], shape))
    if method in ("bilinear", "half"):  # any real dtype, same result
        np.testing.assert_array_equal(demosaic(raw.astype(np.float32), pattern, method=method), out)


@pytest.mark.parametrize("pattern", PATTERNS)
def test_demosaic_linear_gradient_exact_in_interior(pattern):
    i, j = np.mgrid[0:12, 0:16]
    rgb = np.stack([100 + 7 * i + 13 * j, 2000 + 11 * i - 5 * j, 5000 - 3 * i + 17 * j], -1)
    raw = mosaic(rgb, pattern).astype(np.uint16)
    # bilinear interpolation of a linear function reproduces it (all values integers here)
    for method in ("bilinear", "opencv"):
        out = demosaic(raw, pattern, method=method)
        np.testing.assert_array_equal(out[1:-1, 1:-1], rgb[1:-1, 1:-1])
    # "bilinear" keeps every photosite's own value, also on the border (OpenCV does not)
    own = mosaic(demosaic(raw, pattern), pattern)
    np.testing.assert_array_equal(own, raw)
    half = demosaic(raw, pattern, method="half")
    # half resolution: each channel sampled at its own photosite(s) of the 2x2 block
    idx = {ch: [(a, b) for a in (0, 1) for b in (0, 1) if pattern[2 * a + b] == ch] for ch in "RGB"}
    for c, ch in enumerate("RGB"):
        want = np.mean([rgb[a::2, b::2, c] for a, b in idx[ch]], axis=0)
        np.testing.assert_allclose(half[:, :, c], want)


def test_float_and_opencv_bilinear_agree():
    rng = np.random.default_rng(3)
    raw = rng.integers(0, 4096, (20, 24)).astype(np.uint16)
    a = demosaic(raw, "GRBG", method="opencv")
    b = demosaic(raw, "GRBG", method="bilinear")
    # the same rule in the interior; OpenCV rounds interpolated samples to integers
    assert np.max(np.abs(a[1:-1, 1:-1] - b[1:-1, 1:-1])) <= 0.5
    assert np.max(np.abs(a[1:-1, 1:-1] - b[1:-1, 1:-1])) > 0


def test_mosaic_dn_to_radiance_flat_gradient_and_mask():
    p = dataclasses.replace(RIG, read_noise_dn=0.0, bayer="GBRG")
    i, j = np.mgrid[0:16, 0:20]
    rad = np.stack([0.5 + 0.01 * j, 1.0 + 0.02 * i, 2.0 - 0.03 * j], -1).astype(np.float64)
    dn = radiance_to_dn(rad, p, noise=False)
    assert dn.shape == (16, 20)
    back, sat = dn_to_radiance(dn, p)
    step = 1.0 / (p.gain_e * K * p.exposure_s)
    err = np.abs(back - rad)[1:-1, 1:-1]
    assert np.all(err <= 0.5 * step + 1e-6)  # rounding of the DN only
    assert not sat.any()
    back_cv, sat_cv = dn_to_radiance(dn, p, demosaic_method="opencv")
    assert np.all(np.abs(back_cv - rad)[1:-1, 1:-1] <= step + 1e-6)  # + OpenCV's rounding
    assert not sat_cv.any()
    # float mosaic (expected DN) goes through the float kernel: exact in the interior
    back_f, _ = dn_to_radiance(expected_dn(rad, p), p)
    np.testing.assert_allclose(back_f[1:-1, 1:-1], rad[1:-1, 1:-1], rtol=1e-5)
    # one saturated red photosite marks only red samples of its 3x3 neighbourhood
    r0, c0 = 9, 10  # a red photosite of GBRG (odd row, even column)
    dn2 = dn.copy()
    dn2[r0, c0] = p.white_level
    want = np.zeros((16, 20), bool)
    want[r0 - 1 : r0 + 2, c0 - 1 : c0 + 2] = True
    for method in ("bilinear", "opencv"):
        _, sat = dn_to_radiance(dn2, p, demosaic_method=method)
        assert sat[:, :, 1:].sum() == 0
        np.testing.assert_array_equal(sat[:, :, 0], want)
    _, sat = dn_to_radiance(dn2, p, demosaic_method="ea")  # wider, conservative footprint
    assert sat[:, :, 0].sum() == 25 and sat[:, :, 1:].sum() == 0
    # a saturated green photosite: green samples of its cross (bilinear uses no diagonal G)
    dn3 = dn.copy()
    dn3[8, 10] = p.white_level  # GBRG: green at (even, even)
    _, sat3 = dn_to_radiance(dn3, p)
    assert sat3[:, :, [0, 2]].sum() == 0
    cross = np.zeros((16, 20), bool)
    cross[7:10, 10] = cross[8, 9:12] = True
    np.testing.assert_array_equal(sat3[:, :, 1], cross)
    # half resolution: the block with the saturated site
    _, sat_h = dn_to_radiance(dn2, p, demosaic_method="half")
    assert sat_h.shape == (8, 10, 3) and sat_h[:, :, 0].sum() == 1
    assert sat_h[r0 // 2, c0 // 2, 0]


def test_half_resolution_applies_flat_per_photosite():
    rng = np.random.default_rng(4)
    flat = rng.uniform(0.5, 1.0, (8, 10))
    p = dataclasses.replace(RIG, bayer="RGGB", flat=flat)
    rad = np.broadcast_to([1.0, 2.0, 3.0], (8, 10, 3))
    back, _ = dn_to_radiance(expected_dn(rad, p), p, demosaic_method="half")
    np.testing.assert_allclose(back, np.broadcast_to([1.0, 2.0, 3.0], (4, 5, 3)), rtol=1e-5)


@pytest.mark.parametrize("method", ["bilinear", "opencv", "half"])
def test_per_photosite_black_map(method):
    p = SensorParams(white_level=4095, gain_e=1.0, k=np.ones(3), bayer="RGGB")
    black = np.tile([[256.0, 260.0], [258.0, 262.0]], (4, 4))
    dn = black + mosaic(np.broadcast_to([100.0, 200.0, 300.0], (8, 8, 3)), "RGGB")
    dn[0, 0] = 200  # below its black level: a negative signal survives the OpenCV route
    rad, _ = dn_to_radiance(dn.astype(np.uint16), p, black=black, demosaic_method=method)
    const = np.broadcast_to([100.0, 200.0, 300.0], rad[2:, 2:].shape)
    np.testing.assert_allclose(rad[2:, 2:], const)  # away from the perturbed photosite
    if method == "opencv":  # B site (1, 1): mean of the four diagonal R
        assert rad[1, 1, 0] == pytest.approx((-56 + 3 * 100) / 4)
    else:
        assert rad[0, 0, 0] == pytest.approx(-56)  # own photosite kept


def test_inverse_bad_inputs_name_the_parameter():
    with pytest.raises(InputError, match="`dn`"):
        dn_to_radiance(np.zeros((2, 2, 2, 2)), RIG)
    with pytest.raises(InputError, match="`dn`"):
        dn_to_radiance(np.array([[np.nan]]), RIG)
    with pytest.raises(InputError, match=r"`flat`.*\(3, 3, 3\).*\(2, 3\)"):
        dn_to_radiance(np.zeros((3, 3, 3)), RIG, flat=np.ones((2, 3)))
    with pytest.raises(InputError, match="`black`"):
        dn_to_radiance(np.zeros((3, 3, 3)), RIG, black=np.ones((2, 2)))
    with pytest.raises(InputError, match="`exposure_s`"):
        dn_to_radiance(np.zeros((3, 3, 3)), RIG, exposure_s=0)
    p = dataclasses.replace(RIG, bayer="RGGB")
    with pytest.raises(InputError, match="even"):
        dn_to_radiance(np.zeros((3, 4), np.uint16), p, demosaic_method="half")
    with pytest.raises(InputError, match="demosaic_method"):
        dn_to_radiance(np.zeros((4, 4), np.uint16), p, demosaic_method="vng")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="uint8 or uint16"):
        demosaic(np.zeros((4, 4)), "RGGB", method="ea")
    with pytest.raises(InputError, match="uint8 or uint16"):
        dn_to_radiance(np.zeros((4, 4)), p, demosaic_method="opencv")


@settings(max_examples=40, deadline=None)
@given(
    black=st.floats(0, 1000),
    gain=st.floats(0.05, 20),
    k=st.lists(st.floats(1.0, 1e6), min_size=3, max_size=3),
    t=st.floats(1e-4, 10),
    level=st.floats(0, 100),
    pattern=st.sampled_from([None, *PATTERNS]),
)
def test_inverse_of_expected_dn_is_identity(black, gain, k, t, level, pattern):
    p = SensorParams(
        black_level=black, white_level=1e12, gain_e=gain, k=np.array(k), exposure_s=t,
        bayer=pattern,
    )  # fmt: skip
    rad = np.broadcast_to(np.array([level, 0.5 * level, 2 * level]), (4, 6, 3))
    back, sat = dn_to_radiance(expected_dn(rad, p).astype(np.float64), p)
    scale = 1.0 + black / (gain * min(k) * t)  # float32 round-off of DN is relative to DN
    np.testing.assert_allclose(back, rad, rtol=1e-5, atol=1e-6 * scale)
    assert not sat.any()
