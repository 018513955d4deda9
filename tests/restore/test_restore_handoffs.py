"""Hand-offs into restore (issue 11): each frame's exposure and gain (capture sidecar or
nav.csv columns), the board-pose depth of --poses, the warning for an uncalibrated k, and
`uwlab rig set-camera` / `set-sensor`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from uwlab.cli.main import main
from uwlab.scene import load_rig

ROOT = Path(__file__).resolve().parents[2]
RIG = ROOT / "fixtures" / "capture" / "rig_small.toml"  # 64x48, exposure_s = 0.01
WATER = ROOT / "calib" / "examples" / "tank" / "water.toml"
BOARD = ROOT / "calib" / "boards" / "charuco_5x4_80mm.toml"
WHITE = 0.85

PLAN = f"""schema = "uwlab.session/1"
name = "expo"
rig = "{RIG}"
water = "{WATER}"
board = "{BOARD}"
seed = 2
[lights]
port = 0
starboard = 1
[[steps]]
name = "board"
target = {{ rvec = [0.0, 0.0, 0.0], tvec = [-0.2, -0.16, 0.6] }}
exposures_s = [0.001, 0.002]
[[steps]]
name = "gain2"
target = {{ rvec = [0.0, 0.0, 0.0], tvec = [-0.2, -0.16, 0.6] }}
exposures_s = [0.001]
gain = 2.0
"""


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("handoff")
    (tmp / "plan.toml").write_text(PLAN)
    assert (
        main(["capture", str(tmp / "plan.toml"), "--out", str(tmp / "s"), "--sim", "--quiet"]) == 0
    )
    return tmp


def _white_medians(out: Path, stems, session_dir: Path):
    """Median restored albedo over the board's white squares (truth from the sidecar pose)."""
    from uwlab.cli.demo_report import albedo_truth
    from uwlab.scene.board_file import load_board

    cam = load_rig(RIG).camera
    board = load_board(BOARD)
    med = []
    for stem in stems:
        side = json.loads((session_dir / "frames" / f"{stem}.json").read_text())
        truth = albedo_truth(cam, board, side["target"]["rvec"], side["target"]["tvec"])
        alb = np.load(out / f"{stem}.albedo.npy")
        # the white rings around the markers (2 px wide here: blur mixes in some black)
        white = np.isfinite(alb) & (truth > 0.5)
        assert white.sum() > 20
        med.append(float(np.median(alb[white])))
    return np.array(med)


def _restore(images, out, *extra):
    argv = ["restore", *map(str, images), "--rig", str(RIG), "--water", str(WATER),
            "--out", str(out), "--method", "direct", "--quiet", *extra]  # fmt: skip
    return main(argv)


STEMS = ("f00000", "f00001", "f00002")


def test_exposure_and_gain_from_sidecars_with_poses(session, capsys):
    s = session / "s"
    frames = [s / "frames" / f"{x}.png" for x in STEMS]
    assert _restore(frames, session / "r1", "--poses", str(s)) == 0
    err = capsys.readouterr().err
    assert "never calibrated" in err  # rig_small's k has no k_source
    med = _white_medians(session / "r1", STEMS, s)
    # 1 ms, 2 ms and 1 ms at gain 2 restore to the same white, the board's 0.85
    assert np.ptp(med) / med.mean() < 0.05, med
    assert np.all(np.abs(med - WHITE) < 0.12), med
    side = json.loads((session / "r1" / "f00002.json").read_text())
    assert side["inputs"]["exposure_s"] == 0.001 and side["inputs"]["gain"] == 2.0
    assert side["inputs"]["exposure_source"] == "capture sidecar"
    # the board-pose depth leaves open water (off the board) unrestored
    alb = np.load(session / "r1" / "f00000.albedo.npy")
    assert 0.1 < np.isfinite(alb).all(axis=2).mean() < 0.9
    assert (session / "r1" / "f00000.compare.png").is_file()


def test_nav_columns_give_exposure_when_there_is_no_sidecar(session, tmp_path):
    s = session / "s"
    bare = tmp_path / "bare"
    bare.mkdir()
    for x in STEMS:  # the images alone: no sidecar beside them
        shutil.copy(s / "frames" / f"{x}.png", bare / f"{x}.png")
    nav_plain = tmp_path / "nav.csv"
    rows = "".join(f"{x}.png,0.6,0.0,0.0\n" for x in STEMS)
    nav_plain.write_text("image,altitude_m,roll_deg,pitch_deg\n" + rows)
    nav_expo = tmp_path / "nav_expo.csv"
    nav_expo.write_text(
        "image,altitude_m,roll_deg,pitch_deg,exposure_s,gain\n"
        "f00000.png,0.6,0.0,0.0,0.001,1\nf00001.png,0.6,0.0,0.0,0.002,1\n"
        "f00002.png,0.6,0.0,0.0,0.001,2\n"
    )
    images = [bare / f"{x}.png" for x in STEMS]
    assert _restore(images, tmp_path / "plain", "--nav", str(nav_plain)) == 0
    assert _restore(images, tmp_path / "expo", "--nav", str(nav_expo)) == 0
    plain = _white_medians(tmp_path / "plain", STEMS, s)
    expo = _white_medians(tmp_path / "expo", STEMS, s)
    # the rig's 10 ms for every frame: 10 and 5 times too dark (the 0.22 and 0.44)
    np.testing.assert_allclose(plain / expo, [0.1, 0.2, 0.2], rtol=0.05)
    assert np.all(np.abs(expo - WHITE) < 0.12), expo
    side = json.loads((tmp_path / "expo" / "f00001.json").read_text())
    assert side["inputs"]["exposure_source"] == "nav.csv"


