"""Hostile controller replies: 10 000 fuzzed replies through the real driver and transport.

Every reply is either turned into values that are finite and in range, or refused with a
typed :class:`~uwlab.errors.DeviceError` (ProtocolError for a malformed or out-of-range
reply). The framing must match docs/reference/light-controller-protocol.md exactly:
``BODY*XX`` with two upper-case hex digits, printable ASCII, no ``*`` in the body, at most
120 bytes; numbers are plain decimals (``1_0``, ``inf``, ``nan``, ``1e3``, ``+1``,
``0x10`` are not numbers on this wire).
"""

from __future__ import annotations

import math
import random
import re
import time

import pytest
import serial

from uwlab.capture import protocol as P
from uwlab.capture.lights import SerialLightController
from uwlab.capture.transport import SerialTransport
from uwlab.errors import DeviceError, DeviceFaultError, ProtocolError

# --------------------------------------------------------------------------- an oracle
# Written from the protocol page, independent of uwlab.capture.protocol.

_LINE = re.compile(rb"^([\x20-\x29\x2b-\x7e]+)\*([0-9A-F]{2})$")
_DECIMAL = re.compile(r"^-?[0-9]+(\.[0-9]+)?$")
_INTEGER = re.compile(r"^[0-9]+$")


def oracle_body(line: bytes) -> str | None:
    """The body of a well-framed line, or None."""
    raw = line[:-1] if line.endswith(b"\n") else line
    raw = raw[:-1] if raw.endswith(b"\r") else raw
    m = _LINE.match(raw)
    if m is None or len(raw) > 120:
        return None
    body, given = m.group(1), m.group(2)
    x = 0
    for b in body:
        x ^= b
    return body.decode() if b"%02X" % x == given else None


def fr(body: str) -> bytes:
    """Frame ``body`` by hand (no validation: the body may be hostile)."""
    raw = body.encode("utf-8")
    x = 0
    for b in raw:
        x ^= b
    return raw + b"*%02X\n" % x


# --------------------------------------------------------------------------- a port
class ReplyPort(serial.SerialBase):
    """A pyserial port that answers every command with the next queued raw reply."""

    def __init__(self) -> None:
        super().__init__()
        self.replies: list[bytes] = []
        self._out = bytearray()
        self.is_open = True
        self.port = "fuzz"
        self.sent: list[bytes] = []

    def open(self) -> None:
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def _reconfigure_port(self, *args: object) -> None:
        pass

    @property
    def in_waiting(self) -> int:
        return len(self._out)

    def reset_input_buffer(self) -> None:
        self._out.clear()

    def reset_output_buffer(self) -> None:
        pass

    def flush(self) -> None:
        pass

    def write(self, data: bytes) -> int:
        self.sent.append(bytes(data))
        if self.replies:
            self._out += self.replies.pop(0)
        return len(data)

    def read(self, size: int = 1) -> bytes:
        n = min(size, len(self._out))
        chunk = bytes(self._out[:n])
        del self._out[:n]
        return chunk

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        i = self._out.find(expected)
        n = len(self._out) if i < 0 else i + len(expected)
        if size is not None:
            n = min(n, size)
        chunk = bytes(self._out[:n])
        del self._out[:n]
        return chunk


def controller(n_channels: int = 4) -> tuple[SerialLightController, ReplyPort]:
    port = ReplyPort()
    ctl = SerialLightController(SerialTransport(port, timeout_s=0.001, retries=0))
    ctl._firmware, ctl._n_channels = "UWLC-TEST", n_channels  # identified already
    return ctl, port


# --------------------------------------------------------------------------- the fuzzer
GOOD_NUMBERS = ("0", "1", "0.5000", "1.0000", "0.0000", "25.50", "12", "1000", "0.9999")
HOSTILE_NUMBERS = (
    "inf", "-inf", "Infinity", "nan", "NaN", "-nan", "1_0", "1e3", "1E-2", "1e400", "+1",
    "0x10", "1.", ".5", "--1", "-0", "9" * 400, "1e308", "-1", "2", "1.5", "1000001",
    "-0.0001", "1.00001", "300", "-300", "00", "07", "", "one", "1,5", "0b1", "١",
)  # fmt: skip
FAULTS = ("NONE", "OVERTEMP", "INTERLOCK", "none", "", "1", "NONE NONE")

