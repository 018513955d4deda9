"""Numbers on the UWLC wire: the one grammar both sides read them by.

docs/reference/light-controller-protocol.md: levels are decimals with 4 decimals, times
integer microseconds, channel counts and pulse counters integers. On the wire a number is
``-?[0-9]+(\\.[0-9]+)?`` (an integer: ``[0-9]+``); Python's ``float()`` and ``int()`` accept
much more (``inf``, ``nan``, ``1_0`` = 10, ``1e3``, ``+1``, ``" 1"``, 400 digits) and none of
it may pass. A value outside its documented range is refused too, so that no non-finite or
impossible reading reaches a sidecar.

Examples
--------
>>> wire_float("0.5000", what="level", lo=0.0, hi=1.0)
0.5
>>> wire_int("1_0", what="pulse count")
Traceback (most recent call last):
...
uwlab.errors.ProtocolError: pulse count '1_0' is not a decimal integer
"""

from __future__ import annotations

import re

from uwlab.errors import ProtocolError

__all__ = ["MAX_CHANNELS", "TEMPERATURE_RANGE_C", "wire_float", "wire_int"]

_DECIMAL = re.compile(r"-?[0-9]{1,12}(\.[0-9]{1,12})?")
_INTEGER = re.compile(r"(0|[1-9][0-9]{0,17})")

#: most channels a controller may report (``ID?``)
MAX_CHANNELS = 64
#: LED temperatures a controller may report (deg C); anything else is a broken sensor
TEMPERATURE_RANGE_C = (-50.0, 250.0)


def wire_float(token: str, *, what: str, lo: float | None = None, hi: float | None = None) -> float:
    """A decimal number from the wire, checked against [lo, hi]; ProtocolError otherwise."""
    if not _DECIMAL.fullmatch(token):
        raise ProtocolError(f"{what} {token!r} is not a decimal number")
    x = float(token)
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        span = f"[{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}]"
        raise ProtocolError(f"{what} {token!r} is outside {span}")
    return x


def wire_int(token: str, *, what: str, lo: int = 0, hi: int | None = None) -> int:
    """A non-negative decimal integer (no sign, no leading zeros) in [lo, hi]."""
    if not _INTEGER.fullmatch(token):
        raise ProtocolError(f"{what} {token!r} is not a decimal integer")
    n = int(token)
    if n < lo or (hi is not None and n > hi):
        raise ProtocolError(f"{what} {token!r} is outside {lo}..{'' if hi is None else hi}")
    return n
