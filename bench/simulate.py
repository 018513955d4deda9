"""Benchmark of `uwlab simulate` (issue 12): per-component time of each bench scene, as ratios
against baselines run in this same process, and a measured comparison with Mitsuba 3.

Scenes (RGB, the tank rig's two spot lights, tank water coefficients):

* ``fronto-hg``: the tank example's fronto-parallel textured wall, Henyey-Greenstein g = 0.9;
* ``fronto-ff``: the same with Fournier-Forand (Petzold fit, the Jerlov presets' phase);
* ``tilted-{hg,ff,petzold,tabulated}``: a checkerboard plane tilted by 30 degrees about the
  vertical, with each phase function (``tabulated``: a 9-knot user table);
* ``depth-hg``: a depth map (a sinusoidal relief with a box, i.e. a depth step).

Baselines measured in this run:

* ``unit``: a fixed numpy workload (Beer-Lambert direct radiance of every pixel in float64,
  repeated 10 times), so the numbers compare across noisy or different machines;
* per phase function, the ratio of its time to HG's on the same geometry (issue 12: no
  phase function may be 100x slower than HG).

Times are wall-clock *and* process CPU seconds (all threads): on a shared machine the
wall clock measures the load, the CPU time the work (on an idle 2-core machine the wall
time of the parallel kernels is about half their CPU time).

Mitsuba (``--mitsuba``, needs the `reference` extra): on ``fronto-hg`` at a small size
(``--mitsuba-size``, default 80x50), both renderers run here on the same scene:

* Mitsuba's error at a fixed time budget equal to uwlab's render time of that scene;
* the spp and time Mitsuba needs to reach 1 % on direct + backscatter (finite variance),
  by doubling the spp until the measured error is at most 1 %.

Error = relative RMS over ``--mitsuba-block`` x ``--mitsuba-block`` block means (default 8;
1: over surface pixels) and channels, ||x - ref|| / ||ref||, of direct + backscatter
against a high-spp Mitsuba reference with other seeds (its own noise, from its two halves,
subtracted in quadrature). Per pixel, Mitsuba's direct alone needs ~80 000 spp for 1 %
(docs/explanation/validation.md), too long for a bench; uwlab's own error is printed in
the same metric.

The step table times the paper's single scattering (``orders = "single"``); the orders
table prints, per scene, the render and the operator build with ``orders = "single"`` and
``"multiple"`` (CPU seconds, wall in brackets, best of ``--repeat``, both in this process
on the same scene) and their CPU ratios (issue 10: at most 1.5); the multiple model once
per ``--peak-orders`` and ``--double-backscatter`` setting (default: the library's
defaults of the day; ``both``: a row with each). ``--orders-only`` prints only that table.

CLI (issue 12: 1 s through the command line after the first run): per ``--cli-scenes``
scene, the scene is written as scene.toml (``dump_scene``) and ``python -m uwlab simulate``
runs twice as a subprocess with each order; the second run's wall and CPU seconds (user +
sys of the child) are printed ("CLI second run"), the first only pays numba's cache.
``--cli-baseline DIR`` (a folder holding a baseline ``uwlab/`` package, e.g. ``git archive
main uwlab | tar -x -C DIR``) runs the same command with that package first on
``PYTHONPATH``, after its own first run, and prints both second runs and their CPU ratio
(best of ``--cli-repeat``); ``--stages`` prints bench/simulate_stages.py's CPU seconds per
stage of each CLI scene; ``--only-cli`` skips the in-process tables.

Usage: python bench/simulate.py [--size 1280x800] [--scenes fronto-hg,tilted-ff]
       [--repeat 3] [--cli-scenes fronto-hg,tilted-ff,depth-hg] [--no-orders]
       [--peak-orders default|on|off|both] [--double-backscatter default|on|off|both]
       [--orders-only] [--only-cli] [--cli-baseline DIR] [--cli-repeat 1] [--stages]
       [--mitsuba] [--mitsuba-size 80x50] [--mitsuba-ref-spp 4096]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

import uwlab.model.multiple as multiple_module
from uwlab.model import COMPONENTS, build_operator, render
from uwlab.optics import Water
from uwlab.optics.phase import (
    FF_PETZOLD_MU,
    FF_PETZOLD_N,
    FournierForand,
    HenyeyGreenstein,
    Petzold,
    PhaseFunction,
    Tabulated,
)
from uwlab.scene import Camera, Plane, Rig, Scene, load_scene
from uwlab.scene.surfaces import DepthMap

#: the module (``uwlab.model.render`` the attribute is the function)
render_module = importlib.import_module("uwlab.model.render")

TARGET_S = 1.0  # issue 12: all components of 1280x800 RGB in at most 1 s

PHASES: dict[str, Callable[[], PhaseFunction]] = {
    "hg": lambda: HenyeyGreenstein(0.9),
    "ff": lambda: FournierForand(FF_PETZOLD_N, FF_PETZOLD_MU),
    "petzold": Petzold,
    "tabulated": lambda: Tabulated(
        [0, 1, 5, 10, 30, 60, 90, 120, 180], [2000, 800, 150, 40, 4, 0.6, 0.2, 0.15, 0.2]
    ),
}


def _camera(width: int, height: int) -> Camera:
    f = 600.0 * width / 640
    return Camera(width, height, f, f, (width - 1) / 2, (height - 1) / 2)


def _checker(n: int = 8, texels: int = 16) -> np.ndarray:
    t = np.indices((n * texels, n * texels)).sum(0) // texels % 2
    return np.where(t[..., None] == 1, 0.8, 0.1) * np.ones(3)


def bench_scene(name: str, width: int, height: int) -> Scene:
    """The bench scene ``name`` (``<geometry>-<phase>``) at ``width`` x ``height``."""
    geometry, phase_name = name.split("-", 1)
    base = load_scene("calib/examples/tank/scene.toml")
    bw = base.water
    water = Water(bw.absorption, bw.scattering, PHASES[phase_name](), bw.channels)
    cam = _camera(width, height)
    rig = Rig(cam, base.rig.lights, base.rig.sensor)
    if geometry == "fronto":
        return Scene(rig, water, base.surfaces)
    if geometry == "tilted":
        a = np.radians(30.0)
        plane = Plane(
            center=np.array([0.0, 0.0, 1.5]),
            u_axis=np.array([np.cos(a), 0.0, np.sin(a)]),
            v_axis=np.array([0.0, 1.0, 0.0]),
            size=(3.0, 2.0),
            albedo=_checker(),
            name="tilted_checker",
        )
        return Scene(rig, water, [plane])
    if geometry == "depth":
        yy, xx = np.mgrid[0:height, 0:width]
        z = 1.5 + 0.3 * np.sin(xx / width * 6.0) * np.cos(yy / height * 4.0)
        z[(xx > width * 0.6) & (yy > height * 0.5)] = 1.1  # a box: a depth step
        dm = DepthMap(depth=z, rays=cam.rays().reshape(height, width, 3), albedo=np.full(3, 0.5))
        return Scene(rig, water, [dm])
    raise ValueError(f"unknown bench geometry {geometry!r}")


SCENES = (
    "fronto-hg",
    "fronto-ff",
    "tilted-hg",
    "tilted-ff",
    "tilted-petzold",
    "tilted-tabulated",
    "depth-hg",
)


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


@contextlib.contextmanager
def cpu_clock() -> Iterator[None]:
    """Make render's step timings report process CPU time instead of wall time."""
    orig = getattr(render_module, "time")  # noqa: B009
    clock = type("Clock", (), {"perf_counter": staticmethod(time.process_time)})
    setattr(render_module, "time", clock)  # noqa: B010
    try:
        yield
    finally:
        setattr(render_module, "time", orig)  # noqa: B010


