"""Compiled near-field part of the blur operator (forward and adjoint).

For receiver i and source j in a (2R+1)^2 window, the weight is
amp_i * (S(D_i, alpha_ij) - Kc(cell_j - cell_i)), with S interpolated between the two range
levels of pixel i, alpha_ij the true angle between the pixel rays and, for j = i, the
kernel averaged over the pixel's own cone (``selfw``).
"""

from __future__ import annotations

import math
import types

import numba as nb
import numpy as np

#: work (samples x tables) below which the set-up kernels run on one thread: a parallel
#: region costs more than the work there (the fit builds many small operators)
SERIAL_BELOW = 2_000_000
#: pixels below which the operator's application kernels run on one thread
SERIAL_PIXELS = 100_000


def _twins(fn):  # type: ignore[no-untyped-def]
    """Parallel and one-thread compilations of ``fn`` (the one-thread one under another
    name, so that numba's cache keeps the two apart)."""
    one = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + "_1", fn.__defaults__)
    one.__qualname__ = fn.__qualname__ + "_1"
    one.__doc__ = fn.__doc__
    return nb.njit(parallel=True, cache=True)(fn), nb.njit(cache=True)(one)


@nb.njit(inline="always", cache=True)
def _interp_log(tab, la0, dla, alpha):  # type: ignore[no-untyped-def]
    x = (math.log(max(alpha, 1e-300)) - la0) / dla
    n = tab.size
    if x <= 0.0:
        return tab[0]
    if x >= n - 1.000001:
        x = n - 1.000001
    i = int(x)
    f = x - i
    return tab[i] * (1.0 - f) + tab[i + 1] * f


@nb.njit(cache=True)
def self_average(mtab, la0, dla, omega, gx, gw):  # type: ignore[no-untyped-def]
    """Mean of the kernel over a square cone of solid angle omega centred on its pole,
    from the cumulative moment M(a) = int_0^a S alpha dalpha."""
    h = 0.5 * math.sqrt(omega)
    acc = 0.0
    q = 0.25 * math.pi
    for k in range(gx.size):
        phi = 0.5 * q * (gx[k] + 1.0)
        acc += 0.5 * q * gw[k] * _interp_log(mtab, la0, dla, h / math.cos(phi))
    return 8.0 * acc / omega


@nb.njit(parallel=True, cache=True)
def self_weights(omega, lev0, levf, mtab, la0, dla, gx, gw):  # type: ignore[no-untyped-def]
    """Kernel mean over each pixel's own cone (N, C), interpolated between range levels."""
    n = omega.size
    nc = mtab.shape[0]
    out = np.zeros((n, nc))
    for i in nb.prange(n):
        k0 = lev0[i]
        f = levf[i]
        for ch in range(nc):
            s0 = self_average(mtab[ch, k0], la0, dla, omega[i], gx, gw)
            s1 = self_average(mtab[ch, k0 + 1], la0, dla, omega[i], gx, gw)
            out[i, ch] = (1 - f) * s0 + f * s1
    return out


@nb.njit(inline="always", cache=True)
def _receiver_taps(  # type: ignore[no-untyped-def]
    i, yi, xi, H, W, R, rays, la0, dla, na, rc, cell_y, cell_x, xks, xfs, kos
):
    """The channel-independent part of receiver i's taps, into the row buffers: per tap t,
    the flat cell offset into the (2 rc + 1)^2 cone kernel (kos[t] = -1: no weight, source
    off the image or the near window) and
    the node and fraction of alpha_ij on the log-angle grid (xks[t] = -1: the pixel itself).

    alpha_ij = |d_i - d_j| (exact to O(alpha^3) at these few-pixel separations); its log is
    taken in float32 (relative error ~1e-7 in the tap weight, far below the model's)."""
    side = 2 * R + 1
    cyi = cell_y[i] - rc
    cxi = cell_x[i] - rc
    r0 = rays[i, 0]
    r1 = rays[i, 1]
    r2 = rays[i, 2]
    for ty in range(side):
        yj = yi + ty - R
        for tx in range(side):
            t = ty * side + tx
            xj = xi + tx - R
            kos[t] = -1
            if yj < 0 or yj >= H or xj < 0 or xj >= W:
                continue
            j = yj * W + xj
            oy = cell_y[j] - cyi
            ox = cell_x[j] - cxi
            if oy < 0 or ox < 0 or oy > 2 * rc or ox > 2 * rc:
                continue
            kos[t] = oy * (2 * rc + 1) + ox
            if j == i:
                xks[t] = -1
                continue
            ex = r0 - rays[j, 0]
            ey = r1 - rays[j, 1]
            ez = r2 - rays[j, 2]
            a2 = max(ex * ex + ey * ey + ez * ez, 1e-30)
            x = (0.5 * np.float64(np.log(np.float32(a2))) - la0) / dla
            if x <= 0.0:
                xks[t] = 0
                xfs[t] = 0.0
                continue
            if x >= na - 1.000001:
                x = na - 1.000001
            xk = int(x)
            xks[t] = xk
            xfs[t] = x - xk


