"""Target registration: map every pixel of a frame to the board (or to open water).

For one frame: detect the ChArUco board, estimate its pose on the calibrated camera
(:func:`uwlab.calibrate.pose.estimate_pose`: ChArUco corners, else the board's whole
pattern fitted to the frame), intersect every pixel's ray with the board plane and record, per
pixel that sees the board away from albedo edges, its board coordinates, known albedo,
range, 3-D point, normal and incidence cosines (camera, lights). Pixels that see no board
are the open-water (backscatter-only) samples. The result is flat arrays over the
selected pixels plus their (row, col) indices, and the pose; :meth:`Registration.surface`
gives the :class:`uwlab.scene.Plane` that lets the model render what the camera sees.

Pose convention: ``X_cam = R @ X_board + t`` (board frame of :mod:`uwlab.scene.board`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.charuco import Detection, detect
from uwlab.calibrate.pose import (
    MAX_MARKER_RMS_PX,
    MIN_CORNERS_POSE,
    MIN_MARKERS_POSE,
    BoardNotFoundError,
    Pose,
    estimate_pose,
)
from uwlab.errors import CalibrationError, InputError
from uwlab.io.atomic import write_atomic
from uwlab.scene.board import OUTSIDE, Board
from uwlab.scene.camera import Camera
from uwlab.scene.lights import Light
from uwlab.scene.surfaces import Plane

#: default exclusion margin around albedo edges [px]; see docs/decisions/0040
MARGIN_PX = 3.0

__all__ = [
    "MAX_MARKER_RMS_PX",
    "MIN_CORNERS_POSE",
    "MIN_MARKERS_POSE",
    "BoardNotFoundError",
    "Pose",
    "Registration",
    "SkippedFrame",
    "board_plane",
    "estimate_pose",
    "pixel_rays",
    "register_frame",
    "register_frames",
]


def pixel_rays(camera: Camera) -> NDArray[np.float64]:
    """Unit ray (H, W, 3) through every pixel centre, distortion included.

    The camera's own :meth:`uwlab.scene.Camera.rays` (``cv2.undistortPoints`` iterated to
    1e-12), so registration and the model's renderer use the very same rays.
    """
    return np.asarray(camera.rays(), np.float64)


def board_plane(
    board: Board,
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    *,
    texels_per_m: float | None = None,
    supersample: int = 4,
    name: str = "board",
) -> Plane:
    """The board as a :class:`uwlab.scene.Plane` (camera frame) with its albedo texture.

    ``u_axis`` = board x, ``v_axis`` = board y, so texel (0, 0) is the board origin, as
    :meth:`Board.render_texture` lays it out.

    Parameters
    ----------
    board : Board
    R : (3, 3) ndarray, t : (3,) ndarray
        Board -> camera pose.
    texels_per_m : float, optional
        Texture density; default 8 texels per marker cell.
    supersample : int, optional
        Area-averaging sub-samples per texel side (anti-aliased albedo edges).
    """
    R = np.asarray(R, np.float64).reshape(3, 3)
    t = np.asarray(t, np.float64).reshape(3)
    if texels_per_m is None:
        texels_per_m = 8.0 * (board.marker_bits + 2) / board.marker_m
    w, h = board.size_m
    center = t + R @ np.array([w / 2, h / 2, 0.0])
    tex = np.asarray(
        board.render_texture(texels_per_m, supersample=supersample, dtype=np.float64), np.float64
    )
    return Plane(center=center, u_axis=R[:, 0], v_axis=R[:, 1], size=(w, h), albedo=tex, name=name)


@dataclass
class Registration:
    """One registered frame: board samples, open-water samples and the pose.

    Board arrays are over the N selected board pixels (away from albedo edges), water
    arrays over the M open-water pixels; ``rows``/``cols`` index the image.
    """

    image_shape: tuple[int, int]  # (H, W)
    R: NDArray[np.float64]  # (3, 3) board -> camera
    t: NDArray[np.float64]  # (3,)
    pose_rms_px: float
    n_corners: int
    margin_px: float
    margin_m: float
    # selected board pixels
    rows: NDArray[np.intp]  # (N,)
    cols: NDArray[np.intp]  # (N,)
    board_xy: NDArray[np.float64]  # (N, 2) m, board frame
    albedo_class: NDArray[np.int8]  # (N,) board.classify codes
    albedo: NDArray[np.float64]  # (N, C) known albedo
    range_m: NDArray[np.float64]  # (N,) pinhole -> board point
    points: NDArray[np.float64]  # (N, 3) camera frame
    normal: NDArray[np.float64]  # (3,) front normal (towards the camera), camera frame
    cos_camera: NDArray[np.float64]  # (N,) cosine of incidence of the camera ray
    cos_lights: NDArray[np.float64]  # (N, L) n . (light - point)/|...| (negative: behind)
    light_range_m: NDArray[np.float64]  # (N, L)
    edge_distance_px: NDArray[np.float64]  # (N,) lower bound of the image distance to an edge
    observed: NDArray[np.float32]  # (N, Ci) image values
    # open water
    water_rows: NDArray[np.intp]  # (M,)
    water_cols: NDArray[np.intp]  # (M,)
    water_observed: NDArray[np.float32]  # (M, Ci)
    # full-image masks
    board_mask: NDArray[np.bool_]  # (H, W) pixel sees the board
    sample_mask: NDArray[np.bool_]  # (H, W) selected board pixels
    water_mask: NDArray[np.bool_]  # (H, W) open-water samples
    light_names: tuple[str, ...] = ()
    name: str = ""

    @property
    def n_samples(self) -> int:
        return int(self.rows.size)

    @property
    def n_water(self) -> int:
        return int(self.water_rows.size)

    def surface(self, board: Board, **options: Any) -> Plane:
        """The board as a scene :class:`~uwlab.scene.Plane` at this pose (:func:`board_plane`)."""
        return board_plane(board, self.R, self.t, **options)

    def save(self, path: str | Path) -> None:
        """Write to a ``.npz`` file (atomic: temporary file + rename)."""
        arrays: dict[str, Any] = {}
        for f in fields(self):
            val = getattr(self, f.name)
            arrays[f.name] = np.asarray(val)

        def write(tmp: str) -> None:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)

        write_atomic(path, write)

    @classmethod
    def load(cls, path: str | Path) -> Registration:
        """Read a file written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as z:
            kw: dict[str, Any] = {}
            for f in fields(cls):
                a = z[f.name]
                if f.name == "image_shape":
                    kw[f.name] = (int(a[0]), int(a[1]))
                elif f.name == "light_names":
                    kw[f.name] = tuple(str(s) for s in a)
                elif f.name == "name":
                    kw[f.name] = str(a)
                elif a.ndim == 0:
                    kw[f.name] = a.item()
                else:
                    kw[f.name] = a
            return cls(**kw)


