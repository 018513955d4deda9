"""The one tabulated form of a phase function: log p on a grid geometric in psi.

Two layouts of the same class serve two users:

- :meth:`PhaseTable.from_samples` (what :meth:`PhaseFunction.lookup_table` returns):
  a node at psi = 0, then ``psi_min = TABLE_PSI_MIN`` .. pi; p linear in psi below
  ``psi_min`` so that forward-singular functions keep their cone's probability;
- :meth:`PhaseTable.log_uniform` (what the model's compiled kernels read, see
  ``uwlab/model/kernels.py``): ``KERNEL_N_PSI`` nodes uniform in log psi from
  ``KERNEL_PSI_MIN`` to pi, p held constant below ``psi_min``.

Both interpolate log p linearly in log psi between nodes with O(1) index arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["KERNEL_N_PSI", "KERNEL_PSI_MIN", "TABLE_PSI_MIN", "PhaseTable"]

#: first non-zero psi [rad] of :meth:`PhaseFunction.tabulate_psi`
TABLE_PSI_MIN = 1e-5
#: first psi [rad] of the kernels' table; below it p is held constant (negligible solid angle)
KERNEL_PSI_MIN = 1e-8
#: nodes of the kernels' table
KERNEL_N_PSI = 4096


class _AtAngle(Protocol):
    def at_angle(self, psi: ArrayLike) -> NDArray[np.float64]: ...


@dataclass(frozen=True)
class PhaseTable:
    """A phase function tabulated on a geometric psi grid, for fast interpolation.

    Grid: ``psi[i0 + j] = psi_min * exp(j * log_step)`` for ``j = 0, 1, ...`` up to
    ``psi[n-1] = pi``, where ``i0 = 1`` with a node ``psi[0] = 0`` in front
    (``zero_node``, :meth:`from_samples`) and ``i0 = 0`` without (:meth:`log_uniform`).

    Interpolation rule (what :meth:`__call__` does, and what a numba kernel should do with
    the same arrays), with ``zero_node``:

    - ``psi >= psi_min``: ``t = log(psi / psi_min) / log_step``, ``i = min(floor(t), n-3)``,
      ``f = t - i``; ``log p = (1 - f) * log_p[i + 1] + f * log_p[i + 2]`` (log p linear in
      log psi);
    - ``0 <= psi < psi_min``: p linear in psi between ``p[0]`` and ``p[1]``.

    ``p[0]`` is the value at psi = 0 where it is finite (HG, isotropic...). For
    forward-singular functions (Fournier-Forand, Petzold: p ~ psi^k, -2 < k < 0) it is a
    finite stand-in chosen so that the linear segment on [0, psi_min] carries the cone's
    exact probability 2 pi p(psi_min) psi_min^2 / (2 + k) (0.3 % of all scattering for the
    Petzold-fit FF, which a flat or truncated table would lose).

    Without ``zero_node`` (the kernels' layout): ``x = (log(max(psi, psi_min)) - log_psi0)
    / dlog`` clipped to ``[0, n - 1.000001]``, ``i = floor(x)``, ``f = x - i``,
    ``log p = (1 - f) log_p[i] + f log_p[i + 1]``: p is held at ``p[0]`` below
    ``psi_min``, and ``log_p`` is floored at log(1e-300).

    Attributes
    ----------
    psi : (n,) ndarray
        Angles [rad], increasing, ``psi[-1] = pi``.
    p : (n,) ndarray
        Phase function [1/sr] at ``psi``.
    log_p : (n,) ndarray
        ``log(p)`` (``-inf`` where p = 0 with ``zero_node``, floored without).
    psi_min : float
        First node of the geometric part [rad].
    log_step : float
        ``log(psi[i + 1] / psi[i])`` on the geometric part.
    zero_node : bool
        ``psi[0] = 0`` precedes the geometric part.
    log_psi_min : float
        ``log(psi_min)`` as the lookup computes with it.
    """

    psi: NDArray[np.float64]
    p: NDArray[np.float64]
    log_p: NDArray[np.float64]
    psi_min: float
    log_step: float
    zero_node: bool = True
    log_psi_min: float = float("nan")

    def __post_init__(self) -> None:
        if np.isnan(self.log_psi_min):
            object.__setattr__(self, "log_psi_min", float(np.log(self.psi_min)))

    @classmethod
    def from_samples(
        cls, psi: NDArray[np.float64], p: NDArray[np.float64], *, psi_min: float = TABLE_PSI_MIN
    ) -> PhaseTable:
        """The table of :meth:`PhaseFunction.tabulate_psi`'s ``psi = [0, geomspace(psi_min,
        pi, n - 1)]`` and ``p`` there (``n = psi.size``)."""
        n = psi.size
        with np.errstate(divide="ignore"):
            log_p = np.log(p)
        return cls(
            psi=psi,
            p=p,
            log_p=log_p,
            psi_min=float(psi[1]),
            log_step=float(np.log(np.pi / psi_min) / (n - 2)),
            zero_node=True,
            log_psi_min=float(np.log(psi[1])),
        )

    @classmethod
    def log_uniform(
        cls, phase: _AtAngle, n: int = KERNEL_N_PSI, *, psi_min: float = KERNEL_PSI_MIN
    ) -> PhaseTable:
        """``n`` nodes uniform in log psi from ``psi_min`` to pi (the kernels' layout)."""
        lpsi = np.linspace(np.log(psi_min), np.log(np.pi), n)
        psi = np.exp(lpsi)
        p = np.asarray(phase.at_angle(psi), dtype=np.float64)
        log_p = np.log(np.maximum(p, 1e-300))
        return cls(
            psi=psi,
            p=p,
            log_p=log_p,
            psi_min=float(psi_min),
            log_step=float(lpsi[1] - lpsi[0]),
            zero_node=False,
            log_psi_min=float(lpsi[0]),
        )

    @property
    def log_psi0(self) -> float:
        """log psi of the first geometric node (the kernels' argument)."""
        return self.log_psi_min

    @property
    def dlog(self) -> float:
        """Step in log psi (the kernels' argument; = ``log_step``)."""
        return self.log_step

    def __call__(self, psi: ArrayLike) -> NDArray[np.float64]:
        """Interpolated p at angles ``psi`` [rad] (any shape)."""
        if not self.zero_node:
            return self._lookup_log_uniform(np.asarray(psi, dtype=np.float64))
        x = np.clip(np.asarray(psi, dtype=np.float64), 0.0, np.pi)
        n = self.psi.size
        with np.errstate(divide="ignore"):
            t = np.log(np.maximum(x, self.psi_min) / self.psi_min) / self.log_step
        i = np.minimum(np.floor(t).astype(np.int64), n - 3)
        f = t - i
        with np.errstate(invalid="ignore"):
            out = np.exp((1.0 - f) * self.log_p[i + 1] + f * self.log_p[i + 2])
        near = x < self.psi_min
        if np.any(near):
            w = x[near] / self.psi_min
            out[near] = (1.0 - w) * self.p[0] + w * self.p[1]
        return out

    def _lookup_log_uniform(self, psi: NDArray[np.float64]) -> NDArray[np.float64]:
        """The kernels' rule (uwlab/model/kernels.py), vectorised."""
        x = (np.log(np.maximum(psi, self.psi_min)) - self.log_psi_min) / self.log_step
        x = np.clip(x, 0.0, self.log_p.size - 1.000001)
        i = x.astype(np.intp)
        f = x - i
        return np.exp(self.log_p[i] * (1 - f) + self.log_p[i + 1] * f)  # type: ignore[no-any-return]
