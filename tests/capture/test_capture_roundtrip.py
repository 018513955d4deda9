"""Frames fed back through the model with their recorded metadata reproduce the radiance.

The session directory alone (rig.toml, water.toml, board.toml, sidecars) is used to
rebuild each frame's scene; the DN are inverted by hand with the sidecar's exposure,
gain_e, k and black level, and compared with the re-rendered radiance in units of the
sensor noise predicted from shot + read + quantisation noise.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from uwlab.capture import iter_frames, load_plan, run_session
from uwlab.capture.cameras import SimulatedCamera
from uwlab.capture.firmware_server import PtyServer
from uwlab.capture.lights import SerialLightController
from uwlab.scene import load_rig, load_water
from uwlab.scene.board_file import load_board
from uwlab.scene.scene import Rig, Scene
from uwlab.scene.surfaces import Plane

ROOT = Path(__file__).resolve().parents[2]
Z_MEAN_TOL = 0.05  # |mean z| over ~10^5 samples (std of the mean ~ 0.003)
Z_STD_TOL = 0.08  # |std z - 1|


def rebuild_scene(session: Path, side: dict) -> Scene:
    """The scene of one frame, from the session files only (independent of uwlab.capture)."""
    rig = load_rig(session / "rig.toml")
    water = load_water(session / "water.toml")
    lights = [lt.scaled(side["lights"][lt.name]["output"]) for lt in rig.lights]
    surfaces = []
    if side["target"] is not None:
        board = load_board(session / "board.toml")
        r, _ = cv2.Rodrigues(np.array(side["target"]["rvec"], dtype=np.float64))
        t = np.array(side["target"]["tvec"])
        w, h = board.size_m
        tpm = min(
            8.0 * rig.camera.fx / max(t[2], 0.05), 4000.0
        )  # texture density of the sim camera
        surfaces.append(
            Plane(
                center=t + r @ [w / 2, h / 2, 0],
                u_axis=r[:, 0],
                v_axis=r[:, 1],
                size=(w, h),
                albedo=board.render_texture(tpm, supersample=2).astype(np.float64),
            )
        )
    return Scene(Rig(rig.camera, lights, rig.sensor), water, surfaces)


def zscores(session: Path, render) -> tuple[np.ndarray, int]:
    """Per-sample (L_hat - L) / sigma_L over every unsaturated sample of every frame."""
    zs = []
    n_frames = 0
    cache: dict[str, np.ndarray] = {}
    for img_path, side in iter_frames(session):
        bgr = cv2.imread(str(img_path), cv2.IMREAD_UNCHANGED)
        dn = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float64)
        s = side["sensor"]
        k = np.array(s["k"])
        scale = s["gain_e"] * k * side["exposure_s"]  # DN per unit radiance
        l_hat = (dn - s["black_level"]) / scale
        key = json.dumps([side["lights"], side["target"]], sort_keys=True)
        if key not in cache:  # exposures and repeats share a render
            cache[key] = np.asarray(render(rebuild_scene(session, side))["total"], dtype=np.float64)
        l_true = cache[key]
        var_dn = (
            s["gain_e"] ** 2 * k * l_true * side["exposure_s"] + s["read_noise_dn"] ** 2 + 1 / 12
        )
        ok = (dn < s["white_level"]) & (dn > 0)
        zs.append(((l_hat - l_true) * scale / np.sqrt(var_dn))[ok])
        n_frames += 1
    return np.concatenate(zs), n_frames


def test_session_frames_reproduce_radiance(small_plan_path, renderer, tmp_path):
    plan = load_plan(small_plan_path)
    out = tmp_path / "s"
    with PtyServer() as fw, SerialLightController(fw.port) as lights:
        cam = SimulatedCamera(
            plan.rig,
            plan.water,
            lights=lights,
            channels=plan.channels,
            board=plan.board,
            renderer=renderer,
        )
        run_session(plan, out, camera=cam, lights=lights, progress=False)
    z, n = zscores(out, renderer)
    assert n == 10 and z.size > 0.8 * 10 * 48 * 64 * 3
    assert abs(z.mean()) < Z_MEAN_TOL
    assert abs(z.std() - 1.0) < Z_STD_TOL
    # and the light levels matter: a frame fed back with the wrong light state does not match
    img, side = list(iter_frames(out))[4]  # port 0.5, starboard off
    wrong = json.loads(json.dumps(side))
    wrong["lights"]["port"]["output"] = 1.0
    l_wrong = renderer(rebuild_scene(out, wrong))["total"]
    l_right = renderer(rebuild_scene(out, side))["total"]
    assert l_wrong.sum() > 1.5 * l_right.sum()


def test_new_user_sim_session_reproduces_model_radiance(small_plan_path, tmp_path):
    """`uwlab capture PLAN --out DIR --sim` as a user runs it, checked with uwlab.model.render."""
    from uwlab.model import render

    out = tmp_path / "s"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "uwlab",
            "capture",
            str(small_plan_path),
            "--out",
            str(out),
            "--sim",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("10/10 frames (10 captured now, 0 already there)")
    z, n = zscores(out, lambda scene: render(scene, quality="fast"))
    assert n == 10 and z.size > 0.8 * 10 * 48 * 64 * 3
    assert abs(z.mean()) < Z_MEAN_TOL
    assert abs(z.std() - 1.0) < Z_STD_TOL
