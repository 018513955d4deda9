"""Optical properties of water: coefficients, presets and phase functions (pure functions)."""

from uwlab.optics.config import phase_from_config, phase_to_config
from uwlab.optics.jerlov import (
    JERLOV_TYPES,
    PartialBandWarning,
    jerlov_at,
    jerlov_effective,
    jerlov_spectral,
    preset_names,
    water_from_preset,
)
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
from uwlab.optics.spectral import (
    DEFAULT_CAMERA,
    EffectiveIOP,
    band_weights,
    camera_names,
    camera_sensitivity,
    effective_coefficients,
)
from uwlab.optics.water import Water
from uwlab.optics.water_toml import (
    WATER_SCHEMA,
    dump_water,
    load_water,
    load_water_file,
    water_to_table,
)

__all__ = [
    "DEFAULT_CAMERA",
    "EffectiveIOP",
    "JERLOV_TYPES",
    "PartialBandWarning",
    "band_weights",
    "camera_names",
    "camera_sensitivity",
    "effective_coefficients",
    "jerlov_at",
    "jerlov_effective",
    "jerlov_spectral",
    "preset_names",
    "water_from_preset",
    "FournierForand",
    "HenyeyGreenstein",
    "Isotropic",
    "PhaseFunction",
    "PhaseTable",
    "Petzold",
    "Tabulated",
    "TwoTermHG",
    "WATER_SCHEMA",
    "Water",
    "dump_water",
    "load_water",
    "load_water_file",
    "phase_from_config",
    "phase_to_config",
    "water_to_table",
]
