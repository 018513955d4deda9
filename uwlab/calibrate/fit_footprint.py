"""What each fit pixel sees of the board, and where the board shadows the water.

Two pieces of geometry the water fit needs beyond the model's pixel-centre tracing
(docs/explanation/water-fit.md, "Cause of the bias on independent data"):

* :func:`footprint_pattern`: the fraction of each pixel's footprint that is white on the
  board (the box-filtered pattern a camera records) and the fraction that is on the board
  at all. At the fit resolution a ChArUco square is a few pixels wide and its white margin
  around the marker one or two: point-sampling the pattern at pixel centres, and keeping
  only pixels far from every edge, leaves almost nothing but black squares.
* :func:`shadow_interval`: the range interval of a line of sight that lies in the board's
  shadow from a point light. Open-water pixels beside the board look through water the
  board shades; the model's backscatter has no visibility term.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uwlab.scene.board import MARKER_WHITE, WHITE_SQUARE, Board
from uwlab.scene.camera import Camera

#: sub-samples per pixel side of :func:`footprint_pattern`
FOOTPRINT_SUBSAMPLES = 6
#: sub-samples per side of the pixels an edge may cross (:func:`footprint_pattern`)
FOOTPRINT_REFINE = 32


def footprint_pattern(
    board: Board,
    camera: Camera,
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    *,
    n: int = FOOTPRINT_SUBSAMPLES,
    refine: int = FOOTPRINT_REFINE,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Box-filtered board pattern of every pixel.

    Parameters
    ----------
    board : Board
    camera : Camera
    R : (3, 3) ndarray, t : (3,) ndarray
        Board -> camera pose (``X_cam = R X_board + t``).
    n : int
        Sub-samples per pixel side (n x n rays per pixel, uniform over the pixel square).
    refine : int
        Sub-samples per side where an albedo edge or the board's edge may cross the pixel
        (its own n x n samples differ, or a neighbour's pattern or cover differs from its
        own); 0: none. With n samples the white fraction comes in steps of 1 / n^2 and an
        edge's place to 1 / (2 n) of a pixel: at n = 6 a black pixel beside a white edge
        may hold up to 8 % white unseen, +170 % of a 0.04 black albedo.

    Returns
    -------
    pattern : (H * W,) ndarray
        Fraction of the pixel's on-board footprint that is white (NaN off the board).
    cover : (H * W,) ndarray
        Fraction of the footprint on the board (1: the pixel sees only board).
    """
    h, w = camera.shape
    pattern, cover = _sample(board, camera, R, t, np.arange(h * w), n)
    if refine > n:
        pimg = np.nan_to_num(pattern, nan=-1.0).reshape(h, w)
        cimg = cover.reshape(h, w)
        edge = ((pimg > 0) & (pimg < 1)) | ((cimg > 0) & (cimg < 1))
        for img in (pimg, cimg):
            pad = np.pad(img, 1, mode="edge")
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    edge |= pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] != img
        idx = np.flatnonzero(edge)
        if idx.size:
            pattern[idx], cover[idx] = _sample(board, camera, R, t, idx, refine)
    return pattern, cover


def _sample(
    board: Board,
    camera: Camera,
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    pixels: NDArray[np.intp],
    n: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """White fraction and cover of ``pixels`` (flat indices) from n x n rays each."""
    w = camera.shape[1]
    o = (np.arange(n) + 0.5) / n - 0.5
    du, dv = (a.reshape(-1) for a in np.meshgrid(o, o))
    nb = np.asarray(R, np.float64)[:, 2]
    t = np.asarray(t, np.float64)
    off = float(nb @ t)
    pattern = np.full(pixels.size, np.nan)
    cover = np.zeros(pixels.size)
    vv, uu = np.divmod(np.asarray(pixels, np.intp), w)
    bw, bh = board.size_m
    step = max(1, 250_000 // (n * n))
    for s0 in range(0, pixels.size, step):
        sl = slice(s0, min(pixels.size, s0 + step))
        d = camera.rays_at(uu[sl, None] + du[None], vv[sl, None] + dv[None])
        with np.errstate(divide="ignore", invalid="ignore"):
            rng = off / (d @ nb)
        q = (d * rng[..., None] - t) @ R
        inside = (
            (rng > 0) & (q[..., 0] >= 0) & (q[..., 0] <= bw) & (q[..., 1] >= 0) & (q[..., 1] <= bh)
        )
        cls = board.classify(np.where(inside, q[..., 0], 0.0), np.where(inside, q[..., 1], 0.0))
        white = ((cls == WHITE_SQUARE) | (cls == MARKER_WHITE)) & inside
        ni = inside.sum(axis=1)
        cover[sl] = ni / (n * n)
        with np.errstate(divide="ignore", invalid="ignore"):
            pattern[sl] = np.where(ni > 0, white.sum(axis=1) / ni, np.nan)
    return pattern, cover


def shadow_interval(
    dirs: NDArray[np.float64],
    light_pos: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    size: tuple[float, float],
    rays: NDArray[np.bool_],
    *,
    t_max: float = 80.0,
    n: int = 3000,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Range interval [t_in, t_out] of each line of sight in the board's shadow.

    A point y of the ray is shadowed when the segment light -> y crosses the board
    rectangle. The shadow of a convex rectangle is a convex (infinite) frustum, so each
    ray meets it in one interval. Evaluated on ``n`` log-spaced ranges up to ``t_max``
    (relative resolution 0.3 %).

    Parameters
    ----------
    dirs : (N, 3) unit rays from the pinhole
    light_pos : (3,) light position [m]
    R, t : board pose; size : board extent (w, h) [m]
    rays : (N,) bool, the rays to examine (others get NaN)

    Returns
    -------
    t_in, t_out : (N,) ndarray
        NaN where the ray is never shadowed; ``t_out = inf`` where it is still shadowed at
        ``t_max``.
    """
    nr = dirs.shape[0]
    t_in = np.full(nr, np.nan)
    t_out = np.full(nr, np.nan)
    idx = np.flatnonzero(rays)
    if idx.size == 0:
        return t_in, t_out
    ts = np.geomspace(1e-3, t_max, n)
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64)
    lp = np.asarray(light_pos, np.float64)
    nb = R[:, 2]
    off = float(nb @ t)
    sl = float(nb @ lp) - off
    w, h = size
    for s0 in range(0, idx.size, 256):
        ii = idx[s0 : s0 + 256]
        p = dirs[ii][:, None, :] * ts[None, :, None]  # (k, n, 3)
        sp = p @ nb - off
        cross = sl * sp < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = sl / (sl - sp)
        x = lp[None, None, :] + (p - lp[None, None, :]) * lam[..., None]
        q = (x - t) @ R
        shadow = cross & (q[..., 0] >= 0) & (q[..., 0] <= w) & (q[..., 1] >= 0) & (q[..., 1] <= h)
        anyv = shadow.any(axis=1)
        first = np.argmax(shadow, axis=1)
        last = n - 1 - np.argmax(shadow[:, ::-1], axis=1)
        t_in[ii] = np.where(anyv, ts[first], np.nan)
        t_out[ii] = np.where(
            anyv, np.where(last == n - 1, np.inf, ts[np.minimum(last + 1, n - 1)]), np.nan
        )
    return t_in, t_out