def test_bad_nav_exposure_is_reported(session, tmp_path):
    nav = tmp_path / "nav.csv"
    nav.write_text("image,altitude_m,roll_deg,pitch_deg,exposure_s\nf00000.png,1.0,0,0,-1\n")
    frames = [session / "s" / "frames" / "f00000.png"]
    assert _restore(frames, tmp_path / "r", "--nav", str(nav)) == 1


def test_rig_set_camera_and_set_sensor(tmp_path, capsys):
    cam = tmp_path / "camera.toml"
    cam.write_text('schema = "uwlab.rig/1"\n[camera]\nwidth = 64\nheight = 48\n'
                   "fx = 61.5\nfy = 61.0\ncx = 32.0\ncy = 23.0\n"
                   "dist = [-0.1, 0.02, 0.0, 0.0, 0.0]\n")  # fmt: skip
    water = tmp_path / "water.toml"
    water.write_text(
        WATER.read_text() + "\n[posterior]\nk_R = { median = 1.1e6, p16 = 1.0e6, p84 = 1.2e6 }\n"
        "k_G = { median = 1.4e6, p16 = 1.3e6, p84 = 1.5e6 }\n"
        "k_B = { median = 0.9e6, p16 = 0.8e6, p84 = 1.0e6 }\n"
    )
    a, b = tmp_path / "rig-cam.toml", tmp_path / "rig-cal.toml"
    assert main(["rig", "set-camera", str(RIG), str(cam), "--out", str(a)]) == 0
    assert main(["rig", "set-sensor", str(a), str(water), "--out", str(b)]) == 0
    rig = load_rig(b)
    assert (rig.camera.fx, rig.camera.fy, rig.camera.cx, rig.camera.cy) == (61.5, 61.0, 32.0, 23.0)
    assert rig.camera.dist[:2] == (-0.1, 0.02)
    np.testing.assert_allclose(rig.sensor.k, [1.1e6, 1.4e6, 0.9e6])
    assert rig.sensor.k_source == str(water.resolve())
    assert len(rig.lights) == len(load_rig(RIG).lights)
    # update does both; refuses to overwrite; a preset water (no posterior) is an error
    c = tmp_path / "rig-upd.toml"
    assert main(["rig", "update", str(RIG), "--camera", str(cam), "--water", str(water),
                 "--out", str(c)]) == 0  # fmt: skip
    assert load_rig(c).sensor.k_source is not None and load_rig(c).camera.fx == 61.5
    assert main(["rig", "set-sensor", str(a), str(water), "--out", str(b)]) == 2
    assert main(["rig", "set-sensor", str(a), str(WATER), "--out", str(tmp_path / "x.toml")]) == 2
    assert "no [posterior]" in capsys.readouterr().err
    wrong = tmp_path / "wrong.toml"
    wrong.write_text(cam.read_text().replace("width = 64", "width = 80"))
    assert main(["rig", "set-camera", str(RIG), str(wrong), "--out", str(tmp_path / "y.toml")]) == 2


def test_rerun_redoes_a_frame_whose_capture_sidecar_changed(session, tmp_path):
    # the sidecar gives exposure, gain and board pose: a rerun after it changed must not
    # keep the outputs made with the old values (issue 12)
    from uwlab.restore.batch import BatchConfig, run_batch

    s = tmp_path / "s"
    shutil.copytree(session / "s", s)
    cfg = BatchConfig(rig=str(RIG), water=str(WATER), out_dir=str(tmp_path / "r"),
                      poses=str(s), method="direct")  # fmt: skip
    image = [str(s / "frames" / "f00000.png")]
    assert run_batch(image, cfg)[0]["status"] == "ok"
    first = np.load(tmp_path / "r" / "f00000.albedo.npy")
    assert run_batch(image, cfg)[0]["status"] == "skipped"  # nothing changed
    side_path = s / "frames" / "f00000.json"
    side = json.loads(side_path.read_text())
    side["exposure_s"] = 2 * side["exposure_s"]
    side_path.write_text(json.dumps(side))
    assert run_batch(image, cfg)[0]["status"] == "ok"
    out = json.loads((tmp_path / "r" / "f00000.json").read_text())
    assert out["inputs"]["exposure_s"] == side["exposure_s"]
    again = np.load(tmp_path / "r" / "f00000.albedo.npy")
    ok = np.isfinite(first) & np.isfinite(again) & (first > 0.05) & (first < 0.95)
    # twice the exposure for the same pixels: half the radiance, half the albedo
    np.testing.assert_allclose(np.median(again[ok] / first[ok]), 0.5, rtol=0.02)
    # a changed board pose (the geometry) redoes it too
    assert run_batch(image, cfg)[0]["status"] == "skipped"
    side["target"]["tvec"][2] += 0.05
    side_path.write_text(json.dumps(side))
    assert run_batch(image, cfg)[0]["status"] == "ok"
    # and so does a changed board file of the session
    assert run_batch(image, cfg)[0]["status"] == "skipped"
    board = s / "board.toml"
    board.write_text(board.read_text() + "\n# edited\n")
    assert run_batch(image, cfg)[0]["status"] == "ok"
