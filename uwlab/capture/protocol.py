"""The UWLC light-controller line protocol: pure encoding and parsing, no I/O.

Every line is ASCII, ``BODY*XX`` followed by ``\\n`` (``\\r\\n`` is accepted), where
``XX`` is the XOR of all bytes of ``BODY`` as two upper-case hex digits (the NMEA 0183
checksum). A command body is ``KEYWORD[ ARG...]``; a reply body is ``OK KEYWORD[ VALUE...]``
or ``ER CODE KEYWORD MESSAGE``. The reply repeats the command keyword so that a late reply
to an earlier command is recognised and discarded instead of being taken for the answer.
The full specification is docs/reference/light-controller-protocol.md.

Examples
--------
>>> encode_command("I0", 0.5)
b'I0 0.5000*42\\n'
>>> parse_reply(b"OK I0 0.5000*66\\n", expect="I0").values
('0.5000',)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import IntEnum

from uwlab.errors import DeviceFaultError, DeviceRefusal, ProtocolError, StaleReply

__all__ = [
    "MAX_LINE",
    "TERMINATOR",
    "Command",
    "DeviceRefusal",
    "ErrorCode",
    "Reply",
    "StaleReply",
    "checksum",
    "encode_command",
    "encode_error",
    "encode_ok",
    "format_value",
    "frame",
    "is_retryable",
    "parse_command",
    "parse_reply",
    "unframe",
]

#: line terminator the driver sends (the firmware also accepts ``\r\n``)
TERMINATOR = b"\n"
#: longest line either side may send, terminator excluded
MAX_LINE = 120

_KEYWORD = re.compile(r"^[A-Z][A-Z0-9?]{0,11}$")
_TOKEN = re.compile(r"^[\x21-\x29\x2b-\x7e]+$")  # printable, no space, no '*'


class ErrorCode(IntEnum):
    """Error codes of ``ER`` replies (< 10: the command was refused; >= 10: a device fault)."""

    UNKNOWN_COMMAND = 1
    BAD_ARGUMENT = 2
    BAD_CHECKSUM = 3
    BAD_CHANNEL = 4
    OUT_OF_RANGE = 5
    OVERTEMP = 10
    INTERLOCK = 11
    DRIVER_FAULT = 12

    @property
    def is_fault(self) -> bool:
        return int(self) >= 10


def checksum(body: bytes) -> int:
    """XOR of all bytes of ``body`` (0..255)."""
    c = 0
    for b in body:
        c ^= b
    return c


def frame(body: str) -> bytes:
    """``body`` -> ``b"BODY*XX\\n"``.

    Raises
    ------
    ValueError
        If ``body`` is not printable ASCII without ``*`` or longer than :data:`MAX_LINE` - 3.
    """
    raw = body.encode("ascii")
    if not raw or len(raw) > MAX_LINE - 3 or b"*" in raw or any(b < 0x20 or b > 0x7E for b in raw):
        raise ValueError(
            f"line body must be 1..{MAX_LINE - 3} printable ASCII bytes without '*', got {raw!r}"
        )
    return raw + b"*%02X" % checksum(raw) + TERMINATOR


def unframe(line: bytes) -> str:
    """Check terminator, characters and checksum of one received line; return its body.

    Raises
    ------
    ProtocolError
        If the line is empty, too long, not ASCII, or its checksum is missing or wrong.
    """
    raw = line
    if raw.endswith(b"\n"):
        raw = raw[:-1]
    if raw.endswith(b"\r"):
        raw = raw[:-1]
    if not raw:
        raise ProtocolError(f"empty line {line!r}")
    if len(raw) > MAX_LINE:
        raise ProtocolError(f"line longer than {MAX_LINE} bytes: {line[:40]!r}...")
    if any(b < 0x20 or b > 0x7E for b in raw):
        raise ProtocolError(f"non-printable bytes in line {line!r}")
    star = raw.rfind(b"*")
    if star < 0 or len(raw) - star != 3:
        raise ProtocolError(f"no '*XX' checksum in line {line!r}")
    body, given = raw[:star], raw[star + 1 :]
    if not body:
        raise ProtocolError(f"empty body in line {line!r}")
    try:
        want = int(given, 16)
    except ValueError:
        raise ProtocolError(f"checksum {given!r} is not hex in line {line!r}") from None
    if given != given.upper() or want != checksum(body):
        raise ProtocolError(
            f"bad checksum in line {line!r}: says {given.decode()}, body gives {checksum(body):02X}"
        )
    return body.decode("ascii")


def format_value(value: object) -> str:
    """One argument as it goes on the wire (floats with 4 decimals, bools as 1/0)."""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.4f}"
    text = str(value)
    if not _TOKEN.match(text):
        raise ValueError(f"argument {text!r} must be printable ASCII without spaces or '*'")
    return text


def encode_command(keyword: str, *args: object) -> bytes:
    """Encode one command line.

    Parameters
    ----------
    keyword : str
        Upper-case command keyword, e.g. ``"I0"`` (intensity of channel 0) or ``"T?"``.
    *args
        Arguments; ints and floats are formatted by :func:`format_value`.

    Returns
    -------
    bytes
        The framed line, terminator included.
    """
    if not _KEYWORD.match(keyword):
        raise ValueError(f"`keyword` must be 1-12 upper-case letters/digits/'?', got {keyword!r}")
    return frame(" ".join([keyword, *(format_value(a) for a in args)]))


@dataclass(frozen=True)
class Command:
    """A parsed command (what the firmware receives)."""

    keyword: str
    args: tuple[str, ...]


def parse_command(line: bytes) -> Command:
    """Parse one command line (firmware side). Raises ProtocolError on any defect."""
    body = unframe(line)
    parts = body.split(" ")
    if any(p == "" for p in parts) or not _KEYWORD.match(parts[0]):
        raise ProtocolError(f"malformed command {line!r}")
    return Command(parts[0], tuple(parts[1:]))


@dataclass(frozen=True)
class Reply:
    """A parsed ``OK`` reply."""

    keyword: str
    values: tuple[str, ...]

    def floats(self, n: int | None = None) -> tuple[float, ...]:
        """The values as floats, checking there are ``n`` of them."""
        if n is not None and len(self.values) != n:
            raise ProtocolError(
                f"reply to {self.keyword} has {len(self.values)} values, "
                f"expected {n}: {self.values}"
            )
        try:
            return tuple(float(v) for v in self.values)
        except ValueError:
            raise ProtocolError(
                f"reply to {self.keyword} has a non-numeric value: {self.values}"
            ) from None


def encode_ok(keyword: str, *values: object) -> bytes:
    """Encode an ``OK`` reply (firmware side)."""
    return frame(" ".join(["OK", keyword, *(format_value(v) for v in values)]))


def encode_error(code: ErrorCode, keyword: str, message: str) -> bytes:
    """Encode an ``ER`` reply (firmware side); the message is made wire-safe."""
    safe = "".join(ch if 0x20 <= ord(ch) <= 0x7E and ch != "*" else "_" for ch in message)
    return frame(f"ER {int(code)} {keyword or '-'} {safe}"[: MAX_LINE - 3])


def parse_reply(line: bytes, *, expect: str | None = None) -> Reply:
    """Parse one reply line (driver side).

    Parameters
    ----------
    line : bytes
        The received line, with or without terminator.
    expect : str, optional
        Keyword of the command this should answer; a different keyword raises
        :class:`StaleReply` (a late answer to an earlier command).

    Returns
    -------
    Reply

    Raises
    ------
    ProtocolError
        Garbled line (checksum, characters, shape).
    StaleReply
        A well-formed reply to another command.
    DeviceRefusal
        ``ER`` with a code below 10.
    DeviceFaultError
        ``ER`` with a fault code (>= 10): over-temperature, interlock, driver fault.
    """
    body = unframe(line)
    parts = body.split(" ")
    if parts[0] == "OK":
        if len(parts) < 2 or not _KEYWORD.match(parts[1]) or any(p == "" for p in parts):
            raise ProtocolError(f"malformed OK reply {line!r}")
        if expect is not None and parts[1] != expect:
            raise StaleReply(f"reply {line!r} answers {parts[1]}, not {expect}", keyword=parts[1])
        return Reply(parts[1], tuple(parts[2:]))
    if parts[0] == "ER":
        if len(parts) < 3 or not parts[1].isdigit():
            raise ProtocolError(f"malformed ER reply {line!r}")
        code_num = int(parts[1])
        keyword = parts[2]
        message = " ".join(parts[3:])
        if expect is not None and keyword not in (expect, "-"):
            raise StaleReply(f"reply {line!r} answers {keyword}, not {expect}", keyword=keyword)
        try:
            code: ErrorCode | int = ErrorCode(code_num)
        except ValueError:
            code = code_num
        name = code.name if isinstance(code, ErrorCode) else f"code {code_num}"
        if code_num >= 10:
            raise DeviceFaultError(f"device fault {name} on {keyword}: {message}", code=code)
        raise DeviceRefusal(f"device refused {keyword}: {name}: {message}", code)
    raise ProtocolError(f"reply {line!r} starts with neither OK nor ER")


def is_retryable(exc: Exception) -> bool:
    """Whether a failed exchange is worth repeating (the commands retried are idempotent).

    True for a garbled reply (a :class:`~uwlab.errors.ProtocolError` other than a refusal)
    and for a refusal with :attr:`ErrorCode.BAD_CHECKSUM` (the device received a garbled
    command). The driver hands this predicate to the transport, which knows no error codes.
    """
    if isinstance(exc, DeviceRefusal):
        return exc.code == ErrorCode.BAD_CHECKSUM
    return isinstance(exc, ProtocolError) and not isinstance(exc, StaleReply)
