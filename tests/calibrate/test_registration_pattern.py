"""Board pose from the whole board pattern, on frames uwlab did not render (issue 9 item 3).

fixtures/reftrace_sessions/ff-7x5 (make_sessions.py there): the d1.5 board, 1.47 m away in
turbid Fournier-Forand water, rendered by the independent path tracer ../shared/reftrace.
Its squares are 9 px wide, its marker bits 1.2 px: no ChArUco corner interpolates, and in
the frame with every scattering order (``all_orders``) no marker decodes either. The pose
must come from the pattern (:mod:`uwlab.calibrate.board_align`), and agree with the pose
the scene was rendered at (plan.json, the truth). Sensor noise (model.md's sensor model)
is drawn here, as in test_water_fit_reftrace.py.

fixtures/reftrace_sessions/hg-9x6/d2.1_all_orders.npz: the 2.1 m frame of hg-9x6 (2.14 m,
5x5 bits 0.86 px wide), every order, 8 spp (the run in d2.1_all_orders_run.json; not in
frames.npz, whose frame lists the water fit's tests count).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwlab.calibrate.charuco import detect
from uwlab.calibrate.fit_frames import FrameInput, prepare_frames
from uwlab.calibrate.pose import BoardNotFoundError, estimate_pose
from uwlab.scene import load_rig
from uwlab.scene.board_file import load_board

ROOT = Path(__file__).resolve().parents[2] / "fixtures" / "reftrace_sessions"

#: pose tolerances for a 0.35 m board at 1.47 m (measured 0.44-0.60 deg, 4.4-6.7 mm over
#: noise seeds 1-3, 11, both renderings; the error lies along the depth-tilt direction a
#: small far board leaves loose)
TOL_ROT_DEG = 1.0
TOL_T_MM = 10.0
#: board points at the found pose within this of where the true pose puts them (measured
#: at most 0.15 px)
TOL_REPROJ_PX = 0.3


def session_frames(name: str, data: str, seed: int):
    """rig, board, [(frame name, DN image, plan entry)] with sensor noise of ``seed``."""
    d = ROOT / name
    rig = load_rig(d / "rig.toml")
    board = load_board(d / "board.toml")
    names_key, rad_key = ("names", "single") if data == "single" else ("all_names", "all_orders")
    with np.load(d / "frames.npz") as z:
        rad = z[rad_key].astype(np.float64)
        names = [str(n) for n in z[names_key]]
    plan = {e["name"]: e for e in json.loads((d / "plan.json").read_text())["frames"]}
    s = rig.sensor
    gen = np.random.default_rng(seed)
    out = []
    for n, r in zip(names, rad, strict=True):
        lam = np.asarray(s.k)[None, None] * r * plan[n]["exposure_s"]
        dn = s.black_level + s.gain_e * gen.poisson(lam) + gen.normal(0, s.read_noise_dn, lam.shape)
        out.append((n, np.clip(np.round(dn), 0, s.white_level), plan[n]))
    return rig, board, out


#: the 2.14 m hg-9x6 frame (measured 0.67-0.76 deg, 5.5-6.2 mm, 0.15 px over noise seeds
#: 1-2, single and every order)
TOL_ROT_DEG_FAR = 1.5
TOL_T_MM_FAR = 12.0


def pose_errors(pose, entry, board, camera) -> tuple[float, float, float]:
    """Rotation [deg], translation [mm] and largest image displacement [px] of board points
    against the true pose of the plan."""
    R_true = cv2.Rodrigues(np.asarray(entry["rvec"], np.float64))[0]
    t_true = np.asarray(entry["tvec"], np.float64)
    rot = float(np.degrees(np.linalg.norm(cv2.Rodrigues(pose.R @ R_true.T)[0])))
    dt = float(np.linalg.norm(pose.t - t_true) * 1e3)
    w, h = board.size_m
    gx, gy = np.meshgrid(np.linspace(0, w, 15), np.linspace(0, h, 11))
    obj = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    K, dist = camera.K, np.asarray(camera.dist, np.float64)
    a, _ = cv2.projectPoints(obj, pose.rvec, pose.t, K, dist)
    b, _ = cv2.projectPoints(obj, np.asarray(entry["rvec"], np.float64), t_true, K, dist)
    return rot, dt, float(np.max(np.linalg.norm(a - b, axis=-1)))


@pytest.mark.parametrize(("data", "seed"), [("all", 1), ("single", 2)])
def test_far_board_in_turbid_water_registers_from_its_pattern(data: str, seed: int) -> None:
    rig, board, frames = session_frames("ff-7x5", data, seed)
    _, img, entry = next(f for f in frames if f[0] == "d1.5")
    det = detect(img, board, name="d1.5")
    assert det.n_corners < 6  # the ChArUco rung cannot give this pose
    pose = estimate_pose(det, board, rig.camera, image=img)
    assert pose.source == "pattern"
    rot, dt, px = pose_errors(pose, entry, board, rig.camera)
    assert rot < TOL_ROT_DEG and dt < TOL_T_MM and px < TOL_REPROJ_PX, (rot, dt, px)
    assert pose.bits_ncc > 0.7 and pose.bits_ncc_turned < 0.3, pose.describe()
    assert "board pattern" in pose.describe()


def test_all_orders_frame_decodes_no_marker() -> None:
    """Why the pattern is needed: with every order, the d1.5 frame gives the ChArUco
    detector nothing (all its retries included)."""
    rig, board, frames = session_frames("ff-7x5", "all", 1)
    _, img, _ = next(f for f in frames if f[0] == "d1.5")
    det = detect(img, board)
    assert det.n_corners == 0 and det.n_markers == 0
    with pytest.raises(BoardNotFoundError, match="board not found"):
        estimate_pose(det, board, rig.camera)  # without the image: no pattern rung


@pytest.mark.parametrize("data", ["all", "single"])
def test_open_water_stays_board_not_found(data: str) -> None:
    rig, board, frames = session_frames("ff-7x5", data, 3)
    _, img, _ = next(f for f in frames if f[0] == "open-water")
    with pytest.raises(BoardNotFoundError) as err:
        estimate_pose(detect(img, board), board, rig.camera, image=img)
    msg = str(err.value)
    assert "board not found" in msg and "\n" not in msg


def test_pattern_of_another_board_is_rejected() -> None:
    """A wrong pose is worse than a skipped frame: the same geometry with another marker
    dictionary fits the outline and the chessboard, but not the bits."""
    rig, board, frames = session_frames("ff-7x5", "all", 1)
    _, img, _ = next(f for f in frames if f[0] == "d1.5")
    other = dataclasses.replace(board, dictionary="DICT_5X5_50")
    with pytest.raises(BoardNotFoundError, match="does not explain the markers' bits"):
        estimate_pose(detect(img, other), other, rig.camera, image=img)


def test_every_frame_of_the_all_orders_session_says_what_it_contributed() -> None:
    rig, board, frames = session_frames("ff-7x5", "all", 5)
    inputs = [
        FrameInput(
            n,
            img,
            e["exposure_s"],
            rig.sensor.gain_e,
            list(rig.lights),
            open_water="rvec" not in e,
        )
        for n, img, e in frames
    ]
    lines: list[str] = []
    fdata, skipped, _ = prepare_frames(inputs, board, rig.camera, rig.sensor, progress=lines.append)
    assert not skipped, skipped
    assert [f.name for f in fdata] == ["d0.5", "d0.8", "d1.1", "d1.5", "open-water"]
    by_name = {ln.split(":")[0]: ln for ln in lines}
    assert "ChArUco corners" in by_name["d0.5"]
    assert "board pattern" in by_name["d1.5"] and "board and" in by_name["d1.5"]
    assert "open water" in by_name["open-water"]
    d15 = next(f for f in fdata if f.name == "d1.5")
    assert d15.pose_note.startswith("pose from the board pattern")
    assert d15.registration.n_samples > 0
    R_true = cv2.Rodrigues(np.asarray(frames[3][2]["rvec"], np.float64))[0]
    rot = np.degrees(np.linalg.norm(cv2.Rodrigues(d15.registration.R @ R_true.T)[0]))
    dt = np.linalg.norm(d15.registration.t - frames[3][2]["tvec"]) * 1e3
    assert rot < TOL_ROT_DEG and dt < TOL_T_MM, (rot, dt)


def test_board_beyond_2m_registers_from_its_pattern() -> None:
    d = ROOT / "hg-9x6"
    rig = load_rig(d / "rig.toml")
    board = load_board(d / "board.toml")
    entry = next(
        e for e in json.loads((d / "plan.json").read_text())["frames"] if e["name"] == "d2.1"
    )
    with np.load(d / "d2.1_all_orders.npz") as z:
        rad = z["all_orders"][0].astype(np.float64)
    s = rig.sensor
    gen = np.random.default_rng(1)
    lam = np.asarray(s.k)[None, None] * rad * entry["exposure_s"]
    dn = s.black_level + s.gain_e * gen.poisson(lam) + gen.normal(0, s.read_noise_dn, lam.shape)
    img = np.clip(np.round(dn), 0, s.white_level)
    det = detect(img, board, name="d2.1")
    assert det.n_corners < 6
    pose = estimate_pose(det, board, rig.camera, image=img)
    assert pose.source == "pattern"
    rot, dt, px = pose_errors(pose, entry, board, rig.camera)
    assert rot < TOL_ROT_DEG_FAR and dt < TOL_T_MM_FAR and px < TOL_REPROJ_PX, (rot, dt, px)
