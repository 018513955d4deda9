"""Board pose from the whole board image: photometric alignment of its known pattern.

When too few ChArUco corners interpolate and too few ArUco markers decode (a far board,
whose marker bits are one or two pixels wide, in turbid water whose veil and blur eat
their contrast) the board is usually still plainly there: a bright rectangle with a
chessboard and the markers' patterns, smeared but present. This module fits the pose to
every pixel of it.

Model of the grey frame ``g`` in a region of interest around the board, for a pose
(``rvec``, ``tvec``) and a blur width ``sigma``::

    g(u, v) ~ alpha(u, v) W(u, v) + beta(u, v) A(u, v) + gamma(u, v)

``W`` is the fraction of the pixel's footprint that is white on the board, ``A`` the
fraction on the board at all (both box-filtered over n x n sub-pixel rays, then blurred
by a Gaussian of ``sigma`` px), ``alpha``, ``beta``, ``gamma`` affine in the image
coordinates (the lights' falloff, the veil), solved by linear least squares at every
step (variable projection). The pose and ``sigma`` minimise a robust (soft-L1) norm of
the residual (``scipy.optimize.least_squares``), from a start given by a few markers or
by the board's outline.

A pose is only as good as its check (:func:`marker_score`): the pattern inside the
markers (their bits, which no other orientation of the board reproduces) must correlate
with the frame; the board turned by 180 degrees about its centre, which maps the
chessboard onto itself, must explain the bits clearly worse.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from uwlab.scene.board import MARKER_WHITE, WHITE_SQUARE, Board
from uwlab.scene.camera import Camera

#: sub-pixel rays per pixel side of the rendered pattern
SUBSAMPLES = 3
#: texture texels per marker cell (bit)
TEXELS_PER_CELL = 8
#: fewest region-of-interest pixels the board must cover for an alignment
MIN_BOARD_PIXELS = 150
#: fewest pixels inside the markers' bit areas for :func:`marker_score`
MIN_BITS_PIXELS = 40
#: a blob is a board candidate when its fine structure (pixel-scale high-pass) is at least
#: this many times that of the rest of the frame (:func:`outline_starts`). Measured on the
#: reftrace sessions with sensor noise: boards 19-185 (ff-7x5 d1.5 with every order the
#: lowest), lit open water 1.3-1.5 (the shot noise of the brighter beam)
MIN_BLOB_TEXTURE = 4.0


@dataclass
class Alignment:
    """Result of :func:`align_pose`."""

    rvec: NDArray[np.float64]  # (3,)
    tvec: NDArray[np.float64]  # (3,)
    sigma_px: float  # fitted blur width
    cost: float  # robust cost at the optimum
    n_pixels: int  # region-of-interest pixels
    n_board_pixels: int  # pixels mostly on the board
    success: bool

    @property
    def R(self) -> NDArray[np.float64]:
        return np.asarray(cv2.Rodrigues(self.rvec)[0], np.float64)


class Textures:
    """White, on-board and marker-interior maps of a board, for bilinear look-ups (built
    once per board and shared by the alignments of a frame)."""

    def __init__(self, board: Board) -> None:
        cell = board.marker_m / (board.marker_bits + 2)
        self.tpm = TEXELS_PER_CELL / cell
        w, h = board.size_m
        wt, ht = int(round(w * self.tpm)), int(round(h * self.tpm))
        xs = (np.arange(wt) + 0.5) / self.tpm
        ys = (np.arange(ht) + 0.5) / self.tpm
        cls = board.classify(xs[None, :], ys[:, None])
        pad = 2  # a border of zeros: off the board
        white = np.zeros((ht + 2 * pad, wt + 2 * pad), np.float32)
        white[pad:-pad, pad:-pad] = np.isin(cls, (WHITE_SQUARE, MARKER_WHITE))
        on = np.zeros_like(white)
        on[pad:-pad, pad:-pad] = 1.0
        inner = np.zeros_like(white)
        objs = np.asarray(board.cv2_board.getObjPoints(), np.float64)  # (M, 4, 3)
        X, Y = np.meshgrid(xs, ys)
        for quad in objs:
            x0, y0 = quad[:, 0].min() + cell, quad[:, 1].min() + cell
            x1, y1 = quad[:, 0].max() - cell, quad[:, 1].max() - cell
            inner[pad:-pad, pad:-pad][(X >= x0) & (X < x1) & (Y >= y0) & (Y < y1)] = 1.0
        self.pad = pad
        self.white, self.on, self.inner = white, on, inner

    def sample(
        self, tex: NDArray[np.float32], bx: NDArray[np.float32], by: NDArray[np.float32]
    ) -> NDArray[np.float32]:
        mx = bx * np.float32(self.tpm) + np.float32(self.pad - 0.5)
        my = by * np.float32(self.tpm) + np.float32(self.pad - 0.5)
        return np.asarray(
            cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT), np.float32
        )


def turned_180(board: Board, rvec: NDArray[np.float64], tvec: NDArray[np.float64]):
    """The pose of the board turned by 180 degrees in its plane about its centre."""
    w, h = board.size_m
    R = np.asarray(cv2.Rodrigues(np.asarray(rvec, np.float64))[0])
    Rz = np.diag([-1.0, -1.0, 1.0])
    R2 = R @ Rz
    c = np.array([w / 2, h / 2, 0.0])
    # X_cam = R (Rz (X - c) + c) + t
    t2 = np.asarray(tvec, np.float64).reshape(3) + R @ c - R2 @ c
    return np.asarray(cv2.Rodrigues(R2)[0], np.float64).reshape(3), t2


class _Problem:
    """The region of interest, its sub-pixel rays and the linear photometric basis."""

    def __init__(
        self,
        gray: NDArray[np.float64],
        board: Board,
        camera: Camera,
        rvec0: NDArray[np.float64],
        tvec0: NDArray[np.float64],
        textures: Textures,
    ) -> None:
        self.board, self.camera, self.tex = board, camera, textures
        w, h = board.size_m
        outline = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], np.float64)
        img_pts, _ = cv2.projectPoints(
            outline, rvec0, tvec0, camera.K, np.asarray(camera.dist, np.float64)
        )
        p = img_pts.reshape(-1, 2)
        size = float(np.max(p.max(0) - p.min(0)))
        m = max(6.0, 0.2 * size)
        H, W = camera.shape
        self.c0 = int(max(0, np.floor(p[:, 0].min() - m)))
        self.c1 = int(min(W, np.ceil(p[:, 0].max() + m)))
        self.r0 = int(max(0, np.floor(p[:, 1].min() - m)))
        self.r1 = int(min(H, np.ceil(p[:, 1].max() + m)))
        self.shape = (max(0, self.r1 - self.r0), max(0, self.c1 - self.c0))
        hh, ww = self.shape
        n = SUBSAMPLES
        self.n = n
        if hh * ww == 0:
            self.x = self.y = np.zeros(0, np.float32)
            self.g = np.zeros(0)
            return
        off = (np.arange(n) + 0.5) / n - 0.5
        vv = (np.arange(self.r0, self.r1)[:, None] + off[None, :]).reshape(-1)
        uu = (np.arange(self.c0, self.c1)[:, None] + off[None, :]).reshape(-1)
        U, V = np.meshgrid(uu, vv)
        pts = np.stack([U.ravel(), V.ravel()], -1).reshape(-1, 1, 2)
        und = cv2.undistortPoints(
            pts,
            camera.K,
            np.asarray(camera.dist, np.float64),
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-10),
        ).reshape(-1, 2)
        self.x = und[:, 0].astype(np.float32)
        self.y = und[:, 1].astype(np.float32)
        self.g = gray[self.r0 : self.r1, self.c0 : self.c1].astype(np.float64).ravel()
        yy, xx = np.mgrid[0:hh, 0:ww]
        self.u = ((xx - ww / 2) / max(ww, 1)).ravel()
        self.v = ((yy - hh / 2) / max(hh, 1)).ravel()

    def maps(
        self,
        rvec: NDArray[np.float64],
        tvec: NDArray[np.float64],
        sigma: float,
        *,
        inner: bool = False,
    ) -> list[NDArray[np.float64]]:
        """White fraction W, on-board fraction A (and marker-interior fraction), per pixel."""
        R = np.asarray(cv2.Rodrigues(np.asarray(rvec, np.float64))[0])
        t = np.asarray(tvec, np.float64).reshape(3)
        # the plane's homography: (x, y, 1) ~ [r1 r2 t] (bx, by, 1), x, y undistorted
        Hinv = np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], t])).astype(np.float32)
        x, y = self.x, self.y
        den = Hinv[2, 0] * x + Hinv[2, 1] * y + Hinv[2, 2]
        ok = den > 0  # in front of the camera (the plane's side the ray meets)
        den = np.where(ok, den, np.float32(1.0))
        bx = np.where(ok, (Hinv[0, 0] * x + Hinv[0, 1] * y + Hinv[0, 2]) / den, -1.0)
        by = np.where(ok, (Hinv[1, 0] * x + Hinv[1, 1] * y + Hinv[1, 2]) / den, -1.0)
        hh, ww = self.shape
        n = self.n
        bx32 = np.asarray(bx, np.float32).reshape(hh * n, ww * n)
        by32 = np.asarray(by, np.float32).reshape(hh * n, ww * n)
        texs = (self.tex.white, self.tex.on) + ((self.tex.inner,) if inner else ())
        out: list[NDArray[np.float64]] = []
        for tex in texs:
            sub = self.tex.sample(tex, bx32, by32)
            # box filter over the pixel's n x n sub-samples
            img = np.asarray(cv2.resize(sub, (ww, hh), interpolation=cv2.INTER_AREA), np.float64)
            if sigma > 0.05:
                img = np.asarray(cv2.GaussianBlur(img, (0, 0), float(sigma)), np.float64)
            out.append(img.ravel())
        return out

    def design(self, Wm: NDArray[np.float64], Am: NDArray[np.float64]) -> NDArray[np.float64]:
        u, v = self.u, self.v
        return np.column_stack([Wm, Wm * u, Wm * v, Am, Am * u, Am * v, np.ones_like(u), u, v])

    def predict(
        self,
        rvec: NDArray[np.float64],
        tvec: NDArray[np.float64],
        sigma: float,
        *,
        inner: bool = False,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        pred, pattern, Am, inner_map = self.predict_parts(rvec, tvec, sigma, inner=inner)
        return pred, Am, inner_map

    def predict_parts(
        self,
        rvec: NDArray[np.float64],
        tvec: NDArray[np.float64],
        sigma: float,
        *,
        inner: bool = False,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Prediction, its pattern part (the W terms; zero where white would fit darker
        than black), the on-board map A and the marker-interior map (A without ``inner``)."""
        maps = self.maps(rvec, tvec, sigma, inner=inner)
        X = self.design(maps[0], maps[1])
        coef = np.linalg.lstsq(X.T @ X, X.T @ self.g, rcond=None)[0]
        pattern = X[:, :3] @ coef[:3]
        if coef[0] <= 0:  # white darker than black: not this board's print
            pattern = np.zeros_like(pattern)
        return X @ coef, pattern, maps[1], maps[2] if inner else maps[1]


