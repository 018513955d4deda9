"""Pinhole camera with OpenCV intrinsics and distortion (camera frame = OpenCV's)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.errors import ConfigError


@dataclass(frozen=True)
class Camera:
    """Pinhole camera at the origin looking along +z (+x right, +y down).

    Pixel (u, v) has its centre at integer coordinates; (0, 0) is the centre of the
    top-left pixel. ``dist`` is (k1, k2, p1, p2, k3) in OpenCV order.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ConfigError(f"width and height must be > 0, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ConfigError(f"fx and fy must be > 0, got {self.fx}, {self.fy}")
        d = tuple(float(x) for x in self.dist)
        if len(d) not in (4, 5, 8, 12, 14):
            raise ConfigError(f"dist must have 4, 5, 8, 12 or 14 terms, got {len(d)}", key="dist")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "dist", d)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W)."""
        return (self.height, self.width)

    @property
    def K(self) -> NDArray[np.float64]:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distorted(self) -> bool:
        return any(x != 0.0 for x in self.dist)

    def normalised(self, u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Undistorted normalised image coordinates (x, y) of pixel positions, (..., 2)."""
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        shape = np.broadcast(u, v).shape
        pts = np.stack(np.broadcast_arrays(u, v), axis=-1).reshape(-1, 1, 2)
        if self.distorted:
            xy = cv2.undistortPoints(
                pts,
                self.K,
                np.asarray(self.dist),
                R=None,
                P=None,
                criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
            ).reshape(-1, 2)
        else:
            xy = np.empty((pts.shape[0], 2))
            xy[:, 0] = (pts[:, 0, 0] - self.cx) / self.fx
            xy[:, 1] = (pts[:, 0, 1] - self.cy) / self.fy
        return np.asarray(xy.reshape(*shape, 2), dtype=np.float64)

    def rays_at(self, u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Unit ray directions (..., 3) through pixel positions (u, v)."""
        xy = self.normalised(u, v)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    @cached_property
    def _pixel_grid(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        return u, v

    def rays(self) -> NDArray[np.float64]:
        """Unit ray through every pixel centre, (H, W, 3) float64."""
        u, v = self._pixel_grid
        return self.rays_at(u, v)

    def pixel_solid_angle(self) -> NDArray[np.float64]:
        """Solid angle [sr] of every pixel's viewing cone, (H, W).

        Omega = |det d(x, y)/d(u, v)| / (1 + x^2 + y^2)^{3/2} for undistorted normalised
        coordinates (x, y); the Jacobian is 1/(fx fy) without distortion.
        """
        u, v = self._pixel_grid
        xy = self.normalised(u, v)
        r2 = 1.0 + xy[..., 0] ** 2 + xy[..., 1] ** 2
        if not self.distorted:
            jac = np.full(u.shape, 1.0 / (self.fx * self.fy))
        else:
            h = 0.5
            dxu = (self.normalised(u + h, v) - self.normalised(u - h, v)) / (2 * h)
            dxv = (self.normalised(u, v + h) - self.normalised(u, v - h)) / (2 * h)
            jac = np.abs(dxu[..., 0] * dxv[..., 1] - dxu[..., 1] * dxv[..., 0])
        return jac / r2**1.5

    def project(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Pixel positions (..., 2) of camera-frame points (..., 3) (with distortion)."""
        p = np.asarray(points, dtype=np.float64)
        shape = p.shape[:-1]
        if not self.distorted:
            q = p.reshape(-1, 3)
            out = np.stack(
                [self.fx * q[:, 0] / q[:, 2] + self.cx, self.fy * q[:, 1] / q[:, 2] + self.cy],
                axis=1,
            )
            return out.reshape(*shape, 2)
        uv, _ = cv2.projectPoints(
            p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, np.asarray(self.dist)
        )
        return np.asarray(uv.reshape(*shape, 2), dtype=np.float64)
