"""Compiled inner loops of the water fit's likelihood (numba, parallel over walkers).

The sampler calls the likelihood for all walkers at once; these kernels do the
surrogate's Lagrange interpolation and the Student-t sum in one pass per walker, without
the temporaries of the array expressions and without BLAS (whose threads made the small
products of the interpolation several times slower on a busy machine). Each is the plain
loop of the array expression it replaces
(:func:`uwlab.calibrate.surrogate_table._interp_c`, ``_interp_cx``,
:meth:`uwlab.calibrate.fit_likelihood.Likelihood.log_prob`); the results agree to
rounding.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray


@nb.njit(parallel=True, cache=True)
def lagrange_c(
    table: NDArray[np.float64],
    start: NDArray[np.int64],
    weights: NDArray[np.float64],
) -> NDArray[np.float64]:  # pragma: no cover - compiled
    """(W, M, K) = sum_a weights[w, a] table[m, start[w] + a, k] (table (M, n, K))."""
    nw = start.shape[0]
    m_n, _, k_n = table.shape
    out = np.empty((nw, m_n, k_n))
    for w in nb.prange(nw):
        i0 = start[w]
        w0, w1, w2, w3 = weights[w, 0], weights[w, 1], weights[w, 2], weights[w, 3]
        for m in range(m_n):
            for k in range(k_n):
                out[w, m, k] = (
                    w0 * table[m, i0, k]
                    + w1 * table[m, i0 + 1, k]
                    + w2 * table[m, i0 + 2, k]
                    + w3 * table[m, i0 + 3, k]
                )
    return out


@nb.njit(parallel=True, cache=True)
def lagrange_cx(
    table: NDArray[np.float64],
    start_c: NDArray[np.int64],
    start_x: NDArray[np.int64],
    weights: NDArray[np.float64],
) -> NDArray[np.float64]:  # pragma: no cover - compiled
    """(W, M, K) = sum_ab weights[w, 4 a + b] table[m, start_c[w] + a, start_x[w] + b, k]
    (table (M, n_c, n_x, K))."""
    nw = start_c.shape[0]
    m_n = table.shape[0]
    k_n = table.shape[3]
    out = np.empty((nw, m_n, k_n))
    for w in nb.prange(nw):
        i0 = start_c[w]
        j0 = start_x[w]
        for m in range(m_n):
            for k in range(k_n):
                acc = 0.0
                for a in range(4):
                    for b in range(4):
                        acc += weights[w, 4 * a + b] * table[m, i0 + a, j0 + b, k]
                out[w, m, k] = acc
    return out


@nb.njit(parallel=True, cache=True)
def student_t_sum(
    mu: NDArray[np.float64],
    observed: NDArray[np.float64],
    gain: NDArray[np.float64],
    n_eff: NDArray[np.float64],
    const_var: NDArray[np.float64],
    use: NDArray[np.bool_],
    model_error: float,
    pixel_error: float,
    scale2: float,
    nu: float,
    t_norm: float,
) -> NDArray[np.float64]:  # pragma: no cover - compiled
    """(W,) sum over the used observations and channels of the Student-t log density of
    ``observed`` (M, C) given the expected DN ``mu`` (W, M, C): variance
    ``(gain max(mu, 0) / n_eff + const_var + (model_error^2 + pixel_error^2 / n_eff) mu^2)
    scale2``."""
    nw, m_n, c_n = mu.shape
    out = np.empty(nw)
    eps2 = model_error * model_error
    px2 = pixel_error * pixel_error
    half_nu1 = 0.5 * (nu + 1.0)
    for w in nb.prange(nw):
        acc = 0.0
        for m in range(m_n):
            if not use[m]:
                continue
            shot = gain[m] / n_eff[m]
            cv = const_var[m]
            rel2 = eps2 + px2 / n_eff[m]
            for c in range(c_n):
                u = mu[w, m, c]
                var = (shot * max(u, 0.0) + cv + rel2 * u * u) * scale2
                r = observed[m, c] - u
                acc += t_norm - 0.5 * math.log(var) - half_nu1 * math.log1p(r * r / (var * nu))
        out[w] = acc
    return out
