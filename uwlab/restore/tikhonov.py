"""Gradient-Tikhonov by preconditioned CG, lam by the discrepancy principle (ADR 0051)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse.linalg import LinearOperator, cg

from uwlab.errors import InputError, SolverError
from uwlab.restore import tv_kernels
from uwlab.restore.problem import (
    F32,
    AffineOperator,
    Problem,
    RestoreResult,
    divergence,
    fill_masked,
    gradient,
)

__all__ = ["DiagonalSurrogate", "discrepancy_search", "normal_matvec", "restore_tikhonov"]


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
    if isinstance(op, DiagonalSurrogate):  # one fused pass, no operator application
        a = (w * op.gamma1 * op.gamma1).astype(np.float32)

        def mv_diag(v: NDArray[np.float64]) -> NDArray[np.float64]:
            return tv_kernels.screened_matvec(v.reshape(shape), a, lam).ravel()

        return mv_diag

    def mv(v: NDArray[np.float64]) -> NDArray[np.float64]:
        x = v.reshape(shape).astype(np.float32)
        out = np.asarray(op.adjoint(w * np.asarray(op.forward(x), np.float32)))
        out = out - lam * divergence(gradient(x))
        return np.asarray(out, dtype=np.float64).ravel()

    return mv


class DiagonalSurrogate:
    """Gamma~ = diag(Gamma 1): the operator as it acts on locally constant albedo (ADR 0055).

    Forward and adjoint are the same element-wise product; ``offset`` and ``valid`` are
    those of the true operator.
    """

    def __init__(self, gamma1: F32, base: AffineOperator):
        self.gamma1 = gamma1
        h, w, c = (int(s) for s in gamma1.shape)
        self.shape = (h, w, c)
        self.diagonal = gamma1
        self.unit_response = gamma1
        self.offset = base.offset
        self.valid = base.valid

    def forward(self, x: NDArray[np.floating]) -> F32:
        return self.gamma1 * np.asarray(x, dtype=np.float32)

    def adjoint(self, y: NDArray[np.floating]) -> F32:
        return self.gamma1 * np.asarray(y, dtype=np.float32)


def restore_tikhonov(
    prob: Problem,
    *,
    lam: float | None = None,
    rtol_cg: float = 3e-4,
    max_iter: int = 400,
    max_evals: int = 7,
    search_rtol: float = 0.1,
    surrogate: bool = True,
    max_outer: int = 8,
    outer_tol: float = 2e-3,
    relax: bool = True,
    final_tol: float = 5e-3,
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
        CG stopping rule: relative residual of the normal equations. Default 3e-4 (ADR
        0058): at 1e-3 a solve warm-started from a nearby lam could stop after 0 CG
        iterations, returning the previous lam's albedo, and the discrepancy search then
        took 10 solves instead of 5 at 1280x800.
    max_iter : int
        CG iterations per solve.
    surrogate : bool
        Default: solve with the diagonal surrogate diag(Gamma 1) (:class:`DiagonalSurrogate`,
        the normal equations cost no operator application) and correct its defect
        ``(Gamma - diag(Gamma 1)) x`` by an outer fixed-point iteration, one true forward
        per outer step; the discrepancy search runs on each surrogate problem, warm-started
        from the previous step's lam and albedo (ADR 0055). The fixed point meets the
        discrepancy with the true operator. False: CG on the true normal equations (the
        pre-issue-12 algorithm; every CG step is a forward and an adjoint).
    max_outer, outer_tol : int, float
        Outer steps at most, and their stopping rule: relative change of the albedo
        between two steps below ``outer_tol``.
    relax : bool
        Extrapolate the outer steps by the observed ratio r of successive steps,
        x <- x + (T(x) - x) / (1 - r) (Aitken; r capped at 0.5): the fixed-point map
        contracts every albedo mode by the blur's share of its radiance, with one sign
        (ADR 0057). False: plain fixed-point steps (ADR 0055).
    final_tol : float
        Stop without another true forward when an outer step changes the albedo by less
        than ``final_tol`` (relative); the reported chi2 is then the surrogate problem's,
        whose defect is that of the previous albedo (info ``chi2`` = "linearised").
        0: always end on a true forward. Default 5e-3.

    Notes
    -----
    The gradient (not the identity) is penalised, so flat regions are not pulled to 0;
    grad uses Neumann boundaries (no border artefacts). Masked pixels have w = 0 and are
    filled by the smoothness term (and set to NaN in the output).
    """
    if lam is not None and not (np.isfinite(lam) and lam >= 0):
        raise InputError(f"`lam` must be >= 0, got {lam}")
    opts: dict[str, Any] = dict(
        rtol_cg=rtol_cg, max_iter=max_iter, max_evals=max_evals, search_rtol=search_rtol
    )
    if not surrogate:
        x, lam_used, c2, iters, info0, reached = _solve(prob, lam, None, None, **opts)
        info0["surrogate"] = False
        return RestoreResult(
            prob.finish(x), "tikhonov", iters, c2 / max(prob.n, 1), lam_used, reached, info=info0
        )
    op = prob.op
    g1 = prob.unit_response()
    sur = DiagonalSurrogate(g1, op)
    x = fill_masked(prob.direct_unit(), prob.mask)
    lam_k: float | None = lam
    iters = 0
    applications = 0
    steps: list[float] = []
    reached = True
    info: dict[str, Any] = {}
    c2 = float("nan")
    step_prev: F32 | None = None
    omega = 1.0
    chi2_kind = "true"
    final = False
    for outer in range(max_outer + 1):
        gx = np.asarray(op.forward(x), dtype=np.float32)
        applications += 1
        c2 = prob.chi2(x, gx)
        chi2_kind = "true"
        if outer == max_outer or (steps and steps[-1] < outer_tol):
            break
        y_k = np.where(prob.mask, prob.y - (gx - g1 * x), 0.0).astype(np.float32)
        sub = replace(prob, op=sur, y=y_k, diag=g1, _gamma1=g1)
        x_new, lam_new, c2_sub, it, info, reached = _solve(sub, lam, x, lam_k, **opts)
        iters += it
        lam_k = lam_new if lam is None else lam
        step = x_new - x
        num = float(np.linalg.norm(step[prob.mask]))
        steps.append(num / (float(np.linalg.norm(x_new[prob.mask])) + 1e-30))
        if num == 0.0 and np.array_equal(x_new, x):
            break  # a fixed point to CG's tolerance: the forward of x is already done
        if steps[-1] < final_tol:
            # the next true forward would move x by less than final_tol (relative): keep
            # x_new and report the surrogate problem's chi2 (its defect is that of the
            # previous x, so the difference is the defect of a change below final_tol)
            x, c2, chi2_kind = x_new, c2_sub, "linearised"
            final = True
            break
        if relax and step_prev is not None:
            # the outer map contracts every mode by the blur's share of its radiance, with
            # one sign: extrapolate by the observed ratio of successive steps (Aitken)
            ratio = num / max(float(np.linalg.norm(step_prev[prob.mask])), 1e-30)
            omega = 1.0 / (1.0 - min(ratio, 0.5)) if ratio < 1.0 else 1.0
        step_prev = step
        x = x + np.float32(omega) * step if omega != 1.0 else x_new
    info["surrogate"] = True
    info["outer_changes"] = steps
    info["outer_relaxation"] = omega
    info["chi2"] = chi2_kind
    info["surrogate"] = True
    info["outer_changes"] = steps
    info["operator_applications"] = applications
    lam_final = float(lam_k) if lam_k is not None else None
    converged = reached and bool(steps) and (final or steps[-1] < outer_tol)
    return RestoreResult(
        prob.finish(x), "tikhonov", iters, c2 / max(prob.n, 1), lam_final, converged, info=info
    )


