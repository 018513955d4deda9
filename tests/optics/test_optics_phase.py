"""Phase functions: normalisation, moments and published reference values."""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate

from uwlab.errors import ConfigError
from uwlab.optics.phase import (
    FournierForand,
    HenyeyGreenstein,
    Isotropic,
    Petzold,
    Tabulated,
    TwoTermHG,
    psi_from_mu,
)

NORM_TOL = 1e-9  # normalisation of smooth phase functions by the module's quadrature
QUAD_TOL = 1e-7  # agreement with an independent adaptive quadrature
FF_REL_TOL = 5e-4  # published FF values carry 4-5 significant digits
PETZOLD_DATA = "/work/shared/data/petzold_avg_particle_eoplus_shade_rad_sr-1.txt"


def independent_moment(phase, fn=lambda m: 1.0, lo=0.0, hi=np.pi):
    """2 pi int fn(cos psi) p sin psi dpsi by scipy.quad in t = log psi (+ analytic tail)."""

    def f(t):
        psi = np.exp(t)
        return 2 * np.pi * float(phase.at_angle(psi)) * np.sin(psi) * psi * fn(np.cos(psi))

    if lo == 0.0:
        a = 1e-12
        # p ~ psi^k below 1e-12: tail 2 pi p(a) a^2 / (2 + k), fn(1)
        pa, pb = float(phase.at_angle(a)), float(phase.at_angle(2 * a))
        k = np.log(pb / pa) / np.log(2)
        tail = 2 * np.pi * pa * a * a / (2 + k) * fn(1.0)
    else:
        a, tail = lo, 0.0
    edges = np.unique(np.concatenate([np.geomspace(a, hi, 40), [hi]]))
    total = tail
    for x0, x1 in zip(edges[:-1], edges[1:], strict=True):
        total += integrate.quad(f, np.log(x0), np.log(x1), epsabs=1e-14, epsrel=1e-12)[0]
    return total


# ---------------------------------------------------------------- Henyey-Greenstein
@pytest.mark.parametrize("g", [-0.9, -0.3, 0.0, 0.5, 0.8, 0.924, 0.99])
def test_hg_normalised_and_mean_cosine_is_g(g):
    hg = HenyeyGreenstein(g)
    assert hg.normalisation() == pytest.approx(1.0, abs=NORM_TOL)
    assert hg._moment(lambda m: m) == pytest.approx(g, abs=NORM_TOL)
    assert independent_moment(hg) == pytest.approx(1.0, abs=QUAD_TOL)
    assert hg.mean_cosine() == g


@pytest.mark.parametrize(("g", "published"), [(0.924, 0.01699), (0.8, 0.05070)])
def test_hg_backscatter_published(g, published):
    hg = HenyeyGreenstein(g)
    assert hg.backscatter_fraction() == pytest.approx(published, abs=5e-6)
    # and the closed form agrees with quadrature of p over the back hemisphere
    assert independent_moment(hg, lo=np.pi / 2) == pytest.approx(
        hg.backscatter_fraction(), rel=1e-8
    )


def test_hg_backscatter_near_zero_g_is_continuous():
    assert HenyeyGreenstein(0.0).backscatter_fraction() == 0.5
    assert HenyeyGreenstein(1e-10).backscatter_fraction() == pytest.approx(0.5, abs=1e-9)
    assert HenyeyGreenstein(1e-6).backscatter_fraction() == pytest.approx(
        independent_moment(HenyeyGreenstein(1e-6), lo=np.pi / 2), abs=1e-10
    )


def test_hg_closed_form_values_and_vectorised():
    g = 0.7
    hg = HenyeyGreenstein(g)
    mu = np.array([[-1.0, 0.0], [0.5, 1.0]])
    expect = (1 - g * g) / (4 * np.pi * (1 + g * g - 2 * g * mu) ** 1.5)
    np.testing.assert_allclose(hg(mu), expect, rtol=1e-14)
    np.testing.assert_allclose(hg.at_angle(np.arccos(mu)), expect, rtol=1e-12)
    assert hg(mu).dtype == np.float64 and hg(mu).shape == (2, 2)