@nb.njit(inline="always", cache=True)
def _tap_weight(  # type: ignore[no-untyped-def]
    stab, rho, kcn, selfw, i, ch, k0, t, am, a0, a1, c0, c1, xk, xf, ko
):
    """amp_i (S(D_i, alpha_ij) rho_t - g_i Kc(cell_j - cell_i)) between range levels k0 and
    k0 + 1 (a0, a1: amp times the level weights; c0, c1: the same times the grid scale),
    the pixel's own cone mean ``selfw`` where xk = -1; rounded to float32."""
    k1 = k0 + 1
    kc = c0 * kcn[ch, k0, ko] + c1 * kcn[ch, k1, ko]
    if xk < 0:
        return np.float32(selfw[i, ch] * am - kc)
    s0 = stab[ch, k0, xk] * (1.0 - xf) + stab[ch, k0, xk + 1] * xf
    s1 = stab[ch, k1, xk] * (1.0 - xf) + stab[ch, k1, xk + 1] * xf
    return np.float32(a0 * s0 * rho[ch, k0, t] + a1 * s1 * rho[ch, k1, t] - kc)


def _near_weights(  # type: ignore[no-untyped-def]
    row0,
    row1,
    H,
    W,
    R,
    rays,
    selfw,
    lev0,
    levf,
    amp,
    stab,
    la0,
    dla,
    kcn,
    rc,
    cell_y,
    cell_x,
    rho,
    gscale,
):
    """Near-field weights of the receivers in image rows [row0, row1).

    Returns ((row1 - row0) * W, (2R+1)^2, C) float32: for receiver i and the source at
    offset (dy, dx), amp_i * (S(D_i, alpha_ij) rho - g_i Kc(cell_j - cell_i)), with the
    pixel's own cone mean ``selfw`` for j = i; 0 where the source is off the image.
    Per receiver the channel-independent part (cell offsets, alpha_ij's table node) is
    found once (:func:`_receiver_taps`), then each channel's weights (:func:`_tap_weight`);
    :func:`near_forward` applies the same weights without storing them.
    """
    nc = stab.shape[0]
    na = stab.shape[2]
    side = 2 * R + 1
    nt = side * side
    out = np.zeros(((row1 - row0) * W, nt, nc), dtype=np.float32)
    for yi in nb.prange(row0, row1):
        xks = np.empty(nt, np.int64)
        xfs = np.empty(nt)
        kos = np.empty(nt, np.int64)
        for xi in range(W):
            i = yi * W + xi
            ii = i - row0 * W
            if amp[i, 0] == 0.0 and amp[i, nc - 1] == 0.0:
                continue
            _receiver_taps(
                i, yi, xi, H, W, R, rays, la0, dla, na, rc, cell_y, cell_x, xks, xfs, kos
            )
            k0 = lev0[i]
            f = levf[i]
            g = 1.0 - f
            gs = gscale[i]
            for ch in range(nc):
                am = amp[i, ch]
                a0 = am * g
                a1 = am * f
                c0 = a0 * gs
                c1 = a1 * gs
                for t in range(nt):
                    if kos[t] < 0:
                        continue
                    out[ii, t, ch] = _tap_weight(
                        stab,
                        rho,
                        kcn,
                        selfw,
                        i,
                        ch,
                        k0,
                        t,
                        am,
                        a0,
                        a1,
                        c0,
                        c1,
                        xks[t],
                        xfs[t],
                        kos[t],
                    )
    return out


