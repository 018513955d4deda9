"""The forward peak's spread on the light -> surface leg (beam spread, issue 10).

The all-orders model (:mod:`uwlab.model.multiple`) takes light scattered inside the forward
peak (psi < psi_c) as quasi-direct: of the light a lamp sends to a surface point at
distance s, exp(-c1 s) arrives that way, of which exp(-c s) is unscattered. The rest,
exp(-c1 s) - exp(-c s), scattered in the peak at least once and so left the lamp in a
slightly different direction: seen from the lamp it is spread over the angular point
spread function K(theta) of :func:`uwlab.model.multiple.peak_psf_profile` (one peak
scattering uniform along the leg, small angles: by reciprocity the same K as the return
path's; the same for every distance). Its irradiance therefore follows the lamp's profile
convolved with K on the sphere, not the profile itself: spot cut-offs are softened and
light from the beam's core reaches the surfaces beyond it, which matters where the lamp's
profile changes within psi_c of a point (a spot's edge, an oblique or far surface).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from uwlab.model.geometry import LightGeometry, light_geometry
from uwlab.model.peak_orders import order_weights
from uwlab.model.tables import LightTable
from uwlab.scene.surfaces import SurfaceHit

#: profile samples of the spread profile (interpolated onto the light table's grid)
_N_OUT = 1024
#: offsets psi of the kernel and azimuths of the spherical convolution
_N_PSI, _N_PHI = 160, 24


def spread_profiles(
    lights: LightTable, kernel: tuple[NDArray[np.float64], NDArray[np.float64]], n: int = 1
) -> NDArray[np.float64]:
    """Each lamp's relative profile convolved 1..n times with the peak's K on the sphere,
    (n, K, N_THETA) on the light table's grid (theta uniform in [0, pi]): the profile of
    the light that scattered 1..n times in the forward peak (:mod:`uwlab.model.peak_orders`).

    P_K(theta) = int K(psi) P(angle(theta, psi, phi)) dOmega(psi, phi) / int K dOmega, with
    angle the polar angle of the direction at offset psi, azimuth phi from theta;
    ``kernel`` is (theta, K(theta)) of :func:`uwlab.model.multiple.peak_psf_profile`.

    Examples
    --------
    >>> from uwlab.model.multiple import peak_psf_profile
    >>> from uwlab.optics import HenyeyGreenstein
    >>> from uwlab.scene import Light, SpotProfile
    >>> lt = LightTable.of([Light([0, 0, 0], [0, 0, 1], [1.0], SpotProfile(0.3, 0.5))])
    >>> p = spread_profiles(lt, peak_psf_profile(HenyeyGreenstein(0.9), 0.5))[0]
    >>> i = 717  # theta = 0.55 rad, beyond the cut-off
    >>> bool(0.0 < p[0, 0] < 1.0 and p[0, -1] == 0.0), bool(p[0, i] > 0.0 == lt.profile[0, i])
    (True, True)
    """
    n_theta = lights.profile.shape[1]
    grid = np.linspace(0.0, np.pi, n_theta)
    if lights.n_lights == 0:
        return np.zeros((n, 0, n_theta))
    theta_k, k = kernel
    psi_c = float(theta_k[-1])
    # kernel nodes: geometric in psi (K ~ 1/psi near 0), trapezoid weights of K sin(psi)
    psi = np.concatenate([[0.0], np.geomspace(theta_k[0], psi_c, _N_PSI)])
    kp = np.interp(psi, theta_k, k, left=k[0], right=0.0)
    f = kp * np.sin(psi)
    w = np.zeros_like(psi)
    dpsi = np.diff(psi)
    w[:-1] += 0.5 * dpsi
    w[1:] += 0.5 * dpsi
    w *= f
    w /= w.sum()
    phi = (np.arange(_N_PHI) + 0.5) * np.pi / _N_PHI  # symmetric in phi: half the circle
    theta = np.linspace(0.0, np.pi, _N_OUT)
    ct, st = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    cp, sp = np.cos(psi)[None, :, None], np.sin(psi)[None, :, None]
    cos_a = np.clip(ct * cp + st * sp * np.cos(phi)[None, None, :], -1.0, 1.0)
    alpha = np.arccos(cos_a)
    out = np.empty((n, lights.n_lights, n_theta))
    for i in range(lights.n_lights):
        prof = lights.profile[i]
        for j in range(n):
            p = np.interp(alpha, grid, prof).mean(axis=2)  # (n_out, n_psi)
            prof = out[j, i] = np.interp(grid, theta, p @ w)
    return out


def order_geometries(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    lights: LightTable,
    spread: NDArray[np.float64],
) -> list[LightGeometry]:
    """:func:`light_geometry` of ``points`` with the lamps' profiles replaced by each of
    ``spread`` (n, K, N_THETA): the geometry G(P_n) of the light that scattered n times
    in the forward peak (:func:`spread_profiles`)."""
    return [light_geometry(points, normals, replace(lights, profile=sp)) for sp in spread]


def peak_mix(
    lg: LightGeometry, lks: list[LightGeometry], beta: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Per lamp (K, N, C): G(P) exp(-beta s) + sum_n G(P_n) Poisson(n; beta s), the
    quasi-direct irradiance per unit intensity over exp(-c1 s) (beta = c - c1 >= 0 (C,),
    ``lg`` and ``lks`` the geometry of the lamps' profile and of its spread ones): the part
    of :func:`quasi_direct_irradiance` that does not depend on c1."""
    b = np.maximum(np.asarray(beta, np.float64), 0.0)
    out = np.empty((lg.s.shape[0], lg.s.shape[1], b.size))
    for i in range(lg.s.shape[0]):
        s = lg.s[i][:, None]
        out[i] = lg.g[i][:, None] * np.exp(-s * b[None, :])
        if lks and np.any(b > 0):
            wn = order_weights(s * b[None, :], len(lks))
            for lk, w in zip(lks, wn, strict=True):
                out[i] += lk.g[i][:, None] * w
    return out


