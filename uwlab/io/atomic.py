"""The one atomic file writer: temporary file in the target's folder, fsync, rename.

Every file uwlab writes goes through :func:`write_atomic`, so a crash or a kill leaves either
the old file or the new one, never a half-written file, and outputs get the permissions the
user's umask asks for (``tempfile.mkstemp`` alone would leave them 0600).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["atomic_path", "save_npy_atomic", "write_atomic", "write_text_atomic"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, fsync: bool = True) -> Iterator[str]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``.

    The caller writes the temporary file by name (for writers such as ``cv2.imwrite`` or
    ``tifffile`` that want a path). On any exception the temporary file is removed and
    ``path`` is untouched. The parent folder is created if missing.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_atomic(
    path: str | os.PathLike[str],
    data: bytes | str | Callable[[str], None],
    *,
    fsync: bool = True,
) -> Path:
    """Write ``data`` (bytes, UTF-8 text, or a callable that writes a given path) atomically."""
    with atomic_path(path, fsync=fsync) as tmp:
        if callable(data):
            data(tmp)
        else:
            with open(tmp, "wb") as fh:
                fh.write(data.encode("utf-8") if isinstance(data, str) else data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` atomically."""
    return write_atomic(path, text)


def save_npy_atomic(path: str | os.PathLike[str], array: NDArray[np.generic]) -> Path:
    """``np.save`` atomically (no ``.npy`` suffix is appended)."""

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.save(fh, array)

    return write_atomic(path, write)
