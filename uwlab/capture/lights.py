"""Light-controller implementations: the serial UWLC driver and the behavioural simulator.

:class:`SerialLightController` speaks the UWLC protocol (:mod:`uwlab.capture.protocol`)
through a :class:`~uwlab.capture.transport.SerialTransport` to real hardware or to the
simulated firmware (:mod:`uwlab.capture.firmware`) on a pty or ``socket://`` URL.
:class:`SimulatedLightController` drives the same physics model in process, without a
protocol: it is the behavioural simulator the conformance suite compares against.
"""

from __future__ import annotations

import serial

from uwlab.capture.devices import ChannelStatus, LightController
from uwlab.capture.firmware import FIRMWARE_VERSION, ControllerModel
from uwlab.capture.protocol import (
    Reply,
    encode_command,
    format_value,
    is_retryable,
    parse_reply,
)
from uwlab.capture.transport import SerialTransport
from uwlab.errors import DeviceFaultError, ProtocolError, StaleReply


class SerialLightController(LightController):
    """Driver for a UWLC controller on a serial port, pty or ``socket://`` URL.

    Parameters
    ----------
    port : str or serial.SerialBase or SerialTransport
        Port path or pyserial URL, an open pyserial port, or a ready transport.
    timeout_s, retries : float, int
        Passed to :class:`SerialTransport` (per attempt; retries after a timeout, a
        garbled reply or a "bad checksum" refusal, by
        :func:`uwlab.capture.protocol.is_retryable`; ``trigger`` is never retried).

    Examples
    --------
    >>> from uwlab.capture.firmware_server import PtyServer
    >>> with PtyServer() as fw, SerialLightController(fw.port) as lights:
    ...     lights.set_intensity(0, 0.5)
    0.5
    """

    def __init__(
        self,
        port: str | serial.SerialBase | SerialTransport,
        *,
        timeout_s: float = 0.5,
        retries: int = 2,
    ):
        super().__init__()
        if isinstance(port, SerialTransport):
            self.transport = port
        else:
            self.transport = SerialTransport(port, timeout_s=timeout_s, retries=retries)
        self._last_pulse_count = 0

    def query(
        self,
        keyword: str,
        *args: object,
        retry: bool = True,
        echo: bool = False,
    ) -> Reply:
        """One exchange: send ``keyword args`` and return the parsed OK reply.

        With ``echo`` (set commands) the reply must repeat the arguments as sent; a reply
        with other values answers an earlier command with the same keyword (a late reply
        after a timeout) and is skipped like any stale reply.
        """
        line = encode_command(keyword, *args)
        sent = tuple(format_value(a) for a in args)

        def parse(received: bytes) -> Reply:
            reply = parse_reply(received, expect=keyword)
            if echo and reply.values != sent:
                raise StaleReply(
                    f"reply {received!r} confirms {reply.values}, sent {sent}", keyword=keyword
                )
            return reply

        return self.transport.exchange(line, parse, retry=retry, retry_if=is_retryable)

    # hooks ----------------------------------------------------------------------------
    def _do_identify(self) -> tuple[str, int]:
        r = self.query("ID?")
        if len(r.values) != 3 or r.values[0] != "UWLC" or not r.values[2].isdigit():
            raise ProtocolError(f"not a UWLC controller: ID? answered {r.values}")
        return r.values[1], int(r.values[2])

    def _do_set_intensity(self, channel: int, level: float) -> float:
        (got,) = self.query(f"I{channel}", round(level, 4), echo=True).floats(1)
        return got

    def _do_set_enabled(self, channel: int, enabled: bool) -> None:
        self.query(f"O{channel}", int(enabled), echo=True)

    def _do_set_pulse(self, channel: int, width_us: int, delay_us: int) -> tuple[float, float]:
        w, d = self.query(f"PW{channel}", width_us, delay_us, echo=True).floats(2)
        return w * 1e-6, d * 1e-6

    def _do_trigger(self) -> int:
        (n,) = self.query("TRIG", retry=False).floats(1)
        self._last_pulse_count = int(n)
        return int(n)

    def _do_channel_status(self, channel: int) -> ChannelStatus:
        r = self.query(f"ST{channel}?")
        if len(r.values) != 7:
            raise ProtocolError(
                f"ST{channel}? answered {len(r.values)} values, expected 7: {r.values}"
            )
        on, setpoint, level, temp, w, d = (float(v) for v in _numeric(r, r.values[:6]))
        fault = r.values[6]
        return ChannelStatus(
            channel=channel,
            enabled=bool(on),
            setpoint=setpoint,
            level=level,
            temperature_c=temp,
            fault=None if fault == "NONE" else fault,
            pulse_width_s=w * 1e-6,
            pulse_delay_s=d * 1e-6,
        )

    def temperatures(self) -> list[float]:
        """LED temperatures (deg C) of every channel, one exchange."""
        return list(self.query("T?").floats(self.n_channels))

    def _do_clear_faults(self) -> None:
        self.query("CLR")

    def _pulse_count(self) -> int:
        return self._last_pulse_count

    def _do_close(self) -> None:
        self.transport.close()


