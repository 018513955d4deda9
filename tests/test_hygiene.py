"""Lint and type checks of the package, run by the test command (STYLE.md)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(cmd), cwd=ROOT, capture_output=True, text=True, timeout=600)


@pytest.mark.skipif(shutil.which("ruff") is None, reason="ruff is part of the dev extra")
def test_ruff_lint_clean():
    res = _run("ruff", "check", "uwlab", "tests", "bench")
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.skipif(shutil.which("ruff") is None, reason="ruff is part of the dev extra")
def test_ruff_format_clean():
    res = _run("ruff", "format", "--check", "uwlab")
    assert res.returncode == 0, res.stdout + res.stderr


def test_mypy_clean():
    res = _run(sys.executable, "-m", "mypy", "uwlab")
    assert res.returncode == 0, res.stdout + res.stderr
