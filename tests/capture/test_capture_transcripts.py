"""Scripted transcripts of the serial driver (every scripted exchange must be used)."""

from __future__ import annotations

import pytest

from uwlab.capture.protocol import ErrorCode, encode_command, parse_reply
from uwlab.errors import (
    DeviceFaultError,
    DeviceRefusal,
    DeviceTimeoutError,
    ProtocolError,
)

ID = (b"ID?", b"OK ID? UWLC TEST-2.1 2")


def test_identify(transcript):
    with transcript([ID]) as ctl:
        assert ctl.firmware == "TEST-2.1"
        assert ctl.n_channels == 2  # cached: no second exchange


def test_set_intensity_clamps_before_sending(transcript):
    with transcript(
        [
            ID,
            (b"I0 0.5000", b"OK I0 0.5000"),
            (b"I1 1.0000", b"OK I1 1.0000"),
            (b"I1 0.0000", b"OK I1 0.0000"),
            (b"O1 1", b"OK O1 1"),
        ]
    ) as ctl:
        assert ctl.set_intensity(0, 0.5) == 0.5
        assert ctl.set_intensity(1, 1.7) == 1.0
        assert ctl.set_intensity(1, -3) == 0.0
        ctl.set_enabled(1, True)


def test_validation_happens_before_any_io(transcript):
    with transcript([ID]) as ctl:
        with pytest.raises(ValueError, match="`channel` must be in 0..1"):
            ctl.set_intensity(2, 0.5)
        with pytest.raises(ValueError, match="`level` must be finite"):
            ctl.set_intensity(0, float("nan"))
        with pytest.raises(TypeError, match="`channel` must be an int"):
            ctl.set_intensity(0.0, 0.5)  # type: ignore[arg-type]


def test_channel_status_and_temperatures(transcript):
    with transcript(
        [
            ID,
            (b"ST1?", b"OK ST1? 1 0.8000 0.4000 41.2500 500 20 NONE"),
            (b"T?", b"OK T? 25.0000 41.2500"),
            (b"ST0?", b"OK ST0? 0 0.3000 0.0000 75.0000 0 0 OVERTEMP"),
        ]
    ) as ctl:
        s = ctl.channel_status(1)
        assert (s.enabled, s.setpoint, s.level, s.temperature_c, s.fault) == (
            True,
            0.8,
            0.4,
            41.25,
            None,
        )
        assert s.pulse_width_s == pytest.approx(500e-6) and s.pulse_delay_s == pytest.approx(20e-6)
        assert ctl.temperatures() == [25.0, 41.25]
        s0 = ctl.channel_status(0)
        assert s0.fault == "OVERTEMP" and s0.output == 0.0


def test_pulse_timing_in_microseconds_and_clamped(transcript):
    with transcript(
        [
            ID,
            (b"PW0 250 1000", b"OK PW0 250 1000"),
            (b"PW1 1000000 0", b"OK PW1 1000000 0"),
            (b"PW1 0 0", b"OK PW1 0 0"),
            (b"TRIG", b"OK TRIG 7"),
        ]
    ) as ctl:
        assert ctl.set_pulse(0, width_s=250e-6, delay_s=1e-3) == pytest.approx((250e-6, 1e-3))
        assert ctl.set_pulse(1, width_s=5.0) == pytest.approx((1.0, 0.0))  # clamped to max
        assert ctl.set_pulse(1, width_s=0.0) == (0.0, 0.0)  # continuous
        assert ctl.trigger() == 7


def test_device_fault_reply(transcript):
    with transcript([ID, (b"I0 0.2000", b"ER 10 I0 channel 0 faulted (OVERTEMP)")]) as ctl:
        with pytest.raises(DeviceFaultError) as ei:
            ctl.set_intensity(0, 0.2)
    msg = str(ei.value)
    assert "OVERTEMP" in msg and "b'I0 0.2000*" in msg and "b'ER 10 I0" in msg


def test_fault_code_is_an_attribute_through_the_transport(transcript):
    with transcript([ID, (b"O1 1", b"ER 11 O1 interlock open")]) as ctl:
        with pytest.raises(DeviceFaultError) as ei:
            ctl.set_enabled(1, True)
    assert ei.value.code == ErrorCode.INTERLOCK and "b'O1 1*" in str(ei.value)


def test_bad_checksum_refusal_is_retried_by_the_driver(transcript):
    with transcript(
        [ID, (b"I0 0.2000", b"ER 3 - bad checksum"), (b"I0 0.2000", b"OK I0 0.2000")],
        retries=1,
    ) as ctl:
        assert ctl.set_intensity(0, 0.2) == 0.2
        assert ctl.transport.n_retries == 1


def test_other_refusals_are_not_retried(transcript):
    with transcript([ID, (b"I0 0.2000", b"ER 5 I0 out of range")], retries=2) as ctl:
        with pytest.raises(DeviceRefusal) as ei:
            ctl.set_intensity(0, 0.2)
        assert ctl.transport.n_retries == 0
    assert ei.value.code == ErrorCode.OUT_OF_RANGE
    assert "b'I0 0.2000*" in str(ei.value) and "b'ER 5 I0" in str(ei.value)


