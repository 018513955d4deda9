"""One error hierarchy for uwlab.

Every error subclasses :class:`UwlabError` and the matching built-in, so callers can
catch either (``except ConfigError`` or ``except ValueError``).
"""

from __future__ import annotations


class UwlabError(Exception):
    """Base of every error uwlab raises on purpose."""

    #: exit status the CLI uses for this error (2 = usage or input error, 1 = runtime)
    exit_code = 1


class ConfigError(UwlabError, ValueError):
    """A configuration file or value is invalid (names file, key and value)."""

    exit_code = 2

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.file = file
        self.key = key
        where = ""
        if file is not None:
            where = f"{file}: "
        if key is not None:
            where += f"{key}: "
        super().__init__(where + message)


class InputError(UwlabError, ValueError):
    """An input array, image or file is missing, malformed or inconsistent."""

    exit_code = 2


class GeometryError(InputError):
    """Scene geometry is impossible (light inside a surface, plane through the pinhole...)."""


class SolverError(UwlabError, RuntimeError):
    """A numerical solver failed (diverged, produced non-finite values)."""


class DeviceError(UwlabError, RuntimeError):
    """A capture device failed."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """A device did not answer in time."""


class ProtocolError(DeviceError):
    """A device reply could not be parsed (garbled, bad checksum, unexpected)."""


class DeviceRefusal(ProtocolError):
    """The device refused a command: bad keyword, argument, checksum or channel.

    ``code`` is the device's error code (for the UWLC protocol an
    :class:`uwlab.capture.protocol.ErrorCode` below 10).
    """

    def __init__(self, message: str, code: int | None = None):
        super().__init__(message)
        self.code = code


class StaleReply(ProtocolError):
    """A valid reply that answers a different command than the one just sent.

    ``keyword`` is the keyword of the command the reply answers.
    """

    def __init__(self, message: str, *, keyword: str):
        super().__init__(message)
        self.keyword = keyword


class DeviceFaultError(DeviceError):
    """The device reported a fault.

    ``code`` is the device's fault code when it sent one (for the UWLC protocol an
    :class:`uwlab.capture.protocol.ErrorCode` of 10 or more), else None.
    """

    def __init__(self, message: str, *, code: int | None = None):
        super().__init__(message)
        self.code = code


class DeviceDisconnectedError(DeviceError, ConnectionError):
    """The connection to a device was lost."""


class CalibrationError(UwlabError, RuntimeError):
    """Calibration could not be carried out (too few views, board not found...)."""