def _solve(
    prob: Problem,
    lam: float | None,
    x_start: F32 | None,
    lam_start: float | None,
    *,
    rtol_cg: float,
    max_iter: int,
    max_evals: int,
    search_rtol: float,
) -> tuple[F32, float, float, int, dict[str, Any], bool]:
    """CG on ``prob``'s normal equations, lam given or by the discrepancy search.

    Returns x (unclipped), lam, chi2, CG iterations, info, discrepancy reached.
    """
    op = prob.op
    shape = prob.y.shape
    size = int(np.prod(shape))
    b = np.asarray(op.adjoint(prob.w * prob.y), dtype=np.float64).ravel()
    wd2 = prob.w * prob.diag * prob.diag

    a_sur = None
    if isinstance(op, DiagonalSurrogate):
        a_sur = (prob.w * op.gamma1 * op.gamma1).astype(np.float32)

    def solve(lam_: float, x0: F32 | None) -> tuple[F32, float, int]:
        if x0 is not None:
            start = x0
        else:
            start = prob.direct() if x_start is None else x_start
        if a_sur is not None:  # the screened normal map: fused PCG, no operator
            sol64, n_it, _ = tv_kernels.screened_pcg(
                a_sur, lam_, b.reshape(shape), start, rtol=rtol_cg, max_iter=max_iter
            )
            x = sol64.astype(np.float32)
            if not np.all(np.isfinite(x)):
                raise SolverError("tikhonov: CG produced non-finite values")
            return x, prob.chi2(x), n_it
        pre = (1.0 / (wd2 + 8.0 * lam_)).astype(np.float64).ravel()
        A = LinearOperator((size, size), matvec=normal_matvec(op, prob.w, lam_), dtype=np.float64)
        M = LinearOperator((size, size), matvec=lambda v: pre * v, dtype=np.float64)
        count = [0]

        def cb(_: Any) -> None:
            count[0] += 1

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
        x, c2, iters = solve(float(lam), None)
        return x, float(lam), c2, iters, {"lam_choice": "user"}, True
    if lam_start is None:
        lam0 = 0.02 * float(np.median(wd2[prob.mask])) if prob.n else 1.0
    else:
        lam0 = lam_start
    x, lam_used, c2, iters, hist, reached = discrepancy_search(
        solve, lam0, prob.target, rtol=search_rtol, max_evals=max_evals
    )
    info = {
        "lam_choice": "discrepancy",
        "target_chi2_per_n": prob.tau,
        "search": [[float(a), float(r)] for a, r in hist],
        "discrepancy_reached": reached,
    }
    return x, lam_used, c2, iters, info, reached
