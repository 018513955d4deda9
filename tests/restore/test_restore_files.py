"""`uwlab restore` file safety: umask, --overwrite, reruns, same-named inputs, workers.

With the stand-in operator factory (tests/restore/_standin.py), so each image takes
milliseconds.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwlab.cli.main import main
from uwlab.restore import batch

H, W = 24, 32

RIG = """schema = "uwlab.rig/1"
[camera]
width = 32
height = 24
fx = 30.0
fy = 30.0
cx = 15.5
cy = 11.5
[sensor]
black_level = 256
white_level = 16383
gain_e = 0.5
read_noise_dn = 2.0
k = [5.0e7, 5.0e7, 5.0e7]
exposure_s = 0.01
[[lights]]
name = "port"
position = [-0.25, 0.0, 0.0]
direction = [0.3, 0.0, 1.0]
intensity = [20.0, 20.0, 20.0]
profile = { model = "isotropic" }
"""

WATER = """schema = "uwlab.water/1"
channels = ["R", "G", "B"]
absorption = [0.35, 0.08, 0.06]
scattering = [0.25, 0.27, 0.30]
phase = { model = "hg", g = 0.9 }
"""


def _image(standin, path: Path, seed: int) -> None:
    op = standin.StandInOperator(H, W, invalid_corner=False)
    a = standin.test_albedo(H, W, rng=seed)
    L = op.apply(a).astype(np.float64)
    dn = 256 + 0.5 * np.random.default_rng(seed).poisson(5e7 * 0.01 * L)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.clip(np.round(dn), 0, 16383).astype(np.uint16)[..., ::-1])


@pytest.fixture
def survey(tmp_path, standin, monkeypatch):
    (tmp_path / "rig.toml").write_text(RIG)
    (tmp_path / "water.toml").write_text(WATER)
    names = []
    for i in range(2):
        p = tmp_path / "img" / f"IMG_{i}.png"
        _image(standin, p, i)
        names.append(str(p))
    (tmp_path / "nav.csv").write_text(
        "image,altitude_m,roll_deg,pitch_deg\nIMG_0.png,2.0,0,0\nIMG_1.png,2.2,1,0\n"
    )
    monkeypatch.setattr(batch, "_default_factory", standin.factory)
    return tmp_path, names


def _restore(tmp: Path, images: list[str], capsys, *extra: str) -> tuple[int, str, str]:
    argv = ["restore", *images, "--rig", str(tmp / "rig.toml"), "--water", str(tmp / "water.toml")]
    argv += ["--nav", str(tmp / "nav.csv"), "--out", str(tmp / "out"), "--method", "direct"]
    code = main([*argv, *extra])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.mark.parametrize("umask", [0o022, 0o002])
def test_outputs_respect_umask(survey, capsys, umask):
    tmp, names = survey
    old = os.umask(umask)
    try:
        code, out, err = _restore(tmp, names, capsys)
    finally:
        os.umask(old)
    assert code == 0, (out, err)
    files = list((tmp / "out").iterdir())
    assert len(files) == 2 * 4 + 1  # albedo, preview, compare, sidecar per image + config
    for p in files:
        assert p.stat().st_mode & 0o777 == 0o666 & ~umask, (p.name, oct(p.stat().st_mode))


def test_a_file_the_user_made_is_not_replaced(survey, capsys):
    tmp, names = survey
    out = tmp / "out"
    out.mkdir()
    mine = out / "IMG_0.albedo.npy"
    np.save(mine, np.zeros((2, 2)))
    before = mine.read_bytes()
    code, stdout, err = _restore(tmp, names, capsys)
    assert code == 2, (stdout, err)
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "IMG_0.albedo.npy" in lines[0] and "--overwrite" in lines[0]
    assert mine.read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == ["IMG_0.albedo.npy"]  # nothing written
    code, stdout, err = _restore(tmp, names, capsys, "--overwrite")
    assert code == 0, (stdout, err)
    assert mine.read_bytes() != before


def test_rerun_with_another_method_redoes_the_images(survey, capsys):
    tmp, names = survey
    assert _restore(tmp, names, capsys)[0] == 0
    first = np.load(tmp / "out" / "IMG_0.albedo.npy")
    code, stdout, err = _restore(tmp, names, capsys, "--method", "tikhonov")
    assert code == 0, (stdout, err)
    assert "2 restored" in stdout, stdout
    side = json.loads((tmp / "out" / "IMG_0.json").read_text())
    assert side["parameters"]["method"] == "tikhonov"
    assert not np.array_equal(np.load(tmp / "out" / "IMG_0.albedo.npy"), first, equal_nan=True)
    config = json.loads((tmp / "out" / "restore-config.json").read_text())
    assert config["method"] == "tikhonov"
    # same options again: skipped; another option value: redone
    assert "2 skipped" in _restore(tmp, names, capsys, "--method", "tikhonov")[1]
    stdout = _restore(tmp, names, capsys, "--method", "tikhonov", "-O", "lam=0.5")[1]
    assert "2 restored" in stdout, stdout


def test_same_named_inputs_are_a_clear_error(survey, standin, capsys):
    tmp, names = survey
    other = tmp / "dive2" / "IMG_0.png"
    _image(standin, other, 7)
    code, stdout, err = _restore(tmp, [*names, str(other)], capsys)
    assert code == 2, (stdout, err)
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "IMG_0" in lines[0] and "dive2" in lines[0], lines
    assert not (tmp / "out").exists()


def test_failed_image_leaves_no_partial_outputs(survey, capsys, monkeypatch):
    """A failure after the albedo is written (here: the preview) leaves none of its files."""
    tmp, names = survey

    def boom(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(batch, "srgb_preview", boom)
    code, stdout, err = _restore(tmp, names, capsys)
    assert code == 1 and "2 failed" in stdout, (stdout, err)
    leftovers = sorted(p.name for p in (tmp / "out").iterdir())
    assert all(not n.endswith((".npy", ".png", ".tmp")) for n in leftovers), leftovers


WORKER_SCRIPT = """
import os, sys, time
sys.path.insert(0, {tests!r})
from uwlab.restore.batch import BatchConfig, run_batch

