"""Bounds on what uwlab accepts from files, checked before anything is allocated.

Every loader goes through these checks, so a hostile or broken file is a one-line
:class:`~uwlab.errors.ConfigError` (or :class:`~uwlab.errors.InputError` for image files)
and exit status 2, never a traceback, a runaway allocation or a file written:

- config files (TOML): at most :data:`MAX_CONFIG_BYTES`, no NUL or other control bytes
  (binary files), valid UTF-8, tables and arrays nested at most :data:`MAX_NESTING` deep;
- numbers: finite, representable as a float (a 400-digit integer is refused, not
  overflowed) and at most :data:`MAX_MAGNITUDE` in size unless a key says otherwise;
- images (camera, textures, depth maps, flat fields): at most :data:`MAX_IMAGE_PIXELS`
  pixels and :data:`MAX_IMAGE_SIDE` per side, read from the file header before the pixels;
- session plans: at most :data:`MAX_FRAMES` frames, counted before the frames are built.

The limits are documented in docs/reference/config-files.md and
docs/explanation/reliability.md.

Examples
--------
>>> check_image_shape(480, 640, what="camera")
>>> check_image_shape(30000, 30000, what="camera")
Traceback (most recent call last):
...
uwlab.errors.InputError: camera: 30000 x 30000 = 900 MP exceeds the maximum of 100 MP
"""

from __future__ import annotations

import math
import os
import struct
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from uwlab.errors import ConfigError, InputError

__all__ = [
    "MAX_CONFIG_BYTES",
    "MAX_FRAMES",
    "MAX_IMAGE_PIXELS",
    "MAX_IMAGE_SIDE",
    "MAX_MAGNITUDE",
    "MAX_NESTING",
    "as_float",
    "check_frame_count",
    "check_image_file",
    "check_image_shape",
    "check_nesting",
    "image_file_shape",
    "load_toml_file",
    "parse_toml_bytes",
]

#: largest image (camera, texture, depth map, flat field) in pixels: 100 MP
MAX_IMAGE_PIXELS = 100_000_000
#: longest image side in pixels
MAX_IMAGE_SIDE = 100_000
#: largest config file (TOML) in bytes
MAX_CONFIG_BYTES = 4 * 1024 * 1024
#: deepest nesting of tables and arrays in a config file
MAX_NESTING = 32
#: most frames a capture plan may expand to
MAX_FRAMES = 100_000
#: largest magnitude of any number in a config file (keys may have tighter ranges)
MAX_MAGNITUDE = 1e12

_CONTROL = frozenset(range(0x20)) - {0x09, 0x0A, 0x0D}


def parse_toml_bytes(data: bytes, *, file: str | None = None) -> dict[str, Any]:
    """Parse TOML ``data`` with the bounds above; every defect is a ConfigError.

    Raises
    ------
    ConfigError
        Too large, binary (NUL or control bytes), invalid UTF-8, invalid TOML, or nested
        deeper than :data:`MAX_NESTING`.
    """
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(
            f"file is {len(data)} bytes, more than the {MAX_CONFIG_BYTES} a config file may be",
            file=file,
        )
    bad = next((i for i, b in enumerate(data) if b in _CONTROL or b == 0x7F), None)
    if bad is not None:
        line = data.count(b"\n", 0, bad) + 1
        raise ConfigError(
            f"not a text file: control byte 0x{data[bad]:02x} at byte {bad} (line {line})",
            file=file,
        )
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ConfigError(
            f"not valid UTF-8: byte 0x{data[exc.start]:02x} at byte {exc.start} (line {line})",
            file=file,
        ) from None
    _check_text_nesting(text, file=file)
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=file) from None
    except ValueError as exc:  # an integer of more than 4300 digits
        raise ConfigError(f"not valid TOML: {str(exc)[:80]}", file=file) from None
    except RecursionError:  # pragma: no cover - the text check stops this first
        raise ConfigError(f"nested deeper than {MAX_NESTING} levels", file=file) from None
    check_nesting(table, file=file)
    return table


