"""Total variation by diagonally preconditioned Chambolle-Pock (ADR 0050, 0054)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError, SolverError
from uwlab.restore import tv_kernels
from uwlab.restore.problem import Problem, RestoreResult, fill_masked

__all__ = ["restore_tv"]


def restore_tv(
    prob: Problem,
    *,
    lam: float | None = None,
    max_iter: int = 200,
    tol: float = 1e-3,
    balance: float = 0.02,
    relax: float = 1.9,
    stall: float = 0.3,
    x0: NDArray[np.floating] | None = None,
) -> RestoreResult:
    """Total variation by the (diagonally preconditioned) Chambolle-Pock primal-dual method.

    Without ``lam`` it solves the *constrained* form (Morozov's discrepancy principle
    built in, one solve)::

        min TV(x)  s.t.  sum(w (Gamma x - y)^2) <= tau N,  clip[0] <= x <= clip[1]

    and with ``lam`` the penalised form ``0.5 sum(w (Gamma x - y)^2) + lam TV(x)``.
    TV is isotropic per channel with Neumann forward differences.

    Parameters
    ----------
    lam : float, optional
        TV weight of the penalised form.
    max_iter : int
        Iteration cap.
    tol : float
        Stopping rule: mean relative change ``|x_k - x_{k-10}| / (10 |x_k|) < tol`` and,
        for the constrained form, ``chi2 <= tau N (1 + 10 tol)`` (checked every 10 steps).
    balance : float
        Scales the TV block against the data block (changes only the convergence speed of
        the constrained form).
    stall : float
        Also stop (``converged = False``) when the change falls below ``stall * tol``
        while the residual stays above the target: the discrepancy cannot be met, which
        happens when the image holds light the model does not (multiple scattering).
    relax : float
        Over-relaxation in (0, 2) of the primal-dual step (Chambolle & Pock 2016); 1.9
        needs about 40 % fewer iterations than 1.
    x0 : (H, W, C) ndarray, optional
        Starting albedo (default: the direct estimate, clipped).

    Notes
    -----
    K = [S Gamma; mu grad] with S = sqrt(w). Gamma >= 0 element-wise, so the row sums
    S Gamma 1 and column sums Gamma^T S 1 give valid steps: tau_j = 1 / (Gamma^T s + 4 mu)_j,
    sigma_data = 1 / max(S Gamma 1) (a scalar, so that the prox of the ball is a
    projection), sigma_tv = 1 / (2 mu). The box constraint is the primal prox (a clip).
    """
    op = prob.op
    lo, hi = prob.clip
    s = np.sqrt(prob.w).astype(np.float32)
    sy = s * prob.y
    ones = np.ones(prob.y.shape, dtype=np.float32)
    gamma1 = np.asarray(op.forward(ones), dtype=np.float32)
    row = s * gamma1
    col = np.asarray(op.adjoint(s), dtype=np.float32)
    med = float(np.median(col[prob.mask])) if prob.n else 1.0
    if lam is None:
        mu = balance * med / 4.0
    else:
        if not (np.isfinite(lam) and lam > 0):
            raise InputError(f"`lam` must be > 0, got {lam}")
        mu = float(lam)
    if not 0.0 < relax < 2.0:
        raise InputError(f"`relax` must be in (0, 2), got {relax}")
    tau_p = (1.0 / (col + 4.0 * mu)).astype(np.float32)
    sig_d = 1.0 / max(float(row.max()), 1e-30)
    sig_t = 1.0 / (2.0 * mu)
    eps = float(np.sqrt(prob.target))
    if x0 is None:
        # (g - b) / (Gamma 1): the direct estimate with the blur's flux accounted for
        x = np.zeros_like(prob.y)
        np.divide(prob.y, gamma1, out=x, where=prob.mask & (gamma1 > 0))
        x = np.clip(fill_masked(x, prob.mask), lo, hi).astype(np.float32)
    else:
        x = np.clip(np.asarray(x0, dtype=np.float32), lo, hi)
    x = np.ascontiguousarray(x, dtype=np.float32)
    xbar = x.copy()
    p1 = np.zeros_like(x)
    p2 = np.zeros((2,) + x.shape, dtype=np.float32)
    x_check = x.copy()
    converged = False
    it = 0
    c2 = float("nan")
    q = np.empty_like(x)
    changes: list[float] = []
    for k in range(1, max_iter + 1):
        it = k
        # primal step (prox of the box = clip), extrapolation and over-relaxation
        at = np.ascontiguousarray(op.adjoint(s * p1), dtype=np.float32)
        tv_kernels.tv_primal_step(x, xbar, at, p2, mu, tau_p, lo, hi, relax)
        # data dual: q = p1 + sig (S Gamma xbar - S y), then the prox of F*
        gx = np.ascontiguousarray(op.forward(xbar), dtype=np.float32)
        q2 = tv_kernels.data_dual_q(q, p1, s, gx, sy, sig_d)
        if lam is None:  # q - sig proj_ball(q / sig): shrink q by the ball radius
            nz = float(np.sqrt(q2)) / sig_d
            shrink = 1.0 - eps / nz if nz > eps else 0.0
        else:
            shrink = 1.0 / (1.0 + sig_d)
        p1 *= np.float32(1.0 - relax)
        p1 += np.float32(relax * shrink) * q
        tv_kernels.tv_dual_step(xbar, p2, sig_t * mu, relax)
        if k % 10 == 0:
            dx = float(np.linalg.norm((x - x_check)[prob.mask]))
            nx = float(np.linalg.norm(x[prob.mask])) + 1e-30
            x_check = x.copy()
            if not np.isfinite(dx):
                raise SolverError("tv: Chambolle-Pock produced non-finite values")
            change = dx / (10.0 * nx)
            changes.append(change)
            if change < tol:
                c2 = prob.chi2(x)
                if lam is not None or c2 <= prob.target * (1.0 + 10.0 * tol):
                    converged = True
                    break
                if change < stall * tol:
                    break  # stationary but the discrepancy cannot be met (model mismatch)
    c2 = prob.chi2(x)
    info = {
        "form": "constrained" if lam is None else "penalised",
        "relative_change": changes[-1] if changes else None,
        "target_chi2_per_n": prob.tau,
        "mu": mu,
        "sigma_data": sig_d,
    }
    return RestoreResult(prob.finish(x), "tv", it, c2 / max(prob.n, 1), lam, converged, info=info)
