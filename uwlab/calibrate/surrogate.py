"""Fast surrogate of the image-formation model for the water fit.

The fit's forward model is the model of :mod:`uwlab.model` itself (the same component
functions and blur operator that :func:`uwlab.model.render` uses), tabulated once on a
parameter grid and interpolated. Three exact properties of the single-scattering model
make the table small:

* every component of channel ``ch`` depends only on that channel's extinction ``c`` and
  scattering ``b`` (and the shared phase function), so one evaluation of a
  :class:`~uwlab.optics.Water` whose channels are a grid of ``c`` values gives the whole
  grid at once;
* at fixed ``c`` the backscatter, blur and illumination-scatter components are exactly
  proportional to ``b`` (single scattering: ``beta = b p``), and the direct component does
  not depend on ``b`` nor on the phase function: the table is over ``c`` (and the phase
  parameter) only, ``b`` is an exact factor;
* all components are linear in the light intensity and in the albedo: the light-intensity
  scale and ``k`` are exact factors, and the board's albedo map
  ``A_ch(x) = black_ch + (white_ch - black_ch) T(x)`` is handled by two basis textures
  (1 and the board pattern ``T``).

The observations are block means of registered pixels
(:class:`~uwlab.calibrate.fit_frames.ObservationSet`). Per
observation the surrogate stores ``log`` of the block-mean direct radiance on a fine grid
in ``log c`` and ``log`` of the block-mean scattered radiance per unit ``b`` on a grid in
(``log c``, phase parameter); both are interpolated by 4-point Lagrange (cubic)
interpolation. Direct and blur are exact block means of per-pixel values; backscatter is
evaluated along each block's centroid ray and illumination scatter on a grid of board
points (interpolated bicubically in board coordinates) -- both smooth over a block.

Every order (``orders = "multiple"``, the model's default; :mod:`uwlab.model.multiple`)
keeps the same structure in the two similar waters of the trial water
(:class:`~uwlab.model.multiple.SimilarWaters`): with f and g1 of the truncated phase
function (functions of the phase parameter only), b1 = b (1 - f), c1 = c - b f (the
quasi-direct legs) and c2 = c1 - b1 kappa g1 (the legs after a wide-angle scattering).
Direct and the return leg of the illumination scatter are tabulated in c1, backscatter,
the scattered irradiance E_sc and the blur kernel in (c2, phase) per unit b1, which stays
an exact factor. The blur's source is A (E(c1) + E_sc) / pi: E(c1) = E(c2) exp(-(c1 - c2)
s) over light paths s is taken as the blur of E(c2) times exp(-(c1 - c2) s_bar), s_bar
the blurred-source mean light path (exact to first order in c1 - c2, a few 1e-4 here),
and the E_sc part, one more factor b1, is its own table.

The view leg is split as the model splits it (ADR 0006, step 3): of exp(-c1 D) the
unscattered exp(-c D) stays on the pixel and the rest is spread by the forward peak's
kernel (the model's own :func:`~uwlab.model.multiple.peak_kernel` and
:class:`~uwlab.model.multiple.PeakSpread`, one kernel per phase node). With
delta = c - c1 = b f, exp(-c D) = exp(-c1 D) exp(-delta D): the direct and the return leg
of the illumination scatter on the pixel are tabulated in (log c1, delta), their spread in
(log c1, x, delta) (computed on a few c1 nodes, interpolated in log like the blur; delta
by cubic Lagrange on :data:`N_DELTA` nodes from 0). The spread E_sc is the observation's
kernel-weighted mean of E_sc (:data:`MS_ESC_SPREAD`), at the middle of the windows.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RectBivariateSpline

from uwlab.calibrate.fit_footprint import shadow_interval
from uwlab.calibrate.fit_frames import FrameData, ObservationSet
from uwlab.calibrate.fit_model import (
    W_REF,
    BlurSource,
    basis_plane,
    block_mean,
    blur_bases,
    blur_basis,
    frame_geometry,
    grid_water,
    light_groups,
    unit_lights,
)
from uwlab.calibrate.fit_parameters import phase_of, x_to_phase
from uwlab.calibrate.registration import Registration
from uwlab.errors import CalibrationError
from uwlab.model import components as comp
from uwlab.model.geometry import Geometry, LightGeometry
from uwlab.model.multiple import (
    ORDERS,
    PSI_C,
    EffectiveWater,
    PeakSpread,
    SimilarWaters,
    TruncatedPhase,
    peak_kernel,
)
from uwlab.model.tables import LightTable
from uwlab.optics.phase import HenyeyGreenstein, PhaseFunction
from uwlab.optics.water import Water
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera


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
    out = np.empty((lc.size, m, *rest))
    flat = table.reshape(m, grid.n, -1)
    for i in np.unique(i_d):
        wsel = i_d == i
        blk = flat[:, i : i + 4]  # (M, 4, K)
        out[wsel] = np.tensordot(w_d[wsel], blk, axes=([1], [1])).reshape(-1, m, *rest)
    return out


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
    flat = table.reshape(m, grid.n, xgrid.n, -1)
    w2 = (w_s[:, :, None] * wx[:, None, :]).reshape(nw, 16)
    out = np.empty((nw, m, *rest))
    pairs = i_s * xgrid.n + ix
    for pr in np.unique(pairs):
        wsel = pairs == pr
        i, j = divmod(int(pr), xgrid.n)
        blk = flat[:, i : i + 4, j : j + 4].reshape(m, 16, -1)
        out[wsel] = np.tensordot(w2[wsel], blk, axes=([1], [1])).reshape(-1, m, *rest)
    return out


#: nodes of the fine phase grid of the similarity factors f and h (multiple orders)
N_FINE_X = 33
#: tables of the all-orders surrogate, per observation (last axis of ``ms_tables``)
MS_BACKSCATTER, MS_ESC, MS_BLUR, MS_SBAR, MS_BLUR_ESC, MS_ESC_SPREAD = range(6)
#: nodes in delta = c - c1 = b f (the peak-scattered share of the view leg, every order)
N_DELTA = 4
#: tables of the forward peak's spread (last axis of ``ms_spread``): of A E(c1) / pi
#: exp(-c D) and of A exp(-c D)
SP_DIRECT, SP_ATT = range(2)


def similarity_factors(
    phase: str, x: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """f and h (same shape as x) of :class:`~uwlab.model.multiple.SimilarWaters` at the
    phase coordinates x: b1 = b (1 - f), c1 = c - b f, c2 = c - b h, from the model's own
    similar waters of a unit water."""
    xs = np.atleast_1d(np.asarray(x, np.float64))
    f = np.empty(xs.shape)
    h = np.empty(xs.shape)
    for i, xv in enumerate(xs.ravel()):
        ph = phase_of(phase, float(x_to_phase(phase, xv)))
        sw = SimilarWaters.of(Water(np.array([0.5]), np.array([0.5]), ph, ("c",)))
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
    ``ms_tables[gi][ch]`` (M, n_cs, n_x, 6) the tables :data:`MS_BACKSCATTER` (log, per
    unit b1), :data:`MS_ESC` (log E_sc / pi per unit b1), :data:`MS_BLUR` (log blur of
    A E(c2), per unit b1), :data:`MS_SBAR` (its mean light path s_bar [m]),
    :data:`MS_BLUR_ESC` (log blur of A E_sc, per unit b1^2) and :data:`MS_ESC_SPREAD` (log
    of E_sc / pi as the peak's spread weights it); ``log_direct[gi][ch]`` and
    ``log_att[ch]`` (M, n_cd, N_DELTA) the log block means of A E / pi exp(-c D) and
    A exp(-c D) on the pixel at the (``c_direct``, ``delta``) nodes (c = c1 + delta);
    ``ms_spread[gi][ch]`` (M, n_cd, n_x, N_DELTA, 2) the log block means of the peak's
    spread of the same two (:data:`SP_DIRECT`, :data:`SP_ATT`); ``f_of_x``, ``h_of_x`` the
    similarity factors (:func:`similarity_factors`) on ``fine_x``.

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
                logd = _at_delta(
                    _interp_c(self.log_direct[gi][ch], self.c_direct[ch], l1), i_d, w_d
                )
                sp = _interp_cx(self.ms_spread[gi][ch], self.c_direct[ch], l1, self.x, ix, wx)
                spread = np.exp(sp[:, :, 0]) - np.exp(_at_delta(sp, i_d, w_d))  # (W, M, 2)
                att = np.exp(att_t)
                t = _interp_cx(self.ms_tables[gi][ch], self.c_scatter[ch], l2, self.x, ix, wx)
                direct = np.where(
                    self.has_direct[None, :], np.exp(logd) + spread[..., SP_DIRECT], 0.0
                )
                scat = (
                    np.exp(t[..., MS_BACKSCATTER])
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


def _lagrange_weights(grid: UniformGrid, sel: Sequence[int], nc: int) -> NDArray[np.float64]:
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
BLUR_NODE_SPAN = 0.3
MAX_BLUR_NODES = 6


def _expand_blur(values: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Blur at the k nodes per channel (N, kC) -> at every scatter node (N, nC), in log."""
    lv = np.log(np.maximum(values, 1e-300))
    return np.exp(lv @ weights)


