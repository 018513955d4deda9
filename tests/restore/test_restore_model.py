"""Restoration through the real model (uwlab.model): render with known albedo, restore.

Images come from ``uwlab.model.render`` (total radiance) and the sensor model
(``uwlab.sensor.radiance_to_dn``, shot + read noise), then go back to radiance with
``dn_to_radiance``; the operator is ``uwlab.model.build_operator`` of the same scene
(whose surface albedo it ignores).
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from uwlab.cli.main import main
from uwlab.model import build_operator, render
from uwlab.optics.phase import HenyeyGreenstein
from uwlab.optics.water import Water
from uwlab.restore.geometry import NavRecord, plane_depth
from uwlab.restore.metrics import fit_gain, rmse, ssim
from uwlab.restore.noise import sensor_noise_variance
from uwlab.restore.solvers import METHODS, restore
from uwlab.scene.camera import Camera
from uwlab.scene.lights import Light, SpotProfile
from uwlab.scene.scene import Rig, Scene
from uwlab.scene.surfaces import DepthMap
from uwlab.sensor import SensorParams, dn_to_radiance, radiance_to_dn

H, W = 48, 64
CAM = Camera(W, H, 56.0, 56.0, (W - 1) / 2, (H - 1) / 2)
LIGHTS = [
    Light(
        np.array([x, 0.0, 0.0]),
        np.array([-0.3 * np.sign(x), 0.0, 1.0]),
        np.full(3, 20.0),
        SpotProfile(np.radians(35), np.radians(50)),
        name=f"l{i}",
    )
    for i, x in enumerate((-0.3, 0.3))
]
NAV = NavRecord("IMG_0.png", 1.5, 5.0, -8.0)
A = np.array([0.35, 0.08, 0.06])
#: scattering [1/m]: "clear" (blur ~ 8 % of direct) and "turbid" (blur ~ direct)
CLEAR = np.array([0.04, 0.05, 0.06])
TURBID = np.array([0.6, 0.7, 0.8])
WIDE = 0.5  # "beats by a wide margin": at most this fraction of the other's RMSE
PEAK_DN = 12000.0


def _sensor(total):
    k = PEAK_DN / (0.5 * 0.01 * float(np.percentile(total, 99.5)))
    return SensorParams(
        black_level=256,
        white_level=16383,
        gain_e=0.5,
        read_noise_dn=2.0,
        k=np.full(3, k),
        exposure_s=0.01,
    )


def _simulate(b, rng=0, orders=None):
    truth = _albedo()
    water = Water(A, b, HenyeyGreenstein(0.9))
    depth = plane_depth(CAM, NAV)
    rig = Rig(CAM, LIGHTS, orders=orders) if orders else Rig(CAM, LIGHTS)
    scene = Scene(rig, water, [DepthMap(depth, CAM.rays(), albedo=truth)])
    total = render(scene)["total"]
    sensor = _sensor(total)
    dn = radiance_to_dn(total, sensor, rng=rng)
    g, sat = dn_to_radiance(dn, sensor)
    return scene, truth, g, sat, sensor, dn


def _albedo():
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    a = np.full((H, W, 3), 0.3)
    a[(u - 20) ** 2 + (v - 20) ** 2 < 100] = [0.8, 0.6, 0.2]
    a[(u - 45) ** 2 + (v - 30) ** 2 < 64] = [0.1, 0.5, 0.7]
    a[30:40, 8:30] = [0.9, 0.9, 0.9]
    a[:, 52:55] = 0.05
    return a


def _scores(b):
    scene, truth, g, sat, sensor, _ = _simulate(b)
    op = build_operator(scene)
    var = sensor_noise_variance(g, sensor)
    ok = op.valid
    out = {}
    for m in METHODS:
        r = restore(g, op, m, noise_variance=var, mask=~sat)
        out[m] = (rmse(r.albedo, truth, ok), ssim(r.albedo, truth, mask=ok))
    raw = fit_gain(np.where(ok[..., None], g, np.nan), truth, ok)
    out["unrestored"] = (rmse(raw, truth, ok), ssim(raw, truth, mask=ok))
    return out


@pytest.fixture(scope="module")
def clear():
    return _scores(CLEAR)


@pytest.fixture(scope="module")
def turbid():
    return _scores(TURBID)


def test_all_methods_beat_unrestored_in_clear_water(clear):
    print(clear)
    for m in METHODS:
        assert clear[m][0] < WIDE * clear["unrestored"][0], (m, clear)
        assert clear[m][1] > clear["unrestored"][1], (m, clear)


def test_deblurring_methods_beat_unrestored_in_turbid_water(turbid):
    print(turbid)
    for m in ("tv", "tikhonov", "wiener", "richardson-lucy"):
        assert turbid[m][0] < WIDE * turbid["unrestored"][0], (m, turbid)


def test_tv_and_tikhonov_beat_direct_where_blur_matters(turbid):
    for m in ("tv", "tikhonov"):
        assert turbid[m][0] < WIDE * turbid["direct"][0], (m, turbid)
        assert turbid[m][1] > turbid["direct"][1], (m, turbid)


RIG = """schema = "uwlab.rig/1"
[camera]
width = {w}
height = {h}
fx = 56.0
fy = 56.0
cx = {cx}
cy = {cy}
[sensor]
black_level = 256
white_level = 16383
gain_e = 0.5
read_noise_dn = 2.0
k = [{k}, {k}, {k}]
exposure_s = 0.01
[[lights]]
name = "l0"
position = [-0.3, 0.0, 0.0]
direction = [0.3, 0.0, 1.0]
intensity = [20.0, 20.0, 20.0]
profile = {{ model = "spot", beam_deg = 35.0, cutoff_deg = 50.0 }}
[[lights]]
name = "l1"
position = [0.3, 0.0, 0.0]
direction = [-0.3, 0.0, 1.0]
intensity = [20.0, 20.0, 20.0]
profile = {{ model = "spot", beam_deg = 35.0, cutoff_deg = 50.0 }}
"""


def test_cli_with_the_real_operator(tmp_path):
    scene, truth, g, sat, sensor, dn = _simulate(TURBID, rng=3)
    (tmp_path / "rig.toml").write_text(
        RIG.format(w=W, h=H, cx=(W - 1) / 2, cy=(H - 1) / 2, k=float(sensor.k[0]))
    )
    (tmp_path / "water.toml").write_text(
        'schema = "uwlab.water/1"\nabsorption = [0.35, 0.08, 0.06]\n'
        'scattering = [0.6, 0.7, 0.8]\nphase = { model = "hg", g = 0.9 }\n'
    )
    cv2.imwrite(str(tmp_path / "IMG_0.png"), np.ascontiguousarray(dn[..., ::-1]))
    (tmp_path / "nav.csv").write_text(
        f"image,altitude_m,roll_deg,pitch_deg\nIMG_0.png,{NAV.altitude_m},{NAV.roll_deg},{NAV.pitch_deg}\n"
    )
    rc = main(
        [
            "restore",
            str(tmp_path / "IMG_0.png"),
            "--rig",
            str(tmp_path / "rig.toml"),
            "--water",
            str(tmp_path / "water.toml"),
            "--nav",
            str(tmp_path / "nav.csv"),
            "--out",
            str(tmp_path / "out"),
            "--method",
            "tv",
        ]
    )
    assert rc == 0
    a = np.load(tmp_path / "out" / "IMG_0.albedo.npy")
    ok = np.isfinite(a).all(axis=2)
    assert ok.mean() > 0.95
    raw = fit_gain(np.where(ok[..., None], g, np.nan), truth, ok)
    assert rmse(a, truth, ok) < WIDE * rmse(raw, truth, ok)
    side = json.loads((tmp_path / "out" / "IMG_0.json").read_text())
    assert side["solver"]["residual_chi2_per_n"] == pytest.approx(1.0, rel=0.15)


def test_direct_recovers_a_uniform_plane_exactly():
    """Closed form (ADR 0055): for constant albedo a, g - b = a Gamma 1, so (g - b) / Gamma 1
    = a whatever the blur; the diagonal-only estimate is biased up by the blur's share."""
    a = 0.4
    water = Water(A, TURBID, HenyeyGreenstein(0.9))
    depth = plane_depth(CAM, NAV)
    flat = np.full((H, W, 3), a)
    scene = Scene(Rig(CAM, LIGHTS), water, [DepthMap(depth, CAM.rays(), albedo=flat)])
    g = render(scene)["total"]  # the renderer, not the operator, makes the image
    op = build_operator(scene)
    ok = op.valid
    unit = restore(g, op, "direct", noise_variance=1e-12)
    np.testing.assert_allclose(unit.albedo[ok], a, rtol=1e-3)
    diag = restore(g, op, "direct", noise_variance=1e-12, gain="diagonal")
    assert float(np.mean(diag.albedo[ok])) > 1.2 * a  # turbid: blur ~ direct


