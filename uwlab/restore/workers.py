"""Worker processes that die with their parent.

A :class:`concurrent.futures.ProcessPoolExecutor` worker blocks in its task; when the batch
process is killed (``SIGKILL``, the OOM killer, a lost terminal) nothing tells the worker,
and it runs on, holding memory and CPU, possibly writing outputs nobody waits for.
:func:`die_with_parent` is the pool's ``initializer``: on Linux it asks the kernel to send
the worker ``SIGKILL`` when its parent exits (``prctl(PR_SET_PDEATHSIG)``), and everywhere
it starts a daemon thread that exits the worker as soon as its parent process id changes
(the worker has been re-parented, i.e. orphaned).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import sys
import threading
from collections.abc import Iterator

__all__ = ["die_with_parent"]

_PR_SET_PDEATHSIG = 1


def _pdeathsig() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)) == 0
    except (OSError, AttributeError):  # pragma: no cover - no libc / no prctl
        return False


def die_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Make this (worker) process exit when process ``parent_pid`` is gone.

    Parameters
    ----------
    parent_pid : int
        Process id of the parent, taken in the parent (``os.getpid()`` when the pool is
        made) and passed through ``initargs``.
    poll_s : float
        Interval of the watchdog thread (s).
    """
    _pdeathsig()
    if os.getppid() != parent_pid:  # the parent died before we got here
        os._exit(1)

    def watch() -> None:
        while True:
            threading.Event().wait(poll_s)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="uwlab-parent-watchdog", daemon=True).start()


def limit_threads(n: int | None) -> None:
    """Cap the threads one task uses at ``n`` (numba's parallel kernels, OpenCV and the
    ``workers=-1`` of scipy.fft); ``None`` leaves them.

    Two workers on two cores that each start a thread per core run four threads on two
    cores, and the parallel kernels then wait on each other: each worker keeps to its share.
    """
    if n is None:
        return
    n = max(1, int(n))
    import cv2
    import numba

    numba.set_num_threads(min(n, int(numba.config.NUMBA_NUM_THREADS)))  # type: ignore[attr-defined]
    cv2.setNumThreads(n)
    try:  # scipy.fft resolves workers=-1 against this module-level count
        from scipy.fft._pocketfft import helper

        helper._cpu_count = n
    except (ImportError, AttributeError):  # pragma: no cover - other scipy layouts
        pass


@contextlib.contextmanager
def threads_kept() -> Iterator[None]:
    """Restore this process's numba and OpenCV thread counts (and scipy.fft's core count)
    on exit: an in-process batch with ``threads`` set (:func:`limit_threads`) must not
    leave its caller with fewer threads."""
    import cv2
    import numba

    nb, cv = numba.get_num_threads(), cv2.getNumThreads()
    try:
        from scipy.fft._pocketfft import helper

        sp: int | None = helper._cpu_count
    except (ImportError, AttributeError):  # pragma: no cover - other scipy layouts
        helper, sp = None, None
    try:
        yield
    finally:
        numba.set_num_threads(nb)
        cv2.setNumThreads(cv)
        if helper is not None and sp is not None:
            helper._cpu_count = sp


#: environment of local worker processes, so that BLAS / OpenMP start with their share
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


@contextlib.contextmanager
def environ_set(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables for the processes started inside (restored after)."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
