"""`uwlab simulate SCENE.toml --out DIR`: render the model's components of a scene.

Writes (formats.md) DIR/{direct,blur,backscatter,illumination_scatter,total}.npy as float32
(H, W, C) mean radiance per pixel [W m^-2 sr^-1], with ``orders = "multiple"`` (the
default; ``[model]`` table or ``--orders``) also DIR/multiple.npy (every order beyond the
first, included in total.npy), DIR/image.tif (16-bit DN, through the sensor model when the
rig has [sensor], else a linear scaling recorded in meta.json), DIR/image.png (a display
rendering of it: exposure-normalised, sRGB tone curve, 8-bit, saturated pixels magenta with
a legend) and DIR/meta.json (scene, versions, timing).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from uwlab import __version__
from uwlab.errors import InputError
from uwlab.io import jsonsafe
from uwlab.io.staged import StagedOutputs, check_output_dir

OUTPUTS = ("direct", "blur", "backscatter", "illumination_scatter", "multiple")


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "simulate", help="render a scene with the image-formation model", description=__doc__
    )
    p.add_argument("scene", help="scene file (uwlab.scene/1)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--components",
        default=None,
        help="comma-separated subset of: "
        + ", ".join(OUTPUTS)
        + " (default: all; multiple only with orders = multiple)",
    )
    p.add_argument(
        "--orders",
        choices=("single", "multiple"),
        default=None,
        help="scattering orders: single (the paper) or multiple (every order); "
        "default: the scene's [model] table, else multiple",
    )
    p.add_argument(
        "--quality",
        choices=("fast", "exact"),
        default="fast",
        help="fast (default) or brute-force exact",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    p.add_argument("--no-noise", action="store_true", help="noise-free image.png (expected DN)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def _check_finite(name: str, arr: np.ndarray) -> None:
    """A result with NaN or inf is an error before anything is written."""
    bad = ~np.isfinite(arr)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(
            f"the model gives non-finite radiance in {name} ({int(bad.sum())} values, "
            f"first at {where}); check the scene's values (nothing was written)"
        )


def to_image(
    total: np.ndarray, scene, *, seed: int, noise: bool
) -> tuple[np.ndarray, dict[str, Any]]:  # type: ignore[no-untyped-def]
    """16-bit image of the total radiance and how it was formed."""
    sensor = scene.rig.sensor
    if sensor is not None:
        from uwlab.sensor.model import radiance_to_dn

        dn = radiance_to_dn(total, sensor, rng=np.random.default_rng(seed), noise=noise)
        return dn, {"mode": "sensor", "seed": seed, "noise": noise}
    peak = float(np.percentile(total, 99.9)) if total.size else 0.0
    scale = 65535.0 / peak if peak > 0 else 1.0
    dn = np.clip(np.rint(total * scale), 0, 65535).astype(np.uint16)
    return dn, {"mode": "linear", "dn_per_radiance": scale}


def _write_tif16(path: Path, image: np.ndarray) -> None:
    import tifffile

    from uwlab.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        photometric = "rgb" if image.ndim == 3 and image.shape[2] == 3 else "minisblack"
        tifffile.imwrite(tmp, image, photometric=photometric)


def write_display_png(
    path: Path, image: np.ndarray, scene: Any, image_meta: dict[str, Any]
) -> None:
    """8-bit sRGB display rendering of the DN image; saturated pixels marked, with a legend."""
    import cv2

    from uwlab.io.atomic import write_atomic
    from uwlab.sensor.display import add_legend, display_rgb

    sensor = scene.rig.sensor
    black = float(sensor.black_level) if sensor is not None else 0.0
    white = float(sensor.white_level) if sensor is not None else None
    rgb, n_sat = display_rgb(image, black_level=black, white_level=white)
    image_meta["display_png"] = {"saturated_pixels": n_sat, "percentile_white": 99.5}
    if n_sat:
        rgb = add_legend(rgb, f"magenta = saturated ({n_sat} px)")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:  # pragma: no cover - cv2 encodes any uint8 RGB
        raise InputError(f"cannot encode {path}")
    write_atomic(path, buf.tobytes())


def run(args: argparse.Namespace) -> int:
    from uwlab.model import render
    from uwlab.scene import load_scene, rig_to_table, water_to_table

    scene_path = Path(args.scene)
    if not scene_path.is_file():
        raise InputError(f"scene file not found: {scene_path}")
    out = check_output_dir(args.out)
    scene = load_scene(scene_path)  # validated before anything is written
    orders = args.orders or scene.model_orders
    allowed = OUTPUTS if orders == "multiple" else OUTPUTS[:-1]
    if args.components is None:
        wanted = list(allowed)
    else:
        wanted = [c.strip() for c in args.components.split(",") if c.strip()]
    bad = [c for c in wanted if c not in allowed]
    if bad or not wanted:
        raise InputError(
            f"--components: unknown {', '.join(bad) or '(empty)'} for orders = {orders}; "
            f"choose from {', '.join(allowed)}"
        )
    targets = [out / f"{c}.npy" for c in wanted] + [
        out / "total.npy",
        out / "image.tif",
        out / "image.png",
        out / "meta.json",
    ]
    existing = [str(t) for t in targets if t.exists()]
    if existing and not args.overwrite:
        raise InputError(f"{existing[0]} exists (use --overwrite)")
    show = not args.quiet and sys.stderr.isatty()
    t0 = time.perf_counter()
    steps = {"n": 0}

    def progress(name: str) -> None:
        steps["n"] += 1
        if show:
            print(
                f"[{steps['n']}/{len(wanted)}] {name} ({time.perf_counter() - t0:.1f} s)",
                file=sys.stderr,
            )

    timings: dict[str, float] = {}
    result = render(
        scene,
        components=wanted,
        quality=args.quality,
        progress=progress,
        timings=timings,
        orders=orders,
    )
    for name in [*wanted, "total"]:
        _check_finite(name, result[name])
    image, image_meta = to_image(result["total"], scene, seed=args.seed, noise=not args.no_noise)
    resolved = {
        "rig": rig_to_table(scene.rig),
        "water": water_to_table(scene.water),
        "model": {"orders": orders},
    }
    meta = {
        "scene": str(scene_path.resolve()),
        "components": wanted,
        "orders": orders,
        "quality": args.quality,
        "shape": list(result["total"].shape),
        "channels": list(scene.water.channels),
        "units": "W m^-2 sr^-1 (mean radiance per pixel)",
        "image": image_meta,
        "timing_s": {k: round(v, 4) for k, v in timings.items()},
        "versions": {
            "uwlab": __version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
        "resolved": resolved,
    }
    # every file is staged and published together: a failure leaves none of them
    with StagedOutputs(out, overwrite=args.overwrite) as staged:
        for name in [*wanted, "total"]:
            staged.save_npy(f"{name}.npy", result[name])
        staged.write_with("image.tif", lambda tmp: _write_tif16(Path(tmp), image))
        staged.write_with(
            "image.png", lambda tmp: write_display_png(Path(tmp), image, scene, image_meta)
        )
        staged.write_text("meta.json", jsonsafe.dumps(meta, indent=2))  # with display_png
    if not args.quiet:
        print(
            f"wrote {len(wanted) + 4} files to {out} in {time.perf_counter() - t0:.1f} s",
            file=sys.stderr,
        )
    return 0
