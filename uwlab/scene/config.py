"""TOML loaders and writers for rig.toml, water.toml and scene.toml (formats.md).

Every loader validates before it builds anything: an unknown key, a missing key, a wrong
type, a non-finite number, a vector of the wrong length or a value out of range raises
:class:`~uwlab.errors.ConfigError` whose message names the file, the dotted key (for
example ``lights[1].profile.cutoff_deg``) and the bad value. Impossible geometry (a plane
through the pinhole, a light on a plane or inside a depth-map surface, a plane whose front
side no light reaches) raises :class:`~uwlab.errors.GeometryError` naming file and key.

Units: files hold degrees and millimetres where formats.md says so; the objects built here
hold radians and metres (model.md).

The writers (:func:`dumps_toml`, :func:`dump_rig`, :func:`dump_water`, :func:`dump_scene`)
emit the *resolved* configuration, which the loaders read back to an equal object; commands
write it next to their outputs.

Examples
--------
>>> from uwlab.scene.config import load_scene
>>> scene = load_scene("calib/examples/tank/scene.toml")  # doctest: +SKIP
>>> scene.camera.shape, scene.water.n_channels  # doctest: +SKIP
((480, 640), 3)
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import ConfigError, GeometryError, InputError
from uwlab.io.arrays import read_depth, read_texture
from uwlab.optics.config import phase_from_config, phase_to_config
from uwlab.optics.phase import PhaseFunction
from uwlab.optics.water import Water
from uwlab.scene.camera import Camera
from uwlab.scene.lights import (
    CosinePowerProfile,
    IsotropicProfile,
    Light,
    Profile,
    SpotProfile,
    TabulatedProfile,
)
from uwlab.scene.scene import Rig, Scene
from uwlab.scene.surfaces import DepthMap, Plane, Surface
from uwlab.sensor.params import SensorParams

__all__ = [
    "RIG_SCHEMA",
    "SCENE_SCHEMA",
    "WATER_SCHEMA",
    "check_scene_geometry",
    "dump_rig",
    "dump_scene",
    "dump_water",
    "dumps_toml",
    "load_rig",
    "load_scene",
    "load_water",
    "load_water_file",
    "read_toml",
    "rig_to_table",
    "scene_to_table",
    "water_to_table",
]

RIG_SCHEMA = "uwlab.rig/1"
WATER_SCHEMA = "uwlab.water/1"
SCENE_SCHEMA = "uwlab.scene/1"

#: distance [m] below which a light counts as lying on a surface
GEOMETRY_TOL_M = 1e-6

BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")

_MISSING: Any = object()

Source = str | os.PathLike[str] | Mapping[str, Any]


# --------------------------------------------------------------------------- reading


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


def _fmt(value: Any) -> str:
    """Short repr of a bad value for messages."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _type_name(value: Any) -> str:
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


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


