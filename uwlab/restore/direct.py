"""The direct estimate: subtract the backscatter, divide by the response to unit albedo."""

from __future__ import annotations

from uwlab.errors import InputError
from uwlab.restore.problem import Problem, RestoreResult

__all__ = ["restore_direct"]


def restore_direct(prob: Problem, *, gain: str = "unit", residual: bool = False) -> RestoreResult:
    """Subtract the backscatter, divide by the gain: x = (g - b) / (Gamma 1) (ADR 0055).

    Parameters
    ----------
    gain : {"unit", "diagonal"}
        ``"unit"`` (default): divide by Gamma 1, the operator's response to unit albedo
        (direct + illumination scatter + blur; ``op.unit_response``, cached by the
        operator, else one forward application). ``"rowsum"`` is an alias.
        ``"diagonal"``: divide by ``op.diagonal`` = Gamma_dir + Gamma_isc alone (issue 3's
        definition, biased up by the blur's share of the radiance).
    residual : bool
        Compute the model residual chi^2/N (one operator application; default off, so
        that ``direct`` stays a per-pixel operation). NaN when off.

    Notes
    -----
    With ``"unit"`` the estimate is exact wherever the albedo is constant over the blur's
    reach (a uniform plane is recovered exactly, whatever the blur); across an albedo
    edge the blur's spread remains (a glow of the bright side, a halo of the dark side),
    but not its flux. No iterations, no regularisation.
    """
    if gain in ("unit", "rowsum"):
        x = prob.direct_unit()
    elif gain == "diagonal":
        x = prob.direct()
    else:
        raise InputError(f"`gain` must be 'unit', 'rowsum' or 'diagonal', got {gain!r}")
    chi2 = prob.chi2(x) / max(prob.n, 1) if residual else float("nan")
    res = RestoreResult(prob.finish(x), "direct", 0, chi2)
    res.info["gain"] = "unit" if gain == "rowsum" else gain
    return res
