"""`uwlab capture PLAN.toml --out DIR [--sim | --port PORT --camera SPEC] [--dry-run]`.

Runs a capture session plan (``uwlab.session/1``) and writes a session directory (frames,
per-frame JSON sidecars, manifest with SHA-256). Re-running the same command on the same
directory resumes an interrupted session. With ``--sim`` the light controller is the
simulated firmware on a pseudo-terminal, driven by the real serial driver, and the camera
renders the plan's rig, water and target with the model.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from contextlib import ExitStack
from typing import Any

from uwlab.errors import ConfigError


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "capture",
        help="run a capture session plan (lights + camera) into a session directory",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("plan", help="session plan, uwlab.session/1 TOML")
    p.add_argument("--out", required=False, help="session directory (created, or resumed)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--sim", action="store_true", help="simulated controller (pty firmware) and camera"
    )
    mode.add_argument(
        "--port", help="light controller: serial port, pty path or socket://host:port URL"
    )
    p.add_argument(
        "--camera",
        default=None,
        help="camera: 'sim' (render the plan's scene), 'opencv:INDEX_OR_PATH', 'raw:FOLDER' "
        "(RAW files from a tethering tool); default 'sim' with --sim",
    )
    p.add_argument(
        "--dry-run", action="store_true", help="print the expanded plan and exit; touches nothing"
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a session of a different plan in --out (its files only)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.add_argument(
        "--quality", default="fast", help="model quality of the simulated camera (default fast)"
    )
    p.add_argument(
        "--timeout", type=float, default=0.5, help="light controller reply timeout per attempt (s)"
    )
    p.add_argument(
        "--retries", type=int, default=2, help="retries after a timeout or garbled reply"
    )
    p.add_argument(
        "--sim-inject",
        action="append",
        default=[],
        metavar="KIND@N[xCOUNT]",
        help=argparse.SUPPRESS,
    )
    p.set_defaults(func=run)


def _camera(spec: str, plan: Any, lights: Any, quality: str) -> Any:
    from uwlab.capture.cameras import OpenCVCamera, RawFolderCamera, SimulatedCamera

    kind, _, arg = spec.partition(":")
    if kind == "sim":
        if plan.water is None:
            raise ConfigError(
                "the simulated camera needs `water` in the plan", file=str(plan.source), key="water"
            )
        return SimulatedCamera(
            plan.rig,
            plan.water,
            lights=lights,
            channels=plan.channels,
            board=plan.board,
            quality=quality,
            rng=plan.seed,
        )
    if kind == "opencv":
        return OpenCVCamera(int(arg) if arg.isdigit() else arg)
    if kind == "raw":
        return RawFolderCamera(arg)
    raise ConfigError(f"--camera must be sim, opencv:INDEX_OR_PATH or raw:FOLDER, got {spec!r}")


def run(args: argparse.Namespace) -> int:
    from uwlab.capture import load_plan, run_session

    plan = load_plan(args.plan)  # validated before any device is touched
    if args.dry_run:
        print(plan.describe())
        return 0
    if not args.out:
        raise ConfigError("--out DIR is required (except with --dry-run)")
    if not args.sim and not args.port:
        raise ConfigError("give --sim, or --port PORT with --camera SPEC")
    camera_spec = args.camera or ("sim" if args.sim else None)
    if camera_spec is None:
        raise ConfigError("--camera is required with --port (sim, opencv:0, raw:FOLDER)")
    from uwlab.capture.lights import SerialLightController

    with ExitStack() as stack:
        if args.sim:
            from uwlab.capture import ControllerModel, Firmware, PtyServer

            n = max(4, max(plan.channels.values()) + 1)
            server: PtyServer = stack.enter_context(
                PtyServer(Firmware(ControllerModel(n_channels=n)))
            )
            for spec in args.sim_inject:
                m = re.fullmatch(r"(\w+)@(\d+)(?:x(\d+))?", spec)
                if not m:
                    raise ConfigError(f"--sim-inject: bad spec {spec!r} (KIND@N[xCOUNT])")
                server.inject(m.group(1), after=int(m.group(2)), count=int(m.group(3) or 1))
            port = server.port
        else:
            port = args.port
        lights = stack.enter_context(
            SerialLightController(port, timeout_s=args.timeout, retries=args.retries)
        )
        camera = stack.enter_context(_camera(camera_spec, plan, lights, args.quality))

        def ask(text: str) -> None:
            print(f"\n{text}\nPress Enter when ready...", file=sys.stderr, end="", flush=True)
            sys.stdin.readline()

        try:
            result = run_session(
                plan,
                args.out,
                camera=camera,
                lights=lights,
                overwrite=args.overwrite,
                progress=False if args.quiet else None,
                prompt=ask,
            )
        finally:
            # leave the lights off, best effort (a dead link must not hide the real error)
            for ch in plan.channels.values():
                try:
                    lights.set_enabled(ch, False)
                except Exception:
                    break
    summary = result.to_dict()
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        print(
            f"{result.out}: {result.n_resumed + result.n_captured}/{result.n_planned} frames "
            f"({result.n_captured} captured now, {result.n_resumed} already there)"
        )
    return 0
