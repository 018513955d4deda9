"""Device interfaces: :class:`Camera` and :class:`LightController`.

Public methods validate and clamp their arguments, then call the ``_do_*`` hooks that a
driver implements (the python-microscope pattern). Devices are context managers and
``close()`` is idempotent. A device *has* a connection (see
:mod:`uwlab.capture.transport`); it is not one.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import DeviceDisconnectedError, DeviceTimeoutError


class Device(ABC):
    """Common life cycle: context manager, idempotent ``close()``."""

    _closed: bool = False

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Release the device; calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        self._do_close()

    def _check_open(self) -> None:
        if self._closed:
            raise DeviceDisconnectedError(f"{type(self).__name__} is closed")

    @abstractmethod
    def _do_close(self) -> None: ...


# ----------------------------------------------------------------------------- lights
@dataclass(frozen=True)
class ChannelStatus:
    """State of one light channel as read back from the controller.

    ``setpoint`` and ``level`` are fractions of full power in [0, 1]; ``level`` is what
    the output is at now (it ramps towards the setpoint, and is 0 when the channel is off
    or faulted). ``pulse_width_s`` = 0 means continuous light.
    """

    channel: int
    enabled: bool
    setpoint: float
    level: float
    temperature_c: float
    fault: str | None = None
    pulse_width_s: float = 0.0
    pulse_delay_s: float = 0.0

    @property
    def output(self) -> float:
        """Relative light output now (level, 0 when off)."""
        return self.level if self.enabled and self.fault is None else 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class ControllerStatus:
    """Every channel plus identity."""

    firmware: str
    channels: tuple[ChannelStatus, ...]
    pulse_count: int = 0

    @property
    def faults(self) -> list[str]:
        return [f"ch{c.channel}:{c.fault}" for c in self.channels if c.fault]

    def to_dict(self) -> dict[str, Any]:
        return {
            "firmware": self.firmware,
            "pulse_count": self.pulse_count,
            "faults": self.faults,
            "channels": [c.to_dict() for c in self.channels],
        }


class LightController(Device):
    """A multi-channel LED controller.

    Levels are fractions of each channel's full power; the physical radiant intensity at
    level 1 is a property of the light (rig.toml ``intensity``), not of the controller.

    Subclasses implement ``_do_identify``, ``_do_set_intensity``, ``_do_set_enabled``,
    ``_do_set_pulse``, ``_do_trigger``, ``_do_channel_status``, ``_do_clear_faults`` and
    ``_do_close``.
    """

    #: shortest and longest strobe pulse the controller accepts (s)
    min_pulse_s = 1e-6
    max_pulse_s = 1.0
    max_delay_s = 1.0

    def __init__(self) -> None:
        self._n_channels: int | None = None
        self._firmware: str | None = None

    # identity
    def _identify(self) -> tuple[str, int]:
        if self._firmware is None or self._n_channels is None:
            self._check_open()
            fw, n = self._do_identify()
            self._firmware, self._n_channels = fw, int(n)
        return self._firmware, self._n_channels

    @property
    def firmware(self) -> str:
        """Firmware identification string."""
        return self._identify()[0]

    @property
    def n_channels(self) -> int:
        return self._identify()[1]

    def _channel(self, channel: int) -> int:
        if isinstance(channel, bool) or not isinstance(channel, int | np.integer):
            raise TypeError(f"`channel` must be an int, got {channel!r}")
        n = self.n_channels
        if not 0 <= int(channel) < n:
            raise ValueError(f"`channel` must be in 0..{n - 1}, got {channel}")
        return int(channel)

    # commands
    def set_intensity(self, channel: int, level: float) -> float:
        """Set the channel's setpoint to ``level`` (fraction of full power).

        The value is clamped to [0, 1]; returns the setpoint the controller confirmed.
        The output ramps to it at the controller's ramp limit (see :meth:`wait_settled`).
        """
        ch = self._channel(channel)
        level = float(level)
        if not math.isfinite(level):
            raise ValueError(f"`level` must be finite, got {level}")
        self._check_open()
        return float(self._do_set_intensity(ch, min(max(level, 0.0), 1.0)))

    def set_enabled(self, channel: int, enabled: bool) -> None:
        """Switch a channel on or off."""
        ch = self._channel(channel)
        self._check_open()
        self._do_set_enabled(ch, bool(enabled))

    def set_pulse(
        self, channel: int, *, width_s: float, delay_s: float = 0.0
    ) -> tuple[float, float]:
        """Strobe timing for ``trigger()``: pulse width and delay after the trigger (s).

        ``width_s`` = 0 returns the channel to continuous light; other widths are clamped
        to [min_pulse_s, max_pulse_s], delays to [0, max_delay_s]. Returns the applied
        (width_s, delay_s), rounded to the controller's microsecond resolution.
        """
        ch = self._channel(channel)
        w, d = float(width_s), float(delay_s)
        if not (math.isfinite(w) and math.isfinite(d)):
            raise ValueError(f"`width_s` and `delay_s` must be finite, got {w}, {d}")
        w = 0.0 if w <= 0 else min(max(w, self.min_pulse_s), self.max_pulse_s)
        d = min(max(d, 0.0), self.max_delay_s)
        self._check_open()
        return self._do_set_pulse(ch, round(w * 1e6), round(d * 1e6))

    def trigger(self) -> int:
        """Fire one strobe pulse on every pulsed channel; returns the pulse counter.

        Not retried on a lost reply (it is not idempotent): check the counter.
        """
        self._check_open()
        return int(self._do_trigger())

    def channel_status(self, channel: int) -> ChannelStatus:
        ch = self._channel(channel)
        self._check_open()
        return self._do_channel_status(ch)

    def status(self) -> ControllerStatus:
        """Read every channel back from the controller."""
        fw, n = self._identify()
        return ControllerStatus(
            fw, tuple(self.channel_status(c) for c in range(n)), self._pulse_count()
        )

    def clear_faults(self) -> None:
        """Clear latched faults (refused with DeviceFaultError while still too hot)."""
        self._check_open()
        self._do_clear_faults()

    def wait_settled(
        self, *, timeout_s: float = 5.0, poll_s: float = 0.02, tol: float = 1e-4
    ) -> ControllerStatus:
        """Poll until every channel's level has reached its target; return the status.

        Raises
        ------
        DeviceTimeoutError
            Still ramping after ``timeout_s``.
        DeviceFaultError
            A channel reports a fault (raised by the status read of a driver that maps
            faults to errors) -- faulted channels count as settled at level 0 otherwise.
        """
        deadline = time.monotonic() + float(timeout_s)
        while True:
            st = self.status()
            pending = [
                c.channel
                for c in st.channels
                if c.fault is None and abs(c.level - (c.setpoint if c.enabled else 0.0)) > tol
            ]
            if not pending:
                return st
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(
                    f"channels {pending} still ramping after {timeout_s} s: {st.channels}"
                )
            time.sleep(poll_s)

    # hooks
    @abstractmethod
    def _do_identify(self) -> tuple[str, int]: ...

    @abstractmethod
    def _do_set_intensity(self, channel: int, level: float) -> float: ...

    @abstractmethod
    def _do_set_enabled(self, channel: int, enabled: bool) -> None: ...

    @abstractmethod
    def _do_set_pulse(self, channel: int, width_us: int, delay_us: int) -> tuple[float, float]: ...

    @abstractmethod
    def _do_trigger(self) -> int: ...

    @abstractmethod
    def _do_channel_status(self, channel: int) -> ChannelStatus: ...

    @abstractmethod
    def _do_clear_faults(self) -> None: ...

    def _pulse_count(self) -> int:
        return 0


# ----------------------------------------------------------------------------- cameras
@dataclass
class Frame:
    """One captured frame.

    ``image`` is (H, W, C) (or (H, W) for a mosaic) uint16/uint8 DN, or None when the
    camera delivers a file only; ``raw_path`` is the file as the camera delivered it
    (RAW cameras). ``metadata`` holds at least ``exposure_s`` and ``gain``.
    """

    image: NDArray[Any] | None
    metadata: dict[str, Any] = field(default_factory=dict)
    raw_path: Path | None = None


class Camera(Device):
    """A camera with exposure and gain control.

    Subclasses implement ``_do_set_exposure``, ``_do_set_gain``, ``_do_capture`` and
    ``_do_close``; they set ``exposure_range`` and ``gain_range``.
    """

    exposure_range: tuple[float, float] = (1e-6, 60.0)
    gain_range: tuple[float, float] = (1.0, 1.0)

    def __init__(self) -> None:
        self._exposure_s = 0.01
        self._gain = 1.0

    @property
    def exposure_s(self) -> float:
        """Exposure time (s) of the next capture."""
        return self._exposure_s

    @exposure_s.setter
    def exposure_s(self, value: float) -> None:
        self.set_exposure(value)

    @property
    def gain(self) -> float:
        return self._gain

    @gain.setter
    def gain(self, value: float) -> None:
        self.set_gain(value)

    def set_exposure(self, exposure_s: float) -> float:
        """Set the exposure (clamped to ``exposure_range``); returns the applied value."""
        e = float(exposure_s)
        if not (math.isfinite(e) and e > 0):
            raise ValueError(f"`exposure_s` must be finite and > 0, got {exposure_s}")
        lo, hi = self.exposure_range
        self._check_open()
        self._exposure_s = float(self._do_set_exposure(min(max(e, lo), hi)))
        return self._exposure_s

    def set_gain(self, gain: float) -> float:
        """Set the analogue gain (clamped to ``gain_range``); returns the applied value."""
        g = float(gain)
        if not (math.isfinite(g) and g > 0):
            raise ValueError(f"`gain` must be finite and > 0, got {gain}")
        lo, hi = self.gain_range
        self._check_open()
        self._gain = float(self._do_set_gain(min(max(g, lo), hi)))
        return self._gain

    def capture(self) -> Frame:
        """Expose and read one frame."""
        self._check_open()
        frame = self._do_capture()
        frame.metadata.setdefault("exposure_s", self._exposure_s)
        frame.metadata.setdefault("gain", self._gain)
        return frame

    @abstractmethod
    def _do_set_exposure(self, exposure_s: float) -> float: ...

    def _do_set_gain(self, gain: float) -> float:
        return gain

    @abstractmethod
    def _do_capture(self) -> Frame: ...
