"""Run ``uwlab capture`` with the stand-in renderer of conftest.py (not a test module).

The capture CLI renders with ``uwlab.model.render``; this launcher replaces it with the
fast, independent stand-in so that the kill/resume tests exercise the real command (argument
parsing, pty firmware, serial driver, session writer, signals) in a few seconds. With
``UWLAB_TEST_READOUT_S`` set, each capture also takes that long (a camera's readout time),
so that kills land inside the session rather than after it.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from conftest import standin_render  # noqa: E402

import uwlab.model  # noqa: E402
from uwlab.capture.cameras import SimulatedCamera  # noqa: E402
from uwlab.cli.main import main  # noqa: E402


def render(scene, *, components=None, quality="fast", progress=None):
    return standin_render(scene)


uwlab.model.render = render  # type: ignore[attr-defined]
_capture = SimulatedCamera._do_capture
_readout = float(os.environ.get("UWLAB_TEST_READOUT_S", "0"))


def _slow_capture(self):
    time.sleep(_readout)
    return _capture(self)


SimulatedCamera._do_capture = _slow_capture  # type: ignore[method-assign]

if __name__ == "__main__":
    sys.exit(main(["capture", *sys.argv[1:]]))
