"""The shared dot-test helper: it passes a true adjoint pair and catches a wrong one."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.model.linops import dottest


def test_matrix_and_its_transpose_pass():
    a = np.random.default_rng(0).standard_normal((5, 3))
    lhs, rhs = dottest(lambda x: a @ x, lambda y: a.T @ y, (3,), (5,), rtol=1e-12)
    assert lhs == pytest.approx(rhs, rel=1e-12)


def test_wrong_adjoint_fails():
    a = np.random.default_rng(0).standard_normal((4, 4))
    with pytest.raises(AssertionError, match="dot test failed"):
        dottest(lambda x: a @ x, lambda y: a @ y, (4,), draw="normal")


def test_wrong_adjoint_shape_fails():
    a = np.ones((2, 3))
    with pytest.raises(AssertionError, match="shape"):
        dottest(lambda x: a @ x, lambda y: y, (3,), (2,))


def test_docstring_example():
    import doctest

    import uwlab.model.linops

    res = doctest.testmod(uwlab.model.linops)
    assert res.attempted > 0 and res.failed == 0
