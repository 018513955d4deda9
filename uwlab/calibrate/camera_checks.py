"""Checks that a camera calibration is determined by its views, and the k3 decision.

A calibration from views that are all frontal, all at one distance or all in the image
centre has a focal length degenerate with the board distance and distortion terms that
fit noise (fx 667 for a true 600, k3 = +1293, at a sub-pixel RMS). :func:`calibrate_checked`
calibrates with k3 held at 0, frees k3 only when the views constrain it, measures the
views' diversity (largest board tilt, image area covered by corners, spread of
distances) and lists every parameter whose uncertainty is too large to trust.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from uwlab.calibrate.charuco import CameraCalibration, Detection, calibrate_camera
from uwlab.scene.board import Board

__all__ = ["CheckedCalibration", "ViewDiversity", "calibrate_checked", "view_diversity"]

#: largest board tilt [deg] among the views below which f is degenerate with distance
MIN_TILT_DEG = 15.0
#: fraction of the image's 8 x 6 cells that hold a corner of some view
MIN_COVERAGE = 0.5
#: largest over smallest board distance
MIN_DISTANCE_RATIO = 1.2
#: relative 1-sigma of fx, fy above which the focal length is "not determined"
MAX_F_REL_STD = 0.01
#: 1-sigma [px] of the principal point above which it is "not determined"
MAX_C_STD_PX = 5.0
#: 1-sigma [px] of a distortion term's displacement at the outermost corner
MAX_DIST_STD_PX = 1.0
#: k3 is freed when its term's 1-sigma displacement at the outermost corner is below this
K3_FREE_STD_PX = 0.3

_GRID = (8, 6)


@dataclass
class ViewDiversity:
    """How varied the used views are."""

    max_tilt_deg: float
    coverage: float
    distance_ratio: float
    r_max: float  # largest normalised radius of a corner
    problems: list[str] = field(default_factory=list)


@dataclass
class CheckedCalibration:
    """A calibration, the view diversity and what is not determined."""

    calibration: CameraCalibration
    diversity: ViewDiversity
    k3_free: bool
    k3_note: str
    undetermined: list[str]

    @property
    def ok(self) -> bool:
        return not self.undetermined


def view_diversity(
    cal: CameraCalibration, detections: Sequence[Detection], size: tuple[int, int]
) -> ViewDiversity:
    """Tilt, coverage and distance spread of the views ``cal`` used."""
    used = [d for d, v in zip(detections, cal.views, strict=True) if v.used]
    tilts = []
    for rv in cal.rvecs:
        R, _ = cv2.Rodrigues(np.asarray(rv, np.float64).reshape(3, 1))
        tilts.append(math.degrees(math.acos(min(1.0, abs(float(R[2, 2]))))))
    z = [float(t[2]) for t in cal.tvecs]
    w, h = size
    cells = np.zeros(_GRID[::-1], bool)
    c = cal.camera
    r_max = 0.0
    for d in used:
        gx = np.clip((d.corners[:, 0] / w * _GRID[0]).astype(int), 0, _GRID[0] - 1)
        gy = np.clip((d.corners[:, 1] / h * _GRID[1]).astype(int), 0, _GRID[1] - 1)
        cells[gy, gx] = True
        xn = (d.corners[:, 0] - c.cx) / c.fx
        yn = (d.corners[:, 1] - c.cy) / c.fy
        r_max = max(r_max, float(np.sqrt(xn**2 + yn**2).max()))
    div = ViewDiversity(
        max_tilt_deg=max(tilts) if tilts else 0.0,
        coverage=float(cells.mean()),
        distance_ratio=(max(z) / min(z)) if z and min(z) > 0 else 1.0,
        r_max=r_max,
    )
    if div.max_tilt_deg < MIN_TILT_DEG:
        div.problems.append(
            f"largest board tilt {div.max_tilt_deg:.1f} deg < {MIN_TILT_DEG:g} deg: "
            "the focal length is degenerate with the board distance (tilt the board)"
        )
    if div.coverage < MIN_COVERAGE:
        div.problems.append(
            f"corners cover {100 * div.coverage:.0f} % of the image (< "
            f"{100 * MIN_COVERAGE:.0f} %): distortion is extrapolated (move the board into "
            "the corners)"
        )
    if div.distance_ratio < MIN_DISTANCE_RATIO:
        div.problems.append(
            f"board distances span a factor {div.distance_ratio:.2f} (< {MIN_DISTANCE_RATIO:g})"
        )
    return div


def _term_px(cal: CameraCalibration, name: str, power: int, r: float) -> float:
    return float(cal.std.get(name, 0.0)) * cal.camera.fx * r**power


def undetermined_parameters(cal: CameraCalibration, r_max: float, *, k3_free: bool) -> list[str]:
    """Parameters whose 1-sigma exceeds the limits of this module, as messages."""
    out = []
    c = cal.camera
    for name, f in (("fx", c.fx), ("fy", c.fy)):
        s = cal.std.get(name, math.nan)
        if not (s / f <= MAX_F_REL_STD):
            out.append(
                f"{name} = {f:.1f} +/- {s:.1f} px ({100 * s / f:.1f} % > {100 * MAX_F_REL_STD:g} %)"
            )
    for name in ("cx", "cy"):
        s = cal.std.get(name, math.nan)
        if not (s <= MAX_C_STD_PX):
            out.append(f"{name} +/- {s:.1f} px (> {MAX_C_STD_PX:g} px)")
    terms = [("k1", 3), ("k2", 5)] + ([("k3", 7)] if k3_free else [])
    for name, power in terms:
        px = _term_px(cal, name, power, r_max)
        if not (px <= MAX_DIST_STD_PX):
            out.append(
                f"{name}: 1-sigma displacement {px:.2f} px at the outermost corner "
                f"(> {MAX_DIST_STD_PX:g} px)"
            )
    return out


def calibrate_checked(
    detections: Sequence[Detection],
    board: Board,
    *,
    fix_k3: bool | None = None,
    **kwargs: object,
) -> CheckedCalibration:
    """:func:`calibrate_camera` with k3 decided by the views and the determinacy checks.

    Parameters
    ----------
    fix_k3 : bool or None
        True: k3 = 0; False: k3 free; None (default): k3 = 0 unless a free k3's 1-sigma
        displacement at the outermost observed corner is below ``K3_FREE_STD_PX``.
    **kwargs
        Passed to :func:`calibrate_camera` (``min_corners``, ``max_rms_factor``, ...).
    """
    size = detections[0].image_size if detections else (0, 0)
    cal = calibrate_camera(detections, board, fix_k3=fix_k3 is not False, **kwargs)  # type: ignore[arg-type]
    div = view_diversity(cal, detections, size)
    k3_free = fix_k3 is False
    note = "k3 free (--free-k3)" if k3_free else "k3 = 0 (--fix-k3)"
    if fix_k3 is None:
        free = calibrate_camera(detections, board, fix_k3=False, **kwargs)  # type: ignore[arg-type]
        px = _term_px(free, "k3", 7, div.r_max)
        if px < K3_FREE_STD_PX:
            cal, k3_free = free, True
            div = view_diversity(cal, detections, size)
            note = f"k3 free: the views constrain it (1-sigma {px:.2f} px at the outermost corner)"
        else:
            note = (
                f"k3 = 0: the views do not constrain it (a free k3 would be "
                f"{free.camera.dist[4]:+.3g}, 1-sigma {px:.2f} px at the outermost corner)"
            )
    bad = undetermined_parameters(cal, div.r_max, k3_free=k3_free)
    if div.max_tilt_deg < MIN_TILT_DEG:
        bad.append("focal length: " + div.problems[0])
    return CheckedCalibration(cal, div, k3_free, note, bad)
