"""Serving the simulated firmware over a pseudo-terminal or TCP, with injectable faults.

:class:`PtyServer` and :class:`TcpServer` serve a :class:`~uwlab.capture.firmware.Firmware`
from a thread on a real tty path or a ``socket://`` URL; :meth:`~PtyServer.inject` applies
faults (drop a reply, garble it, delay it, disconnect).

Run ``python -m uwlab.capture.firmware --tcp 0`` (:func:`main`) to serve on a free port of
127.0.0.1 (the URL is printed on the first stdout line) for a driver in another process.
"""

from __future__ import annotations

import argparse
import os
import re
import select
import socket
import sys
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from typing import Self

from uwlab.capture.firmware import ControllerModel, Firmware
from uwlab.capture.protocol import MAX_LINE

__all__ = ["FAULT_KINDS", "PtyServer", "TcpServer", "garble", "main"]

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


def _serve_until_signal() -> None:
    import signal
    import threading

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    while not stop.wait(0.5):
        pass


def main(argv: list[str] | None = None) -> int:
    """``python -m uwlab.capture.firmware --tcp PORT``: serve until stdin closes or SIGTERM.

    With ``--daemon`` stdin is ignored: it serves until SIGTERM/SIGINT (for a start in
    the background, ``... --daemon &``); ``--url-file`` writes the address to a file.
    """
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
    p.add_argument(
        "--daemon",
        action="store_true",
        help="ignore stdin; serve until SIGTERM or Ctrl-C (start in the background with &)",
    )
    p.add_argument("--url-file", metavar="PATH", help="also write the address to PATH")
    args = p.parse_args(argv)
    fw = Firmware(ControllerModel(n_channels=args.channels))
    server: _Server = TcpServer(fw, port=args.tcp) if args.tcp is not None else PtyServer(fw)
    for spec in args.inject:
        m = re.fullmatch(r"(\w+)@(\d+)(?:x(\d+))?", spec)
        if not m:
            p.error(f"--inject: bad spec {spec!r}")
        server.inject(m.group(1), after=int(m.group(2)), count=int(m.group(3) or 1))
    address = server.url if isinstance(server, TcpServer) else server.port  # type: ignore[attr-defined]
    print(address, flush=True)
    if args.url_file:
        from uwlab.io.atomic import write_text_atomic

        write_text_atomic(args.url_file, f"{address}\n")
    try:
        if args.daemon:
            _serve_until_signal()
        else:
            sys.stdin.read()  # serve until the parent closes our stdin
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
