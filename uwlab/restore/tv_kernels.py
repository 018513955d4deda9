"""Fused numba kernels of the TV primal-dual iteration (float32, parallel over rows).

Each kernel does in one pass what would take about ten numpy array operations; they
are the Chambolle-Pock updates of :func:`uwlab.restore.solvers.restore_tv` for the TV
block (forward differences with Neumann boundary, isotropic projection per channel) and
the primal step (divergence, step, clip, extrapolation). Arrays are viewed as rows of
W*C values, so the inner loops are branch-free and vectorise.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

#: LLVM fast-math flags of the hot kernels: reassociation (so that a row's sum and the
#: loops with it vectorise), contraction to FMA, reciprocal and signed-zero freedom; no
#: "nnan"/"ninf", so NaN and inf propagate as without the flags
FM = {"reassoc", "contract", "arcp", "nsz"}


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
            inv = np.float32(1.0) / max(np.float32(1.0), np.sqrt(u * u + v * v))
            px[i, m] += rf * (u * inv - px[i, m])
            py[i, m] += rf * (v * inv - py[i, m])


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
    sc: NDArray[np.float32],
    scaled: bool,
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
            a_im = at[i, m] * sc[i, m] if scaled else at[i, m]
            v = min(max(old - tau[i, m] * (a_im - muf * d), lof), hif)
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


@numba.njit(inline="always", fastmath=FM)
def _dual_q_el(
    xv: np.float32,
    gx: np.float32,
    gy: np.float32,
    px: NDArray[np.float32],
    py: NDArray[np.float32],
    p1: NDArray[np.float32],
    s: NDArray[np.float32],
    sy: NDArray[np.float32],
    out: NDArray[np.float32],
    m: int,
    af: np.float32,
    rf: np.float32,
    sf: np.float32,
) -> np.float32:
    u = px[m] + af * gx
    v = py[m] + af * gy
    inv = np.float32(1.0) / max(np.float32(1.0), np.sqrt(u * u + v * v))
    px[m] += rf * (u * inv - px[m])
    py[m] += rf * (v * inv - py[m])
    q = p1[m] + sf * (s[m] * xv - sy[m])
    out[m] = q
    return q * q


@numba.njit(parallel=True, cache=True, fastmath=FM)
def _dual_q(
    xb: NDArray[np.float32],
    px: NDArray[np.float32],
    py: NDArray[np.float32],
    a: float,
    rho: float,
    c: int,
    out: NDArray[np.float32],
    p1: NDArray[np.float32],
    s: NDArray[np.float32],
    sy: NDArray[np.float32],
    sig: float,
) -> float:
    h, n = xb.shape
    af = np.float32(a)
    rf = np.float32(rho)
    sf = np.float32(sig)
    acc = np.zeros(h)
    for i in numba.prange(h):
        # the last row has no y difference (fy = 0) and the last pixel of a row no x
        # difference (its own loop): no branch in the inner loops, which vectorise
        last = i == h - 1
        fy = np.float32(0.0) if last else np.float32(1.0)
        xr = xb[i]
        xn = xb[i] if last else xb[i + 1]
        pxr, pyr, p1r, sr, syr, outr = px[i], py[i], p1[i], s[i], sy[i], out[i]
        t = np.float32(0.0)  # a row's sum (3840 terms at 1280x800x3), summed in float64
        for m in range(n - c):
            xv = xr[m]
            t += _dual_q_el(
                xv, xr[m + c] - xv, fy * (xn[m] - xv), pxr, pyr, p1r, sr, syr, outr, m, af, rf, sf
            )
        for m in range(max(n - c, 0), n):
            xv = xr[m]
            t += _dual_q_el(
                xv, np.float32(0.0), fy * (xn[m] - xv), pxr, pyr, p1r, sr, syr, outr, m, af, rf, sf
            )
        acc[i] = t
    return float(acc.sum())


def tv_dual_and_data_q(
    xbar: NDArray[np.float32],
    p: NDArray[np.float32],
    a: float,
    rho: float,
    out: NDArray[np.float32],
    p1: NDArray[np.float32],
    s: NDArray[np.float32],
    sy: NDArray[np.float32],
    sig: float,
) -> float:
    """:func:`tv_dual_step` and :func:`data_dual_q` (with ``gx = xbar``) in one pass over
    ``xbar``: p <- the TV dual step; out <- p1 + sig (s xbar - sy); returns sum(out^2).
    The two updates are independent (the surrogate's data block is element-wise)."""
    return float(
        _dual_q(
            _rows(xbar), _rows(p[0]), _rows(p[1]), float(a), float(rho), int(xbar.shape[2]),
            _rows(out), _rows(p1), _rows(s), _rows(sy), float(sig),
        )
    )  # fmt: skip


def _rows(a: NDArray[Any]) -> NDArray[Any]:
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
    scale: NDArray[np.float32] | None = None,
) -> None:
    """xt = clip(x - tau (at - mu div p)); xbar = 2 xt - x; x <- x + rho (xt - x) in place.

    With ``scale``, ``at`` is replaced by ``scale * at`` (the surrogate's element-wise
    adjoint, fused into the pass)."""
    sc = at if scale is None else scale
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
        _rows(sc),
        scale is not None,
    )