def _sigma_points(members: Sequence[NDArray[np.intp]], width: int) -> NDArray[np.float64]:
    """(M, 4, 2) pixel positions (u, v): centroid +/- sqrt(2 lambda_i) e_i of each member
    set's covariance -- equal-weight points whose mean of a quadratic field is its exact
    mean over the set."""
    out = np.empty((len(members), 4, 2))
    for i, m in enumerate(members):
        v, u = np.divmod(m, width)
        pts = np.stack([u, v], axis=1).astype(np.float64)
        c = pts.mean(axis=0)
        cov = np.cov(pts.T, bias=True) if m.size > 1 else np.zeros((2, 2))
        lam, vec = np.linalg.eigh(np.atleast_2d(cov))
        lam = np.maximum(lam, 0.0)
        d0 = np.sqrt(2 * lam[0]) * vec[:, 0]
        d1 = np.sqrt(2 * lam[1]) * vec[:, 1]
        out[i] = [c + d0, c - d0, c + d1, c - d1]
    return out


def _board_grid_points(
    board: Board, reg: Registration, spacing: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    w, h = board.size_m
    nx = max(4, int(np.ceil(w / spacing)) + 1)
    ny = max(4, int(np.ceil(h / spacing)) + 1)
    gx = np.linspace(0.0, w, nx)
    gy = np.linspace(0.0, h, ny)
    xx, yy = np.meshgrid(gx, gy, indexing="ij")
    pb = np.stack([xx.reshape(-1), yy.reshape(-1), np.zeros(xx.size)], axis=1)
    pc = pb @ reg.R.T + reg.t
    return gx, gy, pc


def _effective_windows(
    phase: str,
    c_windows: Sequence[tuple[float, float]],
    w_windows: Sequence[tuple[float, float]],
    x_window: tuple[float, float],
) -> tuple[
    list[tuple[float, float]],
    list[tuple[float, float]],
    UniformGrid,
    NDArray[np.float64],
    NDArray[np.float64],
]:
    """Windows of c1 and c2 that hold every (c, w, x) of the box, and f, h on a fine x grid."""
    fine = UniformGrid.spanning(x_window[0], x_window[1], N_FINE_X)
    f, h = similarity_factors(phase, fine.nodes)
    w1, w2 = [], []
    pad = 1.02
    for (lo, hi), (wlo, whi) in zip(c_windows, w_windows, strict=True):
        w1.append((lo * (1 - whi * f.max()) / pad, hi * (1 - wlo * f.min()) * pad))
        w2.append((lo * (1 - whi * h.max()) / pad, hi * (1 - wlo * h.min()) * pad))
    return w1, w2, fine, f, h


def _nodes_for(window: tuple[float, float], ref: tuple[float, float], n: int, cap: int) -> int:
    """Nodes of a log grid over ``window`` at the node density of n nodes over ``ref``."""
    span = np.log(window[1] / window[0])
    span_ref = max(np.log(ref[1] / ref[0]), 1e-9)
    return int(min(cap, max(n, int(np.ceil((n - 1) * span / span_ref)) + 1)))


def _sum_path_irradiance(c_nodes: NDArray[np.float64]) -> BlurSource:
    """Blur source sum_k s_k E_k(c) (per light path s_k): the derivative of E in c."""

    def src(
        pts: NDArray[np.float64], nrm: NDArray[np.float64], lg: LightGeometry, lt: LightTable
    ) -> NDArray[np.float64]:
        out = np.zeros((lg.s.shape[1], c_nodes.size))
        for k in range(lg.s.shape[0]):
            out += (
                (lg.g[k] * lg.s[k])[:, None]
                * lt.intensity[k][None, :]
                * np.exp(-lg.s[k][:, None] * c_nodes[None, :])
            )
        return out

    return src


def _direct_irradiance(c_nodes: NDArray[np.float64]) -> BlurSource:
    def src(
        pts: NDArray[np.float64], nrm: NDArray[np.float64], lg: LightGeometry, lt: LightTable
    ) -> NDArray[np.float64]:
        return lg.irradiance(lt.intensity, c_nodes)

    return src


def _board_field(
    values: NDArray[np.float64],
    bx: NDArray[np.float64],
    by: NDArray[np.float64],
    reg: Registration,
) -> BlurSource:
    """Blur source: a field on the board grid (P, n) interpolated bicubically at the points."""
    splines = [
        RectBivariateSpline(bx, by, values[:, j].reshape(bx.size, by.size), kx=3, ky=3)
        for j in range(values.shape[1])
    ]
    w, h = bx[-1], by[-1]

    def src(
        pts: NDArray[np.float64], nrm: NDArray[np.float64], lg: LightGeometry, lt: LightTable
    ) -> NDArray[np.float64]:
        q = (pts - reg.t) @ reg.R
        qx = np.clip(q[:, 0], 0.0, w)
        qy = np.clip(q[:, 1], 0.0, h)
        out = np.stack([sp.ev(qx, qy) for sp in splines], axis=1)
        return np.asarray(np.maximum(out, 0.0), np.float64)

    return src


def _spread_mean_esc(
    spreader: PeakSpread,
    geom: Geometry,
    esc_unit: NDArray[np.float64],
    bx: NDArray[np.float64],
    by: NDArray[np.float64],
    reg: Registration,
    board: Board,
    gd: Sequence[UniformGrid],
    gdl: Sequence[UniformGrid],
    members: Sequence[NDArray[np.intp]],
    flat: NDArray[np.float64] | None,
) -> NDArray[np.float64]:
    """E_sc (Ms, C * k) per unit b1 (``esc_unit`` (P, C * k) on the board grid) averaged as
    the peak spreads it into each observation: the spread of A W E_sc over that of A W,
    W = exp(-c1 D) - exp(-c D) at the middle of the c1 and delta windows (E_sc is smooth:
    the weight's shape matters to second order only)."""
    field_ = _board_field(esc_unit, bx, by, reg)
    e = field_(geom.points, geom.hit.normal, geom.light_geom, geom.lights)  # (N, C * k)
    nc = len(gd)
    k = e.shape[1] // nc
    d = np.where(geom.valid, geom.range, 0.0)
    basis = geom.hit.albedo
    src = []
    for ch in range(nc):
        c1 = float(np.exp(gd[ch].nodes[gd[ch].n // 2]))
        dl = 0.5 * gdl[ch].hi
        black = float(board.albedo_black[ch])
        a = black * basis[:, 0] + (float(board.albedo_white[ch]) - black) * basis[:, 1]
        aw = np.where(geom.valid, a * (np.exp(-c1 * d) - np.exp(-(c1 + dl) * d)), 0.0)
        src.append(np.concatenate([aw[:, None] * e[:, ch * k : (ch + 1) * k], aw[:, None]], 1))
    sp = spreader.apply(np.ascontiguousarray(np.concatenate(src, axis=1)))
    out = []
    for ch in range(nc):
        wgt = None if flat is None else flat[:, ch]
        sm = block_mean(sp[:, ch * (k + 1) : (ch + 1) * (k + 1)], members, wgt)
        out.append(sm[:, :k] / np.maximum(sm[:, k:], 1e-300))
    return np.concatenate(out, axis=1)


def _peak_sources(
    geom: Geometry,
    dg: NDArray[np.float64],
    cd_all: NDArray[np.float64],
    n_cd: int,
    ssel: Sequence[int],
    gdl: Sequence[UniformGrid],
    board: Board,
) -> NDArray[np.float64]:
    """Per-pixel sources (N, C * n_sp * N_DELTA * 2) of the peak's spread, per channel
    (albedo A_ch of the basis textures), c1 spread node, delta node and :data:`SP_DIRECT` /
    :data:`SP_ATT`: A E(c1) / pi exp(-c D) and A exp(-c D), c = c1 + delta; 0 off the
    surface. ``dg`` (N, C * n_cd) is E(c1) / pi exp(-c1 D) at the c1 nodes ``cd_all``."""
    d = np.where(geom.valid, geom.range, 0.0)
    basis = geom.hit.albedo
    out = []
    for ch in range(len(gdl)):
        black = float(board.albedo_black[ch])
        a = black * basis[:, 0] + (float(board.albedo_white[ch]) - black) * basis[:, 1]
        a = np.where(geom.valid, a, 0.0)
        cols = [ch * n_cd + k for k in ssel]
        x1 = dg[:, cols] * a[:, None]  # (N, n_sp)
        at1 = np.exp(-d[:, None] * cd_all[None, cols]) * a[:, None]
        view = np.exp(-d[:, None] * gdl[ch].nodes[None, :])  # (N, N_DELTA)
        blk = np.stack(
            [x1[:, :, None] * view[:, None, :], at1[:, :, None] * view[:, None, :]], axis=-1
        )
        out.append(blk.reshape(d.size, -1))
    return np.ascontiguousarray(np.concatenate(out, axis=1))


def _scatter_water(c_nodes: NDArray[np.float64], phase: PhaseFunction, orders: str) -> Water:
    """Tabulation water at extinction nodes: single, the water itself; every order, the
    scattered water of :class:`~uwlab.model.multiple.SimilarWaters` (truncated phase
    function, extinction c2 given)."""
    if orders == "single":
        return grid_water(c_nodes, phase)
    c = np.asarray(c_nodes, np.float64)
    return EffectiveWater(
        c * (1 - W_REF),
        c * W_REF,
        TruncatedPhase(phase, PSI_C),
        tuple(f"n{i}" for i in range(c.size)),
        attenuation=c,
    )


def build_surrogate(
    frames: Sequence[FrameData],
    obs: ObservationSet,
    board: Board,
    camera: Camera,
    *,
    phase: str,
    c_windows: Sequence[tuple[float, float]],
    x_window: tuple[float, float],
    n_c_direct: int = 16,
    n_c_scatter: int = 6,
    n_x: int = 8,
    isc_spacing_m: float | None = None,
    board_shadow: bool = True,
    orders: str = "single",
    w_windows: Sequence[tuple[float, float]] | None = None,
    progress: Callable[[str], None] | None = None,
) -> Surrogate:
    """Tabulate the model for every observation.

    Parameters
    ----------
    frames, obs : the frames at the fit resolution and their observations
    board : Board
    camera : Camera
        The camera at the fit resolution.
    phase : {"hg", "ff"}
    c_windows : per channel (c_lo, c_hi) [1/m]
        Range of extinction tabulated (log-uniform nodes).
    x_window : (x_lo, x_hi)
        Range of the phase coordinate (:func:`phase_to_x`).
    n_c_direct, n_c_scatter, n_x : int
        Nodes of the direct table in log c, of the scatter table in log c and in x (every
        order: at that density over the wider c1 and c2 windows, at most twice as many).
    isc_spacing_m : float, optional
        Spacing of the board points where the illumination scatter is evaluated
        (default: one square).
    board_shadow : bool
        Open-water lines of sight lose the stretch the board shades from each light.
    orders : {"single", "multiple"}
        The model's scattering orders (:data:`uwlab.model.multiple.ORDERS`), as the rig's
        or scene's ``[model] orders``.
    w_windows : per channel (w_lo, w_hi), optional
        Every order: the range of single-scattering albedo the tables must hold (c1 and
        c2 depend on it); default (0.05, 0.95).
    progress : callable (message), optional
        Called once per frame.
    """
    t0 = time.perf_counter()
    if orders not in ORDERS:
        raise CalibrationError(f"`orders` must be one of {', '.join(ORDERS)}, got {orders!r}")
    multiple = orders == "multiple"
    nc = len(c_windows)
    wwin = [(0.05, 0.95)] * nc if w_windows is None else list(w_windows)
    wwin = [(float(max(lo, 0.0)), float(min(hi, 0.999))) for lo, hi in wwin]
    if multiple:
        win1, win2, fine, f_fine, h_fine = _effective_windows(phase, c_windows, wwin, x_window)
        n_cd = max(
            _nodes_for(w, r, n_c_direct, 2 * n_c_direct)
            for w, r in zip(win1, c_windows, strict=True)
        )
        n_cs = max(
            _nodes_for(w, r, n_c_scatter, 2 * n_c_scatter)
            for w, r in zip(win2, c_windows, strict=True)
        )
    else:
        win1 = win2 = list(c_windows)
        fine, f_fine, h_fine = None, None, None
        n_cd, n_cs = n_c_direct, n_c_scatter
    gd = [UniformGrid.spanning(np.log(lo), np.log(hi), n_cd) for lo, hi in win1]
    gs = [UniformGrid.spanning(np.log(lo), np.log(hi), n_cs) for lo, hi in win2]
    gx = UniformGrid.spanning(x_window[0], x_window[1], n_x)
    # every order: delta = c - c1 = b f from 0 to its largest value in the box, and the
    # peak's spread on a few c1 nodes (smooth in c1, like the blur), interpolated in log
    gdl = (
        [
            UniformGrid.spanning(0.0, hi * whi * float(f_fine.max()) * 1.02 + 1e-9, N_DELTA)
            for (_, hi), (_, whi) in zip(c_windows, wwin, strict=True)
        ]
        if multiple and f_fine is not None
        else []
    )
    n_sp = int(
        np.clip(
            np.ceil(max(g.hi - g.lo for g in gd) / BLUR_NODE_SPAN) + 1, 3, min(n_cd, MAX_BLUR_NODES)
        )
    )
    ssel = [int(v) for v in np.round(np.linspace(0, n_cd - 1, n_sp))]
    sp_w = _lagrange_weights(gd[0], ssel, 1)  # (n_sp, n_cd)
    cd_all = np.concatenate([np.exp(g.nodes) for g in gd])
    cs_all = np.concatenate([np.exp(g.nodes) for g in gs])
    # the blur (the costliest component, smooth in c) on 3 nodes per channel (every order:
    # one per BLUR_NODE_SPAN of the wider c2 window), interpolated by the polynomial
    # through them in log c to the scatter nodes (its log is nearly linear in c)
    n_blur = 3
    if multiple:
        span = max(g.hi - g.lo for g in gs)
        n_blur = int(np.clip(np.ceil(span / BLUR_NODE_SPAN) + 1, 3, min(n_cs, MAX_BLUR_NODES)))
    bsel = (
        [0, (n_cs - 1) // 2, n_cs - 1]
        if n_blur == 3
        else [int(v) for v in np.round(np.linspace(0, n_cs - 1, n_blur))]
    )
    cb_all = np.concatenate([np.exp(g.nodes[bsel]) for g in gs])
    cb_cols = np.concatenate([ch * n_cs + np.array(bsel) for ch in range(nc)])
    blur_w = _lagrange_weights(gs[0], bsel, nc)
    spacing = board.square_m if isc_spacing_m is None else isc_spacing_m
    # light groups must agree over frames (same rig), intensities may differ per frame
    groups0 = light_groups(frames[0].lights)
    group_q = [q for _, q in groups0]
    m = obs.n_obs
    tiny = 1e-300
    log_tiny = float(np.log(tiny))
    n_dl = N_DELTA if multiple else 1
    dshape = (m, n_cd, n_dl) if multiple else (m, n_cd)
    log_direct = [[np.full(dshape, log_tiny) for _ in range(nc)] for _ in group_q]
    ms_spread = [
        [np.full((m, n_cd, n_x, N_DELTA, 2), log_tiny) for _ in range(nc)] for _ in group_q
    ]
    log_scatter = [[np.full((m, n_cs, n_x), log_tiny) for _ in range(nc)] for _ in group_q]
    log_att = [np.full(dshape, log_tiny) for _ in range(nc)]
    ms_tables = [[np.full((m, n_cs, n_x, 6), log_tiny) for _ in range(nc)] for _ in group_q]
    if multiple:
        for gi in range(len(group_q)):
            for ch in range(nc):
                ms_tables[gi][ch][..., MS_SBAR] = 0.0
    for fi, f in enumerate(frames):
        sel = np.flatnonzero(obs.frame == fi)
        if sel.size == 0:
            continue
        if progress is not None:
            progress(f"surrogate: frame {fi + 1}/{len(frames)} ({f.name})")
        members = [obs.members[i] for i in sel]
        alb = obs.albedo[sel]  # (Ms, C)
        is_board = obs.kind[sel] == 1
        groups = light_groups(f.lights)
        if len(groups) != len(group_q):
            raise CalibrationError(f"{f.name}: light spectra differ from the first frame's")
        board_seen = not f.open_water
        plane = basis_plane(board, f.registration) if board_seen else None
        flat = None if f.flat is None else f.flat.reshape(-1, f.flat.shape[-1])
        # footprint-mean albedo per pixel (None: the observation's one albedo)
        palb = f.pixel_albedo(board) if board_seen else None
        # 4 sigma points per observation (exact block mean of a quadratic field) and
        # their ranges on the board plane
        h_img, w_img = f.registration.image_shape
        uv = _sigma_points(members, w_img).reshape(-1, 2)  # (Ms * 4, 2)
        dirs = camera.rays_at(uv[:, 0], uv[:, 1]).reshape(-1, 3)
        board4 = np.repeat(is_board, 4)
        reg = f.registration
        if plane is not None:
            chit = plane.intersect(dirs, 2)
            tmax = np.where(board4 & np.isfinite(chit.t), chit.t, np.inf)
            # board coordinates of the centroids, for the illumination-scatter interpolation
            cpts = dirs * np.where(np.isfinite(tmax), tmax, 0.0)[:, None]
            cboard = (cpts - reg.t) @ reg.R
            bx, by, bpts = _board_grid_points(board, reg, spacing)
            bnorm = np.tile(reg.normal, (bpts.shape[0], 1))
        else:
            tmax = np.full(dirs.shape[0], np.inf)
        for gi, ((members_l, _), q) in enumerate(zip(groups, group_q, strict=True)):
            if not np.allclose(groups[gi][1], q, rtol=1e-9, atol=1e-12):
                raise CalibrationError(f"{f.name}: light spectra differ from the first frame's")
            lt_s = unit_lights(members_l, cs_all.size)
            # open water beside the board: the board shades part of the line of sight
            shadows = (
                [
                    shadow_interval(
                        dirs, lt.position, reg.R, reg.t, board.size_m, ~board4 & board_shadow
                    )
                    for lt, _ in members_l
                ]
                if plane is not None
                else []
            )
            if plane is None:
                # open-water frame: backscatter only (no surface in view)
                for xi, xv in enumerate(gx.nodes):
                    ph = phase_of(phase, float(x_to_phase(phase, xv)))
                    water_s = _scatter_water(cs_all, ph, orders)
                    bvec = water_s.scattering
                    bs = comp.backscatter_rays(dirs, tmax, water_s, lt_s)
                    bs = bs.reshape(sel.size, 4, -1).mean(axis=1)
                    for ch in range(nc):
                        cols = slice(ch * n_cs, (ch + 1) * n_cs)
                        bsw = (
                            bs[:, cols]
                            if flat is None
                            else bs[:, cols] * block_mean(flat[:, ch : ch + 1], members)
                        )
                        lv = np.log(np.maximum(bsw / bvec[None, cols], tiny))
                        if multiple:
                            ms_tables[gi][ch][sel, :, xi, MS_BACKSCATTER] = lv
                        else:
                            log_scatter[gi][ch][sel, :, xi] = lv
                continue
            # ---- direct (phase independent) on the fine c grid (c1 for every order)
            lt_d = unit_lights(members_l, cd_all.size)
            geom_d = frame_geometry(camera, plane, lt_d)
            water_d = grid_water(cd_all, HenyeyGreenstein(0.0))
            dg = comp.direct_gain(geom_d, water_d)  # (N, n_all)  E/pi exp(-cD), albedo 1
            dd = np.where(geom_d.valid, geom_d.range, 0.0)
            for ch in range(nc):
                cols = slice(ch * n_cd, (ch + 1) * n_cd)
                wgt = None if flat is None else flat[:, ch]
                # every order: E(c1) / pi exp(-c1 D) exp(-delta D) at the delta nodes
                views = [np.exp(-dd * dl)[:, None] for dl in gdl[ch].nodes] if multiple else [1.0]
                for li, view in enumerate(views):
                    if palb is None:
                        dm = block_mean(dg[:, cols] * view, members, wgt) * alb[:, ch : ch + 1]
                    else:
                        dm = block_mean(dg[:, cols] * view * palb[:, ch : ch + 1], members, wgt)
                    lv = np.log(np.maximum(dm, tiny))
                    if multiple:
                        log_direct[gi][ch][sel, :, li] = lv
                    else:
                        log_direct[gi][ch][sel] = lv
            if multiple and gi == 0:
                # the return leg of the illumination scatter, exp(-c D) = exp(-c1 D)
                # exp(-delta D) on the pixel, on the (c1, delta) grid
                att_d = np.exp(-dd[:, None] * cd_all[None, :])
                att_d[~geom_d.valid] = 0.0
                for ch in range(nc):
                    cols = slice(ch * n_cd, (ch + 1) * n_cd)
                    wgt = None if flat is None else flat[:, ch]
                    for li, dl in enumerate(gdl[ch].nodes):
                        av = att_d[:, cols] * np.exp(-dd * dl)[:, None]
                        if palb is None:
                            am = block_mean(av, members, wgt) * alb[:, ch : ch + 1]
                        else:
                            am = block_mean(av * palb[:, ch : ch + 1], members, wgt)
                        log_att[ch][sel, :, li] = np.log(np.maximum(am, tiny))
            # ---- scatter per unit b (b1) on the (c, x) grid
            geom_s = frame_geometry(camera, plane, lt_s)
            if f.pattern is not None:
                # blur sources: the box-filtered pattern, not the one at the pixel centre
                tp = np.where(np.isfinite(f.pattern), f.pattern, 0.0)
                geom_s.hit.albedo = np.stack([np.ones_like(tp), tp], axis=-1)
            lt_b = unit_lights(members_l, cb_all.size)
            depth = np.where(geom_s.valid, geom_s.range, 0.0)
            att = np.exp(-depth[:, None] * cs_all[None, :])  # (N, n_all)
            att[~geom_s.valid] = 0.0
            if multiple:
                # sources of the peak's spread (the blur's albedo): A E(c1) / pi exp(-c1 D)
                # exp(-delta D) and A exp(-c1 D) exp(-delta D) on the c1 spread nodes
                spread_src = _peak_sources(geom_s, dg, cd_all, n_cd, ssel, gdl, board)
                focal = float(np.sqrt(camera.fx * camera.fy))
                # the model's own peak kernel and spread (AllOrdersAssembly.blur), one kernel
                # per phase node; the sources' transform shared by all of them
                kernels = [
                    peak_kernel(
                        phase_of(phase, float(x_to_phase(phase, xv))), focal, max(geom_s.shape)
                    )
                    for xv in gx.nodes
                ]
                spreads = PeakSpread(kernels[0], geom_s.shape).apply_each(spread_src, kernels)
            for xi, xv in enumerate(gx.nodes):
                ph = phase_of(phase, float(x_to_phase(phase, xv)))
                if multiple:
                    spreader = PeakSpread(kernels[xi], geom_s.shape)
                    spread = next(spreads)  # (N, C * n_sp * N_DELTA * 2)
                    per_ch = n_sp * N_DELTA * 2
                    for ch in range(nc):
                        wgt = None if flat is None else flat[:, ch]
                        sm = block_mean(spread[:, ch * per_ch : (ch + 1) * per_ch], members, wgt)
                        lv = np.log(np.maximum(sm, tiny)).reshape(sel.size, n_sp, N_DELTA, 2)
                        ms_spread[gi][ch][sel, :, xi] = np.einsum("mkdt,kn->mndt", lv, sp_w)
                water_s = _scatter_water(cs_all, ph, orders)
                bvec = water_s.scattering
                bs4 = comp.backscatter_rays(dirs, tmax, water_s, lt_s)  # (Ms * 4, n_all)
                for member, (t_in, t_out) in zip(members_l, shadows, strict=True):
                    sh = np.isfinite(t_in)
                    if np.any(sh):
                        lt1 = unit_lights([member], cs_all.size)
                        bs4[sh] -= comp.backscatter_rays(
                            dirs[sh], t_out[sh], water_s, lt1
                        ) - comp.backscatter_rays(dirs[sh], t_in[sh], water_s, lt1)
                bs = bs4.reshape(sel.size, 4, -1).mean(axis=1)
                esc = comp.scatter_irradiance_points(bpts, bnorm, water_s, lt_s)  # (P, n_all)
                esc_c = np.empty((sel.size * 4, cs_all.size))
                for j in range(cs_all.size):
                    spl = RectBivariateSpline(
                        bx, by, esc[:, j].reshape(bx.size, by.size), kx=3, ky=3
                    )
                    esc_c[:, j] = spl.ev(cboard[:, 0], cboard[:, 1])
                esc_c[~board4] = 0.0
                esc_c = esc_c.reshape(sel.size, 4, -1).mean(axis=1)
                water_b = _scatter_water(cb_all, ph, orders)
                if multiple:
                    # blur of E(c2), of sum_k s_k E_k(c2) (for the mean light path) and of
                    # E_sc per unit b1, all with the scattered water's kernel
                    esc_unit = esc[:, cb_cols] / water_b.scattering[None, :]
                    (b1s, bts), (p1s, pts_), (e1s, ets) = blur_bases(
                        camera,
                        plane,
                        geom_s,
                        water_b,
                        lt_b,
                        [
                            _direct_irradiance(cb_all),
                            _sum_path_irradiance(cb_all),
                            _board_field(esc_unit, bx, by, reg),
                        ],
                    )
                    p1 = _expand_blur(p1s, blur_w)
                    pt_ = _expand_blur(pts_, blur_w)
                    e1 = _expand_blur(e1s, blur_w)
                    et = _expand_blur(ets, blur_w)
                    esc_sp = _expand_blur(
                        _spread_mean_esc(
                            spreader, geom_s, esc_unit, bx, by, reg, board, gd, gdl, members, flat
                        ),
                        blur_w,
                    )  # (Ms, C * n_cs)
                else:
                    b1s, bts = blur_basis(camera, plane, geom_s, water_b, lt_b)
                b1 = _expand_blur(b1s, blur_w)
                bt = _expand_blur(bts, blur_w)
                for ch in range(nc):
                    cols = slice(ch * n_cs, (ch + 1) * n_cs)
                    wgt = None if flat is None else flat[:, ch]
                    white = float(board.albedo_white[ch])
                    black = float(board.albedo_black[ch])
                    blur = block_mean(
                        black * b1[:, cols] + (white - black) * bt[:, cols], members, wgt
                    )
                    bsw = (
                        bs[:, cols]
                        if flat is None
                        else bs[:, cols] * block_mean(flat[:, ch : ch + 1], members)
                    )
                    bv = bvec[None, cols]
                    if multiple:
                        tb = ms_tables[gi][ch]
                        blur_p = block_mean(
                            black * p1[:, cols] + (white - black) * pt_[:, cols], members, wgt
                        )
                        blur_e = block_mean(
                            black * e1[:, cols] + (white - black) * et[:, cols], members, wgt
                        )
                        tb[sel, :, xi, MS_BACKSCATTER] = np.log(np.maximum(bsw / bv, tiny))
                        tb[sel, :, xi, MS_ESC] = np.log(
                            np.maximum(esc_c[:, cols] / bv / np.pi, tiny)
                        )
                        tb[sel, :, xi, MS_BLUR] = np.log(np.maximum(blur / bv, tiny))
                        tb[sel, :, xi, MS_SBAR] = np.where(
                            blur > tiny, blur_p / np.maximum(blur, tiny), 0.0
                        )
                        tb[sel, :, xi, MS_BLUR_ESC] = np.log(np.maximum(blur_e / bv, tiny))
                        tb[sel, :, xi, MS_ESC_SPREAD] = np.log(
                            np.maximum(esc_sp[:, cols] / np.pi, tiny)
                        )
                        continue
                    attm = block_mean(att[:, cols], members, wgt)
                    if palb is None:
                        isc = alb[:, ch : ch + 1] * esc_c[:, cols] / np.pi * attm
                    else:
                        isc = (
                            block_mean(att[:, cols] * palb[:, ch : ch + 1], members, wgt)
                            * esc_c[:, cols]
                            / np.pi
                        )
                    tot = (bsw + isc + blur) / bv
                    log_scatter[gi][ch][sel, :, xi] = np.log(np.maximum(tot, tiny))
    return Surrogate(
        phase=phase,
        c_direct=gd,
        c_scatter=gs,
        x=gx,
        log_direct=log_direct,
        log_scatter=log_scatter,
        group_q=group_q,
        has_direct=obs.kind == 1,
        build_seconds=time.perf_counter() - t0,
        orders=orders,
        c_bounds=[(float(np.log(lo)), float(np.log(hi))) for lo, hi in c_windows],
        w_bounds=[(float(lo), float(hi)) for lo, hi in wwin],
        log_att=log_att if multiple else [],
        delta=gdl,
        ms_spread=ms_spread if multiple else [],
        ms_tables=ms_tables if multiple else [],
        fine_x=fine,
        f_of_x=f_fine,
        h_of_x=h_fine,
    )
