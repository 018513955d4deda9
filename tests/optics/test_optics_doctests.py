"""The docstring examples of uwlab.optics run (so they cannot rot)."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["phase", "config", "spectral", "jerlov", "water"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(f"uwlab.optics.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
