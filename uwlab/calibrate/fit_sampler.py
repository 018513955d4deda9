"""The sampler of the water fit: ``emcee.EnsembleSampler`` and its convergence diagnostics.

The walkers start around the posterior's mode: drawn from the Laplace approximation of
the posterior there (:func:`laplace_mode`: Newton steps from the optimiser's MAP to the
mode, and :func:`laplace_covariance`, a Gaussian whose covariance is the inverse Hessian
of the log posterior) when it is given, else in a small ball; the sampler is vectorised
over walkers, seeded (the initial walkers from
``numpy.random.default_rng(seed)``, emcee's moves from a ``RandomState(seed)``) and by
default mixes differential-evolution moves (:func:`default_moves`). ``moves=`` and
``backend=`` are passed through to
``emcee.EnsembleSampler``. The diagnostics are the acceptance fraction per walker and the
integrated autocorrelation time per parameter; a chain shorter than
:data:`MIN_TAU_MULTIPLE` autocorrelation times after burn-in is reported. With
``stop_when_converged`` the chain ends as soon as it passes that check (tested every
:data:`CHECK_EVERY` steps), ``steps`` being the most it runs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError

#: the chain should be at least this many autocorrelation times long
MIN_TAU_MULTIPLE = 50.0
#: spread of the initial walker ball around the start point (sampling coordinates)
INITIAL_SPREAD = 1e-3
#: steps between two convergence checks of a chain that stops when converged
CHECK_EVERY = 100
#: fewest steps before a chain may stop (the autocorrelation estimate of a shorter chain
#: is too noisy to trust)
MIN_STEPS = 400


class ShortChainWarning(UserWarning):
    """The chain is shorter than ``MIN_TAU_MULTIPLE`` integrated autocorrelation times."""


def default_moves() -> list[tuple[Any, float]]:
    """The fit's emcee moves: ``DEMove`` 80 %, ``DESnookerMove`` 20 %."""
    import emcee

    return [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]


#: degrees of freedom and widening of the multivariate-t proposal of :func:`laplace_move`
LAPLACE_DF = 5.0
LAPLACE_WIDEN = 1.2


