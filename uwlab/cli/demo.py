"""`uwlab demo --out DIR`: the lab pipeline end to end on simulated devices.

The chain of docs/tutorials/lab-pipeline.md, command for command: capture a
camera-calibration session and calibrate the camera, put it into the rig; capture a
water session and fit the water, put the fitted k into the rig; capture a small survey
and restore it with the calibrated rig and water. Then DIR/summary.json compares every
recovered value with the simulation's truth (``camera.fx_rel_error``,
``water.c_rel_error`` per channel, ``restore.albedo_rmse`` per image) and DIR/report.html
shows the pictures.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from uwlab.errors import InputError

HELP = "run capture -> calibrate -> restore end to end on simulated devices"

#: the shipped inputs of the demo (relative to the repository's calib/)
PLANS = ("camera-views", "water-fit", "survey")


def calib_dir() -> Path:
    """The repository's calib/ folder (the demo's shipped plans, rigs and boards)."""
    import uwlab

    root = Path(uwlab.__file__).resolve().parents[1] / "calib"
    if not (root / "demo" / "rig.toml").is_file():
        raise InputError(f"the demo needs the repository's calib/ folder, not found at {root}")
    return root


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("demo", help=HELP, description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output folder (created; must be empty)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="short water fit (150 steps), two survey frames",
    )
    p.add_argument("--steps", type=int, default=None, help="water-fit MCMC steps (default 600)")
    p.add_argument("--method", default="tv", help="restoration method (default tv)")
    p.add_argument(
        "--fit-figures",
        action="store_true",
        help="also draw the water fit's figures (DIR/water-report/: trace, corner, residuals; "
        "about as long again as the fit itself)",
    )
    p.set_defaults(func=run)


def chain(
    out: Path, calib: Path, *, quick: bool, steps: int, method: str, figures: bool = True
) -> list[list[str]]:
    """The commands of the demo (``uwlab`` argv lists), in order.

    The same as docs/tutorials/lab-pipeline.md, with paths inside ``out``; without
    ``figures`` the water fit draws no report figures (``--report``).
    """
    plans, ses = out / "plans", out / "sessions"
    cam_board = str(calib / "boards" / "charuco_7x5.toml")
    water_board = str(calib / "boards" / "charuco_5x4_80mm.toml")
    survey = sorted(str(p) for p in (ses / "survey" / "frames").glob("*.png"))

    def o(name: str) -> str:
        return str(out / name)

    # 24 walkers: emcee's DE moves need at least twice the 10 free parameters (c, w, g, k)
    fit = ["--steps", str(steps), "--walkers", "24", "--quiet"]
    return [
        ["capture", str(plans / "camera-views.toml"), "--out", str(ses / "camera-views"), "--sim"],
        ["calibrate", "camera", str(ses / "camera-views" / "frames"), "--board", cam_board,
         "--out", o("camera.toml"), "--quiet"],
        ["rig", "set-camera", o("rig.toml"), o("camera.toml"), "--out", o("rig-camera.toml")],
        ["capture", str(plans / "water-fit.toml"), "--out", str(ses / "water-fit"), "--sim"],
        ["calibrate", "water", str(ses / "water-fit"), "--rig", o("rig-camera.toml"),
         "--board", water_board, "--out", o("water-fit.toml"),
         *(["--report", o("water-report")] if figures else []), *fit],
        ["rig", "set-sensor", o("rig-camera.toml"), o("water-fit.toml"),
         "--out", o("rig-calibrated.toml")],
        ["capture", str(plans / "survey.toml"), "--out", str(ses / "survey"), "--sim"],
        ["restore", *survey, "--rig", o("rig-calibrated.toml"), "--water", o("water-fit.toml"),
         "--nav", o("survey-nav.csv"), "--out", o("restored"), "--method", method, "--quiet"],
    ]  # fmt: skip


def prepare(out: Path, calib: Path, *, quick: bool) -> None:
    """Copy the shipped inputs into ``out`` (plans with absolute paths; quick: 2 survey frames)."""
    from uwlab.io.atomic import write_text_atomic
    from uwlab.io.toml import read_toml, write_toml

    (out / "plans").mkdir(parents=True)
    hw = read_toml(calib / "demo" / "hardware-rig.toml")
    user = read_toml(calib / "demo" / "rig.toml")
    write_toml(out / "plans" / "hardware-rig.toml", hw)
    write_toml(out / "rig.toml", user)
    for name in PLANS:
        plan = read_toml(calib / "sessions" / f"{name}.toml")
        plan["rig"] = str(out / "plans" / "hardware-rig.toml")
        plan["water"] = str(calib / "demo" / "water.toml")
        plan["board"] = str((calib / "sessions" / plan["board"]).resolve())
        if name == "survey" and quick:
            plan["steps"] = plan["steps"][:2]
        write_toml(out / "plans" / f"{name}.toml", plan)
    nav = (calib / "demo" / "survey-nav.csv").read_text().splitlines()
    write_text_atomic(out / "survey-nav.csv", "\n".join(nav[:3] if quick else nav) + "\n")


def run(args: argparse.Namespace) -> int:
    from uwlab.cli.demo_report import summarise, write_report
    from uwlab.cli.main import main

    out = Path(args.out).resolve()
    if out.exists() and any(out.iterdir()):
        raise InputError(f"--out {out} exists and is not empty")
    steps = args.steps if args.steps is not None else (150 if args.quick else 600)
    if steps < 10:
        raise InputError(f"--steps must be >= 10, got {steps}")
    calib = calib_dir()
    t0 = time.perf_counter()
    prepare(out, calib, quick=args.quick)
    timings: dict[str, float] = {}
    opts = {"quick": args.quick, "steps": steps, "method": args.method, "figures": args.fit_figures}
    n = len(chain(out, calib, **opts))
    for i in range(n):
        # rebuilt each time: the restore step lists the survey frames captured before it
        argv = chain(out, calib, **opts)[i]
        label = " ".join(argv[:2]) if argv[0] in ("calibrate", "rig") else argv[0]
        print(f"[{i + 1}/{n}] uwlab {' '.join(argv)}", file=sys.stderr, flush=True)
        t = time.perf_counter()
        rc = main(argv)
        timings[
            f"{i + 1:02d} {label}" + (f" {Path(argv[1]).stem}" if label == "capture" else "")
        ] = round(time.perf_counter() - t, 2)
        if rc != 0:
            raise InputError(f"step {i + 1} (uwlab {label}) failed with exit status {rc}")
    summary = summarise(out, calib, quick=args.quick)
    summary["timing_s"] = timings | {"total": round(time.perf_counter() - t0, 2)}
    write_report(out, summary)
    print(f"wrote {out / 'summary.json'} and {out / 'report.html'}", file=sys.stderr)
    return 0
