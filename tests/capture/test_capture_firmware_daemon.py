"""`python -m uwlab.capture.firmware --daemon` keeps serving in the background (issue 11)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from uwlab.capture.lights import SerialLightController


def test_daemon_serves_with_closed_stdin_until_sigterm(tmp_path):
    url_file = tmp_path / "uwlc.url"
    proc = subprocess.Popen(
        [sys.executable, "-m", "uwlab.capture.firmware", "--tcp", "0", "--daemon",
         "--url-file", str(url_file)],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        t0 = time.monotonic()
        while not url_file.exists() and time.monotonic() - t0 < 60:
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.2)
        url = url_file.read_text().strip()
        assert url.startswith("socket://127.0.0.1:")
        time.sleep(1.0)
        assert proc.poll() is None  # stdin is closed: without --daemon it would have exited
        with SerialLightController(url) as ctl:  # the real driver talks to it
            assert ctl.firmware and ctl.n_channels == 4
            assert ctl.set_intensity(0, 0.5) == 0.5
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
