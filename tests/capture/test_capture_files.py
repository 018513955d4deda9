"""`uwlab capture` file safety: symlinks on resume, --out on a file, --dry-run | head, umask."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from uwlab.capture.cameras import SimulatedCamera
from uwlab.capture.firmware_server import PtyServer
from uwlab.capture.lights import SerialLightController
from uwlab.capture.plan import load_plan
from uwlab.capture.runner import run_session
from uwlab.cli.main import main
from uwlab.errors import UwlabError

ROOT = Path(__file__).resolve().parents[2]


def _run(plan, out, renderer, *, max_frames=None):
    with PtyServer() as fw, SerialLightController(fw.port, timeout_s=0.2, retries=1) as lights:
        cam = SimulatedCamera(
            plan.rig,
            plan.water,
            lights=lights,
            channels=plan.channels,
            board=plan.board,
            renderer=renderer,
        )
        return run_session(
            plan, out, camera=cam, lights=lights, max_frames=max_frames, progress=False
        )


@pytest.fixture
def plan(small_plan_path):
    return load_plan(small_plan_path)


def test_resume_does_not_follow_a_symlinked_frames_folder(plan, renderer, tmp_path):
    out = tmp_path / "session"
    _run(plan, out, renderer, max_frames=1)
    outside = tmp_path / "precious"
    outside.mkdir()
    (outside / "thesis.tex").write_text("years of work")
    (outside / "f00000.png").write_text("not a frame of this session")
    frames = out / "frames"
    for p in frames.iterdir():
        p.unlink()
    frames.rmdir()
    frames.symlink_to(outside, target_is_directory=True)
    with pytest.raises(UwlabError) as info:
        _run(plan, out, renderer)
    assert info.value.exit_code == 2 and "symlink" in str(info.value)
    assert sorted(p.name for p in outside.iterdir()) == ["f00000.png", "thesis.tex"]
    assert (outside / "thesis.tex").read_text() == "years of work"


def test_resume_does_not_follow_a_symlinked_frame(plan, renderer, tmp_path):
    out = tmp_path / "session"
    _run(plan, out, renderer, max_frames=1)
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (out / "frames" / "stray.png").symlink_to(victim)  # an orphan: resume removes orphans
    with pytest.raises(UwlabError) as info:
        _run(plan, out, renderer)
    assert info.value.exit_code == 2 and "symlink" in str(info.value)
    assert victim.read_text() == "keep me"


def test_manifest_paths_stay_inside_the_session(plan, renderer, tmp_path):
    out = tmp_path / "session"
    _run(plan, out, renderer, max_frames=1)
    m = json.loads((out / "manifest.json").read_text())
    m["frames"][0]["file"] = "../../outside.png"
    (out / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(UwlabError) as info:
        _run(plan, out, renderer)
    assert info.value.exit_code == 2


@pytest.mark.parametrize("umask", [0o022, 0o002])
def test_session_files_respect_umask(plan, renderer, tmp_path, umask):
    out = tmp_path / "session"
    old = os.umask(umask)
    try:
        _run(plan, out, renderer, max_frames=1)
    finally:
        os.umask(old)
    files = [p for p in out.rglob("*") if p.is_file()]
    assert len(files) >= 6
    for p in files:
        assert p.stat().st_mode & 0o777 == 0o666 & ~umask, (p, oct(p.stat().st_mode))


def test_out_pointing_at_a_file_exits_2(small_plan_path, tmp_path, capsys):
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    for out in (f, f / "session"):
        code = main(["capture", str(small_plan_path), "--sim", "--out", str(out), "--quiet"])
        err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
        assert code == 2 and len(err) == 1 and "not a directory" in err[0], err
    assert f.read_text() == "mine"


def test_dry_run_into_a_closed_pipe(small_plan_path, tmp_path):
    """`uwlab capture plan --dry-run | head -1`: no BrokenPipeError traceback."""
    text = small_plan_path.read_text().replace("repeats = 2", "repeats = 1500", 1)
    big = small_plan_path.parent / "rig_small.toml"  # keep relative paths valid
    plan = tmp_path / "big.toml"
    for rel in ("../../calib/examples/tank/water.toml", "../../calib/boards/charuco_7x5.toml"):
        text = text.replace(f'"{rel}"', f'"{(small_plan_path.parent / rel).resolve()}"')
    plan.write_text(text.replace('rig = "rig_small.toml"', f'rig = "{big}"'))
    cmd = f"{sys.executable} -m uwlab.cli.main capture {plan} --dry-run | head -n 1"
    r = subprocess.run(cmd, shell=True, capture_output=True, text=True, timeout=120)
    assert r.stdout.startswith("session "), r.stdout
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr
    assert r.stderr.strip() == "", r.stderr