@given(st.floats(min_value=-0.995, max_value=0.995))
@settings(max_examples=40, deadline=None)
def test_hg_normalised_for_any_g(g):
    hg = HenyeyGreenstein(g)
    assert hg.normalisation() == pytest.approx(1.0, abs=NORM_TOL)
    assert hg._moment(lambda m: m) == pytest.approx(g, abs=NORM_TOL)
    assert hg._moment(lambda m: np.ones_like(m), lo=np.pi / 2) == pytest.approx(
        hg.backscatter_fraction(), abs=1e-10
    )


@pytest.mark.parametrize("g", [1.0, -1.0, 1.5, float("nan")])
def test_hg_rejects_bad_g(g):
    with pytest.raises(ConfigError, match="phase.g"):
        HenyeyGreenstein(g)


def test_isotropic():
    iso = Isotropic()
    assert iso(np.zeros(3)) == pytest.approx(np.full(3, 1 / (4 * np.pi)))
    assert iso.normalisation() == pytest.approx(1.0, abs=NORM_TOL)
    assert iso.mean_cosine() == 0.0 and iso.backscatter_fraction() == 0.5


# ---------------------------------------------------------------- two-term HG
@given(
    st.floats(min_value=-0.99, max_value=0.99),
    st.floats(min_value=-0.99, max_value=0.99),
    st.floats(min_value=0.0, max_value=1.0),
)
@settings(max_examples=30, deadline=None)
def test_two_term_hg_moments(g1, g2, alpha):
    tt = TwoTermHG(g1, g2, alpha)
    assert tt.normalisation() == pytest.approx(1.0, abs=NORM_TOL)
    assert tt._moment(lambda m: m) == pytest.approx(alpha * g1 + (1 - alpha) * g2, abs=1e-9)
    assert tt.mean_cosine() == pytest.approx(alpha * g1 + (1 - alpha) * g2, abs=1e-15)
    assert tt._moment(lambda m: np.ones_like(m), lo=np.pi / 2) == pytest.approx(
        tt.backscatter_fraction(), abs=1e-10
    )


def test_two_term_hg_is_the_mixture():
    mu = np.linspace(-1, 1, 11)
    tt = TwoTermHG(0.9, -0.4, 0.75)
    expect = 0.75 * HenyeyGreenstein(0.9)(mu) + 0.25 * HenyeyGreenstein(-0.4)(mu)
    np.testing.assert_allclose(tt(mu), expect, rtol=1e-14)


@pytest.mark.parametrize(
    ("args", "key"),
    [
        ((0.9, 0.1, 1.2), "phase.alpha"),
        ((1.0, 0.1, 0.5), "phase.g1"),
        ((0.9, -1.0, 0.5), "phase.g2"),
    ],
)
def test_two_term_hg_rejects(args, key):
    with pytest.raises(ConfigError, match=key):
        TwoTermHG(*args)


# ---------------------------------------------------------------- Fournier-Forand
FF_PUBLISHED = {
    0.1: 2075.1,
    1.0: 72.78,
    10.0: 1.0962,
    30.0: 0.07306,
    90.0: 0.004193,
    180.0: 0.002858,
}


@pytest.mark.parametrize(("deg", "value"), list(FF_PUBLISHED.items()))
def test_ff_published_values(deg, value):
    ff = FournierForand(1.10, 3.5835)
    psi = np.deg2rad(deg)
    assert float(ff.at_angle(psi)) == pytest.approx(value, rel=FF_REL_TOL)
    assert float(ff(np.cos(psi))) == pytest.approx(value, rel=FF_REL_TOL)


