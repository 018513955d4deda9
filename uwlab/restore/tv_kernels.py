"""Fused numba kernels of the TV primal-dual iteration (float32, parallel over rows).

Each kernel does in one pass what would take about ten numpy array operations; they
are the Chambolle-Pock updates of :func:`uwlab.restore.solvers.restore_tv` for the TV
block (forward differences with Neumann boundary, isotropic projection per channel) and
the primal step (divergence, step, clip, extrapolation). Arrays are viewed as rows of
W*C values, so the inner loops are branch-free and vectorise.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(parallel=True, cache=True)
def _dual(
    xb: NDArray[np.float32],
    px: NDArray[np.float32],
    py: NDArray[np.float32],
    a: float,
    rho: float,
    c: int,
) -> None:
    h, n = xb.shape
    af = np.float32(a)
    rf = np.float32(rho)
    for i in numba.prange(h):
        last = i == h - 1
        for m in range(n):
            gx = xb[i, m + c] - xb[i, m] if m < n - c else np.float32(0.0)
            gy = np.float32(0.0) if last else xb[i + 1, m] - xb[i, m]
            u = px[i, m] + af * gx
            v = py[i, m] + af * gy
            nn = max(np.float32(1.0), np.sqrt(u * u + v * v))
            px[i, m] += rf * (u / nn - px[i, m])
            py[i, m] += rf * (v / nn - py[i, m])


@numba.njit(parallel=True, cache=True)
def _primal(
    x: NDArray[np.float32],
    xb: NDArray[np.float32],
    at: NDArray[np.float32],
    px: NDArray[np.float32],
    py: NDArray[np.float32],
    mu: float,
    tau: NDArray[np.float32],
    lo: float,
    hi: float,
    rho: float,
    c: int,
) -> None:
    h, n = x.shape
    muf, lof, hif, rf = np.float32(mu), np.float32(lo), np.float32(hi), np.float32(rho)
    for i in numba.prange(h):
        for m in range(n):
            d = np.float32(0.0)
            if m < n - c:
                d += px[i, m]
            if m >= c:
                d -= px[i, m - c]
            if i < h - 1:
                d += py[i, m]
            if i > 0:
                d -= py[i - 1, m]
            old = x[i, m]
            v = min(max(old - tau[i, m] * (at[i, m] - muf * d), lof), hif)
            x[i, m] = old + rf * (v - old)
            xb[i, m] = np.float32(2.0) * v - old


@numba.njit(parallel=True, cache=True)
def _q(
    out: NDArray[np.float32],
    p1: NDArray[np.float32],
    s: NDArray[np.float32],
    gx: NDArray[np.float32],
    sy: NDArray[np.float32],
    sig: float,
) -> float:
    h, n = p1.shape
    acc = np.zeros(h)
    sf = np.float32(sig)
    for i in numba.prange(h):
        t = 0.0
        for m in range(n):
            q = p1[i, m] + sf * (s[i, m] * gx[i, m] - sy[i, m])
            out[i, m] = q
            t += q * q
        acc[i] = t
    return float(acc.sum())


def _rows(a: NDArray[np.float32]) -> NDArray[np.float32]:
    return a.reshape(a.shape[0], -1)


def tv_dual_step(
    xbar: NDArray[np.float32], p: NDArray[np.float32], a: float, rho: float = 1.0
) -> None:
    """p <- p + rho (proj_{|.|<=1}(p + a grad(xbar)) - p) in place.

    xbar (H, W, C), p (2, H, W, C); rho is the over-relaxation (1 = plain step).
    """
    _dual(_rows(xbar), _rows(p[0]), _rows(p[1]), float(a), float(rho), int(xbar.shape[2]))


def tv_primal_step(
    x: NDArray[np.float32],
    xbar: NDArray[np.float32],
    at: NDArray[np.float32],
    p: NDArray[np.float32],
    mu: float,
    tau: NDArray[np.float32],
    lo: float,
    hi: float,
    rho: float = 1.0,
) -> None:
    """xt = clip(x - tau (at - mu div p)); xbar = 2 xt - x; x <- x + rho (xt - x) in place."""
    _primal(
        _rows(x),
        _rows(xbar),
        _rows(at),
        _rows(p[0]),
        _rows(p[1]),
        float(mu),
        _rows(tau),
        float(lo),
        float(hi),
        float(rho),
        int(x.shape[2]),
    )


def data_dual_q(
    out: NDArray[np.float32],
    p1: NDArray[np.float32],
    s: NDArray[np.float32],
    gx: NDArray[np.float32],
    sy: NDArray[np.float32],
    sig: float,
) -> float:
    """out <- p1 + sig (s gx - sy); returns sum(out^2)."""
    return float(_q(_rows(out), _rows(p1), _rows(s), _rows(gx), _rows(sy), float(sig)))
