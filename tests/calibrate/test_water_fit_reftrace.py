"""The water fit on sessions uwlab did not render (issue 9).

fixtures/reftrace_sessions: two tank sessions rendered by the independent path tracer
../shared/reftrace (single-scattering tags 1 + 2 + 3 + 4, the physics of uwlab's model;
board textures from cv2.aruco's own generateImage). See make_sessions.py there for the
scenes and the exact commands. Sensor noise (model.md's sensor model) is drawn here.

Stage check (fast): the fit's forward model at the *true* parameters against the
reference's noise-free observations, per frame and kind (board / open water). Recovery
(slow): the whole fit, poses detected, against the issue's bar.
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


def load_session(name: str):
    d = ROOT / name
    rig = load_rig(d / "rig.toml")
    water = load_water(d / "water.toml")
    board = load_board(d / "board.toml")
    with np.load(d / "frames.npz") as z:
        single = z["single"].astype(np.float64)
        names = [str(n) for n in z["names"]]
    by_name = {e["name"]: e for e in json.loads((d / "plan.json").read_text())["frames"]}
    plan = [by_name[n] for n in names]
    return rig, water, board, plan, single


def frame_inputs(session, *, seed: int | None, poses: bool):
    rig, _, _, plan, single = session
    s = rig.sensor
    gen = np.random.default_rng(seed)
    out = []
    for e, rad in zip(plan, single, strict=True):
        if "rvec" not in e:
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
        pose = pose_from_rt(e["rvec"], e["tvec"]) if poses else None
        out.append(
            FrameInput(e["name"], dn, e["exposure_s"], s.gain_e, list(rig.lights), pose=pose)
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


@pytest.mark.slow
@pytest.mark.parametrize("name", SESSIONS)
def test_recovery_on_reference_session(name):
    session = load_session(name)
    rig, water, board, _, _ = session
    frames, skipped, cam = prepare_frames(
        frame_inputs(session, seed=5, poses=False), board, rig.camera, rig.sensor
    )
    print("skipped", [(s.name, s.reason) for s in skipped])
    assert len(frames) >= 3
    kind, pname, pv = phase_truth(water)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_water(
            frames,
            board,
            cam,
            FitOptions(phase=kind, steps=1200, seed=3, k_ref=np.asarray(rig.sensor.k)),
        )
    s = fit.summary()
    msgs = []
    for i, ch in enumerate("RGB"):
        for par, truth, tol in (
            ("c", water.extinction[i], C_REL_TOL),
            ("b", water.scattering[i], B_REL_TOL),
            ("k", rig.sensor.k[i], K_REL_TOL),
        ):
            m = s[f"{par}_{ch}"]["median"]
            msgs.append(f"{par}_{ch} {m:.4g} truth {truth:.4g} ({m / truth - 1:+.1%})")
            assert abs(m / truth - 1) < tol, msgs
    m = s[pname]["median"]
    if kind == "hg":
        assert abs(m - pv) < G_ABS_TOL, (m, pv)
    else:
        assert abs(m / pv - 1) < 0.15, (m, pv)
    print("\n".join(msgs))
