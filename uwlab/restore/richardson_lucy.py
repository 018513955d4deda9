"""Richardson-Lucy with the discrepancy principle as its stopping rule."""

from __future__ import annotations

import numpy as np

from uwlab.errors import SolverError
from uwlab.restore.problem import Problem, RestoreResult

__all__ = ["restore_richardson_lucy"]


def restore_richardson_lucy(
    prob: Problem, *, max_iter: int = 100, tol: float = 1e-4
) -> RestoreResult:
    """Richardson-Lucy for y = Gamma x (backscatter subtracted), non-negative.

    ``x <- x * Gamma^T(m y / Gamma x) / Gamma^T m`` from the flux-matched constant
    ``x0 = sum(m y) / sum(Gamma^T m)`` per channel. Every iteration keeps
    ``sum(m Gamma x) = sum(m y)`` (flux preservation) and x >= 0.

    Stopping rule (early stopping is RL's regularisation): the discrepancy principle,
    ``chi2 <= tau N``, or a mean relative change below ``tol``, or ``max_iter``.

    Notes
    -----
    y = g - b is clipped at a tiny positive value (RL needs non-negative data); the
    upper clip of the albedo range is applied to the output only, so the flux identity
    holds for the iterates.
    """
    op = prob.op
    mf = prob.mask.astype(np.float32)
    tiny = 1e-12
    y = np.maximum(prob.y, tiny) * mf
    norm = np.asarray(op.adjoint(mf), dtype=np.float32)
    x = np.zeros_like(y)
    for ch in range(y.shape[2]):
        den = float(norm[..., ch].sum(dtype=np.float64))
        x[..., ch] = float(y[..., ch].sum(dtype=np.float64)) / den if den > 0 else 0.0
    safe = norm > 0
    converged = False
    it = 0
    for k in range(1, max_iter + 1):
        it = k
        gx = np.asarray(op.forward(x), dtype=np.float32)
        ratio = np.zeros_like(y)
        np.divide(y, gx, out=ratio, where=prob.mask & (gx > 0))
        corr = np.ones_like(y)
        np.divide(np.asarray(op.adjoint(ratio), dtype=np.float32), norm, out=corr, where=safe)
        x_new = x * corr
        if not np.all(np.isfinite(x_new)):
            raise SolverError("richardson-lucy produced non-finite values")
        change = float(np.linalg.norm(x_new - x)) / (float(np.linalg.norm(x_new)) + 1e-30)
        x = x_new
        if change < tol or prob.chi2(x) <= prob.target:
            converged = True
            break
    info = {"target_chi2_per_n": prob.tau}
    return RestoreResult(
        prob.finish(x),
        "richardson-lucy",
        it,
        prob.chi2(x) / max(prob.n, 1),
        None,
        converged,
        info=info,
    )
