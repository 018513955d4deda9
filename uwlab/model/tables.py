"""Plain-array tables of light profiles for the compiled kernels.

Kernels never call Python objects: a light profile becomes I(theta)/I0 on a grid uniform
in theta, a phase function log p on a grid uniform in log psi
(:meth:`uwlab.optics.PhaseTable.log_uniform`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from uwlab.scene.lights import (
    CosinePowerProfile,
    IsotropicProfile,
    Light,
    SpotProfile,
    TabulatedProfile,
)

N_THETA = 4096
#: nodes of :attr:`LightTable.profile_cos`, uniform in cos(theta) on [-1, 1]
N_COS = 16384
#: beyond this |cos(theta)| the kernels look the profile up in theta (the cos grid is
#: coarse in theta near the axis)
COS_SWITCH = 0.98


@dataclass(frozen=True)
class LightTable:
    """All lights as arrays: positions (K, 3), axes (K, 3), intensity (K, C), profiles."""

    position: NDArray[np.float64]
    axis: NDArray[np.float64]
    intensity: NDArray[np.float64]
    profile: NDArray[np.float64]  # (K, N_THETA) I/I0 on theta uniform in [0, pi]
    support: NDArray[np.float64]  # (K,) half-angle beyond which the profile is 0
    kink: NDArray[np.float64]  # (K,) inner angle where the profile bends (spot beam), or -1

    @classmethod
    def of(cls, lights: list[Light]) -> LightTable:
        theta = np.linspace(0.0, np.pi, N_THETA)
        prof, support, kink = [], [], []
        for light in lights:
            pr = light.profile
            prof.append(pr.relative(np.cos(theta)))
            if isinstance(pr, IsotropicProfile):
                support.append(np.pi)
                kink.append(-1.0)
            elif isinstance(pr, CosinePowerProfile):
                support.append(np.pi / 2)
                kink.append(-1.0)
            elif isinstance(pr, SpotProfile):
                support.append(pr.cutoff)
                kink.append(pr.beam if pr.beam < pr.cutoff else -1.0)
            elif isinstance(pr, TabulatedProfile):
                vals = np.asarray(pr.values)
                nz = np.nonzero(vals > 0)[0]
                last = pr.angles[min(int(nz[-1]) + 1, len(pr.angles) - 1)] if nz.size else 0.0
                support.append(float(last))
                kink.append(-1.0)
            else:
                support.append(np.pi)
                kink.append(-1.0)
        k = len(lights)
        return cls(
            np.array([lt.position for lt in lights]).reshape(k, 3),
            np.array([lt.direction for lt in lights]).reshape(k, 3),
            np.array([lt.intensity for lt in lights]).reshape(k, -1) if k else np.zeros((0, 1)),
            np.array(prof).reshape(k, N_THETA),
            np.array(support, dtype=np.float64),
            np.array(kink, dtype=np.float64),
        )

    @cached_property
    def profile_cos(self) -> NDArray[np.float64]:
        """(K, N_COS) I/I0 on a grid uniform in cos(theta) from -1 to 1, resampled from
        :attr:`profile` (the kernels look it up without an arccos where
        ``|cos(theta)| <= COS_SWITCH``; there its cells are finer in theta than those of
        :attr:`profile`)."""
        theta = np.linspace(0.0, np.pi, self.profile.shape[1])
        at = np.arccos(np.linspace(-1.0, 1.0, N_COS))
        out = np.array([np.interp(at, theta, p) for p in self.profile]).reshape(-1, N_COS)
        return np.ascontiguousarray(out)

    @cached_property
    def cos_switch(self) -> NDArray[np.float64]:
        """(K,) per light, the |cos(theta)| beyond which the kernels read :attr:`profile`
        (with an arccos) instead of :attr:`profile_cos`: ``COS_SWITCH`` where the profile
        varies within arccos(COS_SWITCH) of the axis or of its opposite, else 2 (never:
        a profile flat there, like a spot's beam, is exact on the cos grid)."""
        theta = np.linspace(0.0, np.pi, self.profile.shape[1])
        edge = np.arccos(COS_SWITCH)
        zones = (theta <= edge + theta[1], theta >= np.pi - edge - theta[1])
        out = np.full(self.n_lights, 2.0)
        for k, p in enumerate(self.profile):
            if any(np.ptp(p[z]) > 0 for z in zones):
                out[k] = COS_SWITCH
        return out

    @property
    def n_lights(self) -> int:
        return int(self.position.shape[0])