def laplace_move(
    mean: NDArray[np.float64],
    cov: NDArray[np.float64],
    *,
    df: float = LAPLACE_DF,
    widen: float = LAPLACE_WIDEN,
) -> Any:
    """An independence Metropolis-Hastings move (``emcee.moves.MHMove``) whose proposal
    is a multivariate t (``df`` degrees of freedom) centred on ``mean`` with scale matrix
    ``widen^2 cov``: the Laplace approximation with heavier tails.

    Every walker proposes a fresh draw, accepted with the Metropolis-Hastings ratio
    ``p(y) q(x) / (p(x) q(y))``: the chain targets the exact posterior whatever the
    proposal, and where the posterior is close to its Laplace approximation nearly every
    proposal is accepted and successive steps are nearly independent (autocorrelation
    times of a few steps instead of tens for differential evolution alone).
    """
    import emcee
    from scipy.linalg import solve_triangular

    mean = np.asarray(mean, np.float64)
    chol = np.linalg.cholesky(np.asarray(cov, np.float64)) * widen
    n = mean.size

    def log_q(x: NDArray[np.float64]) -> NDArray[np.float64]:
        d = solve_triangular(chol, (x - mean).T, lower=True)
        return np.asarray(-0.5 * (df + n) * np.log1p(np.sum(d * d, axis=0) / df), np.float64)

    def proposal(
        x0: NDArray[np.float64], random: np.random.RandomState
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        k = x0.shape[0]
        z = random.standard_normal((k, n))
        u = random.chisquare(df, k)
        y = mean + (z @ chol.T) * np.sqrt(df / u)[:, None]
        return y, log_q(x0) - log_q(y)

    return emcee.moves.MHMove(proposal)


def laplace_moves(mean: NDArray[np.float64], cov: NDArray[np.float64]) -> list[tuple[Any, float]]:
    """The fit's moves with a Laplace approximation: :func:`laplace_move` 50 %,
    ``DEMove`` 40 %, ``DESnookerMove`` 10 % (differential evolution keeps the chain
    mixing where the posterior is far from Gaussian)."""
    import emcee

    return [
        (laplace_move(mean, cov), 0.5),
        (emcee.moves.DEMove(), 0.4),
        (emcee.moves.DESnookerMove(), 0.1),
    ]


@dataclass
class SamplerRun:
    """Chain and diagnostics of :func:`run_sampler`."""

    chain: NDArray[np.float64]  # (steps, walkers, n_free) sampling coordinates
    log_prob: NDArray[np.float64]  # (steps, walkers)
    burn_in: int
    acceptance: NDArray[np.float64]  # (walkers,)
    tau: NDArray[np.float64]  # (n_free,) integrated autocorrelation time after burn-in
    seconds: float  # time in the sampling loop
    short_chain: str | None = None  # the message when the chain is too short, else None


def _hessian_points(
    x0: NDArray[np.float64], h: float
) -> tuple[NDArray[np.float64], list[tuple[int, int]]]:
    n = x0.size
    eye = np.eye(n) * h
    pts = [x0]
    for i in range(n):
        pts += [x0 + eye[i], x0 - eye[i]]
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    for i, j in pairs:
        pts += [x0 + eye[i] + eye[j], x0 + eye[i] - eye[j], x0 - eye[i] + eye[j]]
        pts += [x0 - eye[i] - eye[j]]
    return np.array(pts), pairs


def laplace_fit(
    log_prob: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    x0: NDArray[np.float64],
    *,
    h: float = 1e-4,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
    """Gradient (n,), covariance (the inverse of minus the Hessian, (n, n)) and the log
    probability at ``x0`` by central differences of step ``h``: one vectorised call of
    1 + 2n + 2n(n - 1) points; None when not finite or not positive definite."""
    n = x0.size
    pts, pairs = _hessian_points(x0, h)
    v = np.asarray(log_prob(pts), np.float64)
    if not np.all(np.isfinite(v)):
        return None
    f0 = v[0]
    hess = np.empty((n, n))
    grad = np.empty(n)
    for i in range(n):
        hess[i, i] = (v[1 + 2 * i] - 2 * f0 + v[2 + 2 * i]) / h**2
        grad[i] = (v[1 + 2 * i] - v[2 + 2 * i]) / (2 * h)
    base = 1 + 2 * n
    for k, (i, j) in enumerate(pairs):
        pp, pm, mp, mm = v[base + 4 * k : base + 4 * k + 4]
        hess[i, j] = hess[j, i] = (pp - pm - mp + mm) / (4 * h**2)
    try:
        cov = np.linalg.inv(-hess)
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return None
    return grad, np.asarray(0.5 * (cov + cov.T), np.float64), np.asarray(f0, np.float64)


def laplace_covariance(
    log_prob: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    x0: NDArray[np.float64],
    *,
    h: float = 1e-4,
) -> NDArray[np.float64] | None:
    """Covariance of the Laplace approximation at ``x0``: the inverse of minus the Hessian
    of ``log_prob`` by central differences of step ``h`` (one vectorised call of
    1 + 2n + 2n(n - 1) points); None when it is not finite or not positive definite."""
    out = laplace_fit(log_prob, x0, h=h)
    return None if out is None else out[1]


#: Newton steps of :func:`laplace_mode` at most, and the step (in posterior standard
#: deviations, Mahalanobis) below which it stops
NEWTON_STEPS = 6
NEWTON_TOL = 0.05


def laplace_mode(
    log_prob: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    x0: NDArray[np.float64],
    *,
    h: float = 1e-4,
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """The mode of the posterior and the Laplace covariance there, by Newton steps from
    ``x0`` (the optimiser's MAP) with the central-difference gradient and Hessian of
    :func:`laplace_fit`: ``x <- x + cov grad`` while the log probability rises, until the
    step is under :data:`NEWTON_TOL` standard deviations (at most :data:`NEWTON_STEPS`).

    An optimiser with a finite-difference gradient and a tolerance relative to the log
    probability (tens of thousands here) can stop several posterior standard deviations
    short of a posterior this narrow; a proposal centred there is accepted rarely and the
    chain's autocorrelation time grows tenfold. (x0, None) when the Hessian at x0 is not
    usable."""
    x = np.asarray(x0, np.float64).copy()
    fit = laplace_fit(log_prob, x, h=h)
    if fit is None:
        return x, None
    grad, cov, f0 = fit
    for _ in range(NEWTON_STEPS):
        step = cov @ grad
        size = math.sqrt(max(float(step @ grad), 0.0))  # Mahalanobis length of the step
        if size < NEWTON_TOL:
            break
        nxt = laplace_fit(log_prob, x + step, h=h)
        if nxt is None or not nxt[2] > f0:
            break
        x = x + step
        grad, cov, f0 = nxt
    return x, cov


def initial_walkers(
    log_prob: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    x0: NDArray[np.float64],
    walkers: int,
    seed: int | None,
    cov: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(walkers, n) positions with finite log probability (redrawn up to 100 times), and
    their log probabilities: drawn from N(x0, cov), or without ``cov`` in a ball of
    :data:`INITIAL_SPREAD` around ``x0``."""
    ndim = x0.size
    rng = np.random.default_rng(seed)
    if cov is None:
        chol = np.eye(ndim) * INITIAL_SPREAD
    else:
        chol = np.linalg.cholesky(np.asarray(cov, np.float64))

    def draw(k: int) -> NDArray[np.float64]:
        return np.asarray(x0[None, :] + rng.standard_normal((k, ndim)) @ chol.T, np.float64)

    p0 = draw(walkers)
    lp0 = log_prob(p0)
    for _ in range(100):
        bad = ~np.isfinite(lp0)
        if not np.any(bad):
            break
        p0[bad] = draw(int(bad.sum()))
        lp0[bad] = log_prob(p0[bad])
    return p0, lp0


def convergence(chain: NDArray[np.float64], burn_in: int) -> tuple[NDArray[np.float64], str | None]:
    """Integrated autocorrelation time (n_free,) after ``burn_in`` and, when the chain is
    shorter than :data:`MIN_TAU_MULTIPLE` of them (or tau is not finite), the message."""
    import logging

    import emcee

    steps = chain.shape[0]
    # emcee logs its own short-chain text ("N/50 = ...; tau: [...]") through the logging
    # module, which reaches stderr; the fit reports the same finding in its own words
    elog = logging.getLogger("emcee.autocorr")
    held = logging.Handler()
    held.emit = lambda record: None  # type: ignore[method-assign]
    old_prop = elog.propagate
    elog.addHandler(held)
    elog.propagate = False
    try:
        tau = np.asarray(emcee.autocorr.integrated_time(chain[burn_in:], quiet=True), np.float64)
    finally:
        elog.removeHandler(held)
        elog.propagate = old_prop
    n_eff_steps = steps - burn_in
    msg = None
    if np.any(~np.isfinite(tau)) or n_eff_steps < MIN_TAU_MULTIPLE * float(np.nanmax(tau)):
        msg = (
            f"chain of {n_eff_steps} steps after burn-in is shorter than {MIN_TAU_MULTIPLE:g} "
            f"autocorrelation times (max tau {float(np.nanmax(tau)):.1f}); run more --steps"
        )
    return tau, msg


def run_sampler(
    log_prob: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    x0: NDArray[np.float64],
    *,
    walkers: int,
    steps: int,
    seed: int | None,
    burn_in: int | None = None,
    moves: Any = None,
    backend: Any = None,
    progress: Callable[[int, int], None] | None = None,
    cov: NDArray[np.float64] | None = None,
    stop_when_converged: bool = False,
) -> SamplerRun:
    """Sample ``log_prob`` (vectorised: (W, n) -> (W,)) with emcee from a ball around ``x0``.

    Parameters
    ----------
    log_prob : callable
        Log posterior of (W, n) sampling coordinates.
    x0 : (n,) ndarray
        Start (the maximum a posteriori point).
    walkers, steps : int
    seed : int or None
        Seeds the initial ball and emcee's random state; the same seed gives the same chain.
    burn_in : int, optional
        Steps discarded for the diagnostics and the samples (default ``steps // 4``).
    moves, backend : optional
        Passed to ``emcee.EnsembleSampler`` (``moves`` default: :func:`default_moves`;
        ``backend`` default: emcee's in-memory backend).
    progress : callable (i, steps), optional
        Called every 50 steps and at the last.
    cov : (n, n) ndarray, optional
        Covariance of the initial walkers around ``x0`` (the Laplace approximation,
        :func:`laplace_covariance`); default a ball of :data:`INITIAL_SPREAD`. With it
        the default moves are :func:`laplace_moves`.
    stop_when_converged : bool
        End the chain once it passes the :data:`MIN_TAU_MULTIPLE` check (burn-in the
        same fraction of the steps run as ``burn_in`` of ``steps``), tested every
        :data:`CHECK_EVERY` steps from :data:`MIN_STEPS` on; ``steps`` is then the most.
    """
    import emcee

    burn_frac = 0.25 if burn_in is None else int(burn_in) / max(steps, 1)
    if not 0 <= burn_frac < 1:
        raise InputError(f"`burn_in` must be in [0, steps), got {burn_in}")
    p0, lp0 = initial_walkers(log_prob, x0, walkers, seed, cov)
    sampler = emcee.EnsembleSampler(
        walkers,
        x0.size,
        log_prob,
        vectorize=True,
        moves=(default_moves() if cov is None else laplace_moves(x0, cov))
        if moves is None
        else moves,
        backend=backend,
    )
    rstate = np.random.RandomState(None if seed is None else int(seed) % (2**32)).get_state()
    sampler.random_state = rstate
    state = emcee.State(p0, log_prob=lp0, random_state=rstate)
    t1 = time.perf_counter()
    ran = steps
    for i, _ in enumerate(sampler.sample(state, iterations=steps, skip_initial_state_check=True)):
        if progress is not None and (i % 50 == 0 or i == steps - 1):
            progress(i + 1, steps)
        n = i + 1
        if stop_when_converged and n < steps and n >= MIN_STEPS and n % CHECK_EVERY == 0:
            part = sampler.get_chain()
            if convergence(part, int(n * burn_frac))[1] is None:
                ran = n
                if progress is not None:
                    progress(n, n)
                break
    seconds = time.perf_counter() - t1
    chain = sampler.get_chain()
    lp = sampler.get_log_prob()
    burn = ran // 4 if burn_in is None else (int(burn_in) if ran == steps else int(ran * burn_frac))
    if not 0 <= burn < ran:
        raise InputError(f"`burn_in` must be in [0, steps), got {burn}")
    tau, msg = convergence(chain, burn)
    return SamplerRun(
        chain=chain,
        log_prob=lp,
        burn_in=burn,
        acceptance=np.asarray(sampler.acceptance_fraction, np.float64),
        tau=tau,
        seconds=seconds,
        short_chain=msg,
    )
