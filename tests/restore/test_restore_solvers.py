"""Solvers on images simulated through the stand-in operator with known albedo."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.errors import InputError
from uwlab.model.linops import dottest
from uwlab.restore.baselines import dark_channel_prior
from uwlab.restore.metrics import fit_gain, rmse, ssim
from uwlab.restore.solvers import METHODS, divergence, gradient, restore
from uwlab.restore.tikhonov import normal_matvec

H, W = 96, 144
#: an ordering margin: "beats by a wide margin" = at most this fraction of the other error
WIDE = 0.5
DOT_RTOL = 1e-4
SSIM_MARGIN = 0.04
BORDER_RATIO = 2.0
BORDER_ATOL = 0.005


def test_gradient_divergence_adjoint():
    def gradient_adjoint(p):
        return -divergence(p)

    shape = (7, 9, 2)
    dottest(gradient, gradient_adjoint, shape, (2, *shape), rng=1, rtol=DOT_RTOL, draw="normal")
    assert np.all(gradient(np.ones((5, 5, 1)))[..., 0] == 0)  # Neumann: constants have no TV


def test_standin_dot_test(standin):
    op = standin.StandInOperator(40, 50)
    dottest(op.forward, op.adjoint, op.shape, rng=2, rtol=DOT_RTOL, dtype=np.float32)


def test_tikhonov_normal_equations_symmetric(standin):
    """CG needs Gamma^T W Gamma + lam grad^T grad symmetric: it is its own adjoint."""
    op = standin.StandInOperator(24, 30)
    w = np.random.default_rng(5).uniform(0.5, 2.0, op.shape).astype(np.float32)
    w[op.valid == 0] = 0.0
    mv = normal_matvec(op, w, 0.3)
    size = int(np.prod(op.shape))
    dottest(mv, mv, (size,), rng=6, rtol=DOT_RTOL)
    x = np.random.default_rng(7).random(size)
    assert float(x @ mv(x)) > 0.0  # and positive, as CG needs


def test_direct_exact_without_blur(standin):
    op = standin.StandInOperator(32, 40, blur_fraction=(0, 0, 0))
    a = standin.test_albedo(32, 40)
    r = restore(op.apply(a), op, "direct", noise_variance=1e-12)
    ok = op.valid
    np.testing.assert_allclose(r.albedo[ok], a[ok], atol=1e-5)
    assert np.all(np.isnan(r.albedo[~ok]))


#: blur radiance / direct radiance per channel: "moderate" and "strong" (blur matters)
MODERATE = (0.2, 0.15, 0.1)
STRONG = (0.5, 0.4, 0.3)


def _score(standin, blur):
    """RMSE / SSIM of every method, the unrestored image and the DCP baseline."""
    op = standin.StandInOperator(H, W, blur_fraction=blur)
    truth = standin.test_albedo(H, W, rng=3)
    g, var, sat = standin.simulate(op, truth, rng=4)
    ok = op.valid
    scores = {}
    results = {}
    for name in METHODS:
        res = restore(g, op, name, noise_variance=var, mask=~sat)
        results[name] = res
        scores[name] = (rmse(res.albedo, truth, ok), ssim(res.albedo, truth, mask=ok))
    raw = fit_gain(np.where(ok[..., None], g, np.nan), truth, ok)
    scores["unrestored"] = (rmse(raw, truth, ok), ssim(raw, truth, mask=ok))
    dcp = fit_gain(dark_channel_prior(np.where(ok[..., None], g, np.nan)), truth, ok)
    scores["dcp"] = (rmse(dcp, truth, ok), ssim(dcp, truth, mask=ok))
    return scores, results, op, truth, sat


@pytest.fixture(scope="module")
def scored(standin):
    return _score(standin, MODERATE)


@pytest.fixture(scope="module")
def scored_strong(standin):
    return _score(standin, STRONG)


def test_every_method_beats_unrestored_widely(scored):
    scores = scored[0]
    print(scores)
    for name in METHODS:
        assert scores[name][0] < WIDE * scores["unrestored"][0], (name, scores)
        assert scores[name][1] > scores["unrestored"][1] + SSIM_MARGIN, (name, scores)


def test_every_method_beats_dark_channel_prior(scored):
    scores = scored[0]
    for name in METHODS:
        assert scores[name][0] < scores["dcp"][0], (name, scores)


def test_tv_and_tikhonov_beat_direct_where_blur_matters(scored_strong):
    scores = scored_strong[0]
    print(scores)
    # direct (g - b) / (Gamma 1) removes the blur's flux but not its spread (ADR 0055):
    # the deblurring methods restore the edges (SSIM), TV the error as well
    for name in ("tv", "tikhonov"):
        assert scores[name][1] > scores["direct"][1] + 0.03, (name, scores)
    assert scores["tv"][0] < 0.6 * scores["direct"][0], scores
    # TV suits the piecewise-constant truth better than the quadratic penalty
    assert scores["tv"][0] < scores["tikhonov"][0]


def test_outputs_nan_free_clipped_and_masked(scored):
    _, results, op, _, sat = scored
    for name, res in results.items():
        a = res.albedo
        assert a.dtype == np.float32 and a.shape == op.shape
        use = op.valid[..., None] & ~sat
        assert np.all(np.isfinite(a[use])), name
        assert np.all((a[use] >= 0) & (a[use] <= 1)), name
        assert np.all(np.isnan(a[~op.valid])), name


def test_discrepancy_principle_reached(scored):
    results = scored[1]
    assert results["tv"].residual == pytest.approx(1.0, rel=0.05)
    assert results["tikhonov"].residual == pytest.approx(1.0, rel=0.12)
    assert results["tikhonov"].info["lam_choice"] == "discrepancy"


def test_saturated_pixels_are_nan(standin):
    op = standin.StandInOperator(32, 48, invalid_corner=False)
    a = standin.test_albedo(32, 48)
    g, var, _ = standin.simulate(op, a)
    sat = np.zeros(op.shape, bool)
    sat[10:12, 20:25, 1] = True
    r = restore(g, op, "tikhonov", noise_variance=var, mask=~sat)
    assert np.all(np.isnan(r.albedo[sat]))
    assert np.all(np.isfinite(r.albedo[~sat]))


def test_tikhonov_user_lambda_smooths_more(standin):
    op = standin.StandInOperator(40, 56, invalid_corner=False)
    a = standin.test_albedo(40, 56)
    g, var, _ = standin.simulate(op, a)
    small = restore(g, op, "tikhonov", noise_variance=var, lam=1.0)
    large = restore(g, op, "tikhonov", noise_variance=var, lam=1e4)
    assert small.lam == 1.0 and small.info["lam_choice"] == "user"
    tv = [float(np.abs(gradient(r.albedo)).sum()) for r in (small, large)]
    assert tv[1] < 0.7 * tv[0]
    assert large.residual > small.residual


def test_richardson_lucy_preserves_flux_and_positivity(standin):
    op = standin.StandInOperator(40, 56)
    a = standin.test_albedo(40, 56)
    g, var, _ = standin.simulate(op, a)
    r = restore(g, op, "richardson-lucy", noise_variance=var, clip=(0.0, 100.0), max_iter=5, tol=0)
    m = np.broadcast_to(op.valid[..., None], op.shape)
    x = np.nan_to_num(r.albedo)
    assert np.all(x >= 0)
    y = np.maximum(g - op.offset, 1e-12)
    assert float(op.forward(x)[m].sum()) == pytest.approx(float(y[m].sum()), rel=1e-3)


def test_no_border_artefacts(standin):
    """A uniform albedo restores as well in a band along the border as inside."""
    h, w = 80, 112
    op = standin.StandInOperator(h, w, invalid_corner=False, uniform_light=True)
    a = np.full(op.shape, 0.5, np.float32)
    g, var, _ = standin.simulate(op, a, rng=5)
    for name in ("tv", "tikhonov", "wiener", "richardson-lucy"):
        err = np.abs(restore(g, op, name, noise_variance=var).albedo - 0.5)
        inner = float(err[8:-8, 8:-8].mean())
        bands = [err[:4], err[-4:], err[:, :4], err[:, -4:]]
        worst = max(float(b.mean()) for b in bands)
        print(name, inner, [float(b.mean()) for b in bands])
        assert worst < BORDER_RATIO * inner + BORDER_ATOL, (name, worst, inner)


def test_front_validates():
    class Op:
        shape = (4, 4, 1)
        diagonal = np.ones(shape, np.float32)
        offset = np.zeros(shape, np.float32)
        valid = np.ones((4, 4), bool)

        def forward(self, x):
            return x

        def adjoint(self, y):
            return y

    with pytest.raises(InputError, match="method"):
        restore(np.ones((4, 4, 1)), Op(), "nope")
    with pytest.raises(InputError, match="image"):
        restore(np.ones((4, 5, 1)), Op(), "direct")
    with pytest.raises(InputError, match="clip"):
        restore(np.ones((4, 4, 1)), Op(), "direct", clip=(1, 0))


def test_numba_kernels_match_numpy():
    from uwlab.restore import tv_kernels as K

    rng = np.random.default_rng(7)
    x = rng.random((9, 11, 3)).astype(np.float32)
    p = (0.2 * rng.standard_normal((2, 9, 11, 3))).astype(np.float32)
    at = rng.standard_normal((9, 11, 3)).astype(np.float32)
    tau = rng.uniform(0.05, 0.2, (9, 11, 3)).astype(np.float32)
    ref_p = p + 0.3 * gradient(x)
    ref_p /= np.maximum(1.0, np.sqrt(ref_p[0] ** 2 + ref_p[1] ** 2))
    got_p = p.copy()
    K.tv_dual_step(x, got_p, 0.3)
    np.testing.assert_allclose(got_p, ref_p, atol=1e-6)
    ref_x = np.clip(x - tau * (at - 0.5 * divergence(got_p)), 0.1, 0.9)
    got_x, got_xbar = x.copy(), np.empty_like(x)
    K.tv_primal_step(got_x, got_xbar, at, got_p, 0.5, tau, 0.1, 0.9, 1.0)
    np.testing.assert_allclose(got_x, ref_x, atol=1e-6)
    np.testing.assert_allclose(got_xbar, 2 * ref_x - x, atol=1e-6)
    # the surrogate's fused adjoint: scale * at in the pass
    scale = rng.uniform(0.5, 1.5, x.shape).astype(np.float32)
    ref_s = np.clip(x - tau * (scale * at - 0.5 * divergence(got_p)), 0.1, 0.9)
    got_s = x.copy()
    K.tv_primal_step(got_s, got_xbar, at, got_p, 0.5, tau, 0.1, 0.9, 1.0, scale=scale)
    np.testing.assert_allclose(got_s, ref_s, atol=1e-6)
    y = at.copy()
    K.axpby(y, x, -0.9, 1.7)
    np.testing.assert_allclose(y, -0.9 * at + 1.7 * x, atol=1e-6)
    # the fused TV dual + data dual pass (branch-free, fast-math loops): each part against
    # numpy, on a shape whose rows are shorter than the channel count's last column block
    for shape in ((9, 11, 3), (5, 1, 3), (1, 7, 2)):
        x = rng.random(shape).astype(np.float32)
        p = (0.2 * rng.standard_normal((2,) + shape)).astype(np.float32)
        p1, s, sy = (rng.standard_normal(shape).astype(np.float32) for _ in range(3))
        ref_p = p + 1.9 * (_proj(p + 0.3 * gradient(x)) - p)
        ref_q = p1 + 0.7 * (s * x - sy)
        got_p, got_q = p.copy(), np.empty_like(x)
        q2 = K.tv_dual_and_data_q(x, got_p, 0.3, 1.9, got_q, p1, s, sy, 0.7)
        np.testing.assert_allclose(got_p, ref_p, atol=1e-5)
        np.testing.assert_allclose(got_q, ref_q, atol=1e-5)
        assert q2 == pytest.approx(float(np.sum(ref_q.astype(np.float64) ** 2)), rel=1e-5)


def _proj(p: np.ndarray) -> np.ndarray:
    return p / np.maximum(1.0, np.sqrt(p[0] ** 2 + p[1] ** 2))


def test_tv_stops_when_the_discrepancy_is_unreachable(standin):
    """Light the model lacks (as multiple scattering adds) makes chi2 = tau N infeasible."""
    op = standin.StandInOperator(64, 80)
    a = standin.test_albedo(64, 80)
    g, var, _ = standin.simulate(op, a)
    g = g + 0.3 * op.offset  # 30 % more backscatter than modelled
    r = restore(g, op, "tv", noise_variance=var, max_iter=200)
    assert r.residual > 1.2 and not r.converged
    assert r.iterations < 200
    assert np.all(np.isfinite(r.albedo[op.valid]))


def test_nothing_valid_gives_all_nan(standin):
    op = standin.StandInOperator(16, 20)
    op.valid = np.zeros((16, 20), bool)
    for name in METHODS:
        r = restore(op.apply(np.full(op.shape, 0.5, np.float32)), op, name, noise_variance=1e-6)
        assert np.all(np.isnan(r.albedo)), name


@pytest.mark.parametrize("method", ["tv", "tikhonov"])
def test_surrogate_matches_the_old_solver_with_few_operator_applications(standin, method):
    """ADR 0055: the diagonal surrogate with defect correction reaches the old solver's
    accuracy and discrepancy with a few true forwards instead of one pair per step."""
    op = standin.StandInOperator(64, 96, blur_fraction=STRONG)
    truth = standin.test_albedo(64, 96, rng=3)
    g, var, sat = standin.simulate(op, truth, rng=4)
    calls = {"forward": 0, "adjoint": 0}

    class Counting:
        shape, diagonal, offset, valid = op.shape, op.diagonal, op.offset, op.valid

        def forward(self, x):
            calls["forward"] += 1
            return op.forward(x)

        def adjoint(self, y):
            calls["adjoint"] += 1
            return op.adjoint(y)

    old_opts = {"surrogate": False, "tol": 1e-3} if method == "tv" else {"surrogate": False}
    old = restore(g, Counting(), method, noise_variance=var, mask=~sat, **old_opts)
    n_old = sum(calls.values())
    calls.update(forward=0, adjoint=0)
    new = restore(g, Counting(), method, noise_variance=var, mask=~sat)
    n_new = sum(calls.values())
    ok = op.valid
    assert rmse(new.albedo, truth, ok) < 1.1 * rmse(old.albedo, truth, ok)
    assert new.residual == pytest.approx(1.0, rel=0.1)
    assert new.converged
    assert n_new <= 12 and n_new * 5 < n_old, (n_new, n_old)
    assert calls["adjoint"] <= 1  # the surrogate's adjoint is element-wise


def test_limit_threads_caps_numba():
    import numba
    from scipy.fft._pocketfft import helper

    from uwlab.restore.batch import limit_threads

    before, fft_before = numba.get_num_threads(), helper._cpu_count
    try:
        limit_threads(1)
        assert numba.get_num_threads() == 1
        assert helper._cpu_count == 1
    finally:
        numba.set_num_threads(before)
        helper._cpu_count = fft_before
        limit_threads(None)  # None leaves everything alone
        assert numba.get_num_threads() == before


def test_fused_pcg_solves_the_screened_system():
    """The fused PCG of Tikhonov's surrogate against a sparse direct solve of
    (diag(a) - lam div grad) x = b (Neumann boundary, per channel), masked pixels a = 0."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    from uwlab.restore import tv_kernels as K

    h, w, c = 13, 17, 3
    rng = np.random.default_rng(5)
    a = rng.uniform(0.5, 2.0, (h, w, c)).astype(np.float32)
    a[2:5, 3:9] = 0.0  # masked: filled by the smoothness term alone
    b = rng.standard_normal((h, w, c)) * (a > 0)
    lam = 0.7

    def lap1(n):
        d = sp.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n))
        return d.T @ d  # grad^T grad with Neumann ends

    L = sp.kron(lap1(h), sp.eye(w)) + sp.kron(sp.eye(h), lap1(w))
    x_ref = np.stack(
        [spsolve((sp.diags(a[..., k].ravel().astype(float)) + lam * L).tocsc(), b[..., k].ravel())
         for k in range(c)], axis=-1).reshape(h, w, c)  # fmt: skip
    x, it, ok = K.screened_pcg(a, lam, b, np.zeros((h, w, c)), rtol=1e-10, max_iter=500)
    assert ok and 0 < it < 500
    np.testing.assert_allclose(x, x_ref, rtol=1e-7, atol=1e-8)
    # the same map as the one-pass matvec of the normal equations
    np.testing.assert_allclose(K.screened_matvec(x, a, lam), b, atol=1e-8)
    # a start that already solves it: no iteration
    assert K.screened_pcg(a, lam, b, x_ref, rtol=1e-6, max_iter=5)[1] == 0