def test_transport_retries_on_the_predicate_it_is_handed(transcript):
    """The transport decides nothing from error codes: ``retry_if`` decides."""
    line = encode_command("I0", 0.2)

    def parse(received: bytes):
        return parse_reply(received, expect="I0")

    refusal = (b"I0 0.2000", b"ER 5 I0 out of range")
    with transcript([ID, refusal, (b"I0 0.2000", b"OK I0 0.2000")], retries=1) as ctl:
        assert ctl.n_channels == 2
        seen: list[Exception] = []
        reply = ctl.transport.exchange(line, parse, retry_if=lambda e: seen.append(e) or True)
        assert reply.values == ("0.2000",) and ctl.transport.n_retries == 1
        assert [type(e) for e in seen] == [DeviceRefusal]
    garbled = (b"I0 0.2000", transcript.Raw(b"OK I0 0.2#00*11\n"))
    with transcript([ID, garbled], retries=3) as ctl:
        assert ctl.n_channels == 2
        with pytest.raises(ProtocolError, match="bad checksum") as ei:
            ctl.transport.exchange(line, parse, retry_if=lambda e: False)
        assert ctl.transport.n_retries == 0 and type(ei.value) is ProtocolError


def test_garbled_reply_is_retried(transcript):
    with transcript(
        [ID, (b"I0 0.2000", transcript.Raw(b"OK I0 0.2#00*11\n")), (b"I0 0.2000", b"OK I0 0.2000")],
        retries=1,
    ) as ctl:
        assert ctl.set_intensity(0, 0.2) == 0.2
        assert ctl.transport.n_retries == 1


def test_timeout_message_has_bytes_sent(transcript):
    with transcript([ID, (b"I0 0.2000", None), (b"I0 0.2000", None)], retries=1) as ctl:
        with pytest.raises(DeviceTimeoutError) as ei:
            ctl.set_intensity(0, 0.2)
    assert str(ei.value).count("sent b'I0 0.2000*") == 2 and "gave up after 2 attempts" in str(
        ei.value
    )


def test_stale_reply_skipped(transcript):
    """A late answer to an earlier command, arriving before the real answer, is skipped."""
    from uwlab.capture.protocol import encode_ok

    both = transcript.Raw(encode_ok("I0", 0.1) + encode_ok("ST0?", 1, 0.1, 0.1, 20.0, 0, 0, "NONE"))
    with transcript([ID, (b"ST0?", both)]) as ctl:
        assert ctl.channel_status(0).level == 0.1
        assert ctl.transport.n_retries == 0


def test_confirmation_must_echo_what_was_sent(transcript):
    """OK I0 0.3000 answers an earlier I0 0.3 (late reply), not I0 0.2: skipped, then timeout."""
    with transcript([ID, (b"I0 0.2000", b"OK I0 0.3000")]) as ctl:
        with pytest.raises(DeviceTimeoutError, match="skipped stale reply b'OK I0 0.3000"):
            ctl.set_intensity(0, 0.2)


def test_trigger_never_retried(transcript):
    with transcript([(b"TRIG", None)], retries=3) as ctl:
        with pytest.raises(DeviceTimeoutError):
            ctl.trigger()
        assert ctl.transport.n_retries == 0


def test_unused_exchange_fails(transcript):
    with pytest.raises(AssertionError, match="1 scripted exchanges unused"):
        with transcript([ID, (b"T?", b"OK T? 20.0000 20.0000")]) as ctl:
            assert ctl.n_channels == 2


def _xor(body: bytes) -> int:
    c = 0
    for b in body:
        c ^= b
    return c


def test_firmware_answers_the_documented_transcript():
    """fixtures/capture/transcript_firmware.txt, replayed against the simulated firmware."""
    from pathlib import Path

    from uwlab.capture.firmware import ControllerModel, Firmware

    path = Path(__file__).resolve().parents[2] / "fixtures" / "capture" / "transcript_firmware.txt"
    now = [0.0]
    fw = Firmware(ControllerModel(clock=lambda: now[0]))
    pending = None
    n = 0
    for raw in path.read_text().splitlines():
        if not raw or raw.startswith("#"):
            continue
        tag, text = raw[:2], raw[2:].encode()
        if tag == "@ ":
            now[0] = float(text)
        elif tag == "> ":
            assert pending is None, f"two commands in a row before {raw!r}"
            pending = fw.handle(text + b"*%02X\n" % _xor(text))
        elif tag == "< ":
            assert pending == text + b"*%02X\n" % _xor(text), f"expected {text!r}, got {pending!r}"
            pending = None
            n += 1
        else:
            raise AssertionError(f"bad transcript line {raw!r}")
    assert pending is None and n == 18  # every scripted exchange was played
