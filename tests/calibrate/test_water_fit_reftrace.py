"""The water fit on sessions uwlab did not render (issue 9).

fixtures/reftrace_sessions: two tank sessions rendered by the independent path tracer
../shared/reftrace (single-scattering tags 1 + 2 + 3 + 4, the physics of uwlab's model;
board textures from cv2.aruco's own generateImage). See make_sessions.py there for the
scenes and the exact commands. Sensor noise (model.md's sensor model) is drawn here.

Stage check (fast): the fit's forward model at the *true* parameters against the
reference's noise-free observations, per frame and kind (board / open water). Recovery
(slow): the whole fit, poses detected, against the issue's bar.

Every order (issue 10 item 3): the sessions rendered again with ``--max-depth 64``
(``all_orders`` in frames.npz, make_sessions.py ``collect-orders``), open water included.
The fit uses the model's orders (FitOptions.orders): "single" on the single-scattering
control, "multiple" on the all-orders data; one helper (:func:`fit_and_compare`) fits and
compares every case of :data:`RECOVERY_CASES`.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from uwlab.calibrate.fit_frames import FrameInput, build_observations, prepare_frames
from uwlab.calibrate.fit_parameters import phase_to_x
from uwlab.calibrate.fit_sim import pose_from_rt
from uwlab.calibrate.surrogate import build_surrogate
from uwlab.calibrate.water_fit import FitOptions, fit_water
from uwlab.optics.phase import HenyeyGreenstein
from uwlab.scene import load_rig, load_water
from uwlab.scene.board_file import load_board

ROOT = Path(__file__).resolve().parents[2] / "fixtures" / "reftrace_sessions"
SESSIONS = ("hg-9x6", "ff-7x5")
#: the issue's bar
C_REL_TOL = 0.03
B_REL_TOL = 0.10
G_ABS_TOL = 0.03
K_REL_TOL = 0.05
#: the forward model at the truth against the reference (noise-free block means): the
#: median over a frame's board / water observations, and the worst frame
STAGE_MEDIAN_TOL = 0.02


def load_session(name: str, data: str = "single"):
    """rig, water, board, plan entries and radiance (F, H, W, 3) of the frames of ``data``:
    "single" (the single-scattering control) or "all" (every scattering order)."""
    d = ROOT / name
    rig = load_rig(d / "rig.toml")
    water = load_water(d / "water.toml")
    board = load_board(d / "board.toml")
    key_names, key_rad = ("names", "single") if data == "single" else ("all_names", "all_orders")
    with np.load(d / "frames.npz") as z:
        single = z[key_rad].astype(np.float64)
        names = [str(n) for n in z[key_names]]
    by_name = {e["name"]: e for e in json.loads((d / "plan.json").read_text())["frames"]}
    plan = [by_name[n] for n in names]
    return rig, water, board, plan, single


def frame_inputs(session, *, seed: int | None, poses: bool, open_water: bool = False):
    """FrameInputs in DN with sensor noise of ``seed`` (None: noise-free); the open-water
    frames (no board in the plan) only with ``open_water``, declared as such."""
    rig, _, _, plan, single = session
    s = rig.sensor
    gen = np.random.default_rng(seed)
    out = []
    for e, rad in zip(plan, single, strict=True):
        if "rvec" not in e and not open_water:
            continue
        lam = np.asarray(s.k)[None, None] * rad * e["exposure_s"]
        if seed is None:
            dn = s.black_level + s.gain_e * lam
        else:
            dn = (
                s.black_level
                + s.gain_e * gen.poisson(lam)
                + gen.normal(0, s.read_noise_dn, lam.shape)
            )
            dn = np.clip(np.round(dn), 0, s.white_level)
        ow = "rvec" not in e
        pose = pose_from_rt(e["rvec"], e["tvec"]) if poses and not ow else None
        out.append(
            FrameInput(
                e["name"],
                dn,
                e["exposure_s"],
                s.gain_e,
                list(rig.lights),
                pose=pose,
                open_water=ow,
            )
        )
    return out


def phase_truth(water):
    if isinstance(water.phase, HenyeyGreenstein):
        return "hg", "g", float(water.phase.g)
    return "ff", "B", float(water.phase.backscatter_fraction())


@pytest.mark.parametrize("name", SESSIONS)
def test_forward_model_at_truth_matches_reference(name):
    session = load_session(name)
    rig, water, board, _, _ = session
    frames, skipped, cam = prepare_frames(
        frame_inputs(session, seed=None, poses=True)[:1], board, rig.camera, rig.sensor
    )
    assert not skipped
    obs = build_observations(frames, block=6, board=board)
    kind, _, pv = phase_truth(water)
    x = float(phase_to_x(kind, pv))
    c = water.extinction
    sur = build_surrogate(
        frames,
        obs,
        board,
        cam,
        phase=kind,
        c_windows=[(v / 1.2, v * 1.2) for v in c],
        x_window=(x - 0.1, x + 0.1),
        n_x=4,
        n_c_scatter=4,
        n_c_direct=4,
    )
    rad = sur.radiance(c[None], water.scattering[None], np.array([x]))[0]
    scale = np.array([frames[i].gain_e * frames[i].exposure_s for i in obs.frame])[:, None]
    ratio = obs.observed / (rad * scale * np.asarray(rig.sensor.k)[None])
    for fi, f in enumerate(frames):
        for kd in (0, 1):
            sel = (obs.frame == fi) & (obs.kind == kd)
            assert sel.sum() >= 10, (f.name, kd, sel.sum())
            med = np.median(ratio[sel], axis=0) - 1
            print(name, f.name, "board" if kd else "water", sel.sum(), np.round(med, 4))
            assert np.all(np.abs(med) < STAGE_MEDIAN_TOL), (f.name, kd, med)
    # the white parts of the board are used (the pre-issue-9 fit kept only black squares)
    assert np.sum((obs.kind == 1) & (obs.albedo[:, 1] > 0.5)) >= 20


#: recovery cases: (session, data, model orders, sensor-noise seed, with the open water)
RECOVERY_CASES = [
    pytest.param("hg-9x6", "single", "single", 5, False, id="hg-9x6-single"),
    pytest.param("ff-7x5", "single", "single", 5, False, id="ff-7x5-single"),
    # session 6, with the volume light's second order: c +0.1 / +0.8 / +1.1 %, b +1.6 / +1.6
    # / +1.7 %, k -0.4 / -0.2 / -0.1 %, g 0.8804 (was c_B +3.4 % without it, session 4)
    pytest.param("hg-9x6", "all", "multiple", 7, True, id="hg-9x6-all-orders"),
    pytest.param(
        "ff-7x5",
        "all",
        "multiple",
        7,
        True,
        id="ff-7x5-all-orders",
        marks=pytest.mark.xfail(
            strict=True,
            reason="session 6 (second order on, d1.5 registered, 4 board frames and the open "
            "water): the first NaN log-probability (the E_sc spread table of a d1.5 water "
            "observation +inf from a log expansion through the -690.8 floor) is fixed "
            "(expand_log); the sampler still stops on a NaN, now at c 0.64 / 0.28 / 0.41 "
            "(truth 0.75 / 0.59 / 0.63), w 0.26 (truth 0.6 / 0.85 / 0.87), log B -4.79: the "
            "MAP is far off. Cause: the same d1.5 water observation (1526): its MS_ESC_SPREAD "
            "slot still reaches +650 in log (other slots -6 .. 1.5), so spread_mean_esc "
            "itself gives ~e^650 there; mu 5e165 DN (mu^2 overflows: NaN); model error "
            "estimated at its 0.5 ceiling. Not a completed recovery. At the truth "
            "the open water is -0.9 / -0.9 / -0.9 % (water-fit.md)",
        ),
    ),
]


def fit_and_compare(name, data, orders, seed, open_water, *, steps=1200):
    """Fit the session (poses detected, sensor noise of ``seed``) with the model's
    ``orders``; return the messages and whether every parameter is within the bar."""
    session = load_session(name, data)
    rig, water, board, _, _ = session
    frames, skipped, cam = prepare_frames(
        frame_inputs(session, seed=seed, poses=False, open_water=open_water),
        board,
        rig.camera,
        rig.sensor,
    )
    print("skipped", [(s.name, s.reason) for s in skipped])
    assert len(frames) >= 3 and sum(f.open_water for f in frames) == int(open_water)
    kind, pname, pv = phase_truth(water)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_water(
            frames,
            board,
            cam,
            FitOptions(
                phase=kind, steps=steps, seed=3, k_ref=np.asarray(rig.sensor.k), orders=orders
            ),
        )
    s = fit.summary()
    msgs, ok = [], True
    for i, ch in enumerate("RGB"):
        for par, truth, tol in (
            ("c", water.extinction[i], C_REL_TOL),
            ("b", water.scattering[i], B_REL_TOL),
            ("k", rig.sensor.k[i], K_REL_TOL),
        ):
            m = s[f"{par}_{ch}"]["median"]
            msgs.append(f"{par}_{ch} {m:.4g} truth {truth:.4g} ({m / truth - 1:+.1%})")
            ok &= bool(abs(m / truth - 1) < tol)
    m = s[pname]["median"]
    msgs.append(f"{pname} {m:.4f} truth {pv:.4f}")
    # g within 0.03; Fournier-Forand's backscatter fraction B within 15 % (relative)
    ok &= bool(abs(m - pv) < G_ABS_TOL if kind == "hg" else abs(m / pv - 1) < 0.15)
    print(name, data, orders, "\n".join(msgs))
    return msgs, ok


@pytest.mark.slow
@pytest.mark.parametrize(("name", "data", "orders", "seed", "open_water"), RECOVERY_CASES)
def test_recovery_on_reference_session(name, data, orders, seed, open_water):
    """The whole fit on an independent session against the issue's bar: the
    single-scattering model on the single-scattering control (board frames), the
    all-orders model on every order (board frames and the open water)."""
    msgs, ok = fit_and_compare(name, data, orders, seed, open_water)
    assert ok, msgs


def truth_stage(session, frames, cam, orders):
    """The fit's model at the true water (W, M, C) and the observations, in radiance."""
    rig, water, board, _, _ = session
    obs = build_observations(frames, block=6, board=board)
    kind, _, pv = phase_truth(water)
    x = float(phase_to_x(kind, pv))
    c, w = water.extinction, water.albedo
    sur = build_surrogate(
        frames,
        obs,
        board,
        cam,
        phase=kind,
        c_windows=[(v / 1.2, v * 1.2) for v in c],
        x_window=(x - 0.1, x + 0.1),
        n_x=4,
        n_c_scatter=4,
        n_c_direct=4,
        orders=orders,
        w_windows=[(v / 1.2, min(0.99, v * 1.2)) for v in w],
    )
    rad = sur.radiance(c[None], water.scattering[None], np.array([x]))[0]
    scale = np.array([frames[i].gain_e * frames[i].exposure_s for i in obs.frame])[:, None]
    return obs, obs.observed / (scale * np.asarray(rig.sensor.k)[None]), rad


