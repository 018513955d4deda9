"""The output files of a restore batch: names, ownership, and when an image is finished.

Per image ``<stem>`` the outputs in ``out_dir`` are ``<stem>.albedo.npy|.tif``,
``<stem>.preview.png``, ``<stem>.albedo_std.npy`` (with draws) and the sidecar
``<stem>.json``. The sidecar is what makes the files *ours*: it is written (status
``"started"``) before the images are renamed into place and again (``"ok"``) after, and it
records the :func:`fingerprint` of the options that made them. So

- a file at an output name without a sidecar of ours was made by someone else: it is never
  replaced without ``overwrite`` (:func:`check_outputs`, before anything is written);
- an image counts as finished only when its sidecar says ``"ok"`` *with the same
  fingerprint* (:func:`finished`): a rerun with another method, other options, another
  rig or water file, geometry, capture sidecar (exposure, gain, board pose) or board
  file redoes it;
- two inputs with the same stem would share their outputs: an error naming both.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from uwlab.errors import InputError
from uwlab.io.jsonsafe import to_jsonable
from uwlab.restore.geometry import image_stem

__all__ = ["SIDECAR_SCHEMA", "check_outputs", "fingerprint", "finished", "outputs_of"]

SIDECAR_SCHEMA = "uwlab.restore-result/1"


def outputs_of(image: str | Path, out_dir: str | Path, output_format: str) -> dict[str, Path]:
    """Output paths of one image."""
    stem = image_stem(image)
    out = Path(out_dir)
    ext = "npy" if output_format == "npy" else "tif"
    return {
        "albedo": out / f"{stem}.albedo.{ext}",
        "preview": out / f"{stem}.preview.png",
        "std": out / f"{stem}.albedo_std.npy",
        "compare": out / f"{stem}.compare.png",
        "sidecar": out / f"{stem}.json",
    }


def file_digest(path: str) -> str | None:
    """SHA-256 of a file's bytes, or None when it cannot be read."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def fingerprint(
    *,
    method: str,
    options: dict[str, Any],
    draws: int,
    seed: int,
    output_format: str,
    rig: str,
    water: str,
    geometry: str | None,
    frame: str | Path | None = None,
    board: str | Path | None = None,
) -> str:
    """SHA-256 of everything that decides an image's outputs (options and input files).

    ``frame`` is the image's capture sidecar (exposure, analogue gain, board pose) and
    ``board`` the board file of a ``--poses`` session; each enters only when given, so
    the fingerprint of a run without them is what it always was.
    """
    record = {
        "method": method,
        "options": to_jsonable(options),
        "draws": draws,
        "seed": seed if draws else None,
        "format": output_format,
        "rig": file_digest(rig),
        "water": file_digest(water),
        "geometry": None if geometry is None else file_digest(geometry) or geometry,
    }
    for key, path in (("frame", frame), ("board", board)):
        if path is not None:
            record[key] = file_digest(str(path)) or str(path)
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()


def read_sidecar(path: Path) -> dict[str, Any] | None:
    """The sidecar if it is one of ours, else None (missing, unreadable, another schema)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("schema") != SIDECAR_SCHEMA:
        return None
    return data


def finished(paths: dict[str, Path], fp: str) -> bool:
    """Whether the image's outputs are complete and were made with fingerprint ``fp``."""
    side = read_sidecar(paths["sidecar"])
    return (
        side is not None
        and side.get("status") == "ok"
        and side.get("fingerprint") == fp
        and paths["albedo"].is_file()
    )


def check_outputs(
    images: Sequence[str], out_dir: str | Path, output_format: str, *, overwrite: bool
) -> None:
    """Refuse a batch that would write over files it did not make, or mix two inputs.

    Raises
    ------
    InputError
        Two inputs with the same stem (``a/IMG_1.png`` and ``b/IMG_1.png``); an output
        name taken by a file that no sidecar of ours accounts for (without ``overwrite``);
        ``out_dir`` is a file.
    """
    seen: dict[str, str] = {}
    for im in images:
        stem = image_stem(im)
        if stem in seen and Path(seen[stem]).resolve() != Path(im).resolve():
            raise InputError(
                f"{seen[stem]} and {im} have the same name {stem!r}: their outputs would "
                "collide; rename one or restore them into different --out folders"
            )
        seen[stem] = im
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a directory")
    if overwrite or not out.is_dir():
        return
    for im in images:
        paths = outputs_of(im, out, output_format)
        ours = read_sidecar(paths["sidecar"]) is not None
        for p in paths.values():
            if (p.exists() or p.is_symlink()) and not ours:
                raise InputError(
                    f"{p} exists and was not written by uwlab restore (use --overwrite)"
                )
