"""Numba kernels of the pixel footprint: the exact mean of a bilinear texture over a
convex polygon (a pixel's preimage on a plane), its coverage and its centroid.

Coordinates are *padded texel coordinates*: the texture (Ht, Wt, C) is padded by one
replicated texel on every side (``pad_texture``), node (k, j) of the padded texture sits
at (X, Y) = (k, j), so texel (i, j) of the original has its centre at (i + 1, j + 1) and
the plane's extent is [0.5, Wt + 0.5] x [0.5, Ht + 0.5]. On each unit cell between nodes
the bilinear interpolant (clamped to the edge, as ``Plane`` looks textures up) is a
bilinear polynomial, so its integral over a polygon inside the cell is a combination of
the polygon's moments (1, x, y, xy), which are closed forms of its vertices (Green's
theorem). Cells wholly inside the polygon come from per-row prefix sums of the cell
integrals, so the cost per pixel grows with the footprint's perimeter in texels, not its
area.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

#: scratch vertices per polygon (a quad clipped by a rectangle and a cell: <= 12)
_NV = 16


def pad_texture(tex: NDArray[np.float64]) -> NDArray[np.float64]:
    """(Ht + 2, Wt + 2, C) edge-replicated copy of ``tex`` (Ht, Wt, C)."""
    return np.ascontiguousarray(np.pad(tex, ((1, 1), (1, 1), (0, 0)), mode="edge"))


def row_prefix(padded: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per cell row j, prefix sums over k of the cell integrals (Hp - 1, Wp, C).

    ``out[j, k]`` = sum of the integrals of the bilinear interpolant over cells
    [k', k' + 1] x [j, j + 1], k' < k (each the mean of its four nodes).
    """
    cell = 0.25 * (padded[:-1, :-1] + padded[:-1, 1:] + padded[1:, :-1] + padded[1:, 1:])
    out = np.zeros((cell.shape[0], cell.shape[1] + 1, cell.shape[2]))
    np.cumsum(cell, axis=1, out=out[:, 1:])
    return out


@nb.njit(inline="always", cache=True)
def _clip(xs, ys, n, axis, value, keep_above, ox, oy):  # type: ignore[no-untyped-def]
    """Sutherland-Hodgman clip of polygon (xs, ys)[:n] to the half-plane
    coord >= value (keep_above) or <= value; result in (ox, oy), returns its size."""
    m = 0
    if n == 0:
        return 0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        ai = xs[i] if axis == 0 else ys[i]
        aj = xs[j] if axis == 0 else ys[j]
        di = ai - value if keep_above else value - ai
        dj = aj - value if keep_above else value - aj
        if di >= 0.0:
            ox[m] = xs[i]
            oy[m] = ys[i]
            m += 1
        if (di >= 0.0) != (dj >= 0.0):
            f = di / (di - dj)
            ox[m] = xs[i] + f * (xs[j] - xs[i])
            oy[m] = ys[i] + f * (ys[j] - ys[i])
            m += 1
    return m


@nb.njit(inline="always", cache=True)
def _moments(xs, ys, n, x0, y0):  # type: ignore[no-untyped-def]
    """Integrals of 1, x, y, x*y over polygon (xs, ys)[:n] in coordinates relative to
    (x0, y0); signed by orientation (counter-clockwise positive)."""
    a = 0.0
    mx = 0.0
    my = 0.0
    mxy = 0.0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        xi = xs[i] - x0
        yi = ys[i] - y0
        xj = xs[j] - x0
        yj = ys[j] - y0
        cr = xi * yj - xj * yi
        a += cr
        mx += (xi + xj) * cr
        my += (yi + yj) * cr
        mxy += (xi * yj + 2.0 * xi * yi + 2.0 * xj * yj + xj * yi) * cr
    return a / 2.0, mx / 6.0, my / 6.0, mxy / 24.0