def _numeric(r: Reply, values: tuple[str, ...]) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in values)
    except ValueError:
        raise ProtocolError(f"reply to {r.keyword} has a non-numeric value: {r.values}") from None


class SimulatedLightController(LightController):
    """Behavioural simulator: the firmware's physics model, called directly (no protocol).

    Parameters
    ----------
    model : ControllerModel, optional
        Shared with a firmware server if given; a fresh 4-channel model otherwise.
    """

    def __init__(self, model: ControllerModel | None = None):
        super().__init__()
        self.model = model or ControllerModel()

    def _do_identify(self) -> tuple[str, int]:
        return FIRMWARE_VERSION, self.model.n_channels

    def _fault_check(self, channel: int) -> None:
        ch = self.model.channels[channel]
        if ch.fault:
            raise DeviceFaultError(
                f"device fault {ch.fault} on channel {channel}; clear_faults() first"
            )

    def _do_set_intensity(self, channel: int, level: float) -> float:
        with self.model.lock:
            self.model.advance()
            self._fault_check(channel)
            self.model.channels[channel].setpoint = round(level, 4)
            return self.model.channels[channel].setpoint

    def _do_set_enabled(self, channel: int, enabled: bool) -> None:
        with self.model.lock:
            self.model.advance()
            if enabled:
                self._fault_check(channel)
            self.model.channels[channel].enabled = enabled

    def _do_set_pulse(self, channel: int, width_us: int, delay_us: int) -> tuple[float, float]:
        with self.model.lock:
            ch = self.model.channels[channel]
            ch.pulse_width_us, ch.pulse_delay_us = width_us, delay_us
            return width_us * 1e-6, delay_us * 1e-6

    def _do_trigger(self) -> int:
        with self.model.lock:
            self.model.pulse_count += 1
            return self.model.pulse_count

    def _do_channel_status(self, channel: int) -> ChannelStatus:
        with self.model.lock:
            self.model.advance()
            c = self.model.channels[channel]
            return ChannelStatus(
                channel=channel,
                enabled=c.enabled,
                setpoint=c.setpoint,
                level=round(c.level, 4),
                temperature_c=round(c.temperature_c, 2),
                fault=c.fault,
                pulse_width_s=c.pulse_width_us * 1e-6,
                pulse_delay_s=c.pulse_delay_us * 1e-6,
            )

    def temperatures(self) -> list[float]:
        with self.model.lock:
            self.model.advance()
            return [round(c.temperature_c, 2) for c in self.model.channels]

    def _do_clear_faults(self) -> None:
        with self.model.lock:
            if not self.model.clear_faults():
                raise DeviceFaultError("device fault OVERTEMP: still hot, cannot clear")

    def _pulse_count(self) -> int:
        return self.model.pulse_count

    def _do_close(self) -> None:
        pass
