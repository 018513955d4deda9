"""Tables of the blur kernel (ADR 0002): the shape S(D, alpha), its range derivative, its
cumulative moment, and closed-form blurs of planes for the tests and the surrogate.

K(D, alpha) = b D exp(-c D) S(D, alpha) is the blur radiance at a pixel at range D per unit
source flux at angle alpha from its ray (see :mod:`uwlab.model.blur`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uwlab.model import blur_kernels
from uwlab.optics.phase import PhaseTable
from uwlab.optics.water import Water

__all__ = [
    "ALPHA_MAX",
    "ALPHA_MIN",
    "N_ALPHA",
    "N_PSI_NODES",
    "cumulative_moment",
    "oblique_plane_blur",
    "range_derivative",
    "shape_table",
    "uniform_plane_blur",
]

#: smallest and largest angle [rad] of the kernel tables, and their number of nodes
ALPHA_MIN = 1e-7
ALPHA_MAX = 1.5
N_ALPHA = 640
N_PSI_NODES = 240


def shape_table(
    water: Water, levels: NDArray[np.float64], alphas: NDArray[np.float64]
) -> NDArray[np.float64]:
    """S(D_k, alpha) for every channel (C, L, A) [1/sr per unit b D exp(-c D)]."""
    pt = PhaseTable.log_uniform(water.phase)
    c = water.extinction
    la = np.log(alphas)
    # psi = exp(u), u uniform from log(alpha) to log(pi/2): Simpson rule
    t = np.linspace(0.0, 1.0, N_PSI_NODES + 1)
    u = la[:, None] + (np.log(np.pi / 2) - la[:, None]) * t[None, :]
    psi = np.exp(u)
    du = (np.log(np.pi / 2) - la)[:, None] / N_PSI_NODES
    wts = np.ones(N_PSI_NODES + 1)
    wts[1:-1:2] = 4.0
    wts[2:-1:2] = 2.0
    wts = wts / 3.0
    base = np.cos(psi) * pt(psi) * psi * wts[None, :] * du
    ta = np.tan(alphas)[:, None] * np.tan(psi / 2)
    pref = 1.0 / (np.cos(alphas) ** 2 * np.sin(alphas))
    cd = (c[:, None] * np.asarray(levels)[None, :]).reshape(-1)
    sums = blur_kernels.shape_sums(np.ascontiguousarray(base), np.ascontiguousarray(ta), cd)
    return (pref[None, :] * sums).reshape(c.size, levels.size, alphas.size)  # type: ignore[no-any-return]


def range_derivative(
    water: Water,
    levels: NDArray[np.float64],
    alphas: NDArray[np.float64],
    stab: NDArray[np.float64],
    *,
    onset: tuple[float, float] = (0.01, 0.03),
    h: float = 0.05,
    n_alpha: int = 48,
    n_z: int = 1200,
) -> NDArray[np.float64]:
    """dK/drho (C, L, A), in the units of S, for a source at range rho * D / cos(alpha).

    The kernel S assumes the source on the plane perpendicular to the receiving ray
    (rho = 1). For a source at another range the exact pairwise integral of model.md,

        K(D, rho, alpha) = D_j^3 / D^2 int_0^D exp(c z) p(psi) exp(-c r) z / r^3 dz,
        D_j = rho D / cos(alpha),

    (normalised like S; equal to S at rho = 1) is linearised in rho. The derivative is
    switched on smoothly between ``onset`` angles: closer to the ray the kernel's ridge
    moves with rho and no linearisation holds (there the ranges of neighbours agree).
    """
    pt = PhaseTable.log_uniform(water.phase)
    a_c = np.geomspace(onset[0] * 0.5, ALPHA_MAX, n_alpha)
    out = np.zeros((water.n_channels, levels.size, alphas.size))
    u = np.concatenate([np.geomspace(1e-9, 1.0, n_z // 2), np.linspace(0.0, 1.0, n_z // 2)[1:]])
    u = np.unique(u)
    ramp = np.clip(
        (np.log(alphas) - np.log(onset[0])) / (np.log(onset[1]) - np.log(onset[0])), 0, 1
    )
    ramp = 0.5 - 0.5 * np.cos(np.pi * ramp)
    for k, d in enumerate(levels):
        z = u * d
        t = d - z
        vals = []
        for rho in (1.0 - h, 1.0 + h):
            dj = rho * d / np.cos(a_c)
            dx = dj * np.sin(a_c)
            dz = t[None, :] - (dj * np.cos(a_c))[:, None]
            r = np.sqrt(dx[:, None] ** 2 + dz**2)
            psi = np.arccos(np.clip(-dz / r, -1.0, 1.0))
            geo = pt(psi) * z[None, :] / r**3
            ints = blur_kernels.path_integrals(
                np.ascontiguousarray(geo),
                np.ascontiguousarray(r),
                z,
                np.asarray(water.extinction, dtype=np.float64),
            )
            vals.append((dj**3 / d**2)[None, :] * ints)
        deriv = (vals[1] - vals[0]) / (2 * h)  # (C, n_alpha)
        for ch in range(water.n_channels):
            s_c = np.interp(np.log(a_c), np.log(alphas), stab[ch, k])
            beta = np.interp(np.log(alphas), np.log(a_c), deriv[ch] / s_c)
            out[ch, k] = beta * stab[ch, k] * ramp
    return out


def oblique_plane_blur(
    water: Water,
    levels: NDArray[np.float64],
    taus: NDArray[np.float64],
    *,
    n_t: int = 40,
    n_psi: int = 96,
    n_phi: int = 48,
) -> NDArray[np.float64]:
    """Blur of a uniform infinite plane of unit radiance seen along a ray at incidence tau.

    L(D, tau) = int_0^D exp(-c t) b int_{omega.m > 0} p(omega.d) exp(-c h / omega.m) domega dt
    with h = (D - t) cos(tau) the height above the plane and m the inward normal
    (d . m = cos tau). Returns (C, L, T).
    """
    pt = PhaseTable.log_uniform(water.phase)
    gx, gw = np.polynomial.legendre.leggauss(n_t)
    # psi: log-graded near 0 then uniform
    u = np.linspace(np.log(1e-5), np.log(np.pi), n_psi)
    psi = np.exp(u)
    wpsi = np.gradient(u) * psi * np.sin(psi)
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    out = np.empty((water.n_channels, levels.size, taus.size))
    p = pt(psi)
    for it, tau in enumerate(taus):
        om_m = (
            np.cos(psi)[:, None] * np.cos(tau)
            + np.sin(psi)[:, None] * np.sin(tau) * np.cos(phi)[None, :]
        )
        ok = om_m > 1e-9
        inv = np.where(ok, 1.0 / np.where(ok, om_m, 1.0), 0.0)
        wdir = (p * wpsi)[:, None] * (2 * np.pi / n_phi) * ok
        for k, d in enumerate(levels):
            # z = D - t, log-graded towards the surface
            lz = 0.5 * (np.log(d) - np.log(d * 1e-6)) * gx + 0.5 * (np.log(d) + np.log(d * 1e-6))
            z = np.exp(lz)
            wz = 0.5 * (np.log(d) - np.log(d * 1e-6)) * gw * z
            for ch, (b, c) in enumerate(zip(water.scattering, water.extinction, strict=True)):
                h = z * np.cos(tau)
                att = np.exp(-c * h[:, None, None] * inv[None])  # (n_t, psi, phi)
                inner = np.sum(att * wdir[None], axis=(1, 2))
                out[ch, k, it] = b * np.sum(wz * np.exp(-c * (d - z)) * inner)
    return out


def cumulative_moment(
    stab: NDArray[np.float64], alphas: NDArray[np.float64]
) -> NDArray[np.float64]:
    """M(a) = int_0^a S(alpha) alpha dalpha on the alpha grid (same shape as stab)."""
    la = np.log(alphas)
    f = stab * alphas**2  # integrand in d log(alpha)
    slope = -(np.log(stab[..., 1]) - np.log(stab[..., 0])) / (la[1] - la[0])
    m0 = stab[..., 0] * alphas[0] ** 2 / np.maximum(2.0 - slope, 0.2)
    inc = 0.5 * (f[..., 1:] + f[..., :-1]) * np.diff(la)
    return np.concatenate([m0[..., None], m0[..., None] + np.cumsum(inc, axis=-1)], axis=-1)


def uniform_plane_blur(water: Water, d: float) -> NDArray[np.float64]:
    """Closed form of model.md: blur of the central pixel facing a uniform infinite plane of
    unit radiance at range d: b int_0^d exp(-c (d - z)) 2 pi int_0^1 p(mu) exp(-c z / mu) dmu dz."""
    from scipy.integrate import quad

    def per_channel(b: float, c: float) -> float:
        def inner(z: float) -> float:
            def f(mu: float) -> float:
                return float(water.phase(mu)) * np.exp(-c * z / max(mu, 1e-300))

            return 2 * np.pi * quad(f, 0, 1, limit=200, points=[0.99, 0.999])[0]

        return b * quad(lambda z: np.exp(-c * (d - z)) * inner(z), 0, d, limit=200)[0]

    pairs = zip(water.scattering, water.extinction, strict=True)
    return np.array([per_channel(b, c) for b, c in pairs])
