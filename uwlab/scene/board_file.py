"""The ``uwlab.board/1`` file: read and validate a board table (docs/reference/board-file.md).

The board itself (geometry, albedo classes, texture) is :class:`uwlab.scene.board.Board`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from uwlab.errors import ConfigError
from uwlab.io.config_reader import fmt_value, is_number
from uwlab.io.limits import as_float
from uwlab.io.toml import read_toml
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

#: most squares along either side of a board
MAX_SQUARES = 200
#: longest square side [m]
MAX_SQUARE_M = 10.0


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
        raise ConfigError(
            f'must be "{SCHEMA}", got {fmt_value(data["schema"])}', file=f, key="schema"
        )
    if data["type"] != "charuco":
        raise ConfigError(
            f'only "charuco" boards are supported, got {fmt_value(data["type"])}',
            file=f,
            key="type",
        )
    sq = data["squares"]
    if (
        not isinstance(sq, list)
        or len(sq) != 2
        or not all(isinstance(s, int) and not isinstance(s, bool) for s in sq)
    ):
        raise ConfigError(
            f"must be [squaresX, squaresY] (integers), got {fmt_value(sq)}", file=f, key="squares"
        )
    if not all(2 <= s <= MAX_SQUARES for s in sq):
        raise ConfigError(
            f"must be two integers in 2..{MAX_SQUARES}, got {fmt_value(sq)}", file=f, key="squares"
        )
    for key in ("square_m", "marker_m"):
        val = data[key]
        if is_number(val) and not (0 < as_float(val) <= MAX_SQUARE_M):
            raise ConfigError(
                f"must be a length in (0, {MAX_SQUARE_M:g}] m, got {fmt_value(val)}",
                file=f,
                key=key,
            )
    for key in ("albedo_white", "albedo_black"):
        val = data[key]
        if not isinstance(val, list) or not all(
            is_number(v) and math.isfinite(as_float(v)) for v in val
        ):
            raise ConfigError(
                f"must be a list of finite numbers (one per channel), got {fmt_value(val)}",
                file=f,
                key=key,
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
        Also a missing, binary, non-UTF-8 or too deeply nested file (:mod:`uwlab.io.limits`).
    """
    p = Path(path)
    return board_from_dict(read_toml(p), source=str(p))