class _Reader:
    """A TOML table being validated: typed getters that name file and dotted key."""

    def __init__(self, table: Mapping[str, Any], *, file: str | None, prefix: str = ""):
        if not isinstance(table, Mapping):
            raise ConfigError(
                f"must be a table, got {_type_name(table)} {_fmt(table)}",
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
                k, f"unknown key (value {_fmt(self.table[k])}); allowed here: {allowed}"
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
                raise self.error(k, f"must be an integer, got {_type_name(value)} {_fmt(value)}")
        elif not _is_number(value):
            raise self.error(k, f"must be a number, got {_type_name(value)} {_fmt(value)}")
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
                k, f"must be an array of numbers, got {_type_name(value)} {_fmt(value)}"
            )
        for i, item in enumerate(value):
            if not _is_number(item):
                raise self.error(
                    f"{k}[{i}]", f"must be a number, got {_type_name(item)} {_fmt(item)}"
                )
        lengths = (length,) if isinstance(length, int) else length
        if lengths is not None and len(value) not in lengths:
            want = ", ".join(str(n) for n in lengths[:-1])
            want = f"{want} or {lengths[-1]}" if want else str(lengths[-1])
            raise self.error(k, f"must have {want} elements, got {len(value)}: {_fmt(value)}")
        if len(value) < min_length:
            raise self.error(k, f"must have at least {min_length} elements, got {_fmt(value)}")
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
            raise self.error(k, f"must be a string, got {_type_name(value)} {_fmt(value)}")
        if choices is not None and value not in choices:
            raise self.error(k, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def strings(self, k: str, default: Any = _MISSING) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        if not isinstance(value, list) or not value:
            raise self.error(
                k, f"must be a non-empty array of strings, got {_type_name(value)} {_fmt(value)}"
            )
        for i, item in enumerate(value):
            if not isinstance(item, str):
                raise self.error(
                    f"{k}[{i}]", f"must be a string, got {_type_name(item)} {_fmt(item)}"
                )
        if len(set(value)) != len(value):
            raise self.error(k, f"names must be unique, got {_fmt(value)}")
        return list(value)

    def boolean(self, k: str, default: Any = _MISSING) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        if not isinstance(value, bool):
            raise self.error(k, f"must be true or false, got {_type_name(value)} {_fmt(value)}")
        return value

    def sub(self, k: str, default: Any = _MISSING) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        return _Reader(value, file=self.file, prefix=self.key(k))

    def tables(self, k: str, default: Any = _MISSING) -> Any:
        value = self.raw(k, default)
        if k not in self.table:
            return value
        if not isinstance(value, list):
            raise self.error(
                k, f"must be an array of tables ([[{k}]]), got {_type_name(value)} {_fmt(value)}"
            )
        return [
            _Reader(item, file=self.file, prefix=f"{self.key(k)}[{i}]")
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
    r: _Reader,
    k: str,
    x: float,
    shown: Any,
    *,
    lo: float | None,
    hi: float | None,
    lo_open: bool,
) -> None:
    if not math.isfinite(x):
        raise r.error(k, f"must be finite, got {_fmt(shown)}")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise r.error(k, f"must be {'>' if lo_open else '>='} {lo:g}, got {_fmt(shown)}")
    if hi is not None and x > hi:
        raise r.error(k, f"must be <= {hi:g}, got {_fmt(shown)}")


def _rekey(exc: ConfigError, *, file: str | None, prefix: str) -> ConfigError:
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


def _file_of(
    source: Source, file: str | os.PathLike[str] | None
) -> tuple[Mapping[str, Any], str | None, Path]:
    """The table, the file name for messages and the base directory for relative paths."""
    if isinstance(source, Mapping):
        name = None if file is None else str(file)
        base = Path(file).parent if file is not None else Path.cwd()
        return source, name, base
    p = Path(source)
    return read_toml(p), str(p), p.parent


# --------------------------------------------------------------------------- rig


def _profile(r: _Reader) -> Profile:
    model = r.string("model", choices=("isotropic", "cosine", "spot", "tabulated"))
    prof: Profile
    if model == "isotropic":
        prof = IsotropicProfile()
    elif model == "cosine":
        prof = CosinePowerProfile(r.number("exponent", lo=0.0))
    elif model == "spot":
        beam = r.number("beam_deg", lo=0.0, hi=180.0)
        cutoff = r.number("cutoff_deg", lo=0.0, hi=180.0, lo_open=True)
        if beam > cutoff:
            raise r.error(
                "beam_deg", f"must be <= cutoff_deg ({cutoff:g}), got {_fmt(r.table['beam_deg'])}"
            )
        prof = SpotProfile(math.radians(beam), math.radians(cutoff))
    else:
        angles = r.vector("angles_deg", lo=0.0, hi=180.0, min_length=2)
        values = r.vector("relative", lo=0.0, length=len(angles))
        if np.any(np.diff(angles) <= 0):
            raise r.error("angles_deg", f"must increase strictly, got {_fmt(angles.tolist())}")
        prof = TabulatedProfile(tuple(np.radians(angles).tolist()), tuple(values.tolist()))
    r.finish()
    return prof


def _light(r: _Reader, index: int) -> Light:
    name = r.string("name", f"light{index}")
    position = r.vector("position", length=3)
    direction = r.vector("direction", length=3)
    if not np.linalg.norm(direction) > 0:
        raise r.error("direction", f"must be a non-zero vector, got {direction.tolist()}")
    intensity = r.vector("intensity", lo=0.0)
    profile = _profile(r.sub("profile"))
    r.finish()
    try:
        return Light(position, direction, intensity, profile, name)
    except ConfigError as exc:  # pragma: no cover - validated above
        raise _rekey(exc, file=r.file, prefix=r.prefix) from exc


def _camera(r: _Reader) -> Camera:
    width = r.number("width", integer=True, lo=1)
    height = r.number("height", integer=True, lo=1)
    fx = r.number("fx", lo=0.0, lo_open=True)
    fy = r.number("fy", lo=0.0, lo_open=True)
    cx = r.number("cx")
    cy = r.number("cy")
    dist = r.vector("dist", None, length=(4, 5, 8, 12, 14))
    r.finish()
    try:
        return Camera(
            width, height, fx, fy, cx, cy, tuple(dist.tolist()) if dist is not None else (0.0,) * 5
        )
    except ConfigError as exc:  # pragma: no cover - validated above
        raise _rekey(exc, file=r.file, prefix=r.prefix) from exc


def _sensor(r: _Reader, camera: Camera, base: Path) -> SensorParams:
    d = SensorParams()
    black = r.number("black_level", d.black_level, lo=0.0)
    white = r.number("white_level", d.white_level, lo=0.0, lo_open=True)
    if white <= black:
        raise r.error("white_level", f"must be > black_level ({black:g}), got {white:g}")
    gain = r.number("gain_e", d.gain_e, lo=0.0, lo_open=True)
    read_noise = r.number("read_noise_dn", d.read_noise_dn, lo=0.0)
    k = r.vector("k", None, lo=0.0, lo_open=True)
    exposure = r.number("exposure_s", d.exposure_s, lo=0.0, lo_open=True)
    bayer = r.string("bayer", None, choices=BAYER_PATTERNS)
    flat_path = r.path("flat_field", base, None)
    r.finish()
    flat = None
    if flat_path is not None:
        try:
            flat = read_texture(flat_path)
        except InputError as exc:
            raise r.error("flat_field", str(exc)) from exc
        if flat.shape[:2] != camera.shape:
            raise r.error(
                "flat_field",
                f"must be {camera.shape} like the camera image, got {flat.shape[:2]} "
                f"in {flat_path}",
            )
        if np.any(flat <= 0):
            raise r.error("flat_field", f"values must be > 0 ({flat_path})")
        if flat.shape[2] == 1:
            flat = flat[..., 0]
    return SensorParams(
        black_level=black,
        white_level=white,
        gain_e=gain,
        read_noise_dn=read_noise,
        k=k,
        exposure_s=exposure,
        bayer=bayer,
        flat=flat,
    )


def _rig(r: _Reader, base: Path, *, schema_required: bool) -> Rig:
    r.schema(RIG_SCHEMA, required=schema_required)
    r.string("description", None)
    camera = _camera(r.sub("camera"))
    sensor_r = r.sub("sensor", None)
    sensor = None if sensor_r is None else _sensor(sensor_r, camera, base)
    lights = [_light(lr, i) for i, lr in enumerate(r.tables("lights", []))]
    r.finish()
    names = [light.name for light in lights]
    for i, name in enumerate(names):
        if names.index(name) != i:
            raise r.error(f"lights[{i}].name", f"duplicate light name {name!r}")
    sizes = {light.intensity.size for light in lights}
    if len(sizes) > 1:
        i = next(i for i, li in enumerate(lights) if li.intensity.size != lights[0].intensity.size)
        raise r.error(
            f"lights[{i}].intensity",
            f"has {lights[i].intensity.size} channels, lights[0] has "
            f"{lights[0].intensity.size}: {lights[i].intensity.tolist()}",
        )
    if sensor is not None and sensor.k is not None and sizes and sensor.k.size not in sizes:
        raise r.error(
            "sensor.k",
            f"has {sensor.k.size} channels, the lights have {sizes.pop()}: {sensor.k.tolist()}",
        )
    return Rig(camera=camera, lights=lights, sensor=sensor)


def load_rig(source: Source, *, file: str | os.PathLike[str] | None = None) -> Rig:
    """Load a rig (camera, optional sensor, lights) from rig.toml (``uwlab.rig/1``).

    Parameters
    ----------
    source : path or mapping
        A rig.toml file, or an already parsed table (then ``schema`` may be omitted).
    file : path, optional
        File name used in messages and as the base of relative paths (``flat_field``) when
        ``source`` is a table.

    Returns
    -------
    Rig
        Light directions normalised, profile angles in radians.

    Raises
    ------
    ConfigError
        Any invalid key or value; the message names file, dotted key and value.
    """
    table, name, base = _file_of(source, file)
    return _rig(_Reader(table, file=name), base, schema_required=not isinstance(source, Mapping))


# --------------------------------------------------------------------------- water


def _phase(r: _Reader, k: str) -> PhaseFunction:
    """The ``phase`` inline table (models and checks of :mod:`uwlab.optics.config`)."""
    table = r.raw(k)
    try:
        return phase_from_config(table, file=r.file, prefix=r.key(k))
    except ConfigError as exc:
        if exc.file is None and r.file is not None:
            raise _rekey(exc, file=r.file, prefix="") from exc
        raise


def _channel_names(wavelengths: NDArray[np.float64]) -> tuple[str, ...]:
    return tuple(f"{w:g}nm" for w in wavelengths)


def _water(r: _Reader, *, schema_required: bool) -> tuple[Water, dict[str, Any] | None]:
    r.schema(WATER_SCHEMA, required=schema_required)
    r.string("description", None)
    if r.has("channels") and r.has("wavelengths_nm"):
        raise r.error("wavelengths_nm", "give either channels or wavelengths_nm, not both")
    channels = r.strings("channels", None)
    wavelengths = r.vector("wavelengths_nm", None, lo=0.0, lo_open=True)
    posterior = r.raw("posterior", None)
    if posterior is not None and not isinstance(posterior, Mapping):
        raise r.error("posterior", f"must be a table, got {_fmt(posterior)}")
    preset = r.string("preset", None)
    water: Water
    if preset is not None:
        for k in ("absorption", "scattering"):
            if r.has(k):
                raise r.error(k, f"give either preset ({preset!r}) or absorption/scattering")
        phase = _phase(r, "phase") if r.has("phase") else None
        r.finish()
        try:
            from uwlab.optics.jerlov import water_from_preset
        except ImportError as exc:
            raise r.error("preset", "water presets are not available in this build") from exc
        kwargs: dict[str, Any] = {"phase": phase}
        if channels is not None:
            kwargs["channels"] = tuple(channels)
        if wavelengths is not None:
            kwargs["wavelengths_nm"] = wavelengths
        try:
            water = water_from_preset(preset, **kwargs)
        except ConfigError as exc:
            if exc.key is None:
                raise _rekey(exc, file=r.file, prefix=r.key("preset")) from exc
            raise _rekey(exc, file=r.file, prefix=r.prefix) from exc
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
        raise _rekey(exc, file=r.file, prefix=r.prefix) from exc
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
    table, name, _ = _file_of(source, file)
    water, _post = _water(
        _Reader(table, file=name), schema_required=not isinstance(source, Mapping)
    )
    return water


def load_water_file(
    source: Source, *, file: str | os.PathLike[str] | None = None
) -> tuple[Water, dict[str, Any] | None]:
    """Like :func:`load_water`, also returning the ``[posterior]`` table (or None).

    The posterior table of a fitted water file (``uwlab calibrate water``) is returned as
    parsed, a plain nested dict.
    """
    table, name, _ = _file_of(source, file)
    return _water(_Reader(table, file=name), schema_required=not isinstance(source, Mapping))


# --------------------------------------------------------------------------- scene


def _reflectance(
    r: _Reader, base: Path, channels: int, shape: tuple[int, int] | None
) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None, str]:
    """(albedo, radiance, key) from exactly one of albedo / albedo_map / radiance / radiance_map."""
    keys = [k for k in ("albedo", "albedo_map", "radiance", "radiance_map") if r.has(k)]
    if len(keys) != 1:
        for k in ("albedo", "albedo_map", "radiance", "radiance_map"):
            r.used.add(k)
        got = ", ".join(keys) if keys else "none"
        raise r.error(
            None, f"give exactly one of albedo, albedo_map, radiance, radiance_map (got {got})"
        )
    k = keys[0]
    if k in ("albedo", "radiance"):
        hi = 1.0 if k == "albedo" else None
        vec = r.vector(k, lo=0.0, hi=hi, length=channels)
        return (vec, None, k) if k == "albedo" else (None, vec, k)
    p = r.path(k, base)
    try:
        tex = read_texture(p, channels=channels)
    except InputError as exc:
        raise r.error(k, str(exc)) from exc
    if shape is not None and tex.shape[:2] != shape:
        raise r.error(k, f"must be {shape} like the camera image, got {tex.shape[:2]} in {p}")
    if k == "albedo_map":
        lo, hi = float(tex.min()), float(tex.max())
        if lo < 0 or hi > 1:
            raise r.error(k, f"albedo must lie in [0, 1], got values in [{lo:g}, {hi:g}] in {p}")
        return tex, None, k
    if float(tex.min()) < 0:
        raise r.error(k, f"radiance must be >= 0, got minimum {float(tex.min()):g} in {p}")
    return None, tex, k


