"""The ``uwlab.board/1`` file: read and validate a board table (docs/reference/board-file.md).

The board itself (geometry, albedo classes, texture) is :class:`uwlab.scene.board.Board`.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from uwlab.errors import ConfigError
from uwlab.scene.board import SCHEMA, Board

__all__ = ["board_from_dict", "load_board"]

_KEYS_REQUIRED = (
    "schema",
    "type",
    "squares",
    "square_m",
    "marker_m",
    "dictionary",
    "albedo_white",
    "albedo_black",
)
_KEYS_OPTIONAL = ("legacy_pattern",)


def board_from_dict(data: dict[str, Any], *, source: str | None = None) -> Board:
    """A :class:`Board` from a parsed ``uwlab.board/1`` table (validated, errors name keys)."""
    f = source
    if not isinstance(data, dict):
        raise ConfigError("must be a TOML table", file=f)
    unknown = sorted(set(data) - set(_KEYS_REQUIRED) - set(_KEYS_OPTIONAL))
    if unknown:
        raise ConfigError(
            f"unknown key (allowed: {', '.join(_KEYS_REQUIRED + _KEYS_OPTIONAL)})",
            file=f,
            key=unknown[0],
        )
    missing = [k for k in _KEYS_REQUIRED if k not in data]
    if missing:
        raise ConfigError("missing key", file=f, key=missing[0])
    if data["schema"] != SCHEMA:
        raise ConfigError(f'must be "{SCHEMA}", got {data["schema"]!r}', file=f, key="schema")
    if data["type"] != "charuco":
        raise ConfigError(
            f'only "charuco" boards are supported, got {data["type"]!r}', file=f, key="type"
        )
    sq = data["squares"]
    if (
        not isinstance(sq, list)
        or len(sq) != 2
        or not all(isinstance(s, int) and not isinstance(s, bool) for s in sq)
    ):
        raise ConfigError(
            f"must be [squaresX, squaresY] (integers), got {sq!r}", file=f, key="squares"
        )
    for key in ("albedo_white", "albedo_black"):
        val = data[key]
        if not isinstance(val, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in val
        ):
            raise ConfigError(
                f"must be a list of numbers (one per channel), got {val!r}", file=f, key=key
            )
    return Board(
        squares=(sq[0], sq[1]),
        square_m=data["square_m"],
        marker_m=data["marker_m"],
        dictionary=data["dictionary"],
        legacy_pattern=data.get("legacy_pattern", False),
        albedo_white=tuple(data["albedo_white"]),
        albedo_black=tuple(data["albedo_black"]),
        source=source,
    )


def load_board(path: str | Path) -> Board:
    """Read and validate a ``uwlab.board/1`` file.

    Raises
    ------
    ConfigError
        Unknown or missing key, wrong type or range (names file, key and value).
    FileNotFoundError
        No such file.
    """
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", file=str(p)) from None
    return board_from_dict(data, source=str(p))
