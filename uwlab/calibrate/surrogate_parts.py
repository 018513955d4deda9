"""Pieces of the water-fit surrogate's build: node layouts, blur sources (the irradiance
the board's blur spreads, per c node), the board field and the forward peak's sources.
Used by :func:`uwlab.calibrate.surrogate.build_surrogate`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RectBivariateSpline

from uwlab.calibrate.fit_model import (
    W_REF,
    BlurSource,
    block_mean,
    blur_bases,
    blur_basis,
    grid_water,
    unit_lights,
)
from uwlab.calibrate.fit_parameters import phase_of, x_to_phase
from uwlab.calibrate.registration import Registration
from uwlab.calibrate.surrogate_table import (
    N_FINE_X,
    UniformGrid,
    similarity_factors,
)
from uwlab.model import components as comp
from uwlab.model.double_backscatter import double_backscatter
from uwlab.model.geometry import Geometry, LightGeometry, trace_surfaces
from uwlab.model.peak_orders import (
    order_weights,
    spread_orders,
)
from uwlab.model.similar_waters import KAPPA, PSI_C, EffectiveWater, TruncatedPhase
from uwlab.model.tables import LightTable
from uwlab.optics.phase import PhaseFunction
from uwlab.optics.water import Water
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera
from uwlab.scene.surfaces import Plane

BLUR_NODE_SPAN = 0.3
MAX_BLUR_NODES = 6
#: the volume light's second order (smooth in c2 and in the phase): computed on this many
#: log c2 nodes per channel (over the channel's c2 window) and phase nodes (over the
#: phase window), expanded to the scatter table's nodes by the polynomial through them in
#: log; one evaluation per node pair (node k of every channel together)
DB_C_NODES = 3
DB_X_NODES = 2


def expand_blur(values: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Blur at the k nodes per channel (N, kC) -> at every scatter node (N, nC), in log."""
    lv = np.log(np.maximum(values, 1e-300))
    return np.exp(lv @ weights)


#: largest span (in log) of a line's node values that is expanded by the polynomial in
#: log; a wider line (a quantity that vanishes at some nodes: the log floor -690.8 next to
#: ordinary values) is expanded by the polynomial in value: the polynomial through -690.8
#: and -5 overshoots to +500 and beyond, and exp() of it is inf (the NaN log-probability of
#: the ff-7x5 all-orders fit, session 6)
LOG_EXPAND_SPAN = 10.0
#: the log floor of the tables (log 1e-300)
LOG_TINY = float(np.log(1e-300))


def expand_log(logs: NDArray[np.float64], w: NDArray[np.float64], axis: int) -> NDArray[np.float64]:
    """The polynomial expansion of ``logs`` (log values on k nodes along ``axis``) to n
    targets with the (k, n) weights ``w``, in log: by the polynomial in log where a line's
    k values span at most :data:`LOG_EXPAND_SPAN`, else by the polynomial in value
    (clipped at the floor, 1e-300), so a quantity that vanishes at some nodes stays bounded
    by its node values' scale instead of overflowing."""
    lg = np.moveaxis(np.asarray(logs, np.float64), axis, -1)
    out = lg @ w
    wild = (lg.max(axis=-1) - lg.min(axis=-1)) > LOG_EXPAND_SPAN
    if np.any(wild):
        out[wild] = np.log(np.maximum(np.exp(lg[wild]) @ w, 1e-300))
    return np.moveaxis(out, -1, axis)


def lagrange_at(nodes: NDArray[np.float64], targets: NDArray[np.float64]) -> NDArray[np.float64]:
    """(k, n) weights of the polynomial through the k ``nodes`` at the n ``targets``."""
    xs = np.asarray(nodes, np.float64)
    t = np.asarray(targets, np.float64)
    w = np.ones((xs.size, t.size))
    for a in range(xs.size):
        for b in range(xs.size):
            if b != a:
                w[a] *= (t - xs[b]) / (xs[a] - xs[b])
    return w


