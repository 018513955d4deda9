"""Board pose of one frame: ChArUco corners, else the whole board pattern.

The ladder of :func:`estimate_pose`, best evidence first:

1. ``charuco``: ``solvePnP`` (IPPE, planar) + Levenberg-Marquardt on the interpolated
   ChArUco corners (at least ``min_corners``).
2. ``pattern``: too few corners (a far board in turbid water, marker bits one or two
   pixels wide). Start poses from the corners of the ArUco markers found (any number)
   and from the outline of the bright board in the frame
   (:func:`uwlab.calibrate.board_align.outline_starts`); each refined by fitting the
   board's whole pattern to the frame (:func:`uwlab.calibrate.board_align.align_pose`).
   The best is kept only if it explains the markers' bits (:func:`marker_score`):
   correlation at least :data:`MIN_BITS_NCC`, and at least :data:`MIN_BITS_MARGIN`
   above the board turned by 180 degrees (same outline and chessboard, other bits).
   A wrong pose is worse than a skipped frame: anything less is "board not found".
3. ``markers``: without the image (a bare :class:`Detection`), the pose from the corners
   of at least :data:`MIN_MARKERS_POSE` markers with a reprojection RMS at most
   :data:`MAX_MARKER_RMS_PX` (the fallback before the pattern fit).

Pose convention: ``X_cam = R @ X_board + t`` (board frame of :mod:`uwlab.scene.board`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.board_align import (
    Textures,
    align_pose,
    grey_linear,
    marker_score,
    outline_starts,
    turned_180,
)
from uwlab.calibrate.charuco import Detection, match_points
from uwlab.errors import CalibrationError
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera

#: default fewest ChArUco corners for a pose
MIN_CORNERS_POSE = 6
#: fewest ArUco markers for a pose from marker corners alone (no image)
MIN_MARKERS_POSE = 3
#: largest reprojection RMS [px] of a pose from marker corners
MAX_MARKER_RMS_PX = 1.5
#: fewest correlation of the markers' bits with the frame for a pattern pose
MIN_BITS_NCC = 0.5
#: the bits' correlation must beat the board turned by 180 degrees by this much
MIN_BITS_MARGIN = 0.3


class BoardNotFoundError(CalibrationError):
    """The board was not found (or too few corners) in a frame."""


@dataclass
class Pose:
    """Board -> camera rigid transform, ``X_cam = R @ X_board + t`` [m]."""

    R: NDArray[np.float64]  # (3, 3)
    t: NDArray[np.float64]  # (3,)
    rms_px: float  # reprojection RMS of the corners used (NaN for a pattern pose)
    n_corners: int
    #: what gave the pose: "charuco" corners, "markers" (corners of the ArUco markers),
    #: "pattern" (the whole board pattern fitted to the frame), "given"
    source: str = "charuco"
    #: ArUco markers detected in the frame
    n_markers: int = 0
    #: pattern pose: correlation of the markers' bits with the frame, and of the board
    #: turned by 180 degrees; the start it came from ("markers" or "outline")
    bits_ncc: float = float("nan")
    bits_ncc_turned: float = float("nan")
    start: str = ""

    @property
    def rvec(self) -> NDArray[np.float64]:
        return np.asarray(cv2.Rodrigues(self.R)[0], np.float64).reshape(3)

    def describe(self) -> str:
        """One line: what gave the pose."""
        if self.source == "charuco":
            return f"pose from {self.n_corners} ChArUco corners (rms {self.rms_px:.2f} px)"
        if self.source == "markers":
            return (
                f"pose from the corners of {self.n_markers} ArUco markers "
                f"(rms {self.rms_px:.2f} px)"
            )
        if self.source == "pattern":
            return (
                f"pose from the board pattern ({self.n_corners} corners, {self.n_markers} "
                f"markers; start: {self.start}; bits correlate {self.bits_ncc:.2f}, "
                f"turned board {self.bits_ncc_turned:.2f})"
            )
        return "pose given"


def _marker_points(det: Detection, board: Board) -> tuple[NDArray[Any], NDArray[Any]]:
    cb = board.cv2_board
    objs = cb.getObjPoints()
    ids = np.asarray(cb.getIds()).reshape(-1)
    obj_l, img_l = [], []
    for mid, corners in zip(det.marker_ids, det.marker_corners, strict=True):
        k = np.flatnonzero(ids == mid)
        if k.size:
            obj_l.append(np.asarray(objs[int(k[0])], np.float64).reshape(4, 3))
            img_l.append(np.asarray(corners, np.float64).reshape(4, 2))
    if not obj_l:
        return np.zeros((0, 3)), np.zeros((0, 2))
    return np.concatenate(obj_l), np.concatenate(img_l)


def _marker_pose(det: Detection, board: Board, camera: Camera) -> Pose | None:
    """Pose from the four corners of every detected marker; None when it does not fit."""
    obj, img = _marker_points(det, board)
    if len(obj) < 4 * MIN_MARKERS_POSE:
        return None
    K = camera.K
    dist = np.asarray(camera.dist, np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=-1))))
    if not (np.isfinite(rms) and rms <= MAX_MARKER_RMS_PX) or float(tvec.reshape(3)[2]) <= 0:
        return None
    R = np.asarray(cv2.Rodrigues(rvec)[0], np.float64)
    return Pose(R, np.asarray(tvec, np.float64).reshape(3), rms, 0, "markers", det.n_markers)


def _marker_starts(det: Detection, board: Board, camera: Camera) -> list[tuple[Any, Any]]:
    """Start poses from the corners of the markers found (IPPE's solutions, any count)."""
    obj, img = _marker_points(det, board)
    if len(obj) < 4:
        return []
    K = camera.K
    dist = np.asarray(camera.dist, np.float64)
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return []
    return [
        (np.asarray(r, np.float64).reshape(3), np.asarray(t, np.float64).reshape(3))
        for r, t in zip(rvecs[:n], tvecs[:n], strict=True)
        if float(np.asarray(t).reshape(3)[2]) > 0
    ]


def _pattern_pose(
    image: NDArray[Any], det: Detection, board: Board, camera: Camera
) -> tuple[Pose | None, str]:
    """The ``pattern`` rung of the ladder: the pose, or None and why not."""
    gray = grey_linear(image)
    starts = [("markers", s) for s in _marker_starts(det, board, camera)]
    starts += [("outline", s) for s in outline_starts(gray, board, camera)]
    if not starts:
        return None, "no start pose (no marker, no board outline)"
    tex = Textures(board)
    best: tuple[float, float, Any, str] | None = None
    for label, (rv, tv) in starts:
        a = align_pose(gray, board, camera, rv, tv, textures=tex)
        if not a.success:
            continue
        ncc, ncc_turned, _ = marker_score(
            gray, board, camera, a.rvec, a.tvec, a.sigma_px, textures=tex
        )
        if ncc_turned > ncc:  # the start was the wrong way round: turn it and refine
            rv2, tv2 = turned_180(board, a.rvec, a.tvec)
            a = align_pose(gray, board, camera, rv2, tv2, sigma0=a.sigma_px, textures=tex)
            if not a.success:
                continue
            ncc, ncc_turned, _ = marker_score(
                gray, board, camera, a.rvec, a.tvec, a.sigma_px, textures=tex
            )
        if best is None or ncc - ncc_turned > best[0] - best[1]:
            best = (ncc, ncc_turned, a, label)
        if ncc >= MIN_BITS_NCC and ncc - ncc_turned >= MIN_BITS_MARGIN:
            break  # good enough: the other starts would cost seconds each
    if best is None:
        return None, "the board pattern did not fit"
    ncc, ncc_turned, a, label = best
    if not (ncc >= MIN_BITS_NCC and ncc - ncc_turned >= MIN_BITS_MARGIN):
        return None, (
            f"the board pattern does not explain the markers' bits (correlation {ncc:.2f}, "
            f"turned board {ncc_turned:.2f}; need {MIN_BITS_NCC:g} and a margin of "
            f"{MIN_BITS_MARGIN:g})"
        )
    pose = Pose(
        a.R,
        a.tvec,
        float("nan"),
        det.n_corners,
        "pattern",
        det.n_markers,
        ncc,
        ncc_turned,
        label,
    )
    return pose, ""


def estimate_pose(
    det: Detection,
    board: Board,
    camera: Camera,
    *,
    min_corners: int = MIN_CORNERS_POSE,
    image: NDArray[Any] | None = None,
) -> Pose:
    """Board pose from a detection (and the frame): the ladder of this module's docstring.

    Parameters
    ----------
    det : Detection
    board : Board
    camera : Camera
    min_corners : int, optional
        Fewest ChArUco corners for a ``charuco`` pose.
    image : (H, W) or (H, W, C) ndarray, optional
        The linear frame the detection came from: with it, a frame short of corners is
        registered from the board's whole pattern (``pattern``); without it, from the
        corners of at least :data:`MIN_MARKERS_POSE` markers (``markers``).

    Raises
    ------
    BoardNotFoundError
        No pose passes its checks; the message says what was found and why it failed.
    """
    need = max(4, min_corners)
    name = det.name or "frame"
    found = f"{det.n_corners} corners, {det.n_markers} markers"
    if det.n_corners < need:
        why = f"need {need} corners"
        if image is not None:
            pose, why_not = _pattern_pose(image, det, board, camera)
            if pose is not None:
                return pose
            why += f"; {why_not}"
        elif det.marker_ids.size >= MIN_MARKERS_POSE:
            mpose = _marker_pose(det, board, camera)
            if mpose is not None:
                return mpose
        raise BoardNotFoundError(f"{name}: board not found ({found}; {why})")
    if board.cv2_board.checkCharucoCornersCollinear(det.ids.reshape(-1, 1)):
        raise BoardNotFoundError(f"{name}: board corners are collinear, no pose ({found})")
    obj, img = match_points(det, board)
    K = camera.K
    dist = np.asarray(camera.dist, np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise BoardNotFoundError(f"{name}: solvePnP failed ({found})")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img.reshape(-1, 2)) ** 2, axis=-1))))
    R = np.asarray(cv2.Rodrigues(rvec)[0], np.float64)
    return Pose(
        R, np.asarray(tvec, np.float64).reshape(3), rms, det.n_corners, "charuco", det.n_markers
    )