def align_pose(
    gray: NDArray[np.float64],
    board: Board,
    camera: Camera,
    rvec0: NDArray[np.float64],
    tvec0: NDArray[np.float64],
    *,
    sigma0: float = 1.0,
    textures: Textures | None = None,
    max_nfev: int = 60,
) -> Alignment:
    """Refine a board pose by fitting the board's pattern to the grey frame.

    Parameters
    ----------
    gray : (H, W) ndarray
        Linear grey frame (any offset and scale).
    board : Board
    camera : Camera
    rvec0, tvec0 : (3,) ndarray
        Starting pose (board -> camera).
    sigma0 : float, optional
        Starting blur width [px].

    Returns
    -------
    Alignment
        ``success`` False when the board covers too few pixels or the solver fails.
    """
    tex = textures if textures is not None else Textures(board)
    rvec0 = np.asarray(rvec0, np.float64).reshape(3)
    tvec0 = np.asarray(tvec0, np.float64).reshape(3)
    prob = _Problem(gray, board, camera, rvec0, tvec0, tex)
    fail = Alignment(rvec0, tvec0, sigma0, np.inf, 0, 0, False)
    if prob.g.size == 0 or tvec0[2] <= 0:
        return fail
    _, A0, _ = prob.predict(rvec0, tvec0, sigma0)
    n_board = int(np.sum(A0 > 0.5))
    if n_board < MIN_BOARD_PIXELS:
        return Alignment(rvec0, tvec0, sigma0, np.inf, prob.g.size, n_board, False)
    pred0, _, _ = prob.predict(rvec0, tvec0, sigma0)
    r0 = prob.g - pred0
    scale = max(1.4826 * float(np.median(np.abs(r0 - np.median(r0)))), 1e-9)

    def resid(x: NDArray[np.float64]) -> NDArray[np.float64]:
        pred, _, _ = prob.predict(x[:3], x[3:6], float(np.exp(x[6])))
        return (prob.g - pred) / scale

    x0 = np.concatenate([rvec0, tvec0, [np.log(max(sigma0, 0.1))]])
    z = float(tvec0[2])
    x_scale = np.array([0.02, 0.02, 0.02, 0.002 * z, 0.002 * z, 0.01 * z, 0.2])
    lo = np.concatenate([rvec0 - 0.6, tvec0 - [0.3 * z, 0.3 * z, 0.4 * z], [np.log(0.2)]])
    hi = np.concatenate([rvec0 + 0.6, tvec0 + [0.3 * z, 0.3 * z, 0.4 * z], [np.log(6.0)]])
    try:
        res = least_squares(
            resid,
            x0,
            x_scale=x_scale,
            bounds=(lo, hi),
            loss="soft_l1",
            f_scale=3.0,
            diff_step=1e-3,
            max_nfev=max_nfev,
        )
    except (ValueError, np.linalg.LinAlgError):
        return fail
    x = res.x
    _, A, _ = prob.predict(x[:3], x[3:6], float(np.exp(x[6])))
    return Alignment(
        x[:3].copy(),
        x[3:6].copy(),
        float(np.exp(x[6])),
        float(res.cost),
        int(prob.g.size),
        int(np.sum(A > 0.5)),
        bool(res.status >= 0 and x[5] > 0 and np.isfinite(res.cost)),
    )