def test_ff_published_backscatter_and_normalisation():
    ff = FournierForand(1.10, 3.5835)
    assert ff.backscatter_fraction() == pytest.approx(0.01831, abs=5e-6)
    assert independent_moment(ff, lo=np.pi / 2) == pytest.approx(
        ff.backscatter_fraction(), rel=1e-9
    )
    assert ff.normalisation() == pytest.approx(1.0, abs=1e-9)
    assert independent_moment(ff) == pytest.approx(1.0, abs=QUAD_TOL)
    assert ff.mean_cosine() == pytest.approx(independent_moment(ff, lambda m: m), abs=QUAD_TOL)


def _ff_mpmath(n, mu, psi, dps=60):
    """The Mobley et al. (2002) formula at high precision (independent oracle)."""
    with mpmath.workdps(dps):
        n, mu, psi = mpmath.mpf(n), mpmath.mpf(mu), mpmath.mpf(psi)
        nu = (3 - mu) / 2
        s2 = mpmath.sin(psi / 2) ** 2
        d = 4 / (3 * (n - 1) ** 2) * s2
        d180 = 4 / (3 * (n - 1) ** 2)
        t1 = (nu * (1 - d) - (1 - d**nu) + (d * (1 - d**nu) - nu * (1 - d)) / s2) / (
            4 * mpmath.pi * (1 - d) ** 2 * d**nu
        )
        t2 = (
            (1 - d180**nu)
            / (16 * mpmath.pi * (d180 - 1) * d180**nu)
            * (3 * mpmath.cos(psi) ** 2 - 1)
        )
        return float(t1 + t2)


@pytest.mark.parametrize(("n", "mu"), [(1.10, 3.5835), (1.05, 4.2), (1.2, 3.2), (1.8, 4.9)])
def test_ff_against_high_precision_including_delta_one_and_tiny_angles(n, mu):
    ff = FournierForand(n, mu)
    psi1 = 2 * np.arcsin(np.sqrt(3 * (n - 1) ** 2 / 4))  # delta = 1 here
    rel = np.array([-0.5, -0.03, -0.0201, -0.0199, -1e-3, -1e-7, 1e-7, 1e-3, 0.0199, 0.0201, 0.2])
    angles = np.concatenate([[1e-9, 1e-6, 1e-3, 0.3, 2.0, np.pi], psi1 * (1 + rel)])
    angles = angles[angles <= np.pi]
    got = ff.at_angle(angles)
    expect = np.array([_ff_mpmath(n, mu, a) for a in angles])
    np.testing.assert_allclose(got, expect, rtol=1e-9)


def test_ff_forward_limit_is_infinite_and_power_law():
    ff = FournierForand(1.10, 3.5835)
    assert np.isinf(ff(1.0)) and np.isinf(ff.at_angle(0.0))
    p1, p2 = ff.at_angle(np.array([1e-7, 2e-7]))
    assert np.log(p2 / p1) / np.log(2) == pytest.approx(3.5835 - 5, abs=1e-4)


@given(st.floats(min_value=1.01, max_value=2.0), st.floats(min_value=3.05, max_value=4.95))
@settings(max_examples=25, deadline=None)
def test_ff_normalised_positive_and_b_consistent(n, mu):
    ff = FournierForand(n, mu)
    assert ff.normalisation() == pytest.approx(1.0, abs=1e-6)
    p = ff.at_angle(np.linspace(1e-6, np.pi, 2001))
    assert np.all(np.isfinite(p)) and np.all(p > 0)
    assert ff._moment(lambda m: np.ones_like(m), lo=np.pi / 2) == pytest.approx(
        ff.backscatter_fraction(), rel=1e-8
    )


@pytest.mark.parametrize("b", [0.005, 0.01831, 0.05, 0.12])
def test_ff_from_backscatter_fraction(b):
    ff = FournierForand.from_backscatter_fraction(b)
    assert ff.mu == 3.5835
    assert ff.backscatter_fraction() == pytest.approx(b, rel=1e-10)
    assert ff._moment(lambda m: np.ones_like(m), lo=np.pi / 2) == pytest.approx(b, rel=1e-8)


