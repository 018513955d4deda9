"""The surrogate's polynomial expansions in log (surrogate_parts.expand_log).

Session 6: the ff-7x5 all-orders fit stopped on emcee's "Probability function returned
NaN". The peak-spread mean of E_sc of a water observation beside the board (frame d1.5)
vanished at some phase / c nodes: its log was the floor (log 1e-300 = -690.8) there and
about -5 at the others, and the polynomial through those values in log reached +inf on
the table's nodes, so the expected DN was -inf and the Student-t term NaN.
"""

from __future__ import annotations

import numpy as np

from uwlab.calibrate.surrogate_parts import LOG_TINY, expand_log, lagrange_at


def test_smooth_line_is_expanded_in_log_exactly():
    # exp(a + b t) is a polynomial (degree 1) in log: the cubic in log reproduces it
    nodes = np.linspace(-1.2, -0.6, 4)
    targets = np.linspace(-1.2, -0.6, 9)
    w = lagrange_at(nodes, targets)
    logs = np.array([[0.3 - 2.0 * nodes], [-4.0 + 1.5 * nodes]])  # (2, 1, 4)
    out = expand_log(logs, w, axis=2)
    assert out.shape == (2, 1, 9)
    np.testing.assert_allclose(out[0, 0], 0.3 - 2.0 * targets, atol=1e-12)
    np.testing.assert_allclose(out[1, 0], -4.0 + 1.5 * targets, atol=1e-12)


def test_vanishing_line_stays_finite_and_exact_in_value():
    # t^2 on t = 0, 1, 2, 3: zero at the first node (the floor in log). The polynomial in
    # log through (-690.8, 0, log 4, log 9) overshoots to +44 (exp: ~1e19 for values
    # <= 9); the expansion in value reproduces t^2 (a cubic reproduces a quadratic)
    nodes = np.arange(4.0)
    targets = np.linspace(0.0, 3.0, 13)
    w = lagrange_at(nodes, targets)
    vals = nodes**2
    logs = np.log(np.maximum(vals, 1e-300))[None]  # (1, 4)
    naive = logs @ w
    assert naive.max() > 40.0  # what the pre-fix expansion gave
    out = expand_log(logs, w, axis=1)[0]
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(np.exp(out[1:]), targets[1:] ** 2, rtol=1e-10)
    assert out[0] == LOG_TINY  # zero stays the floor


def test_the_session_6_line_no_longer_overflows():
    # the two-step expansion (c, then phase) of a line that vanishes at the first c node
    # (on d1.5 the table's finer layouts overshot to +529 and +inf; here to +81)
    xn = np.linspace(0.0, 1.0, 4)
    wx = lagrange_at(xn, np.linspace(0.0, 1.0, 7))
    cn = np.linspace(0.0, 1.0, 3)
    wc = lagrange_at(cn, np.linspace(0.0, 1.0, 9))
    logs = np.full((1, 3, 4), -5.0)
    logs[0, 0, :] = LOG_TINY
    naive = np.einsum("mab,ai,bj->mij", logs, wc, wx)
    assert naive.max() > 80.0  # exp(): 1e35 times the line's scale
    out = expand_log(expand_log(logs, wc, 1), wx, 2)
    assert np.all(np.isfinite(np.exp(out)))
    assert np.exp(out).max() <= 2.0 * np.exp(-5.0)
