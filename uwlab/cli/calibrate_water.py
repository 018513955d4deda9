"""`uwlab calibrate water`: Bayesian fit of the water from board frames.

See docs/how-to/calibrate-water.md.

``uwlab calibrate water SESSION_DIR_or_IMAGES --rig rig.toml --board board.toml --out water.toml``
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from uwlab.errors import InputError


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "water",
        help="fit water a, b, phase function and k to board frames (emcee)",
        description="Fit the water (a, b per channel, phase parameter), the radiometric "
        "constant k and optionally the light scale to frames of a ChArUco board of known "
        "reflectance, with emcee. Writes water.toml with a [posterior] table, the chain "
        "(.npy) and optionally a report folder.",
    )
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="SESSION_DIR_or_IMAGES",
        help="a capture session directory, or image files / folders",
    )
    p.add_argument("--rig", required=True, help="rig.toml (uwlab.rig/1) with [sensor]")
    p.add_argument("--board", required=True, help="board.toml (uwlab.board/1)")
    p.add_argument("--out", required=True, help="water.toml to write")
    p.add_argument("--report", help="folder for the report figures (PNG)")
    p.add_argument(
        "--fix",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="hold a parameter fixed: c_R=0.4, w=0.5, g=0.9, k=rig, k=1e6,1.2e6,1e6, "
        "light_scale=1 (repeatable)",
    )
    p.add_argument(
        "--free-light-scale",
        action="store_true",
        help="fit the light-intensity scale (needs k fixed)",
    )
    p.add_argument(
        "--phase",
        choices=("hg", "ff"),
        default="hg",
        help="phase function: Henyey-Greenstein g or Fournier-Forand backscatter "
        "fraction B (default hg)",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=3000,
        help="most MCMC steps (default 3000); the chain stops once it is 50 "
        "autocorrelation times long",
    )
    p.add_argument("--walkers", type=int, default=32, help="walkers (default 32)")
    p.add_argument("--burn-in", type=int, default=None, help="steps discarded (default steps/4)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--pose",
        choices=("detect", "sidecar"),
        default="detect",
        help="board pose: ChArUco detection (default) or the session sidecar's target "
        "(simulated sessions)",
    )
    p.add_argument(
        "--bin",
        type=int,
        default=None,
        help="binning factor to the fit resolution (default: width/160)",
    )
    p.add_argument(
        "--block", type=int, default=None, help="pixel block averaged into one observation (fit px)"
    )
    p.add_argument("--min-frames", type=int, default=2, help="fewest registered frames (default 2)")
    p.add_argument(
        "--model-error",
        type=float,
        default=None,
        help="relative model error while the MAP is searched (default 0.01); the sampling "
        "uses the coherent and the per-pixel error estimated from the residuals there",
    )
    p.add_argument(
        "--orders",
        choices=("single", "multiple"),
        default=None,
        help="scattering orders of the fit's model: multiple (every order) or single "
        "(the paper's); default: the rig's [model] orders, else multiple",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.add_argument(
        "--quiet",
        action="store_true",
        help="nothing on stderr but errors (warnings and skipped frames stay in --out)",
    )
    p.set_defaults(func=run, calibrate_func=run)


def _load_inputs(args: argparse.Namespace, rig: Any) -> tuple[list[Any], list[tuple[str, str]]]:
    """FrameInputs from a session directory or image files; plus frames skipped early."""
    from uwlab.calibrate.fit_frames import FrameInput
    from uwlab.calibrate.fit_sim import pose_from_rt
    from uwlab.cli.calibrate import expand_images
    from uwlab.sensor.io import read_image

    sensor = rig.sensor
    frames: list[Any] = []
    skipped: list[tuple[str, str]] = []
    if (
        len(args.inputs) == 1
        and Path(args.inputs[0]).is_dir()
        and (Path(args.inputs[0]) / "manifest.json").exists()
    ):
        from uwlab.capture import iter_frames

        by_name = {lt.name: lt for lt in rig.lights}
        for img_path, side in iter_frames(args.inputs[0]):
            name = str(side.get("id", img_path.stem))
            img, _ = read_image(img_path)
            lights = []
            for lname, rec in (side.get("lights") or {}).items():
                if lname not in by_name:
                    raise InputError(f"{img_path}: sidecar light {lname!r} is not in --rig")
                out = float(rec.get("output", 0.0))
                if out > 0:
                    lights.append(by_name[lname].scaled(out))
            s = side.get("sensor") or {}
            gain = float(s.get("gain_e", sensor.gain_e))
            expo = float(side.get("exposure_s", sensor.exposure_s))
            pose = None
            # a sidecar whose target is null states a frame of open water (no board): it
            # enters the fit as backscatter-only observations
            open_water = "target" in side and side["target"] is None
            if args.pose == "sidecar" and not open_water:
                tgt = side.get("target")
                if tgt is None:
                    skipped.append((name, "the sidecar gives no target pose"))
                    continue
                pose = pose_from_rt(tgt["rvec"], tgt["tvec"])
            frames.append(
                FrameInput(name, img, expo, gain, lights, pose=pose, open_water=open_water)
            )
        return frames, skipped
    if args.pose == "sidecar":
        raise InputError("--pose sidecar needs a capture session directory")
    for path in expand_images(args.inputs):
        img, _ = read_image(path)
        frames.append(
            FrameInput(
                path.name, img, float(sensor.exposure_s), float(sensor.gain_e), list(rig.lights)
            )
        )
    return frames, skipped


def _contributions(fit: Any, frames: list[Any]) -> list[dict[str, Any]]:
    """Per frame: what gave its pose, the observations and fit pixels it gave the
    likelihood (board, open water)."""
    obs = fit.likelihood.obs
    out = []
    for i, frame in enumerate(frames):
        name = frame.name
        sel = obs.frame == i
        board = sel & (obs.kind == 1)
        water = sel & (obs.kind == 0)
        out.append(
            {
                "name": name,
                "role": "board" if np.any(board) else "open water (backscatter only)",
                "pose": frame.pose_note,
                "board_observations": int(board.sum()),
                "water_observations": int(water.sum()),
                "board_pixels": int(sum(obs.members[j].size for j in np.flatnonzero(board))),
                "water_pixels": int(sum(obs.members[j].size for j in np.flatnonzero(water))),
            }
        )
    return out


def run(args: argparse.Namespace) -> int:
    # the first line comes before the fit's imports (seconds on a busy machine)
    if not args.quiet:
        print(
            f"uwlab calibrate water: {len(args.inputs)} input(s); loading the fit",
            file=sys.stderr,
            flush=True,
        )
    from uwlab.calibrate.fit_frames import prepare_frames
    from uwlab.calibrate.fit_likelihood import MODEL_ERROR
    from uwlab.calibrate.fit_parameters import parse_fix
    from uwlab.calibrate.report import save_chain, water_table, write_report
    from uwlab.calibrate.water_fit import FitOptions, fit_water
    from uwlab.io.atomic import write_text_atomic
    from uwlab.io.jsonsafe import dumps as json_dumps
    from uwlab.scene import dumps_toml, load_board, load_rig

    for opt, val, lo in (
        ("--steps", args.steps, 10),
        ("--walkers", args.walkers, 4),
        ("--min-frames", args.min_frames, 1),
    ):
        if val < lo:
            raise InputError(f"{opt} must be >= {lo}, got {val}")
    if args.walkers % 2:
        raise InputError(f"--walkers must be even, got {args.walkers}")
    model_error = MODEL_ERROR if args.model_error is None else float(args.model_error)
    if not (math.isfinite(model_error) and model_error >= 0):
        raise InputError(f"--model-error must be >= 0, got {args.model_error}")
    rig = load_rig(args.rig)
    if rig.sensor is None:
        raise InputError(
            f"--rig {args.rig}: needs a [sensor] table (black level, gain, read noise)"
        )
    board = load_board(args.board)
    out = Path(args.out)
    chain_path = out.with_suffix(".chain.npy")
    report = Path(args.report) if args.report else None
    for path, opt in ((out, "--out"), (chain_path, "chain")):
        if path.exists() and not args.overwrite:
            raise InputError(f"{opt} {path} exists (use --overwrite to replace it)")
        if not path.parent.exists():
            raise InputError(f"{opt} {path}: folder {path.parent} does not exist")
    if report is not None and report.exists() and any(report.iterdir()) and not args.overwrite:
        raise InputError(f"--report {report} exists and is not empty (use --overwrite)")
    channels = (
        ("R", "G", "B")
        if board.n_channels == 3
        else tuple(f"c{i}" for i in range(board.n_channels))
    )
    k_rig = None if rig.sensor.k is None else np.atleast_1d(np.asarray(rig.sensor.k, np.float64))
    fixed = parse_fix(args.fix, channels, args.phase, k_rig)
    if args.free_light_scale and not all(f"k_{c}" in fixed for c in channels):
        raise InputError("--free-light-scale needs k fixed (--fix k=rig or values)")
    progress = not args.quiet
    tty = sys.stderr.isatty()
    t0 = time.perf_counter()

    def note(msg: str) -> None:
        if not args.quiet:
            print(f"[{time.perf_counter() - t0:5.1f} s] {msg}", file=sys.stderr, flush=True)

    note("reading the frames")
    inputs, early_skipped = _load_inputs(args, rig)
    if not inputs and not early_skipped:
        raise InputError("no frames given")
    note(f"registering {len(inputs)} frames")
    frames, skipped, cam_fit = prepare_frames(
        inputs, board, rig.camera, rig.sensor, bin_factor=args.bin, progress=note
    )
    all_skipped = [(n, r) for n, r in early_skipped] + [(s.name, s.reason) for s in skipped]
    for name, reason in all_skipped:
        if not args.quiet:
            print(f"skipped {name}: {reason}", file=sys.stderr)
    n_open = sum(1 for f in frames if f.open_water)
    if len(frames) < args.min_frames:
        raise InputError(
            f"board registered in {len(frames)} of {len(frames) + len(all_skipped)} frames"
            + (f" (open water in {n_open})" if n_open else "")
            + f", need at least {args.min_frames}"
        )

    options = FitOptions(
        channels=channels,
        phase=args.phase,
        fixed=fixed,
        free_light_scale=args.free_light_scale,
        k_ref=k_rig,
        walkers=args.walkers,
        steps=args.steps,
        burn_in=args.burn_in,
        seed=args.seed,
        block=args.block,
        model_error=model_error,
        min_frames=args.min_frames,
        orders=args.orders or rig.orders or "multiple",
    )

    t_first: list[float] = []
    last_line = [-1.0]

    def say(i: int, n: int) -> None:
        now = time.perf_counter()
        if not t_first:
            t_first.append(now - 1e-9)
        eta = (now - t_first[0]) / max(i - 1, 1) * (n - i) if i > 1 else float("nan")
        eta_s = f", at most about {eta:.0f} s left" if math.isfinite(eta) and i < n else ""
        msg = f"sampling step {i}/{n}{eta_s}"
        if tty:
            print(f"\r{msg}   ", end="" if i < n else "\n", file=sys.stderr, flush=True)
        elif i == n or now - last_line[0] >= 5.0:  # a log file: a line every 5 s
            last_line[0] = now
            note(msg)

    note(f"{len(frames)} frames registered")

    # the CLI reports fit.warnings itself, in its own words; no library's warning text
    # (numpy's overflow notes, emcee's) reaches stderr
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_water(
            frames,
            board,
            cam_fit,
            options,
            progress=say if progress else None,
            note=note if progress else None,
        )
        fixed = dict(fit.space.fixed)
    contributions = _contributions(fit, frames)
    for row in contributions:
        if row["board_observations"]:
            note(
                f"{row['name']}: {row['board_observations']} board and "
                f"{row['water_observations']} open-water observations "
                f"({row['board_pixels']} + {row['water_pixels']} fit pixels; "
                f"{row['pose']})"
            )
        else:
            note(
                f"{row['name']}: open water, backscatter only: "
                f"{row['water_observations']} observations ({row['water_pixels']} fit pixels)"
            )
    save_chain(fit, chain_path)
    names = ", ".join(f.name for f in frames)
    desc = f"fitted by uwlab calibrate water from {len(frames)} frames ({names})"
    table = water_table(fit, chain_path=chain_path.name, description=desc)
    table["posterior"]["frames_used"] = [f.name for f in frames]
    table["posterior"]["frames_skipped"] = [f"{n}: {r}" for n, r in all_skipped]
    write_text_atomic(out, dumps_toml(table))
    figures: list[Path] = []
    if report is not None:
        figures = write_report(fit, report, frame_names=[f.name for f in frames])
    elapsed = time.perf_counter() - t0
    summ = fit.summary()
    if args.json:
        doc = {
            "out": str(out),
            "chain": str(chain_path),
            "report": [str(p) for p in figures],
            "parameters": {k: summ[k] for k in sorted(summ)},
            "fixed": fixed,
            "frames_used": [f.name for f in frames],
            "frame_contributions": contributions,
            "frames_skipped": [{"name": n, "reason": r} for n, r in all_skipped],
            "acceptance_fraction": float(np.mean(fit.acceptance)),
            "autocorrelation_time": dict(zip(fit.space.free, map(float, fit.tau), strict=True)),
            "warnings": fit.warnings,
            "seconds": elapsed,
        }
        print(json_dumps(doc, indent=2))
    else:
        for name in fit.space.all_names + [f"{p}_{c}" for p in ("a", "b") for c in channels]:
            if name in fixed:
                print(f"{name:12s} = {fixed[name]:.6g} (fixed)")
            else:
                q = summ[name]
                print(f"{name:12s} = {q['median']:.6g}  [{q['p16']:.6g}, {q['p84']:.6g}]")
        print(
            f"acceptance {np.mean(fit.acceptance):.3f}; max tau {np.nanmax(fit.tau):.1f} "
            f"steps; chain {fit.n_steps} steps x {fit.chain.shape[1]} walkers"
        )
        if not args.quiet:  # the warnings are also in water.toml's [posterior]
            for w in fit.warnings:
                print(f"warning: {w}", file=sys.stderr)
        print(
            f"wrote {out} and {chain_path}"
            + (f" and {len(figures)} figures in {report}" if report else "")
        )
    return 0
