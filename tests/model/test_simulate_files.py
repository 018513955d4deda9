"""`uwlab simulate` output safety: results checked before writing, all files or none, umask.

The renderer is replaced by a cheap stand-in (these tests are about files, not radiance).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import uwlab.model
from uwlab.cli.main import main

RIG = """schema = "uwlab.rig/1"
[camera]
width = 16
height = 12
fx = 15.0
fy = 15.0
cx = 7.5
cy = 5.5
[[lights]]
name = "port"
position = [-0.25, 0.0, 0.0]
direction = [0.2, 0.0, 1.0]
intensity = [20.0, 20.0, 20.0]
profile = { model = "isotropic" }
"""

WATER = """schema = "uwlab.water/1"
channels = ["R", "G", "B"]
absorption = [0.35, 0.08, 0.06]
scattering = [0.25, 0.27, 0.30]
phase = { model = "hg", g = 0.9 }
"""

SCENE = """schema = "uwlab.scene/1"
rig = "rig.toml"
water = "water.toml"
[[surfaces]]
type = "plane"
center = [0.0, 0.0, 1.5]
u_axis = [1.0, 0.0, 0.0]
v_axis = [0.0, 1.0, 0.0]
size_m = [3.0, 2.0]
albedo = [0.5, 0.5, 0.5]
"""

COMPONENTS = ("direct", "blur", "backscatter", "illumination_scatter", "multiple")
OUTPUTS = {f"{c}.npy" for c in COMPONENTS} | {"total.npy", "image.tif", "image.png", "meta.json"}


@pytest.fixture
def scene(tmp_path: Path) -> Path:
    (tmp_path / "rig.toml").write_text(RIG)
    (tmp_path / "water.toml").write_text(WATER)
    p = tmp_path / "scene.toml"
    p.write_text(SCENE)
    return p


def fake_render(poison: dict[str, float] | None = None):  # type: ignore[no-untyped-def]
    """A renderer returning constant images, with ``poison`` values in named components."""

    def render(scene, *, components=None, quality="fast", progress=None, timings=None, orders=None):  # type: ignore[no-untyped-def]
        h, w = scene.camera.shape
        out = {}
        for i, c in enumerate(components or COMPONENTS):
            if progress is not None:
                progress(c)
            a = np.full((h, w, 3), 0.01 * (i + 1), np.float32)
            if poison and c in poison:
                a[h // 2, w // 2, 1] = poison[c]
            out[c] = a
        out["total"] = sum(out.values()).astype(np.float32)
        return out

    return render


def _sim(scene: Path, out: Path, capsys: pytest.CaptureFixture[str], *extra: str):
    code = main(["simulate", str(scene), "--out", str(out), "--quiet", *extra])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return code, err


def test_stand_in_run_writes_every_output(scene, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(uwlab.model, "render", fake_render())
    code, err = _sim(scene, tmp_path / "out", capsys)
    assert code == 0, err
    assert {p.name for p in (tmp_path / "out").iterdir()} == OUTPUTS


@pytest.mark.parametrize(
    ("component", "bad"),
    [("direct", np.nan), ("illumination_scatter", np.inf), ("backscatter", -np.inf)],
)
def test_non_finite_result_is_an_error_and_nothing_is_written(
    scene, tmp_path, monkeypatch, capsys, bad, component
):
    monkeypatch.setattr(uwlab.model, "render", fake_render({component: bad}))
    out = tmp_path / "out"
    code, err = _sim(scene, out, capsys)
    assert code == 2, err
    assert len(err) == 1 and component in err[0] and "non-finite" in err[0], err
    assert not out.exists(), sorted(p.name for p in out.iterdir())


def test_failed_run_into_existing_folder_keeps_old_files(scene, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(uwlab.model, "render", fake_render())
    out = tmp_path / "out"
    assert _sim(scene, out, capsys)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    monkeypatch.setattr(uwlab.model, "render", fake_render({"blur": np.nan}))
    code, err = _sim(scene, out, capsys, "--overwrite")
    assert code == 2, err
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    assert after == before  # no mix of old and new, no temporary files


def test_write_failure_midway_leaves_nothing(scene, tmp_path, monkeypatch, capsys):
    """A crash while writing the display PNG (after the arrays and image.tif) leaves no
    file of the run."""
    monkeypatch.setattr(uwlab.model, "render", fake_render())
    import uwlab.cli.simulate as sim

    def boom(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(sim, "write_display_png", boom)
    out = tmp_path / "out"
    with pytest.raises(OSError):
        main(["simulate", str(scene), "--out", str(out), "--quiet"])
    assert not out.exists() or not list(out.iterdir())


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_outputs_respect_umask(scene, tmp_path, monkeypatch, capsys, umask):
    monkeypatch.setattr(uwlab.model, "render", fake_render())
    old = os.umask(umask)
    try:
        code, err = _sim(scene, tmp_path / "out", capsys)
    finally:
        os.umask(old)
    assert code == 0, err
    for p in (tmp_path / "out").iterdir():
        assert p.stat().st_mode & 0o777 == 0o666 & ~umask, (p.name, oct(p.stat().st_mode))


def test_out_pointing_at_a_file(scene, tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("mine")
    for out in (f, f / "sub"):
        code, err = _sim(scene, out, capsys)
        assert code == 2 and len(err) == 1 and "not a directory" in err[0], err
    assert f.read_text() == "mine"


def test_existing_outputs_need_overwrite(scene, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(uwlab.model, "render", fake_render())
    out = tmp_path / "out"
    out.mkdir()
    (out / "total.npy").write_bytes(b"user data")
    code, err = _sim(scene, out, capsys)
    assert code == 2 and "--overwrite" in err[0], err
    assert (out / "total.npy").read_bytes() == b"user data"
    assert {p.name for p in out.iterdir()} == {"total.npy"}
