"""Artificial lights: position, axis, per-channel radiant intensity and angular profile."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.errors import ConfigError


class Profile(ABC):
    """Relative radiant intensity as a function of the angle theta from the light's axis."""

    model: str = ""

    @abstractmethod
    def relative(self, cos_theta: ArrayLike) -> NDArray[np.float64]:
        """I(theta) / I0 for cos(theta) values; same shape."""

    def params(self) -> dict[str, object]:
        return {}


class IsotropicProfile(Profile):
    """Same intensity in every direction."""

    model = "isotropic"

    def relative(self, cos_theta: ArrayLike) -> NDArray[np.float64]:
        return np.ones(np.shape(cos_theta))


@dataclass(frozen=True)
class CosinePowerProfile(Profile):
    """I0 cos^m(theta) in the front hemisphere, 0 behind."""

    exponent: float
    model = "cosine"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.exponent) and self.exponent >= 0):
            raise ConfigError(f"must be >= 0, got {self.exponent}", key="profile.exponent")

    def relative(self, cos_theta: ArrayLike) -> NDArray[np.float64]:
        c = np.clip(np.asarray(cos_theta, dtype=np.float64), 0.0, 1.0)
        return np.where(np.asarray(cos_theta) > 0, c**self.exponent, 0.0)

    def params(self) -> dict[str, object]:
        return {"exponent": self.exponent}


@dataclass(frozen=True)
class SpotProfile(Profile):
    """Mitsuba 3 ``spot``: 1 inside beam_width, linear in angle to 0 at cutoff_angle.

    Angles in radians here (degrees in files).
    """

    beam: float
    cutoff: float
    model = "spot"

    def __post_init__(self) -> None:
        if not (0 < self.cutoff <= np.pi and 0 <= self.beam <= self.cutoff):
            raise ConfigError(
                f"need 0 <= beam <= cutoff <= 180 deg, got beam={np.degrees(self.beam):.3g}, "
                f"cutoff={np.degrees(self.cutoff):.3g}",
                key="profile",
            )

    def relative(self, cos_theta: ArrayLike) -> NDArray[np.float64]:
        c = np.clip(np.asarray(cos_theta, dtype=np.float64), -1.0, 1.0)
        theta = np.arccos(c)
        width = self.cutoff - self.beam
        if width > 0:
            ramp = (self.cutoff - theta) / width
        else:
            ramp = np.ones_like(theta)
        inside = np.where(c >= np.cos(self.beam), 1.0, ramp)
        return np.where(c > np.cos(self.cutoff), inside, 0.0)

    def params(self) -> dict[str, object]:
        return {
            "beam_deg": float(np.degrees(self.beam)),
            "cutoff_deg": float(np.degrees(self.cutoff)),
        }


@dataclass(frozen=True)
class TabulatedProfile(Profile):
    """Measured profile: relative intensity at angles (radians), linear in angle, 0 beyond."""

    angles: tuple[float, ...]
    values: tuple[float, ...]
    model = "tabulated"

    def __post_init__(self) -> None:
        a = np.asarray(self.angles, dtype=np.float64)
        v = np.asarray(self.values, dtype=np.float64)
        if a.ndim != 1 or a.shape != v.shape or a.size < 2:
            raise ConfigError(
                "angles_deg and relative must be equal-length lists (>= 2)", key="profile"
            )
        if np.any(np.diff(a) <= 0) or a[0] < 0 or a[-1] > np.pi:
            raise ConfigError(
                f"angles_deg must increase within [0, 180], got {np.degrees(a).tolist()}",
                key="profile.angles_deg",
            )
        if np.any(v < 0) or not np.all(np.isfinite(v)):
            raise ConfigError(f"relative must be >= 0, got {v.tolist()}", key="profile.relative")

    def relative(self, cos_theta: ArrayLike) -> NDArray[np.float64]:
        theta = np.arccos(np.clip(np.asarray(cos_theta, dtype=np.float64), -1.0, 1.0))
        a = np.asarray(self.angles)
        return np.interp(theta, a, np.asarray(self.values), left=self.values[0], right=0.0)

    def params(self) -> dict[str, object]:
        return {"angles_deg": np.degrees(self.angles).tolist(), "relative": list(self.values)}


@dataclass(frozen=True)
class Light:
    """A point light in the camera frame.

    Parameters
    ----------
    position : (3,) array  [m]
    direction : (3,) array  axis, normalised on construction
    intensity : (C,) array  on-axis radiant intensity [W/sr] per channel
    profile : Profile
    """

    position: NDArray[np.float64]
    direction: NDArray[np.float64]
    intensity: NDArray[np.float64]
    profile: Profile
    name: str = "light"

    def __post_init__(self) -> None:
        p = np.asarray(self.position, dtype=np.float64).reshape(3)
        d = np.asarray(self.direction, dtype=np.float64).reshape(3)
        n = np.linalg.norm(d)
        if not np.isfinite(n) or n == 0:
            raise ConfigError(
                f"direction must be a non-zero vector, got {d.tolist()}",
                key=f"lights.{self.name}.direction",
            )
        i = np.atleast_1d(np.asarray(self.intensity, dtype=np.float64))
        if np.any(i < 0) or not np.all(np.isfinite(i)):
            raise ConfigError(
                f"must be >= 0, got {i.tolist()}", key=f"lights.{self.name}.intensity"
            )
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "direction", d / n)
        object.__setattr__(self, "intensity", i)

    def relative_toward(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Profile value I(theta)/I0 toward points (..., 3)."""
        v = np.asarray(points, dtype=np.float64) - self.position
        s = np.linalg.norm(v, axis=-1)
        cos_t = np.divide(v @ self.direction, s, out=np.ones_like(s), where=s > 0)
        return self.profile.relative(cos_t)

    def scaled(self, factor: ArrayLike) -> Light:
        """A copy with intensity multiplied by ``factor`` (scalar or per channel)."""
        return Light(
            self.position,
            self.direction,
            self.intensity * np.asarray(factor),
            self.profile,
            self.name,
        )
