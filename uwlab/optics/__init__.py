"""Optical properties of water: coefficients, presets and phase functions (pure functions)."""

from uwlab.optics.phase import HenyeyGreenstein, Isotropic, PhaseFunction
from uwlab.optics.water import Water

__all__ = ["HenyeyGreenstein", "Isotropic", "PhaseFunction", "Water"]
