"""Put calibration results into a rig: the calibrated camera and the fitted k.

``uwlab calibrate camera`` writes ``camera.toml`` (a rig with only ``[camera]``),
``uwlab calibrate water`` a ``water.toml`` whose ``[posterior]`` holds the fitted
radiometric constant ``k_<channel>``; ``uwlab rig set-camera`` / ``set-sensor`` use the
functions here to write a new rig with them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from uwlab.errors import ConfigError
from uwlab.scene.camera import Camera
from uwlab.scene.scene import Rig

__all__ = ["fitted_k", "rig_with_camera", "rig_with_k"]


def rig_with_camera(rig: Rig, camera: Camera, *, name: str = "camera.toml") -> Rig:
    """``rig`` with its camera replaced by ``camera`` (same image size required).

    Raises
    ------
    ConfigError
        The calibrated camera has another image size than the rig's (a flat field or the
        survey images would no longer fit).
    """
    if camera.shape != rig.camera.shape:
        raise ConfigError(
            f"{name}: camera is {camera.width}x{camera.height}, the rig's "
            f"{rig.camera.width}x{rig.camera.height}"
        )
    return dataclasses.replace(rig, camera=camera)


def fitted_k(
    posterior: Mapping[str, Any] | None, channels: tuple[str, ...], *, name: str = "water.toml"
) -> np.ndarray:
    """The fitted k per channel (posterior medians of ``k_<channel>``) of a water fit.

    Raises
    ------
    ConfigError
        No ``[posterior]`` table (a preset, not a fit), a channel's k missing, or k held
        fixed in the fit (then it was not calibrated there).
    """
    if posterior is None:
        raise ConfigError(
            f"{name}: no [posterior] table; is it a fitted water (uwlab calibrate water)?"
        )
    out = []
    for c in channels:
        entry = posterior.get(f"k_{c}")
        if not isinstance(entry, Mapping) or "median" not in entry:
            raise ConfigError(f"{name}: [posterior] has no k_{c}")
        if entry.get("fixed"):
            raise ConfigError(f"{name}: k_{c} was held fixed in the fit (--fix k=...), not fitted")
        val = float(entry["median"])
        if not (math.isfinite(val) and val > 0):
            raise ConfigError(f"{name}: posterior.k_{c}.median must be > 0, got {val!r}")
        out.append(val)
    return np.asarray(out, np.float64)


def rig_with_k(rig: Rig, k: np.ndarray, *, source: str) -> Rig:
    """``rig`` with ``[sensor].k`` replaced and ``k_source`` recorded.

    Raises
    ------
    ConfigError
        The rig has no ``[sensor]`` table, or k has another channel count than the lights.
    """
    if rig.sensor is None:
        raise ConfigError("the rig has no [sensor] table to put k into")
    sizes = {light.intensity.size for light in rig.lights}
    if sizes and k.size not in sizes:
        raise ConfigError(f"k has {k.size} channels, the rig's lights {sizes.pop()}")
    sensor = dataclasses.replace(rig.sensor, k=np.asarray(k, np.float64), k_source=source)
    return dataclasses.replace(rig, sensor=sensor)
