"""Camera calibration on rendered ChArUco views with known intrinsics (fixtures/charuco)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwlab.calibrate.charuco import (
    Detection,
    calibrate_camera,
    detect,
    read_image,
    to_gray8,
)
from uwlab.cli.main import main
from uwlab.errors import CalibrationError
from uwlab.scene import load_rig
from uwlab.scene.board_file import load_board

FIX = Path(__file__).resolve().parents[2] / "fixtures" / "charuco"
TRUTH = json.loads((FIX / "truth.json").read_text())
K_TRUE = np.array(TRUTH["K"])
DIST_TRUE = np.array(TRUTH["dist"])

#: tolerances: focal lengths 0.3 %, principal point 2 px, distortion field 0.3 px (where
#: the views cover the image), overall RMS 0.5 px
TOL_F_REL = 3e-3
TOL_C_PX = 2.0
TOL_DIST_FIELD_PX = 0.3
TOL_RMS_PX = 0.5


def views(prefix: str) -> list[Path]:
    return sorted(FIX.glob(f"{prefix}_*.*g"))


@pytest.fixture(scope="module")
def std_set():
    board = load_board(FIX / "board_std.toml")
    dets = [detect(read_image(p), board, name=p.name) for p in views("std")]
    return board, dets


def distortion_field_error(camera, dets) -> float:
    """Max |distorted pixel (estimated dist) - (true dist)| [px] over the image area the
    detected corners cover (their convex hull: a calibration does not extrapolate)."""
    v, u = np.mgrid[0 : TRUTH["height"] : 10, 0 : TRUTH["width"] : 10].astype(np.float64)
    hull = cv2.convexHull(np.concatenate([d.corners for d in dets]).astype(np.float32))
    inside = [
        cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0
        for x, y in zip(u.ravel(), v.ravel(), strict=True)
    ]
    pts = np.stack([u.ravel(), v.ravel()], -1)[np.asarray(inside)].reshape(-1, 1, 2)
    xy = cv2.undistortPoints(
        pts,
        K_TRUE,
        DIST_TRUE,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
    ).reshape(-1, 2)
    obj = np.column_stack([xy, np.ones(len(xy))])
    a, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K_TRUE, DIST_TRUE)
    b, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K_TRUE, np.asarray(camera.dist))
    return float(np.max(np.linalg.norm(a - b, axis=-1)))


def check_intrinsics(cal, dets) -> None:
    c = cal.camera
    assert (c.width, c.height) == (TRUTH["width"], TRUTH["height"])
    assert c.fx == pytest.approx(K_TRUE[0, 0], rel=TOL_F_REL)
    assert c.fy == pytest.approx(K_TRUE[1, 1], rel=TOL_F_REL)
    assert c.cx == pytest.approx(K_TRUE[0, 2], abs=TOL_C_PX)
    assert c.cy == pytest.approx(K_TRUE[1, 2], abs=TOL_C_PX)
    assert c.dist[0] == pytest.approx(DIST_TRUE[0], abs=0.01)
    assert distortion_field_error(c, dets) < TOL_DIST_FIELD_PX
    assert cal.rms_px < TOL_RMS_PX
    # the 1-sigma estimates are honest: errors within 4 sigma, and not absurdly large
    for key, truth in (
        ("fx", K_TRUE[0, 0]),
        ("fy", K_TRUE[1, 1]),
        ("cx", K_TRUE[0, 2]),
        ("cy", K_TRUE[1, 2]),
    ):
        err = abs(getattr(c, key) - truth)
        assert err < 4 * cal.std[key] + 1e-3, (key, err, cal.std[key])
        assert 0 < cal.std[key] < 5.0


def test_recovers_intrinsics_standard_board(std_set) -> None:
    board, dets = std_set
    cal = calibrate_camera(dets, board)
    assert cal.n_used == len(dets)
    assert all(v.reason == "ok" for v in cal.views)
    check_intrinsics(cal, dets)


def test_recovers_intrinsics_legacy_board() -> None:
    board = load_board(FIX / "board_legacy.toml")
    assert board.legacy_pattern and board.squares[1] % 2 == 0
    dets = [detect(read_image(p), board, name=p.name) for p in views("legacy")]
    assert min(d.n_corners for d in dets) >= 20
    cal = calibrate_camera(dets, board)
    assert cal.n_used == len(dets)
    check_intrinsics(cal, dets)
    # the same views with the wrong layout give no corners, and a hint
    wrong = load_board(FIX / "board_legacy.toml").__class__(
        board.squares, board.square_m, board.marker_m, board.dictionary, False
    )
    dets_wrong = [detect(read_image(p), wrong) for p in views("legacy")[:3]]
    assert all(d.n_corners == 0 and d.n_markers > 10 for d in dets_wrong)
    with pytest.raises(CalibrationError, match="legacy_pattern = true"):
        calibrate_camera(dets_wrong, wrong)


def test_rejects_outlying_and_poor_views(std_set, synth) -> None:
    board, dets = std_set
    cam = synth.TrueCamera(TRUTH["width"], TRUTH["height"], K_TRUE, DIST_TRUE)
    # a bent board (non-projective warp of ~2 px): a real-world outlier
    R, t = synth.pose_for(board.cv2_board, (0.0, 0.0, 0.45), (15.0, -20.0, 5.0))
    bent = synth.render_view(board.cv2_board, cam, R, t, blur_sigma=0.8, warp_px=2.5)
    d_bent = detect(bent, board, name="bent.png")
    assert d_bent.n_corners >= 20
    few = Detection(dets[0].image_size, dets[0].corners[:5], dets[0].ids[:5], 3, "few.png")
    blank = detect(
        np.full((TRUTH["height"], TRUTH["width"]), 90, np.uint8), board, name="blank.png"
    )
    cal = calibrate_camera([*dets[:7], d_bent, few, blank, *dets[7:]], board)
    by_name = {v.name: v for v in cal.views}
    assert not by_name["bent.png"].used and by_name["bent.png"].reason.startswith("outlier")
    assert by_name["bent.png"].rms_px > 1.0
    assert not by_name["few.png"].used and "too few corners (5 < 8)" in by_name["few.png"].reason
    assert not by_name["blank.png"].used and by_name["blank.png"].reason == "board not found"
    assert cal.n_used == len(dets)
    check_intrinsics(cal, dets)
    table = cal.table()
    assert "bent.png" in table and "outlier" in table and "too few corners" in table


def test_too_few_views_is_an_error(std_set) -> None:
    board, dets = std_set
    with pytest.raises(CalibrationError, match="only 2 usable views"):
        calibrate_camera(dets[:2], board)


def test_to_gray8_stretches_float_and_16bit() -> None:
    rng = np.random.default_rng(0)
    f = rng.uniform(0.01, 0.02, (20, 30)).astype(np.float32)
    g = to_gray8(f)
    assert g.dtype == np.uint8 and g.min() <= 1 and g.max() >= 254
    g16 = to_gray8((f * 60000).astype(np.uint16))
    assert np.corrcoef(g.ravel(), g16.ravel())[0, 1] > 0.99
    bgr = to_gray8(np.dstack([f, f, f]))
    assert np.array_equal(bgr, g) or np.max(np.abs(bgr.astype(int) - g)) <= 1


# ------------------------------------------------------------------------------- CLI
def test_cli_writes_rig_camera_and_opencv_yaml(tmp_path: Path, capsys) -> None:
    out = tmp_path / "camera.toml"
    yml = tmp_path / "camera.yml"
    args = ["calibrate", "camera", *map(str, views("std")), "--board", str(FIX / "board_std.toml")]
    rc = main([*args, "--out", str(out), "--yaml", str(yml)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "std_00.png" in text and "views used: 10 of 10" in text
    rig = load_rig(out)  # a strict rig.toml loader accepts it
    assert rig.lights == []
    assert rig.camera.fx == pytest.approx(K_TRUE[0, 0], rel=TOL_F_REL)
    with out.open("rb") as fh:
        assert tomllib.load(fh)["schema"] == "uwlab.rig/1"
    fs = cv2.FileStorage(str(yml), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    D = fs.getNode("distortion_coefficients").mat().ravel()
    assert (
        int(fs.getNode("image_width").real()) == 640
        and int(fs.getNode("image_height").real()) == 480
    )
    assert fs.getNode("rms").real() < TOL_RMS_PX
    fs.release()
    assert np.allclose(K, rig.camera.K) and np.allclose(D, rig.camera.dist)
    # no overwrite without --overwrite; with it, fine
    assert main([*args, "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main([*args, "--out", str(out), "--overwrite", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["camera"]["width"] == 640 and len(doc["views"]) == 10


def test_cli_folder_input(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "views"
    folder.mkdir()
    for p in views("legacy"):
        (folder / p.name).write_bytes(p.read_bytes())
    out = tmp_path / "cam.toml"
    rc = main(
        [
            "calibrate",
            "camera",
            str(folder),
            "--board",
            str(FIX / "board_legacy.toml"),
            "--out",
            str(out),
        ]
    )
    assert rc == 0 and out.exists()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda a, tmp: a + ["--min-corners", "2"], "--min-corners must be >= 4"),
        (lambda a, tmp: a + ["--max-rms-factor", "0.5"], "--max-rms-factor must be > 1"),
        (lambda a, tmp: [x.replace("std_00.png", "nope.png") for x in a], "file not found"),
        (lambda a, tmp: [x.replace("board_std.toml", "truth.json") for x in a], "not valid TOML"),
        (lambda a, tmp: a + ["--yaml", str(tmp / "c.txt")], "must end in .yml"),
    ],
)
def test_cli_bad_input_exits_2(tmp_path: Path, capsys, edit, message: str) -> None:
    args = [
        "calibrate",
        "camera",
        *map(str, views("std")[:3]),
        "--board",
        str(FIX / "board_std.toml"),
        "--out",
        str(tmp_path / "c.toml"),
    ]
    assert main(edit(args, tmp_path)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "c.toml").exists()


def test_cli_corrupt_image_exits_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\nnot an image")
    rc = main(
        [
            "calibrate",
            "camera",
            str(bad),
            "--board",
            str(FIX / "board_std.toml"),
            "--out",
            str(tmp_path / "c.toml"),
        ]
    )
    assert rc == 2
    assert "cannot read image" in capsys.readouterr().err


def test_read_image_decodes_camera_raw() -> None:
    raw = Path(__file__).resolve().parents[2] / "fixtures" / "raw" / "rggb16_gradient.dng"
    img = read_image(raw)
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint16
    assert to_gray8(img).shape == img.shape[:2]
