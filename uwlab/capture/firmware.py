"""Simulated UWLC light-controller firmware, served over a pseudo-terminal or TCP.

:class:`ControllerModel` is the physics (per-channel setpoint, ramp-limited output level,
LED temperature with a first-order thermal model, latched over-temperature fault, strobe
timing); :class:`Firmware` answers protocol lines with it; :class:`PtyServer` and
:class:`TcpServer` serve it from a thread on a real tty path or a ``socket://`` URL, with
injectable faults (drop a reply, garble it, delay it, disconnect).

Run ``python -m uwlab.capture.firmware --tcp 0`` to serve on a free port of 127.0.0.1
(the URL is printed on the first stdout line) for a driver in another process.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import select
import socket
import sys
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Self

from uwlab.capture.protocol import (
    MAX_LINE,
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


# ------------------------------------------------------------------------------ faults
FAULT_KINDS = ("drop", "garble", "delay", "disconnect")


@dataclass
class _Fault:
    kind: str
    after: int
    count: int
    delay_s: float


class _FaultInjector:
    def __init__(self) -> None:
        self._faults: list[_Fault] = []
        self._lock = threading.Lock()
        self.n_commands = 0

    def add(self, kind: str, *, after: int, count: int, delay_s: float) -> None:
        if kind not in FAULT_KINDS:
            raise ValueError(f"`kind` must be one of {FAULT_KINDS}, got {kind!r}")
        if after < 0 or count < 1:
            raise ValueError(f"need `after` >= 0 and `count` >= 1, got {after}, {count}")
        with self._lock:
            self._faults.append(_Fault(kind, self.n_commands + after, count, delay_s))

    def next(self) -> _Fault | None:
        """The fault that applies to the command just received (if any)."""
        with self._lock:
            i = self.n_commands
            self.n_commands += 1
            for f in self._faults:
                if f.after <= i and f.count > 0:
                    f.count -= 1
                    return f
            return None


def garble(reply: bytes) -> bytes:
    """Corrupt a reply so that its checksum fails (keeps the terminator)."""
    body = bytearray(reply.rstrip(b"\r\n"))
    if len(body) > 4:
        body[3] = ord("#") if body[3] != ord("#") else ord("%")
    return bytes(body) + b"\n"


class _Server:
    """Common line loop with fault injection; subclasses provide the byte pipe."""

    def __init__(self, firmware: Firmware | None = None):
        self.firmware = firmware or Firmware()
        self.faults = _FaultInjector()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.disconnected = threading.Event()

    @property
    def model(self) -> ControllerModel:
        return self.firmware.model

    def inject(self, kind: str, *, after: int = 0, count: int = 1, delay_s: float = 1.0) -> None:
        """Apply a fault to ``count`` commands, starting ``after`` commands from now.

        Kinds: ``drop`` (process the command, send no reply), ``garble`` (reply with a
        corrupted byte), ``delay`` (reply after ``delay_s``), ``disconnect`` (hang up
        without replying; the server stops serving).
        """
        self.faults.add(kind, after=after, count=count, delay_s=delay_s)

    def _serve_lines(self, recv: Callable[[], bytes | None], send: Callable[[bytes], None]) -> bool:
        """Serve one connection; returns False when a disconnect fault hung up."""
        buf = b""
        while not self._stop.is_set():
            data = recv()
            if data is None:
                continue  # poll timeout
            if data == b"":
                return True  # peer closed
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                reply = self.firmware.handle(line + b"\n")
                fault = self.faults.next()
                if fault is None:
                    send(reply)
                elif fault.kind == "drop":
                    pass
                elif fault.kind == "garble":
                    send(garble(reply))
                elif fault.kind == "delay":
                    time.sleep(fault.delay_s)
                    send(reply)
                elif fault.kind == "disconnect":
                    self.disconnected.set()
                    return False
            if len(buf) > 4 * MAX_LINE:  # line noise without terminators
                buf = b""
        return True

    def stop(self) -> None:
        """Stop serving and release the pipe; safe to call twice."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._release()

    def _release(self) -> None: ...

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class PtyServer(_Server):
    """Serves the firmware on a pseudo-terminal; the driver opens :attr:`port` (a tty path).

    Examples
    --------
    >>> with PtyServer() as fw:  # doctest: +SKIP
    ...     lights = SerialLightController(fw.port)
    """

    def __init__(self, firmware: Firmware | None = None):
        super().__init__(firmware)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="uwlc-pty", daemon=True)
        self._thread.start()

    def _recv(self) -> bytes | None:
        r, _, _ = select.select([self._master], [], [], 0.05)
        if not r:
            return None
        try:
            return os.read(self._master, 1024) or None
        except OSError:
            return None  # no slave open right now (EIO); keep polling

    def _send(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except OSError:
            pass

    def _run(self) -> None:
        self._serve_lines(self._recv, self._send)
        if self.disconnected.is_set():
            self._release()

    def _release(self) -> None:
        if not self._closed:
            self._closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass


class TcpServer(_Server):
    """Serves the firmware on ``socket://127.0.0.1:PORT`` (:attr:`url`), one client at a time."""

    def __init__(self, firmware: Firmware | None = None, *, port: int = 0):
        super().__init__(firmware)
        self._sock = socket.create_server(("127.0.0.1", port))
        self._sock.settimeout(0.1)
        self.port = self._sock.getsockname()[1]
        self.url = f"socket://127.0.0.1:{self.port}"
        self._thread = threading.Thread(target=self._run, name="uwlc-tcp", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.settimeout(0.05)

            def recv(conn: socket.socket = conn) -> bytes | None:
                try:
                    return conn.recv(1024)
                except TimeoutError:
                    return None
                except OSError:
                    return b""

            def send(data: bytes, conn: socket.socket = conn) -> None:
                try:
                    conn.sendall(data)
                except OSError:
                    pass

            with conn:
                alive = self._serve_lines(recv, send)
            if not alive:
                self._sock.close()
                return

    def _release(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass


def main(argv: list[str] | None = None) -> int:
    """``python -m uwlab.capture.firmware --tcp PORT``: serve until stdin closes or SIGTERM."""
    p = argparse.ArgumentParser(
        prog="python -m uwlab.capture.firmware", description=__doc__.splitlines()[0]
    )
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument(
        "--tcp", type=int, metavar="PORT", help="serve on 127.0.0.1:PORT (0 = any free port)"
    )
    g.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal")
    p.add_argument("--channels", type=int, default=4)
    p.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="KIND@N[xCOUNT]",
        help="fault on the N-th command (0-based): drop, garble, delay, disconnect; "
        "e.g. garble@3x2",
    )
    args = p.parse_args(argv)
    fw = Firmware(ControllerModel(n_channels=args.channels))
    server: _Server = TcpServer(fw, port=args.tcp) if args.tcp is not None else PtyServer(fw)
    for spec in args.inject:
        m = re.fullmatch(r"(\w+)@(\d+)(?:x(\d+))?", spec)
        if not m:
            p.error(f"--inject: bad spec {spec!r}")
        server.inject(m.group(1), after=int(m.group(2)), count=int(m.group(3) or 1))
    print(server.url if isinstance(server, TcpServer) else server.port, flush=True)  # type: ignore[attr-defined]
    try:
        sys.stdin.read()  # serve until the parent closes our stdin
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