def test_ff_from_petzold_backscatter_gives_petzold_fit():
    assert FournierForand.from_backscatter_fraction(0.01831).n == pytest.approx(1.10, abs=2e-4)


@pytest.mark.parametrize("b", [0.0, 0.4, -0.1, float("nan")])
def test_ff_from_backscatter_fraction_out_of_range(b):
    with pytest.raises(ConfigError, match="phase.backscatter_fraction"):
        FournierForand.from_backscatter_fraction(b)


@pytest.mark.parametrize(
    ("n", "mu", "key"),
    [(1.0, 3.5, "phase.n"), (2.5, 3.5, "phase.n"), (1.1, 3.0, "phase.mu"), (1.1, 5.0, "phase.mu")],
)
def test_ff_rejects(n, mu, key):
    with pytest.raises(ConfigError, match=key):
        FournierForand(n, mu)


# ---------------------------------------------------------------- Petzold
def test_petzold_published_properties():
    pz = Petzold()
    raw = np.loadtxt(PETZOLD_DATA)
    # the raw table integrates to 1 (published 1.000): the renormalisation is tiny
    assert pz.scale == pytest.approx(1.0, abs=1e-3)
    assert pz.normalisation() == pytest.approx(1.0, abs=1e-12)
    assert independent_moment(pz) == pytest.approx(1.0, abs=1e-6)
    assert pz.mean_cosine() == pytest.approx(0.924, abs=1e-3)
    assert pz.backscatter_fraction() == pytest.approx(0.0183, abs=1e-4)
    # reproduces the table at its knots (up to the renormalisation)
    np.testing.assert_allclose(pz.at_angle(raw[:, 0]), raw[:, 1] * pz.scale, rtol=1e-12)
    assert raw.shape == (55, 2)


def test_petzold_forward_power_law_below_01_deg():
    pz = Petzold()
    psi0 = np.deg2rad(0.1)
    x = np.array([psi0 / 100, psi0 / 10])
    np.testing.assert_allclose(pz.at_angle(x), pz.at_angle(psi0) * (x / psi0) ** -1.346, rtol=1e-12)


def test_petzold_log_log_between_knots():
    pz = Petzold()
    raw = np.loadtxt(PETZOLD_DATA)
    (x0, p0), (x1, p1) = raw[30], raw[31]
    xm = np.sqrt(x0 * x1)  # log-midpoint: p is the geometric mean
    assert float(pz.at_angle(xm)) == pytest.approx(np.sqrt(p0 * p1) * pz.scale, rel=1e-12)


# ---------------------------------------------------------------- user tables
def test_tabulated_constant_is_isotropic():
    t = Tabulated([0.0, 90.0, 180.0], [3.0, 3.0, 3.0], interpolation="linear")
    assert t.scale == pytest.approx(1 / (4 * np.pi * 3.0), rel=1e-12)
    np.testing.assert_allclose(t(np.linspace(-1, 1, 7)), 1 / (4 * np.pi), rtol=1e-12)
    assert t.mean_cosine() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(("interp", "tol"), [("loglog", 5e-4), ("linear", 2e-3)])
def test_tabulated_hg_table_reproduces_hg_moments(interp, tol):
    hg = HenyeyGreenstein(0.6)
    deg = np.concatenate([[0.0], np.geomspace(0.01, 180.0, 400)])
    t = Tabulated(deg, 7.0 * hg.at_angle(np.deg2rad(deg)), interpolation=interp)
    assert t.normalisation() == pytest.approx(1.0, abs=1e-12)
    assert t.scale == pytest.approx(1 / 7.0, rel=tol)
    assert t.mean_cosine() == pytest.approx(0.6, abs=tol)
    assert t.backscatter_fraction() == pytest.approx(hg.backscatter_fraction(), rel=tol)


