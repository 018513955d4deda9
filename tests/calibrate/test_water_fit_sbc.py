"""Simulation-based calibration of the water fit, reduced (the full run: bench/water_fit_sbc.py).

Sessions drawn from the prior's box (uwlab.calibrate.fit_sbc), rendered by uwlab's model
(3 board frames and one open-water frame at 96x72) with a 1 % per-pixel model error and
sensor noise, fitted with the defaults: the 68 % and 95 % intervals must hold the truth
about as often as they say, and the fit must find the per-pixel error it was given. With
8 trials x 10 parameters the pooled coverage has a binomial sd of ~5 % (68 %) and ~2.4 %
(95 %) if the parameters were independent; the bounds are about 3 sd wide (the
parameters of one trial are correlated). About 20 CPU-s per trial (session 6).
``UWLAB_SBC_JSON=path`` writes the trials (for ``bench/water_fit_sbc.py --from-json``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from uwlab.calibrate.fit_sbc import coverage, run_sbc, scaled_rig
from uwlab.scene import load_board, load_rig

FIX = Path(__file__).resolve().parents[2] / "fixtures" / "calib_sessions"


@pytest.mark.slow
def test_sbc_intervals_cover_the_truth():
    rig = scaled_rig(load_rig(FIX / "rig.toml"), 96)
    board = load_board(FIX / "board.toml")
    trials = run_sbc(rig, board, 8, seed0=2000, model_error=0.01)
    if os.environ.get("UWLAB_SBC_JSON"):
        Path(os.environ["UWLAB_SBC_JSON"]).write_text(json.dumps([t.__dict__ for t in trials]))
    cov = coverage(trials)
    c68 = float(np.mean([v[0] for v in cov.values()]))
    c95 = float(np.mean([v[1] for v in cov.values()]))
    assert 0.53 <= c68 <= 0.83, cov
    assert 0.88 <= c95 <= 1.0, cov
    # no parameter is off in most trials (a systematic miss: a calibrated parameter
    # leaves its 95 % interval in 3 or more of 8 trials with probability 0.6 %)
    assert min(v[1] for v in cov.values()) >= 0.75, cov
    # the noise terms are estimated from the residuals, not assumed: the injected error is
    # 1 % per pixel, independent between pixels (it averages over a block like the sensor
    # noise), and the session is rendered by the fit's own model (no coherent error); the
    # per-pixel estimate is within 10 % of the truth on synthetic block means of this
    # size (test_noise_terms_from_residuals), the coherent one at its 0.05 % floor there
    px = np.median([t.pixel_error for t in trials])
    assert 0.008 <= px <= 0.012, px
    me = np.median([t.model_error for t in trials])
    assert me <= 0.002, me
    # z = (posterior mean - truth) / posterior sd: rms 1 if the intervals are as wide as
    # the errors (1.13 over session 5's 50 trials with one coherent error term); 80
    # correlated values (about 40 independent) give an rms within +-0.11 (1 sd) of 1, so
    # this is a gross check: the 50-trial run in docs/explanation/water-fit.md is the test
    z = np.array([[t.z[k] for k in t.z] for t in trials])
    assert 0.7 <= float(np.sqrt(np.mean(z**2))) <= 1.3, z
    # the report's posterior-predictive check: held-back observations (10 %, not in the
    # sampled likelihood) fall inside their 95 % predictive interval about 95 % of the time
    pp = np.median([t.predictive_inside95 for t in trials])
    assert 0.88 <= pp <= 0.99, pp
    # the chains pass the fit's own convergence check
    assert min(t.tau_multiple for t in trials) >= 50


def test_sbc_session_has_white_black_and_open_water():
    """Each SBC session carries what a real one does: white and black board observations
    (the pixel-centre classes at the 0.75 px margin, exact for render's box filter) and
    a backscatter-only open-water frame."""
    from uwlab.calibrate.fit_frames import build_observations, prepare_frames
    from uwlab.calibrate.fit_sbc import SBC_MARGIN_PX, draw_truth, simulate_session

    rig = scaled_rig(load_rig(FIX / "rig.toml"), 96)
    board = load_board(FIX / "board.toml")
    assert rig.sensor is not None and rig.sensor.k is not None
    rng = np.random.default_rng(1000)
    ch = ("R", "G", "B")
    truth = draw_truth(ch, np.asarray(rig.sensor.k, np.float64), rng)
    inputs = simulate_session(rig, board, truth, ch, model_error=0.01, rng=rng)
    assert [f.open_water for f in inputs] == [False, False, False, True]
    frames, skipped, _ = prepare_frames(
        inputs, board, rig.camera, rig.sensor, footprint=False, margin_px=SBC_MARGIN_PX
    )
    assert not skipped
    obs = build_observations(frames, block=4, board=board)
    alb = obs.albedo[:, 0]
    board_obs = obs.kind == 1
    white = board_obs & (alb > 0.8)
    black = board_obs & (alb < 0.1)
    assert not np.any(board_obs & ~white & ~black)  # pixel-centre classes: no mixed albedo
    assert np.sum(white & (obs.frame == 0)) >= 40 and np.sum(white & (obs.frame == 1)) >= 8
    assert all(np.sum(black & (obs.frame == i)) >= 20 for i in range(3))
    assert np.sum((obs.frame == 3) & (obs.kind == 0)) == np.sum(obs.frame == 3) >= 100


def _stub_likelihood(mu, n_eff, observed, gain=0.25, read=2.0):
    """The attributes of a Likelihood that estimate_noise_terms reads, around fixed mu."""
    from types import SimpleNamespace

    from uwlab.calibrate.fit_likelihood import STUDENT_NU, t_scales

    return SimpleNamespace(
        expected_dn=lambda theta: mu[None],
        gain=np.full(mu.shape[0], gain),
        n_eff=n_eff,
        const_var=(read**2 + 1 / 12) / n_eff,
        obs=SimpleNamespace(observed=observed),
        use=None,
        nu=STUDENT_NU,
        ml_scale2=t_scales(STUDENT_NU)[0],
    )


@pytest.mark.parametrize(("pixel", "coherent"), [(0.01, 0.0005), (0.01, 0.003), (0.0, 0.004)])
def test_noise_terms_from_residuals(pixel, coherent):
    """Block means of 2 .. 64 pixels with sensor noise, a per-pixel relative error
    (independent between pixels: its variance over the block falls as 1/n) and a coherent
    one (does not fall): the estimate recovers both from the residuals."""
    from uwlab.calibrate.fit_likelihood import MODEL_ERROR_FLOOR, estimate_noise_terms

    gen = np.random.default_rng(3)
    m = 4000
    n_eff = np.where(gen.uniform(size=m) < 0.5, gen.integers(2, 17, m), 64).astype(np.float64)
    mu = gen.uniform(200.0, 12000.0, (m, 3))
    var = (0.25 * mu + 2.0**2 + 1 / 12) / n_eff[:, None]
    var = var + (pixel * mu) ** 2 / n_eff[:, None] + (coherent * mu) ** 2
    obs = mu + np.sqrt(var) * gen.standard_normal(mu.shape)
    eb, ep = estimate_noise_terms(_stub_likelihood(mu, n_eff, obs), np.zeros(1))
    if pixel > 0:
        assert ep == pytest.approx(pixel, rel=0.1)
    else:  # none: what is found is small beside the coherent term even at 2 pixels
        assert ep / np.sqrt(2) < coherent / 2
    assert eb == pytest.approx(max(coherent, MODEL_ERROR_FLOOR), rel=0.25, abs=0.0006)


def test_t_scales_gaussian_residuals():
    """The Student-t scales against Monte Carlo on Gaussian residuals: the ML scale
    (scipy's fit of the t's scale) and information equality (mean curvature of the log
    density equals the mean squared score); the t's own Fisher-matched scale
    (nu + 1) / (nu + 3) does not satisfy it (its posteriors are too narrow)."""
    from scipy.stats import t as student_t

    from uwlab.calibrate.fit_likelihood import t_scales

    nu = 5.0
    ml, info = t_scales(nu)
    r = np.random.default_rng(0).standard_normal(200_000)
    _, _, scale = student_t.fit(r, fix_df=nu, floc=0.0)
    assert scale**2 == pytest.approx(ml, rel=0.01)

    def curvature_over_score2(s2):
        d = nu * s2 + r * r
        return np.mean((nu + 1) * (nu * s2 - r * r) / d**2) / np.mean(((nu + 1) * r / d) ** 2)

    assert curvature_over_score2(info) == pytest.approx(1.0, abs=0.01)
    assert curvature_over_score2((nu + 1) / (nu + 3)) < 0.95
    # a t of many degrees of freedom is the normal: both scales 1
    assert t_scales(400.0) == pytest.approx((1.0, 1.0), abs=0.01)
