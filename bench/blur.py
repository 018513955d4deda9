"""Benchmark of the blur operator and of the operator build (issue 12, items 1 and 2).

    python bench/blur.py [--size 1280x800] [--scenes restore,fronto-hg] [--repeat 2]
                         [--fit-size 480x360] [--fit-waters 4] [--setup-only]

For each scene, one process, CPU seconds (all threads of this process; the machine is
shared, so compare ratios, not seconds against a target):

* ``build_operator`` by stage, and the first application of the operator, which stores the
  near-field taps (they are built lazily since issue 12);
* the blur's parts, each against a baseline run in the same process: the near-field
  kernels of main at 866b1ff (``bench/_blur_baseline.py``, verbatim) and main's numpy reads
  of the far field (sparse bilinear read, per-level stack, einsum), both on the same
  operator. Printed: baseline, now, ratio now / baseline, and the largest difference of
  the outputs relative to their largest value (the two paths compute the same operator);
* the operator's set-up (``BlurOperator`` built, and all of ``build_operator``) against
  main's ``uwlab/model/blur.py`` at e21c204 (``bench/_blur_build_baseline.py``, with that
  commit's kernel FFTs and kernel tables), each a fresh build (the geometry cache
  cleared), with the difference of the two operators' forward on random sources;
* the water fit's pattern: ``--fit-waters`` operators of one frame that differ only in
  water (the surrogate's phase nodes at 5 extinction nodes, the scattered water of every
  order) at ``--fit-size``, built in a row, against main's (which shares nothing);
* session 6's set-up changes (``--setup-only``: these alone), each against the code it
  replaced, in this process, on fronto-hg: the grids' bounds (column reductions instead of
  an axis-0 reduction of an (N, 2) array), the out-of-view cells' rays (kept from the
  set-up instead of recomputed twice per grid), the binned blur's block sums (bincount
  instead of np.add.at, checked identical);
* ``x unit``: the blur's set-up in units of a fixed numpy workload (``bench/simulate.py``'s
  ``unit_workload``, CPU seconds), as there is no baseline of the set-up in this process.

Scenes: ``restore`` is ``bench/restore.py --real``'s (a seafloor at 2 m, depth map, the
rig of two spots); ``fronto-hg`` is ``bench/simulate.py``'s tank wall.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT.parent))

import _blur_baseline as base  # noqa: E402
import _blur_build_baseline as build_base  # noqa: E402
from simulate import bench_scene, unit_workload  # noqa: E402

from uwlab.model import assembly, blur_geometry, build_operator  # noqa: E402
from uwlab.model import blur_kernels as bk  # noqa: E402
from uwlab.model.assembly import make_blur_operator  # noqa: E402
from uwlab.model.blur import BlurOperator  # noqa: E402
from uwlab.model.geometry import trace  # noqa: E402
from uwlab.scene.scene import Scene  # noqa: E402


def restore_scene(w: int, h: int) -> Scene:
    """The scene of ``bench/restore.py --real``."""
    from uwlab.optics.water import Water
    from uwlab.restore.geometry import depth_surface
    from uwlab.scene.camera import Camera
    from uwlab.scene.lights import Light, SpotProfile
    from uwlab.scene.scene import Rig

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
    return Scene(Rig(cam, lights), water, [depth_surface(cam, np.full((h, w), 2.0), 3)])


def make_scene(name: str, w: int, h: int) -> Scene:
    return restore_scene(w, h) if name == "restore" else bench_scene(name, w, h)


def cpu(fn: Callable[..., Any], *args: Any, repeat: int = 1) -> tuple[float, Any]:
    """Smallest CPU time of ``repeat`` calls, and the last result."""
    best, res = np.inf, None
    for _ in range(repeat):
        t0 = time.process_time()
        res = fn(*args)
        best = min(best, time.process_time() - t0)
    return float(best), res


def _old_args(b: BlurOperator) -> tuple:  # type: ignore[type-arg]
    a = list(b._near_args())
    a[9], a[13] = b.kc_near, b.rho  # main's kernels take the 4-d tables
    return tuple(a)


def baseline_forward(b: BlurOperator, F: np.ndarray, wt: np.ndarray) -> np.ndarray:
    """Main's forward: numpy reads of each level's convolution, then the stored taps."""
    n, nc = F.shape
    out = np.zeros((n, nc))
    for gi, grid in enumerate((b.fine, b.coarse)):
        cells, unc, nearest = b._outside[gi]
        for ch in range(nc):
            src = grid.bin_sources(F[:, ch])
            src_b = grid.bin_sources(F[:, ch] * b.d_eff)
            if b.extend == "replicate":
                extra = unc * F[nearest, ch] / b.omega[nearest]
                src[cells] += extra
                src_b[cells] += extra * b._outside_d[gi]
            conv_a, conv_b = grid.convolve(src, src_b, ch)
            ca = conv_a.T.astype(np.float64)
            cb = conv_b.T.astype(np.float64)
            vals = grid.read(ca) + grid.read(cb) / b.d_eff[:, None]
            acc = np.einsum("nl,ln->n", vals, b._level_weight_stack)
            out[:, ch] += acc * b.amp[:, ch] * b.grid_scale
    h, w = b.shape
    bk.apply_weights(wt, F, h, w, b.RADIUS, 0, out)
    return out


def baseline_adjoint(b: BlurOperator, Y: np.ndarray, wt: np.ndarray) -> np.ndarray:
    """Main's adjoint: numpy transposed reads, then main's gather over the stored taps."""
    n, nc = Y.shape
    out = np.zeros((n, nc))
    for gi, grid in enumerate((b.fine, b.coarse)):
        cells, unc, nearest = b._outside[gi]
        for ch in range(nc):
            ya = Y[:, ch] * b.amp[:, ch] * b.grid_scale
            wy = (b._level_weight_stack * ya).T
            rec = grid.read_adjoint(wy)
            rec_b = grid.read_adjoint(wy / b.d_eff[:, None])
            back, back_b = grid.correlate(rec.T, rec_b.T, ch)
            out[:, ch] += back[grid.cell_flat] + back_b[grid.cell_flat] * b.d_eff
            if b.extend == "replicate":
                both = back[cells] + back_b[cells] * b._outside_d[gi]
                out[:, ch] += np.bincount(nearest, weights=both * unc, minlength=n) / b.omega
    h, w = b.shape
    base.apply_weights_adjoint(wt, Y, h, w, b.RADIUS, 0, out)
    return out


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def fresh(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` after forgetting the kept blur geometries (a fresh build)."""

    def call(*args: Any) -> Any:
        blur_geometry.clear_cache()
        return fn(*args)

    return call