def main():
    cfg = BatchConfig(rig={rig!r}, water={water!r}, out_dir={out!r}, nav={nav!r},
                      method="direct", operator_factory={factory!r})
    run_batch({images!r}, cfg, workers=2)

if __name__ == "__main__":
    main()
"""

SLOW_FACTORY = """
import os, time
from pathlib import Path

def factory(scene):
    Path({marker!r}, str(os.getpid())).touch()
    time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.slow  # ~20 s on 2 cores: two spawned workers import uwlab
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc (Linux)")
def test_workers_die_with_their_parent(survey, tmp_path):
    """SIGKILL the batch process while both workers are busy: they must exit too."""
    tmp, names = survey
    marker = tmp_path / "started"
    marker.mkdir()
    factory = tmp_path / "slow_factory.py"
    factory.write_text(textwrap.dedent(SLOW_FACTORY.format(marker=str(marker))))
    script = tmp_path / "run.py"
    script.write_text(
        WORKER_SCRIPT.format(
            tests=str(Path(__file__).parent),
            rig=str(tmp / "rig.toml"),
            water=str(tmp / "water.toml"),
            out=str(tmp / "out"),
            nav=str(tmp / "nav.csv"),
            factory=f"{factory}:factory",
            images=names,
        )
    )
    proc = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60
        while len(list(marker.iterdir())) < 2:
            assert proc.poll() is None, "the batch ended early"
            assert time.monotonic() < deadline, "workers did not start"
            time.sleep(0.1)
        workers = {int(p.name) for p in marker.iterdir()}
        assert all(_alive(w) for w in workers)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 10
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        alive = [w for w in workers if _alive(w)]
        assert not alive, f"workers {alive} outlived their parent"
    finally:
        if proc.poll() is None:
            proc.kill()
        for w in (int(p.name) for p in marker.iterdir()):
            if _alive(w):
                os.kill(w, signal.SIGKILL)
