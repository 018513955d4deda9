"""The water-fit surrogate's tables of one frame (the body of
:func:`uwlab.calibrate.surrogate.build_surrogate`'s loop over frames): the direct, the
attenuation, the scatter per unit b and, with every order, the peak's spread and the
all-orders tables, written into the shared tables at the frame's observation rows.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RectBivariateSpline

from uwlab.calibrate.fit_footprint import shadow_interval
from uwlab.calibrate.fit_frames import FrameData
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
    blur_logs,
    board_grid_points,
    expand_log,
    peak_sources,
    scatter_water,
    second_order_logs,
    sigma_points,
)
from uwlab.calibrate.surrogate_peak import (
    QuasiDirect,
    lamp_spread_profiles,
    orders_for,
    peak_order_kernels,
    peak_order_sources,
)
from uwlab.calibrate.surrogate_table import (
    MS_BACKSCATTER,
    MS_BLUR,
    MS_BLUR_ESC,
    MS_DOUBLE,
    MS_ESC,
    MS_ESC_SPREAD,
    MS_SBAR,
    N_DELTA,
)
from uwlab.errors import CalibrationError
from uwlab.model import components as comp
from uwlab.model.peak_orders import spread_orders
from uwlab.model.peak_spread import PeakSpread
from uwlab.optics.phase import HenyeyGreenstein

#: every order of the peak: the sources of the peak's spread take E_qd at the middle phase
#: node (one transform of the sources for every node's kernels) instead of at each node
SPREAD_SOURCE_MIDDLE = True


def tabulate_frame(
    fi: int,
    f: FrameData,
    *,
    blay: Any,
    board: Any,
    board_shadow: Any,
    camera: Any,
    cd_all: Any,
    cs_all: Any,
    every_peak: Any,
    double: Any,
    frames: Any,
    gd: Any,
    gs: Any,
    gdl: Any,
    group_q: Any,
    gx: Any,
    kernel_cache: Any,
    log_att: Any,
    log_direct: Any,
    log_scatter: Any,
    ms_back1: Any,
    ms_spread: Any,
    ms_tables: Any,
    multiple: Any,
    n_cd: Any,
    n_cs: Any,
    n_sp: Any,
    nc: Any,
    obs: Any,
    only_frames: Any,
    orders: Any,
    peak_cache: Any,
    phase: Any,
    progress: Any,
    sp_w: Any,
    spacing: Any,
    ssel: Any,
    tiny: Any,
) -> None:
    """Fill the tables' rows of frame ``fi`` (its observations); see build_surrogate."""
    sel = np.flatnonzero(obs.frame == fi)
    if sel.size == 0 or (only_frames is not None and fi not in only_frames):
        return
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
        if double:
            # the volume light's second order per unit b1^2 at the (c2, x) nodes
            l2_logs = second_order_logs(camera, plane, members_l, members, flat, gs, gx, phase)
            for ch in range(nc):
                ms_tables[gi][ch][sel, :, :, MS_DOUBLE] = l2_logs[ch]
        if plane is None:
            # open-water frame: backscatter only (no surface in view)
            for xi, xv in enumerate(gx.nodes):
                ph = phase_of(phase, float(x_to_phase(phase, xv)))
                if double:
                    _back_in_c1(
                        ms_back1[gi],
                        sel,
                        xi,
                        ph,
                        dirs,
                        tmax,
                        members_l,
                        shadows,
                        cd_all,
                        n_cd,
                        nc,
                        flat,
                        members,
                        orders,
                        tiny,
                    )
                    continue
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
                    ms_spread[gi][ch][sel, :, xi] = expand_log(lv, sp_w, 1)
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
                    ms_spread[gi][ch][sel, :, xi] = expand_log(lv, sp_w, 1)
            if double:
                _back_in_c1(
                    ms_back1[gi],
                    sel,
                    xi,
                    ph,
                    dirs,
                    tmax,
                    members_l,
                    shadows,
                    cd_all,
                    n_cd,
                    nc,
                    flat,
                    members,
                    orders,
                    tiny,
                )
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
                spl = RectBivariateSpline(bx, by, esc[:, j].reshape(bx.size, by.size), kx=3, ky=3)
                esc_c[:, j] = spl.ev(cboard[:, 0], cboard[:, 1])
            esc_c[~board4] = 0.0
            esc_c = esc_c.reshape(sel.size, 4, -1).mean(axis=1)
            blur_x = [
                blay.values_at([lg[j] for lg in blur_lg], xi, blay.w_arr)
                for j in range(len(blur_lg[0]) - (1 if multiple else 0))
            ]
            b1, bt = blur_x[0], blur_x[1]
            if multiple:
                p1, pt_, e1, et = blur_x[2:6]
                esc_sp = blay.values_at([lg[6] for lg in blur_lg], xi, blay.w_ch)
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
                    tb[sel, :, xi, MS_ESC] = np.log(np.maximum(esc_c[:, cols] / bv / np.pi, tiny))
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


def _back_in_c1(
    back1: list[NDArray[np.float64]],
    sel: NDArray[np.intp],
    xi: int,
    ph: Any,
    dirs: NDArray[np.float64],
    tmax: NDArray[np.float64],
    members_l: Any,
    shadows: Any,
    cd_all: NDArray[np.float64],
    n_cd: int,
    nc: int,
    flat: NDArray[np.float64] | None,
    members: Any,
    orders: str,
    tiny: float,
) -> None:
    """The volume light's first wide-angle scattering with quasi-direct legs (the model's
    backscatter(b1 p1, c1) with the second order explicit): its log per unit b1 at the c1
    nodes ``cd_all`` into ``back1[ch][sel, :, xi]``, with the board's shadow as for c2."""
    lt1 = unit_lights(members_l, cd_all.size)
    water = scatter_water(cd_all, ph, orders)
    bs4 = comp.backscatter_rays(dirs, tmax, water, lt1)
    for member, (t_in, t_out) in zip(members_l, shadows, strict=True) if shadows else ():
        sh = np.isfinite(t_in)
        if np.any(sh):
            one = unit_lights([member], cd_all.size)
            bs4[sh] -= comp.backscatter_rays(
                dirs[sh], t_out[sh], water, one
            ) - comp.backscatter_rays(dirs[sh], t_in[sh], water, one)
    bs = bs4.reshape(sel.size, 4, -1).mean(axis=1)
    bvec = water.scattering
    for ch in range(nc):
        cols = slice(ch * n_cd, (ch + 1) * n_cd)
        bsw = (
            bs[:, cols] if flat is None else bs[:, cols] * block_mean(flat[:, ch : ch + 1], members)
        )
        back1[ch][sel, :, xi] = np.log(np.maximum(bsw / bvec[None, cols], tiny))
