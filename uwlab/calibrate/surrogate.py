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
:class:`~uwlab.model.peak_spread.PeakSpread`, one kernel per phase node). With
delta = c - c1 = b f, exp(-c D) = exp(-c1 D) exp(-delta D): the direct and the return leg
of the illumination scatter on the pixel are tabulated in (log c1, delta), their spread in
(log c1, x, delta) (computed on a few c1 nodes, interpolated in log like the blur; delta
by cubic Lagrange on :data:`N_DELTA` nodes from 0). The spread E_sc is the observation's
kernel-weighted mean of E_sc (:data:`MS_ESC_SPREAD`), at the middle of the windows.

Every order of the forward peak (the model's default, :data:`uwlab.model.multiple.PEAK_ORDERS`;
ADR 0006 step 4): on the lamp leg the quasi-direct irradiance E(c1) becomes E_qd =
sum_k I_k exp(-c1 s_k) Q_k(phase, delta) (the peak-scattered light follows the lamps'
profiles spread n times; Q_k does not depend on c1), so the direct table gains the phase
axis; on the return path the spread is sum_n K^{*n} * (. Poisson(n; delta D)), tabulated
over delta (smooth down to delta = 0) and multiplied by delta when evaluated.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RectBivariateSpline

from uwlab.calibrate.fit_footprint import shadow_interval
from uwlab.calibrate.fit_frames import FrameData, ObservationSet
from uwlab.calibrate.fit_model import (
    basis_plane,
    block_mean,
    frame_geometry,
    grid_water,
    light_groups,
    unit_lights,
)
from uwlab.calibrate.fit_parameters import phase_of, x_to_phase
from uwlab.calibrate.surrogate_parts import (
    BLUR_NODE_SPAN,
    MAX_BLUR_NODES,
    BlurLayout,
    QuasiDirect,
    blur_logs,
    board_grid_points,
    effective_windows,
    lamp_spread_profiles,
    nodes_for,
    orders_for,
    peak_order_kernels,
    peak_order_sources,
    peak_sources,
    scatter_water,
    sigma_points,
)
from uwlab.calibrate.surrogate_table import (
    MS_BACKSCATTER,
    MS_BLUR,
    MS_BLUR_ESC,
    MS_ESC,
    MS_ESC_SPREAD,
    MS_SBAR,
    N_DELTA,
    Surrogate,
    UniformGrid,
    lagrange_weights,
)
from uwlab.errors import CalibrationError
from uwlab.model import components as comp
from uwlab.model import multiple as mm
from uwlab.model.multiple import ORDERS
from uwlab.model.peak_orders import spread_orders
from uwlab.model.peak_spread import PeakSpread
from uwlab.optics.phase import HenyeyGreenstein
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera

