"""The forward peak's every order in the water-fit surrogate (ADR 0006 step 4,
:data:`uwlab.model.multiple.PEAK_ORDERS`): the model's return-path kernels K^{*n} per
phase node, the order counts, the quasi-direct gain with the lamps' spread profiles and
the sources of the return path's spread. Used by :mod:`uwlab.calibrate.surrogate_frame`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.fit_parameters import phase_of, x_to_phase
from uwlab.model.beam_spread import order_geometries, peak_mix, spread_profiles
from uwlab.model.geometry import Geometry, LightGeometry
from uwlab.model.multiple import peak_kernel, peak_psf_profile
from uwlab.model.peak_orders import (
    n_orders,
    order_kernels,
    weights_per_delta,
)
from uwlab.model.tables import LightTable
from uwlab.scene.board import Board


def peak_order_kernels(
    phase: str, x_nodes: NDArray[np.float64], focal: float, limit: int, n: int
) -> list[list[NDArray[np.float64]]]:
    """Per phase node, the kernels K^{*1..n} of the model's return-path spread (the one
    kernel of :func:`~uwlab.model.multiple.peak_kernel` for n = 1), as
    :class:`~uwlab.model.multiple.AllOrdersAssembly` forms them."""
    out = []
    for xv in x_nodes:
        k = peak_kernel(phase_of(phase, float(x_to_phase(phase, xv))), focal, limit)
        out.append(order_kernels(k, n, limit) if n > 1 else [k])
    return out


def orders_for(delta_hi: float, lengths: NDArray[np.float64]) -> int:
    """Orders of the peak the model keeps for peak-scattering means up to ``delta_hi``
    times the longest of ``lengths`` (:func:`~uwlab.model.peak_orders.n_orders`)."""
    m = float(delta_hi) * float(np.max(lengths)) if lengths.size else 0.0
    return n_orders(m)


class QuasiDirect:
    """The quasi-direct gain E_qd / pi exp(-c1 D) (N, n) of a frame's pixels at c1 nodes
    (every order, every order of the peak on the lamp leg: :mod:`uwlab.model.beam_spread`)
    for any per-channel beta = c - c1 and spread profiles: E_qd = sum_k I_k exp(-c1 s_k)
    Q_k(beta), Q_k of :func:`~uwlab.model.beam_spread.peak_mix` (independent of c1)."""

    def __init__(self, geom: Geometry, lights: LightTable, c_nodes: NDArray[np.float64], nc: int):
        self.geom = geom
        self.lights = lights
        self.nc = nc
        self.per = c_nodes.size // nc
        lg = geom.light_geom
        self._e1 = [
            lights.intensity[k][None, :] * np.exp(-lg.s[k][:, None] * c_nodes[None, :])
            for k in range(lg.s.shape[0])
        ]
        d = np.where(geom.valid, geom.range, 0.0)
        att = np.exp(-d[:, None] * c_nodes[None, :]) / np.pi
        att[~geom.valid] = 0.0
        self._att = att
        self._profiles: dict[tuple[int, int], list[LightGeometry]] = {}

    def orders(self, key: tuple[int, int], spread: NDArray[np.float64]) -> list[LightGeometry]:
        """The geometry of the spread profiles ``spread`` (n, K, N_THETA), memoised by key."""
        if key not in self._profiles:
            g = self.geom
            self._profiles[key] = order_geometries(g.points, g.hit.normal, self.lights, spread)
        return self._profiles[key]

    def gain(self, lks: list[LightGeometry], beta: NDArray[np.float64]) -> NDArray[np.float64]:
        q = peak_mix(self.geom.light_geom, lks, beta)  # (K, N, C)
        out = np.zeros_like(self._att)
        for k, e1 in enumerate(self._e1):
            out += e1 * np.repeat(q[k], self.per, axis=1)
        return np.asarray(out * self._att, np.float64)


def lamp_spread_profiles(
    lights: LightTable, phase: str, x_nodes: NDArray[np.float64], n: int
) -> list[NDArray[np.float64]]:
    """Per phase node, the lamps' profiles spread 1..n times by the peak
    (:func:`~uwlab.model.beam_spread.spread_profiles`)."""
    return [
        spread_profiles(lights, peak_psf_profile(phase_of(phase, float(x_to_phase(phase, xv)))), n)
        for xv in x_nodes
    ]


def peak_order_sources(
    geom: Geometry,
    gains: Sequence[NDArray[np.float64]],
    cd_sel: NDArray[np.float64],
    deltas: NDArray[np.float64],
    board: Board,
    ch: int,
    n: int,
) -> list[NDArray[np.float64]]:
    """Per order 1..n of the peak, the sources (N, n_sp * N_DELTA * 2) of channel ``ch``:
    A E_qd / pi exp(-c1 D) w_n and A exp(-c1 D) w_n (:data:`SP_DIRECT`, :data:`SP_ATT`) at
    the c1 spread nodes ``cd_sel`` (n_sp,) and the delta nodes ``deltas``, w_n the Poisson
    weight of order n of delta D over delta (:func:`weights_per_delta`); ``gains[li]``
    (N, n_sp) is E_qd / pi exp(-c1 D) at delta node li. 0 off the surface."""
    d = np.where(geom.valid, geom.range, 0.0)
    basis = geom.hit.albedo
    black = float(board.albedo_black[ch])
    a = black * basis[:, 0] + (float(board.albedo_white[ch]) - black) * basis[:, 1]
    a = np.where(geom.valid, a, 0.0)
    at1 = np.exp(-d[:, None] * cd_sel[None, :]) * a[:, None]  # (N, n_sp)
    wn = np.stack([weights_per_delta(float(dl), d, n) for dl in deltas], axis=2)  # (n, N, nd)
    out = []
    for j in range(n):
        x1 = np.stack([gains[li] * a[:, None] for li in range(deltas.size)], axis=2)
        blk = np.stack([x1 * wn[j][:, None, :], at1[:, :, None] * wn[j][:, None, :]], axis=-1)
        out.append(np.ascontiguousarray(blk.reshape(d.size, -1)))
    return out
