"""Lambertian surfaces seen by the camera: finite textured planes and depth maps.

Every surface answers :meth:`Surface.intersect` for rays leaving the pinhole: the range
t along the ray, the front normal (towards the camera), the albedo and the emitted
radiance (non-zero only for emissive surfaces) per channel.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from uwlab.errors import ConfigError, GeometryError


@dataclass
class SurfaceHit:
    """Where rays meet a surface; arrays over N rays (t = inf where missed)."""

    t: NDArray[np.float64]  # (N,)
    normal: NDArray[np.float64]  # (N, 3), front side, towards the camera
    albedo: NDArray[np.float64]  # (N, C) in [0, 1]
    emission: NDArray[np.float64]  # (N, C) Lambertian radiance [W m^-2 sr^-1]

    @classmethod
    def empty(cls, n: int, channels: int) -> SurfaceHit:
        return cls(
            np.full(n, np.inf),
            np.zeros((n, 3)),
            np.zeros((n, channels)),
            np.zeros((n, channels)),
        )

    def merge_nearest(self, other: SurfaceHit) -> None:
        """Keep, per ray, whichever hit is nearer (in place)."""
        closer = other.t < self.t
        self.t[closer] = other.t[closer]
        self.normal[closer] = other.normal[closer]
        self.albedo[closer] = other.albedo[closer]
        self.emission[closer] = other.emission[closer]


def sample_bilinear(
    image: NDArray[np.float64], x: NDArray[np.float64], y: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Bilinear lookup of ``image`` (H, W, C) at continuous texel coordinates.

    Texel (i, j) has its centre at x = i, y = j; coordinates are clamped to the edge.
    Returns (N, C).
    """
    img = np.ascontiguousarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[:, :, None]
    xs = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
    ys = np.ascontiguousarray(y, dtype=np.float64).reshape(-1)
    return _sample_bilinear(img, xs, ys)  # type: ignore[no-any-return]


@nb.njit(cache=True)
def _sample_bilinear(image, x, y):  # type: ignore[no-untyped-def]
    """:func:`sample_bilinear` compiled: one pass over the points, no temporaries."""
    h, w, nc = image.shape
    n = x.size
    out = np.empty((n, nc))
    for i in range(n):
        xi = min(max(x[i], 0.0), w - 1.0)
        yi = min(max(y[i], 0.0), h - 1.0)
        x0 = min(int(math.floor(xi)), max(w - 2, 0))
        y0 = min(int(math.floor(yi)), max(h - 2, 0))
        x1 = min(x0 + 1, w - 1)
        y1 = min(y0 + 1, h - 1)
        fx = xi - x0
        fy = yi - y0
        for ch in range(nc):
            top = image[y0, x0, ch] * (1 - fx) + image[y0, x1, ch] * fx
            bottom = image[y1, x0, ch] * (1 - fx) + image[y1, x1, ch] * fx
            out[i, ch] = top * (1 - fy) + bottom * fy
    return out


@nb.njit(cache=True)
def _plane_hits(dirs, normal, offset, corner, u, v, size_u, size_v):  # type: ignore[no-untyped-def]
    """Ray parameter t and plane coordinates (s, t) in [0, 1] of rays from the pinhole
    hitting a plane's front side, and whether they do (:meth:`Plane.intersect`)."""
    n = dirs.shape[0]
    t = np.empty(n)
    s = np.empty(n)
    tt = np.empty(n)
    ok = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        d0, d1, d2 = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        denom = d0 * normal[0] + d1 * normal[1] + d2 * normal[2]
        if denom < 0.0:
            ti = offset / denom
        else:
            ti = math.inf
        r0 = d0 * ti - corner[0]
        r1 = d1 * ti - corner[1]
        r2 = d2 * ti - corner[2]
        si = (r0 * u[0] + r1 * u[1] + r2 * u[2]) / size_u
        ti_v = (r0 * v[0] + r1 * v[1] + r2 * v[2]) / size_v
        t[i] = ti
        s[i] = si
        tt[i] = ti_v
        ok[i] = denom < 0.0 and ti > 0.0 and 0.0 <= si <= 1.0 and 0.0 <= ti_v <= 1.0
    return t, s, tt, ok


