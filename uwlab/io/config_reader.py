"""Validating reader of parsed TOML tables: typed getters that name the file and dotted key.

Every uwlab loader (rig, water, scene, board, plan) validates before it builds anything: an
unknown key, a missing key, a wrong type, a non-finite number, a vector of the wrong length or
a value out of range raises :class:`~uwlab.errors.ConfigError` whose message names the file,
the dotted key (for example ``lights[1].profile.cutoff_deg``) and the bad value.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from uwlab.errors import ConfigError
from uwlab.io.toml import read_toml

__all__ = [
    "Source",
    "TableReader",
    "fmt_value",
    "is_number",
    "rekey",
    "table_source",
    "type_name",
]

_MISSING: Any = object()

Source = str | os.PathLike[str] | Mapping[str, Any]


def fmt_value(value: Any) -> str:
    """Short repr of a bad value for messages."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "array"
    if isinstance(value, Mapping):
        return "table"
    return type(value).__name__


def is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


class TableReader:
    """A TOML table being validated: typed getters that name file and dotted key."""

    def __init__(self, table: Mapping[str, Any], *, file: str | None, prefix: str = ""):
        if not isinstance(table, Mapping):
            raise ConfigError(
                f"must be a table, got {type_name(table)} {fmt_value(table)}",
                file=file,
                key=prefix or None,
            )
        self.table = table
        self.file = file
        self.prefix = prefix
        self.used: set[str] = set()

    # -- helpers
    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def error(self, k: str | None, message: str) -> ConfigError:
        return ConfigError(message, file=self.file, key=self.key(k) if k else (self.prefix or None))

    def has(self, k: str) -> bool:
        return k in self.table

    def raw(self, k: str, default: Any = _MISSING) -> Any:
        self.used.add(k)
        if k not in self.table:
            if default is _MISSING:
                raise self.error(k, "missing required key")
            return default
        return self.table[k]

    def finish(self) -> None:
        unknown = [k for k in self.table if k not in self.used]
        if unknown:
            allowed = ", ".join(sorted(self.used))
            k = unknown[0]
            raise self.error(
                k, f"unknown key (value {fmt_value(self.table[k])}); allowed here: {allowed}"
            )

    # -- typed getters
    def number(
        self,
        k: str,
        default: Any = _MISSING,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        integer: bool = False,
    ) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        if integer:
            if not isinstance(value, int) or isinstance(value, bool):
                raise self.error(
                    k, f"must be an integer, got {type_name(value)} {fmt_value(value)}"
                )
        elif not is_number(value):
            raise self.error(k, f"must be a number, got {type_name(value)} {fmt_value(value)}")
        _check_range(self, k, float(value), value, lo=lo, hi=hi, lo_open=lo_open)
        return int(value) if integer else float(value)

    def vector(
        self,
        k: str,
        default: Any = _MISSING,
        *,
        length: int | tuple[int, ...] | None = None,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        min_length: int = 1,
    ) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        if not isinstance(value, list):
            raise self.error(
                k, f"must be an array of numbers, got {type_name(value)} {fmt_value(value)}"
            )
        for i, item in enumerate(value):
            if not is_number(item):
                raise self.error(
                    f"{k}[{i}]", f"must be a number, got {type_name(item)} {fmt_value(item)}"
                )
        lengths = (length,) if isinstance(length, int) else length
        if lengths is not None and len(value) not in lengths:
            want = ", ".join(str(n) for n in lengths[:-1])
            want = f"{want} or {lengths[-1]}" if want else str(lengths[-1])
            raise self.error(k, f"must have {want} elements, got {len(value)}: {fmt_value(value)}")
        if len(value) < min_length:
            raise self.error(k, f"must have at least {min_length} elements, got {fmt_value(value)}")
        arr = np.asarray(value, dtype=np.float64)
        for i, item in enumerate(value):
            _check_range(self, f"{k}[{i}]", float(item), item, lo=lo, hi=hi, lo_open=lo_open)
        return arr

    def string(
        self, k: str, default: Any = _MISSING, *, choices: tuple[str, ...] | None = None
    ) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        if not isinstance(value, str):
            raise self.error(k, f"must be a string, got {type_name(value)} {fmt_value(value)}")
        if choices is not None and value not in choices:
            raise self.error(k, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def strings(self, k: str, default: Any = _MISSING) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        if not isinstance(value, list) or not value:
            raise self.error(
                k,
                f"must be a non-empty array of strings, got {type_name(value)} {fmt_value(value)}",
            )
        for i, item in enumerate(value):
            if not isinstance(item, str):
                raise self.error(
                    f"{k}[{i}]", f"must be a string, got {type_name(item)} {fmt_value(item)}"
                )
        if len(set(value)) != len(value):
            raise self.error(k, f"names must be unique, got {fmt_value(value)}")
        return list(value)

    def boolean(self, k: str, default: Any = _MISSING) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        if not isinstance(value, bool):
            raise self.error(k, f"must be true or false, got {type_name(value)} {fmt_value(value)}")
        return value

    def sub(self, k: str, default: Any = _MISSING) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        return TableReader(value, file=self.file, prefix=self.key(k))

    def tables(self, k: str, default: Any = _MISSING) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        if not isinstance(value, list):
            raise self.error(
                k,
                f"must be an array of tables ([[{k}]]), got {type_name(value)} {fmt_value(value)}",
            )
        return [
            TableReader(item, file=self.file, prefix=f"{self.key(k)}[{i}]")
            for i, item in enumerate(value)
        ]

    def path(self, k: str, base: Path, default: Any = _MISSING) -> Any:
        value = self.string(k, default)
        if k not in self.table:
            return value
        p = Path(value)
        if not p.is_absolute():
            p = base / p
        if not p.is_file():
            raise self.error(k, f"file not found: {value!r} (looked for {p})")
        return p

    def schema(self, expected: str, *, required: bool = True) -> None:
        if not required and not self.has("schema"):
            self.used.add("schema")
            return
        value = self.string("schema")
        if value != expected:
            raise self.error("schema", f"must be {expected!r}, got {value!r}")


def _check_range(
    r: TableReader,
    k: str,
    x: float,
    shown: Any,
    *,
    lo: float | None,
    hi: float | None,
    lo_open: bool,
) -> None:
    if not math.isfinite(x):
        raise r.error(k, f"must be finite, got {fmt_value(shown)}")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise r.error(k, f"must be {'>' if lo_open else '>='} {lo:g}, got {fmt_value(shown)}")
    if hi is not None and x > hi:
        raise r.error(k, f"must be <= {hi:g}, got {fmt_value(shown)}")


def rekey(exc: ConfigError, *, file: str | None, prefix: str) -> ConfigError:
    """A lower-level ConfigError again, with the file and the full dotted key.

    ``prefix`` is where the table that failed sits (``water.phase``); a key of the lower
    level that repeats the prefix's last part (``phase.g``) is joined without repeating it.
    """
    message = str(exc)
    for part in (exc.file, exc.key):
        if part and message.startswith(f"{part}: "):
            message = message[len(part) + 2 :]
    key = exc.key
    if key is None:
        key = prefix or None
    elif prefix:
        parent, _, last = prefix.rpartition(".")
        if key.split(".", 1)[0] == last.split("[", 1)[0]:
            key = f"{parent}.{key}" if parent else key
        else:
            key = f"{prefix}.{key}"
    return ConfigError(message, file=exc.file or file, key=key)


def table_source(
    source: Source, file: str | os.PathLike[str] | None
) -> tuple[Mapping[str, Any], str | None, Path]:
    """The table, the file name for messages and the base directory for relative paths."""
    if isinstance(source, Mapping):
        name = None if file is None else str(file)
        base = Path(file).parent if file is not None else Path.cwd()
        return source, name, base
    p = Path(source)
    return read_toml(p), str(p), p.parent
