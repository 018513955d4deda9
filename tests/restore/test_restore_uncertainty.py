"""Posterior draws of the water and the per-pixel std map."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.errors import ConfigError
from uwlab.optics.phase import HenyeyGreenstein
from uwlab.optics.water import Water
from uwlab.restore.uncertainty import albedo_std, draw_waters, posterior_parameters

WATER = Water(np.array([0.3, 0.1, 0.05]), np.array([0.2, 0.25, 0.3]), HenyeyGreenstein(0.9))
N_DRAWS = 4000
#: binomial standard error of a 16 % fraction over N_DRAWS, times 4
FRACTION_TOL = 4 * np.sqrt(0.16 * 0.84 / N_DRAWS)


def test_split_normal_draws_match_percentiles():
    post = {
        "absorption_R": {"median": 0.3, "p16": 0.25, "p84": 0.40},
        "scattering": {
            "median": [0.2, 0.25, 0.3],
            "p16": [0.2, 0.25, 0.3],
            "p84": [0.2, 0.25, 0.3],
        },
        "g": {"median": 0.9, "q16": 0.88, "q84": 0.91},
        "sampler": {"walkers": 32},  # diagnostics are ignored
    }
    ws = draw_waters(WATER, post, N_DRAWS, rng=1)
    a = np.array([w.absorption[0] for w in ws])
    assert np.mean(a < 0.25) == pytest.approx(0.16, abs=FRACTION_TOL)
    assert np.mean(a > 0.40) == pytest.approx(0.16, abs=FRACTION_TOL)
    assert np.median(a) == pytest.approx(0.3, abs=0.005)
    assert all(w.absorption[1] == 0.1 for w in ws[:10])  # not in the posterior: fixed
    g = np.array([w.phase.g for w in ws])
    assert np.mean(g < 0.88) == pytest.approx(0.16, abs=FRACTION_TOL)


def test_posterior_errors():
    with pytest.raises(ConfigError, match="channel"):
        posterior_parameters({"absorption_X": {"median": 1, "p16": 0, "p84": 2}}, WATER)
    with pytest.raises(ConfigError, match="usable"):
        draw_waters(WATER, {"chain": "chain.npy"}, 3)


def test_albedo_std_matches_numpy():
    rng = np.random.default_rng(0)
    stack = rng.random((5, 4, 6, 3)).astype(np.float32)
    stack[:, 0, 0, 0] = np.nan
    it = iter(stack)
    mean, std = albedo_std(lambda w: next(it), [WATER] * 5)
    np.testing.assert_allclose(std[1:], np.std(stack, axis=0, ddof=1)[1:], rtol=1e-5)
    np.testing.assert_allclose(mean[1:], np.mean(stack, axis=0)[1:], rtol=1e-5)
    assert np.isnan(std[0, 0, 0])


def test_extinction_and_albedo_coordinates_preferred():
    post = {
        "c_R": {"median": 0.5, "p16": 0.5, "p84": 0.5},
        "w_R": {"median": 0.4, "p16": 0.4, "p84": 0.4},
        "a_R": {"median": 9.0, "p16": 9.0, "p84": 9.0},  # derived: ignored when c, w exist
    }
    (w,) = draw_waters(WATER, post, 1, rng=0)
    assert w.absorption[0] == pytest.approx(0.3) and w.scattering[0] == pytest.approx(0.2)
