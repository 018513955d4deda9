"""The four components of model.md on precomputed geometry, per channel.

Everything here is a function of (geometry, water): nothing is re-traced, so the
calibration fit can call these for many waters on one geometry.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uwlab.model import kernels
from uwlab.model.geometry import Geometry, light_geometry
from uwlab.model.smooth_fields import interpolate_smooth, interpolate_surface_adaptive
from uwlab.model.tables import LightTable
from uwlab.optics.phase import PhaseTable
from uwlab.optics.water import Water


@dataclass(frozen=True)
class Quadrature:
    """Node counts of the quadratures; ``fast`` is the default, ``exact`` the reference."""

    bs_nodes: int = 5  # Gauss-Legendre nodes per backscatter panel
    bs_max_width: float = 0.7  # widest backscatter panel in phi [rad]
    bs_step: int = 3  # 1: backscatter evaluated at every pixel (else an adaptive grid)
    bs_points: int = 4000  # pixels of the backscatter's first grid (then refined)
    bs_tol: float = 3e-5  # relative interpolation error at which its grid stops refining
    isc_nodes: int = 3  # Gauss-Legendre nodes per illumination-scatter panel
    isc_phi: int = 10  # azimuths of the illumination-scatter directions
    isc_psi_ratio: float = 3.5  # growth of the graded psi panels
    isc_points: int = 300  # surface points of E_sc's first grid (then refined, interpolated)
    isc_tol: float = 2e-3  # relative interpolation error at which E_sc's grid stops refining

    @classmethod
    def named(cls, quality: str) -> Quadrature:
        if quality == "fast":
            return cls()
        if quality == "exact":
            return cls(
                bs_nodes=16,
                bs_max_width=0.2,
                bs_step=1,
                isc_nodes=6,
                isc_phi=24,
                isc_psi_ratio=2.0,
                isc_points=0,
            )
        raise ValueError(f"quality must be 'fast' or 'exact', got {quality!r}")


GAMMA_EDGES = np.array(
    [
        0.0,
        1e-4,
        3e-4,
        1e-3,
        3e-3,
        0.01,
        0.03,
        0.1,
        0.2,
        0.35,
        0.5,
        0.75,
        1.0,
        1.3,
        np.pi / 2,
        1.9,
        2.3,
        2.7,
        np.pi,
    ]
)


def direct_gain(geom: Geometry, water: Water) -> NDArray[np.float64]:
    """Diagonal of Gamma_dir (N, C): E / pi * exp(-c D); 0 where no surface."""
    c = water.extinction
    g = geom.irradiance(c) / np.pi * geom.attenuation(c)
    g[~geom.valid] = 0.0
    return g


def emission_direct(geom: Geometry, water: Water) -> NDArray[np.float64]:
    """Attenuated radiance of emissive surfaces, L_e exp(-c D) (N, C)."""
    if not np.any(geom.hit.emission):
        return np.zeros_like(geom.hit.emission)
    out = geom.hit.emission * geom.attenuation(water.extinction)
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
    return backscatter_rays_waters(dirs, tmax, [water], lights, quad=quad)[:, 0]


def _scattering_waters(waters: Sequence[Water]) -> tuple[int, list[int]]:
    """The channel count of ``waters`` (they must agree) and the indices of those that
    scatter (the others' components are zero)."""
    nc = waters[0].n_channels
    if any(w.n_channels != nc for w in waters):
        raise ValueError("the waters must have the same channels")
    return nc, [i for i, w in enumerate(waters) if np.any(w.scattering > 0)]


def _stacked_waters(
    waters: Sequence[Water], live: Sequence[int]
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float, NDArray[np.float64]]:
    """The kernels' water inputs of ``waters[live]``: b and c (W, C), the shared log-psi
    grid of their phase tables (its start and step) and their log p (W, n)."""
    tables = [PhaseTable.log_uniform(waters[i].phase) for i in live]
    b = np.stack([np.asarray(waters[i].scattering, dtype=np.float64) for i in live])
    c = np.stack([np.asarray(waters[i].extinction, dtype=np.float64) for i in live])
    return b, c, tables[0].log_psi0, tables[0].dlog, np.stack([t.log_p for t in tables])


def backscatter_rays_waters(
    dirs: NDArray[np.float64],
    tmax: NDArray[np.float64],
    waters: Sequence[Water],
    lights: LightTable,
    *,
    quad: Quadrature = Quadrature(),
) -> NDArray[np.float64]:
    """Backscatter (N, W, C) of each of ``waters`` (the same channels) along the same rays,
    in one pass of the quadrature (the second water costs about half the first)."""
    nc, live = _scattering_waters(waters)
    out = np.zeros((dirs.shape[0], len(waters), nc))
    if lights.n_lights == 0 or dirs.shape[0] == 0 or not live:
        return out
    b, c, log_psi0, dlog, log_p = _stacked_waters(waters, live)
    gx, gw = np.polynomial.legendre.leggauss(quad.bs_nodes)
    out[:, live] = kernels.backscatter_rays(
        np.ascontiguousarray(dirs, dtype=np.float64),
        np.ascontiguousarray(tmax, dtype=np.float64),
        b,
        c,
        lights.position,
        lights.axis,
        lights.intensity,
        lights.profile,
        lights.support,
        lights.kink,
        log_psi0,
        dlog,
        log_p,
        gx,
        gw,
        quad.bs_max_width,
    )
    return out


def backscatter(
    geom: Geometry, water: Water, *, quad: Quadrature = Quadrature()
) -> NDArray[np.float64]:
    """Backscatter (N, C) of every pixel's centre ray, up to its surface (or to infinity).

    Smooth over each surface and over open water: evaluated on a coarse grid of about
    ``quad.bs_points`` pixels (cells of at least ``quad.bs_step`` pixels), refined where
    bilinear interpolation misses it by more than ``quad.bs_tol`` and down to single
    pixels at silhouettes and depth steps (:func:`interpolate_surface_adaptive` with
    ``surface_only=False``); ``bs_step = 1`` evaluates every pixel.
    """
    return backscatter_waters(geom, [water], quad=quad)[0]


def backscatter_waters(
    geom: Geometry, waters: Sequence[Water], *, quad: Quadrature = Quadrature()
) -> list[NDArray[np.float64]]:
    """:func:`backscatter` of each of ``waters``, in one pass on the same pixels (the grid
    and the pixels evaluated directly depend on the geometry only: each is what it is
    alone)."""
    nw, nc = len(waters), waters[0].n_channels

    def evaluate(idx: NDArray[np.intp]) -> NDArray[np.float64]:
        e = backscatter_rays_waters(geom.rays[idx], geom.range[idx], waters, geom.lights, quad=quad)
        return e.reshape(idx.size, nw * nc)

    h, w = geom.shape
    if quad.bs_step <= 1:
        out = evaluate(np.arange(geom.n_pixels))
    else:
        step = max(quad.bs_step, int(np.ceil(2 * np.sqrt(h * w / max(quad.bs_points, 1)))))
        out = interpolate_surface_adaptive(
            geom, step, evaluate, nw * nc, tol=quad.bs_tol, surface_only=False
        )
    return [np.ascontiguousarray(out[:, i * nc : (i + 1) * nc]) for i in range(nw)]


def scatter_irradiance_points(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    water: Water,
    lights: LightTable,
    *,
    quad: Quadrature = Quadrature(),
) -> NDArray[np.float64]:
    """E_sc (N, C) [W/m^2]: irradiance at surface points from light scattered once in the water."""
    return scatter_irradiance_points_waters(points, normals, [water], lights, quad=quad)[:, 0]


def scatter_irradiance_points_waters(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    waters: Sequence[Water],
    lights: LightTable,
    *,
    quad: Quadrature = Quadrature(),
) -> NDArray[np.float64]:
    """E_sc (N, W, C) of each of ``waters`` (the same channels) at the same points, in one
    pass of the quadrature (its geometry shared: a second water costs about a third of
    the first)."""
    nc, live = _scattering_waters(waters)
    out = np.zeros((points.shape[0], len(waters), nc))
    if lights.n_lights == 0 or points.shape[0] == 0 or not live:
        return out
    b, c, log_psi0, dlog, log_p = _stacked_waters(waters, live)
    gx, gw = np.polynomial.legendre.leggauss(quad.isc_nodes)
    gam_w, gam_s, gam_c, start, rq, rs, wph = kernels.isc_nodes(
        gx, gw, GAMMA_EDGES, quad.isc_psi_ratio, log_psi0, dlog, log_p
    )
    out[:, live] = kernels.illumination_scatter_points(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(normals, dtype=np.float64),
        b,
        c,
        lights.position,
        lights.axis,
        lights.intensity,
        lights.profile,
        lights.profile_cos,
        lights.cos_switch,
        gam_w,
        gam_s,
        gam_c,
        start,
        rq,
        rs,
        wph,
        quad.isc_phi,
    )
    return out


def scatter_irradiance(
    geom: Geometry, water: Water, *, quad: Quadrature = Quadrature()
) -> NDArray[np.float64]:
    """E_sc (N, C) at every pixel's surface point.

    E_sc is smooth over a surface: it is evaluated on a coarse grid of about
    ``quad.isc_points`` pixels, refined where bilinear interpolation misses it by more
    than ``quad.isc_tol`` and at depth steps (:func:`interpolate_surface_adaptive`);
    ``isc_points = 0`` evaluates every pixel.
    """
    return scatter_irradiance_waters(geom, [water], quad=quad)[0]


def scatter_irradiance_waters(
    geom: Geometry, waters: Sequence[Water], *, quad: Quadrature = Quadrature()
) -> list[NDArray[np.float64]]:
    """:func:`scatter_irradiance` of each of ``waters`` on one grid: the points are
    evaluated for all waters at once (:func:`scatter_irradiance_points_waters`) and the
    grid is refined until every water's field meets ``quad.isc_tol``, so each is at least
    as accurate as alone."""
    h, w = geom.shape
    pts = geom.points
    nw, nc = len(waters), waters[0].n_channels

    def evaluate(idx: NDArray[np.intp]) -> NDArray[np.float64]:
        e = scatter_irradiance_points_waters(
            pts[idx], geom.hit.normal[idx], waters, geom.lights, quad=quad
        )
        return e.reshape(idx.size, nw * nc)

    if quad.isc_points <= 0 or h * w <= 4 * quad.isc_points:
        out = np.zeros((geom.n_pixels, nw * nc))
        idx = np.nonzero(geom.valid)[0]
        out[idx] = evaluate(idx)
    else:
        step = max(4, int(np.ceil(2 * np.sqrt(h * w / quad.isc_points))))
        out = interpolate_surface_adaptive(geom, step, evaluate, nw * nc, tol=quad.isc_tol)
    return [np.ascontiguousarray(out[:, i * nc : (i + 1) * nc]) for i in range(nw)]


def scatter_gain(
    geom: Geometry, water: Water, *, quad: Quadrature = Quadrature()
) -> NDArray[np.float64]:
    """Diagonal of Gamma_isc (N, C): E_sc / pi * exp(-c D)."""
    return scatter_gain_of(geom, water, scatter_irradiance(geom, water, quad=quad))


def scatter_gain_of(geom: Geometry, water: Water, e_sc: NDArray[np.float64]) -> NDArray[np.float64]:
    """Gamma_isc (N, C) = E_sc / pi * exp(-c D) of a given E_sc (N, C)."""
    g = e_sc / np.pi * geom.attenuation(water.extinction)
    g[~geom.valid] = 0.0
    return g


__all__ = [
    "Quadrature",
    "backscatter",
    "backscatter_rays",
    "backscatter_rays_waters",
    "backscatter_waters",
    "direct_gain",
    "emission_direct",
    "interpolate_smooth",
    "light_geometry",
    "scatter_gain",
    "scatter_irradiance",
    "scatter_irradiance_points",
    "scatter_irradiance_points_waters",
    "scatter_irradiance_waters",
    "scatter_gain_of",
]