@nb.njit(inline="always", cache=True)
def _add_cell(xs, ys, n, k, j, tex, acc, sign):  # type: ignore[no-untyped-def]
    """acc += integral over polygon (inside cell (k, j)) of the bilinear interpolant."""
    m0, mx, my, mxy = _moments(xs, ys, n, float(k), float(j))
    w00 = sign * (m0 - mx - my + mxy)
    w10 = sign * (mx - mxy)
    w01 = sign * (my - mxy)
    w11 = sign * mxy
    for c in range(acc.size):
        acc[c] += (
            w00 * tex[j, k, c]
            + w10 * tex[j, k + 1, c]
            + w01 * tex[j + 1, k, c]
            + w11 * tex[j + 1, k + 1, c]
        )


@nb.njit(inline="always", cache=True)
def _inside(xs, ys, n, px, py, sign):  # type: ignore[no-untyped-def]
    """Point (px, py) inside (or on) the convex polygon of orientation ``sign``."""
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        cr = (xs[j] - xs[i]) * (py - ys[i]) - (ys[j] - ys[i]) * (px - xs[i])
        if sign * cr < -1e-12:
            return False
    return True


@nb.njit(cache=True)
def polygon_mean(qx, qy, tex, pref, acc, s):  # type: ignore[no-untyped-def]
    """Footprint of the convex quad (qx, qy)[:4] (padded texel coordinates) on the plane.

    ``s`` is scratch (8, _NV). Fills ``acc`` (C,) with the mean of the texture over the
    part of the quad on the plane; returns (cover, centroid x, centroid y): cover = that
    part's area / the quad's area (0: off the plane, ``acc`` then 0).
    """
    hp, wp = tex.shape[0], tex.shape[1]
    ht, wt = hp - 2, wp - 2
    for c in range(acc.size):
        acc[c] = 0.0
    x0 = min(min(qx[0], qx[1]), min(qx[2], qx[3]))
    x1 = max(max(qx[0], qx[1]), max(qx[2], qx[3]))
    y0 = min(min(qy[0], qy[1]), min(qy[2], qy[3]))
    y1 = max(max(qy[0], qy[1]), max(qy[2], qy[3]))
    aq, mx, my, mxy = _moments(qx, qy, 4, qx[0], qy[0])
    if aq == 0.0:
        return 0.0, 0.0, 0.0
    k = int(np.floor(x0))
    j = int(np.floor(y0))
    if (
        x0 >= 0.5
        and x1 <= wt + 0.5
        and y0 >= 0.5
        and y1 <= ht + 0.5
        and x1 <= k + 1
        and y1 <= j + 1
    ):
        # wholly on the plane and inside one cell: moments about the cell's corner
        dx = qx[0] - k
        dy = qy[0] - j
        m0 = aq
        lx = mx + dx * aq
        ly = my + dy * aq
        lxy = mxy + dy * mx + dx * my + dx * dy * aq
        w00 = (m0 - lx - ly + lxy) / aq
        w10 = (lx - lxy) / aq
        w01 = (ly - lxy) / aq
        w11 = lxy / aq
        for c in range(acc.size):
            acc[c] = (
                w00 * tex[j, k, c]
                + w10 * tex[j, k + 1, c]
                + w01 * tex[j + 1, k, c]
                + w11 * tex[j + 1, k + 1, c]
            )
        return 1.0, qx[0] + mx / aq, qy[0] + my / aq
    for i in range(4):
        s[0, i] = qx[i]
        s[1, i] = qy[i]
    # clip to the plane's extent [0.5, wt + 0.5] x [0.5, ht + 0.5]
    n = _clip(s[0], s[1], 4, 0, 0.5, True, s[2], s[3])
    n = _clip(s[2], s[3], n, 0, wt + 0.5, False, s[0], s[1])
    n = _clip(s[0], s[1], n, 1, 0.5, True, s[2], s[3])
    n = _clip(s[2], s[3], n, 1, ht + 0.5, False, s[0], s[1])
    if n < 3:
        return 0.0, 0.0, 0.0
    px, py = s[0], s[1]
    ap, mx, my, _ = _moments(px, py, n, qx[0], qy[0])
    if ap == 0.0 or ap / aq <= 0.0:
        return 0.0, 0.0, 0.0
    sign = 1.0 if ap > 0 else -1.0
    cx = qx[0] + mx / ap
    cy = qy[0] + my / ap
    x0 = px[0]
    x1 = px[0]
    y0 = py[0]
    y1 = py[0]
    for i in range(1, n):
        x0 = min(x0, px[i])
        x1 = max(x1, px[i])
        y0 = min(y0, py[i])
        y1 = max(y1, py[i])
    k0 = min(max(int(np.floor(x0)), 0), wp - 2)
    k1 = min(max(int(np.floor(x1)), 0), wp - 2)
    j0 = min(max(int(np.floor(y0)), 0), hp - 2)
    j1 = min(max(int(np.floor(y1)), 0), hp - 2)
    if k0 == k1 and j0 == j1:
        _add_cell(px, py, n, k0, j0, tex, acc, sign)
    else:
        for j in range(j0, j1 + 1):
            nb_ = _clip(px, py, n, 1, float(j), True, s[2], s[3])
            nb_ = _clip(s[2], s[3], nb_, 1, float(j + 1), False, s[4], s[5])
            if nb_ < 3:
                continue
            bx, by = s[4], s[5]
            lo = bx[0]
            hi = bx[0]
            for i in range(1, nb_):
                lo = min(lo, bx[i])
                hi = max(hi, bx[i])
            kl = min(max(int(np.floor(lo)), 0), wp - 2)
            kr = min(max(int(np.floor(hi)), 0), wp - 2)
            # boundary cells from both ends, then the inside run by prefix sums
            while kl <= kr:
                if (
                    _inside(px, py, n, kl, j, sign)
                    and _inside(px, py, n, kl + 1, j, sign)
                    and _inside(px, py, n, kl, j + 1, sign)
                    and _inside(px, py, n, kl + 1, j + 1, sign)
                ):
                    break
                m = _clip(bx, by, nb_, 0, float(kl), True, s[2], s[3])
                m = _clip(s[2], s[3], m, 0, float(kl + 1), False, s[6], s[7])
                if m >= 3:
                    _add_cell(s[6], s[7], m, kl, j, tex, acc, sign)
                kl += 1
            while kr >= kl:
                if (
                    _inside(px, py, n, kr, j, sign)
                    and _inside(px, py, n, kr + 1, j, sign)
                    and _inside(px, py, n, kr, j + 1, sign)
                    and _inside(px, py, n, kr + 1, j + 1, sign)
                ):
                    break
                m = _clip(bx, by, nb_, 0, float(kr), True, s[2], s[3])
                m = _clip(s[2], s[3], m, 0, float(kr + 1), False, s[6], s[7])
                if m >= 3:
                    _add_cell(s[6], s[7], m, kr, j, tex, acc, sign)
                kr -= 1
            if kl <= kr:
                for c in range(acc.size):
                    acc[c] += pref[j, kr + 1, c] - pref[j, kl, c]
    area = abs(ap)
    for c in range(acc.size):
        acc[c] /= area
    return ap / aq, cx, cy


