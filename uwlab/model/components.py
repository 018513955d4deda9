"""The four components of model.md on precomputed geometry, per channel.

Everything here is a function of (geometry, water): nothing is re-traced, so the
calibration fit can call these for many waters on one geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import map_coordinates

from uwlab.model import kernels
from uwlab.model.geometry import Geometry, light_geometry
from uwlab.model.tables import LightTable, PhaseTable
from uwlab.optics.water import Water


@dataclass(frozen=True)
class Quadrature:
    """Node counts of the quadratures; ``fast`` is the default, ``exact`` the reference."""

    bs_nodes: int = 8  # Gauss-Legendre nodes per backscatter panel
    bs_max_width: float = 0.35  # widest backscatter panel in phi [rad]
    isc_nodes: int = 4  # Gauss-Legendre nodes per illumination-scatter panel
    isc_phi: int = 16  # azimuths of the illumination-scatter directions
    isc_psi_ratio: float = 2.5  # growth of the graded psi panels
    isc_points: int = 600  # surface points on which E_sc is evaluated (then interpolated)

    @classmethod
    def named(cls, quality: str) -> Quadrature:
        if quality == "fast":
            return cls()
        if quality == "exact":
            return cls(bs_nodes=24, bs_max_width=0.15, isc_nodes=8, isc_phi=32, isc_psi_ratio=1.8, isc_points=0)
        raise ValueError(f"quality must be 'fast' or 'exact', got {quality!r}")


GAMMA_EDGES = np.array(
    [0.0, 1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.3, np.pi / 2,
     1.9, 2.3, 2.7, np.pi]
)


def direct_gain(geom: Geometry, water: Water) -> NDArray[np.float64]:
    """Diagonal of Gamma_dir (N, C): E / pi * exp(-c D); 0 where no surface."""
    c = water.extinction
    e = geom.light_geom.irradiance(geom.lights.intensity, c)
    d = np.where(geom.valid, geom.range, 0.0)
    g = e / np.pi * np.exp(-d[:, None] * c[None, :])
    g[~geom.valid] = 0.0
    return g


def emission_direct(geom: Geometry, water: Water) -> NDArray[np.float64]:
    """Attenuated radiance of emissive surfaces, L_e exp(-c D) (N, C)."""
    c = water.extinction
    d = np.where(geom.valid, geom.range, 0.0)
    out = geom.hit.emission * np.exp(-d[:, None] * c[None, :])
    out[~geom.valid] = 0.0
    return out


def backscatter_rays(
    dirs: NDArray[np.float64],
    tmax: NDArray[np.float64],
    water: Water,
    lights: LightTable,
    *,
    quad: Quadrature = Quadrature(),
) -> NDArray[np.float64]:
    """Backscatter radiance (N, C) along rays from the pinhole up to range ``tmax`` (inf ok)."""
    pt = PhaseTable.of(water.phase)
    gx, gw = np.polynomial.legendre.leggauss(quad.bs_nodes)
    if lights.n_lights == 0 or not np.any(water.scattering > 0):
        return np.zeros((dirs.shape[0], water.n_channels))
    return kernels.backscatter_rays(
        np.ascontiguousarray(dirs, dtype=np.float64),
        np.ascontiguousarray(tmax, dtype=np.float64),
        water.scattering,
        water.extinction,
        lights.position,
        lights.axis,
        lights.intensity,
        lights.profile,
        lights.support,
        lights.kink,
        pt.log_psi0,
        pt.dlog,
        pt.log_p,
        gx,
        gw,
        quad.bs_max_width,
    )


def backscatter(geom: Geometry, water: Water, *, quad: Quadrature = Quadrature()) -> NDArray[np.float64]:
    """Backscatter (N, C) of every pixel's centre ray, up to its surface (or to infinity)."""
    return backscatter_rays(geom.rays, geom.range, water, geom.lights, quad=quad)


def scatter_irradiance_points(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    water: Water,
    lights: LightTable,
    *,
    quad: Quadrature = Quadrature(),
) -> NDArray[np.float64]:
    """E_sc (N, C) [W/m^2]: irradiance at surface points from light scattered once in the water."""
    if lights.n_lights == 0 or points.shape[0] == 0 or not np.any(water.scattering > 0):
        return np.zeros((points.shape[0], water.n_channels))
    pt = PhaseTable.of(water.phase)
    gx, gw = np.polynomial.legendre.leggauss(quad.isc_nodes)
    return kernels.illumination_scatter_points(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(normals, dtype=np.float64),
        water.scattering,
        water.extinction,
        lights.position,
        lights.axis,
        lights.intensity,
        lights.profile,
        pt.log_psi0,
        pt.dlog,
        pt.log_p,
        gx,
        gw,
        GAMMA_EDGES,
        quad.isc_phi,
        quad.isc_psi_ratio,
    )


