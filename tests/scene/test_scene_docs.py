"""Docstring examples and the example in docs/reference/config-files.md run."""

from __future__ import annotations

import doctest
import re
from pathlib import Path

import pytest

import uwlab.io.arrays
import uwlab.io.toml

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("module", [uwlab.io.arrays, uwlab.io.toml])
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0
    assert result.failed == 0


def test_config_files_reference_example_runs(tmp_path, monkeypatch):
    text = (ROOT / "docs" / "reference" / "config-files.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks
    monkeypatch.chdir(ROOT)
    for code in blocks:
        code = code.replace('"out/', f'"{tmp_path}/')
        exec(compile(code, "config-files.md", "exec"), {})
    assert (tmp_path / "scene.resolved.toml").is_file()
    assert (tmp_path / "scene.resolved.back_wall.albedo.npy").is_file()
