"""The direct estimate: subtract the backscatter, divide by the gain (no deblurring)."""

from __future__ import annotations

import numpy as np

from uwlab.errors import InputError
from uwlab.restore.problem import Problem, RestoreResult

__all__ = ["restore_direct"]


def restore_direct(
    prob: Problem, *, gain: str = "diagonal", residual: bool = False
) -> RestoreResult:
    """Subtract the backscatter, divide by the gain: x = (g - b) / diag (no deblurring).

    Parameters
    ----------
    gain : {"diagonal", "rowsum"}
        ``"diagonal"`` (default, issue 3's definition): divide by ``op.diagonal`` =
        Gamma_dir + Gamma_isc. ``"rowsum"``: divide by Gamma 1 (one extra operator call),
        which also removes the blur's flux (not its spread).
    residual : bool
        Compute the model residual chi^2/N (one operator application; default off, so
        that ``direct`` stays a per-pixel operation). NaN when off.

    Notes
    -----
    Exact when the blur is negligible. With ``"diagonal"`` the blur remains in the
    estimate as a glow of the bright neighbours and a bias of about Gamma_blur 1 / diag
    (20 % when the blur is a fifth of the direct radiance). No iterations, no
    regularisation.
    """
    if gain == "diagonal":
        x = prob.direct()
    elif gain == "rowsum":
        g1 = np.asarray(prob.op.forward(np.ones(prob.y.shape, np.float32)), np.float32)
        x = np.zeros_like(prob.y)
        np.divide(prob.y, g1, out=x, where=prob.mask & (g1 > 0))
    else:
        raise InputError(f"`gain` must be 'diagonal' or 'rowsum', got {gain!r}")
    chi2 = prob.chi2(x) / max(prob.n, 1) if residual else float("nan")
    res = RestoreResult(prob.finish(x), "direct", 0, chi2)
    res.info["gain"] = gain
    return res