@dataclass
class BlurLayout:
    """Where the blur (the costliest component: one operator per phase node) is computed
    and how it is interpolated to the scatter table's nodes.

    ``c_nodes`` (k,) [1/m] are the blur's extinction nodes; with ``shared`` they serve every
    channel (the blur of a c node does not depend on the channel: one grid over the union of
    the channels' windows at the per-channel node spacing, used when it has fewer nodes
    than one grid per channel), else ``k / C`` per channel. ``w_arr`` (k, C n_cs) maps the
    log of a per-pixel blur at ``c_nodes`` to every channel's scatter nodes, ``w_ch``
    (C k', C n_cs) the log of a per-channel array (k' nodes each) block-diagonally.
    ``x_sel`` are the phase nodes where the operator is built and ``w_x`` (len(x_sel), n_x)
    the Lagrange weights (in log) from them to every phase node.
    """

    c_nodes: NDArray[np.float64]
    shared: bool
    w_arr: NDArray[np.float64]
    w_ch: NDArray[np.float64]
    x_sel: list[int]
    w_x: NDArray[np.float64]

    @classmethod
    def of(
        cls,
        gs: Sequence[UniformGrid],
        bsel: Sequence[int],
        blur_w: NDArray[np.float64],
        gx: UniformGrid,
    ) -> BlurLayout:
        """From the per-channel layout (``bsel`` of each channel's scatter grid ``gs``,
        weights ``blur_w``) and the phase grid ``gx``."""
        nc = len(gs)
        n_cs = gs[0].n
        k = len(bsel)
        spacing = max((g.nodes[bsel[-1]] - g.nodes[bsel[0]]) / max(k - 1, 1) for g in gs)
        lo = min(g.lo for g in gs)
        hi = max(g.hi for g in gs)
        n_u = max(3, int(np.ceil((hi - lo) / spacing - 1e-9)) + 1)
        if n_u < nc * k:
            u = np.linspace(lo, hi, n_u)
            per = [lagrange_at(u, g.nodes) for g in gs]
            w_ch = np.zeros((nc * n_u, nc * n_cs))
            for ch, w in enumerate(per):
                w_ch[ch * n_u : (ch + 1) * n_u, ch * n_cs : (ch + 1) * n_cs] = w
            c_nodes, shared, w_arr = np.exp(u), True, np.concatenate(per, axis=1)
        else:
            c_nodes = np.concatenate([np.exp(g.nodes[list(bsel)]) for g in gs])
            shared, w_arr, w_ch = False, blur_w, blur_w
        # the blur is smooth in the phase coordinate: operators on about 60 % of the phase
        # nodes (at least 4), interpolated in log by the polynomial through them
        n_bx = gx.n if gx.n <= 4 else max(4, int(np.ceil(0.6 * gx.n)))
        x_sel = sorted({int(v) for v in np.round(np.linspace(0, gx.n - 1, n_bx))})
        w_x = lagrange_at(gx.nodes[x_sel], gx.nodes)
        return cls(c_nodes, shared, w_arr, w_ch, x_sel, w_x)

    def values_at(
        self, logs: Sequence[NDArray[np.float64]], xi: int, w: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The values (not logs) at phase node ``xi`` and the scatter nodes of ``w``
        (:attr:`w_arr` or :attr:`w_ch`) from the logs (rows, k) at :attr:`x_sel` and the
        layout's c nodes, by :func:`expand_log` (phase, then c)."""
        at_x = expand_log(np.stack(list(logs), axis=-1), self.w_x[:, xi : xi + 1], -1)[..., 0]
        return np.asarray(np.exp(expand_log(at_x, w, -1)), np.float64)


def sigma_points(members: Sequence[NDArray[np.intp]], width: int) -> NDArray[np.float64]:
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


def board_grid_points(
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


def effective_windows(
    phase: str,
    c_windows: Sequence[tuple[float, float]],
    w_windows: Sequence[tuple[float, float]],
    x_window: tuple[float, float],
    *,
    kappa: float = KAPPA,
) -> tuple[
    list[tuple[float, float]],
    list[tuple[float, float]],
    UniformGrid,
    NDArray[np.float64],
    NDArray[np.float64],
]:
    """Windows of c1 and c2 that hold every (c, w, x) of the box, and f, h on a fine x grid
    (closure ``kappa``)."""
    fine = UniformGrid.spanning(x_window[0], x_window[1], N_FINE_X)
    f, h = similarity_factors(phase, fine.nodes, kappa=kappa)
    w1, w2 = [], []
    pad = 1.02
    for (lo, hi), (wlo, whi) in zip(c_windows, w_windows, strict=True):
        w1.append((lo * (1 - whi * f.max()) / pad, hi * (1 - wlo * f.min()) * pad))
        w2.append((lo * (1 - whi * h.max()) / pad, hi * (1 - wlo * h.min()) * pad))
    return w1, w2, fine, f, h


def nodes_for(window: tuple[float, float], ref: tuple[float, float], n: int, cap: int) -> int:
    """Nodes of a log grid over ``window`` at the node density of n nodes over ``ref``."""
    span = np.log(window[1] / window[0])
    span_ref = max(np.log(ref[1] / ref[0]), 1e-9)
    return int(min(cap, max(n, int(np.ceil((n - 1) * span / span_ref)) + 1)))


def sum_path_irradiance(c_nodes: NDArray[np.float64]) -> BlurSource:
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


def direct_irradiance(c_nodes: NDArray[np.float64]) -> BlurSource:
    def src(
        pts: NDArray[np.float64], nrm: NDArray[np.float64], lg: LightGeometry, lt: LightTable
    ) -> NDArray[np.float64]:
        return lg.irradiance(lt.intensity, c_nodes)

    return src


def board_field(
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


def spread_mean_esc(
    kernels: list[NDArray[np.float64]],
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
    *,
    shared: bool = False,
) -> NDArray[np.float64]:
    """E_sc (Ms, C * k) per unit b1 (``esc_unit`` (P, C * k) on the board grid, or with
    ``shared`` (P, k) for every channel) averaged as the peak spreads it into each
    observation: the spread of A W E_sc over that of A W, W = exp(-c1 D) - exp(-c D) at
    the middle of the c1 and delta windows (E_sc is smooth: the weight's shape matters to
    second order only), each order n of the peak (``kernels``, K^{*n}) with its Poisson
    share of W."""
    field_ = board_field(esc_unit, bx, by, reg)
    e = field_(geom.points, geom.hit.normal, geom.light_geom, geom.lights)  # (N, C * k)
    nc = len(gd)
    k = e.shape[1] if shared else e.shape[1] // nc
    d = np.where(geom.valid, geom.range, 0.0)
    basis = geom.hit.albedo
    n = len(kernels)
    src: list[list[NDArray[np.float64]]] = [[] for _ in range(n)]
    for ch in range(nc):
        c1 = float(np.exp(gd[ch].nodes[gd[ch].n // 2]))
        dl = 0.5 * gdl[ch].hi
        black = float(board.albedo_black[ch])
        a = black * basis[:, 0] + (float(board.albedo_white[ch]) - black) * basis[:, 1]
        e_ch = e if shared else e[:, ch * k : (ch + 1) * k]
        # sum over the orders: exp(-c1 D) (1 - exp(-dl D)) = exp(-c1 D) - exp(-c D)
        wn = order_weights(dl * d, n) * np.exp(-c1 * d)[None]
        for j in range(n):
            aw = np.where(geom.valid, a * wn[j], 0.0)
            src[j].append(np.concatenate([aw[:, None] * e_ch, aw[:, None]], 1))
    sp = spread_orders([np.concatenate(s_, axis=1) for s_ in src], [kernels], geom.shape)[0]
    out = []
    for ch in range(nc):
        wgt = None if flat is None else flat[:, ch]
        sm = block_mean(sp[:, ch * (k + 1) : (ch + 1) * (k + 1)], members, wgt)
        out.append(sm[:, :k] / np.maximum(sm[:, k:], 1e-300))
    return np.concatenate(out, axis=1)


def peak_sources(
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


def scatter_water(c_nodes: NDArray[np.float64], phase: PhaseFunction, orders: str) -> Water:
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


def blur_logs(
    blay: BlurLayout,
    camera: Camera,
    plane: Plane,
    geom: Geometry,
    lights: LightTable,
    used: NDArray[np.intp],
    *,
    orders: str,
    phase: str,
    gx: UniformGrid,
    board_pts: tuple[Any, ...],
    spread: tuple[Any, ...] | None,
) -> list[list[NDArray[np.float64]]]:
    """Per phase node of the layout (``blay.x_sel``): the logs of the blur of the two basis
    textures (``used`` pixels, (n_used, k) at ``blay.c_nodes``) and, every order, of the
    blur of sum_k s_k E_k and of E_sc per unit b1 and the peak-spread mean of E_sc
    (:func:`spread_mean_esc`, (Ms, C k'); ``spread`` holds the orders' kernels per phase
    node, :func:`peak_order_kernels`)."""
    bpts, bnorm, bx, by, reg = board_pts
    tiny = 1e-300
    out = []
    for xs in blay.x_sel:
        ph = phase_of(phase, float(x_to_phase(phase, gx.nodes[xs])))
        water_b = scatter_water(blay.c_nodes, ph, orders)
        if spread is None:
            arrs = list(blur_basis(camera, plane, geom, water_b, lights))
            out.append([np.log(np.maximum(a[used], tiny)) for a in arrs])
            continue
        kernels, gd, gdl, members, flat, board = spread
        # blur of E(c2), of sum_k s_k E_k(c2) (for the mean light path) and of E_sc per
        # unit b1, all with the scattered water's kernel
        esc_b = comp.scatter_irradiance_points(bpts, bnorm, water_b, lights)
        esc_unit = esc_b / water_b.scattering[None, :]
        pairs = blur_bases(
            camera,
            plane,
            geom,
            water_b,
            lights,
            [
                direct_irradiance(blay.c_nodes),
                sum_path_irradiance(blay.c_nodes),
                board_field(esc_unit, bx, by, reg),
            ],
        )
        logs = [np.log(np.maximum(a[used], tiny)) for pair in pairs for a in pair]
        esc_sp = spread_mean_esc(
            kernels[xs],
            geom,
            esc_unit,
            bx,
            by,
            reg,
            board,
            gd,
            gdl,
            members,
            flat,
            shared=blay.shared,
        )
        out.append([*logs, np.log(np.maximum(esc_sp, tiny))])
    return out


def second_order_logs(
    camera: Camera,
    plane: Plane | None,
    lights: Sequence[tuple[Any, float]],
    members: Sequence[NDArray[np.intp]],
    flat: NDArray[np.float64] | None,
    gs: Sequence[UniformGrid],
    gx: UniformGrid,
    phase: str,
    *,
    n_c: int = DB_C_NODES,
    n_x: int = DB_X_NODES,
) -> list[NDArray[np.float64]]:
    """Per channel (Ms, n_cs, n_x): the log block mean of the volume light's second
    wide-angle scattering per unit b1^2 (the model's own
    :func:`~uwlab.model.double_backscatter.double_backscatter` of the scattered water, b1
    p1 and extinction c2) at the scatter table's nodes ``gs[ch]`` (log c2) and ``gx``.

    It is evaluated on ``n_c`` log c2 nodes per channel (node k of every channel in one
    evaluation, a water of the frame's channels as the model's: its quadrature along the
    ray is laid out in optical depth of the clearest channel, so a channel's L2 depends
    on the others' c2 by a few %) and ``n_x`` phase nodes, and expanded by the polynomial
    through them in log (L2 is smooth in both); ``lights`` are the light group's (light,
    relative intensity) and ``plane`` the board (None: open water); ``flat`` (N, C)
    weights the block means as the direct's."""
    nc = len(gs)
    cn = [np.linspace(g.lo, g.hi, n_c) for g in gs]  # log c2 nodes per channel
    xn = np.linspace(gx.lo, gx.hi, n_x) if gx.hi > gx.lo else np.full(1, gx.lo)
    geom = trace_surfaces(
        camera, [] if plane is None else [plane], unit_lights(list(lights), nc), 2
    )
    logs = np.empty((nc, len(members), n_c, xn.size))
    for xi, xv in enumerate(xn):
        ph = phase_of(phase, float(x_to_phase(phase, xv)))
        for k in range(n_c):
            water = scatter_water(np.exp([cn[ch][k] for ch in range(nc)]), ph, "multiple")
            l2 = double_backscatter(geom, water) / water.scattering[None, :] ** 2  # (N, C)
            for ch in range(nc):
                wgt = None if flat is None else flat[:, ch]
                bm = block_mean(l2[:, ch : ch + 1], members, wgt)[:, 0]
                logs[ch, :, k, xi] = np.log(np.maximum(bm, 1e-300))
    wx = lagrange_at(xn, gx.nodes) if xn.size > 1 else np.ones((1, gx.n))
    return [
        expand_log(expand_log(logs[ch], lagrange_at(cn[ch], gs[ch].nodes), 1), wx, 2)
        for ch in range(nc)
    ]
