"""Fault injection on the simulated firmware: each fault gives a bounded retry or a clear,
typed error carrying the bytes sent and received."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from uwlab.capture.firmware_server import PtyServer
from uwlab.capture.lights import SerialLightController
from uwlab.errors import DeviceDisconnectedError, DeviceTimeoutError, ProtocolError

TIMEOUT = 0.3


@pytest.fixture
def rig():
    server = PtyServer()
    ctl = SerialLightController(server.port, timeout_s=TIMEOUT, retries=2)
    assert ctl.n_channels == 4
    yield server, ctl
    ctl.close()
    server.stop()


@pytest.mark.parametrize("kind", ["drop", "garble", "delay"])
def test_single_fault_is_retried(rig, kind):
    server, ctl = rig
    server.inject(kind, delay_s=TIMEOUT * 1.5)
    t0 = time.monotonic()
    assert ctl.set_intensity(0, 0.3) == 0.3
    assert ctl.transport.n_retries == 1
    assert time.monotonic() - t0 < 3 * TIMEOUT + 2 * TIMEOUT + 0.5  # bounded
    # the delayed (stale) reply must not be taken as the answer to the next command
    assert ctl.set_intensity(0, 0.6) == 0.6
    assert ctl.channel_status(0).setpoint == 0.6


def test_persistent_drop_gives_timeout_with_bytes(rig):
    server, ctl = rig
    server.inject("drop", count=3)
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeoutError) as ei:
        ctl.set_intensity(1, 0.5)
    assert time.monotonic() - t0 < 3 * TIMEOUT + 0.3
    msg = str(ei.value)
    assert msg.count("sent b'I1 0.5000*") == 3 and "no reply b''" in msg and "3 attempts" in msg
    assert isinstance(ei.value, TimeoutError)  # also the built-in
    assert ctl.set_intensity(1, 0.5) == 0.5  # fault over: works again


def test_persistent_garble_gives_protocol_error_with_bytes(rig):
    server, ctl = rig
    server.inject("garble", count=3)
    with pytest.raises(ProtocolError) as ei:
        ctl.set_intensity(2, 0.5)
    msg = str(ei.value)
    assert "sent b'I2 0.5000*" in msg and "garbled reply b'OK #2" in msg


def test_disconnect(rig):
    server, ctl = rig
    server.inject("disconnect", after=1)
    assert ctl.set_intensity(0, 0.1) == 0.1
    with pytest.raises(DeviceDisconnectedError) as ei:
        ctl.set_intensity(0, 0.2)
    assert "sent b'I0 0.2000*" in str(ei.value)
    assert isinstance(ei.value, ConnectionError)
    assert server.disconnected.is_set()


def test_trigger_lost_reply_not_repeated(rig):
    server, ctl = rig
    n0 = ctl.trigger()
    server.inject("drop")
    with pytest.raises(DeviceTimeoutError):
        ctl.trigger()
    # the pulse fired exactly once although its reply was lost
    assert server.model.pulse_count == n0 + 1


def test_tcp_firmware_in_another_process():
    """`python -m uwlab.capture.firmware --tcp 0` prints its URL; faults via --inject."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uwlab.capture.firmware",
            "--tcp",
            "0",
            "--channels",
            "2",
            "--inject",
            "garble@2",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        url = proc.stdout.readline().strip()  # type: ignore[union-attr]
        assert url.startswith("socket://127.0.0.1:")
        with SerialLightController(url, timeout_s=0.5, retries=1) as ctl:
            assert ctl.n_channels == 2  # command 0
            assert ctl.set_intensity(1, 0.75) == 0.75  # command 1
            assert ctl.channel_status(1).setpoint == 0.75  # command 2 garbled, retried
            assert ctl.transport.n_retries == 1
    finally:
        proc.stdin.close()  # type: ignore[union-attr]
        assert proc.wait(timeout=10) == 0
