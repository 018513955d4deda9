"""Sensor parameters of rig.toml ``[sensor]``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class SensorParams:
    """DN = clip(round(black + gain_e * Poisson(k * L * t_exp * flat) + N(0, read)), 0, white).

    ``k`` is electrons per (W m^-2 sr^-1 s) per channel; ``gain_e`` is DN per electron.
    """

    black_level: float = 0.0
    white_level: float = 65535.0
    gain_e: float = 1.0
    read_noise_dn: float = 0.0
    k: NDArray[np.float64] | None = None  # (C,)
    exposure_s: float = 1.0
    bayer: str | None = None  # "RGGB", "BGGR", "GRBG", "GBRG"
    flat: NDArray[np.float64] | None = None  # (H, W) or (H, W, C) flat-field map
    #: where ``k`` comes from (e.g. the water.toml it was fitted in); None = never calibrated
    k_source: str | None = None
