"""CPU seconds per stage of one `uwlab simulate` run (issue 12 item 1: profile first).

Runs the command line in this process, as a fresh ``uwlab simulate`` would (run it once
before, so numba's cache is warm), and prints process CPU seconds of: the imports and the
parser, loading the scene, tracing, each component (and the multiple term's parts), the
output files, and the numba dispatch (first call of each cached kernel in a process: the
in-process render's CPU minus a second render's).

Usage: python bench/simulate_stages.py SCENE.toml [--orders single|multiple] [--out DIR]
"""

from __future__ import annotations

import time

T_START = time.process_time()

import argparse  # noqa: E402
import functools  # noqa: E402
import importlib  # noqa: E402
import tempfile  # noqa: E402
from collections import defaultdict  # noqa: E402
from typing import Any  # noqa: E402

SPENT: dict[str, float] = defaultdict(float)


def _timed(label: str, fn: Any) -> Any:
    @functools.wraps(fn)
    def wrapper(*a: Any, **k: Any) -> Any:
        t0 = time.process_time()
        try:
            return fn(*a, **k)
        finally:
            SPENT[label] += time.process_time() - t0

    return wrapper


def _outermost(label: str, fn: Any) -> Any:
    """Like :func:`_timed`, counting only the outermost of nested calls (a binned or
    peak blur's forward calls the inner operator's)."""
    depth = [0]

    @functools.wraps(fn)
    def wrapper(*a: Any, **k: Any) -> Any:
        depth[0] += 1
        t0 = time.process_time()
        try:
            return fn(*a, **k)
        finally:
            depth[0] -= 1
            if depth[0] == 0:
                SPENT[label] += time.process_time() - t0

    return wrapper


def _wrap_cached(cls: type, name: str, label: str) -> None:
    prop = cls.__dict__[name]
    prop.func = _timed(label, prop.func)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--orders", default="multiple")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    t0 = time.process_time()
    cli_main = importlib.import_module("uwlab.cli.main")
    cli_main.build_parser()
    imports = time.process_time() - t0
    sim = importlib.import_module("uwlab.cli.simulate")
    scene_pkg = importlib.import_module("uwlab.scene")
    model_pkg = importlib.import_module("uwlab.model")
    render_mod = importlib.import_module("uwlab.model.render")
    multiple = importlib.import_module("uwlab.model.multiple")
    assembly = importlib.import_module("uwlab.model.assembly")
    staged = importlib.import_module("uwlab.io.staged")
    blur_mod = importlib.import_module("uwlab.model.blur")
    peak_orders = importlib.import_module("uwlab.model.peak_orders")

    def patch(mod: Any, name: str, label: str) -> None:
        setattr(mod, name, _timed(label, getattr(mod, name)))

    patch(scene_pkg, "load_scene", "load scene")
    for cls, tag in ((assembly.ModelAssembly, "single"), (multiple.AllOrdersAssembly, "all")):
        for name in ("blur", "outside", "backscatter", "scatter_gain", "direct_gain"):
            if name in cls.__dict__:
                _wrap_cached(cls, name, f"{tag}.{name}")
    # the blur's own parts, each call counted once (the all-orders blur nests the
    # single-scattering operator class): set-up, application, the peak's spread
    ops = blur_mod.BlurOperator
    ops.__init__ = _outermost("blur: set-up (BlurOperator)", ops.__init__)  # type: ignore[method-assign]
    ops.forward = _outermost("blur: apply (BlurOperator.forward)", ops.forward)  # type: ignore[method-assign]
    ops._near = _outermost("blur: near field", ops._near)  # type: ignore[method-assign]
    pob = peak_orders.PeakOrdersBlur
    pob.forward = _outermost("blur: all-orders forward (wide + peak)", pob.forward)  # type: ignore[method-assign]
    patch(sim, "to_image", "write: sensor image")
    patch(staged.StagedOutputs, "save_npy", "write: npy")
    patch(sim, "_write_tif16", "write: tif")
    patch(sim, "write_display_png", "write: png")
    steps: dict[str, float] = {}
    orig_render = getattr(model_pkg, "render")  # noqa: B009
    cpu = type("Clock", (), {"perf_counter": staticmethod(time.process_time)})

    def render(*a: Any, **k: Any) -> Any:
        k["timings"] = steps
        return orig_render(*a, **k)

    setattr(model_pkg, "render", render)  # noqa: B010
    saved_clock = getattr(render_mod, "time")  # noqa: B009
    setattr(render_mod, "time", cpu)  # noqa: B010
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["simulate", args.scene, "--out", args.out or tmp, "--overwrite", "--quiet"]
        t1 = time.process_time()
        cli_main.main([*argv, "--orders", args.orders])
        run_cpu = time.process_time() - t1
    first = dict(steps)
    parts = dict(SPENT)
    again: dict[str, float] = {}
    orig_render(scene_pkg.load_scene(args.scene), timings=again, orders=args.orders)
    setattr(render_mod, "time", saved_clock)  # noqa: B010
    print(f"{args.scene} orders={args.orders}: CPU seconds (parts inclusive, first use)")
    print("  (blur: apply includes the near field and the binned all-orders operator's inner")
    print("   forward; the all-orders forward includes its wide blur and the peak's spread)")
    print(f"  {'imports + parser':<36}{imports:>8.3f}")
    print(f"  {'load scene':<36}{parts.get('load scene', 0.0):>8.3f}")
    for name, v in first.items():
        if name != "total":
            print(f"  render: {name:<28}{v:>8.3f}")
    for lab, t in parts.items():
        if lab.startswith(("single.", "all.")):
            print(f"    {lab:<34}{t:>8.3f}")
    print(f"  {'render total':<36}{first['total']:>8.3f}")
    print(f"  {'numba dispatch (1st - 2nd render)':<36}{first['total'] - again['total']:>8.3f}")
    for lab, t in parts.items():
        if lab.startswith("blur: "):
            print(f"    {lab:<42}{t:>8.3f}")
    for lab in ("write: sensor image", "write: npy", "write: tif", "write: png"):
        print(f"  {lab:<36}{parts.get(lab, 0.0):>8.3f}")
    print(f"  {'CLI run (after imports)':<36}{run_cpu:>8.3f}")
    print(f"  {'process (imports + CLI run)':<36}{imports + run_cpu:>8.3f}")


if __name__ == "__main__":
    main()
