"""The water-fit surrogate's tables and their evaluation: Lagrange interpolation on uniform
grids in log c and the phase coordinate, and :class:`Surrogate`, the radiance of every
observation for any trial water. Built by :func:`uwlab.calibrate.surrogate.build_surrogate`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.fit_kernels import lagrange_c, lagrange_cx
from uwlab.calibrate.fit_parameters import phase_of, x_to_phase
from uwlab.errors import CalibrationError
from uwlab.model.similar_waters import KAPPA, SimilarWaters
from uwlab.optics.water import Water


def lagrange4(
    grid_x0: float, dx: float, n: int, x: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.bool_]]:
    """Start index (..,) and 4 weights (.., 4) of cubic Lagrange interpolation on a
    uniform grid ``x0 + dx * i`` (i < n), and whether x lies inside the grid."""
    t = (np.asarray(x, np.float64) - grid_x0) / dx
    inside = (t >= 0) & (t <= n - 1)
    i = np.clip(np.floor(t).astype(np.intp) - 1, 0, n - 4)
    s = t - i  # position relative to node i, nominally in [1, 2]
    w0 = -(s - 1) * (s - 2) * (s - 3) / 6
    w1 = s * (s - 2) * (s - 3) / 2
    w2 = -s * (s - 1) * (s - 3) / 2
    w3 = s * (s - 1) * (s - 2) / 6
    return i, np.stack([w0, w1, w2, w3], axis=-1), inside


@dataclass
class UniformGrid:
    """Uniform grid ``x0 + dx * arange(n)`` in an interpolation coordinate."""

    x0: float
    dx: float
    n: int

    @classmethod
    def spanning(cls, lo: float, hi: float, n: int) -> UniformGrid:
        if n < 4:
            raise CalibrationError(f"a grid needs >= 4 nodes, got {n}")
        return cls(float(lo), float(hi - lo) / (n - 1), int(n))

    @property
    def nodes(self) -> NDArray[np.float64]:
        return np.asarray(self.x0 + self.dx * np.arange(self.n), np.float64)

    @property
    def lo(self) -> float:
        return self.x0

    @property
    def hi(self) -> float:
        return self.x0 + self.dx * (self.n - 1)


def _interp_c(
    table: NDArray[np.float64], grid: UniformGrid, lc: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Cubic Lagrange in log c of ``table`` (M, n, ...) at log c values (W,) -> (W, M, ...)."""
    i_d, w_d, _ = lagrange4(grid.x0, grid.dx, grid.n, lc)
    m = table.shape[0]
    rest = table.shape[2:]
    flat = np.ascontiguousarray(table, np.float64).reshape(m, grid.n, -1)
    out = lagrange_c(flat, i_d.astype(np.int64), np.ascontiguousarray(w_d, np.float64))
    return out.reshape(lc.size, m, *rest)


