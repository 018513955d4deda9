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
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RectBivariateSpline

from uwlab.calibrate.fit_footprint import shadow_interval
from uwlab.calibrate.fit_frames import FrameData, ObservationSet
from uwlab.calibrate.fit_model import (
    basis_plane,
    block_mean,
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
from uwlab.optics.phase import HenyeyGreenstein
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


@dataclass
class Surrogate:
    """Tabulated model radiance of every observation (see the module docstring).

    ``log_direct[ch]``: (M, n_cd) log block-mean direct radiance [W m^-2 sr^-1] at the
    ``c_direct[ch]`` nodes (log c); ``log_scatter[ch]``: (M, n_cs, n_x) log block-mean
    scattered radiance per unit b at the ``c_scatter[ch]`` nodes and the phase nodes
    ``x``. One entry per light group (lights with proportional spectra); ``group_q[gi]``
    (C,) is the group's relative spectrum. ``has_direct`` (M,) is False for open water.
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

    @property
    def n_channels(self) -> int:
        return len(self.c_direct)

    def inside(self, c: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(W,) whether every channel's c (W, C) and phase coordinate x (W,) are tabulated."""
        ok = (x >= self.x.lo) & (x <= self.x.hi)
        lc = np.log(c)
        for ch in range(self.n_channels):
            for g in (self.c_direct[ch], self.c_scatter[ch]):
                ok &= (lc[:, ch] >= g.lo) & (lc[:, ch] <= g.hi)
        return ok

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
        nw, nc = c.shape
        m = self.has_direct.size
        out = np.zeros((nw, m, nc))
        ix, wx, _ = lagrange4(self.x.x0, self.x.dx, self.x.n, x)  # (W,), (W, 4)
        for gi, q in enumerate(self.group_q):
            for ch in range(nc):
                lc = np.log(c[:, ch])
                gd = self.c_direct[ch]
                i_d, w_d, _ = lagrange4(gd.x0, gd.dx, gd.n, lc)
                ld = self.log_direct[gi][ch]  # (M, n)
                logd = np.empty((nw, m))
                for i in np.unique(i_d):
                    wsel = i_d == i
                    logd[wsel] = (ld[:, i : i + 4] @ w_d[wsel].T).T
                gs = self.c_scatter[ch]
                i_s, w_s, _ = lagrange4(gs.x0, gs.dx, gs.n, lc)
                ls = self.log_scatter[gi][ch]  # (M, n_cs, n_x)
                w2 = (w_s[:, :, None] * wx[:, None, :]).reshape(nw, 16)
                logs = np.empty((nw, m))
                pairs = i_s * self.x.n + ix
                for pr in np.unique(pairs):
                    wsel = pairs == pr
                    i, j = divmod(int(pr), self.x.n)
                    blk = ls[:, i : i + 4, j : j + 4].reshape(m, 16)
                    logs[wsel] = (blk @ w2[wsel].T).T
                direct = np.where(self.has_direct[None, :], np.exp(logd), 0.0)
                out[:, :, ch] += q[ch] * (direct + b[:, ch : ch + 1] * np.exp(logs))
        return out


def _quadratic_weights(grid: UniformGrid, sel: Sequence[int], nc: int) -> NDArray[np.float64]:
    """(nc*3, nc*n) block-diagonal Lagrange weights from the 3 selected nodes to all nodes."""
    t = np.arange(grid.n, dtype=np.float64)
    xs = np.asarray(sel, dtype=np.float64)
    w = np.empty((3, grid.n))
    for a in range(3):
        others = [xs[b] for b in range(3) if b != a]
        w[a] = (t - others[0]) * (t - others[1]) / ((xs[a] - others[0]) * (xs[a] - others[1]))
    out = np.zeros((nc * 3, nc * grid.n))
    for ch in range(nc):
        out[ch * 3 : ch * 3 + 3, ch * grid.n : (ch + 1) * grid.n] = w
    return out


def _expand_blur(values: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Blur at the 3 nodes per channel (N, 3C) -> at every scatter node (N, nC), in log."""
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
        Nodes of the direct table in log c, of the scatter table in log c and in x.
    isc_spacing_m : float, optional
        Spacing of the board points where the illumination scatter is evaluated
        (default: one square).
    """
    t0 = time.perf_counter()
    nc = len(c_windows)
    gd = [UniformGrid.spanning(np.log(lo), np.log(hi), n_c_direct) for lo, hi in c_windows]
    gs = [UniformGrid.spanning(np.log(lo), np.log(hi), n_c_scatter) for lo, hi in c_windows]
    gx = UniformGrid.spanning(x_window[0], x_window[1], n_x)
    cd_all = np.concatenate([np.exp(g.nodes) for g in gd])
    cs_all = np.concatenate([np.exp(g.nodes) for g in gs])
    # the blur (the costliest component, smooth in c) on 3 nodes per channel, interpolated
    # quadratically in log c to the scatter nodes (its log is nearly linear in c)
    bsel = [0, (n_c_scatter - 1) // 2, n_c_scatter - 1]
    cb_all = np.concatenate([np.exp(g.nodes[bsel]) for g in gs])
    blur_w = _quadratic_weights(gs[0], bsel, nc)
    spacing = board.square_m if isc_spacing_m is None else isc_spacing_m
    # light groups must agree over frames (same rig), intensities may differ per frame
    groups0 = light_groups(frames[0].lights)
    group_q = [q for _, q in groups0]
    m = obs.n_obs
    log_direct = [[np.zeros((m, n_c_direct)) for _ in range(nc)] for _ in group_q]
    log_scatter = [[np.zeros((m, n_c_scatter, n_x)) for _ in range(nc)] for _ in group_q]
    tiny = 1e-300
    for fi, f in enumerate(frames):
        sel = np.flatnonzero(obs.frame == fi)
        if sel.size == 0:
            continue
        members = [obs.members[i] for i in sel]
        alb = obs.albedo[sel]  # (Ms, C)
        is_board = obs.kind[sel] == 1
        groups = light_groups(f.lights)
        if len(groups) != len(group_q):
            raise CalibrationError(f"{f.name}: light spectra differ from the first frame's")
        plane = basis_plane(board, f.registration)
        flat = None if f.flat is None else f.flat.reshape(-1, f.flat.shape[-1])
        # footprint-mean albedo per pixel (None: the observation's one albedo)
        palb = f.pixel_albedo(board)
        # 4 sigma points per observation (exact block mean of a quadratic field) and
        # their ranges on the board plane
        h_img, w_img = f.registration.image_shape
        uv = _sigma_points(members, w_img).reshape(-1, 2)  # (Ms * 4, 2)
        dirs = camera.rays_at(uv[:, 0], uv[:, 1]).reshape(-1, 3)
        chit = plane.intersect(dirs, 2)
        board4 = np.repeat(is_board, 4)
        tmax = np.where(board4 & np.isfinite(chit.t), chit.t, np.inf)
        # board coordinates of the centroids, for the illumination-scatter interpolation
        reg = f.registration
        cpts = dirs * np.where(np.isfinite(tmax), tmax, 0.0)[:, None]
        cboard = (cpts - reg.t) @ reg.R
        bx, by, bpts = _board_grid_points(board, reg, spacing)
        bnorm = np.tile(reg.normal, (bpts.shape[0], 1))
        for gi, ((members_l, _), q) in enumerate(zip(groups, group_q, strict=True)):
            if not np.allclose(groups[gi][1], q, rtol=1e-9, atol=1e-12):
                raise CalibrationError(f"{f.name}: light spectra differ from the first frame's")
            # ---- direct (phase independent) on the fine c grid
            lt_d = unit_lights(members_l, cd_all.size)
            geom_d = frame_geometry(camera, plane, lt_d)
            water_d = grid_water(cd_all, HenyeyGreenstein(0.0))
            dg = comp.direct_gain(geom_d, water_d)  # (N, n_all)  E/pi exp(-cD), albedo 1
            for ch in range(nc):
                cols = slice(ch * n_c_direct, (ch + 1) * n_c_direct)
                wgt = None if flat is None else flat[:, ch]
                if palb is None:
                    dm = block_mean(dg[:, cols], members, wgt) * alb[:, ch : ch + 1]
                else:
                    dm = block_mean(dg[:, cols] * palb[:, ch : ch + 1], members, wgt)
                log_direct[gi][ch][sel] = np.log(np.maximum(dm, tiny))
            # ---- scatter per unit b on the (c, x) grid
            lt_s = unit_lights(members_l, cs_all.size)
            geom_s = frame_geometry(camera, plane, lt_s)
            if f.pattern is not None:
                # blur sources: the box-filtered pattern, not the one at the pixel centre
                tp = np.where(np.isfinite(f.pattern), f.pattern, 0.0)
                geom_s.hit.albedo = np.stack([np.ones_like(tp), tp], axis=-1)
            # open water beside the board: the board shades part of the line of sight
            shadows = [
                shadow_interval(
                    dirs, lt.position, reg.R, reg.t, board.size_m, ~board4 & board_shadow
                )
                for lt, _ in members_l
            ]
            lt_b = unit_lights(members_l, cb_all.size)
            depth = np.where(geom_s.valid, geom_s.range, 0.0)
            att = np.exp(-depth[:, None] * cs_all[None, :])  # (N, n_all)
            att[~geom_s.valid] = 0.0
            for xi, xv in enumerate(gx.nodes):
                ph = phase_of(phase, float(x_to_phase(phase, xv)))
                water_s = grid_water(cs_all, ph)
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
                b1s, bts = blur_basis(camera, plane, geom_s, grid_water(cb_all, ph), lt_b)
                b1 = _expand_blur(b1s, blur_w)
                bt = _expand_blur(bts, blur_w)
                for ch in range(nc):
                    cols = slice(ch * n_c_scatter, (ch + 1) * n_c_scatter)
                    wgt = None if flat is None else flat[:, ch]
                    white = float(board.albedo_white[ch])
                    black = float(board.albedo_black[ch])
                    blur = block_mean(
                        black * b1[:, cols] + (white - black) * bt[:, cols], members, wgt
                    )
                    attm = block_mean(att[:, cols], members, wgt)
                    if palb is None:
                        isc = alb[:, ch : ch + 1] * esc_c[:, cols] / np.pi * attm
                    else:
                        isc = (
                            block_mean(att[:, cols] * palb[:, ch : ch + 1], members, wgt)
                            * esc_c[:, cols]
                            / np.pi
                        )
                    bsw = (
                        bs[:, cols]
                        if flat is None
                        else bs[:, cols] * block_mean(flat[:, ch : ch + 1], members)
                    )
                    tot = (bsw + isc + blur) / bvec[None, cols]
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
    )