@pytest.mark.parametrize(("orders", "vs_raw"), [("single", WIDE), ("multiple", 0.75)])
def test_direct_unit_gain_beats_diagonal_and_unrestored_on_texture(orders, vs_raw):
    """Dividing by Gamma 1 beats the diagonal gain and the unrestored image on a texture.
    Every order spreads the forward peak's light over neighbouring pixels (ADR 0006), which
    no pointwise division undoes: its margin over the unrestored image is smaller there
    (measured: single 0.034 vs 0.104, multiple 0.069 vs 0.105; TV 0.005 in both)."""
    scene, truth, g, sat, sensor, _ = _simulate(TURBID, rng=5, orders=orders)
    op = build_operator(scene)
    var = sensor_noise_variance(g, sensor)
    ok = op.valid
    diag = restore(g, op, "direct", noise_variance=var, mask=~sat, gain="diagonal")
    unit = restore(g, op, "direct", noise_variance=var, mask=~sat)
    assert unit.info["gain"] == "unit"
    raw = fit_gain(np.where(ok[..., None], g, np.nan), truth, ok)
    e_unit = rmse(unit.albedo, truth, ok)
    assert e_unit < WIDE * rmse(diag.albedo, truth, ok)
    assert e_unit < vs_raw * rmse(raw, truth, ok)


