"""Capture: device interfaces, the UWLC serial light-controller driver, simulated devices
(firmware on a pty/TCP, physically based camera) and resumable capture sessions.

Layers: devices (ABCs) <- lights / cameras (drivers) <- plan (session plans) <- store
(session directory) <- runner (running a plan, resume); protocol (pure encode/parse) <-
transport (pyserial) <- lights.SerialLightController; firmware (simulated controller) <-
firmware_server (pty / TCP).
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> module (imported on first use, so that ``python -m uwlab.capture.firmware``
#: does not import the firmware module twice)
_EXPORTS = {
    "OpenCVCamera": "cameras",
    "RawFolderCamera": "cameras",
    "SimulatedCamera": "cameras",
    "TargetPose": "cameras",
    "Camera": "devices",
    "ChannelStatus": "devices",
    "ControllerStatus": "devices",
    "Frame": "devices",
    "LightController": "devices",
    "ControllerModel": "firmware",
    "Firmware": "firmware",
    "PtyServer": "firmware_server",
    "TcpServer": "firmware_server",
    "SerialLightController": "lights",
    "SimulatedLightController": "lights",
    "SessionPlan": "plan",
    "load_plan": "plan",
    "SessionResult": "runner",
    "run_session": "runner",
    "SessionStore": "store",
    "iter_frames": "store",
    "SerialTransport": "transport",
}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"uwlab.capture.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'uwlab.capture' has no attribute {name!r}")


__all__ = [
    "Camera",
    "ChannelStatus",
    "ControllerModel",
    "ControllerStatus",
    "Firmware",
    "Frame",
    "LightController",
    "OpenCVCamera",
    "PtyServer",
    "RawFolderCamera",
    "SerialLightController",
    "SerialTransport",
    "SessionPlan",
    "SessionResult",
    "SessionStore",
    "SimulatedCamera",
    "SimulatedLightController",
    "TargetPose",
    "TcpServer",
    "iter_frames",
    "load_plan",
    "run_session",
]
