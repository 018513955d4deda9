"""`uwlab lights optimize RIG.toml --water WATER.toml --scene SCENE.toml --out NEW.toml`.

Searches the rig's light positions, aims, beam widths and power shares (bounded, at a
fixed total radiant power) for the best objective over the field of view at the scene's
working distance, with the fast model (docs/reference/lights-command.md). Writes the new
rig, NEW.before.png / NEW.after.png (the view with the old and the new lights, through
the sensor model, noise-free) and NEW.json (objective before and after, the lights).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from uwlab.errors import InputError


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("lights", help="light placement for a rig", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    lsub = p.add_subparsers(dest="lights_command", required=True, metavar="ACTION")
    o = lsub.add_parser("optimize", help="search light placement for an objective",
                        description=__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    o.add_argument("rig", help="rig file (uwlab.rig/1) whose lights are placed")
    o.add_argument("--water", required=True, help="water file (uwlab.water/1) or a preset")
    o.add_argument("--scene", required=True,
                   help="scene file: its surfaces set the working distance (its rig and "
                   "water are replaced by RIG and --water)")  # fmt: skip
    o.add_argument("--objective", required=True,
                   choices=("contrast", "snr", "uniformity", "restorability"))  # fmt: skip
    o.add_argument("--bounds", help="KEY=LO:HI,... over x, y, z [m], aim_deg, beam_deg, share")
    o.add_argument("--power", type=float, help="total radiant power budget [W] (default: RIG's)")
    o.add_argument("--vary", default="position,direction,beam,power",
                   help="what may change (default position,direction,beam,power)")  # fmt: skip
    o.add_argument("--max-evals", type=int, default=400, help="fast-model evaluations (400)")
    o.add_argument("--starts", type=int, default=8, help="random starts (8)")
    o.add_argument("--search-width", type=int, default=48, help="camera width in the search")
    o.add_argument("--image-width", type=int, default=None, help="before/after width (<=160)")
    o.add_argument("--orders", choices=("single", "multiple"), default=None,
                   help="model (default: the best the installed model has)")  # fmt: skip
    o.add_argument("--seed", type=int, default=0, help="seed of the random starts")
    o.add_argument("--out", required=True, help="the new rig file (NEW.toml)")
    o.add_argument("--json", action="store_true", help="print the JSON report on stdout")
    o.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    o.add_argument("--quiet", action="store_true", help="no progress on stderr")
    o.set_defaults(func=run)


def images(result: Any, sensor: Any) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """16-bit before/after images on one scale (sensor model, noise-free)."""
    from uwlab.sensor import radiance_to_dn

    before = result.images["before"].components["total"]
    after = result.images["after"].components["total"]
    if sensor is not None:
        sp = dataclasses.replace(sensor, bayer=None, flat=None)
        return (radiance_to_dn(before, sp, noise=False), radiance_to_dn(after, sp, noise=False),
                {"mode": "sensor", "noise": False})  # fmt: skip
    peak = float(np.percentile(np.maximum(before, after), 99.9)) or 1.0
    scale = 65535.0 / peak

    def conv(a: np.ndarray) -> np.ndarray:
        return np.clip(np.rint(a * scale), 0, 65535).astype(np.uint16)

    return conv(before), conv(after), {"mode": "linear", "dn_per_radiance": scale}


def run(args: argparse.Namespace) -> int:
    from uwlab.cli.visibility import load_water_arg
    from uwlab.design.lights import optimize_lights, parse_bounds
    from uwlab.io import write_text_atomic
    from uwlab.io.jsonsafe import dumps
    from uwlab.scene import Scene, dump_rig, load_rig, load_scene
    from uwlab.sensor import write_png16

    for name in ("rig", "scene"):
        if not Path(getattr(args, name)).is_file():
            raise InputError(f"{name} file not found: {getattr(args, name)}")
    rig = load_rig(args.rig)
    water, _post, water_src = load_water_arg(args.water)
    base = load_scene(args.scene)
    scene = Scene(rig, water, base.surfaces)
    bounds = parse_bounds(args.bounds)
    vary = frozenset(v.strip() for v in args.vary.split(",") if v.strip())
    bad = vary - {"position", "direction", "beam", "power"}
    if bad or not vary:
        raise InputError(f"--vary: unknown {sorted(bad) or '(empty)'}; "
                         "choose from position, direction, beam, power")  # fmt: skip
    if args.power is not None and not args.power > 0:
        raise InputError(f"--power must be > 0 W, got {args.power}")
    out = Path(args.out)
    if out.suffix != ".toml":
        raise InputError(f"--out must name the new rig file (.toml), got {out}")
    stem = out.with_suffix("")
    targets = [out, Path(f"{stem}.before.png"), Path(f"{stem}.after.png"), Path(f"{stem}.json")]
    existing = [str(t) for t in targets if t.exists()]
    if existing and not args.overwrite:
        raise InputError(f"{existing[0]} exists (use --overwrite)")
    show = not args.quiet and sys.stderr.isatty()
    t0 = time.perf_counter()

    def progress(n: int, best: float) -> None:
        if show and (n % 10 == 0 or n == 1):
            print(f"evaluation {n}: best {args.objective} {best:.5g} "
                  f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)  # fmt: skip

    result = optimize_lights(
        scene, objective=args.objective, bounds=bounds, power_w=args.power, vary=vary,
        search_width=args.search_width, image_width=args.image_width,
        max_evals=args.max_evals, starts=args.starts, orders=args.orders, rng=args.seed,
        progress=progress,
    )  # fmt: skip
    before, after, img_meta = images(result, rig.sensor)
    report = {
        "objective": args.objective,
        "before": result.before,
        "after": result.after,
        "improvement": result.after - result.before,
        "fast_model": {"before": result.before_fast, "after": result.after_fast},
        "evaluations": result.evaluations,
        "power_budget_w": result.power_w,
        "lights_before": result.start,
        "lights_after": result.best,
        "bounds": {k: list(v) for k, v in bounds.items()},
        "vary": sorted(vary),
        "model": result.model,
        "notes": result.notes,
        "images": {"before": targets[1].name, "after": targets[2].name, **img_meta},
        "inputs": {"rig": args.rig, "water": water_src, "scene": args.scene},
    }
    text = dumps(report, indent=2)
    out.parent.mkdir(parents=True, exist_ok=True)
    dump_rig(result.rig, out)
    write_png16(targets[1], before)
    write_png16(targets[2], after)
    write_text_atomic(targets[3], text + "\n")
    for note in result.notes:
        print(f"uwlab lights: note: {note}", file=sys.stderr)
    if args.json:
        print(text)
    else:
        print(f"{args.objective}: {result.before:.5g} -> {result.after:.5g} "
              f"(model: {result.model['orders']} scattering)")  # fmt: skip
    if not args.quiet:
        print(f"wrote {out} and 3 files beside it in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr)  # fmt: skip
    return 0
