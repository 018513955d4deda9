"""water.toml (``uwlab.water/1``): load and write the water (coefficients and phase function).

The loaders validate before they build (see :mod:`uwlab.io.config_reader`); a preset name is
resolved by :func:`uwlab.optics.jerlov.water_from_preset`, a phase table by
:func:`uwlab.optics.config.phase_from_config`. The writers emit explicit coefficients, never a
preset name, which :func:`load_water` reads back to an equal :class:`~uwlab.optics.water.Water`.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import ConfigError
from uwlab.io.config_reader import Source, TableReader, fmt_value, rekey, table_source
from uwlab.io.toml import write_toml
from uwlab.optics.config import phase_from_config, phase_to_config
from uwlab.optics.jerlov import water_from_preset
from uwlab.optics.phase import PhaseFunction
from uwlab.optics.water import Water

__all__ = [
    "WATER_SCHEMA",
    "dump_water",
    "load_water",
    "load_water_file",
    "read_water_table",
    "water_to_table",
]

WATER_SCHEMA = "uwlab.water/1"


def _phase(r: TableReader, k: str) -> PhaseFunction:
    """The ``phase`` inline table (models and checks of :mod:`uwlab.optics.config`)."""
    table = r.raw(k)
    try:
        return phase_from_config(table, file=r.file, prefix=r.key(k))
    except ConfigError as exc:
        if exc.file is None and r.file is not None:
            raise rekey(exc, file=r.file, prefix="") from exc
        raise


def _channel_names(wavelengths: NDArray[np.float64]) -> tuple[str, ...]:
    return tuple(f"{w:g}nm" for w in wavelengths)


def read_water_table(
    r: TableReader, *, schema_required: bool
) -> tuple[Water, dict[str, Any] | None]:
    r.schema(WATER_SCHEMA, required=schema_required)
    r.string("description", None)
    if r.has("channels") and r.has("wavelengths_nm"):
        raise r.error("wavelengths_nm", "give either channels or wavelengths_nm, not both")
    channels = r.strings("channels", None)
    wavelengths = r.vector("wavelengths_nm", None, lo=0.0, lo_open=True)
    posterior = r.raw("posterior", None)
    if posterior is not None and not isinstance(posterior, Mapping):
        raise r.error("posterior", f"must be a table, got {fmt_value(posterior)}")
    preset = r.string("preset", None)
    water: Water
    if preset is not None:
        for k in ("absorption", "scattering"):
            if r.has(k):
                raise r.error(k, f"give either preset ({preset!r}) or absorption/scattering")
        phase = _phase(r, "phase") if r.has("phase") else None
        r.finish()
        kwargs: dict[str, Any] = {"phase": phase}
        if channels is not None:
            kwargs["channels"] = tuple(channels)
        if wavelengths is not None:
            kwargs["wavelengths_nm"] = wavelengths
        try:
            water = water_from_preset(preset, **kwargs)
        except ConfigError as exc:
            if exc.key is None:
                raise rekey(exc, file=r.file, prefix=r.key("preset")) from exc
            raise rekey(exc, file=r.file, prefix=r.prefix) from exc
        return water, None if posterior is None else dict(posterior)
    absorption = r.vector("absorption", lo=0.0)
    scattering = r.vector("scattering", lo=0.0, length=absorption.size)
    phase = _phase(r, "phase")
    r.finish()
    if channels is not None:
        names = tuple(channels)
        if len(names) != absorption.size:
            raise r.error(
                "channels", f"has {len(names)} names but absorption has {absorption.size} values"
            )
    elif wavelengths is not None:
        if wavelengths.size != absorption.size:
            raise r.error(
                "wavelengths_nm",
                f"has {wavelengths.size} values but absorption has {absorption.size}",
            )
        names = _channel_names(wavelengths)
    elif absorption.size == 3:
        names = ("R", "G", "B")
    else:
        raise r.error(None, f"give channels or wavelengths_nm for {absorption.size} channels")
    try:
        water = Water(absorption, scattering, phase, names)
    except ConfigError as exc:  # pragma: no cover - validated above
        raise rekey(exc, file=r.file, prefix=r.prefix) from exc
    return water, None if posterior is None else dict(posterior)


def load_water(source: Source, *, file: str | os.PathLike[str] | None = None) -> Water:
    """Load water.toml (``uwlab.water/1``): coefficients and phase function, or a preset.

    Parameters
    ----------
    source : path or mapping
        A water.toml file or a parsed table (then ``schema`` may be omitted).
    file : path, optional
        File name for messages when ``source`` is a table.

    Returns
    -------
    Water
        A ``[posterior]`` table (fitted water files) is accepted and dropped; use
        :func:`load_water_file` to get it.
    """
    table, name, _ = table_source(source, file)
    water, _post = read_water_table(
        TableReader(table, file=name), schema_required=not isinstance(source, Mapping)
    )
    return water


def load_water_file(
    source: Source, *, file: str | os.PathLike[str] | None = None
) -> tuple[Water, dict[str, Any] | None]:
    """Like :func:`load_water`, also returning the ``[posterior]`` table (or None).

    The posterior table of a fitted water file (``uwlab calibrate water``) is returned as
    parsed, a plain nested dict.
    """
    table, name, _ = table_source(source, file)
    return read_water_table(
        TableReader(table, file=name), schema_required=not isinstance(source, Mapping)
    )


def water_to_table(
    water: Water, *, posterior: Mapping[str, Any] | None = None, schema: bool = True
) -> dict[str, Any]:
    """The water as a water.toml table (explicit coefficients, never a preset name)."""
    out: dict[str, Any] = {"schema": WATER_SCHEMA} if schema else {}
    wl = [re.fullmatch(r"([0-9.eE+-]+)nm", c) for c in water.channels]
    if all(m is not None for m in wl):
        out["wavelengths_nm"] = [float(m.group(1)) for m in wl if m is not None]
    else:
        out["channels"] = list(water.channels)
    out["absorption"] = water.absorption.tolist()
    out["scattering"] = water.scattering.tolist()
    out["phase"] = {
        k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
        for k, v in phase_to_config(water.phase).items()
    }
    if posterior is not None:
        out["posterior"] = dict(posterior)
    return out


def dump_water(
    water: Water, path: str | os.PathLike[str], *, posterior: Mapping[str, Any] | None = None
) -> Path:
    """Write the water (and an optional ``[posterior]`` table) as water.toml, atomically."""
    p = Path(path)
    write_toml(p, water_to_table(water, posterior=posterior))
    return p
