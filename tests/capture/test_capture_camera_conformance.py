"""One conformance suite for the Camera ABC, run against every implementation:
the physically based simulator, the RAW-folder camera (a tethering tool stood in for by a
trigger that drops a DNG into the folder) and the OpenCV camera (cv2.VideoCapture on an
image sequence, standing in for a UVC device).

The contract is the one :mod:`uwlab.capture.devices` documents: context manager and
idempotent ``close()``; ``set_exposure``/``set_gain`` validate, clamp to the camera's
range and return the applied value, which the properties read back; ``capture()`` gives a
:class:`Frame` of uint8/uint16 DN whose metadata records the exposure and gain; a closed
camera refuses everything with :class:`DeviceDisconnectedError`, but bad arguments are
rejected before the device is looked at.
"""

from __future__ import annotations

import itertools
import json
import math
import shutil
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwlab.capture.cameras import OpenCVCamera, RawFolderCamera, SimulatedCamera
from uwlab.capture.devices import Camera, Frame
from uwlab.capture.lights import SimulatedLightController
from uwlab.capture.plan import load_plan
from uwlab.errors import DeviceDisconnectedError
from uwlab.io.jsonsafe import dumps

ROOT = Path(__file__).resolve().parents[2]
DNG = ROOT / "fixtures" / "raw" / "rggb16_gradient.dng"
N_SEQUENCE = 12  # frames of the OpenCV stand-in sequence (more than any test captures)


def _simulated(tmp_path: Path, small_plan_path: Path, renderer) -> Camera:
    plan = load_plan(small_plan_path)
    lights = SimulatedLightController()
    return SimulatedCamera(
        plan.rig, plan.water, lights=lights, channels=plan.channels, renderer=renderer, rng=0
    )


def _raw_folder(tmp_path: Path, small_plan_path: Path, renderer) -> Camera:
    watch = tmp_path / "tether"
    watch.mkdir()
    counter = itertools.count(1)

    def trigger() -> None:  # what gphoto2 --capture-image would do: a new file appears
        shutil.copy(DNG, watch / f"IMG_{next(counter):04d}.dng")

    return RawFolderCamera(watch, timeout_s=5.0, poll_s=0.01, settle_s=0.02, trigger=trigger)


def _opencv(tmp_path: Path, small_plan_path: Path, renderer) -> Camera:
    rng = np.random.default_rng(0)
    for i in range(N_SEQUENCE):
        cv2.imwrite(str(tmp_path / f"img_{i:03d}.png"), rng.integers(0, 256, (12, 16, 3), np.uint8))
    return OpenCVCamera(str(tmp_path / "img_%03d.png"))


MAKERS = {"simulated": _simulated, "raw-folder": _raw_folder, "opencv": _opencv}


@pytest.fixture(params=sorted(MAKERS))
def camera(request, tmp_path, small_plan_path, renderer) -> Iterator[Camera]:
    cam = MAKERS[request.param](tmp_path, small_plan_path, renderer)
    yield cam
    cam.close()


def _inside(lo: float, hi: float) -> float:
    """A value strictly inside [lo, hi] (geometric mean), away from either end."""
    return math.sqrt(lo * hi)


class TestCameraConformance:
    def test_context_manager_returns_itself_and_closes(self, camera):
        assert not camera.closed
        with camera as cam:
            assert cam is camera
        assert camera.closed
        camera.close()  # idempotent
        assert camera.closed

    def test_exposure_round_trip_and_clamp(self, camera):
        lo, hi = camera.exposure_range
        assert 0 < lo < hi
        want = _inside(lo, hi)
        assert camera.set_exposure(want) == pytest.approx(want, rel=1e-12)
        assert camera.exposure_s == pytest.approx(want, rel=1e-12)
        assert camera.set_exposure(lo / 10) == lo
        assert camera.exposure_s == lo
        assert camera.set_exposure(hi * 10) == hi
        camera.exposure_s = want  # the property setter goes through set_exposure
        assert camera.exposure_s == pytest.approx(want, rel=1e-12)

    def test_gain_round_trip_and_clamp(self, camera):
        lo, hi = camera.gain_range
        assert 0 < lo <= hi
        want = _inside(lo, hi)
        assert camera.set_gain(want) == pytest.approx(want, rel=1e-12)
        assert camera.gain == pytest.approx(want, rel=1e-12)
        assert camera.set_gain(lo / 10) == lo
        assert camera.set_gain(hi * 10) == hi
        camera.gain = want
        assert camera.gain == pytest.approx(want, rel=1e-12)

    @pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
    def test_invalid_settings_are_refused_and_change_nothing(self, camera, bad):
        exposure, gain = camera.exposure_s, camera.gain
        with pytest.raises(ValueError, match="exposure_s"):
            camera.set_exposure(bad)
        with pytest.raises(ValueError, match="gain"):
            camera.set_gain(bad)
        assert (camera.exposure_s, camera.gain) == (exposure, gain)

    def test_frame_shape_dtype_and_metadata(self, camera):
        lo, hi = camera.exposure_range
        exposure = camera.set_exposure(_inside(lo, min(hi, 1.0)))
        gain = camera.set_gain(_inside(*camera.gain_range))
        frames = [camera.capture(), camera.capture()]
        for f in frames:
            assert isinstance(f, Frame)
            assert f.image is not None or f.raw_path is not None
            if f.raw_path is not None:
                assert Path(f.raw_path).is_file()
            img = np.asarray(f.image)
            assert img.dtype in (np.uint8, np.uint16)
            assert img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3, 4))
            assert min(img.shape[:2]) > 0
            assert f.metadata["exposure_s"] == exposure
            assert f.metadata["gain"] == gain
            assert all(isinstance(k, str) for k in f.metadata)
            # what the session store writes: strict JSON, the settings recoverable
            back = json.loads(dumps(f.metadata))
            assert (back["exposure_s"], back["gain"]) == (exposure, gain)
        a, b = (np.asarray(f.image) for f in frames)
        assert (a.shape, a.dtype) == (b.shape, b.dtype)  # one camera, one frame format

    def test_closed_camera_refuses_everything(self, camera):
        exposure = camera.exposure_s
        camera.close()
        for call in (
            camera.capture,
            lambda: camera.set_exposure(exposure),
            lambda: camera.set_gain(camera.gain_range[0]),
        ):
            with pytest.raises(DeviceDisconnectedError, match="closed"):
                call()
        assert camera.exposure_s == exposure  # still readable
        # arguments are validated before the device is looked at
        with pytest.raises(ValueError, match="exposure_s"):
            camera.set_exposure(-1.0)