def _interp_cx(
    table: NDArray[np.float64],
    grid: UniformGrid,
    lc: NDArray[np.float64],
    xgrid: UniformGrid,
    ix: NDArray[np.intp],
    wx: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Bicubic Lagrange of ``table`` (M, n_c, n_x, ...) at (log c, x) -> (W, M, ...)."""
    i_s, w_s, _ = lagrange4(grid.x0, grid.dx, grid.n, lc)
    nw = lc.size
    m = table.shape[0]
    rest = table.shape[3:]
    flat = np.ascontiguousarray(table, np.float64).reshape(m, grid.n, xgrid.n, -1)
    w2 = np.ascontiguousarray((w_s[:, :, None] * wx[:, None, :]).reshape(nw, 16), np.float64)
    out = lagrange_cx(flat, i_s.astype(np.int64), np.asarray(ix, np.int64), w2)
    return out.reshape(nw, m, *rest)


#: nodes of the fine phase grid of the similarity factors f and h (multiple orders)
N_FINE_X = 33
#: tables of the all-orders surrogate, per observation (last axis of ``ms_tables``)
MS_BACKSCATTER, MS_ESC, MS_BLUR, MS_SBAR, MS_BLUR_ESC, MS_ESC_SPREAD, MS_DOUBLE = range(7)
#: length of the last axis of ``ms_tables``
MS_N = 7
#: nodes in delta = c - c1 = b f (the peak-scattered share of the view leg, every order)
N_DELTA = 4
#: tables of the forward peak's spread (last axis of ``ms_spread``): of A E(c1) / pi
#: exp(-c D) and of A exp(-c D)
SP_DIRECT, SP_ATT = range(2)


def similarity_factors(
    phase: str, x: NDArray[np.float64], *, kappa: float = KAPPA
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """f and h (same shape as x) of :class:`~uwlab.model.multiple.SimilarWaters` at the
    phase coordinates x: b1 = b (1 - f), c1 = c - b f, c2 = c - b h, from the model's own
    similar waters of a unit water (closure ``kappa``: KAPPA_TWO_ORDERS with the volume
    light's second order)."""
    xs = np.atleast_1d(np.asarray(x, np.float64))
    f = np.empty(xs.shape)
    h = np.empty(xs.shape)
    for i, xv in enumerate(xs.ravel()):
        ph = phase_of(phase, float(x_to_phase(phase, xv)))
        sw = SimilarWaters.of(Water(np.array([0.5]), np.array([0.5]), ph, ("c",)), kappa=kappa)
        f.ravel()[i] = 1.0 - float(sw.direct.scattering[0]) / 0.5
        h.ravel()[i] = (1.0 - float(sw.scattered.extinction[0])) / 0.5
    return f, h


@dataclass
class Surrogate:
    """Tabulated model radiance of every observation (see the module docstring).

    ``log_direct[ch]``: (M, n_cd) log block-mean direct radiance [W m^-2 sr^-1] at the
    ``c_direct[ch]`` nodes (log c; log c1 for every order); ``log_scatter[ch]``: (M, n_cs,
    n_x) log block-mean scattered radiance per unit b at the ``c_scatter[ch]`` nodes and
    the phase nodes ``x`` (single scattering). One entry per light group (lights with
    proportional spectra); ``group_q[gi]`` (C,) is the group's relative spectrum.
    ``has_direct`` (M,) is False for open water.

    Every order (``orders == "multiple"``): ``c_scatter`` are log c2 nodes,
    ``ms_tables[gi][ch]`` (M, n_cs, n_x, MS_N) the tables :data:`MS_BACKSCATTER` (log, per
    unit b1), :data:`MS_ESC` (log E_sc / pi per unit b1), :data:`MS_BLUR` (log blur of
    A E(c2), per unit b1), :data:`MS_SBAR` (its mean light path s_bar [m]),
    :data:`MS_BLUR_ESC` (log blur of A E_sc, per unit b1^2) and :data:`MS_ESC_SPREAD` (log
    of E_sc / pi as the peak's spread weights it); ``log_direct[gi][ch]`` and
    ``log_att[ch]`` (M, n_cd, N_DELTA) the log block means of A E / pi exp(-c D) and
    A exp(-c D) on the pixel at the (``c_direct``, ``delta``) nodes (c = c1 + delta);
    ``ms_spread[gi][ch]`` (M, n_cd, n_x, N_DELTA, 2) the log block means of the peak's
    spread of the same two (:data:`SP_DIRECT`, :data:`SP_ATT`); ``f_of_x``, ``h_of_x`` the
    similarity factors (:func:`similarity_factors`) on ``fine_x``.

    With ``peak_orders`` (every order of the forward peak's spread, the model's
    :data:`~uwlab.model.multiple.PEAK_ORDERS`): ``log_direct[gi][ch]`` is (M, n_cd, n_x,
    N_DELTA), A E_qd / pi exp(-c D) (the lamp leg's spread makes it depend on the phase),
    and ``ms_spread`` holds the log of the spread sum_n K^{*n} * (. Poisson(n; delta D))
    over delta (its limit at delta = 0), the spread being delta times its interpolant.

    With ``double_backscatter`` (the volume light's second wide-angle scattering, the
    model's :data:`~uwlab.model.multiple.DOUBLE_BACKSCATTER`): ``f_of_x``, ``h_of_x`` are of
    the closure ``KAPPA_TWO_ORDERS``; the volume light is ``ms_back1[gi][ch]`` (M, n_cd,
    n_x), the log of the first wide-angle scattering's backscatter per unit b1 at the c1
    nodes (quasi-direct legs), plus b1^2 times :data:`MS_DOUBLE` of ``ms_tables``, the log
    of the second order per unit b1^2 at the c2 nodes (exactly quadratic in b1 at fixed
    c2 and phase); :data:`MS_BACKSCATTER` is unused.

    ``c_bounds[ch]`` (log c) and ``w_bounds[ch]`` are the box of c and single-scattering
    albedo the tables were laid out for (every order: c1 and c2 depend on w).
    """

    phase: str
    c_direct: list[UniformGrid]
    c_scatter: list[UniformGrid]
    x: UniformGrid
    log_direct: list[list[NDArray[np.float64]]]  # [group][ch] (M, n_cd)
    log_scatter: list[list[NDArray[np.float64]]]  # [group][ch] (M, n_cs, n_x)
    group_q: list[NDArray[np.float64]]
    has_direct: NDArray[np.bool_]
    build_seconds: float = 0.0
    orders: str = "single"
    c_bounds: list[tuple[float, float]] = field(default_factory=list)
    w_bounds: list[tuple[float, float]] = field(default_factory=list)
    log_att: list[NDArray[np.float64]] = field(default_factory=list)
    ms_tables: list[list[NDArray[np.float64]]] = field(default_factory=list)
    fine_x: UniformGrid | None = None
    f_of_x: NDArray[np.float64] | None = None
    h_of_x: NDArray[np.float64] | None = None
    delta: list[UniformGrid] = field(default_factory=list)
    ms_spread: list[list[NDArray[np.float64]]] = field(default_factory=list)
    peak_orders: bool = False
    double_backscatter: bool = False
    ms_back1: list[list[NDArray[np.float64]]] = field(default_factory=list)

    @property
    def n_channels(self) -> int:
        return len(self.c_direct)

    def effective(
        self, c: NDArray[np.float64], b: NDArray[np.float64], x: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(c1, c2, b1), each (W, C), of the waters (c, b) (W, C) at phase coordinates x (W,):
        the extinctions the direct and the scatter tables are read at and the scattering
        factor (single scattering: c, c, b)."""
        c = np.atleast_2d(np.asarray(c, np.float64))
        b = np.atleast_2d(np.asarray(b, np.float64))
        if self.orders == "single":
            return c, c, b
        assert self.fine_x is not None and self.f_of_x is not None and self.h_of_x is not None
        g = self.fine_x
        xx = np.clip(np.atleast_1d(np.asarray(x, np.float64)), g.lo, g.hi)
        i, w, _ = lagrange4(g.x0, g.dx, g.n, xx)
        idx = i[:, None] + np.arange(4)[None, :]
        f = np.sum(self.f_of_x[idx] * w, axis=1)[:, None]
        h = np.sum(self.h_of_x[idx] * w, axis=1)[:, None]
        return c - b * f, c - b * h, b * (1.0 - f)

    def inside(
        self,
        c: NDArray[np.float64],
        x: NDArray[np.float64],
        b: NDArray[np.float64] | None = None,
    ) -> NDArray[np.bool_]:
        """(W,) whether every channel's c (W, C) (with b (W, C), needed for every order) and
        the phase coordinate x (W,) are tabulated."""
        c = np.atleast_2d(c)
        x = np.atleast_1d(x)
        ok = (x >= self.x.lo) & (x <= self.x.hi)
        if self.orders == "single":
            c1 = c2 = c
        else:
            if b is None:
                raise CalibrationError("the all-orders surrogate needs b to tell what is tabulated")
            c1, c2, _ = self.effective(c, b, x)
            ok &= np.all((c1 > 0) & (c2 > 0), axis=1)
            dl = c - c1
            for ch in range(self.n_channels):
                ok &= dl[:, ch] <= self.delta[ch].hi
            c1 = np.maximum(c1, 1e-300)
            c2 = np.maximum(c2, 1e-300)
        l1, l2 = np.log(c1), np.log(c2)
        for ch in range(self.n_channels):
            gd, gs = self.c_direct[ch], self.c_scatter[ch]
            ok &= (l1[:, ch] >= gd.lo) & (l1[:, ch] <= gd.hi)
            ok &= (l2[:, ch] >= gs.lo) & (l2[:, ch] <= gs.hi)
        return np.asarray(ok, np.bool_)

    def radiance(
        self, c: NDArray[np.float64], b: NDArray[np.float64], x: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Model radiance (W, M, C) of every observation for W parameter sets.

        c, b : (W, C) [1/m]; x : (W,) phase coordinate (:func:`phase_to_x`). Light
        intensity scale 1.
        """
        c = np.atleast_2d(c)
        b = np.atleast_2d(b)
        x = np.atleast_1d(x)
        if self.orders != "single":
            return self._radiance_multiple(c, b, x)
        nw, nc = c.shape
        m = self.has_direct.size
        out = np.zeros((nw, m, nc))
        ix, wx, _ = lagrange4(self.x.x0, self.x.dx, self.x.n, x)  # (W,), (W, 4)
        for gi, q in enumerate(self.group_q):
            for ch in range(nc):
                lc = np.log(c[:, ch])
                logd = _interp_c(self.log_direct[gi][ch], self.c_direct[ch], lc)
                logs = _interp_cx(self.log_scatter[gi][ch], self.c_scatter[ch], lc, self.x, ix, wx)
                direct = np.where(self.has_direct[None, :], np.exp(logd), 0.0)
                out[:, :, ch] += q[ch] * (direct + b[:, ch : ch + 1] * np.exp(logs))
        return out

    def _radiance_multiple(
        self, c: NDArray[np.float64], b: NDArray[np.float64], x: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        nw, nc = c.shape
        m = self.has_direct.size
        out = np.zeros((nw, m, nc))
        c1, c2, b1 = self.effective(c, b, x)
        ix, wx, _ = lagrange4(self.x.x0, self.x.dx, self.x.n, x)
        for ch in range(nc):
            l1 = np.log(np.maximum(c1[:, ch], 1e-300))
            l2 = np.log(np.maximum(c2[:, ch], 1e-300))
            # the view leg: exp(-c D) = exp(-c1 D) exp(-dl D) unscattered on the pixel, the
            # rest (exp(-c1 D) - exp(-c D)) spread by the peak's kernel
            dl = c[:, ch] - c1[:, ch]
            i_d, w_d, _ = lagrange4(self.delta[ch].x0, self.delta[ch].dx, self.delta[ch].n, dl)
            att_t = _at_delta(_interp_c(self.log_att[ch], self.c_direct[ch], l1), i_d, w_d)
            b1c = b1[:, ch : ch + 1]
            delta = (c1[:, ch] - c2[:, ch])[:, None]
            for gi, q in enumerate(self.group_q):
                sp = _interp_cx(self.ms_spread[gi][ch], self.c_direct[ch], l1, self.x, ix, wx)
                if self.peak_orders:
                    logd = _at_delta(
                        _interp_cx(self.log_direct[gi][ch], self.c_direct[ch], l1, self.x, ix, wx),
                        i_d,
                        w_d,
                    )
                    spread = dl[:, None, None] * np.exp(_at_delta(sp, i_d, w_d))  # (W, M, 2)
                else:
                    logd = _at_delta(
                        _interp_c(self.log_direct[gi][ch], self.c_direct[ch], l1), i_d, w_d
                    )
                    spread = np.exp(sp[:, :, 0]) - np.exp(_at_delta(sp, i_d, w_d))
                att = np.exp(att_t)
                t = _interp_cx(self.ms_tables[gi][ch], self.c_scatter[ch], l2, self.x, ix, wx)
                # the peak spreads the board's light into the water beside it as well
                direct = (
                    np.where(self.has_direct[None, :], np.exp(logd), 0.0) + spread[..., SP_DIRECT]
                )
                if self.double_backscatter:
                    back1 = _interp_cx(self.ms_back1[gi][ch], self.c_direct[ch], l1, self.x, ix, wx)
                    volume = np.exp(back1) + b1c * np.exp(t[..., MS_DOUBLE])
                else:
                    volume = np.exp(t[..., MS_BACKSCATTER])
                scat = (
                    volume
                    + np.exp(t[..., MS_ESC]) * att
                    + np.exp(t[..., MS_ESC_SPREAD]) * spread[..., SP_ATT]
                    + np.exp(t[..., MS_BLUR] - delta * t[..., MS_SBAR])
                    + b1c * np.exp(t[..., MS_BLUR_ESC])
                )
                out[:, :, ch] += q[ch] * (direct + b1c * scat)
        return out


def _at_delta(
    table: NDArray[np.float64], i: NDArray[np.intp], w: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Cubic Lagrange over axis 2 (the delta nodes) of ``table`` (W, M, n_delta, ...) with
    the start indices (W,) and weights (W, 4) of :func:`lagrange4` -> (W, M, ...)."""
    idx = i[:, None] + np.arange(4)[None, :]  # (W, 4)
    sel = np.take_along_axis(
        table, idx.reshape(idx.shape[0], 1, 4, *([1] * (table.ndim - 3))), axis=2
    )
    wb = w.reshape(w.shape[0], 1, 4, *([1] * (table.ndim - 3)))
    return np.asarray(np.sum(sel * wb, axis=2), np.float64)


def lagrange_weights(grid: UniformGrid, sel: Sequence[int], nc: int) -> NDArray[np.float64]:
    """(nc*k, nc*n) block-diagonal Lagrange weights from the k selected nodes to all nodes
    (the polynomial of degree k - 1 through them, per channel)."""
    t = np.arange(grid.n, dtype=np.float64)
    xs = np.asarray(sel, dtype=np.float64)
    k = xs.size
    w = np.ones((k, grid.n))
    for a in range(k):
        for b in range(k):
            if b != a:
                w[a] *= (t - xs[b]) / (xs[a] - xs[b])
    out = np.zeros((nc * k, nc * grid.n))
    for ch in range(nc):
        out[ch * k : ch * k + k, ch * grid.n : (ch + 1) * grid.n] = w
    return out


#: every order: one blur node per this width in log c2 (at least 3, at most
#: MAX_BLUR_NODES: the wide first table only locates the MAP; single: 3 nodes)
