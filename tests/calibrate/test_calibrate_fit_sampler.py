"""The water fit's sampler on a Gaussian posterior: seeding, and emcee's moves and backend."""

from __future__ import annotations

import doctest

import emcee
import numpy as np
import pytest

import uwlab.calibrate.water_fit
from uwlab.calibrate.fit_sampler import convergence, run_sampler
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
