"""A scene: camera, sensor, lights, water and surfaces (what `uwlab simulate` renders)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from uwlab.errors import ConfigError, GeometryError
from uwlab.optics.water import Water
from uwlab.scene.camera import Camera
from uwlab.scene.lights import Light
from uwlab.scene.surfaces import Plane, Surface

if TYPE_CHECKING:
    from uwlab.sensor.params import SensorParams

#: scattering orders the model computes (``[model] orders``): the paper's single
#: scattering, or every order (issue 10, ADR 0006)
ORDERS = ("single", "multiple")
DEFAULT_ORDERS = "multiple"


def _check_orders(orders: str | None, key: str) -> None:
    if orders is not None and orders not in ORDERS:
        raise ConfigError(f"must be one of {', '.join(ORDERS)}; got {orders!r}", key=key)


@dataclass
class Rig:
    """Camera, optional sensor and lights, as in rig.toml."""

    camera: Camera
    lights: list[Light]
    sensor: SensorParams | None = None
    #: ``[model] orders`` of rig.toml; None: not given (the scene's or the default applies)
    orders: str | None = None

    def __post_init__(self) -> None:
        _check_orders(self.orders, "model.orders")


@dataclass
class Scene:
    """Everything the model needs to render an image."""

    rig: Rig
    water: Water
    surfaces: list[Surface] = field(default_factory=list)
    #: ``[model] orders`` of scene.toml; None: the rig's, else :data:`DEFAULT_ORDERS`
    orders: str | None = None

    def __post_init__(self) -> None:
        _check_orders(self.orders, "model.orders")
        nc = self.water.n_channels
        for light in self.rig.lights:
            if light.intensity.size != nc:
                raise ConfigError(
                    f"has {light.intensity.size} channels, the water has {nc}",
                    key=f"lights.{light.name}.intensity",
                )
        for s in self.surfaces:
            for attr in ("albedo", "radiance"):
                val = getattr(s, attr, None)
                if val is not None and np.shape(val)[-1] != nc:
                    raise ConfigError(
                        f"has {np.shape(val)[-1]} channels, the water has {nc}",
                        key=f"surfaces.{s.name}.{attr}",
                    )
        self.check_geometry()

    @property
    def camera(self) -> Camera:
        return self.rig.camera

    @property
    def lights(self) -> list[Light]:
        return self.rig.lights

    @property
    def model_orders(self) -> str:
        """The scattering orders to compute: the scene's, else the rig's, else "multiple"."""
        return self.orders or self.rig.orders or DEFAULT_ORDERS

    @property
    def n_channels(self) -> int:
        return self.water.n_channels

    def check_geometry(self) -> None:
        """Reject impossible set-ups: a light on or behind a plane's front face."""
        for s in self.surfaces:
            if not isinstance(s, Plane):
                continue
            for light in self.lights:
                d = s.signed_distance(light.position[None])[0]
                rel = light.position - s.center
                inside_extent = (
                    abs(rel @ s.u_axis) <= s.size[0] / 2 and abs(rel @ s.v_axis) <= s.size[1] / 2
                )
                if abs(d) < 1e-6 and inside_extent:
                    raise GeometryError(f"light '{light.name}' lies on surface '{s.name}'")
