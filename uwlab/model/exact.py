"""Brute-force blur by direct quadrature (the reference the fast operator is measured against).

For each pixel, the blur integral of model.md is evaluated in the form the paper writes
it, not through the operator's kernel: at points eta(t) of the line of sight, integrate
over the sphere of incoming directions, trace each direction to the surface it comes from
and take that point's outgoing radiance (albedo E / pi + emission):

    L_blur = int_0^D exp(-c t) int_{4 pi} b p(psi) L_out(x'(omega)) exp(-c r) domega dt.

This is equivalent to the surface-integral form (dA cos theta' / r^2 = domega) and shares
no code with :mod:`uwlab.model.blur`. Plane surfaces only (depth maps are defined only
along pixel rays). Cost grows with pixels x nodes: meant for small images.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError
from uwlab.model.geometry import Geometry, light_geometry
from uwlab.model.tables import LightTable
from uwlab.scene.scene import Scene
from uwlab.scene.surfaces import DepthMap, Plane, SurfaceHit

PSI_EDGES = np.array(
    [
        0.0,
        1e-4,
        1e-3,
        4e-3,
        0.01,
        0.03,
        0.06,
        0.1,
        0.2,
        0.35,
        0.5,
        0.75,
        1.0,
        1.3,
        np.pi / 2,
        2.2,
        np.pi,
    ]
)


def _intersect_from(
    planes: list[Plane], origins: NDArray[np.float64], dirs: NDArray[np.float64], nc: int
) -> SurfaceHit:
    """Nearest front-face hits of rays from arbitrary origins (M, 3) on plane surfaces."""
    m = dirs.shape[0]
    hit = SurfaceHit.empty(m, nc)
    for pl in planes:
        denom = dirs @ pl.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((pl.center - origins) @ pl.normal) / denom
        pts = origins + dirs * t[:, None]
        rel = pts - pl.corner
        s = rel @ pl.u_axis / pl.size[0]
        tt = rel @ pl.v_axis / pl.size[1]
        ok = (denom < 0) & (t > 0) & (s >= 0) & (s <= 1) & (tt >= 0) & (tt <= 1) & (t < hit.t)
        idx = np.nonzero(ok)[0]
        if idx.size == 0:
            continue
        hit.t[idx] = t[idx]
        hit.normal[idx] = pl.normal
        hit.albedo[idx] = 0.0 if pl.albedo is None else pl._lookup(pl.albedo, s[idx], tt[idx])
        hit.emission[idx] = 0.0 if pl.radiance is None else pl._lookup(pl.radiance, s[idx], tt[idx])
    return hit


def exact_blur(
    scene: Scene,
    geom: Geometry,
    *,
    n_t: int = 24,
    n_psi: int = 4,
    n_phi: int = 16,
    pixels: NDArray[np.intp] | None = None,
) -> NDArray[np.float64]:
    """Blur radiance (N, C) of the centre ray of every pixel (or of ``pixels``) by quadrature.

    ``n_t`` Gauss-Legendre nodes in log(D - t), ``n_psi`` per panel of :data:`PSI_EDGES`
    in the scattering angle, ``n_phi`` azimuths.
    """
    if any(isinstance(s, DepthMap) for s in scene.surfaces):
        raise InputError("the exact blur integrates over plane surfaces only")
    planes = [s for s in scene.surfaces if isinstance(s, Plane)]
    water = scene.water
    nc = water.n_channels
    b, c = water.scattering, water.extinction
    lights = LightTable.of(scene.lights)
    out = np.zeros((geom.n_pixels, nc))
    idx = np.arange(geom.n_pixels) if pixels is None else np.asarray(pixels)
    # quadrature nodes
    gx, gw = np.polynomial.legendre.leggauss(n_psi)
    lo, hi = PSI_EDGES[:-1, None], PSI_EDGES[1:, None]
    psi = (0.5 * (hi - lo) * gx[None, :] + 0.5 * (hi + lo)).reshape(-1)
    wpsi = (0.5 * (hi - lo) * gw[None, :]).reshape(-1) * np.sin(psi)
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    wphi = 2 * np.pi / n_phi
    p = water.phase.at_angle(psi)
    tx, tw = np.polynomial.legendre.leggauss(n_t)
    for i in idx:
        if not geom.valid[i]:
            continue
        d = geom.rays[i]
        D = geom.range[i]
        # z = D - t in [D * 1e-7, D], log-uniform
        lz0, lz1 = np.log(D * 1e-7), np.log(D)
        lz = 0.5 * (lz1 - lz0) * tx + 0.5 * (lz1 + lz0)
        z = np.exp(lz)
        wz = 0.5 * (lz1 - lz0) * tw * z
        t = D - z
        # basis around d
        a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(d, a)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        sp, cp = np.sin(psi)[:, None], np.cos(psi)[:, None]
        om = cp[..., None] * d + sp[..., None] * (
            np.cos(phi)[None, :, None] * e1 + np.sin(phi)[None, :, None] * e2
        )
        om = om.reshape(-1, 3)  # (P*F, 3)
        origins = np.repeat((t[:, None] * d[None, :]), om.shape[0], axis=0)
        dirs = np.tile(om, (t.size, 1))
        hit = _intersect_from(planes, origins, dirs, nc)
        ok = np.isfinite(hit.t)
        if not np.any(ok):
            continue
        pts = origins[ok] + dirs[ok] * hit.t[ok, None]
        lg = light_geometry(pts, hit.normal[ok], lights)
        e = lg.irradiance(lights.intensity, c)
        lout = hit.albedo[ok] * e / np.pi + hit.emission[ok]
        w_dir = np.broadcast_to((p * wpsi)[:, None] * wphi, (psi.size, n_phi)).reshape(-1)
        w_all = (wz * np.exp(0.0))[:, None] * w_dir[None, :]
        w_all = w_all.reshape(-1)[ok]
        tt = np.repeat(t, om.shape[0])[ok]
        att = np.exp(-(tt[:, None] + hit.t[ok, None]) * c[None, :])
        out[i] = b * np.sum((w_all[:, None] * att) * lout, axis=0)
    return out
