"""Simulated UWLC light-controller firmware: the controller's physics and its protocol state.

:class:`ControllerModel` is the physics (per-channel setpoint, ramp-limited output level,
LED temperature with a first-order thermal model, latched over-temperature fault, strobe
timing); :class:`Firmware` answers protocol lines with it (no I/O). The servers that put it
on a pseudo-terminal or a TCP port, with injectable faults, are
:mod:`uwlab.capture.firmware_server`.

Run ``python -m uwlab.capture.firmware --tcp 0`` to serve on a free port of 127.0.0.1
(the URL is printed on the first stdout line) for a driver in another process.
"""

from __future__ import annotations

import math
import re
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from uwlab.capture.protocol import (
    Command,
    ErrorCode,
    encode_error,
    encode_ok,
    parse_command,
)
from uwlab.errors import ProtocolError

FIRMWARE_VERSION = "UWLC-SIM-1.0"

_CHANNEL_CMD = re.compile(r"^(I|O|PW|R|ST)(\d{1,2})(\?)?$")


@dataclass
class ChannelState:
    setpoint: float = 0.0
    level: float = 0.0
    enabled: bool = False
    temperature_c: float = 20.0
    fault: str | None = None
    ramp_per_s: float = 5.0
    pulse_width_us: int = 0
    pulse_delay_us: int = 0


@dataclass
class ControllerModel:
    """Physics of an n-channel LED controller.

    Output level ramps towards its target (setpoint when on, else 0) at ``ramp_per_s``
    (fraction of full power per second). LED temperature follows
    dT/dt = (T_ambient + rise_k * level - T) / tau_s; above ``overtemp_c`` the channel
    latches an OVERTEMP fault and its output drops to 0 at once; ``clear_faults`` works
    once T < ``reset_c``.

    Parameters
    ----------
    n_channels : int
    clock : callable
        Returns the time in seconds (``time.monotonic`` by default; tests pass a fake).
    """

    n_channels: int = 4
    clock: Callable[[], float] = time.monotonic
    ambient_c: float = 20.0
    rise_k: float = 35.0
    tau_s: float = 20.0
    overtemp_c: float = 70.0
    reset_c: float = 60.0
    channels: list[ChannelState] = field(default_factory=list)
    pulse_count: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.n_channels <= 16:
            raise ValueError(f"`n_channels` must be 1..16, got {self.n_channels}")
        if not self.channels:
            self.channels = [
                ChannelState(temperature_c=self.ambient_c) for _ in range(self.n_channels)
            ]
        self._t = self.clock()
        self.lock = threading.RLock()

    def advance(self) -> None:
        """Integrate ramps and temperatures up to the clock's now."""
        now = self.clock()
        dt = now - self._t
        self._t = now
        if dt <= 0:
            return
        n = min(max(1, math.ceil(dt / 0.02)), 2000)
        h = dt / n
        for ch in self.channels:
            for _ in range(n):
                target = ch.setpoint if (ch.enabled and ch.fault is None) else 0.0
                before = ch.level
                step = ch.ramp_per_s * h
                if abs(target - ch.level) <= step:
                    ch.level = target
                else:
                    ch.level += math.copysign(step, target - ch.level)
                mid = 0.5 * (before + ch.level)
                t_inf = self.ambient_c + self.rise_k * mid
                ch.temperature_c = t_inf + (ch.temperature_c - t_inf) * math.exp(-h / self.tau_s)
                if ch.fault is None and ch.temperature_c > self.overtemp_c:
                    ch.fault = "OVERTEMP"
                    ch.level = 0.0

    def heat(self, channel: int, temperature_c: float) -> None:
        """Force a channel's temperature (fault injection: failed cooling)."""
        with self.lock:
            self.advance()
            self.channels[channel].temperature_c = float(temperature_c)
            self.advance_fault_check()

    def advance_fault_check(self) -> None:
        for ch in self.channels:
            if ch.fault is None and ch.temperature_c > self.overtemp_c:
                ch.fault = "OVERTEMP"
                ch.level = 0.0

    def clear_faults(self) -> bool:
        """Clear latched faults; False (nothing cleared) while a faulted channel is hot."""
        self.advance()
        if any(ch.fault and ch.temperature_c >= self.reset_c for ch in self.channels):
            return False
        for ch in self.channels:
            ch.fault = None
        return True


