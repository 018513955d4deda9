"""Benchmark of the restoration solvers and the batch runner (prints ratios, not a test).

    python bench/restore.py [--size 1280x800] [--real] [--images 16] [--batch-size 640x400]
                            [--pre-issue-12] [--no-dask]

Per-method wall and CPU time and RMSE for one RGB image of the given size, and batch
throughput (images/minute) with 1 and 2 local workers and on a Dask LocalCluster (2
workers of one thread, on 127.0.0.1, started here). The operator is the test suite's
stand-in (tests/restore/_standin.py: diagonal gain + two space-variant Gaussian blurs +
offset) unless --real is given (``uwlab.model.build_operator``: a fronto-parallel
seafloor at 2 m seen by the rig below; its build time is printed per stage in CPU
seconds, after main's build of the same scene in this process (``bench/_build_baseline.py``,
the non-blur parts as before s6-build) and as a ratio of it; the batch then builds it in
each worker, once per depth layout). Every model kernel is compiled before the timed build
(a small build with the blur's one-thread and its parallel kernels each forced).

Baselines run in the same process and the new rows print time and RMSE as ratios
against them:

- "main" rows: before ADR 0058 (TV's dual passes with branches in their inner loops,
  which do not vectorise; Tikhonov's CG to a relative residual of 1e-3, not 3e-4);
- "old" rows (``--pre-issue-12``): before issue 12 (``direct`` with ``gain="diagonal"``,
  TV and Tikhonov with ``surrogate=False``; slow: minutes per method at 1280x800).

The machine is shared: CPU seconds (all threads of this process) are printed next to the
wall seconds, and the load average before and after; on a loaded machine compare the CPU
seconds and the ratios, not the wall seconds against a target.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))


def _main_build():
    """main's build of the non-blur parts (bench/_build_baseline.py), imported on use
    (after uwlab.restore has set OMP_WAIT_POLICY)."""
    import _build_baseline

    return _build_baseline.main_build()


def _standin():
    name = "uwlab_tests_restore_standin"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "tests/restore/_standin.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _real_scene(h, w):
    from uwlab.optics.water import Water
    from uwlab.restore.geometry import depth_surface
    from uwlab.scene.camera import Camera
    from uwlab.scene.lights import Light, SpotProfile
    from uwlab.scene.scene import Rig, Scene

    cam = Camera(w, h, 0.8 * w, 0.8 * w, (w - 1) / 2, (h - 1) / 2)
    lights = [
        Light(
            np.array([x, 0.0, 0.0]),
            np.array([-x, 0.0, 1.0]),
            np.full(3, 20.0),
            SpotProfile(np.radians(30), np.radians(45)),
            name=f"l{i}",
        )
        for i, x in enumerate((-0.3, 0.3))
    ]
    water = Water(np.array([0.35, 0.08, 0.06]), np.array([0.25, 0.27, 0.30]))
    depth = np.full((h, w), 2.0)
    return Scene(Rig(cam, lights), water, [depth_surface(cam, depth, 3)])


@contextlib.contextmanager
def _cpu_stage_clock():
    """build_operator's stage timings in process CPU seconds instead of wall seconds."""
    import uwlab.model.operator as operator_module

    orig = operator_module.time
    operator_module.time = type("Clock", (), {"perf_counter": staticmethod(time.process_time)})
    try:
        yield
    finally:
        operator_module.time = orig


def _timed_build(scene, label):
    """Build the operator (wall and CPU seconds, CPU seconds per stage); returns it and
    its CPU seconds."""
    from uwlab.model import build_operator

    t, c = time.perf_counter(), time.process_time()
    with _cpu_stage_clock():
        op = build_operator(scene)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    stages = ", ".join(f"{k} {v:.2f}" for k, v in op.timings.items() if k != "total")
    print(f"{label}: {wall:.2f} s wall, {cpu:.2f} s CPU ({stages} CPU s)", flush=True)
    return op, cpu


