"""Benchmark of the restoration solvers and the batch runner (prints ratios, not a test).

    python bench/restore.py [--size 1280x800] [--images 4] [--real] [--no-baseline]

Per-method time and RMSE for one RGB image of the given size, and batch throughput
(images/minute) with 1 and 2 local workers and on a Dask LocalCluster (2 workers of one
thread, on 127.0.0.1, started here). The operator is the test suite's stand-in
(tests/restore/_standin.py: diagonal gain + two space-variant Gaussian blurs + offset)
unless --real is given (``uwlab.model.build_operator``: a fronto-parallel seafloor at 2 m
seen by the rig below). Each method also runs as it was before issue 12 (``direct``
with ``gain="diagonal"``, TV and Tikhonov with ``surrogate=False``; "old" rows) in the
same process, and the new rows print their time and RMSE as ratios against the old ones.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _standin():
    name = "uwlab_tests_restore_standin"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "tests/restore/_standin.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _real_operator(h, w):
    from uwlab.model import build_operator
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
    scene = Scene(Rig(cam, lights), water, [depth_surface(cam, depth, 3)])
    t = time.perf_counter()
    op = build_operator(scene)
    print(f"build_operator {h}x{w}: {time.perf_counter() - t:.2f} s")
    return op


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1280x800")
    ap.add_argument("--images", type=int, default=4)
    ap.add_argument("--real", action="store_true", help="use uwlab.model.build_operator")
    ap.add_argument("--methods", default="direct,tikhonov,wiener,tv,richardson-lucy")
    ap.add_argument("--no-baseline", action="store_true", help="skip the pre-issue-12 rows")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask batch row")
    args = ap.parse_args()
    print(f"load: {os.getloadavg()} on {os.cpu_count()} cores")
    w, h = (int(x) for x in args.size.lower().split("x"))
    st = _standin()
    from uwlab.restore.metrics import rmse
    from uwlab.restore.solvers import restore

    op = _real_operator(h, w) if args.real else st.StandInOperator(h, w)
    truth = st.test_albedo(h, w)
    sensor = dict(st.SENSOR)
    if args.real:  # scale k so that the brightest pixels reach ~12000 DN
        peak = float(np.percentile(op.apply(truth), 99.5))
        sensor["k"] = (12000.0 / (sensor["gain_e"] * sensor["t"] * peak),) * 3
    g, var, sat = st.simulate(op, truth, sensor=sensor)
    print(f"operator: {'uwlab.model' if args.real else 'stand-in'}, image {w}x{h}x3")
    t = time.perf_counter()
    op.forward(truth)
    op.adjoint(truth)
    print(f"one forward + adjoint: {time.perf_counter() - t:.3f} s")
    _warm_up(st, restore, args.methods.split(","))
    for m in args.methods.split(","):
        old = None
        if m in OLD and not args.no_baseline:
            old = _run(restore, rmse, g, op, var, sat, truth, m, OLD[m], f"{m} (old)")
        _run(restore, rmse, g, op, var, sat, truth, m, {}, m, old)
    if args.images > 0 and not args.real:
        _batch(st, h, w, args.images, dask=not args.no_dask)
    print(f"load: {os.getloadavg()}")
    return 0


#: the pre-issue-12 algorithm of each method whose algorithm changed
OLD = {
    "direct": {"gain": "diagonal"},
    "tv": {"surrogate": False, "tol": 1e-3},
    "tikhonov": {"surrogate": False},
}


def _warm_up(st, restore, methods):
    """Compile the numba kernels (or load their cache) before anything is timed."""
    op = st.StandInOperator(16, 24)
    g = op.apply(st.test_albedo(16, 24))
    for m in methods:
        for opts in ({}, OLD.get(m, {})):
            restore(g, op, m, noise_variance=1e-6, **opts)


def _run(restore, rmse, g, op, var, sat, truth, m, opts, label, old=None):
    t = time.perf_counter()
    r = restore(g, op, m, noise_variance=var, mask=~sat, **opts)
    dt = time.perf_counter() - t
    e = rmse(r.albedo, truth)
    apps = r.info.get("operator_applications", "")
    line = (
        f"{label:18s} {dt:7.2f} s  iters {r.iterations:4d}  applications {apps!s:>4s}"
        f"  chi2/N {r.residual:.3f}  rmse {e:.4f}"
    )
    if old is not None:
        line += f"  time x{dt / old[0]:.3f}, rmse x{e / old[1]:.3f} of old"
    print(line, flush=True)
    return dt, e


def _batch(st, h, w, n, dask=True):
    import cv2

    from uwlab.restore.batch import BatchConfig, run_batch

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "rig.toml").write_text(
            f'schema = "uwlab.rig/1"\n[camera]\nwidth = {w}\nheight = {h}\nfx = {0.8 * w}\n'
            f"fy = {0.8 * w}\ncx = {(w - 1) / 2}\ncy = {(h - 1) / 2}\n[sensor]\nblack_level = 256\n"
            "white_level = 16383\ngain_e = 0.5\nread_noise_dn = 2.0\nk = [5e7, 5e7, 5e7]\n"
            "exposure_s = 0.01\n"
        )
        (tmp / "water.toml").write_text(
            'schema = "uwlab.water/1"\nabsorption = [0.35, 0.08, 0.06]\n'
            'scattering = [0.25, 0.27, 0.30]\nphase = { model = "hg", g = 0.9 }\n'
        )
        op = st.StandInOperator(h, w, invalid_corner=False)
        names = []
        nav = ["image,altitude_m,roll_deg,pitch_deg"]
        for i in range(n):
            L = op.apply(st.test_albedo(h, w, rng=i)).astype(np.float64)
            dn = 256 + 0.5 * np.random.default_rng(i).poisson(5e7 * 0.01 * L)
            p = tmp / f"IMG_{i}.png"
            cv2.imwrite(str(p), np.clip(dn, 0, 16383).astype(np.uint16)[..., ::-1])
            names.append(str(p))
            nav.append(f"IMG_{i}.png,2.0,0,0")
        (tmp / "nav.csv").write_text("\n".join(nav) + "\n")
        rates = {}
        runs = [("1 worker", 1, None), ("2 workers", 2, None)]
        cluster = None
        if dask:
            from dask.distributed import LocalCluster

            cluster = LocalCluster(
                n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
            )
            runs.append(("dask, 2 workers", 2, cluster.scheduler_address))
        try:
            for label, workers, sched in runs:
                cfg = BatchConfig(
                    rig=str(tmp / "rig.toml"),
                    water=str(tmp / "water.toml"),
                    out_dir=str(tmp / f"out-{len(rates)}"),
                    nav=str(tmp / "nav.csv"),
                    method="tv",
                    operator_factory=f"{st.__file__}:factory",
                )
                t = time.perf_counter()
                rows = run_batch(names, cfg, workers=workers, scheduler=sched)
                dt = time.perf_counter() - t
                assert all(r["status"] == "ok" for r in rows), rows
                rates[label] = 60.0 * n / dt
                first = rates["1 worker"]
                task = float(np.mean([r["seconds"] for r in rows]))  # inside the worker
                print(
                    f"batch tv, {label:16s}: {rates[label]:7.1f} images/min "
                    f"(x{rates[label] / first:.2f} vs 1 worker, "
                    f"{rates[label] / workers / first:.2f} per worker), "
                    f"{task:.2f} s per image in its worker, load {os.getloadavg()[0]:.1f}",
                    flush=True,
                )
        finally:
            if cluster is not None:
                cluster.close()


if __name__ == "__main__":
    sys.exit(main())
