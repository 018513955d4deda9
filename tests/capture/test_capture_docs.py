"""The capture docs' examples run: module doctests and the example session plan."""

from __future__ import annotations

import doctest
import importlib
from pathlib import Path

import pytest

from uwlab.capture.plan import load_plan
from uwlab.cli.main import main

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["uwlab.capture.protocol", "uwlab.capture.lights"])
def test_module_doctests(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0 and result.attempted > 0


def test_example_plan_dry_run(capsys):
    plan_path = ROOT / "calib" / "sessions" / "tank-board.toml"
    assert main(["capture", str(plan_path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("session 'tank-board': 24 frames, 3 steps")
    plan = load_plan(plan_path)
    assert plan.water is not None and plan.board is not None
    # every board pose of the example is fully inside the 640x480 view
    cam = plan.rig.camera
    for f in plan.frames:
        import cv2
        import numpy as np

        w, h = plan.board.size_m
        corners = np.array([[0, 0, 0], [w, 0, 0], [0, h, 0], [w, h, 0]], dtype=np.float64)
        uv, _ = cv2.projectPoints(
            corners, np.array(f.target.rvec), np.array(f.target.tvec), cam.K, None
        )
        uv = uv.reshape(-1, 2)
        assert (uv[:, 0] > 0).all() and (uv[:, 0] < cam.width).all()
        assert (uv[:, 1] > 0).all() and (uv[:, 1] < cam.height).all()


def test_protocol_doc_examples_are_right():
    """The framed lines quoted in docs/reference/light-controller-protocol.md."""
    from uwlab.capture.protocol import encode_command, encode_ok

    text = (ROOT / "docs" / "reference" / "light-controller-protocol.md").read_text()
    for line in (encode_command("I0", 0.5), encode_ok("I0", 0.5)):
        assert line.decode().strip() in text
