"""Regularised inversion of the affine image model g = Gamma albedo + b.

Every solver sees the model only through an *operator* with the interface of
``uwlab.model.build_operator``:

========================  ==================================================================
``op.shape``              (H, W, C)
``op.forward(x)``         Gamma x for an albedo x (H, W, C)
``op.adjoint(y)``         Gamma^T y for a radiance y (H, W, C)
``op.diagonal``           (H, W, C) Gamma_dir + Gamma_isc (the non-blur part)
``op.offset``             (H, W, C) backscatter b (+ emission)
``op.valid``              (H, W) bool, the pixel sees a surface
``op.noise_variance``     optional (H, W, C) or (C,) variance of g [radiance^2]
========================  ==================================================================

Gamma is element-wise non-negative (it is built from radiances), so its row and column
sums, ``forward(1)`` and ``adjoint(1)``, bound its norm: the primal-dual step sizes come
from them (Pock & Chambolle 2011 diagonal preconditioning).

The front function is :func:`restore`; :data:`METHODS` maps each ``method`` name to its
solver. Regularisation is chosen automatically by the discrepancy principle (the whitened
residual chi^2 per measurement equals ``tau``, default 1) unless ``lam`` is given.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError, SolverError
from uwlab.restore.direct import restore_direct
from uwlab.restore.problem import (
    DEFAULT_CLIP,
    AffineOperator,
    RestoreResult,
    divergence,
    gradient,
    prepare,
)
from uwlab.restore.richardson_lucy import restore_richardson_lucy
from uwlab.restore.tikhonov import restore_tikhonov
from uwlab.restore.tv import restore_tv
from uwlab.restore.wiener import restore_wiener

__all__ = [
    "AffineOperator",
    "RestoreResult",
    "METHODS",
    "DEFAULT_CLIP",
    "check_options",
    "restore",
    "restore_direct",
    "restore_tikhonov",
    "restore_wiener",
    "restore_tv",
    "restore_richardson_lucy",
    "gradient",
    "divergence",
]


#: method name -> solver(problem, **options) -> RestoreResult
METHODS: dict[str, Callable[..., RestoreResult]] = {
    "direct": restore_direct,
    "tikhonov": restore_tikhonov,
    "wiener": restore_wiener,
    "tv": restore_tv,
    "richardson-lucy": restore_richardson_lucy,
}


def check_options(method: str, options: dict[str, Any]) -> None:
    """Raise InputError for an option the solver of ``method`` does not take."""
    if method not in METHODS:
        raise InputError(f"`method` must be one of {sorted(METHODS)}, got {method!r}")
    params = inspect.signature(METHODS[method]).parameters
    known = {k for k, p in params.items() if p.kind is p.KEYWORD_ONLY}
    known |= {"noise_variance", "mask", "tau", "clip"}
    bad = sorted(set(options) - known)
    if bad:
        raise InputError(f"method {method!r} has no option {bad}; options: {sorted(known)}")


def restore(
    image: NDArray[np.floating],
    operator: AffineOperator,
    method: str = "tv",
    *,
    noise_variance: NDArray[np.floating] | float | None = None,
    mask: NDArray[np.bool_] | None = None,
    tau: float = 1.0,
    clip: tuple[float, float] = DEFAULT_CLIP,
    **options: Any,
) -> RestoreResult:
    """Restore the albedo from a radiance image with the affine model g = Gamma x + b.

    Parameters
    ----------
    image : (H, W, C) ndarray
        Radiance [W m^-2 sr^-1]; NaN marks unusable (e.g. saturated) pixels.
    operator : AffineOperator
        From ``uwlab.model.build_operator(scene)`` (see the module docstring).
    method : {"direct", "tikhonov", "wiener", "tv", "richardson-lucy"}
        Key of :data:`METHODS`.
    noise_variance : (H, W, C), (C,) ndarray or float, optional
        Variance of ``image`` [radiance^2]; default ``operator.noise_variance`` if the
        operator has one, else a robust estimate from the image
        (:func:`uwlab.restore.noise.estimate_noise_variance`).
    mask : (H, W) or (H, W, C) bool ndarray, optional
        Pixels to use (e.g. not saturated); the output is NaN where False.
    tau : float
        Discrepancy target: the whitened residual chi^2 per measurement (1 = the noise).
    clip : (float, float)
        Albedo range of the output (default (0, 1); TV enforces it as a constraint).
    **options
        Passed to the solver (``lam``, ``max_iter``, ``tol``, ``step``, ``nsr`` ...).

    Returns
    -------
    RestoreResult
        ``albedo`` (H, W, C) float32, NaN where no surface, masked or invalid.

    Examples
    --------
    >>> import numpy as np
    >>> class Diag:  # Gamma = 0.5 I, b = 0.1
    ...     shape = (4, 4, 1); diagonal = np.full(shape, 0.5, np.float32)
    ...     offset = np.full(shape, 0.1, np.float32); valid = np.ones((4, 4), bool)
    ...     def forward(self, x): return 0.5 * x
    ...     def adjoint(self, y): return 0.5 * y
    >>> g = np.full((4, 4, 1), 0.1 + 0.5 * 0.6, np.float32)
    >>> r = restore(g, Diag(), "direct", noise_variance=1e-4)
    >>> round(float(r.albedo[0, 0, 0]), 4)
    0.6
    """
    if method not in METHODS:
        raise InputError(f"`method` must be one of {sorted(METHODS)}, got {method!r}")
    check_options(method, options)
    t0 = time.perf_counter()
    prob = prepare(image, operator, noise_variance=noise_variance, mask=mask, tau=tau, clip=clip)
    if prob.n == 0:  # nothing to restore: every pixel invalid, saturated or masked
        nan = np.full(prob.y.shape, np.nan, dtype=np.float32)
        res = RestoreResult(nan, method, 0, float("nan"), None, True, info={"empty": True})
    else:
        res = METHODS[method](prob, **options)
    if not np.all(np.isfinite(res.albedo[prob.mask])):
        raise SolverError(f"{method}: non-finite albedo on valid pixels")
    res.seconds = time.perf_counter() - t0
    res.info.setdefault("n_measurements", prob.n)
    res.info["clip"] = list(prob.clip)
    return res