@pytest.mark.slow
def test_board_frames_all_orders_stage():
    """The all-orders model at the true water against reftrace's every order on the board
    frames: the board (sums over each frame's board blocks) within 2 % (measured with the
    volume light's second order, the default: -0.13 to +0.09 %; without it -0.1 to -0.6 %),
    the water beside the board (medians of its observations) within 10 % (measured: +6.3
    to +6.5 % at 0.6 m, +1.4 to +1.7 % at 1.4 m, the model darker; without the second
    order +6.7 to +7.0 % and +3.2 to +4.5 %; +64 % at 0.6 m while the surrogate kept the
    peak's spread off the water; docs/explanation/water-fit.md)."""
    session = load_session("hg-9x6", "all")
    rig, water, board, plan, rad = session
    sel = [i for i, e in enumerate(plan) if e["name"] in ("d0.6", "d1.4")]
    two = (rig, water, board, [plan[i] for i in sel], rad[sel])
    frames, skipped, cam = prepare_frames(
        frame_inputs(two, seed=None, poses=True), board, rig.camera, rig.sensor
    )
    assert not skipped
    obs, seen, model = truth_stage(two, frames, cam, "multiple")
    boards, waters = [], []
    for fi in range(len(frames)):
        b = (obs.frame == fi) & (obs.kind == 1)
        w = (obs.frame == fi) & (obs.kind == 0)
        assert w.sum() >= 20
        boards.append(seen[b].sum(axis=0) / model[b].sum(axis=0) - 1)
        waters.append(np.median(seen[w] / model[w], axis=0) - 1)
        print(frames[fi].name, "board: sum observed / sum model - 1", np.round(boards[-1], 4))
        print(frames[fi].name, "water: median observed / model - 1", np.round(waters[-1], 4))
    assert all(np.all(np.abs(r) < 0.02) for r in boards), boards
    assert all(np.all(np.abs(r) < 0.10) for r in waters), waters


