"""Phase functions from and to the water.toml ``phase = { model = ..., ... }`` inline table.

The models and keys are those of formats.md (``uwlab.water/1``)::

    { model = "isotropic" }
    { model = "hg", g = 0.9 }
    { model = "two-term-hg", g1 = 0.95, g2 = -0.3, alpha = 0.9 }
    { model = "fournier-forand", n = 1.10, mu = 3.5835 }
    { model = "fournier-forand", backscatter_fraction = 0.0183 }   # mu = 3.5835, or give mu
    { model = "petzold" }
    { model = "tabulated", angles_deg = [...], values = [...] }    # interpolation = "linear"
                                                                   # optional (default loglog)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from uwlab.errors import ConfigError
from uwlab.io.config_reader import fmt_value
from uwlab.io.limits import MAX_MAGNITUDE, as_float
from uwlab.optics.phase import (
    FournierForand,
    HenyeyGreenstein,
    Isotropic,
    Petzold,
    PhaseFunction,
    Tabulated,
    TwoTermHG,
)

#: model name -> (required keys, optional keys)
PHASE_MODELS: dict[str, tuple[frozenset[str], frozenset[str]]] = {
    "isotropic": (frozenset(), frozenset()),
    "hg": (frozenset({"g"}), frozenset()),
    "two-term-hg": (frozenset({"g1", "g2", "alpha"}), frozenset()),
    "fournier-forand": (frozenset(), frozenset({"n", "mu", "backscatter_fraction"})),
    "petzold": (frozenset(), frozenset()),
    "tabulated": (frozenset({"angles_deg", "values"}), frozenset({"interpolation"})),
}


def _number(table: Mapping[str, Any], key: str, *, file: str | None, prefix: str) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(
            f"must be a number, got {fmt_value(value)}", file=file, key=f"{prefix}.{key}"
        )
    x = as_float(value)
    if not np.isfinite(x) or abs(x) > MAX_MAGNITUDE:
        raise ConfigError(
            f"must be finite, got {fmt_value(value)}", file=file, key=f"{prefix}.{key}"
        )
    return x


def _numbers(table: Mapping[str, Any], key: str, *, file: str | None, prefix: str) -> list[float]:
    value = table[key]
    if not isinstance(value, list | tuple) or any(
        isinstance(v, bool) or not isinstance(v, int | float) for v in value
    ):
        raise ConfigError(
            f"must be a list of numbers, got {fmt_value(value)}", file=file, key=f"{prefix}.{key}"
        )
    out = [as_float(v) for v in value]
    if not all(np.isfinite(x) and abs(x) <= MAX_MAGNITUDE for x in out):
        raise ConfigError(
            f"must be finite numbers, got {fmt_value(value)}", file=file, key=f"{prefix}.{key}"
        )
    return out


def _strip(e: ConfigError) -> str:
    """The message of ``e`` without its ``file: key:`` prefix."""
    text = str(e)
    where = (f"{e.file}: " if e.file is not None else "") + (
        f"{e.key}: " if e.key is not None else ""
    )
    return text[len(where) :] if text.startswith(where) else text


def phase_from_config(
    table: Mapping[str, Any], *, file: str | None = None, prefix: str = "phase"
) -> PhaseFunction:
    """Build a phase function from a water.toml ``phase`` inline table.

    Parameters
    ----------
    table : mapping
        The parsed inline table, e.g. ``{"model": "hg", "g": 0.9}``.
    file : str, optional
        File name used in error messages.
    prefix : str
        Key path of the table in its file (``"phase"``; ``"water.phase"`` for a water
        inline in a scene file), used in error messages.

    Returns
    -------
    PhaseFunction

    Raises
    ------
    ConfigError
        Unknown model, unknown or missing key, wrong type or out-of-range value; the
        message names the file, the key and the value.

    Examples
    --------
    >>> phase_from_config({"model": "hg", "g": 0.9})
    HenyeyGreenstein(g=0.9)
    """
    if not isinstance(table, Mapping):
        raise ConfigError(
            f'must be a table like {{ model = "hg", g = 0.9 }}, got {fmt_value(table)}',
            file=file,
            key=prefix,
        )
    if "model" not in table:
        raise ConfigError(
            f"missing key 'model' (one of {sorted(PHASE_MODELS)})", file=file, key=prefix
        )
    model = table["model"]
    if not isinstance(model, str) or model not in PHASE_MODELS:
        raise ConfigError(
            f"unknown model {fmt_value(model)} (one of {sorted(PHASE_MODELS)})",
            file=file,
            key=f"{prefix}.model",
        )
    required, optional = PHASE_MODELS[model]
    keys = set(table) - {"model"}
    unknown = keys - required - optional
    if unknown:
        raise ConfigError(
            f"unknown key(s) {sorted(unknown)} for model {model!r} "
            f"(allowed: {sorted(required | optional)})",
            file=file,
            key=f"{prefix}.{sorted(unknown)[0]}",
        )
    missing = required - keys
    if missing:
        raise ConfigError(
            f"missing key(s) {sorted(missing)} for model {model!r}",
            file=file,
            key=f"{prefix}.{sorted(missing)[0]}",
        )

    def num(key: str) -> float:
        return _number(table, key, file=file, prefix=prefix)

    try:
        if model == "isotropic":
            return Isotropic()
        if model == "hg":
            return HenyeyGreenstein(num("g"))
        if model == "two-term-hg":
            return TwoTermHG(num("g1"), num("g2"), num("alpha"))
        if model == "fournier-forand":
            if "backscatter_fraction" in keys:
                if "n" in keys:
                    raise ConfigError(
                        "give either n (with mu) or backscatter_fraction, not both",
                        file=file,
                        key=f"{prefix}.n",
                    )
                kw = {"mu": num("mu")} if "mu" in keys else {}
                return FournierForand.from_backscatter_fraction(num("backscatter_fraction"), **kw)
            if "n" not in keys or "mu" not in keys:
                raise ConfigError(
                    "model 'fournier-forand' needs n and mu, or backscatter_fraction",
                    file=file,
                    key=f"{prefix}.{'n' if 'n' not in keys else 'mu'}",
                )
            return FournierForand(num("n"), num("mu"))
        if model == "petzold":
            return Petzold()
        # tabulated
        interp = table.get("interpolation", "loglog")
        return Tabulated(
            _numbers(table, "angles_deg", file=file, prefix=prefix),
            _numbers(table, "values", file=file, prefix=prefix),
            interpolation=interp,
        )
    except ConfigError as e:
        if e.file is not None:
            raise
        key = e.key or prefix
        if key.startswith("phase."):
            key = prefix + key[len("phase") :]
        raise ConfigError(_strip(e), file=file, key=key) from e


def phase_to_config(phase: PhaseFunction) -> dict[str, Any]:
    """The water.toml ``phase`` inline table of ``phase`` (inverse of :func:`phase_from_config`).

    Examples
    --------
    >>> phase_to_config(HenyeyGreenstein(0.8))
    {'model': 'hg', 'g': 0.8}
    """
    if phase.model not in PHASE_MODELS:
        raise ConfigError(f"{type(phase).__name__} has no water.toml form", key="phase.model")
    return {"model": phase.model, **phase.params()}