def _surface(r: _Reader, index: int, base: Path, camera: Camera, channels: int) -> Surface:
    kind = r.string("type", choices=("plane", "depth_map"))
    name = r.string("name", f"{kind}{index}")
    try:
        if kind == "plane":
            center = r.vector("center", length=3)
            u = r.vector("u_axis", length=3)
            v = r.vector("v_axis", length=3)
            for k, vec in (("u_axis", u), ("v_axis", v)):
                if not np.linalg.norm(vec) > 0:
                    raise r.error(k, f"must be a non-zero vector, got {vec.tolist()}")
            u_n = u / np.linalg.norm(u)
            v_n = v / np.linalg.norm(v)
            if abs(float(u_n @ v_n)) > 1e-6:
                raise r.error(
                    "v_axis",
                    f"must be perpendicular to u_axis {u.tolist()}, got {v.tolist()} "
                    f"(angle {math.degrees(math.acos(np.clip(u_n @ v_n, -1, 1))):.4g} deg)",
                )
            size = r.vector("size_m", length=2, lo=0.0, lo_open=True)
            albedo, radiance, _ = _reflectance(r, base, channels, None)
            r.finish()
            n = np.cross(u_n, v_n)
            if abs(float(n @ center)) < GEOMETRY_TOL_M:
                raise GeometryError(
                    f"{r.file or '<scene>'}: {r.prefix}: plane {name!r} contains the camera "
                    f"pinhole (center {center.tolist()}, normal {n.round(6).tolist()})"
                )
            return Plane(center, u, v, (float(size[0]), float(size[1])), albedo, radiance, name)
        depth_path = r.path("depth", base)
        try:
            depth = read_depth(depth_path)
        except InputError as exc:
            raise r.error("depth", str(exc)) from exc
        if depth.shape != camera.shape:
            raise r.error(
                "depth",
                f"must be {camera.shape} like the camera image, got {depth.shape} in {depth_path}",
            )
        albedo, radiance, _ = _reflectance(r, base, channels, camera.shape)
        r.finish()
        return DepthMap(depth, camera.rays(), albedo, radiance, name)
    except ConfigError as exc:
        if exc.file is None:
            raise _rekey(exc, file=r.file, prefix=r.prefix) from exc
        raise