def _warm_up_model():
    """Compile (or load) every kernel a build and its applications use before anything
    is timed: the blur's kernels run on one thread below a size and in parallel above
    it (``uwlab.model.blur_kernels.SERIAL_*``), so a small build is made with each
    variant forced, and main's baseline kernels are compiled too."""
    from uwlab.model import blur_kernels, build_operator

    scene = _real_scene(24, 32)
    names = [n for n in dir(blur_kernels) if n.startswith("SERIAL_")]
    saved = {n: getattr(blur_kernels, n) for n in names}
    try:
        for limit in (0, 2**62):
            for n in names:
                setattr(blur_kernels, n, limit)
            for ctx in (contextlib.nullcontext(), _main_build()):
                with ctx:
                    op = build_operator(scene)
                    x = np.ones(op.shape)
                    op.forward(x)
                    op.adjoint(x)
    finally:
        for n, v in saved.items():
            setattr(blur_kernels, n, v)


def _real_operator(h, w, baseline=True):
    """The model's operator at h x w; with ``baseline``, main's build of the same scene
    first (:mod:`_build_baseline`) and the build time as a ratio of it."""
    scene = _real_scene(h, w)
    base = None
    if baseline:
        with _main_build():
            _, base = _timed_build(scene, f"build_operator {w}x{h} (main)")
    op, cpu = _timed_build(scene, f"build_operator {w}x{h}")
    if base is not None:
        print(f"build_operator {w}x{h}: CPU x{cpu / base:.3f} of main", flush=True)
    t, c = time.perf_counter(), time.process_time()
    _ = op.unit_response  # one forward, kept on the operator (direct, TV and Tikhonov use it)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    print(f"unit_response (one forward): {wall:.2f} s wall, {cpu:.2f} s CPU")
    return op


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1280x800")
    ap.add_argument(
        "--images",
        type=int,
        default=16,
        help="images per batch row (0: none; 16 or more "
        "for a steady rate: each worker's first image pays its start and operator build)",
    )
    ap.add_argument("--batch-size", default=None, help="image size of the batch rows")
    ap.add_argument("--real", action="store_true", help="use uwlab.model.build_operator")
    ap.add_argument("--methods", default="direct,tikhonov,wiener,tv,richardson-lucy")
    ap.add_argument("--no-baseline", action="store_true", help="skip the baseline rows")
    ap.add_argument("--pre-issue-12", action="store_true", help="also the pre-issue-12 rows")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask batch row")
    args = ap.parse_args()
    print(f"load: {os.getloadavg()} on {os.cpu_count()} cores")
    import uwlab.restore  # noqa: F401  (sets OMP_WAIT_POLICY unless it is set)

    print(f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}")
    w, h = (int(x) for x in args.size.lower().split("x"))
    st = _standin()
    from uwlab.restore.metrics import rmse
    from uwlab.restore.solvers import restore

    methods = args.methods.split(",")
    _warm_up(st, restore, methods)
    if args.real:
        _warm_up_model()  # compile (or load) the model's kernels before timing
    op = _real_operator(h, w, not args.no_baseline) if args.real else st.StandInOperator(h, w)
    truth = st.test_albedo(h, w)
    sensor = dict(st.SENSOR)
    if args.real:  # scale k so that the brightest pixels reach ~12000 DN
        peak = float(np.percentile(op.apply(truth), 99.5))
        sensor["k"] = (12000.0 / (sensor["gain_e"] * sensor["t"] * peak),) * 3
    g, var, sat = st.simulate(op, truth, sensor=sensor)
    print(f"operator: {'uwlab.model' if args.real else 'stand-in'}, image {w}x{h}x3")
    t, c = time.perf_counter(), time.process_time()
    op.forward(truth)
    op.adjoint(truth)
    print(
        f"one forward + adjoint: {time.perf_counter() - t:.3f} s wall, "
        f"{time.process_time() - c:.3f} s CPU"
    )
    t, c = time.perf_counter(), time.process_time()
    op.forward(truth)
    FORWARD[:] = [time.perf_counter() - t, time.process_time() - c]
    print(f"one forward: {FORWARD[0]:.3f} s wall, {FORWARD[1]:.3f} s CPU")
    for m in methods:
        base = None
        if m in OLD and args.pre_issue_12:
            _run(restore, rmse, g, op, var, sat, truth, m, OLD[m], f"{m} (old)")
        if m in MAIN and not args.no_baseline:
            with MAIN[m]() as opts:
                base = _run(restore, rmse, g, op, var, sat, truth, m, opts, f"{m} (main)")
        _run(restore, rmse, g, op, var, sat, truth, m, {}, m, base)
    if args.images > 0:
        bw, bh = (int(x) for x in (args.batch_size or args.size).lower().split("x"))
        _batch(st, bh, bw, args.images, dask=not args.no_dask, real=args.real)
    print(f"load: {os.getloadavg()}")
    return 0