def main_build(scene: Scene) -> Any:
    """build_operator with main's blur operator."""
    assembly.BlurOperator = build_base.BlurOperator  # type: ignore[misc,assignment]
    try:
        return build_operator(scene)
    finally:
        assembly.BlurOperator = BlurOperator  # type: ignore[misc]


def build_rows(scene: Scene, repeat: int) -> list[tuple[str, float, float, float]]:
    """The set-up against main's, in this process."""
    geom = trace(scene)
    rows = []
    assembly.BlurOperator = build_base.BlurOperator  # type: ignore[misc,assignment]
    try:
        t_old, b_old = cpu(make_blur_operator, scene, geom, repeat=repeat)
    finally:
        assembly.BlurOperator = BlurOperator  # type: ignore[misc]
    t_new, b_new = cpu(fresh(make_blur_operator), scene, geom, repeat=repeat)
    X = np.random.default_rng(2).random(b_new.amp.shape)
    rows.append(("blur set-up", t_old, t_new, rel(b_new.forward(X), b_old.forward(X))))
    t_old, op_old = cpu(main_build, scene, repeat=repeat)
    t_new, op_new = cpu(fresh(build_operator), scene, repeat=repeat)
    a = np.random.default_rng(3).random(op_new.shape)
    rows.append(("build_operator", t_old, t_new, rel(op_new.apply(a), op_old.apply(a))))
    return rows


def fit_waters(n: int) -> list[Any]:
    """The surrogate's pattern: scattered waters at 5 c nodes, one per phase node."""
    from uwlab.model.similar_waters import PSI_C, EffectiveWater, TruncatedPhase
    from uwlab.optics.phase import HenyeyGreenstein

    c = np.geomspace(0.25, 1.2, 5)
    return [
        EffectiveWater(
            c * 0.3,
            c * 0.7,
            TruncatedPhase(HenyeyGreenstein(g), PSI_C),
            tuple(f"n{i}" for i in range(c.size)),
            attenuation=c,
        )
        for g in np.linspace(0.8, 0.95, n)
    ]


