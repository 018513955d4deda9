"""Footprint pattern and board shadow of the water fit (issue 9): closed forms."""

from __future__ import annotations

import logging

import cv2
import numpy as np

from uwlab.calibrate.fit_footprint import footprint_pattern, shadow_interval
from uwlab.calibrate.fit_sampler import convergence
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera


def test_shadow_interval_closed_form():
    # board 0.2 x 0.2 m fronto-parallel at z = 1 around the axis, light at x = -0.25;
    # the ray x = 0.15 z passes beside the board and enters the shadow where it meets the
    # line from the light through the board's right edge (x = -0.25 + 0.35 z): z = 1.25;
    # it runs parallel to the left-edge line, so it never leaves
    R = np.eye(3)
    t = np.array([-0.1, -0.1, 1.0])
    d = np.array([[0.15, 0.0, 1.0], [0.5, 0.0, 1.0], [0.0, 0.15, 1.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t_in, t_out = shadow_interval(
        d, np.array([-0.25, 0.0, 0.0]), R, t, (0.2, 0.2), np.ones(3, bool)
    )
    assert abs(t_in[0] / (1.25 * np.sqrt(1 + 0.15**2)) - 1) < 0.005
    assert np.isinf(t_out[0])
    # x = 0.5 z: the shadow's far edge x = -0.25 + 0.35 z never reaches it
    assert np.isnan(t_in[1])
    # y = 0.15 z beside the board in y: the shadow spans |y| <= 0.1 z, never reached
    assert np.isnan(t_in[2])


def test_footprint_pattern_conserves_the_white_area():
    board = Board((5, 4), 0.05, 0.037, "DICT_4X4_50", albedo_white=(0.8,), albedo_black=(0.05,))
    cam = Camera(120, 90, 100.0, 100.0, 59.5, 44.5)
    z = 0.9
    t = np.array([-0.125, -0.1, z])
    pattern, cover = footprint_pattern(board, cam, np.eye(3), t, n=8)
    px_area = (z / cam.fx) ** 2
    white_m2 = float(np.nansum(pattern * cover)) * px_area
    # independent: cv2's own board image at 0.1 mm per pixel
    cb = cv2.aruco.CharucoBoard((5, 4), 0.05, 0.037, cv2.aruco.getPredefinedDictionary(0))
    cb.setLegacyPattern(False)
    img = cb.generateImage((2500, 2000), marginSize=0, borderBits=1)
    white_ref = float(np.mean(img > 127)) * 0.25 * 0.2
    assert abs(white_m2 / white_ref - 1) < 0.01, (white_m2, white_ref)
    assert abs(float(cover.sum()) * px_area / (0.25 * 0.2) - 1) < 0.01
    full = cover >= 1
    assert np.all((pattern[full] >= 0) & (pattern[full] <= 1))


def test_convergence_check_prints_nothing(capfd, caplog):
    chain = np.random.default_rng(0).standard_normal((100, 8, 2)).cumsum(axis=0)
    with caplog.at_level(logging.WARNING):
        tau, msg = convergence(chain, 10)
    out, err = capfd.readouterr()
    assert err == "" and out == ""
    # emcee's own text does not leave emcee (without the guard it propagates to the root
    # logger, whose last-resort handler prints it on stderr)
    assert not [r for r in caplog.records if r.name.startswith("emcee")]
    assert msg is not None and "autocorrelation" in msg
    assert np.all(np.isfinite(tau))