#: wall and CPU seconds of one true forward, measured in main()
FORWARD: list[float] = []

#: the pre-issue-12 algorithm of each method whose algorithm changed
OLD = {
    "direct": {"gain": "diagonal"},
    "tv": {"surrogate": False, "tol": 1e-3},
    "tikhonov": {"surrogate": False},
}


@contextlib.contextmanager
def _tv_main():
    """TV as on main before ADR 0058: the TV dual step and the data dual in two passes of
    the branching kernels (measured at the speed of main's fused pass: 17.6-22.6 against
    17.9-20.1 ms CPU per pass at 1280x800x3, one thread, same process)."""
    from uwlab.restore import tv_kernels

    fused = tv_kernels.tv_dual_and_data_q

    def two_passes(xbar, p, a, rho, out, p1, s, sy, sig):
        q2 = tv_kernels.data_dual_q(out, p1, s, xbar, sy, sig)
        tv_kernels.tv_dual_step(xbar, p, a, rho)
        return q2

    tv_kernels.tv_dual_and_data_q = two_passes
    try:
        yield {}
    finally:
        tv_kernels.tv_dual_and_data_q = fused


@contextlib.contextmanager
def _tikhonov_main():
    """Tikhonov as on main before ADR 0058: CG to a relative residual of 1e-3."""
    yield {"rtol_cg": 1e-3}


#: the algorithm on main before this change, for the methods this change touches
MAIN = {"tv": _tv_main, "tikhonov": _tikhonov_main}


def _warm_up(st, restore, methods):
    """Compile the numba kernels (or load their cache) before anything is timed."""
    op = st.StandInOperator(16, 24)
    g = op.apply(st.test_albedo(16, 24))
    for m in methods:
        for opts in ({}, OLD.get(m, {})):
            restore(g, op, m, noise_variance=1e-6, **opts)


def _run(restore, rmse, g, op, var, sat, truth, m, opts, label, base=None):
    t, c = time.perf_counter(), time.process_time()
    r = restore(g, op, m, noise_variance=var, mask=~sat, **opts)
    dt, cpu = time.perf_counter() - t, time.process_time() - c
    e = rmse(r.albedo, truth)
    apps = r.info.get("operator_applications", "")
    line = (
        f"{label:18s} {dt:7.2f} s wall {cpu:7.2f} s CPU  iters {r.iterations:4d}"
        f"  applications {apps!s:>3s}  chi2/N {r.residual:.3f}  rmse {e:.4f}"
    )
    if isinstance(apps, int) and FORWARD:  # where the time goes: true forwards vs the rest
        line += f"  (forwards ~{apps * FORWARD[1]:.2f} CPU s, rest ~{cpu - apps * FORWARD[1]:.2f})"
    if base is not None:
        line += (
            f"  wall x{dt / base[0]:.3f}, CPU x{cpu / base[1]:.3f}, rmse x{e / base[2]:.3f} of main"
        )
    print(line, flush=True)
    return dt, cpu, e


