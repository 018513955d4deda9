"""Scene description: camera, lights, surfaces, the ChArUco target board, and the TOML loaders
of rig and scene.

The water loaders live in :mod:`uwlab.optics.water_toml`; they are re-exported here too,
so ``from uwlab.scene import load_water`` works beside ``load_rig`` and ``load_scene``.
"""

from uwlab.io.toml import dumps_toml, read_toml
from uwlab.optics.water_toml import (
    WATER_SCHEMA,
    dump_water,
    load_water,
    load_water_file,
    water_to_table,
)
from uwlab.scene.board import (
    BLACK_SQUARE,
    CLASS_NAMES,
    MARKER_BLACK,
    MARKER_WHITE,
    OUTSIDE,
    WHITE_SQUARE,
    Board,
)
from uwlab.scene.board_file import board_from_dict, load_board
from uwlab.scene.camera import Camera
from uwlab.scene.lights import (
    CosinePowerProfile,
    IsotropicProfile,
    Light,
    Profile,
    SpotProfile,
    TabulatedProfile,
)
from uwlab.scene.rig_toml import BAYER_PATTERNS, RIG_SCHEMA, dump_rig, load_rig, rig_to_table
from uwlab.scene.scene import Rig, Scene
from uwlab.scene.scene_toml import (
    GEOMETRY_TOL_M,
    SCENE_SCHEMA,
    check_scene_geometry,
    dump_scene,
    load_scene,
    scene_to_table,
)
from uwlab.scene.surfaces import DepthMap, Plane, Surface, SurfaceHit

__all__ = [
    "BLACK_SQUARE",
    "CLASS_NAMES",
    "MARKER_BLACK",
    "MARKER_WHITE",
    "OUTSIDE",
    "WHITE_SQUARE",
    "Board",
    "BAYER_PATTERNS",
    "GEOMETRY_TOL_M",
    "RIG_SCHEMA",
    "SCENE_SCHEMA",
    "WATER_SCHEMA",
    "Camera",
    "CosinePowerProfile",
    "DepthMap",
    "IsotropicProfile",
    "Light",
    "Plane",
    "Profile",
    "Rig",
    "Scene",
    "SpotProfile",
    "Surface",
    "SurfaceHit",
    "TabulatedProfile",
    "board_from_dict",
    "load_board",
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