def test_tv_refresh_every_40_steps_matches_every_10(standin):
    """ADR 0056/0057: refreshing the surrogate's defect every 40 steps (linearised chi2 in
    between, the stop confirmed by a true forward unless x moved < 0.5 % since the
    refresh) needs fewer true forwards for the same accuracy and the true discrepancy."""
    op = standin.StandInOperator(64, 96, blur_fraction=STRONG)
    truth = standin.test_albedo(64, 96, rng=3)
    g, var, sat = standin.simulate(op, truth, rng=4)
    r10 = restore(g, op, "tv", noise_variance=var, mask=~sat, refresh=10)
    r30 = restore(g, op, "tv", noise_variance=var, mask=~sat)
    n10, n30 = r10.info["operator_applications"], r30.info["operator_applications"]
    assert n30 < n10, (n30, n10)
    # the constraint chi2 <= tau N (1 + 10 tol) is met (here it is not active: 0.94)
    assert r30.converged and 0.9 < r30.residual <= 1.0 + 10 * 3e-4
    # the reported chi2 is the true operator's
    x = np.nan_to_num(r30.albedo)
    m = ~sat & op.valid[..., None]
    chi2 = np.sum((op.apply(x) - g)[m] ** 2 / var[m]) / m.sum()
    assert chi2 == pytest.approx(r30.residual, rel=0.02)
    ok = op.valid
    assert rmse(r30.albedo, truth, ok) < 1.1 * rmse(r10.albedo, truth, ok)
    with pytest.raises(InputError, match="refresh"):
        restore(g, op, "tv", noise_variance=var, refresh=15)


