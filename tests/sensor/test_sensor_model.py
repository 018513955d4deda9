"""Forward sensor model: DN statistics against the Poisson + Gaussian closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from uwlab.errors import InputError
from uwlab.sensor import (
    SensorParams,
    bayer_channel_index,
    dn_variance,
    expected_dn,
    radiance_to_dn,
)

#: z-score bound for statistical checks (false alarm ~ 6e-7 per check with fixed seeds)
Z = 5.0

K = np.array([1.0e4, 1.2e4, 0.9e4])
RIG = SensorParams(
    black_level=256, white_level=16383, gain_e=0.5, read_noise_dn=2.0, k=K, exposure_s=0.01
)


def _uniform(level, h=128, w=128):
    return np.broadcast_to(np.asarray(level, dtype=np.float64), (h, w, len(level))).copy()


def test_mean_and_variance_match_poisson_plus_gaussian():
    L = np.array([1.0, 0.5, 2.0])
    dn = radiance_to_dn(_uniform(L), RIG, rng=1234).astype(np.float64)
    lam = K * L * 0.01  # electrons: (100, 60, 180)
    mean = 256 + 0.5 * lam
    var = 0.25 * lam + 2.0**2 + 1.0 / 12.0
    n = dn.shape[0] * dn.shape[1]
    for c in range(3):
        x = dn[:, :, c].ravel()
        assert abs(x.mean() - mean[c]) < Z * np.sqrt(var[c] / n)
        assert abs(x.var(ddof=1) - var[c]) < Z * var[c] * np.sqrt(2.0 / (n - 1))
    # closed forms exposed for likelihoods agree with the hand computation
    np.testing.assert_allclose(expected_dn(_uniform(L, 2, 2), RIG)[0, 0], mean, rtol=1e-6)
    np.testing.assert_allclose(dn_variance(_uniform(L, 2, 2), RIG)[0, 0], var, rtol=1e-6)


def test_shot_noise_is_drawn_on_electrons_not_dn():
    # gain 4 DN/e-: Var DN = 16 * lambda, far from the 4 * lambda of Poisson-on-DN
    p = SensorParams(black_level=0, white_level=65535, gain_e=4.0, k=np.ones(1), exposure_s=1.0)
    lam = 50.0
    dn = radiance_to_dn(np.full((200, 200, 1), lam), p, rng=7).astype(np.float64).ravel()
    n = dn.size
    assert abs(dn.var(ddof=1) - 16 * lam) < Z * 16 * lam * np.sqrt(2.0 / (n - 1))
    # every DN is a multiple of the gain (integer electrons, no read noise)
    assert np.all(dn % 4 == 0)


def test_pure_poisson_counts_without_quantisation_term():
    p = SensorParams(black_level=10, white_level=4095, gain_e=1.0, k=np.ones(1), exposure_s=1.0)
    lam = 3.7
    rad = np.full((256, 256, 1), lam)
    dn = radiance_to_dn(rad, p, rng=99).astype(np.float64).ravel()
    n = dn.size
    assert abs(dn.mean() - (10 + lam)) < Z * np.sqrt(lam / n)
    v = float(dn_variance(rad[:1, :1], p, quantisation=False)[0, 0, 0])
    assert v == pytest.approx(lam, rel=1e-6)
    assert abs(dn.var(ddof=1) - lam) < Z * lam * np.sqrt(2.0 / (n - 1) + 1.0 / (lam * n))
    p0 = np.exp(-lam)  # P(no electron) -> DN == black
    frac = np.mean(dn == 10)
    assert abs(frac - p0) < Z * np.sqrt(p0 * (1 - p0) / n)


def test_clipping_at_zero_matches_rounded_clipped_gaussian():
    sigma = 3.0
    p = SensorParams(
        black_level=0, white_level=4095, gain_e=1.0, read_noise_dn=sigma, exposure_s=1.0
    )
    dn = radiance_to_dn(np.zeros((256, 256, 1)), p, rng=5).astype(np.float64).ravel()
    levels = np.arange(1, 60)
    prob = stats.norm.cdf((levels + 0.5) / sigma) - stats.norm.cdf((levels - 0.5) / sigma)
    mean = np.sum(levels * prob)  # E[clip(round(N(0, sigma)), 0, inf)]
    second = np.sum(levels**2 * prob)
    n = dn.size
    assert abs(dn.mean() - mean) < Z * np.sqrt((second - mean**2) / n)
    p_zero = stats.norm.cdf(0.5 / sigma)
    assert abs(np.mean(dn == 0) - p_zero) < Z * np.sqrt(p_zero * (1 - p_zero) / n)


def test_clipping_at_white_level():
    p = SensorParams(black_level=64, white_level=4095, gain_e=0.5, read_noise_dn=1.0, k=K)
    dn = radiance_to_dn(_uniform([1e3, 1e3, 1e3], 8, 8), p, rng=0)
    assert dn.dtype == np.uint16
    assert np.all(dn == 4095)
    # mean exactly at the white level: about half the pixels clip
    mean_e = (4095 - 64) / 0.5
    rad = _uniform(mean_e / K, 64, 64)
    frac = np.mean(radiance_to_dn(rad, p, rng=3) == 4095)
    assert 0.4 < frac < 0.6
    assert radiance_to_dn(rad, p, rng=3).max() == 4095


def test_seeded_and_reproducible():
    rad = _uniform([1.0, 1.0, 1.0], 16, 16)
    a = radiance_to_dn(rad, RIG, rng=42)
    b = radiance_to_dn(rad, RIG, rng=np.random.default_rng(42))
    c = radiance_to_dn(rad, RIG, rng=43)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_noise_free_is_rounded_closed_form_with_flat_field():
    rng = np.random.default_rng(0)
    rad = rng.uniform(0.0, 3.0, (6, 5, 3))
    flat2 = rng.uniform(0.5, 1.0, (6, 5))
    flat3 = rng.uniform(0.5, 1.0, (6, 5, 3))
    for flat, f in ((flat2, flat2[:, :, None]), (flat3, flat3)):
        p = SensorParams(
            black_level=256, white_level=16383, gain_e=0.5, read_noise_dn=2.0, k=K,
            exposure_s=0.01, flat=flat,
        )  # fmt: skip
        want = 256 + 0.5 * K * rad * 0.01 * f
        np.testing.assert_allclose(expected_dn(rad, p), want, rtol=1e-6)
        np.testing.assert_array_equal(radiance_to_dn(rad, p, noise=False), np.rint(want))


@pytest.mark.parametrize(
    ("pattern", "tile"),
    [
        ("RGGB", [[0, 1], [1, 2]]),
        ("BGGR", [[2, 1], [1, 0]]),
        ("GRBG", [[1, 0], [2, 1]]),
        ("GBRG", [[1, 2], [0, 1]]),
    ],
)
def test_bayer_mosaic_samples_the_named_colour(pattern, tile):
    idx = bayer_channel_index((4, 6), pattern)
    np.testing.assert_array_equal(idx, np.tile(tile, (2, 3)))
    level = np.array([1.0, 2.0, 3.0])  # distinct per channel
    p = SensorParams(gain_e=1.0, k=np.array([100.0, 100.0, 100.0]), bayer=pattern)
    dn = radiance_to_dn(_uniform(level, 4, 6), p, noise=False)
    assert dn.shape == (4, 6)
    np.testing.assert_array_equal(dn, (100 * level)[np.tile(tile, (2, 3))])
    # the keyword overrides the rig's pattern; variance follows the mosaic too
    var = dn_variance(_uniform(level, 4, 6), p, bayer="RGGB", quantisation=False)
    np.testing.assert_allclose(var, (100 * level)[bayer_channel_index((4, 6), "RGGB")])


def test_bayer_mosaic_needs_three_channels():
    p = SensorParams(bayer="RGGB")
    with pytest.raises(InputError, match="radiance"):
        radiance_to_dn(np.ones((4, 4, 2)), p)
    with pytest.raises(InputError, match="bayer"):
        radiance_to_dn(np.ones((4, 4, 3)), SensorParams(bayer="RGBG"))


def test_bad_inputs_name_the_parameter():
    with pytest.raises(InputError, match="`radiance` must be"):
        radiance_to_dn(np.ones((4, 4)), RIG)
    with pytest.raises(InputError, match="NaN"):
        radiance_to_dn(np.full((2, 2, 3), np.nan), RIG)
    bad_flat = SensorParams(k=K, flat=np.ones((3, 4)))
    with pytest.raises(InputError, match=r"`params.flat`.*\(4, 4, 3\).*\(3, 4\)"):
        expected_dn(np.ones((4, 4, 3)), bad_flat)
    with pytest.raises(InputError, match="params.k"):
        expected_dn(np.ones((4, 4, 2)), RIG)
    with pytest.raises(InputError, match="gain_e"):
        radiance_to_dn(np.ones((2, 2, 3)), SensorParams(gain_e=0.0))
    with pytest.raises(InputError, match="black_level"):
        radiance_to_dn(np.ones((2, 2, 3)), SensorParams(black_level=10, white_level=5))
    with pytest.raises(InputError, match="params"):
        radiance_to_dn(np.ones((2, 2, 3)), {"gain_e": 1.0})  # type: ignore[arg-type]
    assert InputError("x").exit_code == 2


def test_default_k_is_one_and_negative_radiance_counts_as_zero():
    p = SensorParams(gain_e=2.0, exposure_s=0.5)
    rad = np.array([[[4.0, -1e-9]]])
    np.testing.assert_allclose(expected_dn(rad, p), [[[4.0, 0.0]]])
