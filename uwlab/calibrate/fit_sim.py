"""Simulated board sessions for the water fit: the model renders, the sensor model adds noise.

Used by the tests and ``bench/calibrate.py``; equally useful to plan a real session
(how many frames, which distances) before going to the tank.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.fit_frames import FrameInput
from uwlab.calibrate.registration import Pose, board_plane
from uwlab.model import render
from uwlab.optics.water import Water
from uwlab.scene.board import Board
from uwlab.scene.scene import Rig, Scene
from uwlab.sensor.model import radiance_to_dn


def pose_from_rt(rvec: Sequence[float], tvec: Sequence[float]) -> Pose:
    """A :class:`Pose` from an OpenCV rvec/tvec (X_cam = R X_board + t)."""
    r = np.asarray(cv2.Rodrigues(np.asarray(rvec, np.float64))[0], np.float64)
    return Pose(r, np.asarray(tvec, np.float64).reshape(3), 0.0, 0)


def centred_tvec(
    board: Board,
    distance: float,
    rvec: Sequence[float] = (0.0, 0.0, 0.0),
    offset: Sequence[float] = (0.0, 0.0),
) -> NDArray[np.float64]:
    """tvec that puts the board centre at (offset_x, offset_y, distance) in the camera frame."""
    r = np.asarray(cv2.Rodrigues(np.asarray(rvec, np.float64))[0], np.float64)
    w, h = board.size_m
    return np.array([offset[0], offset[1], distance]) - r @ np.array([w / 2, h / 2, 0.0])


def simulate_frames(
    rig: Rig,
    water: Water,
    board: Board,
    poses: Sequence[Pose],
    *,
    exposures_s: Sequence[float] | float | None = None,
    rng: int | np.random.Generator | None = 0,
    quality: str = "fast",
    texels_per_m: float | None = None,
) -> tuple[list[FrameInput], list[NDArray[np.float32]]]:
    """Render the board at each pose through the model and the sensor model.

    Returns the frames (DN images, known poses) and the noise-free radiances (H, W, C).
    """
    if rig.sensor is None:
        raise ValueError("the rig needs a [sensor] to simulate DN")
    gen = np.random.default_rng(rng)
    if exposures_s is None:
        exps = [rig.sensor.exposure_s] * len(poses)
    elif np.ndim(exposures_s) == 0:
        exps = [float(exposures_s)] * len(poses)  # type: ignore[arg-type]
    else:
        exps = [float(e) for e in exposures_s]  # type: ignore[union-attr]
    frames: list[FrameInput] = []
    rads: list[NDArray[np.float32]] = []
    from dataclasses import replace

    for i, (pose, t) in enumerate(zip(poses, exps, strict=True)):
        plane = board_plane(board, pose.R, pose.t, texels_per_m=texels_per_m)
        scene = Scene(rig, water, [plane])
        rad = render(scene, quality=quality)["total"]
        dn = radiance_to_dn(rad, replace(rig.sensor, exposure_s=t), rng=gen)
        frames.append(
            FrameInput(f"sim{i:02d}", dn, t, rig.sensor.gain_e, list(rig.lights), pose=pose)
        )
        rads.append(rad)
    return frames, rads