def _batch(st, h, w, n, dask=True, real=False):
    import cv2

    from uwlab.restore.batch import BatchConfig, run_batch

    print(f"batch: {n} images of {w}x{h}, tv, {'uwlab.model' if real else 'stand-in'} operator")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if real:
            op = _real_operator(h, w, baseline=False)
            truth = st.test_albedo(h, w)
            k = 12000.0 / (0.5 * 0.01 * float(np.percentile(op.apply(truth), 99.5)))
        else:
            op = st.StandInOperator(h, w, invalid_corner=False)
            k = 5e7
        lights = "".join(
            f'[[lights]]\nname = "l{i}"\nposition = [{x}, 0.0, 0.0]\ndirection = [{-x}, 0.0, 1.0]\n'
            "intensity = [20.0, 20.0, 20.0]\n"
            'profile = { model = "spot", beam_deg = 30.0, cutoff_deg = 45.0 }\n'
            for i, x in enumerate((-0.3, 0.3))
        )
        (tmp / "rig.toml").write_text(
            f'schema = "uwlab.rig/1"\n[camera]\nwidth = {w}\nheight = {h}\nfx = {0.8 * w}\n'
            f"fy = {0.8 * w}\ncx = {(w - 1) / 2}\ncy = {(h - 1) / 2}\n[sensor]\nblack_level = 256\n"
            f"white_level = 16383\ngain_e = 0.5\nread_noise_dn = 2.0\nk = [{k}, {k}, {k}]\n"
            f'exposure_s = 0.01\nk_source = "bench"\n{lights}'
        )
        (tmp / "water.toml").write_text(
            'schema = "uwlab.water/1"\nabsorption = [0.35, 0.08, 0.06]\n'
            'scattering = [0.25, 0.27, 0.30]\nphase = { model = "hg", g = 0.9 }\n'
        )
        names = []
        nav = ["image,altitude_m,roll_deg,pitch_deg"]
        for i in range(n):
            L = op.apply(st.test_albedo(h, w, rng=i)).astype(np.float64)
            dn = 256 + 0.5 * np.random.default_rng(i).poisson(k * 0.01 * L)
            p = tmp / f"IMG_{i}.png"
            cv2.imwrite(str(p), np.clip(dn, 0, 16383).astype(np.uint16)[..., ::-1])
            names.append(str(p))
            nav.append(f"IMG_{i}.png,2.0,0,0")
        (tmp / "nav.csv").write_text("\n".join(nav) + "\n")
        # a survey whose altitude changes from frame to frame: no operator to reuse
        varied = [nav[0]] + [f"IMG_{i}.png,{2.0 + 0.01 * i},0,0" for i in range(n)]
        (tmp / "nav_varied.csv").write_text("\n".join(varied) + "\n")
        factory = None if real else f"{st.__file__}:factory"
        rates: dict[str, float] = {}
        steady: dict[str, float] = {}
        cpu_steady: dict[str, float] = {}
        # a worker is one process restoring one image at a time with ONE thread for its
        # numerical libraries (numba, OpenCV, scipy.fft: BatchConfig.threads = 1), as a Dask
        # worker started with --nthreads 1; the 1-worker row is such a worker (in this
        # process), the "all threads" row is what `--workers 1` gives by default
        runs = [
            ("1 worker", 1, None, "nav.csv", 1),
            ("1 worker, own process", 1, "spawn", "nav.csv", 1),
            ("2 workers", 2, None, "nav.csv", 1),
            ("1 process, all threads", 1, None, "nav.csv", None),
        ]
        if real:
            runs.append(("1 worker, new depth each", 1, None, "nav_varied.csv", 1))
        cluster = None
        if dask:
            from dask.distributed import LocalCluster

            cluster = LocalCluster(
                n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
            )
            runs.append(("dask, 2 workers", 2, cluster.scheduler_address, "nav.csv", 1))
        try:
            for label, workers, sched, nav_name, threads in runs:
                cfg = BatchConfig(
                    rig=str(tmp / "rig.toml"),
                    water=str(tmp / "water.toml"),
                    out_dir=str(tmp / f"out-{len(rates)}"),
                    nav=str(tmp / nav_name),
                    method="tv",
                    operator_factory=factory,
                    threads=threads,
                )
                load0 = os.getloadavg()[0]
                t = time.perf_counter()
                if sched == "spawn":  # the 1-worker batch in a spawned process of its own
                    rows = _spawned_batch(names, cfg)
                else:
                    rows = run_batch(names, cfg, workers=workers, scheduler=sched)
                dt = time.perf_counter() - t
                assert all(r["status"] == "ok" for r in rows), rows
                rates[label] = 60.0 * n / dt
                # steady rate: the images after each worker's first (which pays the
                # worker's start, its kernels' load and its operator build), from the
                # first to the last completion
                ends = sorted(r["finished_at"] for r in rows)
                k = min(workers, n - 1)
                steady[label] = 60.0 * (n - k) / max(ends[-1] - ends[k - 1], 1e-9)
                first, sfirst = rates["1 worker"], steady["1 worker"]
                task = float(np.mean([r["seconds"] for r in rows]))  # inside the worker
                cpu = [r.get("cpu_seconds", float("nan")) for r in rows]
                # CPU s per image after each worker's first (its start, kernels, operator)
                firsts = _first_of_each_worker(rows, workers)
                later = [c for i, c in enumerate(cpu) if i not in firsts] or cpu
                cpu_steady[label] = float(np.median(later))
                # what the workers reach where each has a core of its own: the 1-worker
                # rate times workers x (1-worker CPU s per image / this row's); on a shared
                # machine the wall-clock ratios above depend on the other processes
                free = workers * cpu_steady["1 worker"] / cpu_steady[label]
                reused = sum(bool(r.get("reused")) for r in rows)
                print(
                    f"batch tv, {label:24s}: {rates[label]:7.2f} images/min with start-up "
                    f"(x{rates[label] / first:.2f} vs 1 worker, "
                    f"{rates[label] / workers / first:.2f} per worker); steady "
                    f"{steady[label]:7.2f} images/min (x{steady[label] / sfirst:.2f}, "
                    f"{steady[label] / workers / sfirst:.2f} per worker); CPU s per image "
                    f"first {' '.join(f'{cpu[i]:.2f}' for i in sorted(firsts))}, then median "
                    f"{cpu_steady[label]:.2f} (x{free:.2f} vs 1 worker with a core per "
                    f"worker); {task:.2f} s wall per image in its worker, {dt:.1f} s in all, "
                    f"operator reused {reused}/{n}, CPU s in all {sum(cpu):.1f}, "
                    f"load {load0:.1f} -> {os.getloadavg()[0]:.1f}",
                    flush=True,
                )
        finally:
            if cluster is not None:
                cluster.close()


def _spawned_batch(names, cfg):
    """run_batch(workers=1) in one spawned process started as run_batch starts its local
    workers (thread variables set): a worker's own cost per image, apart from its start
    and from a second worker."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from uwlab.restore.batch import run_batch
    from uwlab.restore.workers import THREAD_ENV, environ_set

    env = {k: str(cfg.threads) for k in THREAD_ENV if cfg.threads is not None}
    ctx = multiprocessing.get_context("spawn")
    with environ_set(env), ProcessPoolExecutor(1, mp_context=ctx) as pool:
        return pool.submit(run_batch, names, cfg, workers=1).result()


def _first_of_each_worker(rows, workers):
    """Indices of the rows that were each worker's first image: the ``workers`` earliest
    finishers (a worker's first image pays its start, kernel loads and operator build)."""
    order = sorted(range(len(rows)), key=lambda i: rows[i]["finished_at"])
    return set(order[: min(workers, len(rows))])


if __name__ == "__main__":
    sys.exit(main())