OPS = ("identify", "intensity", "enable", "pulse", "trigger", "status", "temps", "clear")


def _num(rng: random.Random) -> str:
    return rng.choice(GOOD_NUMBERS if rng.random() < 0.5 else HOSTILE_NUMBERS)


def make_reply(rng: random.Random, op: str, n: int) -> str:
    """A reply body for ``op``: mostly the right keyword and shape with hostile values."""
    kw = {
        "identify": "ID?",
        "intensity": "I1",
        "enable": "O1",
        "pulse": "PW1",
        "trigger": "TRIG",
        "status": "ST1?",
        "temps": "T?",
        "clear": "CLR",
    }[op]
    r = rng.random()
    if r < 0.08:
        code = rng.choice(("1", "2", "3", "4", "5", "10", "11", "12", "99", "1_0", "010", "x"))
        return f"ER {code} {kw} something went wrong"
    if r < 0.12:
        return rng.choice(("OK", "OK  " + kw, "ER", "HELLO", f"OK {kw.lower()}", f"OK {kw}  1"))
    if op == "identify":
        count = rng.choice(("4", "1", "16", "0", "1000000", "-1", "4.0", "1_0", "inf", "04"))
        name = rng.choice(("UWLC", "UWLC", "uwlc", "XYZ"))
        return f"OK {kw} {name} FW-1.0 {count}"
    if op == "intensity":
        return f"OK {kw} {rng.choice(('0.5000', '0.5000', _num(rng)))}"
    if op == "enable":
        return f"OK {kw} {rng.choice(('1', '1', _num(rng)))}"
    if op == "pulse":
        return f"OK {kw} {rng.choice(('100', _num(rng)))} {rng.choice(('0', _num(rng)))}"
    if op == "trigger":
        return f"OK {kw} {_num(rng)}"
    if op == "status":
        k = rng.choice((7, 7, 7, 6, 8))
        vals = [rng.choice(("0", "1", _num(rng))), _num(rng), _num(rng), _num(rng)]
        vals += [rng.choice(("0", "100", _num(rng))), rng.choice(("0", _num(rng)))]
        vals.append(rng.choice(FAULTS))
        return " ".join([f"OK {kw}", *vals[:k], *(["NONE"] * (k - 7))]).rstrip()
    if op == "temps":
        k = rng.choice((n, n, n - 1, n + 1))
        return " ".join([f"OK {kw}", *(_num(rng) for _ in range(max(k, 0)))])
    return f"OK {kw}" + rng.choice(("", "", " 1"))


def mangle_frame(rng: random.Random, body: str) -> bytes:
    """Frame ``body``: mostly correctly, sometimes with a checksum or body the spec forbids."""
    r = rng.random()
    if r < 0.85:
        return fr(body)
    line = fr(body)[:-1]
    cs = line[-2:]
    choice = rng.randrange(9)
    if choice == 0:  # one hex digit too few / many
        return line[:-1] + b"\n"
    if choice == 1:
        return line + b"0\n"
    if choice == 2:  # lower-case hex
        return line[:-2] + cs.lower() + b"\n"
    if choice == 3:  # a sign or a space or an underscore standing in for a digit
        x = int(cs, 16)
        alt = rng.choice((b"+%X" % x, b" %X" % x, b"%X_" % x, b"0x")) if x < 16 else b"_" + cs[1:]
        return line[:-2] + alt + b"\n"
    if choice == 4:  # '*' inside the body, correct XOR over all of it
        i = rng.randrange(len(body) + 1)
        return fr(body[:i] + "*" + body[i:])
    if choice == 5:  # non-ASCII / control
        i = rng.randrange(len(body) + 1)
        return fr(body[:i] + rng.choice(("\x00", "\x7f", "\xe9", "\t")) + body[i:])
    if choice == 6:
        return fr(body + " " + "9" * 130)  # too long
    if choice == 7:
        return line + b"\r\n"  # CRLF is allowed
    return b"*" + cs + b"\n"  # empty body


