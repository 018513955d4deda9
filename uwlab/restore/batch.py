"""Batch restoration of a survey: one task per image, local processes or a Dask cluster.

Per image ``<stem>`` the outputs in ``out_dir`` are::

    <stem>.albedo.npy | .albedo.tif   float32 (H, W, C), NaN = no surface / saturated
    <stem>.preview.png                sRGB 8-bit preview of the albedo
    <stem>.albedo_std.npy             per-pixel std over posterior draws (``draws`` >= 2)
    <stem>.json                       sidecar: inputs, parameters, iterations, residual, timing

The sidecar (:mod:`uwlab.restore.outputs`) marks the files as ours and records the
fingerprint of the options and inputs that made them: a finished image is skipped only when
the fingerprint matches (unless ``overwrite``), and a file at an output name that no
sidecar accounts for is never replaced without ``overwrite``. An image's files are staged
and published together (:class:`uwlab.io.staged.StagedOutputs`), so a failure leaves none. A
failure of one image (bad file, missing geometry, solver failure) is reported in its row
and the batch goes on.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError, UwlabError
from uwlab.io.atomic import write_text_atomic
from uwlab.io.jsonsafe import dumps, is_jsonable
from uwlab.io.limits import check_image_file
from uwlab.io.staged import StagedOutputs
from uwlab.model import build_operator
from uwlab.restore import frames as fr
from uwlab.restore import geometry as geo
from uwlab.restore import outputs as out_files
from uwlab.restore.noise import sensor_noise_variance
from uwlab.restore.operator_cache import OperatorCache, operator_key
from uwlab.restore.previews import compare_image, png_bytes, srgb_preview, stage_albedo
from uwlab.restore.solvers import restore
from uwlab.restore.uncertainty import albedo_std, draw_waters
from uwlab.restore.workers import THREAD_ENV, die_with_parent, environ_set, limit_threads
from uwlab.restore.workers import threads_kept as _threads_kept
from uwlab.scene import load_rig, load_water_file
from uwlab.scene.scene import Scene
from uwlab.sensor import SensorParams, load_radiance

__all__ = [
    "BatchConfig",
    "limit_threads",
    "restore_one",
    "run_batch",
    "summary_table",
    "srgb_preview",
]

OperatorFactory = Callable[[Any], Any]

#: this process's operators (each local worker or Dask worker has its own; ADR 0056)
_CACHE = OperatorCache()


@dataclass
class BatchConfig:
    """What every task of a batch needs (picklable: paths and plain values)."""

    rig: str
    water: str
    out_dir: str
    depth_dir: str | None = None
    nav: str | None = None
    #: a capture session: each frame's depth from its sidecar's board pose and board.toml
    poses: str | None = None
    method: str = "tv"
    options: dict[str, Any] = field(default_factory=dict)
    overwrite: bool = False
    draws: int = 0
    seed: int = 0
    output_format: str = "npy"  # "npy" | "tif"
    #: default uwlab.model.build_operator; a callable, or "module:function" /
    #: "/path/file.py:function" (resolved in the worker, so it survives "spawn")
    operator_factory: OperatorFactory | str | None = None
    #: threads of one task's numerical libraries (numba, OpenCV, scipy.fft); None: all
    #: cores with one worker, cores // workers with local workers, 1 on a Dask cluster
    threads: int | None = None


def resolve_factory(spec: OperatorFactory | str | None) -> OperatorFactory:
    """The operator factory named by ``spec`` (see :attr:`BatchConfig.operator_factory`)."""
    if spec is None:
        return _default_factory
    if callable(spec):
        return spec
    import importlib
    import importlib.util
    import sys

    target, sep, attr = str(spec).rpartition(":")
    if not sep or not target or not attr:
        raise InputError(f"operator factory must be 'module:function', got {spec!r}")
    if target.endswith(".py"):
        name = "uwlab_factory_" + Path(target).stem
        mod = sys.modules.get(name)
        if mod is None:
            file_spec = importlib.util.spec_from_file_location(name, target)
            if file_spec is None or file_spec.loader is None:
                raise InputError(f"cannot load operator factory file {target}")
            mod = importlib.util.module_from_spec(file_spec)
            sys.modules[name] = mod
            file_spec.loader.exec_module(mod)
    else:
        mod = importlib.import_module(target)
    fn = getattr(mod, attr, None)
    if not callable(fn):
        raise InputError(f"{spec!r} is not a callable")
    return fn  # type: ignore[no-any-return]


def _default_factory(scene: Any) -> Any:
    return build_operator(scene)


def outputs_of(image: str | Path, cfg: BatchConfig) -> dict[str, Path]:
    """Output paths of one image (:func:`uwlab.restore.outputs.outputs_of`)."""
    return out_files.outputs_of(image, cfg.out_dir, cfg.output_format)


def fingerprint_of(image: str | Path, cfg: BatchConfig) -> str:
    """What decides the outputs of ``image``: method, options, rig, water, geometry, and
    the frame's capture sidecar (exposure, gain, board pose) and the ``--poses`` board."""
    geometry = cfg.nav
    if cfg.depth_dir is not None:
        try:
            geometry = str(geo.find_depth_file(image, cfg.depth_dir))
        except InputError:
            geometry = None
    try:
        frame = fr.sidecar_file(image, cfg.poses)
    except InputError:  # unreadable: no fingerprint matches, the image fails in its task
        frame = Path(f"unreadable:{image}")
    board = None if cfg.poses is None else Path(cfg.poses) / "board.toml"
    return out_files.fingerprint(
        method=cfg.method,
        options=cfg.options,
        draws=cfg.draws,
        seed=cfg.seed,
        output_format=cfg.output_format,
        rig=cfg.rig,
        water=cfg.water,
        geometry=geometry,
        frame=frame,
        board=board,
    )