@numba.njit(parallel=True, cache=True)
def _axpby(y: NDArray[np.float32], x: NDArray[np.float32], a: float, b: float) -> None:
    h, n = y.shape
    af, bf = np.float32(a), np.float32(b)
    for i in numba.prange(h):
        for m in range(n):
            y[i, m] = af * y[i, m] + bf * x[i, m]


def axpby(y: NDArray[np.float32], x: NDArray[np.float32], a: float, b: float) -> None:
    """y <- a y + b x in place (float32, one parallel pass)."""
    _axpby(_rows(y), _rows(x), float(a), float(b))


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


@numba.njit(parallel=True, cache=True)
def _screened(
    x: NDArray[np.float64],
    a: NDArray[np.float32],
    lam: float,
    c: int,
    out: NDArray[np.float64],
) -> None:
    h, n = x.shape
    for i in numba.prange(h):
        for m in range(n):
            v = x[i, m]
            d = 0.0
            if m >= c:
                d += v - x[i, m - c]
            if m < n - c:
                d += v - x[i, m + c]
            if i > 0:
                d += v - x[i - 1, m]
            if i < h - 1:
                d += v - x[i + 1, m]
            out[i, m] = a[i, m] * v + lam * d


def screened_matvec(
    x: NDArray[np.float64], a: NDArray[np.float32], lam: float
) -> NDArray[np.float64]:
    """a x - lam div(grad x) for x, a (H, W, C): the normal map of Tikhonov with a
    diagonal operator (a = w gamma^2), in one pass, float64 like CG's vectors."""
    out = np.empty(x.shape, dtype=np.float64)
    xx = np.ascontiguousarray(x, dtype=np.float64)
    _screened(_rows(xx), _rows(np.ascontiguousarray(a)), float(lam), int(x.shape[2]), _rows(out))
    return out


# -- preconditioned CG on the screened normal map (Tikhonov with the diagonal surrogate) --


@numba.njit(inline="always")
def _stencil(x: NDArray[np.float64], i: int, m: int, h: int, n: int, c: int) -> tuple[float, int]:
    """sum over the (up to 4) neighbours of (x_i - x_nb) and the number of neighbours."""
    v = x[i, m]
    d = 0.0
    k = 0
    if m >= c:
        d += v - x[i, m - c]
        k += 1
    if m < n - c:
        d += v - x[i, m + c]
        k += 1
    if i > 0:
        d += v - x[i - 1, m]
        k += 1
    if i < h - 1:
        d += v - x[i + 1, m]
        k += 1
    return d, k