def test_tikhonov_extrapolated_outer_loop_matches_plain(standin):
    """ADR 0057: the Aitken-extrapolated outer loop, ended on the surrogate's chi2 below a
    0.5 % step, needs fewer true forwards than plain fixed-point steps each ended by a
    forward, for the same albedo, and its reported chi2 is the true operator's."""
    op = standin.StandInOperator(64, 96, blur_fraction=STRONG)
    truth = standin.test_albedo(64, 96, rng=3)
    g, var, sat = standin.simulate(op, truth, rng=4)
    plain = restore(g, op, "tikhonov", noise_variance=var, mask=~sat, relax=False, final_tol=0)
    fast = restore(g, op, "tikhonov", noise_variance=var, mask=~sat)
    n_plain = plain.info["operator_applications"]
    n_fast = fast.info["operator_applications"]
    assert n_fast < n_plain, (n_fast, n_plain)
    assert fast.converged and plain.converged
    ok = op.valid
    assert rmse(fast.albedo, truth, ok) < 1.05 * rmse(plain.albedo, truth, ok)
    x = np.nan_to_num(fast.albedo)
    m = ~sat & op.valid[..., None]
    chi2 = np.sum((op.apply(x) - g)[m] ** 2 / var[m]) / m.sum()
    assert chi2 == pytest.approx(fast.residual, rel=0.05)