def load_toml_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and parse a TOML file with the bounds of :func:`parse_toml_bytes`.

    The size is checked before the file is read; a folder, a device or a missing file is a
    ConfigError too.
    """
    p = Path(path)
    try:
        if not p.is_file():
            raise ConfigError("file not found (or not a regular file)", file=str(p))
        size = p.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise ConfigError(
                f"file is {size} bytes, more than the {MAX_CONFIG_BYTES} a config file may be",
                file=str(p),
            )
        with p.open("rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror or exc}", file=str(p)) from None
    return parse_toml_bytes(data, file=str(p))


def _check_text_nesting(text: str, *, file: str | None) -> None:
    """Bracket depth of the TOML text outside strings and comments (before parsing).

    :mod:`tomllib` parses arrays and inline tables recursively; a few thousand ``[`` would
    end in a RecursionError. This scan is conservative (it counts ``[`` of headers too,
    which never nest deeper than 2).
    """
    depth = 0
    i, n = 0, len(text)
    while i < n:
        ch = text[i]
        if ch == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        if ch in "\"'":
            triple = text.startswith(ch * 3, i)
            quote = ch * 3 if triple else ch
            j = i + len(quote)
            while j < n:
                if ch == '"' and text[j] == "\\":
                    j += 2
                    continue
                if text.startswith(quote, j):
                    break
                if not triple and text[j] == "\n":
                    break
                j += 1
            i = j + len(quote)
            continue
        if ch in "[{":
            depth += 1
            if depth > MAX_NESTING:
                line = text.count("\n", 0, i) + 1
                raise ConfigError(
                    f"arrays or tables nested deeper than {MAX_NESTING} levels (line {line})",
                    file=file,
                )
        elif ch in "]}":
            depth = max(0, depth - 1)
        i += 1


def check_nesting(obj: Any, *, file: str | None = None, limit: int = MAX_NESTING) -> None:
    """Raise ConfigError if lists/dicts in ``obj`` nest deeper than ``limit`` (iterative)."""
    stack: list[tuple[Any, int]] = [(obj, 0)]
    while stack:
        item, depth = stack.pop()
        if depth > limit:
            raise ConfigError(f"arrays or tables nested deeper than {limit} levels", file=file)
        children: Iterable[Any]
        if isinstance(item, dict):
            children = item.values()
        elif isinstance(item, list | tuple):
            children = item
        else:
            continue
        stack.extend((c, depth + 1) for c in children)


def as_float(value: Any) -> float:
    """``float(value)`` for an int or float, ConfigError-free: raises OverflowError as ValueError.

    Returns ``inf`` for an integer too large for a float (callers that check finiteness
    then report it as not finite), so ``float(10**400)`` never escapes as OverflowError.
    """
    try:
        return float(value)
    except OverflowError:
        return -math.inf if value < 0 else math.inf


def check_image_shape(
    height: int, width: int, *, what: str, file: str | None = None, config: bool = False
) -> None:
    """Refuse an image larger than :data:`MAX_IMAGE_PIXELS` or :data:`MAX_IMAGE_SIDE`.

    Raises InputError (ConfigError with ``config=True``), both exit status 2.
    """
    h, w = int(height), int(width)
    problem = None
    if h > MAX_IMAGE_SIDE or w > MAX_IMAGE_SIDE:
        problem = f"{w} x {h} pixels: a side exceeds the maximum of {MAX_IMAGE_SIDE}"
    elif h * w > MAX_IMAGE_PIXELS:
        problem = (
            f"{w} x {h} = {h * w / 1e6:.0f} MP exceeds the maximum of "
            f"{MAX_IMAGE_PIXELS // 1_000_000} MP"
        )
    if problem is None:
        return
    if config:
        raise ConfigError(problem, file=file)
    where = f"{file}: " if file else ""
    raise InputError(f"{where}{what}: {problem}")


def image_file_shape(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """(height, width) from the header of a PNG, NPY or TIFF file, without reading pixels.

    Returns None for other file types and for headers it cannot read (the reader proper then
    reports the defect).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    try:
        if suffix == ".png":
            with p.open("rb") as fh:
                head = fh.read(24)
            if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
                return None
            w, h = struct.unpack(">II", head[16:24])
            return int(h), int(w)
        if suffix == ".npy":
            import numpy as np

            with p.open("rb") as fh:
                version = np.lib.format.read_magic(fh)
                if version == (1, 0):
                    shape, _, _ = np.lib.format.read_array_header_1_0(fh)
                elif version == (2, 0):
                    shape, _, _ = np.lib.format.read_array_header_2_0(fh)
                else:
                    return None
            if len(shape) < 2:
                return (1, int(shape[0])) if shape else None
            if len(shape) > 3:
                return None
            return int(shape[0]), int(shape[1])
        if suffix in (".tif", ".tiff"):
            import tifffile

            with tifffile.TiffFile(p) as tf:
                if not tf.pages:
                    return None
                page = tf.pages[0]
                shp = getattr(page, "shape", None)
                if not shp or len(shp) < 2:
                    return None
                if len(shp) == 3 and shp[0] in (3, 4) and shp[2] not in (1, 3, 4):
                    return int(shp[1]), int(shp[2])  # planar
                return int(shp[0]), int(shp[1])
    except Exception:  # an unreadable header: the reader proper reports it
        return None
    return None


def check_image_file(path: str | os.PathLike[str], *, what: str = "image") -> None:
    """Refuse an image file whose header announces more than :data:`MAX_IMAGE_PIXELS`."""
    shape = image_file_shape(path)
    if shape is not None:
        check_image_shape(shape[0], shape[1], what=what, file=str(path))


def check_frame_count(count: int, *, file: str | None = None, key: str | None = None) -> None:
    """Refuse a plan that expands to more than :data:`MAX_FRAMES` frames (checked early)."""
    if count > MAX_FRAMES:
        raise ConfigError(
            f"plan expands to {count} frames or more (limit {MAX_FRAMES})", file=file, key=key
        )