#: every order of the peak: the sources of the peak's spread take E_qd at the middle phase
#: node (one transform of the sources for every node's kernels) instead of at each node
SPREAD_SOURCE_MIDDLE = True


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
    peak_orders: bool | None = None,
    progress: Callable[[str], None] | None = None,
    workers: int = 1,
    only_frames: Sequence[int] | None = None,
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
    peak_orders : bool, optional
        Every order: every order of the forward peak's spread (Poisson in b f D, on the
        lamp leg and on the return path), as the model's
        :attr:`~uwlab.model.multiple.AllOrdersAssembly.peak_orders`; default the model's
        :data:`~uwlab.model.multiple.PEAK_ORDERS`.
    progress : callable (message), optional
        Called once per frame.
    workers : int
        Processes that build the frames' tables side by side (:mod:`uwlab.calibrate.
        surrogate_pool`; the frames' observations are independent): 1 builds them here,
        one after the other.
    only_frames : sequence of int, optional
        Tabulate the observations of these frames only (the others' rows stay empty);
        used by the parallel build.
    """
    t0 = time.perf_counter()
    if workers > 1 and only_frames is None and len(frames) > 1:
        from uwlab.calibrate.surrogate_pool import build_in_parallel

        kwargs = dict(
            phase=phase,
            c_windows=c_windows,
            x_window=x_window,
            n_c_direct=n_c_direct,
            n_c_scatter=n_c_scatter,
            n_x=n_x,
            isc_spacing_m=isc_spacing_m,
            board_shadow=board_shadow,
            orders=orders,
            w_windows=w_windows,
        )
        sur = build_in_parallel(frames, obs, board, camera, kwargs, workers, progress)
        sur.build_seconds = time.perf_counter() - t0
        return sur
    if orders not in ORDERS:
        raise CalibrationError(f"`orders` must be one of {', '.join(ORDERS)}, got {orders!r}")
    multiple = orders == "multiple"
    every_peak = multiple and bool(mm.PEAK_ORDERS if peak_orders is None else peak_orders)
    nc = len(c_windows)
    wwin = [(0.05, 0.95)] * nc if w_windows is None else list(w_windows)
    wwin = [(float(max(lo, 0.0)), float(min(hi, 0.999))) for lo, hi in wwin]
    if multiple:
        win1, win2, fine, f_fine, h_fine = effective_windows(phase, c_windows, wwin, x_window)
        n_cd = max(
            nodes_for(w, r, n_c_direct, 2 * n_c_direct)
            for w, r in zip(win1, c_windows, strict=True)
        )
        n_cs = max(
            nodes_for(w, r, n_c_scatter, 2 * n_c_scatter)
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
    sp_w = lagrange_weights(gd[0], ssel, 1)  # (n_sp, n_cd)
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
    blur_w = lagrange_weights(gs[0], bsel, nc)
    blay = BlurLayout.of(gs, bsel, blur_w, gx)
    spacing = board.square_m if isc_spacing_m is None else isc_spacing_m
    # light groups must agree over frames (same rig), intensities may differ per frame
    groups0 = light_groups(frames[0].lights)
    group_q = [q for _, q in groups0]
    m = obs.n_obs
    tiny = 1e-300
    log_tiny = float(np.log(tiny))
    n_dl = N_DELTA if multiple else 1
    # every order of the peak: the lamp leg's spread makes the direct depend on the phase
    dshape = (m, n_cd, n_x, n_dl) if every_peak else (m, n_cd, n_dl) if multiple else (m, n_cd)
    log_direct = [[np.full(dshape, log_tiny) for _ in range(nc)] for _ in group_q]
    ms_spread = [
        [np.full((m, n_cd, n_x, N_DELTA, 2), log_tiny) for _ in range(nc)] for _ in group_q
    ]
    log_scatter = [[np.full((m, n_cs, n_x), log_tiny) for _ in range(nc)] for _ in group_q]
    log_att = [np.full((m, n_cd, n_dl), log_tiny) for _ in range(nc)]
    ms_tables = [[np.full((m, n_cs, n_x, 6), log_tiny) for _ in range(nc)] for _ in group_q]
    if multiple:
        for gi in range(len(group_q)):
            for ch in range(nc):
                ms_tables[gi][ch][..., MS_SBAR] = 0.0
    peak_cache: dict[tuple[int, int], tuple[NDArray[np.float64], list[NDArray[np.float64]]]] = {}
    kernel_cache: dict[tuple[float, int, int], list[list[NDArray[np.float64]]]] = {}
    for fi, f in enumerate(frames):
        sel = np.flatnonzero(obs.frame == fi)
        if sel.size == 0 or (only_frames is not None and fi not in only_frames):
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
        uv = sigma_points(members, w_img).reshape(-1, 2)  # (Ms * 4, 2)
        dirs = camera.rays_at(uv[:, 0], uv[:, 1]).reshape(-1, 3)
        board4 = np.repeat(is_board, 4)
        reg = f.registration
        if plane is not None:
            chit = plane.intersect(dirs, 2)
            tmax = np.where(board4 & np.isfinite(chit.t), chit.t, np.inf)
            # board coordinates of the centroids, for the illumination-scatter interpolation
            cpts = dirs * np.where(np.isfinite(tmax), tmax, 0.0)[:, None]
            cboard = (cpts - reg.t) @ reg.R
            bx, by, bpts = board_grid_points(board, reg, spacing)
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
                    water_s = scatter_water(cs_all, ph, orders)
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
            if every_peak:
                # E_qd / pi exp(-c1 D) exp(-delta D) at the (c1, x, delta) nodes; the gains
                # at the peak's spread nodes (ssel) are the sources of its spread below
                s_valid = geom_d.light_geom.s[:, geom_d.valid]
                n_lamp = orders_for(max(g.hi for g in gdl), s_valid)
                n_ret = orders_for(max(g.hi for g in gdl), dd[geom_d.valid])
                qd = QuasiDirect(geom_d, lt_d, cd_all, nc)
                # the lamps' spread profiles depend on the rig's profiles and the phase
                # nodes only: once per light group and order count for all frames
                pkey = (gi, n_lamp)
                if pkey not in peak_cache or not np.array_equal(peak_cache[pkey][0], lt_d.profile):
                    peak_cache[pkey] = (
                        lt_d.profile,
                        lamp_spread_profiles(lt_d, phase, gx.nodes, n_lamp),
                    )
                profiles = peak_cache[pkey][1]
                sp_cols = np.concatenate([ch * n_cd + np.asarray(ssel) for ch in range(nc)])
                qd_sel: list[list[NDArray[np.float64]]] = []
                for xi in range(gx.n):
                    lks = qd.orders((xi, n_lamp), profiles[xi])
                    qd_sel.append([])
                    for li in range(N_DELTA):
                        betas = np.array([gdl[ch].nodes[li] for ch in range(nc)])
                        gq = qd.gain(lks, betas)
                        qd_sel[xi].append(gq[:, sp_cols])
                        for ch in range(nc):
                            cols = slice(ch * n_cd, (ch + 1) * n_cd)
                            wgt = None if flat is None else flat[:, ch]
                            v = gq[:, cols] * np.exp(-dd * gdl[ch].nodes[li])[:, None]
                            if palb is None:
                                dm = block_mean(v, members, wgt) * alb[:, ch : ch + 1]
                            else:
                                dm = block_mean(v * palb[:, ch : ch + 1], members, wgt)
                            log_direct[gi][ch][sel, :, xi, li] = np.log(np.maximum(dm, tiny))
            for ch in range(0 if every_peak else nc):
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
            depth = np.where(geom_s.valid, geom_s.range, 0.0)
            att = np.exp(-depth[:, None] * cs_all[None, :])  # (N, n_all)
            att[~geom_s.valid] = 0.0
            if multiple:
                focal = float(np.sqrt(camera.fx * camera.fy))
                # the model's own peak kernels (AllOrdersAssembly.blur): per phase node one
                # kernel, or with every order of the peak K^{*1..n_ret}
                kkey = (focal, max(geom_s.shape), n_ret if every_peak else 1)
                if kkey not in kernel_cache:
                    kernel_cache[kkey] = peak_order_kernels(phase, gx.nodes, *kkey)
                kernels = kernel_cache[kkey]
            if every_peak:
                # sum_n K^{*n} * (A E_qd / pi exp(-c1 D) Poisson(n; delta D)) / delta (and
                # of A exp(-c1 D)) on the c1 spread nodes, per phase node (E_qd depends on
                # it), in log: the table is smooth in delta down to 0
                for ch in range(nc):
                    wgt = None if flat is None else flat[:, ch]
                    cd_sel = cd_all[ch * n_cd + np.asarray(ssel)]
                    csl = slice(ch * n_sp, (ch + 1) * n_sp)
                    if SPREAD_SOURCE_MIDDLE:
                        srcs = peak_order_sources(
                            geom_s,
                            [g[:, csl] for g in qd_sel[gx.n // 2]],
                            cd_sel,
                            gdl[ch].nodes,
                            board,
                            ch,
                            n_ret,
                        )
                        sp_all = spread_orders(srcs, kernels, geom_s.shape)
                    for xi in range(gx.n):
                        if SPREAD_SOURCE_MIDDLE:
                            sp_x = sp_all[xi]
                        else:
                            srcs = peak_order_sources(
                                geom_s,
                                [g[:, csl] for g in qd_sel[xi]],
                                cd_sel,
                                gdl[ch].nodes,
                                board,
                                ch,
                                n_ret,
                            )
                            sp_x = spread_orders(srcs, [kernels[xi]], geom_s.shape)[0]
                        sm = block_mean(sp_x, members, wgt)
                        lv = np.log(np.maximum(sm, tiny)).reshape(sel.size, n_sp, N_DELTA, 2)
                        ms_spread[gi][ch][sel, :, xi] = np.einsum("mkdt,kn->mndt", lv, sp_w)
            elif multiple:
                # sources of the peak's spread (the blur's albedo): A E(c1) / pi exp(-c1 D)
                # exp(-delta D) and A exp(-c1 D) exp(-delta D) on the c1 spread nodes; the
                # sources' transform shared by every phase node's kernel
                spread_src = peak_sources(geom_s, dg, cd_all, n_cd, ssel, gdl, board)
                k1 = [ks[0] for ks in kernels]
                spreads = PeakSpread(k1[0], geom_s.shape).apply_each(spread_src, k1)
            # the blur on the layout's nodes (pixels of the observations only), in log
            used = np.unique(np.concatenate(members))
            members_u = [np.searchsorted(used, mm) for mm in members]
            flat_u = None if flat is None else flat[used]
            blur_lg = blur_logs(
                blay,
                camera,
                plane,
                geom_s,
                unit_lights(members_l, blay.c_nodes.size),
                used,
                orders=orders,
                phase=phase,
                gx=gx,
                board_pts=(bpts, bnorm, bx, by, reg),
                spread=(kernels, gd, gdl, members, flat, board) if multiple else None,
            )
            for xi, xv in enumerate(gx.nodes):
                ph = phase_of(phase, float(x_to_phase(phase, xv)))
                if multiple and not every_peak:
                    spread = next(spreads)  # (N, C * n_sp * N_DELTA * 2)
                    per_ch = n_sp * N_DELTA * 2
                    for ch in range(nc):
                        wgt = None if flat is None else flat[:, ch]
                        sm = block_mean(spread[:, ch * per_ch : (ch + 1) * per_ch], members, wgt)
                        lv = np.log(np.maximum(sm, tiny)).reshape(sel.size, n_sp, N_DELTA, 2)
                        ms_spread[gi][ch][sel, :, xi] = np.einsum("mkdt,kn->mndt", lv, sp_w)
                water_s = scatter_water(cs_all, ph, orders)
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
                blur_x = [
                    np.exp(blay.at_x([lg[j] for lg in blur_lg], xi) @ blay.w_arr)
                    for j in range(len(blur_lg[0]) - (1 if multiple else 0))
                ]
                b1, bt = blur_x[0], blur_x[1]
                if multiple:
                    p1, pt_, e1, et = blur_x[2:6]
                    esc_sp = np.exp(blay.at_x([lg[6] for lg in blur_lg], xi) @ blay.w_ch)
                for ch in range(nc):
                    cols = slice(ch * n_cs, (ch + 1) * n_cs)
                    wgt = None if flat is None else flat[:, ch]
                    wgt_u = None if flat_u is None else flat_u[:, ch]
                    white = float(board.albedo_white[ch])
                    black = float(board.albedo_black[ch])
                    blur = block_mean(
                        black * b1[:, cols] + (white - black) * bt[:, cols], members_u, wgt_u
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
                            black * p1[:, cols] + (white - black) * pt_[:, cols], members_u, wgt_u
                        )
                        blur_e = block_mean(
                            black * e1[:, cols] + (white - black) * et[:, cols], members_u, wgt_u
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
        peak_orders=every_peak,
    )
