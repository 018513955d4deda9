"""Synthetic ChArUco views for the calibration tests (independent of uwlab.calibrate code).

Views are rendered from OpenCV's own ``generateImage`` texture: for every (super-sampled)
pixel of the distorted image, OpenCV's ``undistortPointsIter`` gives the ideal normalised
coordinate, the inverse board->image homography gives the board point, and ``cv2.remap``
samples the texture there (a warpPerspective with the distortion folded into the map).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

TEXELS_PER_M = 4000.0


@dataclass
class TrueCamera:
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray


def rodrigues(rx_deg: float, ry_deg: float, rz_deg: float) -> np.ndarray:
    r = cv2.Rodrigues(np.radians([rx_deg, ry_deg, rz_deg]).reshape(3, 1))[0]
    return np.asarray(r, np.float64)


def pose_for(cv2_board, center_cam, angles_deg) -> tuple[np.ndarray, np.ndarray]:
    """Board->camera (R, t) with the board centre at ``center_cam``."""
    sx, sy = cv2_board.getChessboardSize()
    sq = cv2_board.getSquareLength()
    R = rodrigues(*angles_deg)
    t = np.asarray(center_cam, np.float64) - R @ np.array([sx * sq / 2, sy * sq / 2, 0.0])
    return R, t


def render_view(
    cv2_board,
    cam: TrueCamera,
    R: np.ndarray,
    t: np.ndarray,
    *,
    white: float = 0.85,
    black: float = 0.05,
    background: float = 0.35,
    supersample: int = 2,
    blur_sigma: float = 0.0,
    noise_sigma: float = 0.0,
    warp_px: float = 0.0,
    rng: np.random.Generator | None = None,
    as_uint8: bool = True,
) -> np.ndarray:
    """Grey image of the board seen by ``cam`` at pose (R, t), optionally degraded."""
    sx, sy = cv2_board.getChessboardSize()
    sq = cv2_board.getSquareLength()
    wt, ht = int(round(sx * sq * TEXELS_PER_M)), int(round(sy * sq * TEXELS_PER_M))
    tex = cv2_board.generateImage((wt, ht), marginSize=0, borderBits=1).astype(np.float32) / 255.0
    tex = black + (white - black) * tex
    s = supersample
    vv, uu = np.mgrid[0 : cam.height * s, 0 : cam.width * s].astype(np.float64)
    u = (uu + 0.5) / s - 0.5
    v = (vv + 0.5) / s - 0.5
    if warp_px:
        # a non-projective (bent board) displacement: inconsistent with any pinhole view
        u = u + warp_px * np.sin(2 * np.pi * v / 97.0)
        v = v + warp_px * np.cos(2 * np.pi * u / 113.0)
    pts = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
    xy = cv2.undistortPoints(
        pts,
        cam.K,
        cam.dist,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10),
    ).reshape(-1, 2)
    Hn = np.column_stack([R[:, 0], R[:, 1], t])  # board (X, Y, 1) -> normalised homogeneous
    Hi = np.linalg.inv(Hn)
    q = np.column_stack([xy, np.ones(len(xy))]) @ Hi.T
    behind = q[:, 2] <= 0
    X = q[:, 0] / q[:, 2]
    Y = q[:, 1] / q[:, 2]
    mapx = (X * TEXELS_PER_M - 0.5).astype(np.float32)
    mapy = (Y * TEXELS_PER_M - 0.5).astype(np.float32)
    mapx[behind] = -1e6
    shape = (cam.height * s, cam.width * s)
    img = cv2.remap(
        tex,
        mapx.reshape(shape),
        mapy.reshape(shape),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=background,
    )
    img = img.reshape(cam.height, s, cam.width, s).mean(axis=(1, 3))
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    if noise_sigma > 0:
        rng = np.random.default_rng(rng)
        img = img + rng.normal(0.0, noise_sigma, img.shape)
    if as_uint8:
        return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return img.astype(np.float32)


def calibration_poses(n: int, rng: np.random.Generator, distance=(0.38, 0.6)):
    """Varied, tilted views spread over the image (centres and angles)."""
    out = []
    for k in range(n):
        z = rng.uniform(*distance)
        # spread board centres over the field of view
        ox = rng.uniform(-0.25, 0.25) * z
        oy = rng.uniform(-0.18, 0.18) * z
        ax = rng.uniform(-35, 35)
        ay = rng.uniform(-35, 35)
        az = rng.uniform(-20, 20) + (90 if k % 5 == 4 else 0)
        out.append(((ox, oy, z), (ax, ay, az)))
    return out


@pytest.fixture(scope="session")
def synth():
    return SimpleNamespace(
        TrueCamera=TrueCamera,
        pose_for=pose_for,
        render_view=render_view,
        calibration_poses=calibration_poses,
        rodrigues=rodrigues,
        TEXELS_PER_M=TEXELS_PER_M,
    )
