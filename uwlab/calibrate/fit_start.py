"""Start of the water fit: a first estimate of c and k, then the maximum a posteriori point.

1. :func:`first_estimate`: c and k per channel from the white-minus-black contrast (direct
   attenuation, :func:`contrast_estimate`), or the middle of the prior when the board
   gives too few white/black pairs; it sets the window of the first surrogate table.
2. :func:`locate_map`: up to three surrogate tables (:func:`uwlab.calibrate.surrogate.
   build_surrogate`), each followed by a multi-start L-BFGS-B search of the posterior
   (:func:`maximize_posterior`); the table is re-centred on the MAP until the MAP lies well
   inside it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.fit_frames import FrameData, ObservationSet
from uwlab.calibrate.fit_likelihood import Likelihood
from uwlab.calibrate.fit_model import (
    basis_plane,
    block_mean,
    frame_geometry,
    grid_water,
    light_groups,
    unit_lights,
)
from uwlab.calibrate.fit_parameters import PHASE_RANGES, PRIOR_BOUNDS, ParameterSpace, phase_to_x
from uwlab.calibrate.surrogate import build_surrogate
from uwlab.calibrate.surrogate_table import Surrogate
from uwlab.errors import CalibrationError
from uwlab.model import components as comp
from uwlab.optics.phase import HenyeyGreenstein
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera


def contrast_estimate(
    frames: Sequence[FrameData],
    obs: ObservationSet,
    board: Board,
    camera: Camera,
    sensor_k: NDArray[np.float64] | None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """First estimate of c and k per channel from the white-minus-black contrast.

    In one image block the backscatter is common to the white and black pixels, so the
    difference of their means is (A_w - A_b) k gain t (direct + the small albedo-
    proportional scatter). Fitting k exp(...) with the direct component alone over all
    blocks and frames (a 1-D search in c, k by least squares in log) gives c to within
    the scatter's share -- enough to place the surrogate's window.
    """
    nc = obs.observed.shape[1]
    c_nodes = np.geomspace(PRIOR_BOUNDS["c"][0], PRIOR_BOUNDS["c"][1], 90)
    per_frame = []
    for fi, f in enumerate(frames):
        sel = np.flatnonzero((obs.frame == fi) & (obs.kind == 1))
        if sel.size < 2:
            continue
        members = [obs.members[i] for i in sel]
        plane = basis_plane(board, f.registration)
        dsum = np.zeros((sel.size, c_nodes.size, nc))
        for members_l, q in light_groups(f.lights):
            lt = unit_lights(members_l, c_nodes.size)
            geom = frame_geometry(camera, plane, lt)
            dg = comp.direct_gain(geom, grid_water(c_nodes, HenyeyGreenstein(0.0)))
            dsum += block_mean(dg, members)[:, :, None] * q[None, None, :]
        per_frame.append((f, sel, dsum))
    # white/black pairs within one image cell (the backscatter common to both): cells of
    # one block, or, where a block never holds both (small images), of 2, 4, 8 blocks
    for cell in (obs.block * m for m in (1, 2, 4, 8)):
        pairs = _contrast_pairs(per_frame, obs, cell)
        if len(pairs[0]) >= 4:
            break
    pairs_obs, pairs_pred, pairs_dalb, pairs_scale = pairs
    if len(pairs_obs) < 4:
        raise CalibrationError(
            f"too few white/black block pairs ({len(pairs_obs)}) for a first estimate of c; "
            "the board is too small in the images"
        )
    o = np.array(pairs_obs)
    d = np.array(pairs_pred)
    a = np.array(pairs_dalb)
    sc = np.array(pairs_scale)
    c_est = np.empty(nc)
    k_est = np.empty(nc)
    for ch in range(nc):
        good = (o[:, ch] > 0) & (a[:, ch] > 0)
        if int(good.sum()) < 4:
            # no usable contrast in this channel (dark or saturated): no estimate, not c = 0
            raise CalibrationError(
                f"channel {ch}: {int(good.sum())} white/black block pairs with a positive "
                "contrast, too few for a first estimate of c"
            )
        y = np.log(o[good, ch] / (a[good, ch] * sc[good]))
        best = (np.inf, 0.0, 0.0)
        for jn, cv in enumerate(c_nodes):
            z = np.log(np.maximum(d[good, jn, ch], 1e-300))
            logk = float(np.median(y - z))
            res = float(np.median(np.abs(y - z - logk)))
            if res < best[0]:
                best = (res, cv, logk)
        c_est[ch] = best[1]
        k_est[ch] = math.exp(best[2])
    return c_est, k_est


def _contrast_pairs(
    per_frame: Sequence[tuple[FrameData, NDArray[np.intp], NDArray[np.float64]]],
    obs: ObservationSet,
    cell: int,
) -> tuple[list[NDArray[np.float64]], ...]:
    """(contrast, direct per unit albedo, albedo difference, gain * t) of the brightest and
    darkest board observation of every image cell of ``cell`` pixels."""
    out: tuple[list[NDArray[np.float64]], ...] = ([], [], [], [])
    for f, sel, dsum in per_frame:
        w = f.registration.image_shape[1]
        key = np.array(
            [
                (int(obs.centroid_uv[i, 1]) // cell) * (w // cell + 1)
                + int(obs.centroid_uv[i, 0]) // cell
                for i in sel
            ]
        )
        alb = obs.albedo[sel]
        bright = alb.mean(axis=1)
        for kv in np.unique(key):
            j = np.flatnonzero(key == kv)
            if j.size < 2:
                continue
            hi_i, lo_i = j[np.argmax(bright[j])], j[np.argmin(bright[j])]
            if bright[hi_i] - bright[lo_i] < 0.1:
                continue
            out[0].append(obs.observed[sel[hi_i]] - obs.observed[sel[lo_i]])
            out[1].append(0.5 * (dsum[hi_i] + dsum[lo_i]))
            out[2].append(alb[hi_i] - alb[lo_i])
            out[3].append(np.array(f.gain_e * f.exposure_s))
    return out


def maximize_posterior(
    lik: Likelihood,
    x0: NDArray[np.float64],
    *,
    h: float = 1e-5,
    lo: NDArray[np.float64] | None = None,
    hi: NDArray[np.float64] | None = None,
    rough: bool = False,
) -> NDArray[np.float64]:
    """Maximum a posteriori by L-BFGS-B; the finite-difference gradient is one vectorised
    call of the likelihood (all coordinates perturbed at once). ``rough``: one pass at a
    loose tolerance (enough to place the next table's window)."""
    from scipy.optimize import minimize

    n = x0.size
    eye = np.eye(n) * h

    def fg(x: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        pts = np.vstack([x[None], x[None] + eye])
        v = lik.log_prob(pts)
        if not np.isfinite(v[0]):
            return 1e300, np.zeros(n)
        fwd = np.where(np.isfinite(v[1:]), v[1:], v[0])
        return float(-v[0]), -(fwd - v[0]) / h

    lo = lik.lo if lo is None else np.maximum(lo, lik.lo)
    hi = lik.hi if hi is None else np.minimum(hi, lik.hi)
    bounds = list(zip(lo + 1e-9, hi - 1e-9, strict=True))
    x = np.clip(x0, lo + 1e-9, hi - 1e-9)
    for _ in range(1 if rough else 3):
        r = minimize(
            fg,
            x,
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxiter": 200, "ftol": 1e-9, "gtol": 1e-3}
            if rough
            else {"maxiter": 500, "ftol": 1e-12, "gtol": 1e-6},
        )
        if np.allclose(r.x, x, atol=1e-7):
            break
        x = np.asarray(r.x)
    return x


@dataclass
class FirstEstimate:
    """c and k per channel before the fit, and the layout of the first surrogate table."""

    c: NDArray[np.float64]  # (C,) [1/m]
    k: NDArray[np.float64]  # (C,)
    window: tuple[float, float] = (3.5, 1.25)  # first c window: c * up .. c / down
    extra_nodes: int = 2  # scatter nodes added to the first table
    warnings: list[str] = field(default_factory=list)


def first_estimate(
    frames: Sequence[FrameData],
    obs: ObservationSet,
    board: Board,
    camera: Camera,
    k_ref: NDArray[np.float64] | None,
) -> FirstEstimate:
    """:func:`contrast_estimate`, or without usable white/black pairs (and given ``k_ref``)
    the middle of the prior with a wide first table (coarser, more nodes) and k from the rig."""
    try:
        c_est, k_est = contrast_estimate(frames, obs, board, camera, k_ref)
    except CalibrationError as exc:
        if k_ref is None:
            raise
        return FirstEstimate(
            np.full(obs.observed.shape[1], 0.3),
            np.asarray(k_ref, np.float64).copy(),
            window=(8.0, 8.0),
            extra_nodes=8,
            warnings=[f"first estimate from the prior ({exc})"],
        )
    return FirstEstimate(c_est, k_est)


#: most surrogate tables :func:`locate_map` builds (the first locates the MAP)
MAX_TABLES = 5


@dataclass
class MapSearch:
    """Result of :func:`locate_map`."""

    x: NDArray[np.float64]  # (n_free,) MAP in sampling coordinates
    surrogate: Surrogate  # the last table built
    likelihood: Likelihood  # on that table
    windows: list[Any]  # per table: (c windows, MAP c, MAP position in the windows, x position)
    warnings: list[str] = field(default_factory=list)


def _start_candidates(space: ParameterSpace, x0: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """``x0`` and three more starts in w and the phase parameter."""
    phase = space.phase
    cands = [x0]
    for wv, pv in ((0.2, 0.7), (0.8, 0.93), (0.5, 0.6)):
        xc = x0.copy()
        for c in space.channels:
            if f"w_{c}" in space.free:
                xc[space.free.index(f"w_{c}")] = wv
        if space.phase_name in space.free:
            xc[space.free.index(space.phase_name)] = float(
                phase_to_x(phase, pv if phase == "hg" else {0.7: 0.01, 0.93: 0.004, 0.6: 0.04}[pv])
            )
        cands.append(xc)
    return cands


def locate_map(
    frames: Sequence[FrameData],
    obs: ObservationSet,
    board: Board,
    camera: Camera,
    space: ParameterSpace,
    start: FirstEstimate,
    *,
    model_error: float,
    c_window_factor: float = 1.3,
    n_x: int = 8,
    n_c_scatter: int = 7,
    board_shadow: bool = True,
    seconds: dict[str, float] | None = None,
    note: Callable[[str], None] | None = None,
    orders: str = "single",
    progress: Callable[[str], None] | None = None,
    workers: int = 1,
) -> MapSearch:
    """Build surrogate tables around the estimate of c and search the MAP on each.

    The first table is coarse (it only locates the MAP) and reaches further up in c (the
    contrast estimate ignores the albedo-proportional scatter); the next ones span
    ``c_map / c_window_factor .. c_map * c_window_factor`` and +/- 0.25 in the phase
    coordinate and must hold the MAP well inside. ``seconds`` receives the times
    (``surrogate_<i>``, ``map_<i>``); ``note`` a line per stage (progress); ``workers``
    processes build each table (:mod:`uwlab.calibrate.surrogate_pool`).
    """
    say = note if note is not None else (lambda _msg: None)
    secs = {} if seconds is None else seconds
    chans = space.channels
    phase = space.phase
    fixed_d = space.fixed
    k_est = start.k
    first_window = start.window
    first_extra = start.extra_nodes
    lo, hi = PRIOR_BOUNDS["c"]
    warn_list: list[str] = []
    plo, phi = PHASE_RANGES[phase]
    x_window = (float(phase_to_x(phase, plo)), float(phase_to_x(phase, phi)))
    if space.phase_name in fixed_d:
        xv = float(phase_to_x(phase, fixed_d[space.phase_name]))
        x_window = (max(x_window[0], xv - 0.2), min(x_window[1], xv + 0.2))
        if x_window[1] - x_window[0] < 0.4:
            x_window = (xv - 0.2, xv + 0.2)
    x_prior = x_window
    x_half = 0.25  # half-width of the refined phase window (atanh g | log B)
    centre = start.c.copy()
    w_wins = [(0.05, 0.95)] * len(chans)
    x0 = None
    window_log: list[Any] = []
    # a MAP at a window's edge: the next window reaches as far as the first one in that
    # direction (a contrast estimate off by a factor 4 took 1.3x steps otherwise)
    reach = max(first_window[0], c_window_factor)
    ups = np.full(len(chans), float(first_window[0]))
    downs = np.full(len(chans), float(first_window[1]))
    for attempt in range(MAX_TABLES):
        # the contrast estimate is low (it ignores the albedo-proportional scatter, up to
        # a factor ~2.5 in clear-ish forward-scattering water): the first window reaches
        # further up
        windows = [
            (max(lo * 0.9, cc / dn), min(hi * 1.1, cc * up))
            for cc, up, dn in zip(centre, ups, downs, strict=True)
        ]
        say(
            f"tabulating the model for {obs.n_obs} observations (table {attempt + 1}, "
            f"c {', '.join(f'{a:.3g}-{b:.3g}' for a, b in windows)} 1/m)"
        )
        t1 = time.perf_counter()
        sur = build_surrogate(
            frames,
            obs,
            board,
            camera,
            phase=phase,
            c_windows=windows,
            x_window=x_window if attempt > 0 else x_prior,
            n_x=n_x if attempt > 0 else 5,
            n_c_scatter=n_c_scatter + (first_extra if attempt == 0 else 0),
            board_shadow=board_shadow,
            orders=orders,
            w_windows=w_wins,
            progress=progress,
            workers=workers,
        )
        secs[f"surrogate_{attempt}"] = time.perf_counter() - t1
        lik = Likelihood(space, sur, obs, frames, model_error=model_error)
        # start: centre c, w = 0.5, phase mid-range, k from the estimate
        if x0 is None:
            start_v = {f"c_{c}": float(centre[i]) for i, c in enumerate(chans)}
            start_v |= {f"w_{c}": 0.5 for c in chans}
            start_v[space.phase_name] = 0.85 if phase == "hg" else 0.02
            start_v |= {f"k_{c}": float(k_est[i]) for i, c in enumerate(chans)}
            start_v["light_scale"] = 1.0
            x0 = np.array([space.to_coord(n, start_v[n]) for n in space.free])
        else:
            for i, c in enumerate(chans):
                nm = f"c_{c}"
                if nm in space.free:
                    x0[space.free.index(nm)] = math.log(centre[i])
        say(f"maximum a posteriori search (table {attempt + 1})")
        t1 = time.perf_counter()
        # a few starts in w and phase; keep the best
        cands = _start_candidates(space, x0)
        vals = lik.log_prob(np.array(cands))
        order = np.argsort(-vals)
        best_x, best_v = cands[int(order[0])], -np.inf
        blo = np.array([lik.lo[i] for i in range(len(space.free))])
        bhi = np.array([lik.hi[i] for i in range(len(space.free))])
        for i, nm in enumerate(space.free):
            if nm.startswith("c_"):
                clo, chi = sur.c_bounds[chans.index(nm[2:])]
                blo[i], bhi[i] = clo + 1e-6, chi - 1e-6
            if nm.startswith("w_") and orders != "single":
                wlo, whi = sur.w_bounds[chans.index(nm[2:])]
                blo[i], bhi[i] = max(blo[i], wlo + 1e-6), min(bhi[i], whi - 1e-6)
            if nm == space.phase_name:
                blo[i], bhi[i] = sur.x.lo + 1e-6, sur.x.hi - 1e-6
        for j in order[:2]:
            # the first table only places the next one: a rough MAP
            xm = maximize_posterior(lik, cands[int(j)], lo=blo, hi=bhi, rough=attempt == 0)
            v = float(lik.log_prob(xm[None])[0])
            if v > best_v:
                best_x, best_v = xm, v
        secs[f"map_{attempt}"] = time.perf_counter() - t1
        x0 = best_x
        p = space.unpack(x0[None])
        c_map = np.array([p[f"c_{c}"][0] for c in chans])
        lw = np.array([np.log(w[0]) for w in windows])
        hw = np.array([np.log(w[1]) for w in windows])
        pos = (np.log(c_map) - lw) / (hw - lw)
        xm_ = float(phase_to_x(phase, p[space.phase_name][0]))
        xpos = (xm_ - sur.x.lo) / (sur.x.hi - sur.x.lo)
        window_log.append((windows, c_map.tolist(), pos.tolist(), float(xpos)))
        # the first table is coarse (it only locates the MAP); later ones must hold the
        # MAP well inside
        w_ok = True
        if orders != "single":
            for i, c in enumerate(chans):
                wv = float(p[f"w_{c}"][0])
                wlo, whi = sur.w_bounds[i]
                if f"w_{c}" not in fixed_d and whi > wlo:
                    wp = (wv - wlo) / (whi - wlo)
                    w_ok &= (0.05 < wp < 0.95) or (whi >= 0.99 and wp >= 0.05)
        # a table that reached out (ups/downs above the refined factor) only places the next
        refined = attempt > 0 and bool(np.all(np.maximum(ups, downs) <= c_window_factor))
        if refined and np.all((pos > 0.05) & (pos < 0.95)) and 0.05 < xpos < 0.95 and w_ok:
            break
        centre = c_map
        ups = np.where(pos >= 0.95, reach, c_window_factor)
        downs = np.where(pos <= 0.05, reach, c_window_factor)
        w_map = [float(p[f"w_{c}"][0]) for c in chans]
        w_wins = [(w / c_window_factor, min(0.99, w * c_window_factor)) for w in w_map]
        if space.phase_name not in fixed_d:
            x_window = (max(x_prior[0], xm_ - x_half), min(x_prior[1], xm_ + x_half))
    else:
        warn_list.append(
            f"the MAP extinction is near the edge of the surrogate window after {MAX_TABLES} builds"
        )
    assert x0 is not None
    return MapSearch(x0, sur, lik, window_log, warn_list)
