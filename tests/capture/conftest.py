"""Fixtures of the capture tests: a stand-in renderer, small plans, firmware servers."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import serial

from uwlab.capture.protocol import frame
from uwlab.scene.scene import Scene

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "fixtures" / "capture"


def standin_render(scene: Scene) -> dict[str, np.ndarray]:
    """Direct light only: Lambertian surfaces lit by point lights through Beer-Lambert water.

    L = albedo/pi * sum_l I_l rel_l cos(theta_s) / d_l^2 * exp(-c (d_l + t)) per pixel.
    Independent of uwlab.model (the tests only need a physically sensible, light-dependent
    radiance).
    """
    cam = scene.camera
    dirs = cam.rays().reshape(-1, 3)
    c = scene.water.extinction
    nc = scene.n_channels
    hit = None
    for s in scene.surfaces:
        h = s.intersect(dirs, nc)
        if hit is None:
            hit = h
        else:
            hit.merge_nearest(h)
    out = np.zeros((dirs.shape[0], nc))
    if hit is not None:
        ok = np.isfinite(hit.t)
        p = dirs[ok] * hit.t[ok, None]
        for light in scene.lights:
            v = light.position - p
            d = np.linalg.norm(v, axis=1)
            cos_s = np.clip(np.einsum("ij,ij->i", v / d[:, None], hit.normal[ok]), 0, None)
            rel = light.relative_toward(p)
            e = (light.intensity[None, :] * (rel * cos_s / d**2)[:, None]) * np.exp(
                -c[None, :] * (d + hit.t[ok])[:, None]
            )
            out[ok] += hit.albedo[ok] / np.pi * e
    total = out.reshape(cam.height, cam.width, nc).astype(np.float32)
    return {"total": total, "direct": total}


@pytest.fixture
def renderer():
    return standin_render


@pytest.fixture
def small_plan_path() -> Path:
    return FIXTURES / "session_small.toml"


@pytest.fixture
def pty_firmware() -> Iterator:
    from uwlab.capture.firmware_server import PtyServer

    server = PtyServer()
    yield server
    server.stop()


# ------------------------------------------------------------------ scripted transcripts
class Raw(bytes):
    """A transcript reply sent verbatim (no checksum, no terminator added)."""


class ScriptedPort(serial.SerialBase):
    """A pyserial port that plays a transcript: each write must be the next scripted command.

    Commands and replies are written without checksum and terminator (PyMeasure's
    ``expected_protocol`` style); the port frames them. A reply of None means "no answer"
    (the driver times out); :class:`Raw` replies go out exactly as given.
    """

    def __init__(self, exchanges):
        super().__init__()
        self.exchanges = list(exchanges)
        self.used = 0
        self._out = bytearray()
        self.is_open = True
        self.port = "scripted"

    def open(self):  # noqa: D401 - pyserial API
        self.is_open = True

    def close(self):
        self.is_open = False

    def _reconfigure_port(self, *args):
        pass

    @property
    def in_waiting(self):
        return len(self._out)

    def reset_input_buffer(self):
        self._out.clear()

    def reset_output_buffer(self):
        pass

    def flush(self):
        pass

    def write(self, data):
        from uwlab.capture.protocol import unframe

        if self.used >= len(self.exchanges):
            raise AssertionError(f"unscripted command {bytes(data)!r}")
        cmd, reply = self.exchanges[self.used]
        self.used += 1
        body = unframe(bytes(data))
        assert body == cmd.decode(), (
            f"exchange {self.used}: expected {cmd!r}, driver sent {bytes(data)!r}"
        )
        if reply is not None:
            self._out += reply if isinstance(reply, Raw) else frame(reply.decode())
        return len(data)

    def read(self, size=1):
        n = min(size, len(self._out))
        chunk = bytes(self._out[:n])
        del self._out[:n]
        if not chunk:
            time.sleep(0.001)
        return chunk


@contextlib.contextmanager
def expected_protocol(exchanges, *, timeout_s=0.05, retries=0):
    """Yield a SerialLightController on a scripted port; fail if any exchange is unused."""
    from uwlab.capture.lights import SerialLightController
    from uwlab.capture.transport import SerialTransport

    port = ScriptedPort(exchanges)
    ctl = SerialLightController(SerialTransport(port, timeout_s=timeout_s, retries=retries))
    yield ctl
    assert port.used == len(port.exchanges), (
        f"{len(port.exchanges) - port.used} scripted exchanges unused: "
        f"{port.exchanges[port.used :]}"
    )


@pytest.fixture
def transcript():
    """``transcript(exchanges, **kw)`` -> context manager of expected_protocol; ``.Raw``."""
    expected_protocol.Raw = Raw  # type: ignore[attr-defined]
    return expected_protocol
