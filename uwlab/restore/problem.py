"""What every solver shares: the operator interface, the result, the prepared problem
(masked, whitened data) and the Neumann gradient / divergence pair.

See :mod:`uwlab.restore.solvers` for the operator interface and the front function.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError
from uwlab.restore.noise import estimate_noise_variance

__all__ = [
    "DEFAULT_CLIP",
    "F32",
    "AffineOperator",
    "Problem",
    "RestoreResult",
    "divergence",
    "fill_masked",
    "gradient",
    "prepare",
]

F32 = NDArray[np.float32]

#: albedo range the restored values are clipped to (a Lambertian albedo lies in [0, 1])
DEFAULT_CLIP: tuple[float, float] = (0.0, 1.0)


class AffineOperator(Protocol):
    """What the solvers need of ``uwlab.model.build_operator(scene)``."""

    @property
    def shape(self) -> tuple[int, int, int]: ...

    @property
    def diagonal(self) -> NDArray[np.floating]: ...

    @property
    def offset(self) -> NDArray[np.floating]: ...

    @property
    def valid(self) -> NDArray[np.bool_]: ...

    def forward(self, x: NDArray[np.floating]) -> NDArray[np.floating]: ...

    def adjoint(self, y: NDArray[np.floating]) -> NDArray[np.floating]: ...


@dataclass
class RestoreResult:
    """Restored albedo and what the solver did.

    Attributes
    ----------
    albedo : (H, W, C) float32
        Albedo in ``clip`` range; NaN where no surface is seen, the pixel is saturated or
        masked out.
    method : str
    iterations : int
        Solver iterations (CG iterations summed over the regularisation search, CP or RL
        iterations; 0 for ``direct``).
    residual : float
        Whitened residual chi^2 per measurement, sum(m (Gamma x + b - g)^2 / var) / N.
    lam : float or None
        Regularisation weight used (``None`` for the constrained TV form and ``direct``).
    converged : bool
        The stopping rule was met before ``max_iter``.
    seconds : float
    info : dict
        Method-specific details (discrepancy target, search history, tiles ...).
    """

    albedo: F32
    method: str
    iterations: int = 0
    residual: float = float("nan")
    lam: float | None = None
    converged: bool = True
    seconds: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


def gradient(x: NDArray[np.floating]) -> F32:
    """Forward differences with Neumann (replicate) boundary, (2, H, W, C).

    ``[0]`` along columns (x), ``[1]`` along rows (y); the last difference is 0, so no
    wrap-around or zero padding creates border artefacts.
    """
    g = np.zeros((2,) + x.shape, dtype=np.float32)
    np.subtract(x[:, 1:], x[:, :-1], out=g[0, :, :-1])
    np.subtract(x[1:], x[:-1], out=g[1, :-1])
    return g


def divergence(p: NDArray[np.floating]) -> F32:
    """Negative adjoint of :func:`gradient`: ``<gradient(x), p> = -<x, divergence(p)>``."""
    px, py = p[0], p[1]
    d = np.zeros(px.shape, dtype=np.float32)
    d[:, :-1] += px[:, :-1]
    d[:, 1:] -= px[:, :-1]
    d[:-1] += py[:-1]
    d[1:] -= py[:-1]
    return d


@dataclass
class Problem:
    """Masked, whitened data of one restoration."""

    op: AffineOperator
    y: F32  # g - b, 0 outside the mask
    mask: NDArray[np.bool_]  # (H, W, C)
    var: F32  # (H, W, C)
    w: F32  # mask / var
    diag: F32
    n: int
    tau: float
    clip: tuple[float, float]

    @property
    def target(self) -> float:
        """Discrepancy target sum(w r^2) = tau * N."""
        return self.tau * self.n

    def chi2(self, x: NDArray[np.floating], gx: NDArray[np.floating] | None = None) -> float:
        if gx is None:
            gx = self.op.forward(x)
        r = np.asarray(gx, dtype=np.float32) - self.y
        return float(np.sum(self.w * r * r, dtype=np.float64))

    def finish(self, x: NDArray[np.floating]) -> F32:
        lo, hi = self.clip
        out = np.clip(np.nan_to_num(np.asarray(x, dtype=np.float32), nan=lo), lo, hi)
        out[~self.mask] = np.nan
        return out.astype(np.float32)

    def direct(self) -> F32:
        """(g - b) / diagonal on the mask, 0 elsewhere (unclipped)."""
        out = np.zeros_like(self.y)
        np.divide(self.y, self.diag, out=out, where=self.mask)
        return out


def prepare(
    image: NDArray[np.floating],
    op: AffineOperator,
    *,
    noise_variance: NDArray[np.floating] | float | None,
    mask: NDArray[np.bool_] | None,
    tau: float,
    clip: tuple[float, float],
) -> Problem:
    """Check ``image`` against ``op`` and form the masked, whitened :class:`Problem`."""
    shape = tuple(int(s) for s in op.shape)
    g = np.asarray(image, dtype=np.float32)
    if g.ndim == 2 and len(shape) == 3 and shape[2] == 1:
        g = g[..., None]
    if g.shape != shape:
        raise InputError(f"`image` must be {shape} like the operator, got {g.shape}")
    lo, hi = (float(c) for c in clip)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InputError(f"`clip` must be (low, high) with low < high, got {clip}")
    if not (np.isfinite(tau) and tau > 0):
        raise InputError(f"`tau` must be > 0, got {tau}")
    diag = np.asarray(op.diagonal, dtype=np.float32)
    offset = np.asarray(op.offset, dtype=np.float32)
    valid = np.asarray(op.valid, dtype=bool)
    m = np.isfinite(g) & np.isfinite(diag) & (diag > 0) & np.isfinite(offset)
    m &= valid[..., None]
    if mask is not None:
        mm = np.asarray(mask, dtype=bool)
        if mm.shape not in (shape[:2], shape):
            raise InputError(f"`mask` must be {shape[:2]} or {shape}, got {mm.shape}")
        m &= mm[..., None] if mm.ndim == 2 else mm
    y = np.where(m, g - offset, 0.0).astype(np.float32)
    if noise_variance is None:
        noise_variance = getattr(op, "noise_variance", None)
    if noise_variance is None:
        var = np.broadcast_to(estimate_noise_variance(np.where(m, g, np.nan)), shape)
    else:
        var = np.broadcast_to(np.asarray(noise_variance, dtype=np.float32), shape)
    var = np.asarray(var, dtype=np.float32)
    pos = var[m & np.isfinite(var) & (var > 0)]
    floor = float(np.median(pos)) * 1e-6 if pos.size else 1e-30
    var = np.where(np.isfinite(var) & (var > floor), var, floor).astype(np.float32)
    w = np.where(m, 1.0 / var, 0.0).astype(np.float32)
    return Problem(op, y, m, var, w, diag, int(m.sum()), float(tau), (lo, hi))


def fill_masked(x: F32, mask: NDArray[np.bool_], sigma: float = 4.0) -> F32:
    """Replace masked-out values by a normalised Gaussian average of their neighbours."""
    if mask.all():
        return x
    mf = mask.astype(np.float32)
    num = cv2.GaussianBlur(np.where(mask, x, 0).astype(np.float32), (0, 0), sigma)
    den = cv2.GaussianBlur(mf, (0, 0), sigma)
    num = num.reshape(x.shape)
    den = den.reshape(x.shape)
    fill = np.divide(num, den, out=np.zeros_like(num), where=den > 1e-6)
    return np.where(mask, x, fill).astype(np.float32)
