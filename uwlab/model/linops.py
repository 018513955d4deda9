"""The dot test every linear operator passes: <A x, y> = <x, A^T y> (PyLops' ``dottest``).

Shared by the tests of every operator (blur, affine model, the restoration solvers'
gradient and normal equations) and usable on any forward / adjoint pair::

    from uwlab.model.linops import dottest

    dottest(op.forward, op.adjoint, op.shape, rng=3)

Examples
--------
>>> import numpy as np
>>> a = np.arange(6.0).reshape(2, 3)
>>> lhs, rhs = dottest(lambda x: a @ x, lambda y: a.T @ y, (3,), (2,))
>>> abs(lhs - rhs) < 1e-12
True
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import DTypeLike, NDArray

__all__ = ["DOT_RTOL", "dottest"]

Linear = Callable[[NDArray[Any]], Any]

#: default relative tolerance: float32 operators agree to a few 1e-7 per term
DOT_RTOL = 1e-5


def dottest(
    forward: Linear,
    adjoint: Linear,
    shape_in: tuple[int, ...],
    shape_out: tuple[int, ...] | None = None,
    *,
    rng: int | np.random.Generator = 0,
    rtol: float = DOT_RTOL,
    dtype: DTypeLike = np.float64,
    draw: str = "uniform",
) -> tuple[float, float]:
    """Assert <forward(x), y> = <x, adjoint(y)> within ``rtol`` for random x and y.

    Parameters
    ----------
    forward, adjoint : callable
        The operator A (``shape_in`` -> ``shape_out``) and its adjoint.
    shape_in, shape_out : tuple of int
        Shapes of x and of A x (``shape_out`` defaults to ``shape_in``).
    rng : int or Generator
        x is drawn first, then y.
    rtol : float
        Relative tolerance of |lhs - rhs| against max(|lhs|, |rhs|).
    dtype : dtype
        Of x and y (float32 for operators that compute in float32).
    draw : {"uniform", "normal"}
        x, y uniform in [0, 1) (a non-negative operator's natural test; both sides far
        from 0) or standard normal.

    Returns
    -------
    (float, float)
        <A x, y> and <x, A^T y>, accumulated in float64.

    Raises
    ------
    AssertionError
        The two sides disagree; the message gives both and their relative difference.
    """
    gen = np.random.default_rng(rng)
    out_shape = shape_in if shape_out is None else shape_out
    sample = gen.random if draw == "uniform" else gen.standard_normal
    x = sample(shape_in).astype(dtype)
    y = sample(out_shape).astype(dtype)
    ax = np.asarray(forward(x))
    aty = np.asarray(adjoint(y))
    if ax.shape != tuple(out_shape):
        raise AssertionError(f"forward(x) has shape {ax.shape}, expected {tuple(out_shape)}")
    if aty.shape != tuple(shape_in):
        raise AssertionError(f"adjoint(y) has shape {aty.shape}, expected {tuple(shape_in)}")
    lhs = float(np.sum(ax.astype(np.float64) * y.astype(np.float64)))
    rhs = float(np.sum(x.astype(np.float64) * aty.astype(np.float64)))
    scale = max(abs(lhs), abs(rhs), 1e-300)
    rel = abs(lhs - rhs) / scale
    if not rel <= rtol:
        raise AssertionError(
            f"dot test failed: <A x, y> = {lhs!r}, <x, A^T y> = {rhs!r}, "
            f"relative difference {rel:.3g} > {rtol:g}"
        )
    return lhs, rhs
