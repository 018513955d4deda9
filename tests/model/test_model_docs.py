"""The model docs cannot rot: the tutorial's code blocks run, and what they claim holds.

docs/tutorials/first-simulation.md is executed block by block in a scratch directory that
mirrors the repository layout (``calib/examples/tank/``) with the example camera shrunk
to 80x60 (intrinsics scaled from the original), so the whole tutorial runs in seconds:

- ``bash`` blocks: every ``uwlab ...`` line runs through :func:`uwlab.cli.main.main` and
  must exit 0; the only other line allowed is the install command;
- ``toml`` blocks whose first line is ``# NAME.toml`` are written to NAME.toml;
- ``python`` blocks run in order in one namespace (their own asserts are checked).
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwlab.cli.main import main
from uwlab.scene import dumps_toml

ROOT = Path(__file__).resolve().parents[2]
TUTORIAL = ROOT / "docs" / "tutorials" / "first-simulation.md"
TANK = ROOT / "calib" / "examples" / "tank"
SMALL = (80, 60)
INSTALL = 'python -m pip install -e ".[dev]"'
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```\s*$", re.S | re.M)

#: direct component vs Beer-Lambert (float32 output, tabulated light profile)
DIRECT_REL_TOL = 1e-4
#: the preset table in the docs is rounded to 4 significant digits
PRESET_REL_TOL = 1e-3


def blocks(text: str) -> list[tuple[str, str]]:
    return [(m.group(1), m.group(2)) for m in BLOCK.finditer(text)]


def small_tank(dest: Path) -> dict:
    """Copy the example tank into ``dest`` with an 80x60 camera; returns the new camera."""
    dest.mkdir(parents=True)
    for name in ("scene.toml", "water.toml", "target.png"):
        shutil.copy(TANK / name, dest / name)
    rig = tomllib.loads((TANK / "rig.toml").read_text())
    cam = rig["camera"]
    sx, sy = SMALL[0] / cam["width"], SMALL[1] / cam["height"]
    assert sx == pytest.approx(sy), "the small camera keeps the aspect ratio"
    cam.update(
        width=SMALL[0],
        height=SMALL[1],
        fx=cam["fx"] * sx,
        fy=cam["fy"] * sy,
        cx=(cam["cx"] + 0.5) * sx - 0.5,
        cy=(cam["cy"] + 0.5) * sy - 0.5,
    )
    (dest / "rig.toml").write_text(dumps_toml(rig))
    return rig


def run_tutorial(workdir: Path) -> dict:
    """Execute the tutorial's blocks with ``workdir`` as the current directory."""
    ns: dict = {"__name__": "tutorial"}
    for lang, body in blocks(TUTORIAL.read_text()):
        if lang == "bash":
            for line in body.strip().splitlines():
                if line.strip() == INSTALL:
                    continue
                argv = shlex.split(line)
                assert argv[0] == "uwlab", f"unexpected shell line in the tutorial: {line}"
                assert main(argv[1:]) == 0, line
        elif lang == "toml":
            first, _, rest = body.partition("\n")
            name = first.lstrip("# ").strip()
            assert name.endswith(".toml"), f"toml block without a file name: {first}"
            (workdir / name).write_text(body)
        elif lang == "python":
            exec(compile(body, str(TUTORIAL), "exec"), ns)
    return ns


def test_tutorial_runs_and_its_numbers_hold(tmp_path, monkeypatch, capsys):
    rig = small_tank(tmp_path / "calib" / "examples" / "tank")
    monkeypatch.chdir(tmp_path)
    ns = run_tutorial(tmp_path)
    printed = capsys.readouterr().out

    # every command of the tutorial produced the files it says
    for folder in ("out", "out-jerlov-II"):
        for name in ("direct", "blur", "backscatter", "illumination_scatter", "multiple", "total"):
            arr = np.load(tmp_path / folder / f"{name}.npy")
            assert arr.shape == (SMALL[1], SMALL[0], 3) and arr.dtype == np.float32
            assert np.all(np.isfinite(arr))
            # the multiple term can be negative next to sharp edges (ADR 0006)
            assert name == "multiple" or np.all(arr >= 0)
        assert (tmp_path / folder / "image.png").is_file()
        assert (tmp_path / folder / "meta.json").is_file()
    assert sorted(p.name for p in (tmp_path / "out-haze").iterdir()) == [
        "backscatter.npy",
        "illumination_scatter.npy",
        "image.png",
        "image.tif",
        "meta.json",
        "total.npy",
    ]
    assert "(60, 80, 3) float32" in printed
    assert "scattered light: tank" in printed and "operator vs render" in printed

    # the direct component next to the centre is Beer-Lambert inside both spot beams,
    # computed here from the rig, the water and the texture, independently of the model
    tank_water = tomllib.loads((TANK / "water.toml").read_text())
    c_tank = np.add(tank_water["absorption"], tank_water["scattering"])
    u, v = SMALL[0] // 2, SMALL[1] // 2
    got = np.load(tmp_path / "out" / "direct.npy")[v, u]
    np.testing.assert_allclose(got, direct_at_pixel(rig, c_tank, u, v), rtol=DIRECT_REL_TOL)

    # the Jerlov II scene used the preset's coefficients as published in the docs
    # (docs/reference/water-presets.md, 4 significant digits)
    a, b, c = preset_row("II")
    meta = json.loads((tmp_path / "out-jerlov-II" / "meta.json").read_text())
    np.testing.assert_allclose(meta["resolved"]["water"]["absorption"], a, rtol=PRESET_REL_TOL)
    np.testing.assert_allclose(meta["resolved"]["water"]["scattering"], b, rtol=PRESET_REL_TOL)
    got = np.load(tmp_path / "out-jerlov-II" / "direct.npy")[v, u]
    np.testing.assert_allclose(got, direct_at_pixel(rig, c, u, v), rtol=PRESET_REL_TOL)
    # and what the tutorial says about it: more scattering than the tank water
    assert np.all(b > np.asarray(tank_water["scattering"]))
    assert ns["ocean"] > ns["tank"]