def run_fit(w: int, h: int, n_waters: int) -> None:
    """Operators of one frame differing only in water, built in a row: main vs now."""
    scene = restore_scene(w, h)
    geom = trace(scene)
    cam = scene.camera
    waters = fit_waters(n_waters)

    def build_all(cls: type) -> list[Any]:
        return [
            cls(
                geom.rays,
                geom.solid_angle,
                geom.shape,
                geom.range,
                wat,
                float(np.sqrt(cam.fx * cam.fy)),
                cam.project,
                normals=geom.hit.normal,
            )
            for wat in waters
        ]

    t_old, ops_old = cpu(build_all, build_base.BlurOperator)
    t_new, ops_new = cpu(fresh(build_all), BlurOperator)
    X = np.random.default_rng(4).random(ops_new[0].amp.shape)
    diff = max(rel(a.forward(X), b.forward(X)) for a, b in zip(ops_new, ops_old, strict=True))
    print(f"fit pattern {w}x{h}: {n_waters} operators of one frame, 5 channels each")
    print(f"  {'':<22}{'baseline':>10}{'now':>8}{'ratio':>8}{'max rel diff':>14}")
    print(f"  {'operators built':<22}{t_old:>10.2f}{t_new:>8.2f}{t_new / t_old:>8.2f}{diff:>14.1e}")


def run_scene(name: str, w: int, h: int, repeat: int, unit: float) -> None:
    scene = make_scene(name, w, h)
    t_build, op = cpu(build_operator, scene)
    stages = ", ".join(f"{k} {v:.2f}" for k, v in op.timings.items() if k != "total")
    t_first, _ = cpu(op.forward, np.ones(op.shape))
    t_next, _ = cpu(op.forward, np.ones(op.shape))
    print(f"{name} {w}x{h}")
    print(f"  build_operator          {t_build:7.2f} cpu s  (wall per stage: {stages})")
    print(
        f"  first forward           {t_first:7.2f} cpu s  (stores the near taps: "
        f"{op.blur.near_build_seconds or 0.0:.2f} s wall); next forward {t_next:.2f} cpu s"
    )
    geom = trace(scene)
    t_init, b = cpu(make_blur_operator, scene, geom)
    h_, w_ = b.shape
    n, nc = b.amp.shape
    rng = np.random.default_rng(1)
    X, Y = rng.random((n, nc)), rng.random((n, nc))
    rows = build_rows(scene, repeat)
    t_old, w_old = cpu(base.near_weights, 0, h_, h_, w_, *_old_args(b), repeat=repeat)
    t_new, w_new = cpu(bk.near_weights, 0, h_, h_, w_, *b._near_args(), repeat=repeat)
    rows.append(("near taps, stored", t_old, t_new, rel(w_new, w_old)))
    o_old, o_new = np.zeros((n, nc)), np.zeros((n, nc))
    t_old, _ = cpu(base.near_forward, X, o_old, h_, w_, *_old_args(b))
    t_new, _ = cpu(bk.near_forward, X, o_new, h_, w_, *b._near_args())
    rows.append(("near field, fused", t_old, t_new, rel(o_new, o_old)))
    b._near_w = w_new
    t_old, f_old = cpu(baseline_forward, b, X, w_new, repeat=repeat)
    t_new, f_new = cpu(b.forward, X, repeat=repeat)
    rows.append(("forward, stored taps", t_old, t_new, rel(f_new, f_old)))
    t_old, a_old = cpu(baseline_adjoint, b, Y, w_new, repeat=repeat)
    t_new, a_new = cpu(b.adjoint, Y, repeat=repeat)
    rows.append(("adjoint, stored taps", t_old, t_new, rel(a_new, a_old)))
    print(f"  blur set-up             {t_init:7.2f} cpu s  x{t_init / unit:.2f} unit")
    print(f"  {'blur part':<22}{'baseline':>10}{'now':>8}{'ratio':>8}{'max rel diff':>14}")
    for label, old, new, diff in rows:
        print(f"  {label:<22}{old:>10.2f}{new:>8.2f}{new / old:>8.2f}{diff:>14.1e}")
    dot_l, dot_r = float(np.sum(f_new * Y)), float(np.sum(X * a_new))
    print(f"  dot test (forward, adjoint): {abs(dot_l - dot_r) / abs(dot_l):.1e}", flush=True)