def time_render(
    scene: Scene, repeat: int, orders: str = "single"
) -> tuple[dict[str, float], dict[str, float]]:
    """Best-of-``repeat`` step times (wall, cpu) after one warm-up render."""
    render(scene, orders=orders)  # compile (or load) the kernels, warm caches
    wall: dict[str, float] = {}
    cpu: dict[str, float] = {}
    for _ in range(repeat):
        for best, ctx in ((wall, contextlib.nullcontext()), (cpu, cpu_clock())):
            tm: dict[str, float] = {}
            with ctx:
                render(scene, timings=tm, orders=orders)
            for k, v in tm.items():
                best[k] = min(best.get(k, np.inf), v)
    return wall, cpu


def time_operator(scene: Scene, repeat: int, orders: str) -> tuple[float, float]:
    """Best-of-``repeat`` (wall, cpu) seconds of building the affine operator, after a
    warm-up (cpu: process time, all threads)."""
    build_operator(scene, orders=orders)
    wall, cpu = np.inf, np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        build_operator(scene, orders=orders)
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return float(wall), float(cpu)


def blur_breakdown(scene: Scene) -> dict[str, float]:
    """CPU seconds of the blur's parts and the illumination scatter's evaluated points.

    After one warm-up: ``build`` (tables, cell kernels and their FFTs, out-of-view cells),
    ``outside`` (tracing the out-of-view cells), ``far`` (binning, FFTs per range level,
    grid reads), ``near`` (the fused near-field kernel); ``isc_points`` (points E_sc is
    evaluated on) and ``isc`` (its CPU seconds)."""
    from uwlab.model import components as comp
    from uwlab.model.assembly import ModelAssembly
    from uwlab.model.geometry import trace

    res: dict[str, float] = {}
    for _ in range(2):  # the first round compiles or loads the kernels
        geom = trace(scene)
        parts = ModelAssembly(scene, geom, comp.Quadrature())
        t0 = time.process_time()
        blur = parts.blur
        t1 = time.process_time()
        outside = parts.outside
        t2 = time.process_time()
        flux = parts.outgoing * geom.solid_angle[:, None]
        blur.forward(flux, *(outside if outside is not None else (None, None)))
        t3 = time.process_time()
        blur._near(flux, adjoint=False)
        t4 = time.process_time()
        n_pts = [0]
        orig = comp.scatter_irradiance_points_waters

        def counting(points, *a, _n=n_pts, _f=orig, **k):  # type: ignore[no-untyped-def]
            _n[0] += points.shape[0]
            return _f(points, *a, **k)

        comp.scatter_irradiance_points_waters = counting  # type: ignore[assignment]
        try:
            t5 = time.process_time()
            _ = parts.scatter_gain
            t6 = time.process_time()
        finally:
            comp.scatter_irradiance_points_waters = orig  # type: ignore[assignment]
        res = {
            "build": t1 - t0,
            "outside": t2 - t1,
            "far": (t3 - t2) - (t4 - t3),
            "near": t4 - t3,
            "isc": t6 - t5,
            "isc_points": float(n_pts[0]),
        }
    return res


