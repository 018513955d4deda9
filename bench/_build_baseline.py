"""The parts of the operator build as they were on main before session 6's s6-build
(issue 12 item 2), for bench/restore.py's same-process baseline row.

:func:`main_build` swaps them in: the illumination-scatter kernel that evaluates its
psi nodes and the lamp profile (an arccos) per point, the backscatter interpolated from
every third pixel (``interpolate_smooth``), the light geometry, the direct irradiance and
the texture lookup in numpy, and the smooth fields' cells filled in a Python loop.
Everything else (the blur) is the library's own in both rows.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import numba as nb
import numpy as np

from uwlab.model import assembly, components, geometry, smooth_fields
from uwlab.model.kernels import phase_at, profile_at
from uwlab.scene import surfaces


@nb.njit(parallel=True, cache=True)
def illumination_scatter_points(  # type: ignore[no-untyped-def]
    pts, nrm, b, c, lpos, laxis, lint, lprof, lp0, dl, logp, gx, gw, gamma_edges, n_phi, psi_ratio
):
    """Irradiance E_sc (N, W, C) [W/m^2] of light scattered once in the water onto surface
    points, for W waters at once: b, c (W, C), logp (W, n_psi) (the geometry of the
    quadrature, its nodes and the lamps' profile sums are shared; each water adds its
    phase and attenuation per node).

    E_sc(x) = int_V b p(psi) I(theta) exp(-c s)/s^2 exp(-c q) max(0, n.(y-x)/q)/q^2 dV(y)
    in spherical coordinates around x with the polar axis towards the light: for the polar
    angle gamma, the points of a direction parametrised by the scattering angle psi in
    [gamma, pi] give q = L sin(psi - gamma)/sin(psi), s = L sin(gamma)/sin(psi) and
    dV/(q^2 s^2) -> dpsi dphi dgamma / L, which removes both 1/q^2 and 1/s^2 singularities.
    """
    n = pts.shape[0]
    nw, nc = b.shape
    nk = lpos.shape[0]
    out = np.zeros((n, nw, nc))
    ng = gx.size
    ne = gamma_edges.size
    dphi = 2.0 * math.pi / n_phi
    for i in nb.prange(n):
        x = pts[i]
        nn = nrm[i]
        acc = np.zeros((nw, nc))
        wdir = np.empty(n_phi)
        o_ax = np.empty(n_phi)
        for k in range(nk):
            xi = lpos[k]
            ax = laxis[k]
            wx = xi[0] - x[0]
            wy = xi[1] - x[1]
            wz = xi[2] - x[2]
            L = math.sqrt(wx * wx + wy * wy + wz * wz)
            if L < 1e-9:
                continue
            wx /= L
            wy /= L
            wz /= L
            # orthonormal basis e1, e2 perpendicular to w
            if abs(wx) < 0.9:
                e1x, e1y, e1z = 0.0, -wz, wy
            else:
                e1x, e1y, e1z = wz, 0.0, -wx
            nrm1 = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
            e1x /= nrm1
            e1y /= nrm1
            e1z /= nrm1
            e2x = wy * e1z - wz * e1y
            e2y = wz * e1x - wx * e1z
            e2z = wx * e1y - wy * e1x
            w_ax = wx * ax[0] + wy * ax[1] + wz * ax[2]
            acc_k = np.zeros((nw, nc))
            for ge in range(ne - 1):
                g0 = gamma_edges[ge]
                g1 = gamma_edges[ge + 1]
                gh = 0.5 * (g1 - g0)
                gm = g0 + gh
                for qg in range(ng):
                    gam = gm + gh * gx[qg]
                    wg = gh * gw[qg]
                    sg = math.sin(gam)
                    cg = math.cos(gam)
                    # the azimuths: direction, weight (0 behind the surface), light-axis term
                    n_up = 0
                    for jp in range(n_phi):
                        ph = (jp + 0.5) * dphi
                        cp = math.cos(ph)
                        sp = math.sin(ph)
                        ox = cg * wx + sg * (cp * e1x + sp * e2x)
                        oy = cg * wy + sg * (cp * e1y + sp * e2y)
                        oz = cg * wz + sg * (cp * e1z + sp * e2z)
                        cn = ox * nn[0] + oy * nn[1] + oz * nn[2]
                        if cn <= 0.0:
                            continue
                        wdir[n_up] = wg * dphi * cn
                        o_ax[n_up] = ox * ax[0] + oy * ax[1] + oz * ax[2]
                        n_up += 1
                    if n_up == 0:
                        continue
                    # inner integral over psi in [gam, pi), graded geometrically from gam;
                    # distances, phase and attenuation do not depend on the azimuth
                    scale = max(gam, 1e-4) * 0.5
                    lo = gam
                    step = scale
                    while lo < math.pi - 1e-12:
                        hi = min(lo + step, math.pi)
                        hh = 0.5 * (hi - lo)
                        hm = lo + hh
                        for qp in range(ng):
                            psi = hm + hh * gx[qp]
                            wp = hh * gw[qp]
                            spsi = math.sin(psi)
                            if spsi < 1e-12:
                                continue
                            q = L * math.sin(psi - gam) / spsi
                            s = L * sg / spsi
                            # (x + q o - xi) . ax = q (o . ax) - L (w . ax)
                            rsum = 0.0
                            for jp in range(n_up):
                                if s > 1e-12:
                                    cos_t = (q * o_ax[jp] - L * w_ax) / s
                                else:
                                    cos_t = -w_ax
                                rel = profile_at(cos_t, lprof[k])
                                if rel > 0.0:
                                    rsum += wdir[jp] * rel
                            if rsum <= 0.0:
                                continue
                            for iw in range(nw):
                                base = wp * phase_at(psi, lp0, dl, logp[iw]) * rsum
                                for ch in range(nc):
                                    acc_k[iw, ch] += base * math.exp(-c[iw, ch] * (s + q))
                        lo = hi
                        step *= psi_ratio
            for iw in range(nw):
                for ch in range(nc):
                    acc[iw, ch] += acc_k[iw, ch] * b[iw, ch] * lint[k, ch] / L
        for iw in range(nw):
            for ch in range(nc):
                out[i, iw, ch] = acc[iw, ch]
    return out


def _scatter_irradiance_points_waters(points, normals, waters, lights, *, quad=None):
    quad = components.Quadrature() if quad is None else quad
    nc, live = components._scattering_waters(waters)
    out = np.zeros((points.shape[0], len(waters), nc))
    if lights.n_lights == 0 or points.shape[0] == 0 or not live:
        return out
    b, c, log_psi0, dlog, log_p = components._stacked_waters(waters, live)
    gx, gw = np.polynomial.legendre.leggauss(quad.isc_nodes)
    out[:, live] = illumination_scatter_points(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(normals, dtype=np.float64),
        b,
        c,
        lights.position,
        lights.axis,
        lights.intensity,
        lights.profile,
        log_psi0,
        dlog,
        log_p,
        gx,
        gw,
        components.GAMMA_EDGES,
        quad.isc_phi,
        quad.isc_psi_ratio,
    )
    return out


def _backscatter_waters(geom, waters, *, quad=None):
    quad = components.Quadrature() if quad is None else quad
    nw, nc = len(waters), waters[0].n_channels

    def evaluate(idx):
        e = components.backscatter_rays_waters(
            geom.rays[idx], geom.range[idx], waters, geom.lights, quad=quad
        )
        return e.reshape(idx.size, nw * nc)

    if quad.bs_step <= 1:
        out = evaluate(np.arange(geom.n_pixels))
    else:
        out = smooth_fields.interpolate_smooth(
            geom, quad.bs_step, evaluate, nw * nc, surface_only=False, range_tol=0.01
        )
    return [np.ascontiguousarray(out[:, i * nc : (i + 1) * nc]) for i in range(nw)]


def _light_geometry(points, normals, lights):
    n = points.shape[0]
    s = np.zeros((lights.n_lights, n))
    g = np.zeros((lights.n_lights, n))
    theta = np.linspace(0.0, np.pi, lights.profile.shape[1])
    for k in range(lights.n_lights):
        v = lights.position[k] - points
        dist = np.maximum(np.linalg.norm(v, axis=1), 1e-12)
        cos_inc = np.einsum("ij,ij->i", normals, v) / dist
        cos_t = np.clip(-(v @ lights.axis[k]) / dist, -1.0, 1.0)
        rel = np.interp(np.arccos(cos_t), theta, lights.profile[k])
        s[k] = dist
        g[k] = rel * np.maximum(cos_inc, 0.0) / dist**2
    return geometry.LightGeometry(s, g)


def _irradiance(self, intensity, c):
    out = np.zeros((self.s.shape[1], c.size))
    for k in range(self.s.shape[0]):
        out += (self.g[k][:, None] * intensity[k][None, :]) * np.exp(
            -self.s[k][:, None] * c[None, :]
        )
    return out


def _sample_bilinear(image, x, y):
    h, w = image.shape[:2]
    x = np.clip(x, 0.0, w - 1.0)
    y = np.clip(y, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.intp), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.intp), max(h - 2, 0))
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def _fill_cells(grid, a0, a1, b0, b1, out):
    for k in range(a0.size):
        ya, yb, xa, xb = int(a0[k]), int(a1[k]), int(b0[k]), int(b1[k])
        ty = (np.arange(ya, yb + 1) - ya) / max(yb - ya, 1)
        tx = (np.arange(xa, xb + 1) - xa) / max(xb - xa, 1)
        top = grid[ya, xa] * (1 - tx[:, None]) + grid[ya, xb] * tx[:, None]
        bot = grid[yb, xa] * (1 - tx[:, None]) + grid[yb, xb] * tx[:, None]
        out[ya : yb + 1, xa : xb + 1] = top[None] * (1 - ty[:, None, None]) + (
            bot[None] * ty[:, None, None]
        )


@contextlib.contextmanager
def main_build() -> Iterator[None]:
    """The build's non-blur parts as on main before s6-build (module attributes swapped
    in and restored)."""
    swaps = [
        (components, "scatter_irradiance_points_waters", _scatter_irradiance_points_waters),
        (components, "backscatter_waters", _backscatter_waters),
        (geometry, "light_geometry", _light_geometry),
        (assembly, "light_geometry", _light_geometry),
        (geometry.LightGeometry, "irradiance", _irradiance),
        (surfaces, "sample_bilinear", _sample_bilinear),
        (smooth_fields, "_fill_cells", _fill_cells),
    ]
    saved = [(obj, name, getattr(obj, name)) for obj, name, _ in swaps]
    for obj, name, new in swaps:
        setattr(obj, name, new)
    try:
        yield
    finally:
        for obj, name, old in saved:
            setattr(obj, name, old)


__all__ = ["main_build"]