def direct_at_pixel(rig: dict, c: np.ndarray, u: int, v: int) -> np.ndarray:
    """model.md component 1 for pixel (u, v) of the tank's wall (z = 1.5 m, 3 m x 2 m,
    texture along +x / +y), both spots seen inside their beams."""
    cam = rig["camera"]
    ray = np.array([(u - cam["cx"]) / cam["fx"], (v - cam["cy"]) / cam["fy"], 1.0])
    x = ray * 1.5
    raw = cv2.imread(str(TANK / "target.png"), cv2.IMREAD_UNCHANGED)
    assert raw is not None and raw.dtype == np.uint8 and raw.ndim == 3
    texture = raw[..., ::-1] / 255.0  # linear 8-bit, BGR on disk
    th, tw = texture.shape[:2]
    # formats.md: texel (0, 0) at the corner (-1.5, -1.0), texel centres at (i + 0.5) / W
    fx, fy = (x[0] + 1.5) / 3.0 * tw - 0.5, (x[1] + 1.0) / 2.0 * th - 0.5
    i, j = int(np.floor(fx)), int(np.floor(fy))
    wx, wy = fx - i, fy - j
    albedo = (
        texture[j, i] * (1 - wx) * (1 - wy)
        + texture[j, i + 1] * wx * (1 - wy)
        + texture[j + 1, i] * (1 - wx) * wy
        + texture[j + 1, i + 1] * wx * wy
    )
    e = np.zeros(3)
    for light in rig["lights"]:
        pos = np.array(light["position"], dtype=float)
        axis = np.array(light["direction"], dtype=float)
        to_x = x - pos
        s = np.linalg.norm(to_x)
        off_axis = np.degrees(np.arccos(to_x @ axis / s / np.linalg.norm(axis)))
        assert off_axis < light["profile"]["beam_deg"], "full intensity inside the beam"
        cos_inc = to_x[2] / s  # the wall's front normal is (0, 0, -1)
        e += np.array(light["intensity"]) * cos_inc / s**2 * np.exp(-c * s)
    return albedo / np.pi * e * np.exp(-c * np.linalg.norm(x))


def preset_row(kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, b, c) RGB of a Jerlov type from the effective-values table of the docs."""
    text = (ROOT / "docs" / "reference" / "water-presets.md").read_text()
    row = re.search(rf"^\| {re.escape(kind)} \|(.*)$", text, re.M)
    assert row is not None, kind
    vals = [float(x) for x in row.group(1).split("|")[:9]]
    return np.array(vals[0:3]), np.array(vals[3:6]), np.array(vals[6:9])


MODEL_DOCS = [
    "tutorials/first-simulation.md",
    "reference/simulate-command.md",
    "explanation/model.md",
    "decisions/0001-numba-quadrature-kernels.md",
    "decisions/0002-blur-operator.md",
    "decisions/0003-smooth-fields-on-coarse-grids.md",
    "decisions/0004-what-exact-means.md",
    "decisions/0005-operator-offset-and-out-of-view-surfaces.md",
    "decisions/0006-multiple-scattering-by-similarity.md",
    "explanation/validity.md",
]


@pytest.mark.parametrize("doc", MODEL_DOCS)
def test_model_doc_links_and_paths_exist(doc):
    path = ROOT / "docs" / doc
    text = path.read_text()
    for rel in re.findall(r"\]\(([^)#]+)", text):
        if "://" not in rel:
            assert (path.parent / rel).resolve().is_file(), rel
    for repo_path in re.findall(r"`((?:uwlab|tests|calib)/[\w/.-]+\.(?:py|toml|png))`", text):
        assert (ROOT / repo_path).is_file(), repo_path
    for repo_path in re.findall(r"calib/examples/tank/[\w.]+", text):
        assert (ROOT / repo_path).is_file(), repo_path


def test_docs_index_links_every_doc():
    index = ROOT / "docs" / "index.md"
    text = index.read_text()
    rels = [r for r in re.findall(r"\]\(([^)#]+)", text) if "://" not in r]
    linked = {(index.parent / rel).resolve() for rel in rels}
    for rel in linked:
        assert rel.is_file(), rel
    docs = {p.resolve() for p in (ROOT / "docs").rglob("*.md") if p != index}
    # every doc that existed when the index was written is linked; newer ones are listed
    # as missing here so that the index is kept up to date
    missing = sorted(str(p.relative_to(ROOT)) for p in docs - linked)
    assert not missing, f"docs/index.md does not link: {missing}"


def test_reference_lists_every_option_of_the_command():
    import argparse

    from uwlab.cli import simulate

    parser = argparse.ArgumentParser()
    simulate.add_parser(parser.add_subparsers())
    sub = parser._subparsers._group_actions[0].choices["simulate"]  # type: ignore[union-attr]
    text = (ROOT / "docs" / "reference" / "simulate-command.md").read_text()
    for action in sub._actions:
        for opt in action.option_strings:
            assert f"`{opt}" in text, opt