def orders_table(
    names: list[str],
    width: int,
    height: int,
    repeat: int,
    peak_orders: list[bool],
    double_backscatter: list[bool],
) -> None:
    """Per scene: render and operator build with both orders (issue 10), CPU seconds
    (wall in brackets), the multiple model once per setting of ``peak_orders`` (every
    order of the forward peak's spread, :data:`uwlab.model.multiple.PEAK_ORDERS`) and
    ``double_backscatter`` (the volume light's second wide-angle scattering,
    :data:`uwlab.model.multiple.DOUBLE_BACKSCATTER`). Both orders run in this process, one
    after the other on the same scene (same load)."""
    print(
        "orders (issue 10): best-of cpu s [wall s]; ratio = multiple / single cpu "
        "(target <= 1.5); peak = every order of the peak's spread, dbs = the volume "
        "light's second wide-angle scattering"
    )
    print(
        f"  {'scene':<18}{'peak':>5}{'dbs':>5}{'render single':>16}{'multiple':>16}{'ratio':>7}"
        f"{'op single':>16}{'op multiple':>16}{'ratio':>7}"
    )
    default = multiple_module.PEAK_ORDERS, multiple_module.DOUBLE_BACKSCATTER
    try:
        for name in names:
            scene = bench_scene(name, width, height)
            ws, cs = time_render(scene, repeat, orders="single")
            op_ws, op_cs = time_operator(scene, repeat, "single")
            for po in peak_orders:
                for dbs in double_backscatter:
                    multiple_module.PEAK_ORDERS = po
                    multiple_module.DOUBLE_BACKSCATTER = dbs
                    wm, cm = time_render(scene, repeat, orders="multiple")
                    op_wm, op_cm = time_operator(scene, repeat, "multiple")
                    print(
                        f"  {name:<18}{'on' if po else 'off':>5}{'on' if dbs else 'off':>5}"
                        f"{cs['total']:>8.2f} [{ws['total']:>5.2f}]"
                        f"{cm['total']:>8.2f} [{wm['total']:>5.2f}]"
                        f"{cm['total'] / cs['total']:>7.2f}"
                        f"{op_cs:>8.2f} [{op_ws:>5.2f}]{op_cm:>8.2f} [{op_wm:>5.2f}]"
                        f"{op_cm / op_cs:>7.2f}",
                        flush=True,
                    )
    finally:
        multiple_module.PEAK_ORDERS, multiple_module.DOUBLE_BACKSCATTER = default