class Surface(ABC):
    """A surface the camera can see."""

    name: str = "surface"

    @abstractmethod
    def intersect(self, dirs: NDArray[np.float64], channels: int) -> SurfaceHit:
        """Hits of unit rays ``dirs`` (N, 3) from the pinhole."""

    @property
    def emissive(self) -> bool:
        return False


def _channels_of(arr: NDArray[np.float64] | None) -> int | None:
    return None if arr is None else int(arr.shape[-1])


@dataclass
class Plane(Surface):
    """A finite, one-sided textured rectangle.

    Texel (0, 0) is the corner ``center - u*w/2 - v*h/2``; columns increase along
    ``u_axis``, rows along ``v_axis``; texel centres at ((i + 0.5)/W, (j + 0.5)/H) of the
    extent. Exactly one of albedo (uniform (C,) or map (Ht, Wt, C)) or radiance.
    """

    center: NDArray[np.float64]
    u_axis: NDArray[np.float64]
    v_axis: NDArray[np.float64]
    size: tuple[float, float]
    albedo: NDArray[np.float64] | None = None  # (C,) or (Ht, Wt, C)
    radiance: NDArray[np.float64] | None = None  # (C,) or (Ht, Wt, C)
    name: str = "plane"

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, dtype=np.float64).reshape(3)
        u = np.asarray(self.u_axis, dtype=np.float64).reshape(3)
        v = np.asarray(self.v_axis, dtype=np.float64).reshape(3)
        if np.linalg.norm(u) == 0 or np.linalg.norm(v) == 0:
            raise ConfigError("u_axis and v_axis must be non-zero", key=f"surfaces.{self.name}")
        u = u / np.linalg.norm(u)
        v = v / np.linalg.norm(v)
        n = np.cross(u, v)
        if np.linalg.norm(n) < 1e-9:
            raise ConfigError("u_axis and v_axis must not be parallel", key=f"surfaces.{self.name}")
        n /= np.linalg.norm(n)
        self.u_axis, self.v_axis = u, v
        w, h = (float(s) for s in self.size)
        if not (w > 0 and h > 0):
            raise ConfigError(
                f"must be > 0, got {list(self.size)}", key=f"surfaces.{self.name}.size_m"
            )
        self.size = (w, h)
        offset = float(n @ self.center)
        if abs(offset) < 1e-9:
            raise GeometryError(f"plane '{self.name}' contains the camera pinhole")
        # front normal faces the pinhole (origin)
        self.normal = n if offset < 0 else -n
        if (self.albedo is None) == (self.radiance is None):
            raise ConfigError(
                "give exactly one of albedo(_map) or radiance(_map)", key=f"surfaces.{self.name}"
            )
        for attr in ("albedo", "radiance"):
            val = getattr(self, attr)
            if val is not None:
                val = np.asarray(val, dtype=np.float64)
                if val.ndim not in (1, 3):
                    raise ConfigError(
                        f"must be (C,) or (H, W, C), got {val.shape}",
                        key=f"surfaces.{self.name}.{attr}",
                    )
                setattr(self, attr, val)
        if self.albedo is not None and (np.any(self.albedo < 0) or np.any(self.albedo > 1)):
            raise ConfigError("albedo must lie in [0, 1]", key=f"surfaces.{self.name}.albedo")

    @property
    def emissive(self) -> bool:
        return self.radiance is not None

    @property
    def corner(self) -> NDArray[np.float64]:
        return self.center - self.u_axis * self.size[0] / 2 - self.v_axis * self.size[1] / 2

    def _lookup(
        self, tex: NDArray[np.float64], s: NDArray[np.float64], t: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        if tex.ndim == 1:
            return np.broadcast_to(tex, (s.size, tex.size)).copy()
        h, w = tex.shape[:2]
        return sample_bilinear(tex, s * w - 0.5, t * h - 0.5)

    def intersect(self, dirs: NDArray[np.float64], channels: int) -> SurfaceHit:
        dirs = np.ascontiguousarray(dirs, dtype=np.float64).reshape(-1, 3)
        hit = SurfaceHit.empty(dirs.shape[0], channels)
        # front side only: rays travel against the front normal
        t, s, tt, ok = _plane_hits(
            dirs,
            np.asarray(self.normal, dtype=np.float64),
            float(np.asarray(self.center, dtype=np.float64) @ self.normal),
            np.asarray(self.corner, dtype=np.float64),
            np.asarray(self.u_axis, dtype=np.float64),
            np.asarray(self.v_axis, dtype=np.float64),
            float(self.size[0]),
            float(self.size[1]),
        )
        idx = np.nonzero(ok)[0]
        hit.t[idx] = t[idx]
        hit.normal[idx] = self.normal
        if self.albedo is not None:
            hit.albedo[idx] = self._lookup(self.albedo, s[idx], tt[idx])
        if self.radiance is not None:
            hit.emission[idx] = self._lookup(self.radiance, s[idx], tt[idx])
        return hit

    def signed_distance(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Distance of points in front of the plane (positive on the camera's side)."""
        return (np.asarray(points) - self.center) @ self.normal


@dataclass
class DepthMap(Surface):
    """Per-pixel Z (OpenCV camera-frame Z, metres) of the camera's own image.

    NaN or 0 means no surface. Normals come from the depth map's 3-D points.
    ``albedo`` is uniform (C,) or a map (H, W, C) of the image's size; ``radiance`` makes
    it emissive instead.
    """

    depth: NDArray[np.float64]
    rays: NDArray[np.float64]  # (H, W, 3) unit pixel rays of the camera
    albedo: NDArray[np.float64] | None = None
    radiance: NDArray[np.float64] | None = None
    name: str = "depth_map"

    def __post_init__(self) -> None:
        z = np.asarray(self.depth, dtype=np.float64)
        if z.ndim != 2 or z.shape != self.rays.shape[:2]:
            raise ConfigError(
                f"depth must be (H, W) like the image {self.rays.shape[:2]}, got {z.shape}",
                key=f"surfaces.{self.name}",
            )
        z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
        self.depth = z
        if (self.albedo is None) == (self.radiance is None):
            raise ConfigError(
                "give exactly one of albedo(_map) or radiance(_map)", key=f"surfaces.{self.name}"
            )
        for attr in ("albedo", "radiance"):
            val = getattr(self, attr)
            if val is not None:
                val = np.asarray(val, dtype=np.float64)
                if val.ndim == 3 and val.shape[:2] != z.shape:
                    raise ConfigError(
                        f"{attr}_map must be {z.shape} like the depth map, got {val.shape[:2]}",
                        key=f"surfaces.{self.name}.{attr}_map",
                    )
                setattr(self, attr, val)
        self.points = self.rays * (z / self.rays[..., 2])[..., None]
        self.normals = depth_normals(self.points)

    @property
    def emissive(self) -> bool:
        return self.radiance is not None

    def intersect(self, dirs: NDArray[np.float64], channels: int) -> SurfaceHit:
        """Pixel-aligned hits: ``dirs`` must be the camera's pixel rays (H*W, 3)."""
        h, w = self.depth.shape
        dirs = np.asarray(dirs).reshape(-1, 3)
        if dirs.shape[0] != h * w:
            raise GeometryError("a depth-map surface is sampled only along the camera's pixel rays")
        hit = SurfaceHit.empty(h * w, channels)
        z = self.depth.reshape(-1)
        ok = np.isfinite(z)
        every = bool(ok.all())  # no holes: plain copies, no masked gathers
        sel = slice(None) if every else ok
        hit.t[sel] = (z / dirs[:, 2])[sel]
        hit.normal[sel] = self.normals.reshape(-1, 3)[sel]
        for attr, target in (("albedo", hit.albedo), ("radiance", hit.emission)):
            val = getattr(self, attr)
            if val is None:
                continue
            full = np.broadcast_to(val, (h, w, channels)).reshape(-1, channels)
            target[sel] = full[sel]
        return hit


def depth_normals(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit normals (H, W, 3) of a depth map's 3-D points, oriented towards the camera.

    Central differences inside, one-sided at the borders and next to holes (NaN).
    """
    p = points
    du = np.gradient(p, axis=1)
    dv = np.gradient(p, axis=0)
    # where a neighbour is a hole, fall back to one-sided differences
    for axis, d in ((1, du), (0, dv)):
        fwd = np.roll(p, -1, axis=axis) - p
        bwd = p - np.roll(p, 1, axis=axis)
        bad = ~np.isfinite(d)
        d[bad] = np.where(np.isfinite(fwd), fwd, bwd)[bad]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
    facing = np.sum(n * p, axis=-1, keepdims=True) > 0
    n = np.where(facing, -n, n)
    return n
