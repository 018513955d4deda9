"""Gradient-Tikhonov by preconditioned CG, lam by the discrepancy principle (ADR 0051)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse.linalg import LinearOperator, cg

from uwlab.errors import InputError, SolverError
from uwlab.restore.problem import F32, AffineOperator, Problem, RestoreResult, divergence, gradient

__all__ = ["discrepancy_search", "normal_matvec", "restore_tikhonov"]


def discrepancy_search(
    solve: Callable[[float, F32 | None], tuple[F32, float, int]],
    lam0: float,
    target: float,
    *,
    rtol: float,
    max_evals: int,
) -> tuple[F32, float, float, int, list[tuple[float, float]], bool]:
    """Find lam with chi2(lam) = target (chi2 increases with lam), Illinois on log(lam).

    Returns x, lam, chi2, iterations, history [(lam, chi2/target)], reached.
    """
    hist: list[tuple[float, float]] = []
    iters = 0
    sols: dict[float, tuple[F32, float]] = {}
    x_prev: F32 | None = None

    def f(lam: float) -> float:
        nonlocal iters, x_prev
        x, c2, it = solve(lam, x_prev)
        x_prev = x
        iters += it
        sols[lam] = (x, c2)
        hist.append((lam, c2 / target))
        return float(np.log(max(c2, 1e-300) / target))

    a = lam0
    fa = f(a)
    step = 10.0 if fa < 0 else 0.1
    b, fb = a, fa
    evals = 1
    while evals < max_evals and np.sign(fb) == np.sign(fa) and abs(fa) > np.log1p(rtol):
        a, fa = b, fb
        b = b * step
        fb = f(b)
        evals += 1
    reached = np.sign(fb) != np.sign(fa) or abs(fb) <= np.log1p(rtol)
    if reached:
        la, lb = np.log(a), np.log(b)
        side = 0
        while evals < max_evals and min(abs(fa), abs(fb)) > np.log1p(rtol):
            lc = (la * fb - lb * fa) / (fb - fa)
            c = float(np.exp(lc))
            fc = f(c)
            evals += 1
            if np.sign(fc) == np.sign(fb):
                lb, fb = lc, fc
                if side == -1:
                    fa /= 2
                side = -1
            else:
                la, fa = lc, fc
                if side == 1:
                    fb /= 2
                side = 1
    # best: the largest lam whose chi2 <= target (1 + rtol), else the smallest chi2
    ok = [lam for lam, r in hist if r <= 1 + rtol]
    best = max(ok) if ok else min(hist, key=lambda t: t[1])[0]
    x, c2 = sols[best]
    return x, best, c2, iters, hist, bool(reached)


def normal_matvec(
    op: AffineOperator, w: NDArray[np.floating], lam: float
) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """The normal-equation map of gradient-Tikhonov on flattened albedos (what CG solves).

    ``v -> (Gamma^T W Gamma + lam grad^T grad) v`` with W = diag(``w``) (H, W, C); ``v`` is
    the raveled (H*W*C,) albedo, computed in float32 like the operator, returned float64.
    Symmetric positive semi-definite.
    """
    shape = tuple(int(s) for s in op.shape)

    def mv(v: NDArray[np.float64]) -> NDArray[np.float64]:
        x = v.reshape(shape).astype(np.float32)
        out = np.asarray(op.adjoint(w * np.asarray(op.forward(x), np.float32)))
        out = out - lam * divergence(gradient(x))
        return np.asarray(out, dtype=np.float64).ravel()

    return mv


def restore_tikhonov(
    prob: Problem,
    *,
    lam: float | None = None,
    rtol_cg: float = 1e-3,
    max_iter: int = 400,
    max_evals: int = 7,
    search_rtol: float = 0.1,
) -> RestoreResult:
    """Gradient-Tikhonov by preconditioned conjugate gradients.

    Minimises ``0.5 * sum(w (Gamma x - y)^2) + 0.5 * lam * |grad x|^2`` by CG on the
    normal equations ``(Gamma^T W Gamma + lam grad^T grad) x = Gamma^T W y`` (a
    ``scipy.sparse.linalg.LinearOperator``, Jacobi preconditioner ``w diag^2 + 8 lam``).

    Parameters
    ----------
    lam : float, optional
        Regularisation weight; default: the discrepancy principle picks it
        (``chi2 = tau N`` within ``search_rtol``, Illinois iteration on ``log lam``, at
        most ``max_evals`` solves, each warm-started from the previous one).
    rtol_cg : float
        CG stopping rule: relative residual of the normal equations.
    max_iter : int
        CG iterations per solve.

    Notes
    -----
    The gradient (not the identity) is penalised, so flat regions are not pulled to 0;
    grad uses Neumann boundaries (no border artefacts). Masked pixels have w = 0 and are
    filled by the smoothness term (and set to NaN in the output).
    """
    op = prob.op
    shape = prob.y.shape
    size = int(np.prod(shape))
    b = np.asarray(op.adjoint(prob.w * prob.y), dtype=np.float64).ravel()
    wd2 = prob.w * prob.diag * prob.diag

    def solve(lam_: float, x0: F32 | None) -> tuple[F32, float, int]:
        pre = (1.0 / (wd2 + 8.0 * lam_)).astype(np.float64).ravel()
        A = LinearOperator((size, size), matvec=normal_matvec(op, prob.w, lam_), dtype=np.float64)
        M = LinearOperator((size, size), matvec=lambda v: pre * v, dtype=np.float64)
        count = [0]

        def cb(_: Any) -> None:
            count[0] += 1

        start = prob.direct() if x0 is None else x0
        sol, info = cg(
            A,
            b,
            x0=start.astype(np.float64).ravel(),
            rtol=rtol_cg,
            maxiter=max_iter,
            M=M,
            callback=cb,
        )
        x = sol.reshape(shape).astype(np.float32)
        if not np.all(np.isfinite(x)):
            raise SolverError("tikhonov: CG produced non-finite values")
        return x, prob.chi2(x), count[0]

    if lam is not None:
        if not (np.isfinite(lam) and lam >= 0):
            raise InputError(f"`lam` must be >= 0, got {lam}")
        x, c2, iters = solve(float(lam), None)
        info: dict[str, Any] = {"lam_choice": "user"}
        lam_used = float(lam)
        reached = True
    else:
        lam0 = 0.02 * float(np.median(wd2[prob.mask])) if prob.n else 1.0
        x, lam_used, c2, iters, hist, reached = discrepancy_search(
            solve, lam0, prob.target, rtol=search_rtol, max_evals=max_evals
        )
        info = {
            "lam_choice": "discrepancy",
            "target_chi2_per_n": prob.tau,
            "search": [[float(a), float(r)] for a, r in hist],
            "discrepancy_reached": reached,
        }
    return RestoreResult(
        prob.finish(x), "tikhonov", iters, c2 / max(prob.n, 1), lam_used, reached, info=info
    )