def restore_one(image: str, cfg: BatchConfig) -> dict[str, Any]:
    """Restore one image of a batch; never raises for a per-image problem.

    Returns
    -------
    dict
        Summary row: image, status ("ok" | "skipped" | "failed"), seconds, cpu_seconds,
        finished_at (epoch s), iterations, residual, reused (the operator), error.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    limit_threads(cfg.threads)
    row: dict[str, Any] = {"image": str(image), "status": "failed", "method": cfg.method}
    paths = outputs_of(image, cfg)
    if not cfg.overwrite and out_files.finished(paths, fingerprint_of(image, cfg)):
        row.update(status="skipped", seconds=0.0)
        return row
    try:
        row.update(_restore_one(image, cfg, paths, t0))
    except UwlabError as exc:
        row["error"] = str(exc)
    except Exception as exc:  # keep the batch alive; say what happened
        row["error"] = f"{type(exc).__name__}: {exc}"
        if os.environ.get("UWLAB_DEBUG"):
            row["traceback"] = traceback.format_exc()
    row["seconds"] = round(time.perf_counter() - t0, 3)
    row["cpu_seconds"] = round(time.process_time() - c0, 3)  # all the worker's threads
    row["finished_at"] = time.time()  # epoch seconds: the batch's steady rate across workers
    return row


def _load_npy_radiance(image: str) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """A float (H, W, C) radiance array [W m^-2 sr^-1]; NaN marks unusable pixels."""
    try:
        arr = np.load(image, allow_pickle=False)
    except Exception as exc:
        raise InputError(f"{image}: cannot read ({exc})") from exc
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or not np.issubdtype(arr.dtype, np.floating):
        raise InputError(
            f"{image}: a .npy image must be float (H, W, C) radiance, got {arr.dtype} {arr.shape}"
        )
    rad = np.asarray(arr, np.float32)
    return rad, ~np.isfinite(rad)


def _nav_row(image: str, cfg: BatchConfig) -> Any:
    if cfg.nav is None:
        return None
    nav = geo.read_nav(cfg.nav)
    name = Path(image).name
    return nav.get(name) or nav.get(geo.image_stem(name))


def _load_geometry(
    image: str, cfg: BatchConfig, camera: Any, sidecar: dict[str, Any] | None
) -> tuple[NDArray[np.float64], str]:
    if cfg.poses is not None:
        from uwlab.scene.board_file import load_board

        rvec, tvec = fr.pose_of(sidecar, name=Path(image).name)
        board = load_board(Path(cfg.poses) / "board.toml")
        return fr.board_depth(camera, board, rvec, tvec), f"{cfg.poses}:board pose"
    if cfg.depth_dir is not None:
        f = geo.find_depth_file(image, cfg.depth_dir)
        return geo.read_depth(f, camera.shape), str(f)
    if cfg.nav is not None:
        nav = geo.read_nav(cfg.nav)
        name = Path(image).name
        rec = nav.get(name) or nav.get(geo.image_stem(name))
        if rec is None:
            raise InputError(f"{name}: no row in {cfg.nav}")
        return geo.plane_depth(camera, rec), f"{cfg.nav}:{rec.image}"
    raise InputError("give a depth directory or a navigation CSV")


def _restore_one(image: str, cfg: BatchConfig, paths: dict[str, Path], t0: float) -> dict[str, Any]:
    rig = load_rig(cfg.rig)
    water, posterior = load_water_file(cfg.water)
    sensor = rig.sensor if rig.sensor is not None else SensorParams()
    check_image_file(image, what="image")  # the header, before the pixels are allocated
    sidecar = fr.frame_sidecar(image, cfg.poses)
    expo = fr.resolve_exposure(
        sidecar, _nav_row(image, cfg), sensor.exposure_s, name=Path(image).name
    )
    # the frame's exposure and analogue gain replace the rig's defaults
    sensor = dataclasses.replace(
        sensor, exposure_s=expo.exposure_s, gain_e=sensor.gain_e * expo.gain
    )
    if rig.sensor is not None:
        rig = dataclasses.replace(rig, sensor=sensor)
    warnings: list[str] = []
    if rig.sensor is not None and rig.sensor.k is not None and rig.sensor.k_source is None:
        warnings.append(
            "the rig's [sensor].k was never calibrated (no k_source): the albedo scale is "
            "only as good as that guess; put the fitted k in with `uwlab rig set-sensor`"
        )
    if str(image).lower().endswith(".npy"):  # already radiance (e.g. `uwlab simulate`)
        radiance, saturated = _load_npy_radiance(image)
        image_format = "npy-radiance"
    else:
        radiance, saturated, info = load_radiance(image, sensor)
        image_format = info.format
    cam = rig.camera
    if radiance.shape[:2] != cam.shape:
        raise InputError(f"{image}: image is {radiance.shape[:2]}, the rig's camera {cam.shape}")
    if radiance.shape[2] != water.n_channels:
        raise InputError(
            f"{image}: image has {radiance.shape[2]} channels, the water {water.n_channels}"
        )
    depth, depth_src = _load_geometry(image, cfg, cam, sidecar)
    factory = resolve_factory(cfg.operator_factory)
    var = None
    if rig.sensor is not None and rig.sensor.k is not None:
        var = sensor_noise_variance(radiance, rig.sensor)

    def run(w: Any, key: str | None = None) -> Any:
        op = _CACHE.get(key)
        if op is None:
            scene = Scene(rig, w, [geo.depth_surface(cam, depth, w.n_channels)])
            op = factory(scene)
            _CACHE.put(key, op)
        return restore(radiance, op, cfg.method, noise_variance=var, mask=~saturated, **cfg.options)

    t_load = time.perf_counter() - t0
    key = operator_key(cfg.operator_factory, cfg.rig, cfg.water, depth)
    reused = _CACHE.get(key) is not None
    res = run(water, key)
    side: dict[str, Any] = {
        "schema": out_files.SIDECAR_SCHEMA,
        "status": "ok",
        "fingerprint": fingerprint_of(image, cfg),
        "inputs": {
            "image": str(Path(image).resolve()),
            "rig": str(Path(cfg.rig).resolve()),
            "water": str(Path(cfg.water).resolve()),
            "geometry": depth_src,
            "image_format": image_format,
            "exposure_s": expo.exposure_s,
            "gain": expo.gain,
            "exposure_source": expo.source,
        },
        "warnings": warnings,
        "parameters": {
            "method": cfg.method,
            "options": {k: v for k, v in cfg.options.items() if is_jsonable(v)},
            "clip": res.info.get("clip"),
            "lam": res.lam,
            "draws": cfg.draws,
        },
        "solver": {
            "iterations": res.iterations,
            "residual_chi2_per_n": res.residual if np.isfinite(res.residual) else None,
            "converged": res.converged,
            "operator_reused": reused,
            "info": {k: v for k, v in res.info.items() if is_jsonable(v)},
        },
        "pixels": {
            "valid": int(np.isfinite(res.albedo).all(axis=2).sum()),
            "saturated": int(
                saturated.any(axis=-1).sum() if saturated.ndim == 3 else saturated.sum()
            ),
            "total": int(cam.width * cam.height),
        },
        "outputs": {
            "albedo": paths["albedo"].name,
            "preview": paths["preview"].name,
            "compare": paths["compare"].name,
        },
    }
    # every output of the image is staged, then published together: a failure leaves none
    out = Path(cfg.out_dir)
    with StagedOutputs(out, overwrite=True) as staged:
        if cfg.draws >= 2:
            if posterior is None:
                raise InputError(
                    f"{cfg.water}: --draws needs a [posterior] table in the water file"
                )
            waters = draw_waters(water, posterior, cfg.draws, rng=cfg.seed)
            _, std = albedo_std(lambda w: run(w).albedo, waters)
            staged.save_npy(paths["std"].name, std)
            side["outputs"]["albedo_std"] = paths["std"].name
        stage_albedo(staged, paths["albedo"].name, res.albedo, cfg.output_format)
        name = paths["preview"].name
        staged.write_bytes(name, png_bytes(name, srgb_preview(res.albedo)))
        name = paths["compare"].name
        staged.write_bytes(name, png_bytes(name, compare_image(radiance, saturated, res.albedo)))
        # claim the names before they are replaced: a crash now leaves files known as ours
        write_text_atomic(paths["sidecar"], dumps({**side, "status": "started"}, indent=2))
    side["timing_s"] = {
        "load": round(t_load, 4),
        "solve": round(res.seconds, 4),
        "total": round(time.perf_counter() - t0, 4),
    }
    write_text_atomic(paths["sidecar"], dumps(side, indent=2))
    resid = res.residual if np.isfinite(res.residual) else None
    row = {"status": "ok", "iterations": res.iterations, "residual": resid, "reused": reused}
    if warnings:
        row["warnings"] = warnings
    return row


def run_batch(
    images: Sequence[str],
    cfg: BatchConfig,
    *,
    workers: int = 1,
    scheduler: str | Any | None = None,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Restore every image; rows in the order of ``images``.

    Parameters
    ----------
    workers : int
        Local worker processes (1 = in this process).
    scheduler : str or dask.distributed.Client, optional
        Address of a running Dask scheduler (``tcp://host:8786``) or a Client; the tasks
        run on its workers instead of local processes.
    progress : bool
        tqdm progress bar on stderr.
    """
    if workers < 1:
        raise InputError(f"`workers` must be >= 1, got {workers}")
    out_files.check_outputs(images, cfg.out_dir, cfg.output_format, overwrite=cfg.overwrite)
    if cfg.threads is None and scheduler is not None:
        cfg = replace(cfg, threads=1)
    elif cfg.threads is None and workers > 1:
        cfg = replace(cfg, threads=max(1, (os.cpu_count() or 1) // workers))
    Path(cfg.out_dir).mkdir(parents=True, exist_ok=True)
    rows: dict[int, dict[str, Any]] = {}
    try:
        for i, row in _iter_rows(images, cfg, workers, scheduler, progress):
            rows[i] = row
    finally:
        _CACHE.clear()  # in-process runs: do not hold the last operator past the batch
    return [rows[i] for i in range(len(images))]


def _bar(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, unit="img", desc="restore", leave=False)


def _iter_rows(
    images: Sequence[str], cfg: BatchConfig, workers: int, scheduler: Any, progress: bool
) -> Iterator[tuple[int, dict[str, Any]]]:
    with _bar(len(images), progress) as bar:
        if scheduler is not None:
            from dask.distributed import Client
            from dask.distributed import as_completed as dask_completed

            own = not isinstance(scheduler, Client)
            client = Client(scheduler) if own else scheduler
            try:
                futs = {
                    client.submit(
                        restore_one, im, cfg, pure=False, key=f"restore-{i}-{Path(im).name}"
                    ): i
                    for i, im in enumerate(images)
                }
                for fut in dask_completed(list(futs)):
                    i = futs[fut]
                    try:
                        row = fut.result()
                    except Exception as exc:  # worker lost etc.
                        row = {"image": images[i], "status": "failed", "error": repr(exc)}
                    bar.update(1)
                    yield i, row
            finally:
                if own:
                    client.close()
        elif workers == 1:
            with _threads_kept():  # cfg.threads applies to the batch, not to the caller
                for i, im in enumerate(images):
                    row = restore_one(im, cfg)
                    bar.update(1)
                    yield i, row
        else:
            # "spawn": forking a process whose numba/OpenMP threads already ran is unsafe
            ctx = multiprocessing.get_context("spawn")
            env = {k: str(cfg.threads) for k in THREAD_ENV if cfg.threads is not None}
            with (
                environ_set(env),
                ProcessPoolExecutor(
                    max_workers=workers,
                    mp_context=ctx,
                    initializer=die_with_parent,  # a killed batch takes its workers with it
                    initargs=(os.getpid(),),
                ) as pool,
            ):
                pf = {pool.submit(restore_one, im, cfg): i for i, im in enumerate(images)}
                for f in as_completed(pf):
                    i = pf[f]
                    try:
                        row = f.result()
                    except Exception as exc:  # a worker process died
                        row = {"image": images[i], "status": "failed", "error": repr(exc)}
                    bar.update(1)
                    yield i, row


def summary_table(rows: Iterable[dict[str, Any]]) -> str:
    """Plain-text table: image, status, iterations, residual, seconds, error."""
    head = ("image", "status", "iter", "chi2/N", "s", "error")
    lines = []
    for r in rows:
        res = r.get("residual")
        lines.append(
            (
                Path(str(r.get("image", ""))).name,
                str(r.get("status", "")),
                str(r.get("iterations", "")),
                f"{res:.3f}" if isinstance(res, float) else "",
                f"{r.get('seconds', 0.0):.2f}",
                str(r.get("error", ""))[:120],
            )
        )
    widths = [
        max(len(h), *(len(x[i]) for x in lines)) if lines else len(h) for i, h in enumerate(head)
    ]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*x) for x in lines]
    n_ok = sum(1 for x in lines if x[1] == "ok")
    n_skip = sum(1 for x in lines if x[1] == "skipped")
    n_fail = sum(1 for x in lines if x[1] == "failed")
    out.append(f"{len(lines)} images: {n_ok} restored, {n_skip} skipped, {n_fail} failed")
    return "\n".join(out)


def config_dict(cfg: BatchConfig) -> dict[str, Any]:
    """The batch configuration as plain values (for the resolved-config file)."""
    d = asdict(cfg)
    if callable(d.get("operator_factory")):
        d["operator_factory"] = repr(d["operator_factory"])
    return d