def marker_score(
    gray: NDArray[np.float64],
    board: Board,
    camera: Camera,
    rvec: NDArray[np.float64],
    tvec: NDArray[np.float64],
    sigma: float,
    *,
    textures: Textures | None = None,
) -> tuple[float, float, int]:
    """How well a pose explains the markers' bits: (ncc, ncc of the 180-degree turn, pixels).

    The normalised cross-correlation, over the pixels mostly inside the markers' bit
    areas, between the frame and the fitted pattern (:func:`align_pose`'s model); and the
    same for the board turned by 180 degrees in its plane (same outline and chessboard,
    other bits), fitted photometrically at that pose without refinement.
    """
    tex = textures if textures is not None else Textures(board)
    out = []
    n_px = 0
    for rv, tv in ((rvec, tvec), turned_180(board, rvec, tvec)):
        prob = _Problem(gray, board, camera, np.asarray(rv), np.asarray(tv), tex)
        if prob.g.size == 0:
            return 0.0, 0.0, 0
        pred, pattern, _, inner = prob.predict_parts(
            np.asarray(rv), np.asarray(tv), sigma, inner=True
        )
        sel = inner > 0.75
        n_px = max(n_px, int(sel.sum()))
        if sel.sum() < MIN_BITS_PIXELS:
            out.append(0.0)
            continue
        # the frame less the fitted smooth parts (board, veil, falloff) against the
        # fitted pattern, over the bits
        obs = prob.g[sel] - (pred[sel] - pattern[sel])
        a = obs - obs.mean()
        b = pattern[sel] - pattern[sel].mean()
        den = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
        out.append(float(np.sum(a * b) / den) if den > 0 else 0.0)
    return out[0], out[1], n_px