def _sub_file(r: _Reader, k: str, base: Path) -> tuple[Mapping[str, Any], str | None, Path, bool]:
    """An inline table or a path to a file: (table, file name, base dir, is_file)."""
    value = r.raw(k)
    if isinstance(value, str):
        p = r.path(k, base)
        return read_toml(p), str(p), p.parent, True
    if isinstance(value, Mapping):
        return value, r.file, base, False
    raise r.error(
        k, f"must be a file name or an inline table, got {_type_name(value)} {_fmt(value)}"
    )


def check_scene_geometry(scene: Scene, *, file: str | None = None) -> None:
    """Reject impossible set-ups with :class:`GeometryError`.

    - a light on a plane (within :data:`GEOMETRY_TOL_M`, inside its extent);
    - a non-emissive plane whose front side (the side facing the pinhole) no light
      reaches: every light is behind it or in its plane (only when the rig has lights);
    - a light inside a depth-map surface: it projects onto a valid depth pixel and lies
      farther from the camera (larger Z) than the surface there.
    """
    _check_geometry(scene.camera, scene.lights, scene.surfaces, file=file)


def _check_geometry(
    cam: Camera, lights: list[Light], surfaces: list[Surface], *, file: str | None
) -> None:
    where = f"{file}: " if file else ""
    for i, s in enumerate(surfaces):
        key = f"surfaces[{i}]"
        if isinstance(s, Plane):
            ahead = []
            for j, light in enumerate(lights):
                d = float(s.signed_distance(light.position[None])[0])
                rel = light.position - s.center
                inside = (
                    abs(rel @ s.u_axis) <= s.size[0] / 2 + GEOMETRY_TOL_M
                    and abs(rel @ s.v_axis) <= s.size[1] / 2 + GEOMETRY_TOL_M
                )
                if abs(d) <= GEOMETRY_TOL_M and inside:
                    raise GeometryError(
                        f"{where}lights[{j}]: light {light.name!r} at "
                        f"{light.position.tolist()} lies on surface {key} ({s.name!r})"
                    )
                ahead.append(d > GEOMETRY_TOL_M)
            if lights and not s.emissive and not any(ahead):
                raise GeometryError(
                    f"{where}{key}: plane {s.name!r} faces away from every light: all lights "
                    f"are behind its front side (front normal {s.normal.round(6).tolist()})"
                )
        elif isinstance(s, DepthMap):
            for j, light in enumerate(lights):
                p = light.position
                if p[2] <= GEOMETRY_TOL_M:
                    continue
                uv = cam.project(p[None])[0]
                col, row = int(round(uv[0])), int(round(uv[1]))
                if not (0 <= col < cam.width and 0 <= row < cam.height):
                    continue
                z = s.depth[row, col]
                if np.isfinite(z) and p[2] >= z - GEOMETRY_TOL_M:
                    raise GeometryError(
                        f"{where}lights[{j}]: light {light.name!r} at {p.tolist()} lies on or "
                        f"inside depth-map surface {key} ({s.name!r}, Z = {z:.6g} m there)"
                    )


