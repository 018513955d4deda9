"""scene.toml (``uwlab.scene/1``): load and write a scene (rig, water and surfaces).

``rig`` and ``water`` are inline tables or paths to rig.toml / water.toml files; texture and
depth files are relative to the scene file. Impossible geometry (a plane through the pinhole,
a light on a plane or inside a depth-map surface, a plane whose front side no light reaches)
raises :class:`~uwlab.errors.GeometryError` naming file and key.

Examples
--------
>>> from uwlab.scene import load_scene
>>> scene = load_scene("calib/examples/tank/scene.toml")  # doctest: +SKIP
>>> scene.camera.shape, scene.water.n_channels  # doctest: +SKIP
((480, 640), 3)
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import ConfigError, GeometryError, InputError
from uwlab.io.arrays import read_depth, read_texture
from uwlab.io.atomic import save_npy_atomic
from uwlab.io.config_reader import (
    Source,
    TableReader,
    fmt_value,
    rekey,
    table_source,
    type_name,
)
from uwlab.io.toml import read_toml, write_toml
from uwlab.optics.water_toml import read_water_table, water_to_table
from uwlab.scene.camera import Camera
from uwlab.scene.lights import Light
from uwlab.scene.rig_toml import read_rig_table, rig_to_table
from uwlab.scene.scene import Scene
from uwlab.scene.surfaces import DepthMap, Plane, Surface

__all__ = [
    "GEOMETRY_TOL_M",
    "SCENE_SCHEMA",
    "check_scene_geometry",
    "dump_scene",
    "load_scene",
    "scene_to_table",
]

SCENE_SCHEMA = "uwlab.scene/1"

#: distance [m] below which a light counts as lying on a surface
GEOMETRY_TOL_M = 1e-6


def _reflectance(
    r: TableReader, base: Path, channels: int, shape: tuple[int, int] | None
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


def _surface(r: TableReader, index: int, base: Path, camera: Camera, channels: int) -> Surface:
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
            raise rekey(exc, file=r.file, prefix=r.prefix) from exc
        raise


def _sub_file(
    r: TableReader, k: str, base: Path
) -> tuple[Mapping[str, Any], str | None, Path, bool]:
    """An inline table or a path to a file: (table, file name, base dir, is_file)."""
    value = r.raw(k)
    if isinstance(value, str):
        p = r.path(k, base)
        return read_toml(p), str(p), p.parent, True
    if isinstance(value, Mapping):
        return value, r.file, base, False
    raise r.error(
        k, f"must be a file name or an inline table, got {type_name(value)} {fmt_value(value)}"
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
    table, name, base = table_source(source, file)
    r = TableReader(table, file=name)
    r.schema(SCENE_SCHEMA, required=not isinstance(source, Mapping))
    r.string("description", None)
    rig_t, rig_file, rig_base, rig_is_file = _sub_file(r, "rig", base)
    rig = read_rig_table(
        TableReader(rig_t, file=rig_file, prefix="" if rig_is_file else "rig"),
        rig_base,
        schema_required=rig_is_file,
    )
    water_t, water_file, _, water_is_file = _sub_file(r, "water", base)
    water, _post = read_water_table(
        TableReader(water_t, file=water_file, prefix="" if water_is_file else "water"),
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
        raise rekey(exc, file=name, prefix="") from exc


def _surface_table(
    s: Surface, index: int, array_dir: Path, stem: str, rel_to: Path
) -> dict[str, Any]:
    def store(kind: str, arr: NDArray[np.float64]) -> str:
        p = array_dir / f"{stem}.{s.name}.{kind}.npy"
        save_npy_atomic(p, np.asarray(arr))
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
        save_npy_atomic(p, np.asarray(scene.rig.sensor.flat))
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


def dump_scene(scene: Scene, path: str | os.PathLike[str]) -> Path:
    """Write the resolved scene (rig and water inline, arrays as .npy beside it) atomically.

    :func:`load_scene` reads the file back to an equal scene.
    """
    p = Path(path)
    table = scene_to_table(scene, array_dir=p.parent, stem=p.stem)
    write_toml(p, table)
    return p
