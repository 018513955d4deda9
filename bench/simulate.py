"""Benchmark of `uwlab simulate`: time of each component at 640x480 and 1280x800 (RGB, two
spot lights, textured plane), as ratios against baselines run in this same process:

* ``unit``: a fixed numpy workload (Beer-Lambert direct radiance of every pixel in float64,
  repeated 10 times), so the numbers compare across noisy or different machines;
* ``mitsuba``: Mitsuba 3 ``volpath`` (max_depth 3, single scattering) at the sample count
  whose render is within 1 % (relative RMS over 8x8 block means) of a high-spp reference
  on the same scene; found on a reduced-resolution copy of the scene and scaled by the
  pixel count (Mitsuba's cost is linear in pixels x samples). Needs the `reference` extra.

Usage: python bench/simulate.py [--sizes 640x480,1280x800] [--repeat 3] [--no-mitsuba]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from uwlab.model import COMPONENTS, render
from uwlab.scene import Camera, Rig, Scene, load_scene

TARGET_S = 2.0  # issue 2: all four components of 1280x800 RGB in at most 2 s


def bench_scene(width: int, height: int) -> Scene:
    base = load_scene("calib/examples/tank/scene.toml")
    f = 600.0 * width / 640
    cam = Camera(width, height, f, f, (width - 1) / 2, (height - 1) / 2)
    return Scene(Rig(cam, base.rig.lights, base.rig.sensor), base.water, base.surfaces)


def unit_workload(width: int, height: int) -> float:
    rng = np.random.default_rng(0)
    d = 1.0 + rng.random(width * height)
    s = 1.0 + rng.random(width * height)
    c = np.array([0.5, 0.4, 0.3])
    t0 = time.perf_counter()
    for _ in range(10):
        e = 20.0 / s[:, None] ** 2 * np.exp(-c[None, :] * s[:, None])
        _ = 0.5 / np.pi * e * np.exp(-c[None, :] * d[:, None])
    return time.perf_counter() - t0


def time_render(scene: Scene, repeat: int) -> dict[str, float]:
    render(scene)  # compile the kernels, warm caches
    best: dict[str, float] = {}
    for _ in range(repeat):
        tm: dict[str, float] = {}
        render(scene, timings=tm)
        for k, v in tm.items():
            best[k] = min(best.get(k, np.inf), v)
    return best


def mitsuba_time(scene: Scene) -> dict[str, float] | None:
    try:
        from uwlab.reference.validation import spp_for_error
    except Exception:
        return None
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        return None
    cam = scene.camera
    small_w = 160
    s = small_w / cam.width
    small = Camera(
        small_w,
        int(round(cam.height * s)),
        cam.fx * s,
        cam.fy * s,
        (small_w - 1) / 2,
        (round(cam.height * s) - 1) / 2,
    )
    sc = replace(scene, rig=Rig(small, scene.rig.lights, scene.rig.sensor))
    res = spp_for_error(sc, target=0.01, component="single_total", reference_spp=2048, block=8)
    scale = (cam.width * cam.height) / (small.width * small.height)
    sec = res.get("seconds_extrapolated", res["seconds"]) * scale
    return {"spp": res.get("spp_extrapolated", res["spp"]), "seconds": sec}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="640x480,1280x800")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-mitsuba", action="store_true")
    args = ap.parse_args()
    for size in args.sizes.split(","):
        w, h = (int(x) for x in size.split("x"))
        scene = bench_scene(w, h)
        unit = unit_workload(w, h)
        best = time_render(scene, args.repeat)
        print(f"\n{w}x{h} RGB, 2 spot lights (best of {args.repeat}); unit workload {unit:.3f} s")
        print(f"  {'step':<22}{'seconds':>9}{'x unit':>9}")
        for k in ("trace", *COMPONENTS, "total"):
            if k in best:
                print(f"  {k:<22}{best[k]:>9.3f}{best[k] / unit:>9.1f}")
        print(f"  total / target ({TARGET_S:.0f} s): {best['total'] / TARGET_S:.2f}")
        if not args.no_mitsuba:
            mt = mitsuba_time(scene)
            if mt is None:
                print("  mitsuba: not installed (pip install -e '.[reference]')")
            else:
                speedup = mt["seconds"] / best["total"]
                print(
                    f"  mitsuba volpath at 1 % error: {mt['spp']:.0f} spp, {mt['seconds']:.1f} s "
                    f"(scaled from 160 px wide); uwlab speed-up x{speedup:.0f}"
                )


if __name__ == "__main__":
    main()
