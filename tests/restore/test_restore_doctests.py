"""The docstring examples of the restoration modules run (docs cannot rot)."""

from __future__ import annotations

import doctest

import pytest

import uwlab.restore.noise
import uwlab.restore.solvers


@pytest.mark.parametrize("module", [uwlab.restore.solvers, uwlab.restore.noise])
def test_docstring_examples(module):
    res = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0
