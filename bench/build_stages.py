"""CPU seconds per stage of ``build_operator`` and of a render's non-blur components, as on
main before s6-build (``bench/_build_baseline.py``) and now, in this process (issue 12
items 1-2: profile, then make the parts outside the blur fast).

Per scene (bench/simulate.py's scenes, default fronto-hg, tilted-ff, depth-hg at
1280x800, single scattering): the build's stages (trace, direct gain, scatter gain, blur
set-up, backscatter, blur offset, source gain) and a render of direct, backscatter and
illumination scatter (trace, each component), best of ``--repeat`` after a warm-up,
and the ratio now / main of each stage's CPU seconds. The blur is the library's own in
both rows (its set-up is in the build's ``blur_setup`` and ``blur_offset``).

Usage: python bench/build_stages.py [--size 1280x800] [--scenes fronto-hg,tilted-ff,depth-hg]
       [--repeat 2]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import sys
import time
from collections.abc import Iterator
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _build_baseline import main_build  # noqa: E402
from simulate import bench_scene  # noqa: E402

from uwlab.model import build_operator, render  # noqa: E402

NON_BLUR = ["direct", "backscatter", "illumination_scatter"]


@contextlib.contextmanager
def cpu_clocks() -> Iterator[None]:
    """build_operator's and render's stage timings in process CPU seconds."""
    mods = [importlib.import_module(m) for m in ("uwlab.model.operator", "uwlab.model.render")]
    saved = [m.time for m in mods]  # type: ignore[attr-defined]
    clock = type("Clock", (), {"perf_counter": staticmethod(time.process_time)})
    for m in mods:
        m.time = clock  # type: ignore[attr-defined]
    try:
        yield
    finally:
        for m, t in zip(mods, saved, strict=True):
            m.time = t  # type: ignore[attr-defined]


def stages(scene, repeat: int) -> tuple[dict[str, float], dict[str, float]]:  # type: ignore[no-untyped-def]
    """Best-of-``repeat`` CPU seconds per stage of the build and of the non-blur render."""
    build: dict[str, float] = {}
    rend: dict[str, float] = {}
    for _ in range(repeat):
        with cpu_clocks():
            op = build_operator(scene, orders="single")
            tm: dict[str, float] = {}
            render(scene, components=NON_BLUR, timings=tm, orders="single")
        for best, new in ((build, op.timings), (rend, tm)):
            for k, v in new.items():
                best[k] = min(best.get(k, float("inf")), v)
    return build, rend


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1280x800")
    ap.add_argument("--scenes", default="fronto-hg,tilted-ff,depth-hg")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.lower().split("x"))
    for name in args.scenes.split(","):
        small = bench_scene(name, 64, 40)
        for ctx in (main_build, contextlib.nullcontext):  # compile (or load) the kernels
            with ctx():
                build_operator(small, orders="single")
                render(small, components=NON_BLUR, orders="single")
        scene = bench_scene(name, w, h)
        with main_build():
            base = stages(scene, args.repeat)
        now = stages(scene, args.repeat)
        for label, b, n in (("build", base[0], now[0]), ("render", base[1], now[1])):
            print(f"{name} {w}x{h} {label} (CPU s, best of {args.repeat}): main -> now (ratio)")
            for k in n:
                ratio = n[k] / b[k] if b.get(k, 0.0) > 0 else float("nan")
                print(f"  {k:<22}{b.get(k, float('nan')):8.3f} -> {n[k]:8.3f}   x{ratio:.2f}")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
