"""Compiled (numba) quadrature kernels of the single-scattering integrals.

All kernels take plain arrays (see :mod:`uwlab.model.tables`). Angles in radians,
lengths in metres. Each is parallel over rays or surface points.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from uwlab.optics.phase.table import KERNEL_PSI_MIN

PSI_MIN = KERNEL_PSI_MIN  # the table of PhaseTable.log_uniform starts there
HALF_PI = 0.5 * math.pi


@nb.njit(inline="always", cache=True)
def phase_at(psi, lp0, dl, logp):  # type: ignore[no-untyped-def]
    if psi < PSI_MIN:
        psi = PSI_MIN
    x = (math.log(psi) - lp0) / dl
    n = logp.size
    if x >= n - 1.000001:
        x = n - 1.000001
    if x < 0.0:
        x = 0.0
    i = int(x)
    f = x - i
    return math.exp(logp[i] * (1.0 - f) + logp[i + 1] * f)


@nb.njit(inline="always", cache=True)
def profile_at(cos_t, prof):  # type: ignore[no-untyped-def]
    if cos_t > 1.0:
        cos_t = 1.0
    elif cos_t < -1.0:
        cos_t = -1.0
    n = prof.size
    x = math.acos(cos_t) / math.pi * (n - 1)
    if x >= n - 1.000001:
        x = n - 1.000001
    i = int(x)
    f = x - i
    return prof[i] * (1.0 - f) + prof[i + 1] * f


@nb.njit(cache=True)
def cone_crossings(d, xi, a, cos_c, tmax, out, n_out):  # type: ignore[no-untyped-def]
    """Append to ``out`` the t in (0, tmax) where the ray t*d crosses the cone (xi, a, cos_c)."""
    da = d[0] * a[0] + d[1] * a[1] + d[2] * a[2]
    xa = xi[0] * a[0] + xi[1] * a[1] + xi[2] * a[2]
    dx = d[0] * xi[0] + d[1] * xi[1] + d[2] * xi[2]
    xx = xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2]
    c2 = cos_c * cos_c
    qa = da * da - c2
    qb = -2.0 * da * xa + 2.0 * c2 * dx
    qc = xa * xa - c2 * xx
    if abs(qa) < 1e-14:
        if abs(qb) > 1e-14:
            t = -qc / qb
            if 0.0 < t < tmax:
                out[n_out] = t
                n_out += 1
        return n_out
    disc = qb * qb - 4.0 * qa * qc
    if disc < 0.0:
        return n_out
    sq = math.sqrt(disc)
    for sgn in (-1.0, 1.0):
        t = (-qb + sgn * sq) / (2.0 * qa)
        if 0.0 < t < tmax:
            out[n_out] = t
            n_out += 1
    return n_out


@nb.njit(cache=True)
def airlight_edges(d, xi, ax, T, support, kink, brk, phis):  # type: ignore[no-untyped-def]
    """Panel edges in phi of the airlight integral along ``d`` (0..T) for a lamp at ``xi``
    (relative to the ray's origin, axis ``ax``, cone ``support`` / ``kink`` [rad]): writes
    them, unsorted, to ``phis[:m]``; returns (m, t* (closest approach), h (its distance),
    phi0 (the ray's start))."""
    ts = d[0] * xi[0] + d[1] * xi[1] + d[2] * xi[2]
    px = xi[0] - ts * d[0]
    py = xi[1] - ts * d[1]
    pz = xi[2] - ts * d[2]
    h = math.sqrt(px * px + py * py + pz * pz)
    if h < 1e-9:
        h = 1e-9
    nb_ = 0
    if support < math.pi - 1e-9:
        nb_ = cone_crossings(d, xi, ax, math.cos(support), T, brk, nb_)
    if kink > 0.0:
        nb_ = cone_crossings(d, xi, ax, math.cos(kink), T, brk, nb_)
    phi0 = math.atan2(-ts, h)
    phi1 = HALF_PI if not math.isfinite(T) else math.atan2(T - ts, h)
    m = 0
    phis[m] = phi0
    m += 1
    phis[m] = phi1
    m += 1
    for j in range(nb_):
        phis[m] = math.atan2(brk[j] - ts, h)
        m += 1
    if phi0 < 0.0 < phi1:
        phis[m] = 0.0
        m += 1
    return m, ts, h, phi0


@nb.njit(inline="always", cache=True)
def airlight_node(phi, ts, h, d, xi, ax, prof):  # type: ignore[no-untyped-def]
    """The airlight's node ``phi`` of the substitution t = t* + h tan(phi): (t, s (its
    distance to the lamp at ``xi``), I/I0 (the lamp's profile towards it)); I/I0 is 0
    where the node is unusable (cos phi ~ 0)."""
    cphi = math.cos(phi)
    if cphi < 1e-12:
        return 0.0, 0.0, 0.0
    t = ts + h * math.tan(phi)
    if t < 0.0:
        t = 0.0
    s = h / cphi
    # direction light -> eta
    vx = t * d[0] - xi[0]
    vy = t * d[1] - xi[1]
    vz = t * d[2] - xi[2]
    cos_t = (vx * ax[0] + vy * ax[1] + vz * ax[2]) / s
    return t, s, profile_at(cos_t, prof)


@nb.njit(parallel=True, cache=True)
def backscatter_rays(  # type: ignore[no-untyped-def]
    dirs, tmax, b, c, lpos, laxis, lint, lprof, lsupport, lkink, lp0, dl, logp, gx, gw, max_width
):
    """Single-scattering airlight of rays from the origin.

    L(d) = sum_k int_0^T b p(psi) I_k(theta) exp(-c (s + t)) / s^2 dt, integrated with the
    substitution t = t* + h tan(phi) (t*: closest approach to the light, h: its distance),
    which turns dt / s^2 into dphi / h, on Gauss-Legendre panels split at the light's cone
    boundaries and graded towards small scattering angles.

    dirs (N, 3), tmax (N,) (inf allowed); b, c (W, C) and logp (W, n_psi) of W waters
    (the nodes, the geometry and the lamps' profile are shared; each water adds its phase
    and attenuation per node); returns (N, W, C).
    """
    n = dirs.shape[0]
    nw, nc = b.shape
    nk = lpos.shape[0]
    out = np.zeros((n, nw, nc))
    ng = gx.size
    for i in nb.prange(n):
        d = dirs[i]
        T = tmax[i]
        brk = np.empty(64)
        phis = np.empty(96)
        for k in range(nk):
            xi = lpos[k]
            ax = laxis[k]
            m, ts, h, phi0 = airlight_edges(d, xi, ax, T, lsupport[k], lkink[k], brk, phis)
            # grade towards small scattering angles psi = phi + pi/2
            psi0 = phi0 + HALF_PI
            if psi0 < 0.5:
                g = max(psi0, 1e-4) * 3.0
                while g < 0.5 and m < 80:
                    phis[m] = g - HALF_PI
                    m += 1
                    g *= 3.0
            edges = np.sort(phis[:m])
            acc = np.zeros((nw, nc))
            for e in range(m - 1):
                a0 = edges[e]
                a1 = edges[e + 1]
                if a1 - a0 <= 1e-15:
                    continue
                nsub = int(math.ceil((a1 - a0) / max_width))
                wsub = (a1 - a0) / nsub
                for sidx in range(nsub):
                    lo = a0 + sidx * wsub
                    half = 0.5 * wsub
                    mid = lo + half
                    for q in range(ng):
                        phi = mid + half * gx[q]
                        w = half * gw[q]
                        t, s, rel = airlight_node(phi, ts, h, d, xi, ax, lprof[k])
                        if rel <= 0.0:
                            continue
                        wrh = w * rel / h
                        for iw in range(nw):
                            base = wrh * phase_at(phi + HALF_PI, lp0, dl, logp[iw])
                            for ch in range(nc):
                                acc[iw, ch] += base * lint[k, ch] * math.exp(-c[iw, ch] * (s + t))
            for iw in range(nw):
                for ch in range(nc):
                    out[i, iw, ch] += acc[iw, ch] * b[iw, ch]
    return out


@nb.njit(inline="always", cache=True)
def profile_cos_at(cos_t, prof, prof_cos, cos_switch):  # type: ignore[no-untyped-def]
    """I/I0 at cos(theta): from the table uniform in cos (no arccos) where
    ``|cos_t| <= cos_switch``, else from the table uniform in theta (:func:`profile_at`)."""
    if cos_t > cos_switch or cos_t < -cos_switch:
        return profile_at(cos_t, prof)
    n = prof_cos.size
    x = (cos_t + 1.0) * (0.5 * (n - 1))
    if x < 0.0:
        x = 0.0
    i = int(x)
    if i > n - 2:
        i = n - 2
    f = x - i
    return prof_cos[i] * (1.0 - f) + prof_cos[i + 1] * f


@nb.njit(cache=True)
def _isc_psi_nodes(gx, gw, gamma_edges, psi_ratio, lp0, dl, logp, fill, rq, rs, wph):  # type: ignore[no-untyped-def]
    """Walk the psi nodes of every polar node gamma (the rule of
    :func:`illumination_scatter_points`); returns the index of each gamma node's first
    psi node (n_gamma + 1,) and, when ``fill``, writes q / L, s / L and the weight times
    each water's phase of every psi node into ``rq``, ``rs``, ``wph``."""
    ng = gx.size
    ne = gamma_edges.size
    nw = logp.shape[0]
    start = np.zeros((ne - 1) * ng + 1, dtype=np.int64)
    m = 0
    for ge in range(ne - 1):
        g0 = gamma_edges[ge]
        g1 = gamma_edges[ge + 1]
        gh = 0.5 * (g1 - g0)
        gm = g0 + gh
        for qg in range(ng):
            gam = gm + gh * gx[qg]
            sg = math.sin(gam)
            lo = gam
            step = max(gam, 1e-4) * 0.5
            while lo < math.pi - 1e-12:
                hi = min(lo + step, math.pi)
                hh = 0.5 * (hi - lo)
                hm = lo + hh
                for qp in range(ng):
                    psi = hm + hh * gx[qp]
                    spsi = math.sin(psi)
                    if spsi < 1e-12:
                        continue
                    if fill:
                        wp = hh * gw[qp]
                        rq[m] = math.sin(psi - gam) / spsi
                        rs[m] = sg / spsi
                        for iw in range(nw):
                            wph[m, iw] = wp * phase_at(psi, lp0, dl, logp[iw])
                    m += 1
                lo = hi
                step *= psi_ratio
            start[ge * ng + qg + 1] = m
    return start


def isc_nodes(gx, gw, gamma_edges, psi_ratio, lp0, dl, logp):  # type: ignore[no-untyped-def]
    """The point-independent part of :func:`illumination_scatter_points`'s quadrature:
    per polar node gamma its weight, sin and cos and the range of its psi nodes; per psi
    node q / L, s / L and the weight times the phase of each water."""
    ng = gx.size
    g0, g1 = gamma_edges[:-1], gamma_edges[1:]
    gh = 0.5 * (g1 - g0)
    gam = ((g0 + gh)[:, None] + gh[:, None] * gx[None, :]).reshape(-1)
    gam_w = (gh[:, None] * gw[None, :]).reshape(-1)
    empty = np.empty(0)
    start = _isc_psi_nodes(
        gx, gw, gamma_edges, psi_ratio, lp0, dl, logp, False, empty, empty, np.empty((0, 0))
    )
    m = int(start[-1])
    rq, rs, wph = np.empty(m), np.empty(m), np.empty((m, logp.shape[0]))
    _isc_psi_nodes(gx, gw, gamma_edges, psi_ratio, lp0, dl, logp, True, rq, rs, wph)
    assert gam.size == start.size - 1 == (gamma_edges.size - 1) * ng
    return gam_w, np.sin(gam), np.cos(gam), start, rq, rs, wph


@nb.njit(parallel=True, cache=True)
def illumination_scatter_points(  # type: ignore[no-untyped-def]
    pts,
    nrm,
    b,
    c,
    lpos,
    laxis,
    lint,
    lprof,
    lprof_cos,
    cos_switch,
    gam_w,
    gam_s,
    gam_c,
    start,
    rq,
    rs,
    wph,
    n_phi,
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

    The nodes that do not depend on the point (the psi nodes of each polar node gamma,
    q / L, s / L and the phase weights) come precomputed from :func:`isc_nodes`; the lamp
    profile is looked up without an arccos (:func:`profile_cos_at`).
    """
    n = pts.shape[0]
    nw, nc = b.shape
    nk = lpos.shape[0]
    n_gam = gam_w.size
    out = np.zeros((n, nw, nc))
    dphi = 2.0 * math.pi / n_phi
    cph = np.empty(n_phi)
    sph = np.empty(n_phi)
    for jp in range(n_phi):
        cph[jp] = math.cos((jp + 0.5) * dphi)
        sph[jp] = math.sin((jp + 0.5) * dphi)
    for i in nb.prange(n):
        x = pts[i]
        nn = nrm[i]
        acc = np.zeros((nw, nc))
        wdir = np.empty(n_phi)
        o_ax = np.empty(n_phi)
        for k in range(nk):
            xi = lpos[k]
            ax = laxis[k]
            prof = lprof[k]
            prof_c = lprof_cos[k]
            switch = cos_switch[k]
            wx = xi[0] - x[0]
            wy = xi[1] - x[1]
            wz = xi[2] - x[2]
            L = math.sqrt(wx * wx + wy * wy + wz * wz)
            if L < 1e-9:
                continue
            wx /= L
            wy /= L
            wz /= L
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
            for j in range(n_gam):
                sg = gam_s[j]
                cg = gam_c[j]
                wg = gam_w[j]
                n_up = 0
                for jp in range(n_phi):
                    cp = cph[jp]
                    sp = sph[jp]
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
                for m in range(start[j], start[j + 1]):
                    q = L * rq[m]
                    s = L * rs[m]
                    rsum = 0.0
                    if s > 1e-12:
                        inv_s = 1.0 / s
                        for jp in range(n_up):
                            cos_t = (q * o_ax[jp] - L * w_ax) * inv_s
                            rel = profile_cos_at(cos_t, prof, prof_c, switch)
                            if rel > 0.0:
                                rsum += wdir[jp] * rel
                    else:
                        rel = profile_cos_at(-w_ax, prof, prof_c, switch)
                        if rel > 0.0:
                            for jp in range(n_up):
                                rsum += wdir[jp] * rel
                    if rsum <= 0.0:
                        continue
                    sq = s + q
                    for iw in range(nw):
                        base = wph[m, iw] * rsum
                        for ch in range(nc):
                            acc_k[iw, ch] += base * math.exp(-c[iw, ch] * sq)
            for iw in range(nw):
                for ch in range(nc):
                    acc[iw, ch] += acc_k[iw, ch] * b[iw, ch] * lint[k, ch] / L
        for iw in range(nw):
            for ch in range(nc):
                out[i, iw, ch] = acc[iw, ch]
    return out
