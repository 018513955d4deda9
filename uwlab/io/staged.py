"""All of a run's outputs, or none: stage every file, publish them together at the end.

A command that writes several files (``simulate`` writes five arrays, a PNG and
``meta.json``) stages each one as a temporary file in the output folder; only when every
file is written does :meth:`StagedOutputs.commit` rename them into place. Any exception
before that removes the temporary files (and the output folder, if this run created it and
left it empty), so a failed run leaves nothing behind and never a mix of old and new files.
Permissions follow the umask, like :mod:`uwlab.io.atomic`.

Examples
--------
>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp()) / "out"
>>> with StagedOutputs(d) as out:
...     _ = out.write_text("a.txt", "hello")
>>> sorted(p.name for p in d.iterdir())
['a.txt']
>>> try:
...     with StagedOutputs(d, overwrite=True) as out:
...         _ = out.write_text("b.txt", "half")
...         raise RuntimeError("the run failed")
... except RuntimeError:
...     pass
>>> sorted(p.name for p in d.iterdir())
['a.txt']
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError

__all__ = ["StagedOutputs", "check_output_dir", "file_in", "refuse_symlinks"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_output_dir(path: str | os.PathLike[str], *, option: str = "--out") -> Path:
    """``path`` as an output folder: it may be missing, but not a file or under a file.

    Raises
    ------
    InputError
        ``path`` (or a parent of it) exists and is not a folder (exit status 2).
    """
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists() or q.is_symlink():
            if not q.is_dir():
                what = "" if q == p else f" (its parent {q} is not a folder)"
                raise InputError(f"{option} {p} exists and is not a directory{what}")
            break
    return p


def refuse_symlinks(folder: Path, names: Iterable[str], *, deep: str | None = None) -> None:
    """Raise InputError if ``folder/name`` (or an entry of ``folder/deep``) is a symlink.

    Used before a command deletes or replaces files in a folder it owns (a capture session
    being resumed): through a symlink it would reach files outside that folder.
    """
    suspects = [folder / n for n in names]
    if deep is not None:
        sub = folder / deep
        suspects.append(sub)
        if sub.is_dir() and not sub.is_symlink():
            suspects += sorted(sub.iterdir())
    for p in suspects:
        if p.is_symlink():
            raise InputError(
                f"{p} is a symlink; {folder} may hold only its own files "
                "(refusing to delete or replace anything through it)"
            )


def file_in(folder: Path, rel: object, *, sub: str, listed_in: str) -> Path:
    """``folder/sub/NAME`` for a recorded path ``rel`` = ``"sub/NAME"``; InputError otherwise.

    A path read from a file (a manifest) must not lead out of its folder (``../x``, ``/x``).
    """
    parts = str(rel).split("/")
    if len(parts) != 2 or parts[0] != sub or parts[1] in ("", ".", "..") or "\\" in parts[1]:
        raise InputError(f"{listed_in}: entry {str(rel)[:80]!r} is not a file in {sub}/")
    return folder / sub / parts[1]


class StagedOutputs:
    """Stage files in ``out_dir``; :meth:`commit` publishes them all, or an error none.

    Parameters
    ----------
    out_dir : path
        Output folder (created if missing; removed again on failure if it is then empty).
    overwrite : bool
        Whether a file that exists already may be replaced (otherwise :meth:`commit` and
        the ``write_*`` methods raise InputError before replacing anything).
    """

    def __init__(self, out_dir: str | os.PathLike[str], *, overwrite: bool = False):
        self.dir = check_output_dir(out_dir)
        self.overwrite = overwrite
        self._created = not self.dir.exists()
        self._staged: dict[Path, str] = {}
        self.committed: list[Path] = []

    # -- context manager
    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()

    # -- staging
    def _target(self, name: str) -> Path:
        target = self.dir / name
        if target.parent != self.dir:
            raise ValueError(f"output name {name!r} must be a plain file name")
        if target in self._staged:
            raise ValueError(f"output {name!r} is staged twice")
        if not self.overwrite and (target.exists() or target.is_symlink()):
            raise InputError(f"{target} exists (use --overwrite)")
        return target

    def write_with(self, name: str, write: Callable[[str], object]) -> Path:
        """Stage ``name`` by calling ``write(temporary_path)``; returns the final path."""
        target = self._target(name)
        self.dir.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.dir, prefix=f".{name}.", suffix=".tmp")
        os.close(fd)
        self._staged[target] = tmp
        write(tmp)
        return target

    def write_bytes(self, name: str, data: bytes) -> Path:
        def w(tmp: str) -> None:
            with open(tmp, "wb") as fh:
                fh.write(data)

        return self.write_with(name, w)

    def write_text(self, name: str, text: str) -> Path:
        return self.write_bytes(name, text.encode("utf-8"))

    def save_npy(self, name: str, array: NDArray[np.generic]) -> Path:
        def w(tmp: str) -> None:
            with open(tmp, "wb") as fh:
                np.save(fh, array)

        return self.write_with(name, w)

    # -- publishing
    def commit(self) -> list[Path]:
        """fsync and rename every staged file into place (umask permissions)."""
        if not self.overwrite:
            for target in self._staged:
                if target.exists() or target.is_symlink():
                    self.discard()
                    raise InputError(f"{target} exists (use --overwrite)")
        mode = 0o666 & ~_umask()
        try:
            for tmp in self._staged.values():
                with open(tmp, "rb") as fh:
                    os.fsync(fh.fileno())
                os.chmod(tmp, mode)
        except BaseException:
            self.discard()
            raise
        for target, tmp in list(self._staged.items()):
            os.replace(tmp, target)
            self.committed.append(target)
            del self._staged[target]
        return list(self.committed)

    def discard(self) -> None:
        """Remove every staged temporary file (and the folder if this run made it, empty)."""
        for tmp in self._staged.values():
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        self._staged.clear()
        if self._created:
            with contextlib.suppress(OSError):
                self.dir.rmdir()  # only succeeds when empty