def _cli_command(path: Path, out: Path, orders: str) -> list[str]:
    cmd = [sys.executable, "-m", "uwlab", "simulate", str(path), "--out", str(out)]
    return cmd + ["--overwrite", "--quiet", "--orders", orders]


def _child_env(src: Path | None) -> dict[str, str]:
    """The environment of a CLI run: this checkout's uwlab, or the one at ``src``."""
    env = os.environ.copy()
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(src), env.get("PYTHONPATH", "")]).rstrip(
            os.pathsep
        )
    return env


def _timed_run(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """(wall, cpu) seconds of one subprocess (cpu: user + sys of the child)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def cli_runs(
    scene: Scene, orders: str, workdir: Path, src: Path | None = None
) -> list[tuple[float, float]]:
    """(wall, cpu) seconds of two ``uwlab simulate`` subprocess runs of ``scene`` (with
    the uwlab source tree at ``src`` when given, e.g. a checkout of the baseline)."""
    from uwlab.scene.scene_toml import dump_scene

    path = dump_scene(scene, workdir / "scene.toml")
    cmd = _cli_command(path, workdir / f"out-{orders}", orders)
    env = _child_env(src)
    return [_timed_run(cmd, env) for _ in range(2)]


def check_baseline_source(src: Path) -> None:
    """``--cli-baseline`` must be a uwlab source tree (the folder holding ``uwlab/``)."""
    if not (src / "uwlab" / "__init__.py").is_file():
        raise SystemExit(
            f"--cli-baseline {src}: no uwlab/__init__.py there (give the folder holding the "
            "package, e.g. from `git archive main uwlab | tar -x -C DIR`)"
        )


def cli_table(
    names: list[str],
    width: int,
    height: int,
    *,
    baseline: Path | None = None,
    repeat: int = 1,
    stages: bool = False,
) -> None:
    """The "CLI second run" lines (issue 12: at most 1 s after the first run); with
    ``baseline``, the same runs of the uwlab at that source tree, interleaved with this
    checkout's (best of ``repeat`` second runs each), and their CPU ratio; with
    ``stages``, bench/simulate_stages.py's CPU table of each scene (multiple orders)."""
    print(
        f"CLI: python -m uwlab simulate at {width}x{height}, all components, run twice "
        f"(target: second run <= {TARGET_S:.0f} s wall)"
    )
    if baseline is not None:
        print(f"  baseline: uwlab at {baseline}, run alternately with this checkout")
    for name in names:
        scene = bench_scene(name, width, height)
        for orders in ("single", "multiple"):
            with tempfile.TemporaryDirectory(prefix="uwlab-bench-") as tmp:
                work = Path(tmp)
                (w1, c1), (w2, c2) = cli_runs(scene, orders, work)
                if baseline is None:
                    print(
                        f"  CLI second run {name:<16} {orders:<8}: {w2:6.2f} s wall, "
                        f"{c2:6.2f} s cpu (first run {w1:.2f} s wall, {c1:.2f} s cpu)",
                        flush=True,
                    )
                    continue
                cmd = _cli_command(work / "scene.toml", work / f"out-{orders}", orders)
                base_env, now_env = _child_env(baseline), _child_env(None)
                _timed_run(cmd, base_env)  # the baseline's numba cache
                now, base = [(w2, c2)], []
                for _ in range(repeat):
                    base.append(_timed_run(cmd, base_env))
                    if len(now) < repeat:
                        now.append(_timed_run(cmd, now_env))
                wn, cn = min(now, key=lambda r: r[1])
                wb, cb = min(base, key=lambda r: r[1])
                print(
                    f"  CLI second run {name:<16} {orders:<8}: now {wn:6.2f} s wall, "
                    f"{cn:6.2f} s cpu; baseline {wb:6.2f} s wall, {cb:6.2f} s cpu; "
                    f"cpu ratio now / baseline {cn / cb:5.2f}",
                    flush=True,
                )
            if stages and orders == "multiple":
                with tempfile.TemporaryDirectory(prefix="uwlab-bench-") as tmp:
                    from uwlab.scene.scene_toml import dump_scene

                    path = dump_scene(scene, Path(tmp) / "scene.toml")
                    script = Path(__file__).with_name("simulate_stages.py")
                    subprocess.run([sys.executable, str(script), str(path)], check=True)


def mitsuba_comparison(
    width: int, height: int, *, ref_spp: int, max_spp: int, repeat: int, block: int
) -> dict[str, float] | None:
    """Measured Mitsuba errors and times on ``fronto-hg`` at ``width`` x ``height``."""
    try:
        import mitsuba  # noqa: F401

        from uwlab.reference.mitsuba_scene import render_components
        from uwlab.reference.validation import block_mean, surface_pixels
    except ImportError:
        return None
    scene = bench_scene("fronto-hg", width, height)
    comps = ["direct", "backscatter"]
    wall, _ = time_render(scene, repeat)
    budget = wall["total"]
    uw = render(scene)
    mask = surface_pixels(scene)

    def db(img: dict[str, np.ndarray]) -> np.ndarray:
        both = np.asarray(img["direct"], np.float64) + np.asarray(img["backscatter"], np.float64)
        if block > 1:  # block means (the fronto wall fills the view)
            return block_mean(both, block)
        return both[mask]

    runs, _ = render_components(scene, spp=ref_spp // 2, components=comps, seeds=[77, 78])
    halves = [db(r) for r in runs]
    ref = 0.5 * (halves[0] + halves[1])
    norm = float(np.linalg.norm(ref))
    ref_err = 0.5 * float(np.linalg.norm(halves[0] - halves[1])) / norm

    def run(spp: int, seed: int) -> tuple[float, float]:
        render_components(scene, spp=1, components=comps, seeds=[seed])  # JIT warm-up
        t0 = time.perf_counter()
        imgs, _ = render_components(scene, spp=spp, components=comps, seeds=[seed])
        sec = time.perf_counter() - t0
        raw = float(np.linalg.norm(db(imgs[0]) - ref)) / norm
        return float(np.sqrt(max(raw**2 - ref_err**2, 0.0))), sec

    # fixed budget: the largest power-of-two spp whose render fits uwlab's time
    spp, at_budget = 1, run(1, 5)
    while at_budget[1] * 2.2 <= budget and spp < max_spp:
        nxt = run(2 * spp, 5)
        if nxt[1] > budget:
            break
        spp, at_budget = 2 * spp, nxt
    # time to 1 %
    n, res = 16, run(16, 6)
    while res[0] > 0.01 and n < max_spp:
        n *= 2
        res = run(n, 6)
    uw_err = float(np.linalg.norm(db(uw) - ref)) / norm
    return {
        "uwlab_seconds": budget,
        "uwlab_error": uw_err,
        "budget_spp": float(spp),
        "budget_seconds": at_budget[1],
        "budget_error": at_budget[0],
        "one_percent_spp": float(n),
        "one_percent_seconds": res[1],
        "one_percent_error": res[0],
        "reference_spp": float(ref_spp),
        "reference_error": ref_err,
        "block": float(block),
    }


def _switch(choice: str, default: bool) -> list[bool]:
    """The settings of a switch of the orders table: ``default`` the library's."""
    return {"default": [bool(default)], "on": [True], "off": [False], "both": [False, True]}[choice]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1280x800")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-orders", action="store_true", help="skip single vs multiple (issue 10)")
    ap.add_argument(
        "--peak-orders",
        choices=("default", "on", "off", "both"),
        default="default",
        help="the multiple model's PEAK_ORDERS in the orders table (default: the library's)",
    )
    ap.add_argument(
        "--double-backscatter",
        choices=("default", "on", "off", "both"),
        default="default",
        help="the multiple model's DOUBLE_BACKSCATTER in the orders table (default: the library's)",
    )
    ap.add_argument(
        "--orders-only",
        action="store_true",
        help="only the orders table (issue 10: multiple / single, render and operator build)",
    )
    ap.add_argument("--cli-scenes", default="fronto-hg,tilted-ff,depth-hg")
    ap.add_argument("--no-cli", action="store_true", help="skip the CLI runs")
    ap.add_argument(
        "--cli-baseline",
        type=Path,
        default=None,
        help="folder holding a baseline uwlab package (git archive main uwlab | tar -x -C DIR): "
        "its CLI second runs beside this checkout's, and the CPU ratio",
    )
    ap.add_argument("--cli-repeat", type=int, default=1, help="second runs of each (best of)")
    ap.add_argument("--stages", action="store_true", help="CPU seconds per stage of each CLI scene")
    ap.add_argument(
        "--only-cli", action="store_true", help="only the CLI table (no in-process renders)"
    )
    ap.add_argument(
        "--no-breakdown", action="store_true", help="skip the blur / illumination-scatter parts"
    )
    ap.add_argument("--mitsuba", action="store_true", help="run the Mitsuba comparison")
    ap.add_argument("--mitsuba-size", default="80x50")
    ap.add_argument("--mitsuba-ref-spp", type=int, default=4096)
    ap.add_argument("--mitsuba-max-spp", type=int, default=8192)
    ap.add_argument(
        "--mitsuba-block", type=int, default=8, help="error of block means (1: per pixel)"
    )
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    if args.orders_only:
        print(f"{w}x{h} RGB, 2 spot lights, best of {args.repeat}")
        orders_table(
            args.scenes.split(","),
            w,
            h,
            args.repeat,
            _switch(args.peak_orders, multiple_module.PEAK_ORDERS),
            _switch(args.double_backscatter, multiple_module.DOUBLE_BACKSCATTER),
        )
        return
    if args.cli_baseline is not None:
        check_baseline_source(args.cli_baseline)
    if args.only_cli:
        cli_table(
            args.cli_scenes.split(","),
            w,
            h,
            baseline=args.cli_baseline,
            repeat=args.cli_repeat,
            stages=args.stages,
        )
        return
    unit = unit_workload(w, h)
    print(f"{w}x{h} RGB, 2 spot lights, best of {args.repeat}; unit workload {unit:.3f} s")
    print("wall / cpu seconds per step (cpu: all threads of this process)")
    steps = ("trace", *COMPONENTS, "total")
    print(f"  {'scene':<18}" + "".join(f"{s[:12]:>15}" for s in steps) + f"{'x unit':>8}")
    totals: dict[str, float] = {}
    for name in args.scenes.split(","):
        scene = bench_scene(name, w, h)
        wall, cpu = time_render(scene, args.repeat)
        totals[name] = cpu["total"]
        cells = "".join(f"{wall.get(s, 0):>7.2f}/{cpu.get(s, 0):<7.2f}" for s in steps)
        print(f"  {name:<18}{cells}{wall['total'] / unit:>8.1f}", flush=True)
    if not args.no_breakdown:
        print("blur parts and illumination-scatter points, cpu s (x unit: build + far + near)")
        cols = ("build", "outside", "far", "near", "isc", "points")
        print(f"  {'scene':<18}" + "".join(f"{c:>9}" for c in cols))
        for name in args.scenes.split(","):
            b = blur_breakdown(bench_scene(name, w, h))
            print(
                f"  {name:<18}{b['build']:>9.2f}{b['outside']:>9.2f}{b['far']:>9.2f}"
                f"{b['near']:>9.2f}{b['isc']:>9.2f}{b['isc_points']:>9.0f}"
                f"  x{(b['build'] + b['far'] + b['near']) / max(unit, 1e-9):.2f} unit",
                flush=True,
            )
    print("cpu time of each phase function / HG on the same geometry:")
    for name, t in totals.items():
        geo, ph = name.split("-", 1)
        if ph != "hg" and f"{geo}-hg" in totals:
            print(f"  {name:<18} x{t / totals[f'{geo}-hg']:.2f}")
    if "fronto-hg" in totals:
        ratio = totals["fronto-hg"] / TARGET_S
        print(f"fronto-hg cpu total / target ({TARGET_S:.0f} s): {ratio:.2f}")
    if not args.no_orders:
        po = _switch(args.peak_orders, multiple_module.PEAK_ORDERS)
        dbs = _switch(args.double_backscatter, multiple_module.DOUBLE_BACKSCATTER)
        orders_table(args.scenes.split(","), w, h, args.repeat, po, dbs)
    if not args.no_cli:
        cli_table(
            args.cli_scenes.split(","),
            w,
            h,
            baseline=args.cli_baseline,
            repeat=args.cli_repeat,
            stages=args.stages,
        )
    if args.mitsuba:
        mw, mh = (int(x) for x in args.mitsuba_size.split("x"))
        res = mitsuba_comparison(
            mw,
            mh,
            ref_spp=args.mitsuba_ref_spp,
            max_spp=args.mitsuba_max_spp,
            repeat=args.repeat,
            block=args.mitsuba_block,
        )
        if res is None:
            print("mitsuba: not installed (pip install -e '.[reference]')")
            return
        print(
            f"\nMitsuba volpath vs uwlab on fronto-hg at {mw}x{mh}, direct + backscatter, "
            f"relative RMS of {res['block']:.0f}x{res['block']:.0f} block means against "
            f"{res['reference_spp']:.0f} spp "
            f"(reference noise {res['reference_error']:.4f}, subtracted):"
        )
        print(f"  uwlab: {res['uwlab_seconds']:.3f} s (model vs Mitsuba: {res['uwlab_error']:.4f})")
        print(
            f"  Mitsuba at uwlab's time budget: {res['budget_spp']:.0f} spp in "
            f"{res['budget_seconds']:.3f} s, error {res['budget_error']:.4f}"
        )
        print(
            f"  Mitsuba to 1 %: {res['one_percent_spp']:.0f} spp, "
            f"{res['one_percent_seconds']:.2f} s "
            f"(error {res['one_percent_error']:.4f}); "
            f"x{res['one_percent_seconds'] / res['uwlab_seconds']:.0f} uwlab's time"
        )


if __name__ == "__main__":
    main()
