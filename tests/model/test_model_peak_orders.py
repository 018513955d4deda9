"""Every order of the forward peak's spread: Poisson weights, n-fold kernels, lamp profiles
(closed forms: the Poisson sum, variance additivity of convolution, the sphere integral)."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.model.beam_spread import quasi_direct_irradiance, spread_profiles
from uwlab.model.multiple import PSI_C, peak_kernel, peak_psf_profile
from uwlab.model.peak_orders import n_orders, order_kernels, order_weights
from uwlab.model.tables import LightTable
from uwlab.optics import FournierForand, HenyeyGreenstein
from uwlab.scene import Light, SpotProfile
from uwlab.scene.lights import IsotropicProfile


def test_order_weights_sum_to_the_peak_share_and_are_poisson():
    m = np.array([0.0, 0.3, 1.0, 3.0, 6.0])
    w = order_weights(m, n_orders(float(m.max())))
    np.testing.assert_allclose(w.sum(axis=0), 1 - np.exp(-m), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(w[1], np.exp(-m) * m**2 / 2, rtol=1e-12)  # n = 2, not the tail
    assert n_orders(3.0) >= 9  # Poisson(3) beyond 8: 0.4 %


def test_order_weights_and_orders_match_scipy_poisson():
    """The recursion and the tail (no scipy.stats at start-up) against scipy's Poisson."""
    from scipy.stats import poisson

    m = np.concatenate([[0.0], np.geomspace(1e-6, 60.0, 400)])
    for n in (1, 2, 5, 12):
        k = np.arange(1, n + 1)[:, None]
        ref = poisson.pmf(k, m[None])
        ref[-1] += poisson.sf(n, m)
        np.testing.assert_allclose(order_weights(m, n), ref, rtol=1e-9, atol=1e-15)
    for x in m[1:]:
        want = next((n for n in range(1, 12) if poisson.sf(n, x) <= 2e-3), 12)
        assert n_orders(float(x)) == want, x


def _second_moment(k: np.ndarray) -> float:
    r = k.shape[0] // 2
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return float(np.sum(k * (x * x + y * y)))


@pytest.mark.parametrize("phase", [HenyeyGreenstein(0.9), FournierForand(1.10, 3.5835)])
def test_n_fold_kernels_add_their_variances(phase):
    k1 = peak_kernel(phase, 40.0, 400)
    ks = order_kernels(k1, 4, 400)
    v1 = _second_moment(k1)
    for n, k in enumerate(ks, start=1):
        assert k.sum() == pytest.approx(1.0)
        assert np.all(k >= 0)
        # the sum of n independent offsets: variance n * var(K) (zero mean, radial)
        assert _second_moment(k) == pytest.approx(n * v1, rel=1e-6)


def _sphere_integral(theta: np.ndarray, p: np.ndarray) -> float:
    return float(np.trapezoid(2 * np.pi * p * np.sin(theta), theta))


def test_spread_profiles_keep_the_lamps_power_and_an_isotropic_lamp():
    spot = Light([0.0, 0.0, 0.0], [0, 0, 1], [1.0], SpotProfile(np.radians(20), np.radians(30)))
    iso = Light([0.0, 0.0, 0.0], [0, 0, 1], [1.0], IsotropicProfile())
    lt = LightTable.of([spot, iso])
    sp = spread_profiles(lt, peak_psf_profile(HenyeyGreenstein(0.9), PSI_C), n=3)
    theta = np.linspace(0.0, np.pi, lt.profile.shape[1])
    power = _sphere_integral(theta, lt.profile[0])
    for n in range(3):
        # a radial kernel on the sphere moves light, it neither makes nor loses any
        assert _sphere_integral(theta, sp[n, 0]) == pytest.approx(power, rel=5e-3)
        np.testing.assert_allclose(sp[n, 1], 1.0, atol=1e-9)
    # beyond the cut-off only spread light arrives, more with every order
    i = np.searchsorted(theta, np.radians(33))
    assert lt.profile[0, i] == 0.0 and 0 < sp[0, 0, i] < sp[1, 0, i] < sp[2, 0, i]


def test_quasi_direct_irradiance_of_an_isotropic_lamp_is_exp_c1():
    """Isotropic lamp: the spread changes nothing, E = I cos / s^2 exp(-c1 s)."""
    lt = LightTable.of([Light([0.1, 0.0, 0.0], [0, 0, 1], [2.0, 3.0], IsotropicProfile())])
    pts = np.array([[0.0, 0.0, 1.0], [0.5, 0.2, 2.0]])
    nrm = np.tile([0.0, 0.0, -1.0], (2, 1))
    c, c1 = np.array([1.0, 2.0]), np.array([0.4, 0.9])
    sp = spread_profiles(lt, peak_psf_profile(HenyeyGreenstein(0.9), PSI_C), n=n_orders(3.0))
    e = quasi_direct_irradiance(pts, nrm, lt, sp, c, c1)
    v = lt.position[0] - pts
    s = np.linalg.norm(v, axis=1)
    cos_inc = np.einsum("ij,ij->i", nrm, v) / s
    expect = lt.intensity[0][None] * (cos_inc / s**2)[:, None] * np.exp(-s[:, None] * c1)
    np.testing.assert_allclose(e, expect, rtol=1e-6)


