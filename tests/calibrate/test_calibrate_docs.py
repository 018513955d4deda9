"""The examples in the calibration docs and docstrings run."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("doc", ["how-to/calibrate-camera.md", "reference/board-file.md"])
def test_doc_python_blocks_run(doc: str, monkeypatch, capsys) -> None:
    text = (ROOT / "docs" / doc).read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks
    monkeypatch.chdir(ROOT)
    namespace: dict[str, object] = {}
    for code in blocks:  # blocks of one page share a namespace, like a reader's session
        exec(compile(code, doc, "exec"), namespace)
    assert capsys.readouterr().out.strip()