@nb.njit(inline="always", cache=True)
def _to_texels(x, y, frame, ht, wt):  # type: ignore[no-untyped-def]
    """Padded texel coordinates of the hit of ray (x, y, 1) with the plane; ok flag."""
    # frame: 0:3 front normal, 3 (center . normal), 4:7 corner, 7:10 u / size_u,
    # 10:13 v / size_v
    dn = x * frame[0] + y * frame[1] + frame[2]
    if dn >= 0.0:
        return 0.0, 0.0, False
    t = frame[3] / dn
    if t <= 0.0:
        return 0.0, 0.0, False
    rx = t * x - frame[4]
    ry = t * y - frame[5]
    rz = t - frame[6]
    s = rx * frame[7] + ry * frame[8] + rz * frame[9]
    tt = rx * frame[10] + ry * frame[11] + rz * frame[12]
    return s * wt + 0.5, tt * ht + 0.5, True


@nb.njit(parallel=True, cache=True)
def footprint_quads(corners, frame, tex, pref, mean, cover, cen):  # type: ignore[no-untyped-def]
    """Footprints of M pixel quads (M, 4, 2) of normalised image coordinates (corners in
    order around the quad). Fills mean (M, C), cover (M,) (NaN: the quad crosses the
    plane's horizon) and cen (M, 2) (padded texel coordinates of the covered centroid)."""
    m = corners.shape[0]
    ht, wt = tex.shape[0] - 2, tex.shape[1] - 2
    nch = tex.shape[2]
    chunk = 4096
    for b in nb.prange((m + chunk - 1) // chunk):
        s = np.empty((8, _NV))
        qx = np.empty(4)
        qy = np.empty(4)
        acc = np.empty(nch)
        for i in range(b * chunk, min(m, (b + 1) * chunk)):
            ok = True
            for q in range(4):
                tx, ty, hit = _to_texels(corners[i, q, 0], corners[i, q, 1], frame, ht, wt)
                qx[q] = tx
                qy[q] = ty
                ok = ok and hit
            if not ok:
                cover[i] = np.nan
                continue
            cv, ccx, ccy = polygon_mean(qx, qy, tex, pref, acc, s)
            cover[i] = cv
            cen[i, 0] = ccx
            cen[i, 1] = ccy
            for c in range(nch):
                mean[i, c] = acc[c]


@nb.njit(parallel=True, cache=True)
def footprint_grid(xy, pix, frame, tex, pref, mean, cover, cen):  # type: ignore[no-untyped-def]
    """As :func:`footprint_quads` for whole pixels: ``xy`` (H + 1, W + 1, 2) normalised
    coordinates of the pixel corners, ``pix`` (M,) flat (row-major) pixel indices."""
    m = pix.shape[0]
    hc, wc = xy.shape[0], xy.shape[1]
    w = wc - 1
    ht, wt = tex.shape[0] - 2, tex.shape[1] - 2
    nch = tex.shape[2]
    tx = np.empty((hc, wc))
    ty = np.empty((hc, wc))
    hits = np.empty((hc, wc), dtype=np.bool_)
    for r in nb.prange(hc):
        for col in range(wc):
            a, b, ok = _to_texels(xy[r, col, 0], xy[r, col, 1], frame, ht, wt)
            tx[r, col] = a
            ty[r, col] = b
            hits[r, col] = ok
    chunk = 4096
    for blk in nb.prange((m + chunk - 1) // chunk):
        s = np.empty((8, _NV))
        qx = np.empty(4)
        qy = np.empty(4)
        acc = np.empty(nch)
        for i in range(blk * chunk, min(m, (blk + 1) * chunk)):
            r = pix[i] // w
            col = pix[i] - r * w
            if not (
                hits[r, col] and hits[r, col + 1] and hits[r + 1, col + 1] and hits[r + 1, col]
            ):
                cover[i] = np.nan
                continue
            qx[0] = tx[r, col]
            qy[0] = ty[r, col]
            qx[1] = tx[r, col + 1]
            qy[1] = ty[r, col + 1]
            qx[2] = tx[r + 1, col + 1]
            qy[2] = ty[r + 1, col + 1]
            qx[3] = tx[r + 1, col]
            qy[3] = ty[r + 1, col]
            cv, ccx, ccy = polygon_mean(qx, qy, tex, pref, acc, s)
            cover[i] = cv
            cen[i, 0] = ccx
            cen[i, 1] = ccy
            for c in range(nch):
                mean[i, c] = acc[c]
