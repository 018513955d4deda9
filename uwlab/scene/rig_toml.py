"""rig.toml (``uwlab.rig/1``): load and write a rig (camera, optional sensor, lights).

Files hold degrees (profiles) and millimetres where formats.md says so; the objects built
here hold radians and metres (model.md). Validation as in :mod:`uwlab.io.config_reader`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from uwlab.errors import ConfigError, InputError
from uwlab.io.arrays import read_texture
from uwlab.io.atomic import save_npy_atomic
from uwlab.io.config_reader import Source, TableReader, fmt_value, rekey, table_source
from uwlab.io.limits import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE
from uwlab.io.toml import write_toml
from uwlab.scene.camera import Camera
from uwlab.scene.lights import (
    CosinePowerProfile,
    IsotropicProfile,
    Light,
    Profile,
    SpotProfile,
    TabulatedProfile,
)
from uwlab.scene.scene import ORDERS, Rig
from uwlab.sensor.params import SensorParams

__all__ = ["BAYER_PATTERNS", "RIG_SCHEMA", "dump_rig", "load_rig", "read_rig_table", "rig_to_table"]

RIG_SCHEMA = "uwlab.rig/1"

BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")

#: focal lengths (and principal-point offsets) a camera may have [px]
MIN_FOCAL_PX = 0.01
MAX_FOCAL_PX = 1e6


def _profile(r: TableReader) -> Profile:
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
                "beam_deg",
                f"must be <= cutoff_deg ({cutoff:g}), got {fmt_value(r.table['beam_deg'])}",
            )
        prof = SpotProfile(math.radians(beam), math.radians(cutoff))
    else:
        angles = r.vector("angles_deg", lo=0.0, hi=180.0, min_length=2)
        values = r.vector("relative", lo=0.0, length=len(angles))
        if np.any(np.diff(angles) <= 0):
            raise r.error("angles_deg", f"must increase strictly, got {fmt_value(angles.tolist())}")
        prof = TabulatedProfile(tuple(np.radians(angles).tolist()), tuple(values.tolist()))
    r.finish()
    return prof


def _light(r: TableReader, index: int) -> Light:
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
        raise rekey(exc, file=r.file, prefix=r.prefix) from exc


def _camera(r: TableReader) -> Camera:
    width = r.number("width", integer=True, lo=1, hi=MAX_IMAGE_SIDE)
    height = r.number("height", integer=True, lo=1, hi=MAX_IMAGE_SIDE)
    if width * height > MAX_IMAGE_PIXELS:
        raise r.error(
            "width",
            f"{width} x {height} = {width * height / 1e6:.0f} MP exceeds the maximum of "
            f"{MAX_IMAGE_PIXELS // 1_000_000} MP",
        )
    fx = r.number("fx", lo=MIN_FOCAL_PX, hi=MAX_FOCAL_PX)
    fy = r.number("fy", lo=MIN_FOCAL_PX, hi=MAX_FOCAL_PX)
    cx = r.number("cx", lo=-MAX_FOCAL_PX, hi=MAX_FOCAL_PX)
    cy = r.number("cy", lo=-MAX_FOCAL_PX, hi=MAX_FOCAL_PX)
    dist = r.vector("dist", None, length=(4, 5, 8, 12, 14))
    r.finish()
    try:
        return Camera(
            width, height, fx, fy, cx, cy, tuple(dist.tolist()) if dist is not None else (0.0,) * 5
        )
    except ConfigError as exc:  # pragma: no cover - validated above
        raise rekey(exc, file=r.file, prefix=r.prefix) from exc


def _sensor(r: TableReader, camera: Camera, base: Path) -> SensorParams:
    d = SensorParams()
    black = r.number("black_level", d.black_level, lo=0.0)
    white = r.number("white_level", d.white_level, lo=0.0, lo_open=True)
    if white <= black:
        raise r.error("white_level", f"must be > black_level ({black:g}), got {white:g}")
    gain = r.number("gain_e", d.gain_e, lo=0.0, lo_open=True)
    read_noise = r.number("read_noise_dn", d.read_noise_dn, lo=0.0)
    k = r.vector("k", None, lo=0.0, lo_open=True)
    k_source = r.string("k_source", None)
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
        k_source=k_source,
    )


def read_rig_table(r: TableReader, base: Path, *, schema_required: bool) -> Rig:
    r.schema(RIG_SCHEMA, required=schema_required)
    r.string("description", None)
    camera = _camera(r.sub("camera"))
    sensor_r = r.sub("sensor", None)
    sensor = None if sensor_r is None else _sensor(sensor_r, camera, base)
    lights = [_light(lr, i) for i, lr in enumerate(r.tables("lights", []))]
    orders = read_model_table(r)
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
    return Rig(camera=camera, lights=lights, sensor=sensor, orders=orders)


def read_model_table(r: TableReader) -> str | None:
    """``[model] orders = "single" | "multiple"`` of a rig or scene table (None if absent)."""
    mr = r.sub("model", None)
    if mr is None:
        return None
    orders: str | None = mr.string("orders", None, choices=ORDERS)
    mr.finish()
    return orders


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
    table, name, base = table_source(source, file)
    return read_rig_table(
        TableReader(table, file=name), base, schema_required=not isinstance(source, Mapping)
    )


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
            "k_source": s.k_source,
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
    if rig.orders is not None:
        out["model"] = {"orders": rig.orders}
    return out


def dump_rig(rig: Rig, path: str | os.PathLike[str]) -> Path:
    """Write the rig as rig.toml (atomically); a flat field goes to ``<stem>.flat_field.npy``."""
    p = Path(path)
    flat_name = None
    if rig.sensor is not None and rig.sensor.flat is not None:
        fp = p.with_name(f"{p.stem}.flat_field.npy")
        save_npy_atomic(fp, np.asarray(rig.sensor.flat))
        flat_name = fp.name
    write_toml(p, rig_to_table(rig, flat_field=flat_name))
    return p
