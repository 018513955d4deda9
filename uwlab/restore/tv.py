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
    tol: float | None = None,
    balance: float = 0.02,
    relax: float = 1.9,
    stall: float = 0.3,
    x0: NDArray[np.floating] | None = None,
    surrogate: bool = True,
    refresh: int = 40,
    start_defect: bool = True,
    final_tol: float = 5e-3,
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
    tol : float, optional
        Stopping rule: mean relative change ``|x_k - x_{k-10}| / (10 |x_k|) < tol`` and,
        for the constrained form, ``chi2 <= tau N (1 + 10 tol)`` (checked every 10 steps).
        Default 3e-4 with the surrogate (its steps are cheap), 1e-3 without.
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
        Starting albedo (default: the direct estimate (g - b) / (Gamma 1), clipped).
    surrogate : bool
        Iterate with the diagonal surrogate diag(Gamma 1) and correct its defect
        (Gamma - diag(Gamma 1)) x with one true forward every ``refresh`` steps (default, ADR
        0055: about 20 times fewer operator applications); False: the true operator in
        every step (forward and adjoint, the pre-issue-12 algorithm).
    refresh : int
        Steps between the surrogate's true forwards (a multiple of 10; default 40, ADR
        0057). The convergence test in between uses the linearised chi2, and a stop is
        confirmed by a true forward, so the result meets the discrepancy with the true
        operator, unless ``final_tol`` allows it without.
    start_defect : bool
        Correct the surrogate's defect from the first step (one true forward of the
        start); False starts with no defect until the first refresh (measured: more
        steps and forwards, kept for comparison).
    final_tol : float
        A stop the linearised chi2 allows needs no confirming forward when x moved by
        less than ``final_tol`` (relative) since the last refresh: the true chi2 then
        differs from the linearised one by the defect of that change (info ``chi2`` says
        "linearised"). 0: always confirm (the ADR 0056 rule). Default 5e-3.

    Notes
    -----
    K = [S Gamma; mu grad] with S = sqrt(w). Gamma >= 0 element-wise, so the row sums
    S Gamma 1 and column sums Gamma^T S 1 give valid steps: tau_j = 1 / (Gamma^T s + 4 mu)_j,
    sigma_data = 1 / max(S Gamma 1) (a scalar, so that the prox of the ball is a
    projection), sigma_tv = 1 / (2 mu). The box constraint is the primal prox (a clip).
    """
    op = prob.op
    lo, hi = prob.clip
    if tol is None:
        tol = 3e-4 if surrogate else 1e-3
    s = np.sqrt(prob.w).astype(np.float32)
    sy = s * prob.y
    gamma1 = prob.unit_response()
    row = s * gamma1
    col = gamma1 * s if surrogate else np.asarray(op.adjoint(s), dtype=np.float32)
    med = float(np.median(col[prob.mask])) if prob.n else 1.0
    if lam is None:
        mu = balance * med / 4.0
    else:
        if not (np.isfinite(lam) and lam > 0):
            raise InputError(f"`lam` must be > 0, got {lam}")
        mu = float(lam)
    if refresh < CHECK or refresh % CHECK:
        raise InputError(f"`refresh` must be a positive multiple of {CHECK}, got {refresh}")
    if not 0.0 < relax < 2.0:
        raise InputError(f"`relax` must be in (0, 2), got {relax}")
    tau_p = (1.0 / (col + 4.0 * mu)).astype(np.float32)
    sig_d = 1.0 / max(float(row.max()), 1e-30)
    sig_t = 1.0 / (2.0 * mu)
    eps = float(np.sqrt(prob.target))
    if x0 is None:
        # (g - b) / (Gamma 1): the direct estimate with the blur's flux accounted for
        x = np.clip(fill_masked(prob.direct_unit(), prob.mask), lo, hi).astype(np.float32)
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
    applications = 0
    s_g1 = np.ascontiguousarray(s * gamma1, dtype=np.float32)
    x_ref = x
    gx_ref = gamma1 * x  # with start_defect=False: no defect until the first refresh
    k_ref = 1 if start_defect else 0  # 0: a stall never counts on the zero defect
    chi2_kind = "true"
    for k in range(1, max_iter + 1):
        if surrogate and k % CHECK == 1:
            # defect correction: the data seen by the diagonal surrogate diag(Gamma 1) is
            # y - (Gamma - diag(Gamma 1)) x, refreshed with one true forward every
            # ``refresh`` steps. Between refreshes the convergence test takes chi2 of the
            # linearised model Gamma x_ref + Gamma 1 (x - x_ref); a stop it allows is
            # confirmed by a true forward (which also refreshes the defect)
            fresh = (k == 1 and start_defect) or (k > 1 and (k - 1) % refresh == 0)
            if not fresh and k > 1:
                c2 = prob.chi2(x, gx_ref + gamma1 * (x - x_ref))
                fresh = _stop(changes, tol, stall, c2, prob.target, lam is None)
                if (
                    fresh
                    and _met(c2, prob.target, tol, lam is None)
                    and final_tol > 0
                    and k_ref > 0
                ):
                    moved = float(np.linalg.norm((x - x_ref)[prob.mask]))
                    if moved < final_tol * (float(np.linalg.norm(x[prob.mask])) + 1e-30):
                        # the defect's change since its refresh is that of a change below
                        # final_tol: the linearised chi2 stands for the true one
                        converged, chi2_kind = True, "linearised"
                        break
            if fresh:
                gx_true = np.asarray(op.forward(x), dtype=np.float32)
                applications += 1
                if k > 1:
                    c2 = prob.chi2(x, gx_true)
                    met = _met(c2, prob.target, tol, lam is None)
                    # a stall counts only under a defect refreshed at the previous check:
                    # otherwise x may have settled on the stale surrogate problem
                    if _stop(changes, tol, stall, c2, prob.target, lam is None) and (
                        met or k - k_ref == CHECK
                    ):
                        converged = met
                        break
                x_ref, gx_ref, k_ref = x.copy(), gx_true, k
                sy = s * (prob.y - (gx_true - gamma1 * x))
        it = k
        # primal step (prox of the box = clip), extrapolation and over-relaxation
        if surrogate:  # the adjoint S Gamma~ p1 = (S Gamma 1) p1, fused into the step
            tv_kernels.tv_primal_step(x, xbar, p1, p2, mu, tau_p, lo, hi, relax, scale=s_g1)
        else:
            at = np.ascontiguousarray(op.adjoint(s * p1), dtype=np.float32)
            applications += 1
            tv_kernels.tv_primal_step(x, xbar, at, p2, mu, tau_p, lo, hi, relax)
        # data dual: q = p1 + sig (S Gamma xbar - S y), then the prox of F*
        if surrogate:  # S Gamma~ xbar = (S Gamma 1) xbar, and the TV dual, in one pass
            q2 = tv_kernels.tv_dual_and_data_q(xbar, p2, sig_t * mu, relax, q, p1, s_g1, sy, sig_d)
        else:
            gx = np.ascontiguousarray(op.forward(xbar), dtype=np.float32)
            applications += 1
            q2 = tv_kernels.data_dual_q(q, p1, s, gx, sy, sig_d)
        if lam is None:  # q - sig proj_ball(q / sig): shrink q by the ball radius
            nz = float(np.sqrt(q2)) / sig_d
            shrink = 1.0 - eps / nz if nz > eps else 0.0
        else:
            shrink = 1.0 / (1.0 + sig_d)
        tv_kernels.axpby(p1, q, 1.0 - relax, relax * shrink)
        if not surrogate:
            tv_kernels.tv_dual_step(xbar, p2, sig_t * mu, relax)
        if k % CHECK == 0:
            dx = float(np.linalg.norm((x - x_check)[prob.mask]))
            nx = float(np.linalg.norm(x[prob.mask])) + 1e-30
            x_check = x.copy()
            if not np.isfinite(dx):
                raise SolverError("tv: Chambolle-Pock produced non-finite values")
            changes.append(dx / (CHECK * nx))
            if not surrogate and changes[-1] < tol:
                c2 = prob.chi2(x)
                applications += 1
                if _stop(changes, tol, stall, c2, prob.target, lam is None):
                    converged = _met(c2, prob.target, tol, lam is None)
                    break
    else:
        c2 = prob.chi2(x)
        applications += 1
    info = {
        "form": "constrained" if lam is None else "penalised",
        "surrogate": surrogate,
        "operator_applications": applications,
        "chi2": chi2_kind,
        "relative_change": changes[-1] if changes else None,
        "target_chi2_per_n": prob.tau,
        "mu": mu,
        "sigma_data": sig_d,
    }
    return RestoreResult(prob.finish(x), "tv", it, c2 / max(prob.n, 1), lam, converged, info=info)


#: iterations between convergence checks (and surrogate refreshes)
CHECK = 10


def _met(c2: float, target: float, tol: float, constrained: bool) -> bool:
    return not constrained or c2 <= target * (1.0 + 10.0 * tol)


def _stop(
    changes: list[float], tol: float, stall: float, c2: float, target: float, constrained: bool
) -> bool:
    """Converged (change < tol and the discrepancy met), or stalled above the target."""
    if not changes or changes[-1] >= tol:
        return False
    return _met(c2, target, tol, constrained) or changes[-1] < stall * tol