def test_cli_scheduler_on_local_cluster(tmp_path):
    """`--scheduler ADDRESS` runs the batch on a Dask cluster (loopback LocalCluster)."""
    distributed = pytest.importorskip("dask.distributed")
    scene, truth, g, sat, sensor, dn = _simulate(CLEAR, rng=4)
    (tmp_path / "rig.toml").write_text(
        RIG.format(w=W, h=H, cx=(W - 1) / 2, cy=(H - 1) / 2, k=float(sensor.k[0]))
    )
    (tmp_path / "water.toml").write_text(
        'schema = "uwlab.water/1"\nabsorption = [0.35, 0.08, 0.06]\n'
        'scattering = [0.04, 0.05, 0.06]\nphase = { model = "hg", g = 0.9 }\n'
    )
    nav = ["image,altitude_m,roll_deg,pitch_deg"]
    images = []
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"IMG_{i}.png"), np.ascontiguousarray(dn[..., ::-1]))
        nav.append(f"IMG_{i}.png,{NAV.altitude_m},{NAV.roll_deg},{NAV.pitch_deg}")
        images.append(str(tmp_path / f"IMG_{i}.png"))
    (tmp_path / "nav.csv").write_text("\n".join(nav) + "\n")
    with distributed.LocalCluster(
        n_workers=1,
        processes=False,
        threads_per_worker=1,
        host="127.0.0.1",
        protocol="tcp://",
        dashboard_address=None,
    ) as cluster:
        rc = main(
            [
                "restore",
                *images,
                "--rig",
                str(tmp_path / "rig.toml"),
                "--water",
                str(tmp_path / "water.toml"),
                "--nav",
                str(tmp_path / "nav.csv"),
                "--out",
                str(tmp_path / "out"),
                "--method",
                "direct",
                "--scheduler",
                cluster.scheduler_address,
            ]
        )
    assert rc == 0
    for i in range(2):
        a = np.load(tmp_path / "out" / f"IMG_{i}.albedo.npy")
        ok = np.isfinite(a).all(axis=2)
        assert rmse(a, truth, ok) < WIDE * rmse(
            fit_gain(np.where(ok[..., None], g, np.nan), truth, ok), truth, ok
        )