def scatter_irradiance(geom: Geometry, water: Water, *, quad: Quadrature = Quadrature()) -> NDArray[np.float64]:
    """E_sc (N, C) at every pixel's surface point.

    E_sc is smooth over a surface: it is evaluated on a coarse grid of about
    ``quad.isc_points`` pixels and interpolated bilinearly; pixels whose four grid
    neighbours are not all on the surface, or differ in range by more than 5 %, are
    evaluated directly. ``isc_points = 0`` evaluates every pixel.
    """
    h, w = geom.shape
    nc = water.n_channels
    valid = geom.valid
    out = np.zeros((geom.n_pixels, nc))
    pts = geom.points
    if quad.isc_points <= 0 or h * w <= 4 * quad.isc_points:
        idx = np.nonzero(valid)[0]
        out[idx] = scatter_irradiance_points(pts[idx], geom.hit.normal[idx], water, geom.lights, quad=quad)
        return out
    step = max(2, int(np.ceil(np.sqrt(h * w / quad.isc_points))))
    gy = np.arange(0, h + step - 1, step).clip(max=h - 1)
    gxs = np.arange(0, w + step - 1, step).clip(max=w - 1)
    gy = np.unique(gy)
    gxs = np.unique(gxs)
    grid_flat = (gy[:, None] * w + gxs[None, :]).reshape(-1)
    gvalid = valid[grid_flat]
    gvals = np.zeros((grid_flat.size, nc))
    sel = grid_flat[gvalid]
    gvals[gvalid] = scatter_irradiance_points(pts[sel], geom.hit.normal[sel], water, geom.lights, quad=quad)
    gvals = gvals.reshape(gy.size, gxs.size, nc)
    gmask = gvalid.reshape(gy.size, gxs.size).astype(np.float64)
    grange = np.where(gvalid, geom.range[grid_flat], 0.0).reshape(gy.size, gxs.size)
    # fractional grid coordinates of every pixel
    yy = np.interp(np.arange(h), gy, np.arange(gy.size))
    xx = np.interp(np.arange(w), gxs, np.arange(gxs.size))
    cy, cx = np.meshgrid(yy, xx, indexing="ij")
    coords = np.stack([cy.reshape(-1), cx.reshape(-1)])
    wsum = map_coordinates(gmask, coords, order=1, mode="nearest")
    # a pixel needs direct evaluation when a grid neighbour is off-surface or far in range
    y0 = np.floor(cy).astype(int).reshape(-1)
    x0 = np.floor(cx).astype(int).reshape(-1)
    y1 = np.minimum(y0 + 1, gy.size - 1)
    x1 = np.minimum(x0 + 1, gxs.size - 1)
    corners_ok = gmask[y0, x0] * gmask[y0, x1] * gmask[y1, x0] * gmask[y1, x1] > 0
    rng = np.where(valid, geom.range, 1.0)
    rmax = np.maximum.reduce([grange[y0, x0], grange[y0, x1], grange[y1, x0], grange[y1, x1]])
    rmin = np.minimum.reduce([grange[y0, x0], grange[y0, x1], grange[y1, x0], grange[y1, x1]])
    smooth = corners_ok & ((rmax - rmin) <= 0.05 * rng)
    for ch in range(nc):
        num = map_coordinates(gvals[..., ch] * gmask, coords, order=1, mode="nearest")
        out[:, ch] = np.divide(num, wsum, out=np.zeros_like(num), where=wsum > 0)
    refine = np.nonzero(valid & ~smooth)[0]
    if refine.size:
        out[refine] = scatter_irradiance_points(pts[refine], geom.hit.normal[refine], water, geom.lights, quad=quad)
    out[~valid] = 0.0
    return out


def scatter_gain(geom: Geometry, water: Water, *, quad: Quadrature = Quadrature()) -> NDArray[np.float64]:
    """Diagonal of Gamma_isc (N, C): E_sc / pi * exp(-c D)."""
    c = water.extinction
    e = scatter_irradiance(geom, water, quad=quad)
    d = np.where(geom.valid, geom.range, 0.0)
    g = e / np.pi * np.exp(-d[:, None] * c[None, :])
    g[~geom.valid] = 0.0
    return g


__all__ = [
    "Quadrature",
    "backscatter",
    "backscatter_rays",
    "direct_gain",
    "emission_direct",
    "light_geometry",
    "scatter_gain",
    "scatter_irradiance",
    "scatter_irradiance_points",
]
