"""`uwlab visibility RIG.toml --water WATER.toml`: how far the rig sees a target.

For a target straight ahead (or on the ray of --pixel), the contrast, the SNR from the
rig's sensor model and the narrowest resolvable bar against range, and the visibility
range where contrast (default 0.02) or SNR (default 3) falls below its threshold
(docs/reference/visibility-command.md). A fitted water with a [posterior] gives the
range as an interval. Prints a summary (or the JSON with --json); --out DIR writes
visibility.json, visibility.png and the resolved rig and water.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from uwlab.errors import InputError


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "visibility",
        help="visibility range of a target: contrast, SNR and detail against distance",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("rig", help="rig file (uwlab.rig/1)")
    p.add_argument(
        "--water", required=True, help="water file (uwlab.water/1, fitted or not) or a preset"
    )
    p.add_argument(
        "--target",
        default="0.8,0.18",
        help="TARGET,BACKGROUND albedos (default 0.8,0.18) or a board.toml (its white and "
        "black albedo; its square size is the chart detail)",
    )
    p.add_argument("--pixel", help="U,V: the target lies on this pixel's ray (default cx,cy)")
    p.add_argument(
        "--distances",
        help="MIN:MAX:N log-spaced ranges in m (default 0.1 m to 8 optical depths, 24)",
    )
    p.add_argument(
        "--refine", type=int, default=2, help="extra renders at each crossing, rounds (2)"
    )
    p.add_argument("--contrast-threshold", type=float, default=None, help="default 0.02")
    p.add_argument("--snr-threshold", type=float, default=None, help="default 3")
    p.add_argument(
        "--orders",
        choices=("single", "multiple"),
        default=None,
        help="model: single scattering or with the multiple-scattering term "
        "(default: the best the installed model has)",
    )
    p.add_argument("--json", action="store_true", help="print the JSON summary on stdout")
    p.add_argument("--out", help="write visibility.json, visibility.png and resolved inputs")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def load_water_arg(text: str) -> tuple[Any, dict[str, Any] | None, str]:
    """(Water, posterior or None, source) from a water file or a preset name."""
    from uwlab.optics import load_water_file, preset_names

    path = Path(text)
    if path.is_file():
        water, post = load_water_file(path)
        return water, post, str(path)
    names = list(preset_names())
    if text in names or text.lower() in [n.lower() for n in names]:
        water, _ = load_water_file({"preset": text}, file=f"--water {text}")
        return water, None, text
    raise InputError(f"--water: no file {text!r} and no preset of that name ({', '.join(names)})")


def parse_pair(text: str, option: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        vals = []
    if len(vals) != 2 or not all(np.isfinite(vals)):
        raise InputError(f"{option}: expected two numbers A,B, got {text!r}")
    return vals[0], vals[1]


def parse_target(text: str) -> Any:
    from uwlab.design import Target
    from uwlab.scene import load_board

    path = Path(text)
    if path.suffix == ".toml":
        board = load_board(path)  # validated: schema, keys, albedo ranges
        white = np.asarray(board.albedo_white, dtype=float)
        black = np.asarray(board.albedo_black, dtype=float)
        square = float(board.square_m)
        return Target(white, black, detail_m=square, name=path.stem)
    t, b = parse_pair(text, "--target")
    return Target(np.array([t]), np.array([b]), name="pair")


def parse_distances(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    parts = text.split(":")
    try:
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except (IndexError, ValueError):
        raise InputError(f"--distances: expected MIN:MAX:N, got {text!r}") from None
    if len(parts) != 3 or not (0 < lo < hi and np.isfinite(hi)) or n < 2:
        raise InputError(f"--distances: need 0 < MIN < MAX and N >= 2, got {text!r}")
    return np.geomspace(lo, hi, n)


def summary_lines(report: dict[str, Any]) -> list[str]:
    lines = [f"model: {report['model']['name']}"]
    for name, ch in report["channels"].items():
        r = ch["range_m"]
        text = "not visible" if r is None else f"{r:.3g} m"
        iv = ch.get("range_interval_m")
        if iv and None not in iv:
            text += f" [{iv[0]:.3g}, {iv[1]:.3g}]"
        tau = ch["optical_depth_at_range"]
        lines.append(
            f"{name}: range {text}  limited by {ch['limited_by']}"
            + ("" if tau is None else f"  optical depth {tau:.2f}")
        )
    r = report["range_m"]
    lines.append(
        "visibility range: " + ("none" if r is None else f"{r:.3g} m ({report['range_channel']})")
    )
    return lines


def run(args: argparse.Namespace) -> int:
    from uwlab.design import CONTRAST_THRESHOLD, SNR_THRESHOLD, posterior_bracket, visibility
    from uwlab.design.report import plot_visibility, visibility_report
    from uwlab.io import write_text_atomic
    from uwlab.io.jsonsafe import dumps
    from uwlab.optics import dump_water
    from uwlab.scene import dump_rig, load_rig

    rig_path = Path(args.rig)
    if not rig_path.is_file():
        raise InputError(f"rig file not found: {rig_path}")
    rig = load_rig(rig_path)
    water, posterior, water_src = load_water_arg(args.water)
    target = parse_target(args.target)
    pixel = parse_pair(args.pixel, "--pixel") if args.pixel else None
    distances = parse_distances(args.distances)
    cth = CONTRAST_THRESHOLD if args.contrast_threshold is None else args.contrast_threshold
    sth = SNR_THRESHOLD if args.snr_threshold is None else args.snr_threshold
    if args.refine < 0:
        raise InputError(f"--refine must be >= 0, got {args.refine}")
    if not (cth > 0 and sth > 0):
        raise InputError("--contrast-threshold and --snr-threshold must be > 0")
    out = Path(args.out) if args.out else None
    names = ("visibility.json", "visibility.png", "rig.resolved.toml", "water.resolved.toml")
    if out is not None:
        if out.exists() and not out.is_dir():
            raise InputError(f"--out {out} exists and is not a directory")
        existing = [str(out / n) for n in names if (out / n).exists()]
        if existing and not args.overwrite:
            raise InputError(f"{existing[0]} exists (use --overwrite)")
    waters = [("median", water)]
    if posterior is not None:
        clear, turbid = posterior_bracket(water, posterior)
        waters += [("clear", clear), ("turbid", turbid)]
    show = not args.quiet and sys.stderr.isatty()
    t0 = time.perf_counter()
    results = {}
    for label, w in waters:

        def progress(done: int, total: int, label: str = label) -> None:
            if show:
                print(f"[{label}] range {done}/{total} ({time.perf_counter() - t0:.0f} s)",
                      file=sys.stderr)  # fmt: skip

        results[label] = visibility(
            rig, w, target=target, pixel=pixel, distances=distances,
            contrast_threshold=cth, snr_threshold=sth, orders=args.orders, refine=args.refine,
            progress=progress,
        )  # fmt: skip
    vis = results["median"]
    report = visibility_report(
        vis,
        clear=results.get("clear"),
        turbid=results.get("turbid"),
        sources={"rig": str(rig_path), "water": water_src, "posterior": posterior is not None},
    )
    text = dumps(report, indent=2)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out / "visibility.json", text + "\n")
        plot_visibility(vis, out / "visibility.png", clear=results.get("clear"),
                        turbid=results.get("turbid"))  # fmt: skip
        dump_rig(rig, out / "rig.resolved.toml")
        dump_water(water, out / "water.resolved.toml", posterior=posterior)
    if args.json:
        print(text)
    else:
        print("\n".join(summary_lines(report)))
    if not args.quiet:
        where = f", wrote {len(names)} files to {out}" if out is not None else ""
        print(f"done in {time.perf_counter() - t0:.1f} s{where}", file=sys.stderr)
    return 0