def setup_parts(w: int, h: int, repeat: int) -> None:
    """Session 6's set-up changes against the code they replace, in this process, on
    ``bench/simulate.py``'s fronto-hg scene (the single-scattering operator and the
    multiple term's binned wide blur): grid bounds, out-of-view rays, block sums."""
    from uwlab.model import components as comp
    from uwlab.model.assembly import ModelAssembly
    from uwlab.model.blur_grid import equidistant_coords, equidistant_rays
    from uwlab.model.geometry import trace
    from uwlab.model.multiple import AllOrdersAssembly

    scene = make_scene("fronto-hg", w, h)
    geom = trace(scene)
    blur = ModelAssembly(scene, geom, comp.Quadrature()).blur
    every: Any = AllOrdersAssembly(scene, geom, comp.Quadrature()).blur
    wide = every.wide
    inner = getattr(wide, "inner", None)
    xy = equidistant_coords(blur.rays)
    flux = np.random.default_rng(0).random((geom.n_pixels, 3))

    def bounds_axis0() -> Any:
        return [(xy.min(axis=0), xy.max(axis=0)) for _ in range(2)]

    def bounds_columns() -> Any:
        cols = (xy[:, 0], xy[:, 1])
        return [
            (np.array([c.min() for c in cols]), np.array([c.max() for c in cols])) for _ in range(2)
        ]

    def rays_again() -> None:
        for op in (blur, inner) if inner is not None else (blur,):
            for g, (cells, _, _) in zip((op.fine, op.coarse), op._outside, strict=True):
                for _ in range(2):  # ranges beyond the image, then outside_rays()
                    equidistant_rays(g.cell_xy(cells))

    print(f"set-up parts, fronto-hg {w}x{h}, CPU s, best of {repeat} (before: main's code)")
    rows = [
        ("grid bounds, 2 grids", cpu(bounds_axis0, repeat=repeat)[0]),
        ("", cpu(bounds_columns, repeat=repeat)[0]),
        ("out-of-view rays recomputed", cpu(rays_again, repeat=repeat)[0]),
        ("", 0.0),
    ]
    if inner is not None:

        def add_at() -> np.ndarray:
            out = np.zeros((wide.n_blocks, 3))
            np.add.at(out, wide.block, flux)
            return out

        t_old, old = cpu(add_at, repeat=repeat)
        t_new, new = cpu(wide._bin, flux, repeat=repeat)
        assert np.array_equal(old, new)
        rows += [("binned blur block sums (identical)", t_old), ("", t_new)]
    before = after = 0.0
    for (name, t_b), (_, t_a) in zip(rows[::2], rows[1::2], strict=True):
        before, after = before + t_b, after + t_a
        print(f"  {name:<40}{t_b:>8.3f}{t_a:>8.3f}  x{t_a / max(t_b, 1e-9):.2f}")
    print(f"  {'sum':<40}{before:>8.3f}{after:>8.3f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1280x800")
    ap.add_argument("--scenes", default="restore,fronto-hg")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--fit-size", default="480x360")
    ap.add_argument("--fit-waters", type=int, default=4)
    ap.add_argument(
        "--setup-only", action="store_true", help="only session 6's set-up parts (fronto-hg)"
    )
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    names = args.scenes.split(",")
    if args.setup_only:
        setup_parts(48, 32, 1)  # load the kernels
        setup_parts(w, h, max(args.repeat, 3))
        return
    # compile or load every kernel first: both the one-thread and the parallel versions
    limits = (bk.SERIAL_PIXELS, bk.SERIAL_BELOW)
    for small in (0, 1):
        bk.SERIAL_PIXELS, bk.SERIAL_BELOW = limits if small else (0, 0)
        for name in names:
            run_scene(name, 48, 32, 1, 1.0)
        run_fit(48, 32, 2)
    unit, _ = cpu(unit_workload, w, h)  # its CPU seconds
    print(f"--- {w}x{h}, unit workload {unit:.3f} s, best of {args.repeat} where repeated")
    for name in names:
        run_scene(name, w, h, args.repeat, unit)
    fw, fh = (int(v) for v in args.fit_size.split("x"))
    run_fit(fw, fh, args.fit_waters)
    setup_parts(w, h, max(args.repeat, 3))


if __name__ == "__main__":
    main()
