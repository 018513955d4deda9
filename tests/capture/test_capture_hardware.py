"""Real-device checks (opt-in): ``pytest -m hardware --device-port /dev/ttyUSB0 tests/capture``.

The same behaviour the conformance suite checks on the simulated firmware, on a real UWLC
controller; optionally a UVC camera with ``--device-camera 0``. Channel 0 is switched to
10 % for about a second.
"""

from __future__ import annotations

import pytest

from uwlab.capture.lights import SerialLightController

pytestmark = pytest.mark.hardware


@pytest.fixture
def controller(device_port):
    with SerialLightController(device_port, timeout_s=1.0, retries=2) as ctl:
        yield ctl
        for ch in range(ctl.n_channels):
            ctl.set_enabled(ch, False)


def test_hw_identity_and_status(controller):
    assert controller.n_channels >= 1
    st = controller.status()
    assert len(st.channels) == controller.n_channels
    for c in st.channels:
        assert 0.0 <= c.level <= 1.0 and -20.0 < c.temperature_c < 120.0


def test_hw_set_ramp_and_off(controller):
    assert controller.set_intensity(0, 0.1) == pytest.approx(0.1, abs=1e-4)
    controller.set_enabled(0, True)
    st = controller.wait_settled(timeout_s=5.0)
    assert st.channels[0].output == pytest.approx(0.1, abs=1e-3)
    controller.set_enabled(0, False)
    assert controller.wait_settled(timeout_s=5.0).channels[0].output == 0.0


def test_hw_clamps(controller):
    assert controller.set_intensity(0, 3.0) == pytest.approx(1.0)
    assert controller.set_intensity(0, -1.0) == pytest.approx(0.0)


def test_hw_camera(request):
    from uwlab.capture.cameras import OpenCVCamera

    src = request.config.getoption("--device-camera")
    if src is None:
        pytest.skip("needs --device-camera")
    with OpenCVCamera(int(src) if str(src).isdigit() else src) as cam:
        cam.set_exposure(0.01)
        f = cam.capture()
        assert f.image is not None and f.image.ndim in (2, 3)
