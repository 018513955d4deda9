"""Per-frame exposure, gain and board-pose geometry for batch restoration.

A survey frame's radiance is ``(DN - black) / (gain_e * gain * k * exposure_s)``; the rig
gives ``gain_e`` and ``k``, the frame gives its exposure and analogue gain. They come, in
this order, from the capture sidecar beside the image (``frames/f00003.json``,
``uwlab.capture-frame/1``), from the ``exposure_s`` and ``gain`` columns of the
navigation CSV, or from the rig's ``[sensor].exposure_s`` and gain 1
(docs/reference/restore-inputs.md). The board pose of a session sidecar (``target``)
gives a depth map: the board plane inside the board's outline, NaN outside (open water).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.errors import GeometryError, InputError
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera

__all__ = [
    "FRAME_SCHEMA",
    "FrameExposure",
    "board_depth",
    "frame_sidecar",
    "pose_of",
    "sidecar_file",
]

#: schema of a capture sidecar (uwlab.capture.store.FRAME_SCHEMA)
FRAME_SCHEMA = "uwlab.capture-frame/1"


@dataclass(frozen=True)
class FrameExposure:
    """Exposure [s] and analogue gain of one frame, and where they came from."""

    exposure_s: float
    gain: float
    source: str


def frame_sidecar(image: str | Path, session: str | Path | None = None) -> dict[str, Any] | None:
    """The capture sidecar of ``image``: ``<stem>.json`` beside it (or in ``session/frames``).

    Returns None when there is none or it is not a ``uwlab.capture-frame/1`` sidecar.
    """
    found = _find_sidecar(image, session)
    return None if found is None else found[1]


def sidecar_file(image: str | Path, session: str | Path | None = None) -> Path | None:
    """The path of the capture sidecar :func:`frame_sidecar` reads, or None."""
    found = _find_sidecar(image, session)
    return None if found is None else found[0]


def _find_sidecar(
    image: str | Path, session: str | Path | None
) -> tuple[Path, dict[str, Any]] | None:
    p = Path(image)
    stem = p.name.rsplit(".", 1)[0]
    cands = [p.with_name(stem + ".json")]
    if session is not None:
        cands.append(Path(session) / "frames" / (stem + ".json"))
    for c in cands:
        if not c.is_file():
            continue
        try:
            doc = json.loads(c.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{c}: unreadable capture sidecar ({exc})") from exc
        if isinstance(doc, dict) and doc.get("schema") == FRAME_SCHEMA:
            return c, doc
    return None


def _positive(value: Any, what: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be a number > 0, got {value!r}") from exc
    if not (math.isfinite(x) and x > 0):
        raise InputError(f"{what} must be a number > 0, got {value!r}")
    return x


def resolve_exposure(
    sidecar: dict[str, Any] | None,
    nav_row: Any | None,
    rig_exposure_s: float,
    *,
    name: str,
) -> FrameExposure:
    """Exposure and gain of one frame: capture sidecar, else nav columns, else the rig's.

    Parameters
    ----------
    sidecar : dict or None
        The frame's ``uwlab.capture-frame/1`` sidecar.
    nav_row : NavRecord or None
        Its navigation row (``exposure_s`` and ``gain`` may be None: column absent/empty).
    rig_exposure_s : float
        ``[sensor].exposure_s`` of the rig (the fallback; gain 1).
    """
    if sidecar is not None and sidecar.get("exposure_s") is not None:
        exp = _positive(sidecar["exposure_s"], f"{name}: sidecar exposure_s")
        gain = _positive(sidecar.get("gain", 1.0), f"{name}: sidecar gain")
        return FrameExposure(exp, gain, "capture sidecar")
    nav_exp = getattr(nav_row, "exposure_s", None)
    nav_gain = getattr(nav_row, "gain", None)
    if nav_exp is not None or nav_gain is not None:
        exp = rig_exposure_s if nav_exp is None else float(nav_exp)
        gain = 1.0 if nav_gain is None else float(nav_gain)
        return FrameExposure(exp, gain, "nav.csv")
    return FrameExposure(float(rig_exposure_s), 1.0, "rig [sensor].exposure_s")


def pose_of(
    sidecar: dict[str, Any] | None, *, name: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(rvec, tvec) of the board in a capture sidecar's ``target``.

    Raises
    ------
    InputError
        No sidecar, or a frame without a board (open water, ``target`` null).
    """
    if sidecar is None:
        raise InputError(f"{name}: no capture sidecar (uwlab.capture-frame/1) for --poses")
    tgt = sidecar.get("target")
    if not isinstance(tgt, dict) or "rvec" not in tgt or "tvec" not in tgt:
        raise InputError(f"{name}: its sidecar has no board pose (target is null)")
    rvec = np.asarray(tgt["rvec"], np.float64).reshape(3)
    tvec = np.asarray(tgt["tvec"], np.float64).reshape(3)
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        raise InputError(f"{name}: non-finite board pose {tgt}")
    return rvec, tvec


def board_depth(
    camera: Camera, board: Board, rvec: NDArray[np.float64], tvec: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Per-pixel Z [m] of the board plane inside the board outline; NaN elsewhere.

    The pose is OpenCV's: X_cam = R(rvec) X_board + tvec, board plane Z_board = 0 with the
    board in 0 <= x <= width, 0 <= y <= height (docs/reference/board-file.md).
    """
    R, _ = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))
    n = R[:, 2]
    t = np.asarray(tvec, np.float64).reshape(3)
    d = camera.rays()
    nd = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (n @ t) / nd
    ok = np.isfinite(s) & (s > 0)
    pts = d * np.where(ok, s, 0.0)[..., None]
    local = (pts - t) @ R  # board coordinates
    w, h = board.size_m
    inside = ok & (local[..., 0] >= 0) & (local[..., 0] <= w)
    inside &= (local[..., 1] >= 0) & (local[..., 1] <= h)
    z = np.where(inside, pts[..., 2], np.nan)
    if not np.any(np.isfinite(z)):
        raise GeometryError("the board is not in view at this pose")
    return z