def quasi_direct_irradiance(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    lights: LightTable,
    spread: NDArray[np.float64],
    c: NDArray[np.float64],
    c1: NDArray[np.float64],
    *,
    geometry: LightGeometry | None = None,
) -> NDArray[np.float64]:
    """Quasi-direct irradiance (N, C) [W/m^2] at surface points: per lamp
    I G(P) exp(-c s) + sum_n I G(P_n) exp(-c1 s) Poisson(n; beta s), G = profile
    cos(incidence) / s^2, P the lamp's profile, P_n ``spread[n - 1]``
    (:func:`spread_profiles`), beta = c - c1 (the peak's scattering coefficient); the
    peak's terms sum to exp(-c1 s) - exp(-c s).

    ``geometry`` is :func:`light_geometry` of ``points`` with ``lights`` if at hand."""
    lg = light_geometry(points, normals, lights) if geometry is None else geometry
    lks = order_geometries(points, normals, lights, spread)
    beta = np.maximum(c - c1, 0.0)
    out = np.zeros((points.shape[0], c.size))
    for i in range(lights.n_lights):
        s = lg.s[i][:, None]
        # the unscattered part as Geometry.irradiance sums it (the same floats)
        out += (lg.g[i][:, None] * lights.intensity[i][None, :]) * np.exp(-s * c[None, :])
        if not np.any(beta > 0):
            continue
        wn = order_weights(s * beta[None, :], len(spread)) * np.exp(-s * c1[None, :])[None]
        for lk, w in zip(lks, wn, strict=True):
            out += lights.intensity[i][None, :] * (lk.g[i][:, None] * w)
    return out


def hit_quasi_direct(
    hit: SurfaceHit,
    rays: NDArray[np.float64],
    lights: LightTable,
    spread: NDArray[np.float64],
    c: NDArray[np.float64],
    c1: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Outgoing radiance albedo E_qd / pi + emission (M, C) and range (M,) (1 where
    nothing is hit) of the surfaces ``hit`` along ``rays`` (the blur's cells beyond the
    view), E_qd :func:`quasi_direct_irradiance`."""
    valid = np.isfinite(hit.t)
    pts = rays * np.where(valid, hit.t, 0.0)[:, None]
    e = quasi_direct_irradiance(pts, hit.normal, lights, spread, c, c1)
    out = hit.albedo * e / np.pi + hit.emission
    out[~valid] = 0.0
    return out, np.where(valid, hit.t, 1.0)