def run_op(ctl: SerialLightController, op: str) -> object:
    if op == "identify":
        ctl._firmware = ctl._n_channels = None
        return ctl._identify()
    if op == "intensity":
        return ctl.set_intensity(1, 0.5)
    if op == "enable":
        return ctl.set_enabled(1, True)
    if op == "pulse":
        return ctl.set_pulse(1, width_s=100e-6, delay_s=0.0)
    if op == "trigger":
        return ctl.trigger()
    if op == "status":
        return ctl.channel_status(1)
    if op == "temps":
        return ctl.temperatures()
    return ctl.clear_faults()


#: range each accepted value must lie in (from the protocol page and the driver's limits)
def check_result(op: str, result: object, n: int, body: str) -> None:
    values = body.split(" ")[2:]
    if op == "identify":
        fw, count = result  # type: ignore[misc]
        assert isinstance(count, int) and 1 <= count <= 64, (body, result)
        assert _INTEGER.match(values[2]) and not values[2].startswith("0"), body
    elif op == "intensity":
        assert isinstance(result, float) and 0.0 <= result <= 1.0, (body, result)
    elif op == "pulse":
        w, d = result  # type: ignore[misc]
        assert 0.0 <= w <= 1.0 and 0.0 <= d <= 1.0, (body, result)
        assert all(_INTEGER.match(v) for v in values), body
    elif op == "trigger":
        assert isinstance(result, int) and result >= 0, (body, result)
        assert _INTEGER.match(values[0]), body
    elif op == "status":
        s = result
        for x in (s.setpoint, s.level):  # type: ignore[attr-defined]
            assert math.isfinite(x) and 0.0 <= x <= 1.0, (body, s)
        assert math.isfinite(s.temperature_c) and -50 <= s.temperature_c <= 250, (body, s)  # type: ignore[attr-defined]
        assert values[0] in ("0", "1"), body
        assert s.fault is None or re.fullmatch(r"[A-Z][A-Z_]*", s.fault), (body, s)  # type: ignore[attr-defined]
        assert all(_DECIMAL.match(v) for v in values[:6]), body
    elif op == "temps":
        assert isinstance(result, list) and len(result) == n, (body, result)
        assert all(math.isfinite(t) and -50 <= t <= 250 for t in result), (body, result)
        assert all(_DECIMAL.match(v) for v in values), body


def fuzz(n_replies: int, seed: int) -> dict[str, int]:
    rng = random.Random(seed)
    ctl, port = controller()
    counts = {"accepted": 0, "refused": 0}
    for _ in range(n_replies):
        op = rng.choice(OPS)
        body = make_reply(rng, op, 4)
        line = mangle_frame(rng, body)
        port.replies = [line]
        try:
            result = run_op(ctl, op)
        except DeviceError as exc:
            counts["refused"] += 1
            counts[type(exc).__name__] = counts.get(type(exc).__name__, 0) + 1
            continue
        except Exception as exc:  # the thing this test exists to catch
            raise AssertionError(
                f"{op}: reply {line!r} raised untyped {type(exc).__name__}: {exc}"
            ) from exc
        finally:
            identity = (ctl._firmware, ctl._n_channels)
            ctl._firmware, ctl._n_channels = "UWLC-TEST", 4  # for the next operation
        # accepted: the line must be well framed per the page, and the values in range
        got = oracle_body(line)
        assert got is not None, f"{op}: badly framed reply {line!r} accepted as {result!r}"
        check_result(op, result if op != "identify" else identity, 4, got)
        counts["accepted"] += 1
    return counts


def test_fuzz_10000_replies_typed_errors_or_valid_values() -> None:
    t0 = time.perf_counter()
    counts = fuzz(10_000, seed=13)
    elapsed = time.perf_counter() - t0
    assert counts["accepted"] + counts["refused"] == 10_000
    # the fuzzer reaches both sides (it is not all garbage, nor all valid)
    assert counts["accepted"] > 1000 and counts["refused"] > 3000, counts
    assert counts.get("ProtocolError", 0) + counts.get("DeviceRefusal", 0) > 2000, counts
    assert elapsed < 20.0, f"{elapsed:.1f} s"


# --------------------------------------------------------------------------- framing
def test_framing_matches_the_page_exactly() -> None:
    """unframe accepts a line iff the page's grammar does (10 000 lines, valid and mangled)."""
    rng = random.Random(7)
    n_ok = 0
    for _ in range(10_000):
        body = make_reply(rng, rng.choice(OPS), 4)
        line = mangle_frame(rng, body)
        want = oracle_body(line)
        try:
            got: str | None = P.unframe(line)
        except ProtocolError:
            got = None
        assert got == want, f"{line!r}: unframe gives {got!r}, the page {want!r}"
        n_ok += got is not None
    assert 5000 < n_ok < 9800


