"""Target registration on rendered frames with known camera and board pose."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from uwlab.calibrate.registration import (
    BoardNotFoundError,
    Pose,
    Registration,
    board_plane,
    pixel_rays,
    register_frame,
)
from uwlab.errors import InputError
from uwlab.scene.board import MARKER_WHITE, OUTSIDE, WHITE_SQUARE, Board
from uwlab.scene.camera import Camera
from uwlab.scene.lights import IsotropicProfile, Light

K = np.array([[610.0, 0.0, 322.3], [0.0, 605.0, 236.8], [0.0, 0.0, 1.0]])
DIST = np.array([-0.12, 0.05, 0.001, -0.0008, 0.0])
W, H = 640, 480
WHITE, BLACK = 0.85, 0.05

#: pose tolerances of the brief: rotation 0.5 deg, translation 1 %
TOL_ROT_DEG = 0.5
TOL_T_REL = 0.01

POSES = {
    "frontal": ((0.0, 0.0, 0.40), (0.0, 0.0, 0.0)),
    "tilted": ((0.03, -0.02, 0.50), (35.0, -25.0, 12.0)),
    "far_oblique": ((-0.05, 0.04, 0.75), (-20.0, 45.0, -30.0)),
}


@pytest.fixture(scope="module")
def board() -> Board:
    return Board((7, 5), 0.04, 0.03, "DICT_5X5_100", False, (0.85, 0.8, 0.75), (0.05, 0.05, 0.05))


@pytest.fixture(scope="module")
def camera() -> Camera:
    return Camera(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2], tuple(DIST))


@pytest.fixture(scope="module")
def frames(board: Board, synth):
    cam = synth.TrueCamera(W, H, K, DIST)
    out = {}
    for k, (name, (c, a)) in enumerate(POSES.items()):
        R, t = synth.pose_for(board.cv2_board, c, a)
        img = synth.render_view(
            board.cv2_board,
            cam,
            R,
            t,
            white=WHITE,
            black=BLACK,
            background=0.3,
            blur_sigma=0.8,
            noise_sigma=0.01,
            rng=k,
            as_uint8=False,
        )
        out[name] = (img, R, t)
    return out


def true_board_xy(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Board coordinates of every pixel centre under the true pose (OpenCV + homography)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    xy = cv2.undistortPoints(
        np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2),
        K,
        DIST,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
    ).reshape(-1, 2)
    q = (
        np.column_stack([xy, np.ones(len(xy))])
        @ np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], t])).T
    )
    return (q[:, 0] / q[:, 2]).reshape(H, W), (q[:, 1] / q[:, 2]).reshape(H, W)


@pytest.mark.parametrize("name", list(POSES))
def test_pose_and_albedo_classes(board: Board, camera: Camera, frames, name: str) -> None:
    img, R, t = frames[name]
    reg = register_frame(img, board, camera, name=name)
    rot_err = np.degrees(np.linalg.norm(cv2.Rodrigues(reg.R @ R.T)[0]))
    t_err = np.linalg.norm(reg.t - t) / np.linalg.norm(t)
    assert rot_err < TOL_ROT_DEG and t_err < TOL_T_REL, (rot_err, t_err)
    assert reg.pose_rms_px < 0.5
    assert reg.n_samples > 5000
    # classes vs the rendered image (bright = white cell) outside the margin
    white = np.isin(reg.albedo_class, (WHITE_SQUARE, MARKER_WHITE))
    seen_white = reg.observed[:, 0] > 0.5 * (WHITE + BLACK)
    assert np.mean(white == seen_white) > 0.99
    # classes vs the truth (board points of the true pose)
    bx, by = true_board_xy(R, t)
    truth_cls = board.classify(bx[reg.rows, reg.cols], by[reg.rows, reg.cols])
    assert np.mean(truth_cls == reg.albedo_class) > 0.99
    # board coordinates: sub-millimetre
    err = np.hypot(
        bx[reg.rows, reg.cols] - reg.board_xy[:, 0], by[reg.rows, reg.cols] - reg.board_xy[:, 1]
    )
    assert np.percentile(err, 99) < 1e-3
    # known albedo per channel follows the class
    assert np.allclose(reg.albedo[white], board.albedo_white)
    assert np.allclose(reg.albedo[~white], board.albedo_black)


def test_margin_keeps_pixels_away_from_edges_in_the_image(
    board: Board, camera: Camera, frames
) -> None:
    """Independent check of the margin: image-space distance transform of the true classes."""
    img, R, t = frames["far_oblique"]
    bx, by = true_board_xy(R, t)
    cls = board.classify(bx, by)
    white = np.isin(cls, (WHITE_SQUARE, MARKER_WHITE)).astype(np.uint8)
    black = ((cls != OUTSIDE) & (white == 0)).astype(np.uint8)
    d = np.where(
        white > 0,
        cv2.distanceTransform(white, cv2.DIST_L2, cv2.DIST_MASK_PRECISE),
        cv2.distanceTransform(black, cv2.DIST_L2, cv2.DIST_MASK_PRECISE),
    )
    for margin in (2.0, 4.0):
        reg = register_frame(img, board, camera, margin_px=margin)
        # pixel-centre distance transform overestimates the edge distance by < 1 px
        assert d[reg.rows, reg.cols].min() >= margin - 0.1
        assert np.all(reg.edge_distance_px >= margin)
        # and the bound is not wildly conservative: a fair share of the board is kept
        assert reg.n_samples > 0.3 * np.count_nonzero(d >= 2 * margin)


def test_geometry_closed_form_frontal_board(board: Board) -> None:
    """Frontal board at Z: range = Z / ray_z, cos = ray_z, lights from the closed form."""
    cam = Camera(W, H, 600.0, 600.0, 319.5, 239.5)
    Z = 0.6
    R = np.eye(3)
    t = np.array([-0.14, -0.10, Z])  # board centre on the optical axis
    lights = [
        Light(
            np.array([-0.25, 0.0, 0.0]),
            np.array([0.3, 0.0, 1.0]),
            np.ones(3),
            IsotropicProfile(),
            "port",
        ),
        Light(
            np.array([0.25, 0.05, 0.1]),
            np.array([0.0, 0.0, 1.0]),
            np.ones(3),
            IsotropicProfile(),
            "stbd",
        ),
    ]
    img = np.zeros((H, W), np.float32)
    reg = register_frame(img, board, cam, lights, pose=Pose(R, t, 0.0, 24), margin_px=0.0)
    u, v = reg.cols.astype(float), reg.rows.astype(float)
    x, y = (u - 319.5) / 600.0, (v - 239.5) / 600.0
    rz = 1.0 / np.sqrt(1 + x**2 + y**2)
    assert np.allclose(reg.range_m, Z / rz)
    assert np.allclose(reg.cos_camera, rz)
    assert np.allclose(reg.points[:, 2], Z) and np.allclose(reg.points[:, 0], x * Z)
    assert np.allclose(reg.normal, (0.0, 0.0, -1.0))
    assert np.allclose(reg.board_xy[:, 0], x * Z + 0.14) and np.allclose(
        reg.board_xy[:, 1], y * Z + 0.10
    )
    for k, light in enumerate(lights):
        vec = light.position - np.column_stack([x * Z, y * Z, np.full_like(x, Z)])
        dist = np.linalg.norm(vec, axis=1)
        assert np.allclose(reg.light_range_m[:, k], dist)
        assert np.allclose(reg.cos_lights[:, k], (Z - light.position[2]) / dist)
    assert reg.light_names == ("port", "stbd")
    # every pixel sees the board or open water, never both
    expected_board = np.count_nonzero((np.abs(x * Z) <= 0.14) & (np.abs(y * Z) <= 0.10))
    assert reg.n_samples == expected_board
    assert not np.any(reg.board_mask & reg.water_mask)
    assert reg.n_water == H * W - np.count_nonzero(reg.board_mask)


def test_water_mask_option_and_margin(board: Board, camera: Camera, frames) -> None:
    img, R, t = frames["tilted"]
    full = register_frame(img, board, camera, margin_px=3.0)
    user = np.zeros((H, W), bool)
    user[:, : W // 4] = True  # only the left quarter is known to be open water
    reg = register_frame(img, board, camera, margin_px=3.0, water_mask=user)
    assert np.all(reg.water_cols < W // 4)
    assert reg.n_water == np.count_nonzero(full.water_mask & user)
    assert np.array_equal(reg.sample_mask, full.sample_mask)
    # water samples stay margin_px away from the board outline
    dist = cv2.distanceTransform(
        (~full.board_mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
    )
    assert dist[full.water_rows, full.water_cols].min() >= 3.0 - 1.0
    assert np.array_equal(full.water_observed[:, 0], img[full.water_rows, full.water_cols])
    none = register_frame(img, board, camera, include_water=False)
    assert none.n_water == 0
    with pytest.raises(InputError, match="water_mask"):
        register_frame(img, board, camera, water_mask=np.ones((H, W - 1), bool))


def test_board_plane_sees_the_same_albedo_and_range(board: Board, camera: Camera, frames) -> None:
    """The scene Plane (uwlab.scene.surfaces, independent code) agrees with the registration."""
    img, R, t = frames["tilted"]
    reg = register_frame(img, board, camera, margin_px=2.0)
    plane = reg.surface(board)
    assert np.allclose(plane.u_axis, reg.R[:, 0]) and np.allclose(plane.v_axis, reg.R[:, 1])
    assert np.allclose(plane.normal, reg.normal)
    rays = pixel_rays(camera)[reg.rows, reg.cols]
    hit = plane.intersect(rays, board.n_channels)
    assert np.all(np.isfinite(hit.t))
    assert np.allclose(hit.t, reg.range_m, rtol=1e-9)
    # away from edges the (area-averaged) texture is pure: equal to the known albedo
    assert np.mean(np.all(np.abs(hit.albedo - reg.albedo) < 1e-6, axis=1)) > 0.995
    # and a pixel that sees the board in the registration is hit by the Plane, others not
    all_rays = pixel_rays(camera).reshape(-1, 3)
    hit_all = plane.intersect(all_rays, board.n_channels)
    seen = np.isfinite(hit_all.t).reshape(H, W)
    assert np.mean(seen == reg.board_mask) > 0.9999
    other = board_plane(board, reg.R, reg.t, texels_per_m=500.0, supersample=1)
    assert other.albedo is not None and other.albedo.shape == (100, 140, 3)


def test_colour_frame_and_round_trip(board: Board, camera: Camera, frames, tmp_path: Path) -> None:
    img, R, t = frames["frontal"]
    rgb = np.dstack([img * 0.9, img, img * 1.1]).astype(np.float32)
    lights = [Light(np.zeros(3), np.array([0.0, 0.0, 1.0]), np.ones(3), IsotropicProfile(), "l0")]
    reg = register_frame(rgb, board, camera, lights, name="f0")
    assert reg.observed.shape == (reg.n_samples, 3) and reg.observed.dtype == np.float32
    assert reg.cos_lights.shape == (reg.n_samples, 1)
    path = tmp_path / "f0.reg.npz"
    reg.save(path)
    back = Registration.load(path)
    assert back.name == "f0" and back.image_shape == (H, W) and back.light_names == ("l0",)
    assert back.margin_px == reg.margin_px and back.n_corners == reg.n_corners
    for f in (
        "R",
        "t",
        "rows",
        "cols",
        "albedo",
        "range_m",
        "cos_lights",
        "water_mask",
        "observed",
    ):
        assert np.array_equal(getattr(back, f), getattr(reg, f))


def test_board_not_found_and_bad_inputs(board: Board, camera: Camera) -> None:
    blank = np.full((H, W), 0.3, np.float32)
    with pytest.raises(BoardNotFoundError, match="board not found"):
        register_frame(blank, board, camera, name="blank")
    with pytest.raises(InputError, match="must be \\(480, 640\\)"):
        register_frame(np.zeros((H, W + 2)), board, camera)
    with pytest.raises(InputError, match="margin_px"):
        register_frame(blank, board, camera, margin_px=-1.0)


def test_register_frames_lists_and_skips(board: Board, camera: Camera, frames) -> None:
    from uwlab.calibrate.registration import register_frames
    from uwlab.errors import CalibrationError

    blank = np.full((H, W), 0.3, np.float32)
    seq = [("a", frames["frontal"][0]), ("empty", blank), ("b", frames["tilted"][0])]
    regs, skipped = register_frames(seq, board, camera, margin_px=3.0)
    assert [r.name for r in regs] == ["a", "b"]
    assert [s.name for s in skipped] == ["empty"] and "board not found" in skipped[0].reason
    with pytest.raises(CalibrationError, match="registered in 2 of 3 frames, need 3.*empty"):
        register_frames(seq, board, camera, min_frames=3)


def test_low_contrast_noisy_frame_is_registered(board: Board, camera: Camera, synth) -> None:
    """Turbid-water-like frame: contrast 0.1 on a backscatter gradient, noise 0.03."""
    from uwlab.calibrate.charuco import detect

    cam = synth.TrueCamera(W, H, K, DIST)
    R, t = synth.pose_for(board.cv2_board, (0.0, 0.0, 0.5), (30.0, -30.0, 10.0))
    img = synth.render_view(
        board.cv2_board,
        cam,
        R,
        t,
        white=0.45,
        black=0.35,
        background=0.38,
        blur_sigma=0.8,
        noise_sigma=0.03,
        rng=1,
        as_uint8=False,
    )
    img = img + (0.2 * (1.0 - np.arange(H) / H))[:, None].astype(np.float32)
    plain = detect(img, board, retry_smooth_px=())
    retried = detect(img, board)
    assert retried.n_corners == 24 and plain.n_corners < retried.n_corners
    reg = register_frame(img, board, camera, detection=retried)
    rot_err = np.degrees(np.linalg.norm(cv2.Rodrigues(reg.R @ R.T)[0]))
    assert rot_err < TOL_ROT_DEG
    assert np.linalg.norm(reg.t - t) / np.linalg.norm(t) < TOL_T_REL