def _as_float_image(image: NDArray[Any]) -> NDArray[np.float32]:
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[..., None]
    return img.astype(np.float32)


def register_frame(
    image: NDArray[Any],
    board: Board,
    camera: Camera,
    lights: Sequence[Light] | None = None,
    *,
    margin_px: float = MARGIN_PX,
    margin_m: float = 0.0,
    water_mask: NDArray[np.bool_] | None = None,
    include_water: bool = True,
    min_corners: int = MIN_CORNERS_POSE,
    detection: Detection | None = None,
    pose: Pose | None = None,
    name: str = "",
) -> Registration:
    """Register one frame of the board.

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray
        The frame, any dtype, of the camera's size. Detection uses a grey 8-bit copy;
        ``observed`` keeps the values as given (float32).
    board : Board
    camera : Camera
        Calibrated camera (distortion included).
    lights : sequence of Light, optional
        For incidence cosines and ranges to each light.
    margin_px : float, optional
        Exclude board pixels closer than this to any albedo edge, in image pixels
        (default 3; docs/decisions/0040-registration-edge-margin.md).
    margin_m : float, optional
        Additional margin on the board [m] (printing or mounting tolerance).
    water_mask : (H, W) bool ndarray, optional
        Pixels that truly see open water. Default: every pixel that does not see the
        board (beyond the margin) -- right for simulations and black-draped tanks; in a
        real tank with walls, floor or a frame in view, give a mask.
    include_water : bool, optional
        Set False to return no open-water samples.
    min_corners : int, optional
        Fewest ChArUco corners for a pose.
    detection, pose : optional
        Skip detection / pose estimation by passing them (e.g. a known pose).
    name : str, optional
        Frame name for messages.

    Returns
    -------
    Registration

    Raises
    ------
    BoardNotFoundError
        The board was not found or gave too few corners.
    InputError
        Image size differs from the camera's, bad mask.

    Notes
    -----
    A pixel ray d (unit) meets the board plane n . X = n . t at range
    D = (n . t)/(n . d); its board coordinates are R^T (D d - t). The image distance to
    an edge at board distance delta is at least delta / sigma_max(J^-1) to first order,
    with J^-1 = d(x, y)/d(u, v) the board metres per pixel (finite differences of the
    per-pixel board coordinates), so the margin test is conservative.
    """
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.shape[:2] != camera.shape:
        raise InputError(
            f"`image` must be {camera.shape} (H, W) like the camera, got shape {img.shape}"
        )
    if not (np.isfinite(margin_px) and margin_px >= 0):
        raise InputError(f"`margin_px` must be >= 0, got {margin_px}")
    if not (np.isfinite(margin_m) and margin_m >= 0):
        raise InputError(f"`margin_m` must be >= 0, got {margin_m}")
    if water_mask is not None:
        water_mask = np.asarray(water_mask)
        if water_mask.shape != camera.shape or water_mask.dtype != np.bool_:
            raise InputError(
                f"`water_mask` must be a bool (H, W) array like the image {camera.shape}, "
                f"got {water_mask.dtype} {water_mask.shape}"
            )
    lights = list(lights or [])
    if pose is None:
        det = detection if detection is not None else detect(img, board, name=name)
        pose = estimate_pose(det, board, camera, min_corners=min_corners, image=img)
    R, t = pose.R, pose.t
    rays = pixel_rays(camera)  # (H, W, 3)
    nb = R[:, 2]
    offset = float(nb @ t)
    if abs(offset) < 1e-9:
        raise InputError(f"{name or 'frame'}: board plane passes through the pinhole")
    front = nb if offset < 0 else -nb  # faces the pinhole
    denom = rays @ nb
    with np.errstate(divide="ignore", invalid="ignore"):
        rng_all = offset / denom
    hits_plane = np.isfinite(rng_all) & (rng_all > 0)
    rng_all = np.where(hits_plane, rng_all, np.nan)
    P = rays * rng_all[..., None]
    q = (P - t) @ R  # board frame, (H, W, 3)
    bx, by = q[..., 0], q[..., 1]
    w, h = board.size_m
    on_board = hits_plane & (bx >= 0) & (bx <= w) & (by >= 0) & (by <= h)
    # board metres per image pixel, worst direction: sigma_max of d(x, y)/d(u, v)
    dxv, dxu = np.gradient(bx)
    dyv, dyu = np.gradient(by)
    # singular values of [[dxu, dxv], [dyu, dyv]]
    a, b_, c, d = dxu, dxv, dyu, dyv
    s1 = a * a + b_ * b_ + c * c + d * d
    s2 = np.sqrt(np.maximum(((a - d) ** 2 + (b_ + c) ** 2) * ((a + d) ** 2 + (b_ - c) ** 2), 0.0))
    m_per_px = np.sqrt(np.maximum(0.5 * (s1 + s2), 0.0))  # sigma_max
    # edge distance (board metres) for every pixel on the plane
    edge_m = np.full(camera.shape, np.nan)
    edge_m[hits_plane] = board.edge_distance(bx[hits_plane], by[hits_plane])
    with np.errstate(divide="ignore", invalid="ignore"):
        edge_px = edge_m / m_per_px
    keep = on_board & (edge_px >= margin_px) & (edge_m >= margin_m)
    # open water: off the board, beyond the margin (or not on the plane at all)
    if include_water:
        off = ~on_board & (
            ~hits_plane | ~np.isfinite(edge_px) | ((edge_px >= margin_px) & (edge_m >= margin_m))
        )
        water = off if water_mask is None else (off & water_mask)
    else:
        water = np.zeros(camera.shape, bool)
    rows, cols = np.nonzero(keep)
    xs, ys = bx[rows, cols], by[rows, cols]
    cls = board.classify(xs, ys)
    if np.any(cls == OUTSIDE):  # pragma: no cover - guarded by on_board
        raise InputError("internal: selected pixel off the board")
    pts = P[rows, cols]
    rng_sel = rng_all[rows, cols]
    dirs = rays[rows, cols]
    cos_cam = -(dirs @ front)
    n_l = len(lights)
    cos_l = np.empty((rows.size, n_l))
    dist_l = np.empty((rows.size, n_l))
    for k, light in enumerate(lights):
        v = light.position[None, :] - pts
        dl = np.linalg.norm(v, axis=-1)
        dist_l[:, k] = dl
        cos_l[:, k] = (v @ front) / dl
    fimg = _as_float_image(img)
    wr, wc = np.nonzero(water)
    return Registration(
        image_shape=camera.shape,
        R=R,
        t=t,
        pose_rms_px=pose.rms_px,
        n_corners=pose.n_corners,
        margin_px=float(margin_px),
        margin_m=float(margin_m),
        rows=rows,
        cols=cols,
        board_xy=np.stack([xs, ys], -1),
        albedo_class=cls,
        albedo=board.albedo_of_class(cls),
        range_m=rng_sel,
        points=pts,
        normal=front,
        cos_camera=cos_cam,
        cos_lights=cos_l,
        light_range_m=dist_l,
        edge_distance_px=edge_px[rows, cols],
        observed=fimg[rows, cols],
        water_rows=wr,
        water_cols=wc,
        water_observed=fimg[wr, wc],
        board_mask=on_board,
        sample_mask=keep,
        water_mask=water,
        light_names=tuple(light.name for light in lights),
        name=name,
    )


