"""Scene description: camera, lights, surfaces, the ChArUco target board, and the TOML loaders."""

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
from uwlab.scene.scene import Rig, Scene
from uwlab.scene.surfaces import DepthMap, Plane, Surface, SurfaceHit

__all__ = [
    "BLACK_SQUARE",
    "CLASS_NAMES",
    "MARKER_BLACK",
    "MARKER_WHITE",
    "OUTSIDE",
    "WHITE_SQUARE",
    "Board",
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
]