def load_scene(source: Source, *, file: str | os.PathLike[str] | None = None) -> Scene:
    """Load scene.toml (``uwlab.scene/1``): rig, water and surfaces.

    ``rig`` and ``water`` are inline tables or paths relative to the scene file; texture
    and depth files are relative to the scene file too.

    Parameters
    ----------
    source : path or mapping
        A scene.toml file or a parsed table.
    file : path, optional
        File name for messages and base of relative paths when ``source`` is a table.

    Returns
    -------
    Scene

    Raises
    ------
    ConfigError
        Invalid keys or values (names file, key, value); also channel-count mismatches
        between lights, sensor, water and surfaces.
    GeometryError
        See :func:`check_scene_geometry`; also a plane through the pinhole.
    """
    table, name, base = _file_of(source, file)
    r = _Reader(table, file=name)
    r.schema(SCENE_SCHEMA, required=not isinstance(source, Mapping))
    r.string("description", None)
    rig_t, rig_file, rig_base, rig_is_file = _sub_file(r, "rig", base)
    rig = _rig(
        _Reader(rig_t, file=rig_file, prefix="" if rig_is_file else "rig"),
        rig_base,
        schema_required=rig_is_file,
    )
    water_t, water_file, _, water_is_file = _sub_file(r, "water", base)
    water, _post = _water(
        _Reader(water_t, file=water_file, prefix="" if water_is_file else "water"),
        schema_required=water_is_file,
    )
    nc = water.n_channels
    rig_key = "" if rig_is_file else "rig."
    for j, light in enumerate(rig.lights):
        if light.intensity.size != nc:
            raise ConfigError(
                f"has {light.intensity.size} channels, the water has {nc} "
                f"({', '.join(water.channels)}): {light.intensity.tolist()}",
                file=rig_file,
                key=f"{rig_key}lights[{j}].intensity",
            )
    if rig.sensor is not None:
        k = rig.sensor.k
        if k is not None and k.size != nc:
            raise ConfigError(
                f"has {k.size} channels, the water has {nc}: {k.tolist()}",
                file=rig_file,
                key=f"{rig_key}sensor.k",
            )
        flat = rig.sensor.flat
        if flat is not None and flat.ndim == 3 and flat.shape[2] != nc:
            raise ConfigError(
                f"has {flat.shape[2]} channels, the water has {nc}",
                file=rig_file,
                key=f"{rig_key}sensor.flat_field",
            )
    surfaces = [
        _surface(sr, i, base, rig.camera, nc) for i, sr in enumerate(r.tables("surfaces", []))
    ]
    r.finish()
    names = [s.name for s in surfaces]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise r.error(f"surfaces[{i}].name", f"duplicate surface name {n!r}")
    # geometry first with file names, then the Scene's own checks
    _check_geometry(rig.camera, rig.lights, surfaces, file=name)
    try:
        return Scene(rig, water, surfaces)
    except ConfigError as exc:  # pragma: no cover - validated above
        raise _rekey(exc, file=name, prefix="") from exc