@dataclass
class SkippedFrame:
    """A frame :func:`register_frames` could not register, and why."""

    name: str
    reason: str


def register_frames(
    frames: Sequence[tuple[str, NDArray[Any]]],
    board: Board,
    camera: Camera,
    lights: Sequence[Light] | None = None,
    *,
    min_frames: int = 1,
    **options: Any,
) -> tuple[list[Registration], list[SkippedFrame]]:
    """Register several frames, skipping (and listing) those where the board is not found.

    Parameters
    ----------
    frames : sequence of (name, image)
        Frames in order; images as for :func:`register_frame`.
    board, camera, lights
        As for :func:`register_frame`.
    min_frames : int, optional
        Fewest registered frames; fewer is a :class:`~uwlab.errors.CalibrationError`
        that lists the skipped frames.
    **options
        Passed to :func:`register_frame` (``margin_px``, ``water_mask``, ...).

    Returns
    -------
    registrations : list of Registration
    skipped : list of SkippedFrame
    """
    regs: list[Registration] = []
    skipped: list[SkippedFrame] = []
    for name, image in frames:
        try:
            regs.append(register_frame(image, board, camera, lights, name=name, **options))
        except BoardNotFoundError as exc:
            skipped.append(SkippedFrame(name, str(exc)))
    if len(regs) < min_frames:
        listing = "; ".join(f"{s.name}: {s.reason}" for s in skipped) or "none skipped"
        raise CalibrationError(
            f"board registered in {len(regs)} of {len(frames)} frames, need {min_frames} "
            f"({listing})"
        )
    return regs, skipped
