"""Parallel build of the water-fit surrogate: one task per frame in worker processes.

The observations of one frame depend on that frame only, so
:func:`~uwlab.calibrate.surrogate.build_surrogate` can tabulate the frames side by side:
each task builds the table rows of one frame (``only_frames``) in a worker process and
returns them; the rows are put together in the order of the observations. The table is
the same as one built in one process (the same code on the same inputs, row by row).

The workers are started with ``spawn`` (fork is unsafe once numba's thread pool ran),
each with one numba thread and SIGINT ignored (the parent stops them), and kept for the
next table of the same fit: :func:`start_pool` (the fit calls it before the first
estimate, so the workers start while it runs) and :func:`close_pool`.
"""

from __future__ import annotations

import copy
import multiprocessing
import signal
import sys
import types
import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.fit_frames import FrameData, ObservationSet
from uwlab.calibrate.surrogate_table import Surrogate
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera

#: per-observation table fields of :class:`Surrogate` nested [group][channel]
_NESTED = ("log_direct", "log_scatter", "ms_tables", "ms_spread", "ms_back1")
#: per-observation table fields nested [channel]
_FLAT = ("log_att",)

_POOL: tuple[int, ProcessPoolExecutor] | None = None


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):  # pragma: no cover - numba is a dependency
        pass
    # import the build now, while the parent does other work
    import uwlab.calibrate.surrogate  # noqa: F401


def _ready() -> bool:
    return True


def start_pool(workers: int) -> None:
    """Start (or keep) ``workers`` worker processes and have them import the build."""
    global _POOL
    if workers < 2:
        return
    if _POOL is not None and _POOL[0] == workers:
        return
    close_pool()
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker)
    # the workers start now, without re-running the caller's script (spawn imports the
    # main module in every child; a script without a ``__main__`` guard would run again)
    main = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        for _ in range(workers):
            pool.submit(_ready)
    finally:
        if main is not None:
            sys.modules["__main__"] = main
    _POOL = (workers, pool)


def close_pool(*, kill: bool = False) -> None:
    """Stop the worker processes (nothing when none run); ``kill``: at once, without
    waiting for the tasks they run (after an error or an interrupt)."""
    global _POOL
    if _POOL is not None:
        pool = _POOL[1]
        _POOL = None
        if kill:
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)


def _rows(sur: Surrogate, rows: NDArray[np.intp]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in _NESTED:
        out[name] = [[a[rows] for a in per_ch] for per_ch in getattr(sur, name)]
    for name in _FLAT:
        out[name] = [a[rows] for a in getattr(sur, name)]
    return out


def _put_rows(sur: Surrogate, rows: NDArray[np.intp], part: Mapping[str, Any]) -> None:
    for name in _NESTED:
        for dst_g, src_g in zip(getattr(sur, name), part[name], strict=True):
            for dst, src in zip(dst_g, src_g, strict=True):
                dst[rows] = src
    for name in _FLAT:
        for dst, src in zip(getattr(sur, name), part[name], strict=True):
            dst[rows] = src


def _picklable(board: Board) -> Board:
    """A copy of ``board`` without its cached cv2 objects (which do not pickle; the
    worker's copy makes them again when asked)."""
    out = copy.copy(board)
    for key, val in list(vars(out).items()):
        if type(val).__module__.split(".")[0] == "cv2":
            del vars(out)[key]
    return out


def _frame_task(
    frames: Sequence[FrameData],
    obs: ObservationSet,
    board: Board,
    camera: Camera,
    kwargs: Mapping[str, Any],
    fi: int,
) -> tuple[NDArray[np.intp], dict[str, Any], list[tuple[str, Any, str, int]]]:
    """The table rows of frame ``fi``, and the warnings the build raised (re-issued in
    the parent, where the caller's filters apply: nothing reaches the worker's stderr)."""
    from uwlab.calibrate.surrogate import build_surrogate

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sur = build_surrogate(frames, obs, board, camera, **kwargs, only_frames=[fi])
    rows = np.flatnonzero(obs.frame == fi)
    found = [(str(w.message), w.category, w.filename, w.lineno) for w in caught]
    return rows, _rows(sur, rows), found


def build_in_parallel(
    frames: Sequence[FrameData],
    obs: ObservationSet,
    board: Board,
    camera: Camera,
    kwargs: Mapping[str, Any],
    workers: int,
    progress: Callable[[str], None] | None = None,
) -> Surrogate:
    """:func:`~uwlab.calibrate.surrogate.build_surrogate` of every frame, one task per
    frame on ``workers`` processes; ``progress`` gets a line per frame done."""
    start_pool(workers)
    assert _POOL is not None
    pool = _POOL[1]
    # frames with the most observations first (the costliest; open water is cheap)
    order = sorted(range(len(frames)), key=lambda i: -int(np.sum(obs.frame == i)))
    board_p = _picklable(board)
    futs: dict[Future[Any], int] = {
        pool.submit(_frame_task, frames, obs, board_p, camera, kwargs, fi): fi for fi in order
    }
    from uwlab.calibrate.surrogate import build_surrogate

    try:
        # the grids and the empty tables (no frame tabulated), while the workers build
        whole = build_surrogate(frames, obs, board, camera, **kwargs, only_frames=[])
        for k, fut in enumerate(as_completed(futs)):
            rows, part, found = fut.result()
            _put_rows(whole, rows, part)
            for msg, cat, fname, line in found:
                warnings.warn_explicit(msg, cat, fname, line)
            if progress is not None:
                fi = futs[fut]
                progress(
                    f"surrogate: frame {fi + 1} ({frames[fi].name}) done, {k + 1}/{len(frames)}"
                )
    except BaseException:
        close_pool(kill=True)
        raise
    return whole