# ----------------------------------------------- the all-orders model with every peak order


@pytest.fixture
def every_peak_order(monkeypatch):
    import uwlab.model.multiple as mm

    monkeypatch.setattr(mm, "PEAK_ORDERS", True)


def test_every_peak_order_operator_is_the_renderer_and_passes_the_dot_test(every_peak_order):
    from uwlab.model import build_operator, render
    from uwlab.model.linops import dottest
    from uwlab.optics import Water
    from uwlab.optics.phase import Petzold
    from uwlab.scene import Camera, Plane, Rig, Scene

    cam = Camera(24, 18, 22.0, 22.0, 11.5, 8.5)
    light = Light([0.2, 0.0, 0.0], [-0.1, 0.0, 1.0], [10.0, 10.0], SpotProfile(0.5, 0.7))
    plane = Plane([0.0, 0.0, 1.2], [1, 0, 0], [0, 1, 0], (3.0, 3.0), albedo=[0.6, 0.3])
    water = Water([0.2, 0.3], [1.5, 1.2], Petzold(), ("G", "B"))  # b f D up to 1.6
    scene = Scene(Rig(cam, [light]), water, [plane])
    op = build_operator(scene)
    assert len(op.blur.kernels) > 1  # several orders of the peak
    albedo = np.broadcast_to(np.array([0.6, 0.3]), op.shape).copy()
    np.testing.assert_allclose(op.apply(albedo), render(scene)["total"], rtol=1e-4)
    dottest(op.forward, op.adjoint, op.shape)


def test_every_peak_order_is_closer_to_every_order_of_the_path_tracer(monkeypatch):
    """fronto-hg-tau1 (reftrace, fixtures/multiple): block median / p90 of |model / all
    orders - 1| 1.8 % / 4.7 % with one peak scattering, 1.2 % / 2.9 % with every order."""
    from pathlib import Path

    import uwlab.model.multiple as mm
    from uwlab.model import render
    from uwlab.scene import load_scene

    d = Path(__file__).resolve().parents[2] / "fixtures" / "multiple" / "fronto-hg-tau1"
    ref = np.load(d / "blocks.npy").astype(np.float64).mean(axis=0).sum(axis=2)
    scene = load_scene(d / "scene.toml")

    def errors() -> np.ndarray:
        t = render(scene)["total"].astype(np.float64)
        b = t.reshape(6, 8, 8, 8, -1).mean(axis=(1, 3))
        return np.abs(b / ref - 1)

    monkeypatch.setattr(mm, "PEAK_ORDERS", False)
    one = errors()
    monkeypatch.setattr(mm, "PEAK_ORDERS", True)
    every = errors()
    assert np.median(every) <= 0.03 and np.percentile(every, 90) <= 0.08
    assert np.percentile(every, 90) < np.percentile(one, 90) - 0.01
    assert np.median(every) < np.median(one)


def test_spread_orders_is_the_sum_of_each_orders_own_spread():
    """One FFT size for every order (the water fit's tables) = each order spread on its own
    (PeakOrdersBlur's way), also where the sources reach the image border."""
    from uwlab.model.peak_orders import spread_orders
    from uwlab.model.peak_spread import PeakSpread

    shape = (30, 40)
    ks = order_kernels(peak_kernel(HenyeyGreenstein(0.9), 20.0, 25), 3, 25)
    gen = np.random.default_rng(1)
    srcs = [gen.uniform(0.0, 1.0, (shape[0] * shape[1], 2)) for _ in ks]
    for s in srcs:
        s.reshape(*shape, 2)[:, :10] = 0.0  # zero beside a bright region at the border
    got = spread_orders(srcs, [ks], shape)[0]
    ref = sum(PeakSpread(k, shape).apply(s) for k, s in zip(ks, srcs, strict=True))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5 * float(np.max(ref)))


def test_weights_per_delta_are_poisson_over_delta_and_smooth_at_zero():
    from uwlab.model.peak_orders import weights_per_delta

    d = np.array([0.5, 1.0, 2.0])
    w = weights_per_delta(0.3, d, 4)
    np.testing.assert_allclose(w * 0.3, order_weights(0.3 * d, 4), rtol=1e-12)
    # the limit at delta = 0: the first order's weight is D, the others vanish
    np.testing.assert_allclose(
        weights_per_delta(1e-7, d, 4), weights_per_delta(0.0, d, 4), atol=1e-6
    )
    assert np.all(weights_per_delta(0.0, d, 4)[1:] == 0.0)