@pytest.mark.parametrize("name", SESSIONS)
def test_open_water_all_orders_backscatter_stage(name):
    """Open water seen with every order (no board: backscatter only, the frame the fit
    used to drop): the all-orders model at the true water is within 2 % of reftrace's sum
    of all orders (block medians; measured with the volume light's second order, the
    default: hg -0.24 / -0.29 / -0.26 %, ff -0.88 / -0.88 / -0.94 %; without it +1.9 ..
    +3.2 %), single scattering falls short of it by a fifth or more (hg: observed +26 /
    +39 / +46 %, ff: +57 / +78 / +87 %)."""
    session = load_session(name, "all")
    rig, _, board, plan, rad = session
    sel = [i for i, e in enumerate(plan) if "rvec" not in e]
    assert len(sel) == 1
    one = (rig, session[1], board, [plan[sel[0]]], rad[sel[0] : sel[0] + 1])
    frames, skipped, cam = prepare_frames(
        frame_inputs(one, seed=None, poses=True, open_water=True), board, rig.camera, rig.sensor
    )
    assert not skipped and frames[0].open_water
    meds = {}
    for orders in ("single", "multiple"):
        obs, seen, model = truth_stage(one, frames, cam, orders)
        assert np.all(obs.kind == 0) and obs.n_obs >= 100
        meds[orders] = np.median(seen / model, axis=0) - 1
        print(orders, "observed / model - 1 (R, G, B):", np.round(meds[orders], 4))
    assert np.all(np.abs(meds["multiple"]) < 0.02), meds
    assert np.all(meds["single"] > 0.20), meds