def _near_forward(  # type: ignore[no-untyped-def]
    X,
    out,
    H,
    W,
    R,
    rays,
    selfw,
    lev0,
    levf,
    amp,
    stab,
    la0,
    dla,
    kcn,
    rc,
    cell_y,
    cell_x,
    rho,
    gscale,
):
    """out_i += sum_j w_ij X_j with the weights of :func:`near_weights` built on the fly
    (one forward application without storing the (N, (2R+1)^2, C) weights).

    The weights come from the same helpers as in :func:`near_weights` (rounded through
    float32 like the stored ones; parallel over image rows)."""
    nc = stab.shape[0]
    na = stab.shape[2]
    side = 2 * R + 1
    nt = side * side
    for yi in nb.prange(H):
        xks = np.empty(nt, np.int64)
        xfs = np.empty(nt)
        kos = np.empty(nt, np.int64)
        jofs = np.empty(nt, np.int64)  # source index offset of each tap
        for t in range(nt):
            jofs[t] = (t // side - R) * W + (t % side - R)
        for xi in range(W):
            i = yi * W + xi
            if amp[i, 0] == 0.0 and amp[i, nc - 1] == 0.0:
                continue
            _receiver_taps(
                i, yi, xi, H, W, R, rays, la0, dla, na, rc, cell_y, cell_x, xks, xfs, kos
            )
            k0 = lev0[i]
            f = levf[i]
            g = 1.0 - f
            gs = gscale[i]
            for ch in range(nc):
                am = amp[i, ch]
                a0 = am * g
                a1 = am * f
                c0 = a0 * gs
                c1 = a1 * gs
                acc = 0.0
                for t in range(nt):
                    if kos[t] < 0:
                        continue
                    wgt = _tap_weight(
                        stab,
                        rho,
                        kcn,
                        selfw,
                        i,
                        ch,
                        k0,
                        t,
                        am,
                        a0,
                        a1,
                        c0,
                        c1,
                        xks[t],
                        xfs[t],
                        kos[t],
                    )
                    acc += wgt * X[i + jofs[t], ch]
                out[i, ch] += acc


def _apply_weights(Wt, F, H, W, R, row0, out):  # type: ignore[no-untyped-def]
    """out_i += sum_t Wt[i, t] F[j(i, t)] for the receivers of ``Wt`` (rows from row0)."""
    nc = F.shape[1]
    side = 2 * R + 1
    i0 = row0 * W
    for ii in nb.prange(Wt.shape[0]):
        i = i0 + ii
        yi = i // W
        xi = i - yi * W
        for dy in range(-R, R + 1):
            yj = yi + dy
            if yj < 0 or yj >= H:
                continue
            for dx in range(-R, R + 1):
                xj = xi + dx
                if xj < 0 or xj >= W:
                    continue
                j = yj * W + xj
                t = (dy + R) * side + (dx + R)
                for ch in range(nc):
                    out[i, ch] += Wt[ii, t, ch] * F[j, ch]


def _apply_weights_adjoint(Wt, Y, H, W, R, row0, out):  # type: ignore[no-untyped-def]
    """Adjoint of :func:`apply_weights`: out_j += sum over the receivers i of ``Wt`` of
    Wt[i, t(j - i)] Y_i, scattered receiver by receiver (``Wt`` read in order). Receiver rows
    are taken in 2R + 1 passes of rows 2R + 1 apart, so the rows written in parallel within
    a pass never overlap (race-free)."""
    nc = Y.shape[1]
    side = 2 * R + 1
    n_rec = Wt.shape[0] // W
    for phase in range(side):
        for r in nb.prange((n_rec - phase + side - 1) // side):
            yi = row0 + phase + r * side
            for xi in range(W):
                i = yi * W + xi
                ii = i - row0 * W
                for dy in range(-R, R + 1):
                    yj = yi + dy
                    if yj < 0 or yj >= H:
                        continue
                    for dx in range(-R, R + 1):
                        xj = xi + dx
                        if xj < 0 or xj >= W:
                            continue
                        j = yj * W + xj
                        t = (dy + R) * side + (dx + R)
                        for ch in range(nc):
                            out[j, ch] += Wt[ii, t, ch] * Y[i, ch]


def _far_gather(conv_a, conv_b, idx, wts, lw, inv_d, scale, out, ch):  # type: ignore[no-untyped-def]
    """out[i, ch] += scale_i sum_k lw[k, i] (read_i(conv_a[k]) + read_i(conv_b[k]) / D_i):
    the far field's reads of the per-level convolutions (L, M), through the K corner cells
    ``idx`` (K, N) with weights ``wts`` (nearest cell: K = 1; bilinear: K = 4)."""
    nl = conv_a.shape[0]
    nk = idx.shape[0]
    for i in nb.prange(idx.shape[1]):
        acc = 0.0
        for k in range(nl):
            lk = lw[k, i]
            if lk == 0.0:
                continue
            va = 0.0
            vb = 0.0
            for q in range(nk):
                c = idx[q, i]
                w = wts[q, i]
                va += w * conv_a[k, c]
                vb += w * conv_b[k, c]
            acc += lk * (va + vb * inv_d[i])
        out[i, ch] += acc * scale[i]


def _far_scatter(y, idx, wts, lw, inv_d, rec, rec_b):  # type: ignore[no-untyped-def]
    """Adjoint of :func:`far_gather` for one channel (y = Y scale): rec[k] += the reads'
    transpose of lw[k] y, rec_b[k] of lw[k] y / D (parallel over the levels)."""
    nk = idx.shape[0]
    for k in nb.prange(rec.shape[0]):
        for i in range(idx.shape[1]):
            v = lw[k, i] * y[i]
            if v == 0.0:
                continue
            vb = v * inv_d[i]
            for q in range(nk):
                c = idx[q, i]
                w = wts[q, i]
                rec[k, c] += w * v
                rec_b[k, c] += w * vb


# -- operator set-up ----------------------------------------------------------------------
@nb.njit(inline="always", cache=True)
def _locate(xp, x):  # type: ignore[no-untyped-def]
    """np.interp's interval of x on the sorted grid xp: j with xp[j] <= x < xp[j + 1],
    -1 below xp[0], xp.size - 1 at or above the last node (the grid is near-uniform: the
    first guess is off by at most a node or two)."""
    n = xp.size
    if x < xp[0]:
        return -1
    if x >= xp[n - 1]:
        return n - 1
    j = int((x - xp[0]) / (xp[n - 1] - xp[0]) * (n - 1))
    j = min(max(j, 0), n - 2)
    while j > 0 and xp[j] > x:
        j -= 1
    while j < n - 2 and xp[j + 1] <= x:
        j += 1
    return j


@nb.njit(inline="always", cache=True)
def _interp_row(xp, fp, t, j, x):  # type: ignore[no-untyped-def]
    """np.interp(x, xp, fp[t]) at the interval j of :func:`_locate` (its arithmetic)."""
    if j < 0:
        return fp[t, 0]
    if j >= xp.size - 1:
        return fp[t, xp.size - 1]
    slope = (fp[t, j + 1] - fp[t, j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[t, j]


@nb.njit(inline="always", cache=True)
def _window(r, mode, r1, r2):  # type: ignore[no-untyped-def]
    """The fine grid's taper (mode 0), its complement (1) or 1 (2), at distance r [px]."""
    if mode == 2:
        return 1.0
    t = min(max((r - r1) / (r2 - r1), 0.0), 1.0)
    v = 0.5 * (1.0 + math.cos(math.pi * t))
    return v if mode == 0 else 1.0 - v


@nb.njit(inline="always", cache=True)
def _add_sample(out, m, tab_t, la, j, lr, w):  # type: ignore[no-untyped-def]
    """out[m] += w * every column of ``tab_t`` (A, T) read at lr, interval j of :func:`_locate`."""
    na = la.size
    if j < 0:
        for t in range(tab_t.shape[1]):
            out[m, t] += tab_t[0, t] * w
    elif j >= na - 1:
        for t in range(tab_t.shape[1]):
            out[m, t] += tab_t[na - 1, t] * w
    else:
        fr = (lr - la[j]) / (la[j + 1] - la[j])
        for t in range(tab_t.shape[1]):
            out[m, t] += (tab_t[j, t] + (tab_t[j + 1, t] - tab_t[j, t]) * fr) * w


def _cell_means(oy, ox, cell_angle, cell_px, mode, r1, r2, la, tab_t, amin, near):  # type: ignore[no-untyped-def]
    """Cell means of tab * window at the cell offsets (oy, ox) (M,), for every column of
    ``tab_t`` (A, T) on the log-angle nodes ``la``: (M, T).

    At offset r (cells) the table is read at log(max(r cell_angle, amin)) (linear in log
    angle, clamped at the ends, like np.interp) and the window (:func:`_window`) at
    r cell_px pixels; cells within ``near`` of the origin (Chebyshev) are the mean of 4x4
    sub-samples. All columns share each sample's interval on ``la``."""
    m_n = oy.size
    out = np.zeros((m_n, tab_t.shape[1]))
    for m in nb.prange(m_n):
        y = oy[m]
        x = ox[m]
        if abs(y) <= near and abs(x) <= near:
            for a in range(4):
                sv = (a + 0.5) / 4 - 0.5
                for b in range(4):
                    su = (b + 0.5) / 4 - 0.5
                    rr = math.hypot(y + sv, x + su)
                    lr = math.log(max(rr * cell_angle, amin))
                    w = _window(rr * cell_px, mode, r1, r2) / 16.0
                    _add_sample(out, m, tab_t, la, _locate(la, lr), lr, w)
        else:
            r = math.hypot(y, x)
            lr = math.log(max(r * cell_angle, amin))
            _add_sample(out, m, tab_t, la, _locate(la, lr), lr, _window(r * cell_px, mode, r1, r2))
    return out


@nb.njit(cache=True)
def self_average_table(mtab, la0, dla, omegas, gx, gw):  # type: ignore[no-untyped-def]
    """:func:`self_average` of every row of ``mtab`` (T, A) at every solid angle (G,): (T, G)."""
    nt = mtab.shape[0]
    ng = omegas.size
    out = np.empty((nt, ng))
    for q in range(nt * ng):
        t = q // ng
        g = q - t * ng
        out[t, g] = self_average(mtab[t], la0, dla, omegas[g], gx, gw)
    return out


def _level_interp(x, xp, tab, lev0, levf):  # type: ignore[no-untyped-def]
    """Per pixel i and channel: np.interp(x_i, xp, tab[ch, k]) between the range levels
    k = lev0_i (weight 1 - levf_i) and lev0_i + 1 (levf_i); ``tab`` (C, L, G): (N, C)."""
    n = x.size
    nc, nl, ng = tab.shape
    out = np.empty((n, nc))
    flat = tab.reshape(nc * nl, ng)
    for i in nb.prange(n):
        j = _locate(xp, x[i])
        k0 = lev0[i]
        f = levf[i]
        for ch in range(nc):
            v0 = _interp_row(xp, flat, ch * nl + k0, j, x[i])
            v1 = _interp_row(xp, flat, ch * nl + k0 + 1, j, x[i])
            out[i, ch] = v0 * (1 - f) + v1 * f
    return out


_cell_means_par, _cell_means_ser = _twins(_cell_means)
_level_interp_par, _level_interp_ser = _twins(_level_interp)


def cell_means(oy, ox, cell_angle, cell_px, mode, r1, r2, la, tab_t, amin, near):  # type: ignore[no-untyped-def]
    """:func:`_cell_means`, parallel over the offsets when the work is large."""
    fn = _cell_means_par if oy.size * tab_t.shape[1] >= SERIAL_BELOW else _cell_means_ser
    return fn(oy, ox, cell_angle, cell_px, mode, r1, r2, la, tab_t, amin, near)


def level_interp(x, xp, tab, lev0, levf):  # type: ignore[no-untyped-def]
    """:func:`_level_interp`, parallel over the pixels when the work is large."""
    fn = _level_interp_par if x.size * tab.shape[0] >= SERIAL_BELOW else _level_interp_ser
    return fn(x, xp, tab, lev0, levf)


# -- kernel tables ------------------------------------------------------------------------
def _shape_sums(base, ta, cd):  # type: ignore[no-untyped-def]
    """sum_p base[a, p] exp(-cd_t ta[a, p]) for every attenuation cd (T,): (T, A)
    (the psi quadrature of :func:`uwlab.model.blur_tables.shape_table`)."""
    nt = cd.size
    na, npsi = ta.shape
    out = np.empty((nt, na))
    for a in nb.prange(na):
        for t in range(nt):
            m = -cd[t]
            acc = 0.0
            for p in range(npsi):
                acc += base[a, p] * math.exp(m * ta[a, p])
            out[t, a] = acc
    return out


@nb.njit(cache=True)
def path_integrals(geo, r, z, c):  # type: ignore[no-untyped-def]
    """Trapezoid over z (Z,) of exp(c z) geo exp(-c r) (geo, r: (A, Z)) for every
    extinction c (C,): (C, A) (:func:`uwlab.model.blur_tables.range_derivative`)."""
    nc = c.size
    na, nz = geo.shape
    out = np.zeros((nc, na))
    ez = np.empty((nc, nz))
    for ch in range(nc):
        for q in range(nz):
            ez[ch, q] = math.exp(c[ch] * z[q])
    for a in range(na):
        for ch in range(nc):
            cc = c[ch]
            prev = ez[ch, 0] * geo[a, 0] * math.exp(-cc * r[a, 0])
            acc = 0.0
            for q in range(1, nz):
                cur = ez[ch, q] * geo[a, q] * math.exp(-cc * r[a, q])
                acc += 0.5 * (prev + cur) * (z[q] - z[q - 1])
                prev = cur
            out[ch, a] = acc
    return out


_shape_sums_par, _shape_sums_ser = _twins(_shape_sums)


def shape_sums(base, ta, cd):  # type: ignore[no-untyped-def]
    """:func:`_shape_sums`, parallel over the angles when the work is large."""
    fn = _shape_sums_par if ta.size * cd.size >= 4 * SERIAL_BELOW else _shape_sums_ser
    return fn(base, ta, cd)


# -- grids ----------------------------------------------------------------------------------
def _grid_cells(xy, ox0, oy0, delta, gx, gy, bilinear):  # type: ignore[no-untyped-def]
    """Per pixel: nearest cell (x, y, flat) of the equidistant coordinates ``xy`` (N, 2) on
    the grid of origin (ox0, oy0), cell ``delta``, gx x gy cells, and the cells and
    weights (K, N) a receiver reads (bilinear: K = 4, corners clipped to the grid; else
    K = 1, its own cell); the arithmetic of :class:`uwlab.model.blur_grid.GridConvolution`."""
    n = xy.shape[0]
    cx = np.empty(n, np.int64)
    cy = np.empty(n, np.int64)
    cf = np.empty(n, np.int64)
    nk = 4 if bilinear else 1
    idx = np.empty((nk, n), np.int64)
    wts = np.empty((nk, n))
    for i in nb.prange(n):
        fx = (xy[i, 0] - ox0) / delta
        fy = (xy[i, 1] - oy0) / delta
        ix = np.int64(np.rint(fx))
        iy = np.int64(np.rint(fy))
        cx[i] = ix
        cy[i] = iy
        cf[i] = iy * gx + ix
        if not bilinear:
            idx[0, i] = cf[i]
            wts[0, i] = 1.0
            continue
        x0 = min(max(np.int64(math.floor(fx)), 0), gx - 2)
        y0 = min(max(np.int64(math.floor(fy)), 0), gy - 2)
        ax = fx - x0
        ay = fy - y0
        idx[0, i] = y0 * gx + x0
        idx[1, i] = y0 * gx + x0 + 1
        idx[2, i] = (y0 + 1) * gx + x0
        idx[3, i] = (y0 + 1) * gx + x0 + 1
        wts[0, i] = (1 - ax) * (1 - ay)
        wts[1, i] = ax * (1 - ay)
        wts[2, i] = (1 - ax) * ay
        wts[3, i] = ax * ay
    return cx, cy, cf, idx, wts


def _cell_solid_angles(gx, gy, delta, ox0, oy0):  # type: ignore[no-untyped-def]
    """Solid angle (gy gx,) of every cell of an equidistant grid: delta^2 sin(theta)/theta."""
    out = np.empty(gx * gy)
    for c in nb.prange(gx * gy):
        y = c // gx
        x = c - y * gx
        th = math.hypot(x * delta + ox0, y * delta + oy0)
        s = math.sin(th) / th if th > 1e-15 else 1.0
        out[c] = s * delta**2
    return out


# -- one thread or several, by size -------------------------------------------------------
_near_weights = _twins(_near_weights)
_near_forward = _twins(_near_forward)
_apply_weights = _twins(_apply_weights)
_apply_weights_adjoint = _twins(_apply_weights_adjoint)
_far_gather = _twins(_far_gather)
_far_scatter = _twins(_far_scatter)
_grid_cells = _twins(_grid_cells)
_cell_solid_angles = _twins(_cell_solid_angles)


def _pick(pair, n):  # type: ignore[no-untyped-def]
    return pair[0] if n >= SERIAL_PIXELS else pair[1]


def near_weights(row0, row1, H, W, *args):  # type: ignore[no-untyped-def]
    """:func:`_near_weights` (one thread for small images)."""
    return _pick(_near_weights, (row1 - row0) * W)(row0, row1, H, W, *args)


def near_forward(X, out, H, W, *args):  # type: ignore[no-untyped-def]
    """:func:`_near_forward` (one thread for small images)."""
    return _pick(_near_forward, H * W)(X, out, H, W, *args)


def apply_weights(Wt, F, H, W, R, row0, out):  # type: ignore[no-untyped-def]
    """:func:`_apply_weights` (one thread for small images)."""
    return _pick(_apply_weights, Wt.shape[0])(Wt, F, H, W, R, row0, out)


def apply_weights_adjoint(Wt, Y, H, W, R, row0, out):  # type: ignore[no-untyped-def]
    """:func:`_apply_weights_adjoint` (one thread for small images)."""
    return _pick(_apply_weights_adjoint, Wt.shape[0])(Wt, Y, H, W, R, row0, out)


def far_gather(conv_a, conv_b, idx, wts, lw, inv_d, scale, out, ch):  # type: ignore[no-untyped-def]
    """:func:`_far_gather` (one thread for small images)."""
    return _pick(_far_gather, idx.shape[1])(conv_a, conv_b, idx, wts, lw, inv_d, scale, out, ch)


def far_scatter(y, idx, wts, lw, inv_d, rec, rec_b):  # type: ignore[no-untyped-def]
    """:func:`_far_scatter` (one thread for small images)."""
    return _pick(_far_scatter, idx.shape[1])(y, idx, wts, lw, inv_d, rec, rec_b)


def grid_cells(xy, ox0, oy0, delta, gx, gy, bilinear):  # type: ignore[no-untyped-def]
    """:func:`_grid_cells` (one thread for small images)."""
    return _pick(_grid_cells, xy.shape[0])(xy, ox0, oy0, delta, gx, gy, bilinear)


def cell_solid_angles(gx, gy, delta, ox0, oy0):  # type: ignore[no-untyped-def]
    """:func:`_cell_solid_angles` (one thread for small grids)."""
    return _pick(_cell_solid_angles, gx * gy)(gx, gy, delta, ox0, oy0)
