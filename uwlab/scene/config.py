"""The TOML loaders and writers of rig.toml, water.toml and scene.toml, under their old name.

The code lives in its rooms: :mod:`uwlab.io.toml` (read and write TOML),
:mod:`uwlab.io.config_reader` (validating reader), :mod:`uwlab.optics.water_toml` (water),
:mod:`uwlab.scene.rig_toml` (rig) and :mod:`uwlab.scene.scene_toml` (scene). This module
re-exports their public names so ``from uwlab.scene.config import load_scene`` keeps working;
new code imports from :mod:`uwlab.scene` (or :mod:`uwlab.optics` for the water).
"""

from __future__ import annotations

from uwlab.io.toml import dumps_toml, read_toml
from uwlab.optics.water_toml import (
    WATER_SCHEMA,
    dump_water,
    load_water,
    load_water_file,
    water_to_table,
)
from uwlab.scene.rig_toml import BAYER_PATTERNS, RIG_SCHEMA, dump_rig, load_rig, rig_to_table
from uwlab.scene.scene_toml import (
    GEOMETRY_TOL_M,
    SCENE_SCHEMA,
    check_scene_geometry,
    dump_scene,
    load_scene,
    scene_to_table,
)

__all__ = [
    "BAYER_PATTERNS",
    "GEOMETRY_TOL_M",
    "RIG_SCHEMA",
    "SCENE_SCHEMA",
    "WATER_SCHEMA",
    "check_scene_geometry",
    "dump_rig",
    "dump_scene",
    "dump_water",
    "dumps_toml",
    "load_rig",
    "load_scene",
    "load_water",
    "load_water_file",
    "read_toml",
    "rig_to_table",
    "scene_to_table",
    "water_to_table",
]
