"""Benchmark: a full water fit (6 frames at 480x360, 32 walkers, >= 50 autocorrelation times).

    python bench/calibrate.py [--steps N] [--frames 6] [--size 480x360] [--old]
                              [--one-volume-order]

Simulates 6 board frames at 0.6 .. 1.5 m (fixtures/calib_sessions rig with its camera
scaled to ``--size``, board and water, rendered by uwlab.model.render through the sensor
model), then times the fit as ``uwlab calibrate water`` runs it with its defaults
(registration and binning to the fit resolution, first estimate, surrogate tabulation,
MAP, Laplace start, emcee until 50 autocorrelation times). Prints the time of each stage
and ratios to baselines measured in the same process: one direct render of one frame (the
model's own cost), one vectorised likelihood call of 32 walkers and, with ``--old``, the
fit as it ran before (a fixed chain of ``--steps`` from a small ball); with
``--one-volume-order``, the same fit with the volume light's second order off
(``uwlab.model.multiple.DOUBLE_BACKSCATTER = False``: the surrogate without its tables)
first, and the CPU seconds of the default fit against it.
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import time
import warnings
from pathlib import Path

import numpy as np

from uwlab.calibrate.fit_frames import prepare_frames
from uwlab.calibrate.fit_sbc import scaled_rig
from uwlab.calibrate.fit_sim import centred_tvec, pose_from_rt, simulate_frames
from uwlab.calibrate.registration import board_plane
from uwlab.calibrate.surrogate_pool import close_pool
from uwlab.calibrate.water_fit import FitOptions, default_workers, fit_water
from uwlab.model import render
from uwlab.scene import load_board, load_rig, load_water
from uwlab.scene.scene import Scene

HERE = Path(__file__).resolve().parents[1] / "fixtures" / "calib_sessions"
POSES = [
    (0.6, (0.2, 0.1, 0.0)),
    (0.75, (-0.2, 0.2, 0.0)),
    (0.9, (0.1, -0.3, 0.0)),
    (1.1, (0.0, 0.25, 0.1)),
    (1.3, (-0.15, 0.0, 0.0)),
    (1.5, (0.0, 0.0, 0.1)),
]
EXPOSURES = [0.002, 0.003, 0.003, 0.004, 0.005, 0.006]


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return float(r.ru_utime + r.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--walkers", type=int, default=32)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--size", default="480x360", help="camera size WxH (default 480x360)")
    ap.add_argument(
        "--old", action="store_true", help="also time the fixed 3000-step chain (before)"
    )
    ap.add_argument(
        "--one-volume-order",
        action="store_true",
        help="also time the fit with DOUBLE_BACKSCATTER off (baseline, same process)",
    )
    args = ap.parse_args()
    w_px, h_px = (int(v) for v in args.size.lower().split("x"))
    rig = scaled_rig(load_rig(HERE / "rig.toml"), w_px, h_px)
    water = load_water(HERE / "water.toml")
    board = load_board(HERE / "board.toml")
    poses = [pose_from_rt(rv, centred_tvec(board, d, rv)) for d, rv in POSES[: args.frames]]
    t0 = time.perf_counter()
    frames_in, _ = simulate_frames(
        rig, water, board, poses, exposures_s=EXPOSURES[: args.frames], rng=1
    )
    t_sim = time.perf_counter() - t0
    # baseline 1: one direct render of one frame
    t0, c0 = time.perf_counter(), time.process_time()
    render(Scene(rig, water, [board_plane(board, poses[0].R, poses[0].t)]))
    t_render, cpu_render = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    frames, _, cam = prepare_frames(frames_in, board, rig.camera, dataclasses.replace(rig.sensor))
    t_prep, cpu_prep = time.perf_counter() - t0, time.process_time() - c0
    t_old = None
    with warnings.catch_warnings(record=True) as wl:
        warnings.simplefilter("always")
        k_rig = np.asarray(rig.sensor.k)
        if args.old:
            t0 = time.perf_counter()
            old = FitOptions(
                steps=3000,
                walkers=args.walkers,
                seed=1,
                k_ref=k_rig,
                stop_when_converged=False,
                laplace_start=False,
                orders=rig.orders or "multiple",
                board_shadow=False,
            )
            fit_old = fit_water(frames, board, cam, old)
            t_old = t_prep + time.perf_counter() - t0
        cpu_one = None
        if args.one_volume_order:
            import uwlab.model.multiple as mm

            default = mm.DOUBLE_BACKSCATTER
            mm.DOUBLE_BACKSCATTER = False
            try:
                c0, ch0 = time.process_time(), _children_cpu()
                fit_water(frames, board, cam, _options(args, k_rig, rig.orders))
                close_pool()
                cpu_one = time.process_time() - c0 + _children_cpu() - ch0
            finally:
                mm.DOUBLE_BACKSCATTER = default
        t0, c0 = time.perf_counter(), time.process_time()
        ch0 = _children_cpu()
        # the session is a uwlab render, which has no visibility term: no board shadow
        opts = FitOptions(
            steps=args.steps,
            walkers=args.walkers,
            seed=1,
            k_ref=k_rig,
            board_shadow=False,
            orders=rig.orders or "multiple",  # the frames were rendered with these
        )
        fit = fit_water(frames, board, cam, opts)
        t_fit, cpu_fit = time.perf_counter() - t0, time.process_time() - c0
        # the table builders' CPU time (worker processes, counted once they have ended)
        close_pool()
        cpu_workers = _children_cpu() - ch0
    # baseline 2: one vectorised likelihood call of all walkers
    lik = fit.likelihood
    n_fit_calls = lik.n_calls
    pts = fit.chain[-1]
    t0 = time.perf_counter()
    for _ in range(20):
        lik.log_prob(pts)
    t_like = (time.perf_counter() - t0) / 20
    total = t_prep + t_fit
    t_sur = sum(v for k, v in fit.seconds.items() if k.startswith("surrogate"))
    tau = float(np.nanmax(fit.tau))
    print(
        f"frames {len(frames)} at {args.size} (fit resolution {cam.width}x{cam.height}), "
        f"observations {lik.obs.n_obs}, walkers {args.walkers}, "
        f"steps {fit.n_steps} of at most {args.steps} (burn-in {fit.burn_in})"
    )
    print(f"simulation of the session (not timed as fit): {t_sim:.1f} s")
    cpu_total = cpu_prep + cpu_fit + cpu_workers
    print(
        f"full water fit: {total:.1f} s wall, {cpu_total:.1f} CPU-s "
        f"({cpu_workers:.1f} of them in {opts.workers or default_workers()} table-building "
        "processes; target <= 60 s wall on the 2-core machine)"
    )
    print(f"  registration     {t_prep:7.1f} s")
    for k, v in fit.seconds.items():
        print(f"  {k:16s} {v:7.1f} s")
    print(f"  likelihood points evaluated on the last table: {n_fit_calls}")
    print(
        f"max autocorrelation time {tau:.1f} steps -> "
        f"{(fit.n_steps - fit.burn_in) / tau:.0f} tau after burn-in"
    )
    print(f"acceptance fraction {np.mean(fit.acceptance):.3f}")
    print(
        f"baseline: one render of one frame {t_render:.2f} s; "
        f"one likelihood call ({args.walkers} walkers) {t_like * 1e3:.2f} ms"
    )
    if t_old is not None:
        print(
            f"before (fixed 3000 steps from a small ball): {t_old:.1f} s, "
            f"{(fit_old.n_steps - fit_old.burn_in) / float(np.nanmax(fit_old.tau)):.0f} tau "
            f"after burn-in; now / before = {total / t_old:.2f}"
        )
    print(
        f"CPU: one render of one frame {cpu_render:.2f} CPU-s; "
        f"fit / render = {cpu_total / cpu_render:.1f} in CPU seconds"
    )
    print(
        f"ratios: fit / render = {total / t_render:.1f}; "
        f"fit / likelihood call = {total / t_like:.0f}; "
        f"surrogate build / (frames x render) = {t_sur / (len(frames) * t_render):.2f}"
    )
    s = fit.summary()
    for name in ("c_R", "c_G", "c_B", "b_R", "b_G", "b_B", "g"):
        print(f"  {name} = {s[name]['median']:.4f} [{s[name]['p2_5']:.4f}, {s[name]['p97_5']:.4f}]")
    if cpu_one is not None:
        print(
            f"volume light's second order: fit {cpu_total - cpu_prep:.1f} CPU-s with it, "
            f"{cpu_one:.1f} without (DOUBLE_BACKSCATTER off); with / without = "
            f"{(cpu_total - cpu_prep) / cpu_one:.2f}"
        )
    for w in wl:
        print(f"warning: {w.message}")


def _options(args: argparse.Namespace, k_rig: np.ndarray, orders: str | None) -> FitOptions:
    """The fit's options as the timed run has them."""
    return FitOptions(
        steps=args.steps,
        walkers=args.walkers,
        seed=1,
        k_ref=k_rig,
        board_shadow=False,
        orders=orders or "multiple",
    )


if __name__ == "__main__":
    main()
