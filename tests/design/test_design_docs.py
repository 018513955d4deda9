"""The design docs cannot rot: docstring examples run, and every `uwlab` command line in
the how-to and the reference pages parses with the real command-line parser (running
them takes minutes; the tests of the commands run them on small inputs)."""

from __future__ import annotations

import doctest
import importlib
import re
import shlex
from pathlib import Path

import pytest

from uwlab.cli.main import build_parser

ROOT = Path(__file__).resolve().parents[2]
DOCS = [
    ROOT / "docs" / "how-to" / "plan-a-rig.md",
    ROOT / "docs" / "explanation" / "design-tools.md",
]
BLOCK = re.compile(r"^```bash\n(.*?)^```\s*$", re.S | re.M)


def test_docstring_examples():
    module = importlib.import_module("uwlab.design.visibility")  # the package exports the function
    res = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0


def command_lines(path: Path) -> list[str]:
    lines = []
    for block in BLOCK.findall(path.read_text()):
        text = block.replace("\\\n", " ")
        lines += [ln.strip() for ln in text.splitlines() if ln.strip().startswith("uwlab ")]
    return lines


@pytest.mark.parametrize("path", DOCS, ids=lambda p: p.name)
def test_documented_commands_parse(path: Path):
    lines = command_lines(path)
    assert lines, f"no uwlab command in {path.name}"
    parser = build_parser()
    for line in lines:
        args = parser.parse_args(shlex.split(line)[1:])
        assert args.command in ("visibility", "lights", "simulate")
    for ref in ("calib/examples/tank/rig.toml", "calib/examples/tank/scene.toml"):
        assert (ROOT / ref).is_file()