# --------------------------------------------------------------------------- writing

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


def _write_atomic(path: Path, text: str | bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(text.encode("utf-8") if isinstance(text, str) else text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _save_npy(path: Path, arr: NDArray[np.generic]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.save(fh, arr)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _profile_table(profile: Profile) -> dict[str, Any]:
    return {"model": profile.model, **profile.params()}


def rig_to_table(rig: Rig, *, flat_field: str | None = None, schema: bool = True) -> dict[str, Any]:
    """The rig as a rig.toml table (degrees in profiles).

    ``flat_field`` is the file name to record for a sensor flat field (the array itself is
    not written here; :func:`dump_rig` writes it).
    """
    cam = rig.camera
    out: dict[str, Any] = {"schema": RIG_SCHEMA} if schema else {}
    out["camera"] = {
        "width": cam.width,
        "height": cam.height,
        "fx": float(cam.fx),
        "fy": float(cam.fy),
        "cx": float(cam.cx),
        "cy": float(cam.cy),
        "dist": [float(x) for x in cam.dist],
    }
    if rig.sensor is not None:
        s = rig.sensor
        out["sensor"] = {
            "black_level": float(s.black_level),
            "white_level": float(s.white_level),
            "gain_e": float(s.gain_e),
            "read_noise_dn": float(s.read_noise_dn),
            "k": None if s.k is None else np.asarray(s.k, dtype=float).tolist(),
            "exposure_s": float(s.exposure_s),
            "bayer": s.bayer,
            "flat_field": flat_field,
        }
    out["lights"] = [
        {
            "name": light.name,
            "position": light.position.tolist(),
            "direction": light.direction.tolist(),
            "intensity": light.intensity.tolist(),
            "profile": _profile_table(light.profile),
        }
        for light in rig.lights
    ]
    if not out["lights"]:
        del out["lights"]
    return out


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


def _surface_table(
    s: Surface, index: int, array_dir: Path, stem: str, rel_to: Path
) -> dict[str, Any]:
    def store(kind: str, arr: NDArray[np.float64]) -> str:
        p = array_dir / f"{stem}.{s.name}.{kind}.npy"
        _save_npy(p, np.asarray(arr))
        return os.path.relpath(p, rel_to)

    out: dict[str, Any]
    if isinstance(s, Plane):
        out = {
            "type": "plane",
            "name": s.name,
            "center": s.center.tolist(),
            "u_axis": s.u_axis.tolist(),
            "v_axis": s.v_axis.tolist(),
            "size_m": [float(s.size[0]), float(s.size[1])],
        }
    elif isinstance(s, DepthMap):
        out = {"type": "depth_map", "name": s.name, "depth": store("depth", s.depth)}
    else:
        raise TypeError(f"cannot write surface {index} of type {type(s).__name__}")
    for attr in ("albedo", "radiance"):
        val = getattr(s, attr)
        if val is None:
            continue
        val = np.asarray(val)
        if val.ndim == 1:
            out[attr] = val.tolist()
        else:
            out[f"{attr}_map"] = store(attr, val)
    return out


def scene_to_table(
    scene: Scene,
    *,
    array_dir: str | os.PathLike[str],
    stem: str = "scene",
    relative_to: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """The scene as one self-contained scene.toml table (rig and water inline).

    Texture and depth arrays are written as ``.npy`` files ``<stem>.<surface>.<kind>.npy``
    into ``array_dir``; the table refers to them relative to ``relative_to`` (default
    ``array_dir``, i.e. the table is meant to be saved there). A sensor flat field is
    written as ``<stem>.flat_field.npy``.
    """
    adir = Path(array_dir)
    rel = Path(relative_to) if relative_to is not None else adir
    flat_name = None
    if scene.rig.sensor is not None and scene.rig.sensor.flat is not None:
        p = adir / f"{stem}.flat_field.npy"
        _save_npy(p, np.asarray(scene.rig.sensor.flat))
        flat_name = os.path.relpath(p, rel)
    out: dict[str, Any] = {
        "schema": SCENE_SCHEMA,
        "rig": rig_to_table(scene.rig, flat_field=flat_name, schema=False),
        "water": water_to_table(scene.water, schema=False),
        "surfaces": [_surface_table(s, i, adir, stem, rel) for i, s in enumerate(scene.surfaces)],
    }
    if not out["surfaces"]:
        del out["surfaces"]
    return out


def dump_rig(rig: Rig, path: str | os.PathLike[str]) -> Path:
    """Write the rig as rig.toml (atomically); a flat field goes to ``<stem>.flat_field.npy``."""
    p = Path(path)
    flat_name = None
    if rig.sensor is not None and rig.sensor.flat is not None:
        fp = p.with_name(f"{p.stem}.flat_field.npy")
        _save_npy(fp, np.asarray(rig.sensor.flat))
        flat_name = fp.name
    _write_atomic(p, dumps_toml(rig_to_table(rig, flat_field=flat_name)))
    return p


def dump_water(
    water: Water, path: str | os.PathLike[str], *, posterior: Mapping[str, Any] | None = None
) -> Path:
    """Write the water (and an optional ``[posterior]`` table) as water.toml, atomically."""
    p = Path(path)
    _write_atomic(p, dumps_toml(water_to_table(water, posterior=posterior)))
    return p


def dump_scene(scene: Scene, path: str | os.PathLike[str]) -> Path:
    """Write the resolved scene (rig and water inline, arrays as .npy beside it) atomically.

    :func:`load_scene` reads the file back to an equal scene.
    """
    p = Path(path)
    table = scene_to_table(scene, array_dir=p.parent, stem=p.stem)
    _write_atomic(p, dumps_toml(table))
    return p
