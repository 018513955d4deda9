"""Optical properties of water: coefficients, presets and phase functions (pure functions)."""

from uwlab.optics.config import phase_from_config, phase_to_config
from uwlab.optics.phase import (
    FournierForand,
    HenyeyGreenstein,
    Isotropic,
    Petzold,
    PhaseFunction,
    PhaseTable,
    Tabulated,
    TwoTermHG,
)
from uwlab.optics.water import Water

__all__ = [
    "FournierForand",
    "HenyeyGreenstein",
    "Isotropic",
    "PhaseFunction",
    "PhaseTable",
    "Petzold",
    "Tabulated",
    "TwoTermHG",
    "Water",
    "phase_from_config",
    "phase_to_config",
]
