"""docs/tutorials/lab-pipeline.md runs as written, and is the chain `uwlab demo` runs."""

from __future__ import annotations

import glob
import json
import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest

from uwlab.cli.demo import calib_dir, chain
from uwlab.cli.main import main

ROOT = Path(__file__).resolve().parents[2]
TUTORIAL = ROOT / "docs" / "tutorials" / "lab-pipeline.md"


def tutorial_commands() -> list[str]:
    """The lines of the ```sh blocks, in order."""
    blocks = re.findall(r"```sh\n(.*?)```", TUTORIAL.read_text(), flags=re.S)
    return [ln.strip() for b in blocks for ln in b.splitlines() if ln.strip()]


def _subcommand(argv: list[str]) -> str:
    return " ".join(argv[:2]) if argv[0] in ("calibrate", "rig") else argv[0]


def test_tutorial_is_the_demo_chain_and_names_shipped_files():
    cmds = [shlex.split(c) for c in tutorial_commands()]
    uw = [c[1:] for c in cmds if c[0] == "uwlab"]
    demo = chain(Path("/x"), calib_dir(), quick=False, steps=600, method="tikhonov")
    assert [_subcommand(c) for c in uw] == [_subcommand(c) for c in demo]
    for c in cmds:  # every shipped input the tutorial names exists
        for arg in c:
            if arg.startswith("calib/"):
                assert (ROOT / arg).exists(), arg
    # the tutorial's options are the demo's (paths aside)
    for mine, theirs in zip(uw, demo, strict=True):
        opts = {a for a in mine if a.startswith("--")} - {"--quiet"}
        assert opts == {a for a in theirs if a.startswith("--")} - {"--quiet"}, mine


def test_demo_inputs_are_valid_plans_and_rigs(tmp_path, capsys):
    from uwlab.cli.demo import PLANS, prepare
    from uwlab.scene import load_rig

    prepare(tmp_path, calib_dir(), quick=True)
    for name in PLANS:
        assert main(["capture", str(tmp_path / "plans" / f"{name}.toml"), "--dry-run"]) == 0
    listing = capsys.readouterr().out
    assert "far-1.05m" in listing and "alt-0.75m" in listing
    hw, user = load_rig(tmp_path / "plans" / "hardware-rig.toml"), load_rig(tmp_path / "rig.toml")
    assert hw.camera.shape == user.camera.shape and hw.camera.fx != user.camera.fx
    assert user.sensor is not None and user.sensor.k_source is None  # the guess to replace
    assert len((tmp_path / "survey-nav.csv").read_text().splitlines()) == 3  # quick: 2 frames


def _run(line: str, cwd: Path) -> None:
    argv = shlex.split(line)
    if argv[0] == "mkdir":
        (cwd / argv[-1]).mkdir(parents=True, exist_ok=True)
        return
    if argv[0] == "cp":
        shutil.copy(cwd / argv[1], cwd / argv[2])
        return
    assert argv[0] == "uwlab", line
    expanded: list[str] = []
    for a in argv[1:]:
        hits = sorted(glob.glob(str(cwd / a))) if "*" in a else []
        expanded += [str(Path(h).relative_to(cwd)) for h in hits] if hits else [a]
    assert main(expanded) == 0, line


@pytest.mark.slow
def test_tutorial_runs_and_recovers_the_truth(tmp_path, monkeypatch):
    """About 5 CPU minutes (16 rendered frames, a water fit); wall time grows with the load."""
    (tmp_path / "calib").symlink_to(ROOT / "calib")
    monkeypatch.chdir(tmp_path)
    for line in tutorial_commands():
        _run(line, tmp_path)
    lab = tmp_path / "lab"
    cam = (lab / "camera.toml").read_text()
    fx = float(re.search(r"^fx = (\S+)", cam, flags=re.M).group(1))
    assert abs(fx / 300.0 - 1) < 0.02
    rig = (lab / "rig-calibrated.toml").read_text()
    assert "k_source" in rig
    for stem in ("f00000", "f00001", "f00002"):
        side = json.loads((lab / "restored" / f"{stem}.json").read_text())
        assert side["status"] == "ok" and side["inputs"]["exposure_source"] == "capture sidecar"
        alb = np.load(lab / "restored" / f"{stem}.albedo.npy")
        assert np.isfinite(alb).mean() > 0.9


@pytest.mark.slow
def test_demo_quick_summary_and_report(tmp_path):
    """`uwlab demo --quick`: a few CPU minutes (15 rendered frames, a short fit)."""
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--quick", "--method", "direct"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert abs(s["camera"]["fx_rel_error"]) < 0.02
    assert set(s["water"]["c_rel_error"]) == {"R", "G", "B"}
    assert all(abs(v) < 0.2 for v in s["water"]["c_rel_error"].values())
    rmse = s["restore"]["albedo_rmse"]
    assert len(rmse) == 2 and all(v is not None and v < 0.15 for v in rmse.values())
    for img in s["restore"]["images"].values():
        assert img["exposure_used_s"] == img["exposure_s"]
        assert abs(img["white_median"] - 0.85) < 0.1
    html = (out / "report.html").read_text()
    assert "compare.png" in html and "Water fit" in html


def test_demo_draws_the_fit_figures_only_when_asked():
    def fit_step(figures: bool) -> list[str]:
        cmds = chain(Path("/x"), calib_dir(), quick=False, steps=600, method="tv", figures=figures)
        return next(c for c in cmds if c[:2] == ["calibrate", "water"])

    assert "--report" not in fit_step(False)
    assert fit_step(True)[fit_step(True).index("--report") + 1] == "/x/water-report"
