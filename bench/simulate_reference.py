"""Mitsuba 3 reference survey of the validation scenes (and uwlab comparison if available).

    nice -n 10 python bench/simulate_reference.py --spp 2048 --width 40 --out out/ref.json

For each scene of :func:`uwlab.reference.validation.validation_cases` it renders the
reference components with Mitsuba, the full multiple-scattering image, and (when
``uwlab.model.render`` exists) uwlab's components, and prints / writes the statistics
that docs/explanation/validation.md tabulates. ``--equal-error`` adds the Mitsuba spp and
time that reach 1 % relative RMS error on one scene, extrapolated when the spp budget runs
out (not reproducible for illumination scatter; the measured comparison is
``bench/simulate.py --mitsuba``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def main(argv: list[str] | None = None) -> int:
    from uwlab.reference.mitsuba_scene import render_mitsuba
    from uwlab.reference.validation import (
        block_mean,
        compare_components,
        multiple_scattering_departure,
        reference_components,
        spp_for_error,
        surface_pixels,
        validation_cases,
        validation_scene,
    )

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=2048)
    ap.add_argument("--spp-multiple", type=int, default=1024)
    ap.add_argument("--width", type=int, default=40)
    ap.add_argument("--cases", nargs="*", default=None)
    ap.add_argument("--equal-error", action="store_true")
    ap.add_argument("--equal-error-spp", type=int, default=1024)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)

    uw_render: Any = None
    try:
        from uwlab.model import render as uw_render
    except ImportError:
        pass
    height = args.width * 3 // 4
    results: dict[str, Any] = {"spp": args.spp, "width": args.width, "height": height}
    for name, kw in validation_cases().items():
        if args.cases and name not in args.cases:
            continue
        scene = validation_scene(width=args.width, height=height, **kw)
        ref = reference_components(scene, spp=args.spp)
        multi, t_multi = render_mitsuba(
            scene, spp=args.spp_multiple, components=["multiple"], seed=4242
        )
        row: dict[str, Any] = {
            "mitsuba_seconds": ref.seconds,
            "multiple_seconds": t_multi,
            "fractions": {
                c: float(np.median(ref.mean[c] / np.maximum(ref.mean["single_total"], 1e-30)))
                for c in ("direct", "backscatter", "blur_isc")
            },
            "mc_rel_se": {
                c: float(
                    np.median(
                        ref.block_se[c] / np.maximum(block_mean(ref.mean[c], ref.blocks[c]), 1e-30)
                    )
                )
                for c in ("direct", "backscatter", "blur_isc")
            },
            "multiple_vs_single": multiple_scattering_departure(
                ref.mean["single_total"], multi["multiple"]
            ),
        }
        if uw_render is not None:
            t0 = time.perf_counter()
            uw = uw_render(scene)
            uw = {k: np.asarray(v, np.float64) for k, v in uw.items()}
            row["uwlab_seconds"] = time.perf_counter() - t0
            row["compare"] = compare_components(uw, ref, mask=surface_pixels(scene))
            row["uwlab_vs_multiple"] = multiple_scattering_departure(
                np.asarray(uw["total"], np.float64), multi["multiple"]
            )
        results[name] = row
        print(name, json.dumps(row, indent=None), flush=True)
    if args.equal_error:
        scene = validation_scene(
            width=args.width, height=height, **validation_cases()["fronto-hg-tau1"]
        )
        for comp, block in (("direct", 1), ("single_total", 1), ("single_total", 8)):
            key = f"equal_error_{comp}_block{block}"
            results[key] = spp_for_error(
                scene,
                component=comp,
                block=block,
                reference_spp=4 * args.equal_error_spp,
                max_spp=args.equal_error_spp,
                start_spp=max(1, args.equal_error_spp // 4),
            )
            print(key, json.dumps(results[key]), flush=True)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
