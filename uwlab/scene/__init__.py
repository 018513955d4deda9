"""Scene description: camera, lights, surfaces, and the TOML loaders."""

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
]
