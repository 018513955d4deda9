"""`uwlab calibrate water` on a capture session simulated by `uwlab capture --sim`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from uwlab.cli.main import main
from uwlab.scene import load_water_file

HERE = Path(__file__).resolve().parents[2] / "fixtures" / "calib_sessions"


@pytest.fixture(scope="module")
def sim_session(tmp_path_factory):
    root = tmp_path_factory.mktemp("calwater")
    for name in ("plan.toml", "rig.toml", "water.toml", "board.toml"):
        shutil.copy(HERE / name, root / name)
    out = root / "session"
    assert main(["capture", str(root / "plan.toml"), "--out", str(out), "--sim"]) == 0
    return root, out


def test_cli_fit_writes_water_chain_report(sim_session, capsys):
    root, session = sim_session
    out = root / "water_fit.toml"
    rep = root / "report"
    args = [
        "calibrate",
        "water",
        str(session),
        "--rig",
        str(root / "rig.toml"),
        "--board",
        str(root / "board.toml"),
        "--out",
        str(out),
        "--report",
        str(rep),
        "--pose",
        "sidecar",
        "--steps",
        "60",
        "--walkers",
        "24",
        "--seed",
        "3",
        "--bin",
        "1",
        "--json",
    ]
    capsys.readouterr()
    assert main(args) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    # the open-water frame (no board; its sidecar's target is null) enters the fit as
    # backscatter-only observations, and the report says so
    assert doc["frames_skipped"] == []
    assert doc["frames_used"] == ["f00000", "f00001", "f00002"]
    roles = {r["name"]: r for r in doc["frame_contributions"]}
    assert roles["f00002"]["role"] == "open water (backscatter only)"
    assert roles["f00002"]["board_observations"] == 0
    assert roles["f00002"]["water_observations"] > 50
    assert roles["f00000"]["role"] == "board" and roles["f00000"]["board_observations"] > 50
    # and what gave each frame's pose
    assert roles["f00000"]["pose"].startswith("pose ")
    assert roles["f00002"]["pose"].startswith("open water")
    assert "f00002: open water, backscatter only" in captured.err
    # progress off a TTY: a first line before the fit's imports, then one per stage
    assert captured.err.splitlines()[0].startswith("uwlab calibrate water: 1 input(s)")
    for stage in (
        "registering 3 frames",  # the open-water frame is read as backscatter only
        "first estimate of c",
        "tabulating the model",
        "maximum a posteriori search",
        "from the residuals); sampling 24 walkers",
        "sampling step 60/60",
    ):
        assert stage in captured.err, stage
    assert "N/50" not in captured.err and "tau:" not in captured.err  # emcee's own text
    water, post = load_water_file(out)
    assert post is not None
    assert set(post) >= {"c_R", "w_G", "g", "k_B", "a_R", "b_B", "sampler", "chain"}
    for name in ("c_R", "b_G", "g"):
        assert post[name]["p16"] <= post[name]["median"] <= post[name]["p84"]
    smp = post["sampler"]
    assert smp["walkers"] == 24 and smp["steps"] == 60 and smp["burn_in"] == 15
    assert 0 < smp["acceptance_fraction"] < 1
    assert set(smp["autocorrelation_time"]) == set(smp["parameters"])
    chain = np.load(root / post["chain"])
    assert chain.shape == (60, 24, len(smp["parameters"]))
    np.testing.assert_allclose(
        water.extinction, [post[f"c_{c}"]["median"] for c in "RGB"], rtol=1e-3
    )
    # truth 0.55, 0.37, 0.40 1/m: a short chain on two frames still lands within 10 %
    np.testing.assert_allclose(water.extinction, [0.55, 0.37, 0.40], rtol=0.1)
    pngs = sorted(p.name for p in rep.iterdir())
    assert {
        "corner.png",
        "trace.png",
        "frame00_profiles_residuals.png",
        "frame01_profiles_residuals.png",
    } <= set(pngs)
    # no overwrite without --overwrite: exit 2, file untouched
    before = out.read_bytes()
    assert main(args[:-1]) == 2
    assert out.read_bytes() == before
    assert "--overwrite" in capsys.readouterr().err
    # --quiet: nothing on stderr (the skipped frame and warnings are in the outputs)
    assert main([*args[:-1], "--overwrite", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_cli_too_few_frames_is_exit_2(sim_session, capsys):
    root, session = sim_session
    args = [
        "calibrate",
        "water",
        str(session),
        "--rig",
        str(root / "rig.toml"),
        "--board",
        str(root / "board.toml"),
        "--out",
        str(root / "w3.toml"),
        "--pose",
        "sidecar",
        "--min-frames",
        "4",
    ]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "board registered in 3 of 3 frames (open water in 1), need at least 4" in err
    assert not (root / "w3.toml").exists()


def test_cli_bad_fix_is_exit_2(sim_session, capsys):
    root, session = sim_session
    args = [
        "calibrate",
        "water",
        str(session),
        "--rig",
        str(root / "rig.toml"),
        "--board",
        str(root / "board.toml"),
        "--out",
        str(root / "w4.toml"),
        "--fix",
        "zz=1",
    ]
    assert main(args) == 2
    assert "unknown parameter" in capsys.readouterr().err
