"""Frames of the water fit: binning to the fit resolution, registration, observations.

:func:`prepare_frames` poses (ChArUco, or a given pose), bins (intrinsics scaled) and
registers each captured frame (:func:`uwlab.calibrate.registration.register_frame`): board
pixels away from albedo edges and open-water pixels; saturated bins masked. What each frame
contributes to the fit is :func:`build_observations`: block means of those pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.charuco import detect
from uwlab.calibrate.fit_footprint import footprint_pattern
from uwlab.calibrate.registration import (
    BoardNotFoundError,
    Pose,
    Registration,
    SkippedFrame,
    estimate_pose,
    register_frame,
)
from uwlab.errors import CalibrationError, InputError
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera
from uwlab.scene.lights import Light
from uwlab.sensor.params import SensorParams


@dataclass
class FrameData:
    """One registered frame at the fit resolution, with its sensor and light settings.

    ``image`` is in DN (black level included), (H, W, C) float; ``npix`` is the number of
    raw pixels averaged into each fit pixel (the binning factor squared).
    """

    name: str
    registration: Registration
    image: NDArray[np.float64]  # (H, W, C) DN at the fit resolution
    saturated: NDArray[np.bool_]  # (H, W) any raw pixel of the bin at/above the white level
    lights: list[Light]  # rig lights, intensity as applied in this frame
    exposure_s: float
    gain_e: float
    black_level: float
    white_level: float
    read_noise_dn: float
    npix: int = 1
    flat: NDArray[np.float64] | None = None  # (H, W, C) flat field at the fit resolution
    #: (H * W,) white fraction of each pixel's board footprint (NaN off the board) and
    #: (H * W,) fraction of the footprint on the board (:func:`footprint_pattern`); None:
    #: the pixel-centre classes of the registration (margin from every albedo edge)
    pattern: NDArray[np.float64] | None = None
    cover: NDArray[np.float64] | None = None
    #: no board (and no other surface) in view: every pixel is open water, a
    #: backscatter-only observation (the registration holds no board pixels)
    open_water: bool = False
    #: how the frame was registered: what gave the pose (corners, markers, the board's
    #: pattern; :meth:`uwlab.calibrate.pose.Pose.describe`), or "open water"
    pose_note: str = ""

    def pixel_albedo(self, board: Board) -> NDArray[np.float64] | None:
        """(H * W, C) footprint-mean albedo, or None without a footprint pattern."""
        if self.pattern is None:
            return None
        white = np.asarray(board.albedo_white, np.float64)
        black = np.asarray(board.albedo_black, np.float64)
        tp = np.where(np.isfinite(self.pattern), self.pattern, 0.0)
        return np.asarray(black[None, :] + tp[:, None] * (white - black)[None, :], np.float64)


def bin_camera(camera: Camera, factor: int) -> Camera:
    """The camera of ``factor`` x ``factor`` binned images (pixel centres at the bin centres)."""
    if factor == 1:
        return camera
    w, h = camera.width // factor, camera.height // factor
    return Camera(
        w,
        h,
        camera.fx / factor,
        camera.fy / factor,
        (camera.cx + 0.5) / factor - 0.5,
        (camera.cy + 0.5) / factor - 0.5,
        tuple(camera.dist),
    )


def bin_image(image: NDArray[Any], factor: int) -> NDArray[np.float64]:
    """Mean over ``factor`` x ``factor`` blocks (the image cropped to a multiple)."""
    img = np.asarray(image, np.float64)
    if img.ndim == 2:
        img = img[..., None]
    if factor == 1:
        return img
    h, w = img.shape[0] // factor, img.shape[1] // factor
    img = img[: h * factor, : w * factor]
    return img.reshape(h, factor, w, factor, img.shape[2]).mean(axis=(1, 3))


def bin_mask_any(mask: NDArray[np.bool_], factor: int) -> NDArray[np.bool_]:
    if factor == 1:
        return mask
    h, w = mask.shape[0] // factor, mask.shape[1] // factor
    m = mask[: h * factor, : w * factor]
    return np.asarray(m.reshape(h, factor, w, factor).any(axis=(1, 3)), np.bool_)


@dataclass
class FrameInput:
    """A frame as captured: image in DN (black level included) and its settings."""

    name: str
    image: NDArray[Any]  # (H, W, C)
    exposure_s: float
    gain_e: float
    lights: list[Light]  # intensities as applied (rig intensity x relative output)
    pose: Pose | None = None  # known pose (skips detection)
    #: the frame shows open water only (the plan's or sidecar's scene has no board): every
    #: pixel is a backscatter-only observation; a board found in it is an error
    open_water: bool = False


def auto_bin(camera: Camera, target_width: int = 160) -> int:
    return max(1, int(round(camera.width / target_width)))


def prepare_frames(
    inputs: Sequence[FrameInput],
    board: Board,
    camera: Camera,
    sensor: SensorParams,
    *,
    bin_factor: int | None = None,
    margin_px: float = 1.5,
    footprint: bool = True,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[FrameData], list[SkippedFrame], Camera]:
    """Pose, bin and register every frame; frames without the board are listed and skipped.

    Frames declared open water (``FrameInput.open_water``: the plan's or sidecar's scene
    has no board) are kept: every pixel is open water, a backscatter-only observation
    (:func:`open_water_registration`); one in which the board is detected is skipped.

    With ``footprint`` (default) every fit pixel whose footprint lies wholly on the board is
    used, with its box-filtered albedo (:func:`footprint_pattern`), and open-water pixels
    are those whose footprint misses the board; ``margin_px`` then only matters for the
    registration's own masks. Without it, board pixels closer than ``margin_px`` to any
    albedo edge are dropped and the rest take the class at their centre (the fit before
    issue 9, which on ChArUco boards with the usual marker/square ratio keeps little but
    the black squares).

    Returns
    -------
    frames : list of FrameData
        At the fit resolution.
    skipped : list of SkippedFrame
    fit_camera : Camera
    """
    s = auto_bin(camera) if bin_factor is None else int(bin_factor)
    if s < 1:
        raise InputError(f"`bin_factor` must be >= 1, got {bin_factor}")
    cam_fit = bin_camera(camera, s)
    frames: list[FrameData] = []
    skipped: list[SkippedFrame] = []
    flat = None
    if sensor.flat is not None:
        fl = np.asarray(sensor.flat, np.float64)
        flat = bin_image(fl if fl.ndim == 3 else fl[..., None], s)
    for fin in inputs:
        img = np.asarray(fin.image)
        if img.ndim == 2:
            img = img[..., None]
        if img.shape[:2] != camera.shape:
            raise InputError(
                f"{fin.name}: image is {img.shape[:2]} (H, W), the rig camera {camera.shape}"
            )
        if img.shape[2] == 1 and sensor.bayer:
            raise InputError(
                f"{fin.name}: Bayer mosaic frames are not supported by the water fit; "
                "give demosaiced (H, W, 3) frames"
            )
        if fin.open_water:
            if fin.pose is not None:
                raise InputError(f"{fin.name}: an open-water frame has no board pose")
            try:
                det = detect(img, board, name=fin.name)
                estimate_pose(det, board, camera, image=img)
            except BoardNotFoundError:
                pass
            else:
                skipped.append(
                    SkippedFrame(fin.name, "declared open water, but the board is in view")
                )
                if progress is not None:
                    progress(f"{fin.name}: skipped (declared open water, but the board is in view)")
                continue
            if progress is not None:
                progress(f"{fin.name}: open water (backscatter only)")
            small = bin_image(img, s)
            sat_b = bin_mask_any(
                np.any(img.astype(np.float64) >= sensor.white_level - 0.5, axis=-1), s
            )
            frames.append(
                FrameData(
                    name=fin.name,
                    registration=open_water_registration(small, cam_fit, fin.lights, fin.name),
                    image=small,
                    saturated=sat_b,
                    lights=list(fin.lights),
                    exposure_s=float(fin.exposure_s),
                    gain_e=float(fin.gain_e),
                    black_level=float(sensor.black_level),
                    white_level=float(sensor.white_level),
                    read_noise_dn=float(sensor.read_noise_dn),
                    npix=s * s,
                    flat=flat,
                    open_water=True,
                    pose_note="open water (no board in view)",
                )
            )
            continue
        pose = fin.pose
        how = "pose given"
        if pose is None:
            try:
                det = detect(img, board, name=fin.name)
                pose = estimate_pose(det, board, camera, image=img)
            except BoardNotFoundError as exc:
                skipped.append(SkippedFrame(fin.name, str(exc)))
                if progress is not None:
                    progress(f"{fin.name}: skipped ({exc})")
                continue
            how = pose.describe()
            if pose.source != "pattern":  # the pattern is fitted to the frame itself
                how += f", {det.method} view"
        sat = np.any(img.astype(np.float64) >= sensor.white_level - 0.5, axis=-1)
        small = bin_image(img, s)
        sat_b = bin_mask_any(sat, s)
        reg = register_frame(
            small, board, cam_fit, fin.lights, pose=pose, margin_px=margin_px, name=fin.name
        )
        pattern = cover = None
        if footprint:
            pattern, cover = footprint_pattern(board, cam_fit, pose.R, pose.t)
        if progress is not None:
            n_board = int(np.sum(cover >= 1.0)) if cover is not None else reg.n_samples
            progress(
                f"{fin.name}: {how}; {n_board} board and {reg.n_water} open-water pixels "
                f"at the fit resolution"
            )
        frames.append(
            FrameData(
                name=fin.name,
                registration=reg,
                image=small,
                saturated=sat_b,
                lights=list(fin.lights),
                exposure_s=float(fin.exposure_s),
                gain_e=float(fin.gain_e),
                black_level=float(sensor.black_level),
                white_level=float(sensor.white_level),
                read_noise_dn=float(sensor.read_noise_dn),
                npix=s * s,
                flat=flat,
                pattern=pattern,
                cover=cover,
                pose_note=how,
            )
        )
    return frames, skipped, cam_fit


#: where the open-water registration puts the (absent) board: behind the camera, so that
#: no pixel ray meets its plane
_NO_BOARD_T = np.array([0.0, 0.0, -1.0e6])


def open_water_registration(
    image: NDArray[np.float64], camera: Camera, lights: Sequence[Light], name: str
) -> Registration:
    """The registration of a frame with no surface in view: no board pixels, every pixel
    open water (the pose is a placeholder behind the camera; ``n_corners`` is 0)."""
    h, w = camera.shape
    img = np.asarray(image, np.float32)
    if img.ndim == 2:
        img = img[..., None]
    nl = len(lights)
    rows, cols = np.nonzero(np.ones((h, w), bool))
    empty_i = np.zeros(0, np.intp)
    return Registration(
        image_shape=(h, w),
        R=np.eye(3),
        t=_NO_BOARD_T.copy(),
        pose_rms_px=0.0,
        n_corners=0,
        margin_px=0.0,
        margin_m=0.0,
        rows=empty_i,
        cols=empty_i.copy(),
        board_xy=np.zeros((0, 2)),
        albedo_class=np.zeros(0, np.int8),
        albedo=np.zeros((0, img.shape[-1])),
        range_m=np.zeros(0),
        points=np.zeros((0, 3)),
        normal=np.array([0.0, 0.0, -1.0]),
        cos_camera=np.zeros(0),
        cos_lights=np.zeros((0, nl)),
        light_range_m=np.zeros((0, nl)),
        edge_distance_px=np.zeros(0),
        observed=np.zeros((0, img.shape[-1]), np.float32),
        water_rows=rows,
        water_cols=cols,
        water_observed=img[rows, cols],
        board_mask=np.zeros((h, w), bool),
        sample_mask=np.zeros((h, w), bool),
        water_mask=np.ones((h, w), bool),
        light_names=tuple(lt.name for lt in lights),
        name=name,
    )


@dataclass
class ObservationSet:
    """Block means of registered pixels over all frames.

    Arrays over the M observations; ``members`` gives each one's flat pixel indices.
    """

    frame: NDArray[np.intp]  # (M,) frame index
    kind: NDArray[np.int8]  # (M,) 0 open water, 1 board
    albedo: NDArray[np.float64]  # (M, C) board albedo (0 for water)
    observed: NDArray[np.float64]  # (M, C) mean DN above black
    n_eff: NDArray[np.float64]  # (M,) raw pixels averaged
    centroid_uv: NDArray[np.float64]  # (M, 2) fit-resolution pixel position of the centroid
    members: list[NDArray[np.intp]] = field(default_factory=list)
    block: int = 4

    @property
    def n_obs(self) -> int:
        return int(self.frame.size)


#: bins of the footprint pattern (white fraction) that split a block's board pixels
PATTERN_BINS = np.array([0.02, 0.35, 0.65, 0.98])


def build_observations(
    frames: Sequence[FrameData],
    *,
    block: int = 4,
    min_pixels: int = 2,
    water_factor: int = 2,
    board: Board | None = None,
) -> ObservationSet:
    """Group each frame's selected board pixels and open-water pixels into block means.

    Board pixels are grouped per ``block`` x ``block`` image block and per albedo (white
    and black separately; with a footprint pattern, per bin :data:`PATTERN_BINS` of the
    white fraction, the observation's albedo the mean of its pixels'), open-water pixels
    per ``water_factor * block`` blocks (the backscatter is smooth); saturated pixels are
    left out; groups with fewer than ``min_pixels`` pixels are dropped. Frames with a
    footprint pattern need ``board`` (for the albedo).
    """
    if block < 1:
        raise CalibrationError(f"`block` must be >= 1, got {block}")
    fr, kind, alb, obs, neff, cuv, members = [], [], [], [], [], [], []
    for fi, f in enumerate(frames):
        reg = f.registration
        h, w = reg.image_shape
        img = f.image
        black = f.black_level
        sat = f.saturated
        groups: list[tuple[NDArray[np.intp], NDArray[np.intp], int, NDArray[np.float64]]] = []
        palb = None
        if f.pattern is not None and f.cover is not None:
            if board is None:
                raise CalibrationError("build_observations: frames with a pattern need `board`")
            palb = f.pixel_albedo(board)
            cover = f.cover.reshape(h, w)
            brow, bcol = np.nonzero(cover >= 1.0)
            lab_all = np.digitize(f.pattern[brow * w + bcol], PATTERN_BINS)
            for lab in np.unique(lab_all):
                sel = lab_all == lab
                groups.append((brow[sel], bcol[sel], 1, np.full(img.shape[-1], np.nan)))
            if reg.n_water:
                keep = cover[reg.water_rows, reg.water_cols] <= 0.0
                groups.append(
                    (reg.water_rows[keep], reg.water_cols[keep], 0, np.zeros(img.shape[-1]))
                )
        # board pixels, split by albedo
        elif reg.n_samples:
            a = np.asarray(reg.albedo, np.float64)
            _, inv = np.unique(np.round(a, 9), axis=0, return_inverse=True)
            inv = inv.reshape(-1)
            for lab in np.unique(inv):
                sel = inv == lab
                groups.append((reg.rows[sel], reg.cols[sel], 1, a[sel][0]))
        if palb is None and reg.n_water:
            groups.append((reg.water_rows, reg.water_cols, 0, np.zeros(img.shape[-1])))
        for rows, cols, kd, albedo in groups:
            ok = ~sat[rows, cols]
            rows, cols = rows[ok], cols[ok]
            bl = block if kd == 1 else water_factor * block
            key = (rows // bl) * ((w + bl - 1) // bl) + cols // bl
            order = np.argsort(key, kind="stable")
            key, rows, cols = key[order], rows[order], cols[order]
            starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
            ends = np.r_[starts[1:], key.size]
            for s, e in zip(starts, ends, strict=True):
                if e - s < min_pixels:
                    continue
                rr, cc = rows[s:e], cols[s:e]
                fr.append(fi)
                kind.append(kd)
                if palb is not None and kd == 1:
                    alb.append(palb[rr * w + cc].mean(axis=0))
                else:
                    alb.append(albedo)
                obs.append(img[rr, cc].mean(axis=0) - black)
                neff.append((e - s) * f.npix)
                cuv.append([cc.mean(), rr.mean()])
                members.append(rr * w + cc)
    if not fr:
        raise CalibrationError("no usable pixels (all saturated or no board/water seen)")
    return ObservationSet(
        frame=np.array(fr, np.intp),
        kind=np.array(kind, np.int8),
        albedo=np.array(alb, np.float64),
        observed=np.array(obs, np.float64),
        n_eff=np.array(neff, np.float64),
        centroid_uv=np.array(cuv, np.float64),
        members=members,
        block=block,
    )
