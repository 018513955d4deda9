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

The volume light's second wide-angle scattering (the model's default,
:data:`uwlab.model.multiple.DOUBLE_BACKSCATTER`; ADR 0006 step 5): the closure is
``KAPPA_TWO_ORDERS`` (h of the similarity factors, so c2, with it), the first wide-angle
scattering of the volume light is tabulated in c1 per unit b1 (``ms_back1``, its legs
quasi-direct) and the second, L2 = b1^2 F(c2, phase) exactly, per unit b1^2 in (c2,
phase) (:data:`~uwlab.calibrate.surrogate_table.MS_DOUBLE`): the model's own
:func:`~uwlab.model.double_backscatter.double_backscatter` on a coarse grid (3 c2 nodes
per channel, node k of every channel in one evaluation as the model's water; 2 phase
nodes), expanded in log (:func:`~uwlab.calibrate.surrogate_parts.second_order_logs`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.fit_frames import FrameData, ObservationSet
from uwlab.calibrate.fit_model import (
    light_groups,
)
from uwlab.calibrate.surrogate_frame import tabulate_frame
from uwlab.calibrate.surrogate_parts import (
    BLUR_NODE_SPAN,
    MAX_BLUR_NODES,
    BlurLayout,
    effective_windows,
    nodes_for,
)
from uwlab.calibrate.surrogate_table import (
    MS_N,
    MS_SBAR,
    N_DELTA,
    Surrogate,
    UniformGrid,
    lagrange_weights,
)
from uwlab.errors import CalibrationError
from uwlab.model import multiple as mm
from uwlab.model.multiple import ORDERS
from uwlab.model.similar_waters import KAPPA, KAPPA_TWO_ORDERS
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera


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
    double_backscatter: bool | None = None,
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
    double_backscatter : bool, optional
        Every order: the volume light's second wide-angle scattering explicit (backscatter
        in c1 plus the second order per unit b1^2 in c2, closure KAPPA_TWO_ORDERS), as the
        model's :attr:`~uwlab.model.multiple.AllOrdersAssembly.double_backscatter`;
        default the model's :data:`~uwlab.model.multiple.DOUBLE_BACKSCATTER`.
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
            # resolved here: a worker process has the model's default, not this one's
            peak_orders=bool(mm.PEAK_ORDERS if peak_orders is None else peak_orders),
            double_backscatter=bool(
                mm.DOUBLE_BACKSCATTER if double_backscatter is None else double_backscatter
            ),
        )
        sur = build_in_parallel(frames, obs, board, camera, kwargs, workers, progress)
        sur.build_seconds = time.perf_counter() - t0
        return sur
    if orders not in ORDERS:
        raise CalibrationError(f"`orders` must be one of {', '.join(ORDERS)}, got {orders!r}")
    multiple = orders == "multiple"
    every_peak = multiple and bool(mm.PEAK_ORDERS if peak_orders is None else peak_orders)
    double = multiple and bool(
        mm.DOUBLE_BACKSCATTER if double_backscatter is None else double_backscatter
    )
    kappa = KAPPA_TWO_ORDERS if double else KAPPA
    nc = len(c_windows)
    wwin = [(0.05, 0.95)] * nc if w_windows is None else list(w_windows)
    wwin = [(float(max(lo, 0.0)), float(min(hi, 0.999))) for lo, hi in wwin]
    if multiple:
        win1, win2, fine, f_fine, h_fine = effective_windows(
            phase, c_windows, wwin, x_window, kappa=kappa
        )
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
    ms_tables = [[np.full((m, n_cs, n_x, MS_N), log_tiny) for _ in range(nc)] for _ in group_q]
    # the volume light's second order explicit: its first scattering in c1 (quasi-direct)
    ms_back1 = [
        [np.full((m, n_cd, n_x) if double else (0, 0, 0), log_tiny) for _ in range(nc)]
        for _ in group_q
    ]
    if multiple:
        for gi in range(len(group_q)):
            for ch in range(nc):
                ms_tables[gi][ch][..., MS_SBAR] = 0.0
    peak_cache: dict[tuple[int, int], tuple[NDArray[np.float64], list[NDArray[np.float64]]]] = {}
    kernel_cache: dict[tuple[float, int, int], list[list[NDArray[np.float64]]]] = {}
    for fi, f in enumerate(frames):
        tabulate_frame(
            fi,
            f,
            blay=blay,
            board=board,
            board_shadow=board_shadow,
            camera=camera,
            cd_all=cd_all,
            cs_all=cs_all,
            double=double,
            every_peak=every_peak,
            frames=frames,
            gd=gd,
            gs=gs,
            gdl=gdl,
            group_q=group_q,
            gx=gx,
            kernel_cache=kernel_cache,
            log_att=log_att,
            log_direct=log_direct,
            log_scatter=log_scatter,
            ms_back1=ms_back1,
            ms_spread=ms_spread,
            ms_tables=ms_tables,
            multiple=multiple,
            n_cd=n_cd,
            n_cs=n_cs,
            n_sp=n_sp,
            nc=nc,
            obs=obs,
            only_frames=only_frames,
            orders=orders,
            peak_cache=peak_cache,
            phase=phase,
            progress=progress,
            sp_w=sp_w,
            spacing=spacing,
            ssel=ssel,
            tiny=tiny,
        )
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
        double_backscatter=double,
        ms_back1=ms_back1 if double else [],
    )