def grey_linear(image: NDArray[Any]) -> NDArray[np.float64]:
    """Grey (H, W) float64 of a linear frame: the mean of its channels."""
    f = np.asarray(image, np.float64)
    if f.ndim == 3:
        f = f[..., :3].mean(axis=2) if f.shape[2] >= 3 else f[..., 0]
    return np.nan_to_num(f)


def _order_quad(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 4 corners clockwise in the image (y down), from the one nearest the top left."""
    c = q.mean(axis=0)
    ang = np.arctan2(q[:, 1] - c[1], q[:, 0] - c[0])
    q = q[np.argsort(ang)]
    k = int(np.argmin(q[:, 0] + q[:, 1]))
    return np.roll(q, -k, axis=0)


def outline_starts(
    gray: NDArray[np.float64], board: Board, camera: Camera
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Start poses from the outline of the board: the largest bright blob of the frame.

    The frame, smoothed, less its large-scale background (the lights' falloff and the
    veil), thresholded (Otsu) and closed over a few pixels; the largest component's
    convex hull reduced to 4 corners; the board's outline matched to them both ways
    round that fit its aspect (the two orientations 180 degrees apart), each solved by
    ``solvePnP`` (IPPE). A starting point only: :func:`align_pose` refines it and
    :func:`marker_score` decides.
    """
    h_img, w_img = gray.shape
    s = cv2.GaussianBlur(gray, (0, 0), 1.0)
    bg = cv2.GaussianBlur(gray, (0, 0), max(w_img, h_img) / 6.0)
    z = s - bg
    lo, hi = np.percentile(z, [1.0, 99.9])
    if not hi > lo:
        return []
    z8 = np.clip((z - lo) / (hi - lo) * 255.0, 0, 255).astype(np.uint8)
    _, mask = cv2.threshold(z8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask)
    if n < 2:
        return []
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[k, cv2.CC_STAT_AREA] < MIN_BOARD_PIXELS:
        return []
    # a board has fine structure (its pattern); a lit patch of water does not
    hp = np.abs(gray - cv2.GaussianBlur(gray, (0, 0), 1.0))
    inside = lab == k
    texture = float(np.median(hp[inside])) / max(float(np.median(hp[~inside])), 1e-12)
    if texture < MIN_BLOB_TEXTURE:
        return []
    contours, _ = cv2.findContours(
        (lab == k).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    hull = cv2.convexHull(max(contours, key=cv2.contourArea))
    peri = cv2.arcLength(hull, True)
    quad = None
    for eps in (0.02, 0.04, 0.06, 0.08, 0.1):
        approx = cv2.approxPolyDP(hull, eps * peri, True)
        if len(approx) == 4:
            quad = approx.reshape(4, 2).astype(np.float64)
            break
    if quad is None:
        quad = cv2.boxPoints(cv2.minAreaRect(hull)).astype(np.float64)
    quad = _order_quad(quad)
    w, h = board.size_m
    outline = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], np.float64)
    sides = np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)
    along_x = (sides[0] + sides[2]) / 2  # image sides 0-1 and 2-3
    along_y = (sides[1] + sides[3]) / 2
    shifts = [0, 2] if (along_x >= along_y) == (w >= h) else [1, 3]
    if abs(w / h - 1.0) < 0.2:  # near-square board: every way round
        shifts = [0, 1, 2, 3]
    K = camera.K
    dist = np.asarray(camera.dist, np.float64)
    out = []
    for sh in shifts:
        img_pts = np.roll(quad, -sh, axis=0)
        ok, rv, tv = cv2.solvePnP(outline, img_pts, K, dist, flags=cv2.SOLVEPNP_IPPE)
        if ok and float(tv.reshape(3)[2]) > 0:
            out.append(
                (np.asarray(rv, np.float64).reshape(3), np.asarray(tv, np.float64).reshape(3))
            )
    return out
