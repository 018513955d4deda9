"""Water fit: parameter recovery on sessions simulated by uwlab, surrogate accuracy, units.

The sessions: the board of fixtures/calib_sessions at 4 poses rendered once per test
module by the current uwlab.model.render (so the tests follow the model as it evolves),
through the sensor model with a per-test seed.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

import uwlab.model.multiple as mm
from uwlab.calibrate.fit_frames import FrameInput, bin_camera, build_observations, prepare_frames
from uwlab.calibrate.fit_parameters import ParameterSpace, parse_fix, phase_to_x
from uwlab.calibrate.registration import Pose, board_plane
from uwlab.calibrate.surrogate import build_surrogate
from uwlab.calibrate.surrogate_table import lagrange4
from uwlab.calibrate.water_fit import FitOptions, fit_water
from uwlab.errors import CalibrationError, InputError
from uwlab.model import render
from uwlab.optics.phase import HenyeyGreenstein
from uwlab.optics.water import Water
from uwlab.scene import load_board, load_rig, load_water
from uwlab.scene.scene import Scene
from uwlab.sensor.model import radiance_to_dn

HERE = Path(__file__).resolve().parents[2] / "fixtures" / "calib_sessions"
#: judging criteria of issue 5 at moderate water
C_REL_TOL = 0.03
B_REL_TOL = 0.10
G_ABS_TOL = 0.05
#: the surrogate must reproduce direct renders (block means) to this relative error
SURROGATE_REL_TOL = 2e-3  # well below the likelihood's 1 % model-error term
SURROGATE_P95_TOL = 1e-3


@pytest.fixture(scope="module")
def session():
    rig = load_rig(HERE / "rig.toml")
    water = load_water(HERE / "water.toml")
    board = load_board(HERE / "board.toml")
    import sys

    sys.path.insert(0, str(HERE))
    from make_fixtures import EXPOSURES, POSES

    from uwlab.calibrate.fit_sim import centred_tvec, pose_from_rt, simulate_frames

    poses = [pose_from_rt(rv, centred_tvec(board, d, rv)) for d, rv in POSES]
    _, rads = simulate_frames(rig, water, board, poses, exposures_s=EXPOSURES, rng=0)
    data = {
        "radiance": np.stack(rads),
        "R": np.stack([p.R for p in poses]),
        "t": np.stack([p.t for p in poses]),
        "exposure_s": np.array(EXPOSURES),
    }
    return rig, water, board, data


def noisy_frames(session, seed, n=None):
    rig, _, _, data = session
    gen = np.random.default_rng(seed)
    out = []
    for i in range(data["radiance"].shape[0] if n is None else n):
        t = float(data["exposure_s"][i])
        dn = radiance_to_dn(
            data["radiance"][i], dataclasses.replace(rig.sensor, exposure_s=t), rng=gen
        )
        out.append(
            FrameInput(
                f"f{i}",
                dn,
                t,
                rig.sensor.gain_e,
                list(rig.lights),
                pose=Pose(data["R"][i], data["t"][i], 0.0, 0),
            )
        )
    return out


def truth_of(session):
    rig, water, _, _ = session
    ch = ("R", "G", "B")
    t = {f"c_{c}": float(water.extinction[i]) for i, c in enumerate(ch)}
    t |= {f"w_{c}": float(water.albedo[i]) for i, c in enumerate(ch)}
    t |= {f"b_{c}": float(water.scattering[i]) for i, c in enumerate(ch)}
    t |= {f"k_{c}": float(rig.sensor.k[i]) for i, c in enumerate(ch)}
    t["g"] = 0.9
    return t


def run_fit(session, seed, steps):
    rig, _, board, _ = session
    # these sessions are uwlab renders, which point-sample the board texture at pixel
    # centres (issue 10 item 6): fit them with the pixel-centre classes they were made with
    frames, skipped, cam = prepare_frames(
        noisy_frames(session, seed), board, rig.camera, rig.sensor, bin_factor=1, footprint=False
    )
    assert not skipped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opts = FitOptions(
            steps=steps,
            walkers=32,
            seed=seed,
            k_ref=np.asarray(rig.sensor.k),
            board_shadow=False,  # render() has no visibility term either
            orders=rig.orders or "multiple",  # the rig's [model] orders, as the CLI does
        )
        return fit_water(frames, board, cam, opts)


#: a single seed's miss, in posterior sd (from the 95 % interval's width): with 13
#: calibrated intervals one of them misses its 95 % bound about half the time, so one seed
#: checks only gross over-confidence (a 3.5 sd miss: 0.6 % over 13); the 68 % and 95 %
#: coverage is the SBC's (tests/calibrate/test_water_fit_sbc.py, slow)
MAX_Z = 3.5


def check_recovery(fit, truth):
    s = fit.summary()
    failures = []
    for name in [*fit.space.free, "b_R", "b_G", "b_B"]:
        lo, hi, med = s[name]["p2_5"], s[name]["p97_5"], s[name]["median"]
        z = abs(med - truth[name]) / max((hi - lo) / 3.92, 1e-300)
        if z > MAX_Z:
            failures.append(
                f"{name}: truth {truth[name]:.5g}, median {med:.5g}, 95 % [{lo:.5g}, {hi:.5g}]"
                f" ({z:.1f} sd)"
            )
    for ch in "RGB":
        c = s[f"c_{ch}"]["median"]
        assert abs(c / truth[f"c_{ch}"] - 1) < C_REL_TOL, (ch, c)
        b = s[f"b_{ch}"]["median"]
        assert abs(b / truth[f"b_{ch}"] - 1) < B_REL_TOL, (ch, b)
    assert abs(s["g"]["median"] - truth["g"]) < G_ABS_TOL
    assert not failures, failures


def test_recovery_single_seed(session):
    fit = run_fit(session, seed=11, steps=500)
    print("windows", fit.windows, "warnings", fit.warnings)
    print("fit seconds", {k: round(v, 1) for k, v in fit.seconds.items()}, "tau", fit.tau.round(1))
    check_recovery(fit, truth_of(session))
    assert 0.1 < float(np.mean(fit.acceptance)) < 0.9
    assert np.all(np.isfinite(fit.tau))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [21, 22, 23])
def test_recovery_several_seeds(session, seed):
    fit = run_fit(session, seed=seed, steps=1500)
    check_recovery(fit, truth_of(session))


@pytest.mark.parametrize(
    "orders", ["single", "multiple", "multiple-one-volume-order", "multiple-every-peak-order"]
)
def test_surrogate_matches_direct_renders(session, orders, monkeypatch):
    """Block means of render() at random parameter points vs the surrogate, for both model
    orders (every order: the same similar waters, SimilarWaters.of, as render()), with
    the volume light's second order (DOUBLE_BACKSCATTER) on ("multiple", and with every
    order of the peak) and off ("multiple-one-volume-order").

    With the pixel-centre classes (``footprint=False``: render() point-samples the texture
    too) and on the board only (the surrogate's open water sees the board's shadow, which
    render() has no term for; both are checked against reftrace in
    test_water_fit_reftrace.py)."""
    rig, _, board, data = session
    # every order of the peak's spread (off by default): render() and the tables with it
    peak_orders = orders == "multiple-every-peak-order"
    # every order: two frames tabulated side by side by two worker processes
    # (surrogate_pool; the switches resolved in this process), compared on the second
    n_frames = 2 if orders in ("multiple", "multiple-one-volume-order") else 1
    double = orders != "multiple-one-volume-order"
    orders = "single" if orders == "single" else "multiple"
    monkeypatch.setattr(mm, "PEAK_ORDERS", peak_orders)
    monkeypatch.setattr(mm, "DOUBLE_BACKSCATTER", double)
    rig = dataclasses.replace(rig, orders=orders)
    fi = n_frames - 1
    frames, _, cam = prepare_frames(
        noisy_frames(session, 3, n=n_frames),
        board,
        rig.camera,
        rig.sensor,
        bin_factor=1,
        footprint=False,
    )
    obs = build_observations(frames, block=6, board=board)
    # the layout of the fit's second (sampling) table: c0 /1.3 .. x1.3, x0 +/- 0.25
    c0 = np.array([0.5, 0.4, 0.45])
    windows = [(c / 1.3, c * 1.3) for c in c0]
    xc = float(phase_to_x("hg", 0.85))
    w_windows = [(0.2, 0.8)] * 3  # every order: the tables also span w
    sur = build_surrogate(
        frames,
        obs,
        board,
        cam,
        phase="hg",
        c_windows=windows,
        x_window=(xc - 0.25, xc + 0.25),
        orders=orders,
        w_windows=w_windows,
        workers=n_frames,
    )
    gen = np.random.default_rng(7)
    errs = []
    for _ in range(2):
        c = np.array([gen.uniform(lo * 1.1, hi * 0.9) for lo, hi in windows])
        w = gen.uniform(0.2, 0.8, 3)
        g = float(gen.uniform(0.78, 0.9))
        water = Water(c * (1 - w), c * w, HenyeyGreenstein(g))
        plane = board_plane(board, frames[fi].registration.R, frames[fi].registration.t)
        out = render(Scene(rig, water, [plane]))
        assert ("multiple" in out) == (orders == "multiple")
        ref = out["total"].reshape(-1, 3).astype(np.float64)
        of_frame = obs.frame == fi
        ref_obs = np.array(
            [ref[m].mean(axis=0) for m, k in zip(obs.members, of_frame, strict=True) if k]
        )
        got = sur.radiance(c[None], (c * w)[None], np.array([phase_to_x("hg", g)]))[0][of_frame]
        rel = np.abs(got - ref_obs) / np.maximum(ref_obs, 1e-12)
        errs.append(rel[(ref_obs > 1e-3 * ref_obs.max()) & (obs.kind[of_frame] == 1)[:, None]])
    e = np.concatenate(errs)
    print(
        f"surrogate vs render: max {e.max():.2e}, p95 {np.percentile(e, 95):.2e}, "
        f"median {np.median(e):.2e}"
    )
    assert e.max() < SURROGATE_REL_TOL, e.max()
    assert np.percentile(e, 95) < SURROGATE_P95_TOL


def test_lagrange4_is_exact_for_cubics():
    x0, dx, n = -1.0, 0.25, 12
    nodes = x0 + dx * np.arange(n)
    f = lambda x: 0.3 * x**3 - x**2 + 2 * x - 5  # noqa: E731
    xs = np.array([-1.0, -0.9, 0.13, 1.2, nodes[-1]])
    i, w, inside = lagrange4(x0, dx, n, xs)
    vals = np.sum(f(nodes[i[:, None] + np.arange(4)]) * w, axis=1)
    np.testing.assert_allclose(vals, f(xs), rtol=1e-12, atol=1e-12)
    assert inside.all()
    assert not lagrange4(x0, dx, n, np.array([nodes[-1] + 0.01]))[2][0]


def test_surrogate_interpolation_is_exact_for_bicubics():
    """The compiled Lagrange gathers (fit_kernels) reproduce polynomials of degree 3 in
    log c and in x from their nodes, walker by walker (each in its own cell)."""
    from uwlab.calibrate.surrogate_table import UniformGrid, _interp_c, _interp_cx

    gc = UniformGrid.spanning(-1.5, -0.2, 9)
    gx = UniformGrid.spanning(1.0, 1.8, 7)
    m = 5
    amp = np.arange(1, m + 1, dtype=np.float64)[:, None, None]

    def f(lc, x):
        return amp * (0.3 * lc**3 - lc**2 * x + 2 * x**3 - 0.5 * x + 1.0)

    cc, xx = np.meshgrid(gc.nodes, gx.nodes, indexing="ij")
    table = f(cc[None], xx[None])  # (M, n_c, n_x)
    gen = np.random.default_rng(3)
    lc = gen.uniform(gc.lo, gc.hi, 40)
    x = gen.uniform(gx.lo, gx.hi, 40)
    ix, wx, _ = lagrange4(gx.x0, gx.dx, gx.n, x)
    got = _interp_cx(table, gc, lc, gx, ix, wx)  # (W, M)
    want = f(lc[None, :, None], x[None, :, None])[:, :, 0].T
    np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11)
    # in log c alone, with a trailing axis of 2
    t1 = np.stack([table[:, :, 2], 2 * table[:, :, 2]], axis=-1)  # (M, n_c, 2)
    got1 = _interp_c(t1, gc, lc)  # (W, M, 2)
    want1 = f(lc[None, :, None], gx.nodes[2])[:, :, 0].T
    np.testing.assert_allclose(got1[..., 0], want1, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(got1[..., 1], 2 * want1, rtol=1e-11, atol=1e-11)


def test_student_t_sum_is_the_t_log_density():
    """The compiled likelihood sum against scipy's Student-t log density with the
    likelihood's variance (sensor noise + coherent model error + per-pixel error over
    n_eff), over the used observations only."""
    from scipy.stats import t as student_t

    from uwlab.calibrate.fit_kernels import student_t_sum

    gen = np.random.default_rng(5)
    w, m, c = 3, 50, 3
    mu = gen.uniform(-5, 400, (w, m, c))
    obs = mu[0] + gen.normal(0, 8, (m, c))
    gain = gen.uniform(0.5, 3, m)
    n_eff = gen.integers(1, 40, m).astype(np.float64)
    const_var = gen.uniform(1, 10, m)
    use = gen.uniform(size=m) > 0.2
    nu, eps, px = 5.0, 0.02, 0.05
    scale2 = 0.82
    from scipy.special import gammaln

    t_norm = float(gammaln((nu + 1) / 2) - gammaln(nu / 2) - 0.5 * np.log(nu * np.pi))
    got = student_t_sum(mu, obs, gain, n_eff, const_var, use, eps, px, scale2, nu, t_norm)
    var = gain[:, None] * np.maximum(mu, 0) / n_eff[:, None] + const_var[:, None]
    var = (var + (eps * mu) ** 2 + (px * mu) ** 2 / n_eff[:, None]) * scale2
    want = student_t.logpdf(obs[None], df=nu, loc=mu, scale=np.sqrt(var))[:, use].sum(axis=(1, 2))
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_bin_camera_pixel_centres():
    rig = load_rig(HERE / "rig.toml")
    cam = rig.camera
    small = bin_camera(cam, 4)
    assert small.shape == (cam.height // 4, cam.width // 4)
    # the centre of binned pixel (0, 0) is the mean of full-res pixel centres 0..3
    full = cam.rays_at(np.array([1.5]), np.array([1.5])).reshape(3)
    np.testing.assert_allclose(
        small.rays_at(np.array([0.0]), np.array([0.0])).reshape(3), full, atol=1e-12
    )


def test_parse_fix_and_degeneracy(session):
    k = np.array([1.0, 2.0, 3.0])
    fx = parse_fix(["k=rig", "g=0.9", "c=0.5,0.4,0.3"], ("R", "G", "B"), "hg", k)
    assert fx["k_G"] == 2.0 and fx["g"] == 0.9 and fx["c_B"] == 0.3
    with pytest.raises(InputError, match="unknown parameter"):
        parse_fix(["q=1"], ("R", "G", "B"), "hg", k)
    with pytest.raises(InputError, match=r"\[0.3, 0.98\]"):
        parse_fix(["g=0.995"], ("R", "G", "B"), "hg", k)
    rig, _, board, _ = session
    frames, _, cam = prepare_frames(
        noisy_frames(session, 1, n=2), board, rig.camera, rig.sensor, bin_factor=1
    )
    with pytest.raises(CalibrationError, match="degenerate"):
        fit_water(
            frames, board, cam, FitOptions(fixed={"k_R": 1e6}, free_light_scale=True, steps=20)
        )
    with pytest.raises(CalibrationError, match="at least 3"):
        fit_water(frames, board, cam, FitOptions(steps=20, min_frames=3))


def test_parameter_space_round_trip():
    sp = ParameterSpace(("R", "G", "B"), "ff", np.ones(3) * 1e6, {"light_scale": 1.0})
    vals = {
        "c_R": 0.5,
        "c_G": 0.4,
        "c_B": 0.3,
        "w_R": 0.2,
        "w_G": 0.5,
        "w_B": 0.7,
        "B": 0.02,
        "k_R": 1e6,
        "k_G": 2e6,
        "k_B": 3e6,
    }
    theta = np.array([sp.to_coord(n, vals[n]) for n in sp.free])
    back = sp.unpack(theta[None])
    for n, v in vals.items():
        assert back[n][0] == pytest.approx(v, rel=1e-12)
    assert back["light_scale"][0] == 1.0


def test_howto_python_blocks_run(capsys):
    import re

    root = Path(__file__).resolve().parents[2]
    text = (root / "docs" / "how-to" / "calibrate-water.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks
    ns: dict[str, object] = {}
    for code in blocks:
        exec(compile(code, "calibrate-water.md", "exec"), ns)
    out = capsys.readouterr().out
    assert "(0.02, 6.0)" in out and "'k_G': 1200000.0" in out
