"""The TOML reader and writer of uwlab's files (rig.toml, water.toml, scene.toml, ...).

:func:`read_toml` parses a file with :mod:`tomllib` and turns syntax errors into
:class:`~uwlab.errors.ConfigError` naming the file; :func:`dumps_toml` writes the subset of
TOML the uwlab files use, floats with :func:`repr` so they read back bit-exact;
:func:`write_toml` writes it atomically. The validating reader of tables is
:mod:`uwlab.io.config_reader`.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from uwlab.errors import ConfigError
from uwlab.io.atomic import write_atomic

__all__ = ["dumps_toml", "read_toml", "write_toml"]


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a TOML file; syntax errors become :class:`ConfigError` naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError("file not found", file=str(p))
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=str(p)) from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not valid UTF-8 TOML: {exc}", file=str(p)) from exc


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k, ensure_ascii=False)


def _toml_value(value: Any) -> str:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, os.PathLike):
        return json.dumps(os.fspath(value), ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        inner = ", ".join(
            f"{_toml_key(str(k))} = {_toml_value(v)}" for k, v in value.items() if v is not None
        )
        return "{ " + inner + " }" if inner else "{}"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def _is_table_list(value: Any) -> bool:
    return (
        isinstance(value, list | tuple)
        and bool(value)
        and all(isinstance(v, Mapping) for v in value)
    )


def _has_nested(table: Mapping[str, Any]) -> bool:
    return any(isinstance(v, Mapping) or _is_table_list(v) for v in table.values())


def _inline(k: str, v: Mapping[str, Any]) -> bool:
    """Write a table inline: no nested tables and a short line."""
    return not _has_nested(v) and len(f"{k} = {_toml_value(v)}") <= 100


def _emit(table: Mapping[str, Any], path: list[str], lines: list[str]) -> None:
    subs: list[tuple[str, Any]] = []
    for k, v in table.items():
        if v is None:
            continue
        if (isinstance(v, Mapping) and not _inline(k, v)) or _is_table_list(v):
            subs.append((k, v))
        else:
            lines.append(f"{_toml_key(str(k))} = {_toml_value(v)}")
    for k, v in subs:
        name = ".".join(_toml_key(p) for p in [*path, str(k)])
        if isinstance(v, Mapping):
            direct = [
                x
                for kk, x in v.items()
                if x is not None
                and not _is_table_list(x)
                and not (isinstance(x, Mapping) and not _inline(kk, x))
            ]
            if direct or not v:  # a table holding only sub-tables needs no header
                lines.append("")
                lines.append(f"[{name}]")
            _emit(v, [*path, str(k)], lines)
        else:
            for item in v:
                lines.append("")
                lines.append(f"[[{name}]]")
                _emit(item, [*path, str(k)], lines)


def dumps_toml(table: Mapping[str, Any]) -> str:
    """Write a nested mapping as TOML (the subset the uwlab files use).

    A mapping without nested tables whose line fits in 100 characters is written as an
    inline table (``phase = { model = "hg", g = 0.9 }``); other mappings become
    ``[sections]`` and lists of mappings ``[[arrays of tables]]``. ``None`` values are
    left out. Floats are written with :func:`repr`, so they read back bit-exact.

    Examples
    --------
    >>> print(dumps_toml({"schema": "uwlab.x/1", "camera": {"width": 4, "fx": 2.5}}))
    schema = "uwlab.x/1"
    camera = { width = 4, fx = 2.5 }
    <BLANKLINE>
    >>> print(dumps_toml({"lights": [{"name": "a", "k": None}, {"name": "b"}]}))
    [[lights]]
    name = "a"
    <BLANKLINE>
    [[lights]]
    name = "b"
    <BLANKLINE>
    """
    lines: list[str] = []
    _emit(table, [], lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def write_toml(path: str | os.PathLike[str], table: Mapping[str, Any]) -> Path:
    """Write ``table`` as TOML (:func:`dumps_toml`) atomically; the folder is created."""
    return write_atomic(path, dumps_toml(table))
