"""Project-wide pytest options: opt-in hardware tests.

Tests marked ``hardware`` need a real device and run only when asked for, e.g.
``pytest -m hardware --device-port /dev/ttyUSB0`` (the default ``addopts`` deselects them
with ``-m 'not slow and not hardware'``). Selected without ``--device-port`` they are
skipped with the reason.
"""

from __future__ import annotations

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--device-port",
        action="store",
        default=None,
        help="serial port or socket:// URL of a real light controller for tests marked hardware",
    )
    parser.addoption(
        "--device-camera",
        action="store",
        default=None,
        help="camera for tests marked hardware: a cv2.VideoCapture index or path",
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--device-port"):
        return
    skip = pytest.mark.skip(reason="needs a real device: pass --device-port PORT (and -m hardware)")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def device_port(request: pytest.FixtureRequest) -> str:
    """The ``--device-port`` value (hardware tests only)."""
    port = request.config.getoption("--device-port")
    if not port:
        pytest.skip("needs --device-port")
    return str(port)