def test_tabulated_extensions():
    t = Tabulated([10.0, 90.0], [2.0, 1.0])  # loglog, held constant outside
    assert float(t.at_angle(np.deg2rad(5.0))) == pytest.approx(2.0 * t.scale)
    assert float(t.at_angle(np.deg2rad(170.0))) == pytest.approx(1.0 * t.scale)
    # 2 pi [2 (1 - cos 10deg) + int_10^90 2 (psi/psi0)^k sin + 1 * (1 - cos 90 deg)] = 1/scale
    k = np.log(0.5) / np.log(9.0)
    inner = integrate.quad(
        lambda x: 2 * (x / np.deg2rad(10)) ** k * np.sin(x), np.deg2rad(10), np.pi / 2
    )[0]
    total = 2 * np.pi * (2 * (1 - np.cos(np.deg2rad(10))) + inner + 1.0)
    assert t.scale == pytest.approx(1 / total, rel=1e-10)


@pytest.mark.parametrize(
    ("angles", "values", "key"),
    [
        ([0.0], [1.0], "phase.angles_deg"),
        ([0.0, 10.0], [1.0], "phase.values"),
        ([10.0, 5.0], [1.0, 1.0], "phase.angles_deg"),
        ([0.0, 190.0], [1.0, 1.0], "phase.angles_deg"),
        ([-1.0, 10.0], [1.0, 1.0], "phase.angles_deg"),
        ([0.0, 10.0], [1.0, -1.0], "phase.values"),
        ([0.0, 10.0], [0.0, 0.0], "phase.values"),
        ([0.0, 10.0], [1.0, 0.0], "phase.values"),  # zero not allowed in loglog
        ([0.0, float("nan")], [1.0, 1.0], "phase.angles_deg"),
        (["a", 1.0], [1.0, 1.0], "phase.angles_deg"),
    ],
)
def test_tabulated_bad_tables(angles, values, key):
    with pytest.raises(ConfigError, match=key):
        Tabulated(angles, values)


def test_tabulated_bad_interpolation():
    with pytest.raises(ConfigError, match="phase.interpolation"):
        Tabulated([0.0, 180.0], [1.0, 1.0], interpolation="cubic")


# ---------------------------------------------------------------- tables for the renderer
PHASES = [
    Isotropic(),
    HenyeyGreenstein(0.95),
    HenyeyGreenstein(-0.5),
    TwoTermHG(0.98, -0.2, 0.9),
    FournierForand(1.10, 3.5835),
    FournierForand(1.03, 3.2),
    Petzold(),
]


@pytest.mark.parametrize("phase", PHASES, ids=lambda p: repr(p))
def test_lookup_table_accuracy_and_normalisation(phase):
    tab = phase.lookup_table(2048)
    psi, p = phase.tabulate_psi(2048)
    np.testing.assert_array_equal(tab.psi, psi)
    assert psi[0] == 0.0 and psi[1] == pytest.approx(1e-5) and psi[-1] == np.pi
    assert np.all(np.diff(psi) > 0) and psi.dtype == p.dtype == np.float64
    assert np.all(np.isfinite(p)) and np.all(p > 0)
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(0, np.pi, 20000), np.geomspace(1e-5, 1e-2, 200)])
    rtol = 2e-3 if isinstance(phase, Petzold) else 5e-4  # Petzold: kinks at its knots
    np.testing.assert_allclose(tab(x), phase.at_angle(x), rtol=rtol)
    np.testing.assert_allclose(tab(psi), p, rtol=1e-12)
    # the table as interpolated (including the forward cone) carries all the probability
    xx = np.concatenate([np.linspace(0, 1e-5, 4001), np.geomspace(1e-5, np.pi, 200001)[1:]])
    total = np.trapezoid(2 * np.pi * np.sin(xx) * tab(xx), xx)
    assert total == pytest.approx(1.0, abs=2e-5)


def test_psi_from_mu_accurate_near_forward():
    mu = np.array([1.0 - 2.0**-50, 1.0 - 1e-12, 1.0 - 1e-6, 0.3, -0.999999])
    expect = [float(mpmath.acos(mpmath.mpf(float(m)))) for m in mu]
    np.testing.assert_allclose(psi_from_mu(mu), expect, rtol=1e-13)