class Firmware:
    """Answers protocol lines from a :class:`ControllerModel` (no I/O)."""

    def __init__(self, model: ControllerModel | None = None):
        self.model = model or ControllerModel()
        #: the last exchanges (command line, reply line), for diagnostics
        self.log: deque[tuple[bytes, bytes]] = deque(maxlen=1000)

    def handle(self, line: bytes) -> bytes:
        """One command line in, one reply line out (terminators included)."""
        try:
            cmd = parse_command(line)
        except ProtocolError as exc:
            code = ErrorCode.BAD_CHECKSUM if "checksum" in str(exc) else ErrorCode.BAD_ARGUMENT
            reply = encode_error(code, "-", str(exc).split(" in line")[0][:60])
            self.log.append((line, reply))
            return reply
        with self.model.lock:
            self.model.advance()
            try:
                reply = self._dispatch(cmd)
            except _Refuse as r:
                reply = encode_error(r.code, cmd.keyword, r.message)
        self.log.append((line, reply))
        return reply

    # ------------------------------------------------------------------------------
    def _dispatch(self, cmd: Command) -> bytes:
        m = self.model
        kw, args = cmd.keyword, cmd.args
        if kw == "ID?":
            _nargs(args, 0)
            return encode_ok(kw, "UWLC", FIRMWARE_VERSION, m.n_channels)
        if kw == "T?":
            _nargs(args, 0)
            return encode_ok(kw, *(round(c.temperature_c, 2) for c in m.channels))
        if kw == "TRIG":
            _nargs(args, 0)
            m.pulse_count += 1
            return encode_ok(kw, m.pulse_count)
        if kw == "CLR":
            _nargs(args, 0)
            if not m.clear_faults():
                hot = [i for i, c in enumerate(m.channels) if c.fault]
                raise _Refuse(ErrorCode.OVERTEMP, f"still hot, channels {hot}")
            return encode_ok(kw)
        mt = _CHANNEL_CMD.match(kw)
        if not mt:
            raise _Refuse(ErrorCode.UNKNOWN_COMMAND, f"unknown command {kw}")
        what, idx, query = mt.group(1), int(mt.group(2)), bool(mt.group(3))
        if idx >= m.n_channels:
            raise _Refuse(ErrorCode.BAD_CHANNEL, f"channel {idx} not in 0..{m.n_channels - 1}")
        ch = m.channels[idx]
        if what == "ST":
            if not query:
                raise _Refuse(ErrorCode.UNKNOWN_COMMAND, "ST is a query: ST<n>?")
            _nargs(args, 0)
            return encode_ok(
                kw,
                int(ch.enabled),
                ch.setpoint,
                ch.level,
                round(ch.temperature_c, 2),
                ch.pulse_width_us,
                ch.pulse_delay_us,
                ch.fault or "NONE",
            )
        if what == "I":
            if query:
                _nargs(args, 0)
                return encode_ok(kw, ch.setpoint, ch.level)
            value = _float(args, 0.0, 1.0)
            if ch.fault:
                raise _Refuse(ErrorCode.OVERTEMP, f"channel {idx} faulted ({ch.fault}); send CLR")
            ch.setpoint = round(value, 4)
            return encode_ok(kw, ch.setpoint)
        if what == "O":
            if query:
                _nargs(args, 0)
                return encode_ok(kw, int(ch.enabled))
            _nargs(args, 1)
            if args[0] not in ("0", "1"):
                raise _Refuse(ErrorCode.BAD_ARGUMENT, f"expected 0 or 1, got {args[0]}")
            on = args[0] == "1"
            if on and ch.fault:
                raise _Refuse(ErrorCode.OVERTEMP, f"channel {idx} faulted ({ch.fault}); send CLR")
            ch.enabled = on
            return encode_ok(kw, int(on))
        if what == "R":
            if query:
                _nargs(args, 0)
                return encode_ok(kw, ch.ramp_per_s)
            ch.ramp_per_s = round(_float(args, 0.01, 1000.0), 4)
            return encode_ok(kw, ch.ramp_per_s)
        # PW: pulse width and delay in microseconds
        if query:
            _nargs(args, 0)
            return encode_ok(kw, ch.pulse_width_us, ch.pulse_delay_us)
        _nargs(args, 2)
        try:
            w, d = int(args[0]), int(args[1])
        except ValueError:
            raise _Refuse(ErrorCode.BAD_ARGUMENT, f"expected integers, got {args}") from None
        if not (0 <= w <= 1_000_000 and 0 <= d <= 1_000_000):
            raise _Refuse(
                ErrorCode.OUT_OF_RANGE, f"width and delay must be 0..1000000 us, got {w} {d}"
            )
        ch.pulse_width_us, ch.pulse_delay_us = w, d
        return encode_ok(kw, w, d)


class _Refuse(Exception):
    def __init__(self, code: ErrorCode, message: str):
        self.code = code
        self.message = message


def _nargs(args: tuple[str, ...], n: int) -> None:
    if len(args) != n:
        raise _Refuse(ErrorCode.BAD_ARGUMENT, f"expected {n} arguments, got {len(args)}")


def _float(args: tuple[str, ...], lo: float, hi: float) -> float:
    _nargs(args, 1)
    try:
        v = float(args[0])
    except ValueError:
        raise _Refuse(ErrorCode.BAD_ARGUMENT, f"not a number: {args[0]}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise _Refuse(ErrorCode.OUT_OF_RANGE, f"{args[0]} not in [{lo:g}, {hi:g}]")
    return v


if __name__ == "__main__":  # ``python -m uwlab.capture.firmware``: the servers' entry point
    from uwlab.capture.firmware_server import main

    sys.exit(main())
