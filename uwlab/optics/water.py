"""Homogeneous water: absorption a, scattering b, extinction c = a + b, per channel."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import ConfigError
from uwlab.optics.phase import HenyeyGreenstein, PhaseFunction


@dataclass(frozen=True)
class Water:
    """Inherent optical properties of homogeneous water.

    Parameters
    ----------
    absorption, scattering : (C,) array
        a and b [1/m] per channel, non-negative.
    phase : PhaseFunction
        Normalised phase function (shared by all channels).
    channels : tuple of str
        Channel names ("R", "G", "B") or wavelengths as strings ("450nm").
    """

    absorption: NDArray[np.float64]
    scattering: NDArray[np.float64]
    phase: PhaseFunction = field(default_factory=lambda: HenyeyGreenstein(0.9))
    channels: tuple[str, ...] = ("R", "G", "B")

    def __post_init__(self) -> None:
        a = np.atleast_1d(np.asarray(self.absorption, dtype=np.float64))
        b = np.atleast_1d(np.asarray(self.scattering, dtype=np.float64))
        if a.shape != b.shape or a.ndim != 1:
            raise ConfigError(f"absorption {a.shape} and scattering {b.shape} must be (C,) alike")
        if len(self.channels) != a.size:
            raise ConfigError(f"{len(self.channels)} channels but {a.size} coefficients")
        if not isinstance(self.phase, PhaseFunction):
            raise ConfigError(
                f"must be a PhaseFunction, got {type(self.phase).__name__}", key="phase"
            )
        for name, arr in (("absorption", a), ("scattering", b)):
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ConfigError(f"must be finite and >= 0, got {arr.tolist()}", key=name)
        object.__setattr__(self, "absorption", a)
        object.__setattr__(self, "scattering", b)
        object.__setattr__(self, "channels", tuple(self.channels))

    @property
    def extinction(self) -> NDArray[np.float64]:
        """c = a + b [1/m]."""
        return self.absorption + self.scattering

    @property
    def albedo(self) -> NDArray[np.float64]:
        """Single-scattering albedo w = b / c (0 where c = 0)."""
        c = self.extinction
        return np.divide(self.scattering, c, out=np.zeros_like(c), where=c > 0)

    @property
    def n_channels(self) -> int:
        return int(self.absorption.size)
