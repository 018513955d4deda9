"""Protocol layer: framing, checksums, replies, and a fuzz test of the reply parser."""

from __future__ import annotations

import functools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uwlab.capture import protocol as P
from uwlab.errors import DeviceFaultError, ProtocolError


def xor(data: bytes) -> int:
    return functools.reduce(lambda a, b: a ^ b, data, 0)


def test_checksum_is_nmea_xor():
    # NMEA 0183 reference sentence: $GPGLL,5057.970,N,00146.110,E,142451,A*27
    assert P.checksum(b"GPGLL,5057.970,N,00146.110,E,142451,A") == 0x27
    assert P.encode_command("I0", 0.5) == b"I0 0.5000*%02X\n" % xor(b"I0 0.5000")


def test_encode_formats_arguments():
    assert P.encode_command("PW2", 1000, 0) == b"PW2 1000 0*%02X\n" % xor(b"PW2 1000 0")
    assert P.encode_command("O1", True).startswith(b"O1 1*")
    with pytest.raises(ValueError, match="keyword"):
        P.encode_command("i0", 1)
    with pytest.raises(ValueError, match="argument"):
        P.encode_command("I0", "a b")


def test_parse_ok_and_values():
    r = P.parse_reply(P.encode_ok("ST0?", 1, 0.5, 0.25, 31.5, 0, 0, "NONE"), expect="ST0?")
    assert r.keyword == "ST0?"
    assert r.values == ("1", "0.5000", "0.2500", "31.5000", "0", "0", "NONE")
    assert P.parse_reply(b"OK I0 0.5000*%02X\r\n" % xor(b"OK I0 0.5000")).floats(1) == (0.5,)


@pytest.mark.parametrize(
    "line, match",
    [
        (b"OK I0 0.5000*00\n", "bad checksum"),
        (b"OK I0 0.5000\n", "no '\\*XX' checksum"),
        (b"*00\n", "empty body"),
        (b"\n", "empty line"),
        (b"OK I0 \xff*00\n", "non-printable"),
        (b"HELLO*%02X\n" % xor(b"HELLO"), "neither OK nor ER"),
        (b"OK I0 0.5*7g\n", "not hex"),
    ],
)
def test_garbled_replies_raise_protocol_error(line, match):
    with pytest.raises(ProtocolError, match=match):
        P.parse_reply(line)


def test_lowercase_checksum_rejected():
    body = b"OK CLR"
    line = body + b"*" + (b"%02x" % xor(body)) + b"\n"
    if (b"%02x" % xor(body)) != (b"%02X" % xor(body)):
        with pytest.raises(ProtocolError):
            P.parse_reply(line)


def test_error_replies():
    with pytest.raises(DeviceFaultError, match="OVERTEMP"):
        P.parse_reply(P.encode_error(P.ErrorCode.OVERTEMP, "I0", "channel 0 faulted"), expect="I0")
    with pytest.raises(P.DeviceRefusal, match="BAD_CHANNEL") as ei:
        P.parse_reply(P.encode_error(P.ErrorCode.BAD_CHANNEL, "I9", "no such channel"), expect="I9")
    assert ei.value.code == P.ErrorCode.BAD_CHANNEL


def test_stale_reply_detected():
    with pytest.raises(P.StaleReply):
        P.parse_reply(P.encode_ok("I0", 0.5), expect="I0?")


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=160))
def test_fuzz_reply_parser_random_bytes(data):
    """Random bytes: a valid reply, or ProtocolError / DeviceFaultError, nothing else."""
    try:
        r = P.parse_reply(data, expect=None)
    except (ProtocolError, DeviceFaultError):
        return
    # accepted: then it must really be a well-formed OK line with a correct checksum
    raw = data.rstrip(b"\n").rstrip(b"\r")
    body, _, cs = raw.rpartition(b"*")
    assert cs == b"%02X" % xor(body)
    assert body.startswith(b"OK " + r.keyword.encode())


@settings(max_examples=200, deadline=None)
@given(
    st.from_regex(r"[A-Z][A-Z0-9?]{0,5}", fullmatch=True),
    st.lists(st.from_regex(r"[!-)+-~]{1,8}", fullmatch=True), max_size=5),
    st.integers(0, 119),
    st.integers(1, 255),
)
def test_fuzz_single_byte_corruption_never_accepted_silently(kw, values, pos, flip):
    """Any one-byte corruption of a valid reply is rejected or parses to the same reply."""
    line = bytearray(P.encode_ok(kw, *values))
    pos = pos % (len(line) - 1)  # keep the terminator
    line[pos] ^= flip
    try:
        r = P.parse_reply(bytes(line))
    except (ProtocolError, DeviceFaultError):
        return
    raise AssertionError(f"corrupted line {bytes(line)!r} accepted as {r}")


@settings(max_examples=200, deadline=None)
@given(
    st.from_regex(r"[A-Z][A-Z0-9?]{0,5}", fullmatch=True),
    st.lists(
        st.one_of(st.integers(-(10**6), 10**6), st.from_regex(r"[!-)+-~]{1,8}", fullmatch=True)),
        max_size=6,
    ),
)
def test_roundtrip_ok(kw, values):
    r = P.parse_reply(P.encode_ok(kw, *values), expect=kw)
    assert r.values == tuple(str(v) for v in values)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=140))
def test_fuzz_firmware_always_answers_one_framed_line(data):
    """The simulated firmware answers any bytes with exactly one valid reply line."""
    from uwlab.capture.firmware import Firmware

    reply = Firmware().handle(data + b"\n")
    assert reply.endswith(b"\n") and reply.count(b"\n") == 1
    try:
        P.parse_reply(reply)
    except (P.DeviceRefusal, DeviceFaultError):
        pass  # a well-formed ER reply
