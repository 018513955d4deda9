"""Cameras: the Camera ABC contract, OpenCVCamera on cv2.VideoCapture, RawFolderCamera,
and the SimulatedCamera reading its light levels through the serial driver."""

from __future__ import annotations

import shutil
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwlab.capture.cameras import OpenCVCamera, RawFolderCamera, SimulatedCamera, TargetPose
from uwlab.capture.firmware_server import PtyServer
from uwlab.capture.lights import SerialLightController
from uwlab.capture.plan import load_plan
from uwlab.errors import DeviceDisconnectedError, DeviceTimeoutError

ROOT = Path(__file__).resolve().parents[2]
DNG = ROOT / "fixtures" / "raw" / "rggb16_gradient.dng"


def _sequence(tmp_path: Path, n: int = 3) -> tuple[str, list[np.ndarray]]:
    rng = np.random.default_rng(0)
    frames = []
    for i in range(n):
        rgb = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
        cv2.imwrite(str(tmp_path / f"img_{i:03d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        frames.append(rgb)
    return str(tmp_path / "img_%03d.png"), frames


def test_opencv_camera_on_image_sequence(tmp_path):
    pattern, frames = _sequence(tmp_path)
    with OpenCVCamera(pattern) as cam:
        assert cam.set_exposure(0.02) == 0.02
        assert cam.set_exposure(1e-9) == cam.exposure_range[0]  # clamped
        for want in frames:
            f = cam.capture()
            assert f.image.dtype == np.uint8 and f.image.shape == (12, 16, 3)
            assert np.array_equal(f.image, want)  # RGB order, lossless
            assert f.metadata["exposure_s"] == cam.exposure_range[0]
        with pytest.raises(DeviceTimeoutError):
            cam.capture()  # the sequence is exhausted: no frame
    cam.close()  # idempotent
    with pytest.raises(DeviceDisconnectedError):
        cam.capture()


def test_opencv_camera_missing_source():
    with pytest.raises(DeviceDisconnectedError, match="cannot open"):
        OpenCVCamera("/nonexistent/video_%03d.png")


def test_camera_validation(tmp_path):
    pattern, _ = _sequence(tmp_path, 1)
    with OpenCVCamera(pattern) as cam:
        for bad in (0.0, -1.0, float("nan")):
            with pytest.raises(ValueError, match="exposure_s"):
                cam.set_exposure(bad)
        with pytest.raises(ValueError, match="gain"):
            cam.set_gain(0)


def _expected_gradient(h: int, w: int) -> np.ndarray:
    """Closed formula of fixtures/raw/rggb16_gradient.dng (see fixtures/raw/make_fixtures.py)."""
    i, j = np.mgrid[0:h, 0:w]
    c = np.where((i % 2 == 0) & (j % 2 == 0), 0, np.where((i % 2 == 1) & (j % 2 == 1), 2, 1))
    a = np.array([260, 130, 90])[c]
    b = np.array([40, 25, 10])[c]
    return np.clip(512 + np.round(a * (j + 0.5) + b * (i + 0.5) - 200), 0, 16383)


def test_raw_folder_camera_picks_up_new_file(tmp_path):
    watch = tmp_path / "tether"
    watch.mkdir()
    shutil.copy(DNG, watch / "old.dng")  # present before: ignored
    cam = RawFolderCamera(watch, timeout_s=5.0, settle_s=0.1)

    def tether():
        time.sleep(0.3)
        shutil.copy(DNG, watch / "IMG_0001.dng")

    t = threading.Thread(target=tether)
    t.start()
    f = cam.capture()
    t.join()
    assert f.raw_path == watch / "IMG_0001.dng"
    assert f.image.ndim == 2
    assert np.array_equal(f.image.astype(np.int64), _expected_gradient(*f.image.shape))
    assert f.metadata["source_file"] == "IMG_0001.dng"
    cam.timeout_s = 0.3
    with pytest.raises(DeviceTimeoutError, match="no new RAW file"):
        cam.capture()
    cam.close()
    cam.close()


def test_simulated_camera_reads_lights_through_driver(small_plan_path, renderer):
    """Radiance scales with the level the firmware reports; DN follow the sensor model."""
    plan = load_plan(small_plan_path)
    with PtyServer() as fw, SerialLightController(fw.port) as lights:
        cam = SimulatedCamera(
            plan.rig,
            plan.water,
            lights=lights,
            channels=plan.channels,
            board=plan.board,
            renderer=renderer,
            noise=False,
        )
        cam.set_target(TargetPose((0, 0, 0), (-0.14, -0.10, 0.6)))
        for ch in (0, 1):
            lights.set_intensity(ch, 1.0)
            lights.set_enabled(ch, True)
        lights.wait_settled()
        cam.set_exposure(0.002)
        full = cam.capture()
        l_full = cam.last_radiance.copy()
        lights.set_intensity(1, 0.0)  # through the firmware: starboard off, port at half
        lights.set_intensity(0, 0.5)
        lights.wait_settled()
        half = cam.capture()
        l_half = cam.last_radiance.copy()
        # same, computed directly: render the rig lights scaled by hand
        scene = cam.scene({"port": 0.5, "starboard": 0.0})
        np.testing.assert_allclose(l_half, renderer(scene)["total"], rtol=1e-6)
        assert half.metadata["light_outputs"] == {"port": 0.5, "starboard": 0.0}
        assert full.metadata["light_outputs"] == {"port": 1.0, "starboard": 1.0}
        assert l_half.sum() < 0.5 * l_full.sum()
        # noise-free DN = round(black + gain_e * k * L * t), clipped
        s = plan.rig.sensor
        want = np.clip(np.round(s.black_level + s.gain_e * s.k * l_full * 0.002), 0, s.white_level)
        np.testing.assert_array_equal(full.image, want.astype(np.uint16))
        assert full.image.dtype == np.uint16


def test_simulated_board_pose_matches_charuco_estimate(renderer):
    """The board drawn at a pose is found by ChArUco + solvePnP at that pose (convention check)."""
    from uwlab.calibrate.charuco import detect, match_points
    from uwlab.capture.lights import SimulatedLightController
    from uwlab.optics.water import Water
    from uwlab.scene import load_rig
    from uwlab.scene.board_file import load_board
    from uwlab.scene.camera import Camera
    from uwlab.scene.scene import Rig

    base = load_rig(ROOT / "calib" / "examples" / "tank" / "rig.toml")
    cam_model = Camera(320, 240, 300.0, 300.0, 159.5, 119.5)
    rig = Rig(cam_model, base.lights, base.sensor)
    water = Water([0.05, 0.05, 0.05], [0.02, 0.02, 0.02])
    board = load_board(ROOT / "calib" / "boards" / "charuco_7x5.toml")
    pose = TargetPose((0.25, -0.3, 0.05), (-0.12, -0.1, 0.75))
    with SimulatedLightController() as lights:
        for ch in (0, 1):
            lights.set_intensity(ch, 1.0)
            lights.set_enabled(ch, True)
        lights.wait_settled()
        cam = SimulatedCamera(
            rig,
            water,
            lights=lights,
            channels={"port": 0, "starboard": 1},
            board=board,
            renderer=renderer,
            rng=0,
        )
        cam.set_target(pose)
        cam.set_exposure(0.002)
        frame = cam.capture()
    det = detect(frame.image, board)
    assert det.n_corners >= 8
    obj, img = match_points(det, board)
    ok, rvec, tvec = cv2.solvePnP(obj, img, cam_model.K, np.zeros(5))
    assert ok
    np.testing.assert_allclose(tvec.ravel(), pose.tvec, atol=0.01)  # m
    np.testing.assert_allclose(rvec.ravel(), pose.rvec, atol=0.03)  # rad