@pytest.mark.parametrize(
    "line",
    [
        b"OK TRIG 1*+1\n",  # sign instead of a hex digit
        b"OK TRIG 1* 1\n",
        b"OK TRIG 1*1\n",
        b"OK TRIG 1*123\n",
        b"OK TRIG 1_0*" + b"%02X" % (P.checksum(b"OK TRIG 1_0") ^ 0) + b"\n",
        b"OK T*RIG 1*" + b"%02X" % P.checksum(b"OK T*RIG 1") + b"\n",
    ],
)
def test_named_framing_cases(line: bytes) -> None:
    ctl, port = controller()
    port.replies = [line]
    with pytest.raises(ProtocolError):
        ctl.trigger()


# --------------------------------------------------------------------------- named values
@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "1_0", "1e3", "1e400", "9" * 100, "-1"])
def test_trigger_reply_values(value: str) -> None:
    ctl, port = controller()
    port.replies = [fr(f"OK TRIG {value}")]
    with pytest.raises(ProtocolError):
        ctl.trigger()


def test_trigger_underscore_is_not_ten() -> None:
    ctl, port = controller()
    port.replies = [fr("OK TRIG 10")]
    assert ctl.trigger() == 10
    port.replies = [fr("OK TRIG 1_0")]
    with pytest.raises(ProtocolError, match="1_0"):
        ctl.trigger()


@pytest.mark.parametrize("count", ["0", "1000000", "65", "-1", "4.0", "04", "1_0"])
def test_identify_channel_count_in_range(count: str) -> None:
    ctl, port = controller()
    ctl._firmware = ctl._n_channels = None
    port.replies = [fr(f"OK ID? UWLC FW-1 {count}")]
    with pytest.raises(ProtocolError):
        ctl._identify()


@pytest.mark.parametrize(
    "field",
    [(1, "nan"), (2, "inf"), (3, "nan"), (3, "inf"), (3, "-inf"), (1, "1.5"), (4, "-5"), (0, "2")],
)
def test_status_non_finite_or_out_of_range(field: tuple[int, str]) -> None:
    i, value = field
    vals = ["1", "0.5000", "0.5000", "25.00", "0", "0", "NONE"]
    vals[i] = value
    ctl, port = controller()
    port.replies = [fr("OK ST1? " + " ".join(vals))]
    with pytest.raises(ProtocolError):
        ctl.channel_status(1)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e999", "1_0"])
def test_temperatures_non_finite(value: str) -> None:
    ctl, port = controller()
    port.replies = [fr(f"OK T? 25.00 {value} 25.00 25.00")]
    with pytest.raises(ProtocolError):
        ctl.temperatures()


def test_wait_settled_refuses_nan_levels() -> None:
    """A NaN level used to count as settled (every comparison with NaN is False)."""
    ctl, port = controller(n_channels=1)
    port.replies = [fr("OK ST0? 1 0.5000 nan 25.00 0 0 NONE")]
    with pytest.raises(ProtocolError):
        ctl.wait_settled(timeout_s=0.05)


def test_er_code_must_be_plain_decimal() -> None:
    ctl, port = controller()
    for code in ("1_0", "+1", "x", "99999999999999999999"):
        port.replies = [fr(f"ER {code} TRIG oops")]
        with pytest.raises(ProtocolError) as info:
            ctl.trigger()
        assert not isinstance(info.value, DeviceFaultError), code


def test_firmware_refuses_underscore_and_nonfinite_arguments() -> None:
    """The simulated firmware reads numbers by the same grammar (refuses, never applies)."""
    from uwlab.capture.firmware import Firmware

    fw = Firmware()
    for cmd in ("I0 nan", "I0 inf", "I0 1_0", "PW0 1_0 0", "R0 1e3", "I0 +0.5"):
        reply = fw.handle(fr(cmd))
        with pytest.raises(P.DeviceRefusal):
            P.parse_reply(reply)
    assert fw.model.channels[0].setpoint == 0.0
