"""The water fit's sampler on a Gaussian posterior: seeding, and emcee's moves and backend."""

from __future__ import annotations

import doctest

import emcee
import numpy as np
import pytest

import uwlab.calibrate.water_fit
from uwlab.calibrate.fit_sampler import (
    convergence,
    laplace_covariance,
    laplace_mode,
    laplace_move,
    run_sampler,
)
from uwlab.errors import InputError

#: a 2-D Gaussian log density (vectorised over walkers)
SIGMA = np.array([0.5, 2.0])


def log_prob(theta: np.ndarray) -> np.ndarray:
    return -0.5 * np.sum((np.atleast_2d(theta) / SIGMA) ** 2, axis=1)


def test_same_seed_same_chain_and_moves_change_it():
    x0 = np.zeros(2)
    a = run_sampler(log_prob, x0, walkers=8, steps=60, seed=4)
    b = run_sampler(log_prob, x0, walkers=8, steps=60, seed=4)
    assert a.chain.shape == (60, 8, 2) and a.burn_in == 15
    assert a.chain.tobytes() == b.chain.tobytes()
    c = run_sampler(log_prob, x0, walkers=8, steps=60, seed=4, moves=emcee.moves.StretchMove())
    assert not np.array_equal(a.chain, c.chain)
    assert np.all((a.acceptance > 0) & (a.acceptance <= 1))


def test_backend_is_passed_to_emcee():
    backend = emcee.backends.Backend()
    run = run_sampler(log_prob, np.zeros(2), walkers=6, steps=20, seed=1, backend=backend)
    assert backend.iteration == 20
    np.testing.assert_array_equal(backend.get_chain(), run.chain)


def test_progress_and_burn_in_checks():
    seen: list[tuple[int, int]] = []
    run_sampler(
        log_prob,
        np.zeros(2),
        walkers=6,
        steps=120,
        seed=0,
        progress=lambda i, n: seen.append((i, n)),
    )
    assert seen == [(1, 120), (51, 120), (101, 120), (120, 120)]
    with pytest.raises(InputError, match="burn_in"):
        run_sampler(log_prob, np.zeros(2), walkers=6, steps=20, seed=0, burn_in=20)


def test_short_chain_is_reported():
    run = run_sampler(log_prob, np.zeros(2), walkers=6, steps=20, seed=0)
    tau, msg = convergence(run.chain, run.burn_in)
    assert np.array_equal(tau, run.tau)
    assert msg is not None and msg == run.short_chain and "autocorrelation times" in msg


def test_water_fit_docstring_examples():
    result = doctest.testmod(uwlab.calibrate.water_fit)
    assert result.attempted > 0 and result.failed == 0


#: a correlated 6-D Gaussian target (vectorised log density)
_A = np.random.default_rng(3).standard_normal((6, 6))
COV6 = _A @ _A.T / 6 + 0.05 * np.eye(6)
PREC6 = np.linalg.inv(COV6)


def log_prob6(theta: np.ndarray) -> np.ndarray:
    t = np.atleast_2d(theta)
    return -0.5 * np.einsum("ij,jk,ik->i", t, PREC6, t)


def test_laplace_covariance_is_the_inverse_hessian():
    cov = laplace_covariance(log_prob6, np.full(6, 0.1), h=1e-3)
    assert cov is not None
    np.testing.assert_allclose(cov, COV6, rtol=1e-6, atol=1e-9)
    # not a maximum: no Laplace approximation
    assert laplace_covariance(lambda t: -log_prob6(t), np.zeros(6), h=1e-3) is None


def test_laplace_mode_reaches_the_mode_of_a_narrow_posterior_far_from_zero():
    """The case an optimiser with a tolerance relative to |log p| stops short of: a narrow
    posterior (sd 1e-3 of COV6's) at log p ~ -3e4, started 4 sd off; Newton steps land on
    the mode and return the covariance there."""
    scale = 1e-3
    mode = np.array([0.3, -0.2, 0.1, 0.5, -0.4, 0.05])

    def lp(theta: np.ndarray) -> np.ndarray:
        return log_prob6((np.atleast_2d(theta) - mode) / scale) - 29326.0

    sd = np.sqrt(np.diag(COV6)) * scale
    x, cov = laplace_mode(lp, mode + 4 * sd * np.array([1, -1, 1, 1, -1, 1]), h=1e-5)
    assert cov is not None
    np.testing.assert_allclose((x - mode) / sd, 0.0, atol=0.01)
    np.testing.assert_allclose(cov, COV6 * scale**2, rtol=1e-3)
    # not a maximum: the start back, no covariance
    x0 = np.full(6, 0.1)
    x, cov = laplace_mode(lambda t: -log_prob6(t), x0, h=1e-3)
    assert cov is None and np.array_equal(x, x0)


def test_laplace_moves_sample_the_target_and_stop_once_converged():
    run = run_sampler(
        log_prob6, np.zeros(6), walkers=24, steps=3000, seed=2, cov=COV6, stop_when_converged=True
    )
    assert run.short_chain is None
    assert run.chain.shape[0] < 1000  # stopped early: nearly independent proposals
    assert run.burn_in == run.chain.shape[0] // 4
    s = run.chain[run.burn_in :].reshape(-1, 6)
    sd = np.sqrt(np.diag(COV6))
    np.testing.assert_allclose(s.mean(axis=0) / sd, 0.0, atol=0.1)
    np.testing.assert_allclose(np.cov(s.T) / np.outer(sd, sd), COV6 / np.outer(sd, sd), atol=0.1)


def test_laplace_move_targets_the_posterior_not_its_proposal():
    # the proposal is off (shifted, too narrow in one direction): the Metropolis-Hastings
    # ratio still gives the target's mean and covariance
    wrong = COV6.copy()
    wrong[0, :] *= 0.5
    wrong[:, 0] *= 0.5
    x0 = 0.3 * np.sqrt(np.diag(COV6))
    run = run_sampler(
        log_prob6,
        x0,
        walkers=24,
        steps=1500,
        seed=5,
        moves=[(laplace_move(x0, wrong), 1.0)],
        cov=COV6,
    )
    s = run.chain[run.burn_in :].reshape(-1, 6)
    sd = np.sqrt(np.diag(COV6))
    np.testing.assert_allclose(s.mean(axis=0) / sd, 0.0, atol=0.12)
    np.testing.assert_allclose(np.std(s, axis=0) / sd, 1.0, atol=0.1)
