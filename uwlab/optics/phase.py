"""Phase functions p(cos psi) [1/sr], normalised so that 2 pi * int_{-1}^{1} p(mu) dmu = 1.

psi is the angle between the propagation directions before and after scattering
(psi = 0: straight on). The volume scattering function is beta(psi) = b * p(psi).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.errors import ConfigError

FOUR_PI = 4.0 * np.pi


def _psi_grid(n: int = 20001) -> NDArray[np.float64]:
    """Angles in [0, pi], log-dense near 0 where forward-peaked functions live."""
    fine = np.geomspace(1e-6, 0.2, n // 2)
    coarse = np.linspace(0.2, np.pi, n - n // 2)
    return np.concatenate([[0.0], fine, coarse[1:]])


class PhaseFunction(ABC):
    """A normalised, rotationally symmetric phase function.

    Subclasses implement :meth:`__call__`. Mean cosine and backscatter fraction are
    computed by quadrature unless a subclass knows them in closed form.
    """

    #: short model name as in water.toml (``phase = { model = ... }``)
    model: str = ""

    @abstractmethod
    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        """p at cos(psi) = ``mu`` [1/sr]; same shape as ``mu``."""

    def params(self) -> dict[str, float]:
        """Parameters as written in water.toml (without ``model``)."""
        return {}

    def _moment(self, fn, lo: float = 0.0, hi: float = np.pi) -> float:  # type: ignore[no-untyped-def]
        psi = _psi_grid()
        psi = psi[(psi >= lo) & (psi <= hi)]
        mu = np.cos(psi)
        integrand = 2.0 * np.pi * self(mu) * np.sin(psi) * fn(mu)
        return float(np.trapezoid(integrand, psi))

    def normalisation(self) -> float:
        """2 pi int p dmu (should be 1)."""
        return self._moment(lambda m: 1.0)

    @cached_property
    def _mean_cosine(self) -> float:
        return self._moment(lambda m: m)

    def mean_cosine(self) -> float:
        """<cos psi> = 2 pi int mu p(mu) dmu."""
        return self._mean_cosine

    def backscatter_fraction(self) -> float:
        """B = 2 pi int_{-1}^{0} p(mu) dmu."""
        return self._moment(lambda m: 1.0, lo=np.pi / 2, hi=np.pi)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params().items())
        return f"{type(self).__name__}({args})"


class Isotropic(PhaseFunction):
    """p = 1 / (4 pi)."""

    model = "isotropic"

    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        return np.full(np.shape(mu), 1.0 / FOUR_PI)

    def mean_cosine(self) -> float:
        return 0.0

    def backscatter_fraction(self) -> float:
        return 0.5


class HenyeyGreenstein(PhaseFunction):
    """Henyey-Greenstein: p(mu) = (1 - g^2) / (4 pi (1 + g^2 - 2 g mu)^{3/2}).

    Parameters
    ----------
    g : float
        Asymmetry parameter (mean cosine), -1 < g < 1.
    """

    model = "hg"

    def __init__(self, g: float):
        g = float(g)
        if not np.isfinite(g) or abs(g) >= 1.0:
            raise ConfigError(f"|g| must be < 1, got {g}", key="phase.g")
        self.g = g

    def params(self) -> dict[str, float]:
        return {"g": self.g}

    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        mu = np.asarray(mu, dtype=np.float64)
        g = self.g
        return (1.0 - g * g) / (FOUR_PI * (1.0 + g * g - 2.0 * g * mu) ** 1.5)

    def mean_cosine(self) -> float:
        return self.g

    def backscatter_fraction(self) -> float:
        g = self.g
        if abs(g) < 1e-9:
            return 0.5
        return (1.0 - g) / (2.0 * g) * ((1.0 + g) / np.sqrt(1.0 + g * g) - 1.0)