@numba.njit(parallel=True, cache=True)
def _pcg_start(x, a, lam, c, b, inv_d, r, z, p):  # type: ignore[no-untyped-def]
    h, n = x.shape
    acc = np.zeros((h, 3))
    for i in numba.prange(h):
        rz = 0.0
        bb = 0.0
        r2 = 0.0
        for m in range(n):
            d, k = _stencil(x, i, m, h, n, c)
            aii = a[i, m] + lam * k
            inv_d[i, m] = 1.0 / aii if aii > 0 else 0.0
            rr = b[i, m] - (a[i, m] * x[i, m] + lam * d)
            r[i, m] = rr
            zz = inv_d[i, m] * rr
            z[i, m] = zz
            p[i, m] = zz
            rz += rr * zz
            bb += b[i, m] * b[i, m]
            r2 += rr * rr
        acc[i, 0] = rz
        acc[i, 1] = bb
        acc[i, 2] = r2
    return acc[:, 0].sum(), acc[:, 1].sum(), acc[:, 2].sum()


@numba.njit(parallel=True, cache=True)
def _pcg_ap(p, a, lam, c, ap):  # type: ignore[no-untyped-def]
    h, n = p.shape
    acc = np.zeros(h)
    for i in numba.prange(h):
        t = 0.0
        for m in range(n):
            d, _ = _stencil(p, i, m, h, n, c)
            v = a[i, m] * p[i, m] + lam * d
            ap[i, m] = v
            t += p[i, m] * v
        acc[i] = t
    return acc.sum()


@numba.njit(parallel=True, cache=True)
def _pcg_step(x, r, z, p, ap, inv_d, alpha):  # type: ignore[no-untyped-def]
    h, n = x.shape
    acc = np.zeros((h, 2))
    for i in numba.prange(h):
        rz = 0.0
        rr = 0.0
        for m in range(n):
            x[i, m] += alpha * p[i, m]
            ri = r[i, m] - alpha * ap[i, m]
            r[i, m] = ri
            zi = inv_d[i, m] * ri
            z[i, m] = zi
            rz += ri * zi
            rr += ri * ri
        acc[i, 0] = rz
        acc[i, 1] = rr
    return acc[:, 0].sum(), acc[:, 1].sum()


@numba.njit(parallel=True, cache=True)
def _pcg_direction(p, z, beta):  # type: ignore[no-untyped-def]
    h, n = p.shape
    for i in numba.prange(h):
        for m in range(n):
            p[i, m] = z[i, m] + beta * p[i, m]


def screened_pcg(
    a: NDArray[np.float32],
    lam: float,
    b: NDArray[np.float64],
    x0: NDArray[np.floating],
    *,
    rtol: float,
    max_iter: int,
) -> tuple[NDArray[np.float64], int, bool]:
    """Solve (diag(a) - lam div grad) x = b by Jacobi-preconditioned CG in fused passes.

    a, b, x0 (H, W, C); the exact Jacobi diagonal a + lam (number of neighbours). Stops
    when |r| <= rtol |b| (scipy's ``cg`` rule). Returns x (H, W, C) float64, the number
    of iterations and whether the rule was met. Four parallel passes per iteration, no
    temporary arrays (what scipy's ``cg`` with a ``LinearOperator`` spends most of its
    time on at megapixel sizes).
    """
    shape = b.shape
    c = int(shape[2])
    x = np.array(x0, dtype=np.float64, order="C").reshape(shape[0], -1)
    aa = _rows(np.ascontiguousarray(a, dtype=np.float32))
    bb = _rows(np.ascontiguousarray(b, dtype=np.float64))
    r, z, p, ap, inv_d = (np.empty_like(x) for _ in range(5))
    lam = float(lam)
    rz, b2, r2 = _pcg_start(x, aa, lam, c, bb, inv_d, r, z, p)
    tol2 = (rtol * rtol) * b2
    it = 0
    ok = r2 <= tol2
    while not ok and it < max_iter:
        pap = _pcg_ap(p, aa, lam, c, ap)
        if not pap > 0:
            break
        alpha = rz / pap
        rz_new, rr = _pcg_step(x, r, z, p, ap, inv_d, alpha)
        it += 1
        if rr <= tol2:
            ok = True
            break
        _pcg_direction(p, z, rz_new / rz)
        rz = rz_new
    return x.reshape(shape), it, ok
