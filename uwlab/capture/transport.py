"""Line transport over pyserial: terminators, timeouts, bounded retries, a lock.

The transport knows nothing about what the lines mean; it sends one framed command,
reads lines until one answers it, and hands that line to a parser supplied by the driver.
Timeouts are retried; a parse error is retried when the driver's ``retry_if`` predicate
says so (the driver knows the protocol's error codes, the transport does not, and the
commands the driver retries are idempotent). Every error message carries the bytes sent
and received.
"""

from __future__ import annotations

import threading
import time

try:
    from termios import error as _TermiosError
except ImportError:  # pragma: no cover - not POSIX
    _TermiosError = OSError  # type: ignore[misc,assignment]
from collections.abc import Callable
from typing import TypeVar

import serial

from uwlab.capture.protocol import TERMINATOR
from uwlab.errors import (
    DeviceDisconnectedError,
    DeviceError,
    DeviceRefusal,
    DeviceTimeoutError,
    ProtocolError,
    StaleReply,
)

T = TypeVar("T")


def retry_garbled(exc: Exception) -> bool:
    """Default ``retry_if``: retry a garbled reply (a ProtocolError that is not a refusal)."""
    return isinstance(exc, ProtocolError) and not isinstance(exc, DeviceRefusal | StaleReply)


class SerialTransport:
    """Owns a pyserial port; one command/reply exchange at a time.

    Parameters
    ----------
    port : str or serial.SerialBase
        A device path (``/dev/ttyUSB0``, a pty path), a pyserial URL (``socket://host:port``,
        ``loop://``) or an already open ``serial.SerialBase`` (not closed by ``close()``
        unless ``own=True``).
    baudrate : int
        Ignored by sockets and ptys.
    timeout_s : float
        Time to wait for a complete reply line (s).
    retries : int
        Extra attempts after a timeout or garbled reply (0 = none).
    own : bool, optional
        Whether ``close()`` closes a passed-in port (default: only ports it opened).
    """

    def __init__(
        self,
        port: str | serial.SerialBase,
        *,
        baudrate: int = 115200,
        timeout_s: float = 0.5,
        retries: int = 2,
        own: bool | None = None,
    ):
        if not (timeout_s > 0):
            raise ValueError(f"`timeout_s` must be > 0, got {timeout_s}")
        if int(retries) < 0:
            raise ValueError(f"`retries` must be >= 0, got {retries}")
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self._lock = threading.Lock()
        if isinstance(port, serial.SerialBase):
            self._serial = port
            self._own = bool(own)
            self.name = str(port.port or port)
        else:
            try:
                self._serial = serial.serial_for_url(
                    port, baudrate=baudrate, timeout=self.timeout_s
                )
            except (serial.SerialException, OSError, ValueError) as exc:
                raise DeviceDisconnectedError(f"cannot open {port!r}: {exc}") from exc
            self._own = True if own is None else own
            self.name = str(port)
        self._serial.timeout = self.timeout_s
        #: exchanges done and extra attempts used (for diagnostics and tests)
        self.n_exchanges = 0
        self.n_retries = 0

    @property
    def closed(self) -> bool:
        return not self._serial.is_open

    def close(self) -> None:
        """Close the port if this transport owns it; safe to call twice."""
        with self._lock:
            if self._own and self._serial.is_open:
                self._serial.close()

    # -- one exchange ------------------------------------------------------------------
    def _readline(self, deadline: float) -> bytes:
        buf = bytearray()
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return bytes(buf)
            self._serial.timeout = remaining
            chunk = self._serial.read_until(TERMINATOR, 256)
            buf += chunk
            if buf.endswith(TERMINATOR) or len(buf) > 256:
                return bytes(buf)

    def exchange(
        self,
        line: bytes,
        parse: Callable[[bytes], T],
        *,
        retry: bool = True,
        retry_if: Callable[[Exception], bool] = retry_garbled,
    ) -> T:
        """Send ``line`` and return ``parse(reply_line)``.

        ``parse`` raises :class:`~uwlab.errors.StaleReply` for replies to other commands
        (they are skipped) or any other error: retried when ``retry_if(error)`` is true,
        passed on with the bytes sent and received added to its message otherwise.

        Parameters
        ----------
        line : bytes
            The framed command, terminator included.
        parse : callable
            ``parse(received_line) -> T``.
        retry : bool
            False: one attempt only (commands that are not idempotent).
        retry_if : callable, optional
            ``retry_if(error) -> bool`` for an error ``parse`` raised; the driver hands
            the protocol's rule (default: :func:`retry_garbled`).

        Raises
        ------
        DeviceTimeoutError
            No complete reply within ``timeout_s`` on every attempt.
        ProtocolError
            Retryable replies on every attempt.
        DeviceDisconnectedError
            The port is closed or went away.
        Exception
            What ``parse`` raised, when ``retry_if`` declines it (e.g. DeviceFaultError).
        """
        attempts = 1 + (self.retries if retry else 0)
        log: list[str] = []
        last: DeviceError | None = None
        with self._lock:
            self.n_exchanges += 1
            for attempt in range(attempts):
                if attempt:
                    self.n_retries += 1
                if not self._serial.is_open:
                    raise DeviceDisconnectedError(f"{self.name}: port is closed; sent {line!r}")
                try:
                    self._serial.reset_input_buffer()  # late replies to earlier commands
                    self._serial.write(line)
                    self._serial.flush()
                    deadline = time.monotonic() + self.timeout_s
                    while True:
                        received = self._readline(deadline)
                        if not received.endswith(TERMINATOR):
                            what = "no reply" if not received else "incomplete reply"
                            log.append(
                                f"sent {line!r}, {what} {received!r} in {self.timeout_s:g} s"
                            )
                            last = DeviceTimeoutError(f"{self.name}: " + "; ".join(log))
                            break
                        try:
                            return parse(received)
                        except StaleReply:
                            log.append(f"skipped stale reply {received!r}")
                            continue
                        except Exception as exc:
                            if not retry_if(exc):
                                if isinstance(exc, DeviceError):
                                    # the same error (type, attributes such as ``code``),
                                    # its message completed with the bytes
                                    exc.args = (
                                        f"{self.name}: {exc}; sent {line!r}, received {received!r}",
                                    )
                                raise exc from None
                            log.append(f"sent {line!r}, garbled reply {received!r} ({exc})")
                            last = ProtocolError(f"{self.name}: " + "; ".join(log))
                            break
                except (serial.SerialException, OSError, _TermiosError) as exc:
                    got = "; ".join(log)
                    raise DeviceDisconnectedError(
                        f"{self.name}: connection lost ({exc}); sent {line!r}"
                        + (f"; {got}" if got else "")
                    ) from exc
        assert last is not None
        if attempts > 1:
            raise type(last)(f"{last} (gave up after {attempts} attempts)")
        raise last
