"""`uwlab restore`: restore the albedo of survey images (batch, resumable, parallel)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from uwlab.errors import InputError
from uwlab.io.atomic import write_text_atomic

HELP = "restore albedo from images (depth maps or navigation), in batch"


def _option(text: str) -> tuple[str, Any]:
    key, sep, val = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        value: Any = json.loads(val)
    except ValueError:
        value = val
    return key.replace("-", "_"), value


#: the solvers' names (:data:`uwlab.restore.solvers.METHODS`, checked by a test): the
#: parser is built by every command, and importing the solvers costs a second of start-up
METHOD_NAMES = ("direct", "richardson-lucy", "tikhonov", "tv", "wiener")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("restore", help=HELP, description=__doc__.splitlines()[0])
    p.add_argument("images", nargs="+", metavar="IMAGES", help="PNG, TIFF or camera RAW files")
    p.add_argument("--rig", required=True, help="rig.toml (camera, sensor, lights)")
    p.add_argument("--water", required=True, help="water.toml (fitted or preset)")
    geo = p.add_mutually_exclusive_group(required=True)
    geo.add_argument("--depth-dir", help="folder with <stem>.depth.npy|.tif|.png per image")
    geo.add_argument(
        "--nav",
        help="CSV image,altitude_m,roll_deg,pitch_deg[,exposure_s,gain] (flat seafloor)",
    )
    geo.add_argument(
        "--poses",
        metavar="SESSION",
        help="capture session: depth from each frame's board pose (sidecar target)",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--method", default="tv", choices=METHOD_NAMES, help="solver (default tv)")
    p.add_argument(
        "--option",
        "-O",
        action="append",
        type=_option,
        default=[],
        metavar="KEY=VALUE",
        help="solver option, e.g. -O lam=0.1 -O max_iter=300 -O tau=1.1",
    )
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="threads of one image's numerical kernels (numba, OpenCV, scipy.fft); default: "
        "all cores with --workers 1, cores // workers with local workers, 1 per Dask task",
    )
    p.add_argument("--scheduler", help="Dask scheduler address (tcp://host:8786)")
    p.add_argument("--overwrite", action="store_true", help="redo finished images")
    p.add_argument("--draws", type=int, default=0, help="posterior draws for a std map (>= 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the posterior draws")
    p.add_argument("--format", dest="output_format", choices=("npy", "tif"), default="npy")
    p.add_argument("--json", action="store_true", help="print the summary rows as JSON")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from uwlab.restore.batch import (
        BatchConfig,
        config_dict,
        run_batch,
        summary_table,
    )
    from uwlab.restore.outputs import check_outputs
    from uwlab.scene import load_rig, load_water_file

    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    if args.threads is not None and args.threads < 1:
        raise InputError(f"--threads must be >= 1, got {args.threads}")
    if args.draws == 1 or args.draws < 0:
        raise InputError(f"--draws must be 0 or >= 2, got {args.draws}")
    # validate the configuration before any output is written
    load_rig(args.rig)
    _, posterior = load_water_file(args.water)
    if args.draws and posterior is None:
        raise InputError(f"{args.water}: --draws needs a [posterior] table")
    for src in (args.depth_dir, args.nav, args.poses):
        if src is not None and not Path(src).exists():
            raise InputError(f"not found: {src}")
    if args.poses is not None and not (Path(args.poses) / "board.toml").is_file():
        raise InputError(f"--poses {args.poses}: no board.toml (not a capture session?)")
    from uwlab.restore.solvers import check_options

    options = dict(args.option)
    check_options(args.method, options)
    cfg = BatchConfig(
        rig=args.rig,
        water=args.water,
        out_dir=args.out,
        depth_dir=args.depth_dir,
        nav=args.nav,
        poses=args.poses,
        method=args.method,
        options=options,
        overwrite=args.overwrite,
        draws=args.draws,
        seed=args.seed,
        output_format=args.output_format,
        threads=args.threads,
    )
    # no file of the user's replaced, no two inputs sharing outputs: before anything is written
    check_outputs(args.images, args.out, args.output_format, overwrite=args.overwrite)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "restore-config.json", json.dumps(config_dict(cfg), indent=2))
    progress = sys.stderr.isatty() and not args.quiet
    rows = run_batch(
        list(args.images), cfg, workers=args.workers, scheduler=args.scheduler, progress=progress
    )
    seen: set[str] = set()
    for r in rows:
        for w in r.get("warnings", []):
            if w not in seen:
                seen.add(w)
                print(f"uwlab restore: warning: {w}", file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(summary_table(rows))
    return 1 if any(r.get("status") == "failed" for r in rows) else 0
