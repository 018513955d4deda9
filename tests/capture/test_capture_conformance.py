"""One conformance suite for LightController, run against every implementation:
the real serial driver on the simulated firmware (pty and TCP) and the behavioural simulator.
"""

from __future__ import annotations

import time

import pytest

from uwlab.capture.firmware import ControllerModel, Firmware
from uwlab.capture.firmware_server import PtyServer, TcpServer
from uwlab.capture.lights import SerialLightController, SimulatedLightController
from uwlab.errors import DeviceDisconnectedError, DeviceFaultError

RAMP = 5.0  # default ramp limit of the model, fraction of full power per second


@pytest.fixture(params=["serial-pty", "serial-tcp", "simulator"])
def controller(request):
    model = ControllerModel(n_channels=3)
    if request.param == "simulator":
        ctl = SimulatedLightController(model)
        yield ctl, model
        ctl.close()
        return
    server = (PtyServer if request.param == "serial-pty" else TcpServer)(Firmware(model))
    port = server.port if request.param == "serial-pty" else server.url
    ctl = SerialLightController(port, timeout_s=0.5)
    yield ctl, model
    ctl.close()
    server.stop()


def test_identity(controller):
    ctl, model = controller
    assert ctl.n_channels == 3
    assert ctl.firmware.startswith("UWLC-SIM")


def test_set_clamps_and_confirms(controller):
    ctl, _ = controller
    assert ctl.set_intensity(0, 0.25) == 0.25
    assert ctl.set_intensity(1, 2.0) == 1.0
    assert ctl.set_intensity(2, -1.0) == 0.0
    assert ctl.set_intensity(0, 0.123456) == pytest.approx(0.1235, abs=1e-9)  # 4-decimal resolution
    st = ctl.status()
    assert [c.setpoint for c in st.channels] == [0.1235, 1.0, 0.0]
    with pytest.raises(ValueError, match="channel"):
        ctl.set_intensity(3, 0.5)
    with pytest.raises(ValueError, match="level"):
        ctl.set_intensity(0, float("inf"))


def test_ramp_limit(controller):
    """Output ramps at <= RAMP per second: 0 -> 1 takes >= 1/RAMP s, then settles at 1."""
    ctl, _ = controller
    ctl.set_intensity(0, 1.0)
    t0 = time.monotonic()
    ctl.set_enabled(0, True)
    mid = ctl.channel_status(0)
    assert 0.0 <= mid.level < 1.0
    st = ctl.wait_settled(timeout_s=2.0)
    elapsed = time.monotonic() - t0
    assert st.channels[0].level == 1.0 and st.channels[0].output == 1.0
    assert elapsed >= 1.0 / RAMP * 0.9
    assert elapsed < 1.0 / RAMP + 1.5  # generous: shared CI machines stall


def test_off_means_no_output(controller):
    ctl, _ = controller
    ctl.set_intensity(1, 0.6)
    ctl.set_enabled(1, True)
    ctl.wait_settled(timeout_s=2)
    ctl.set_enabled(1, False)
    st = ctl.wait_settled(timeout_s=2)
    c = st.channels[1]
    assert (c.enabled, c.setpoint, c.level, c.output) == (False, 0.6, 0.0, 0.0)


def test_temperature_rises_with_power(controller):
    ctl, model = controller
    ctl.set_intensity(0, 1.0)
    a0 = time.monotonic()
    t_start = ctl.temperatures()
    a1 = time.monotonic()
    ctl.set_enabled(0, True)
    time.sleep(0.5)
    b0 = time.monotonic()
    t_end = ctl.temperatures()
    b1 = time.monotonic()
    # first-order model, t << tau: dT ~ rise_k * (t_on - ramp_time / 2) / tau, with t_on
    # between the inner and the outer bracket of the two reads (temperatures have 0.01 K steps)
    lo = model.rise_k * (b0 - a1 - 0.5 / RAMP) / model.tau_s * 0.97 - 0.011
    hi = model.rise_k * (b1 - a0) / model.tau_s * 1.03 + 0.011
    assert lo <= t_end[0] - t_start[0] <= hi
    assert t_end[0] - t_start[0] > 0.5  # it does heat up
    assert t_end[2] == pytest.approx(t_start[2], abs=0.011)  # channel that stayed off


def test_overtemp_fault_latches_and_clears(controller):
    ctl, model = controller
    ctl.set_intensity(2, 0.5)
    ctl.set_enabled(2, True)
    ctl.wait_settled(timeout_s=2)
    model.heat(2, model.overtemp_c + 5)  # cooling failed
    st = ctl.channel_status(2)
    assert st.fault == "OVERTEMP" and st.output == 0.0 and st.level == 0.0
    assert ctl.status().faults == ["ch2:OVERTEMP"]
    with pytest.raises(DeviceFaultError, match="OVERTEMP"):
        ctl.set_intensity(2, 0.4)
    with pytest.raises(DeviceFaultError):
        ctl.clear_faults()  # still hot
    model.heat(2, model.reset_c - 10)
    ctl.clear_faults()
    assert ctl.channel_status(2).fault is None
    assert ctl.set_intensity(2, 0.4) == 0.4


def test_pulse_and_trigger(controller):
    ctl, _ = controller
    assert ctl.set_pulse(0, width_s=2.5e-4, delay_s=1e-5) == pytest.approx((2.5e-4, 1e-5))
    assert ctl.set_pulse(0, width_s=1e-9) == pytest.approx((1e-6, 0.0))  # clamped to the minimum
    assert ctl.channel_status(0).pulse_width_s == pytest.approx(1e-6)
    n1 = ctl.trigger()
    assert ctl.trigger() == n1 + 1


def test_close_idempotent_and_context_manager(controller):
    ctl, _ = controller
    with ctl as c:
        assert c.set_intensity(0, 0.1) == 0.1
    assert ctl.closed
    ctl.close()
    with pytest.raises(DeviceDisconnectedError):
        ctl.set_intensity(0, 0.2)
