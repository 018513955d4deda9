"""The all-orders surrogate's open-water observations beside a board against render().

The model spreads the light the board sends into the forward peak over the image
(uwlab.model.multiple, PeakSpreadBlur): the water pixels next to a bright board get a halo.
The surrogate once kept that spread on board observations only; on the reftrace hg-9x6
session its water observations beside the board were then 64 % (0.6 m) darker than the
all-orders reference at the true water (docs/explanation/water-fit.md). Here: block means
of one ``render()`` with every order against the surrogate at the same water, on the
water observations of a board frame (``board_shadow=False``: render() has no visibility
term) as well as on the board.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import uwlab.model.multiple as mm
from uwlab.calibrate.fit_frames import FrameInput, build_observations, prepare_frames
from uwlab.calibrate.fit_parameters import phase_to_x
from uwlab.calibrate.fit_sim import centred_tvec, pose_from_rt
from uwlab.calibrate.registration import Pose, board_plane
from uwlab.calibrate.surrogate import build_surrogate
from uwlab.model import render
from uwlab.optics.phase import HenyeyGreenstein
from uwlab.optics.water import Water
from uwlab.scene import load_board, load_rig
from uwlab.scene.scene import Scene
from uwlab.sensor.model import radiance_to_dn

HERE = Path(__file__).resolve().parents[2] / "fixtures" / "calib_sessions"
#: as test_calibrate_water_fit.py's surrogate check on the board
REL_TOL = 2e-3


#: measured with the volume light's second order (session 6)
SECOND_ORDER_MISS = (
    "with DOUBLE_BACKSCATTER (the default) the water beside the board is 0.7-1.7 % off at "
    "two observations (max R / G / B 0.83 / 1.49 / 1.74 %; the board 6.5e-4): the "
    "surrogate's L2 table (3 c2 x 2 phase nodes of double_backscatter) against the "
    "model's L2, which is not a smooth function of each channel's c2 alone (its panels "
    "follow the clearest channel; water-fit.md); without it 2e-3 holds"
)


@pytest.mark.parametrize(
    "double",
    [
        pytest.param(True, marks=pytest.mark.xfail(strict=True, reason=SECOND_ORDER_MISS)),
        False,
    ],
)
def test_water_beside_board_gets_the_peak_spread(double, monkeypatch):
    monkeypatch.setattr(mm, "DOUBLE_BACKSCATTER", double)
    rig = dataclasses.replace(load_rig(HERE / "rig.toml"), orders="multiple")
    board = load_board(HERE / "board.toml")
    # a near, slightly tilted board: much open water around it, a bright halo
    rv = [0.1, -0.15, 0.0]
    pose = pose_from_rt(rv, centred_tvec(board, 0.9, rv))
    water = Water(
        np.array([0.30, 0.12, 0.10]), np.array([0.25, 0.28, 0.32]), HenyeyGreenstein(0.88)
    )
    plane = board_plane(board, pose.R, pose.t)
    out = render(Scene(rig, water, [plane]))
    assert "multiple" in out
    t = 0.004
    dn = radiance_to_dn(out["total"], dataclasses.replace(rig.sensor, exposure_s=t), noise=False)
    frames, skipped, cam = prepare_frames(
        [
            FrameInput(
                "f0", dn, t, rig.sensor.gain_e, list(rig.lights), pose=Pose(pose.R, pose.t, 0.0, 0)
            )
        ],
        board,
        rig.camera,
        rig.sensor,
        bin_factor=1,
        footprint=False,
    )
    assert not skipped
    obs = build_observations(frames, block=6, board=board)
    c, w = water.extinction, water.albedo
    x = float(phase_to_x("hg", 0.88))
    sur = build_surrogate(
        frames,
        obs,
        board,
        cam,
        phase="hg",
        c_windows=[(v / 1.2, v * 1.2) for v in c],
        x_window=(x - 0.1, x + 0.1),
        n_x=4,
        n_c_scatter=4,
        n_c_direct=4,
        orders="multiple",
        w_windows=[(v / 1.2, min(0.99, v * 1.2)) for v in w],
        board_shadow=False,
    )
    ref = out["total"].reshape(-1, 3).astype(np.float64)
    ref_obs = np.array([ref[m].mean(axis=0) for m in obs.members])
    got = sur.radiance(c[None], water.scattering[None], np.array([x]))[0]
    rel = np.abs(got / ref_obs - 1)
    water_obs = obs.kind == 0
    assert water_obs.sum() >= 20
    # the halo: water observations within a few blocks of the board hold far more than
    # the backscatter of open water far from it
    print(
        "surrogate vs render, water beside the board: max",
        np.round(rel[water_obs].max(axis=0), 5),
        "board: max",
        np.round(rel[~water_obs].max(axis=0), 5),
    )
    assert rel[water_obs].max() < REL_TOL
    assert rel[~water_obs].max() < REL_TOL
