"""RMSE, own SSIM (against scikit-image as an independent implementation), DCP baseline."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.restore.baselines import dark_channel_prior
from uwlab.restore.metrics import fit_gain, rmse, ssim


def test_rmse_closed_form():
    a = np.zeros((4, 4, 3))
    assert rmse(a + 0.1, a) == pytest.approx(0.1)
    b = a.copy()
    b[0, 0] = np.nan
    assert rmse(b + 0.2, a) == pytest.approx(0.2)


def test_ssim_identity_and_skimage():
    rng = np.random.default_rng(0)
    x = rng.random((48, 64, 3))
    y = np.clip(x + rng.normal(0, 0.1, x.shape), 0, 1)
    assert ssim(x, x) == pytest.approx(1.0)
    skm = pytest.importorskip("skimage.metrics")
    ref = skm.structural_similarity(
        x,
        y,
        channel_axis=2,
        data_range=1.0,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
    )
    assert ssim(x, y) == pytest.approx(ref, abs=2e-3)


def test_fit_gain_recovers_scale():
    rng = np.random.default_rng(1)
    t = rng.random((8, 8, 3))
    np.testing.assert_allclose(fit_gain(t * np.array([2.0, 3.0, 0.5]), t), t, rtol=1e-5)


def test_dcp_removes_homogeneous_haze():
    """I = J t + A (1 - t) with uniform t: DCP output is closer to J than I is."""
    rng = np.random.default_rng(2)
    J = np.zeros((60, 80, 3))
    J[..., 0] = rng.uniform(0.0, 0.6, (60, 80))  # dark pixels exist in every patch
    J[..., 1] = 0.5
    J[..., 2] = rng.uniform(0.2, 0.8, (60, 80))
    J[10:20, 10:30, 0] = 0.0
    A = np.array([0.7, 0.8, 0.9])
    t = 0.5
    I = J * t + A * (1 - t)
    out = dark_channel_prior(I, guided_radius=8)
    assert rmse(out, J) < 0.6 * rmse(I, J)  # omega = 0.95 keeps 5 % of the haze
