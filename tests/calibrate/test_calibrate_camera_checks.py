"""Camera calibration cannot silently fail: view diversity, k3 decision, undetermined
parameters (issue 11). Views are rendered by the test's own OpenCV renderer (conftest)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from uwlab.calibrate.camera_checks import MIN_TILT_DEG, calibrate_checked
from uwlab.calibrate.charuco import detect
from uwlab.cli.main import main
from uwlab.scene.board_file import load_board

BOARD_TOML = """schema = "uwlab.board/1"
type = "charuco"
squares = [7, 5]
square_m = 0.04
marker_m = 0.03
dictionary = "DICT_5X5_100"
legacy_pattern = false
albedo_white = [0.85, 0.85, 0.85]
albedo_black = [0.04, 0.04, 0.04]
"""


@pytest.fixture(scope="module")
def setup(tmp_path_factory, synth):
    tmp = tmp_path_factory.mktemp("views")
    (tmp / "board.toml").write_text(BOARD_TOML)
    board = load_board(tmp / "board.toml")
    cam = synth.TrueCamera(
        640, 480, np.array([[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]]),
        np.array([-0.1, 0.04, 0.0, 0.0, 0.0]),
    )  # fmt: skip
    return tmp, board, cam


def _write_views(folder, board, cam, synth, poses, rng):
    folder.mkdir()
    for k, (centre, angles) in enumerate(poses):
        R, t = synth.pose_for(board.cv2_board, centre, angles)
        img = synth.render_view(board.cv2_board, cam, R, t, noise_sigma=0.01, rng=rng)
        cv2.imwrite(str(folder / f"v{k:02d}.png"), img)
    return folder


def test_frontal_views_at_one_distance_are_an_error_not_exit_0(setup, synth, capsys):
    """The issue's case: nearly frontal views, one distance -> fx not determined."""
    tmp, board, cam = setup
    rng = np.random.default_rng(3)
    near = [(0, 0, 0, 0), (0.03, 0.02, 2, -1), (-0.03, -0.02, -1, 2), (0.02, -0.03, 1, 1)]
    poses = [((dx, dy, 0.5), (rx, ry, 0.0)) for dx, dy, rx, ry in near]
    views = _write_views(tmp / "frontal", board, cam, synth, poses, rng)
    out = tmp / "frontal.toml"
    rc = main(["calibrate", "camera", str(views), "--board", str(tmp / "board.toml"),
               "--out", str(out), "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1
    assert not out.exists()
    assert "do not determine the camera" in err and "tilt" in err
    # written on request, but loudly
    rc = main(["calibrate", "camera", str(views), "--board", str(tmp / "board.toml"),
               "--out", str(out), "--quiet", "--allow-undetermined"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 0 and out.exists() and "NOT DETERMINED" in err
    assert "NOT DETERMINED" in out.read_text()


def test_varied_views_calibrate_with_k3_fixed_unless_constrained(setup, synth, capsys):
    tmp, board, cam = setup
    rng = np.random.default_rng(5)
    poses = synth.calibration_poses(12, rng)
    views = _write_views(tmp / "varied", board, cam, synth, poses, rng)
    dets = [
        detect(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), board) for p in sorted(views.iterdir())
    ]
    checked = calibrate_checked(dets, board)
    assert checked.ok, checked.undetermined
    assert checked.diversity.max_tilt_deg > MIN_TILT_DEG
    c = checked.calibration.camera
    assert abs(c.fx / 600.0 - 1) < 0.01 and abs(c.fy / 600.0 - 1) < 0.01
    if not checked.k3_free:
        assert c.dist[4] == 0.0 and "do not constrain" in checked.k3_note
    out = tmp / "varied.toml"
    rc = main(["calibrate", "camera", str(views), "--board", str(tmp / "board.toml"),
               "--out", str(out), "--json", "--quiet"])  # fmt: skip
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0 and doc["undetermined"] == []
    assert doc["diversity"]["coverage"] >= 0.5 and doc["diversity"]["distance_ratio"] > 1.2
