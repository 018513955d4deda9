"""Executable documentation of the sensor area: docstring examples and how-to code blocks."""

from __future__ import annotations

import contextlib
import doctest
import io
import re
from pathlib import Path

import pytest

import uwlab.sensor.inverse
import uwlab.sensor.io
import uwlab.sensor.model

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("module", [uwlab.sensor.model, uwlab.sensor.inverse, uwlab.sensor.io])
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0


def test_how_to_raw_decoding_blocks_run_and_print_what_they_say(monkeypatch):
    text = (ROOT / "docs" / "how-to" / "raw-decoding.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 4
    monkeypatch.chdir(ROOT)
    namespace: dict[str, object] = {}
    checked = 0
    for block in blocks:
        for line in block.splitlines():
            if "# -> " in line:
                checked += 1
                assert line.strip().startswith("print(")
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            exec(compile(block, "raw-decoding.md", "exec"), namespace)
        printed = buf.getvalue().splitlines()
        wanted = [ln.split("# -> ")[1].strip() for ln in block.splitlines() if "# -> " in ln]
        assert printed == wanted
    assert checked >= 7
