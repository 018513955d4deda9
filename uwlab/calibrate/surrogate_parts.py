"""Pieces of the water-fit surrogate's build: node layouts, blur sources (the irradiance
the board's blur spreads, per c node), the board field and the forward peak's sources.
Used by :func:`uwlab.calibrate.surrogate.build_surrogate`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RectBivariateSpline

from uwlab.calibrate.fit_model import (
    W_REF,
    BlurSource,
    block_mean,
    grid_water,
)
from uwlab.calibrate.registration import Registration
from uwlab.calibrate.surrogate_table import (
    N_FINE_X,
    UniformGrid,
    similarity_factors,
)
from uwlab.model.geometry import Geometry, LightGeometry
from uwlab.model.multiple import (
    PSI_C,
    EffectiveWater,
    PeakSpread,
    TruncatedPhase,
)
from uwlab.model.tables import LightTable
from uwlab.optics.phase import PhaseFunction
from uwlab.optics.water import Water
from uwlab.scene.board import Board

BLUR_NODE_SPAN = 0.3
MAX_BLUR_NODES = 6


def expand_blur(values: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Blur at the k nodes per channel (N, kC) -> at every scatter node (N, nC), in log."""
    lv = np.log(np.maximum(values, 1e-300))
    return np.exp(lv @ weights)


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
    field_ = board_field(esc_unit, bx, by, reg)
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
