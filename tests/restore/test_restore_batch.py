"""Batch runner and `uwlab restore` CLI on files, with the stand-in operator factory."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from uwlab.cli.main import main
from uwlab.restore import batch
from uwlab.restore.batch import BatchConfig, run_batch

H, W = 36, 48

RIG = """schema = "uwlab.rig/1"
[camera]
width = 48
height = 36
fx = 40.0
fy = 40.0
cx = 23.5
cy = 17.5
[sensor]
black_level = 256
white_level = 16383
gain_e = 0.5
read_noise_dn = 2.0
k = [5.0e7, 5.0e7, 5.0e7]
exposure_s = 0.01
[[lights]]
name = "port"
position = [-0.25, 0.0, 0.0]
direction = [0.3, 0.0, 1.0]
intensity = [20.0, 20.0, 20.0]
profile = { model = "isotropic" }
"""

WATER = """schema = "uwlab.water/1"
channels = ["R", "G", "B"]
absorption = [0.35, 0.08, 0.06]
scattering = [0.25, 0.27, 0.30]
phase = { model = "hg", g = 0.9 }
[posterior.absorption]
median = [0.35, 0.08, 0.06]
p16 = [0.30, 0.07, 0.05]
p84 = [0.40, 0.09, 0.07]
"""


@pytest.fixture()
def survey(tmp_path, standin):
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG)
    water = tmp_path / "water.toml"
    water.write_text(WATER)
    imgs = tmp_path / "img"
    imgs.mkdir()
    op = standin.StandInOperator(H, W, invalid_corner=False)
    names = []
    for i in range(3):
        a = standin.test_albedo(H, W, rng=i)
        L = op.apply(a).astype(np.float64)
        dn = 256 + 0.5 * np.random.default_rng(i).poisson(5e7 * 0.01 * L)
        path = imgs / f"IMG_{i}.png"
        cv2.imwrite(str(path), np.clip(np.round(dn), 0, 16383).astype(np.uint16)[..., ::-1])
        names.append(str(path))
    (tmp_path / "nav.csv").write_text(
        "image,altitude_m,roll_deg,pitch_deg\n"
        + "".join(f"IMG_{i}.png,2.0,0,0\n" for i in range(3))
    )
    return tmp_path, names


def _cfg(tmp, **kw):
    base = dict(
        rig=str(tmp / "rig.toml"),
        water=str(tmp / "water.toml"),
        out_dir=str(tmp / "out"),
        nav=str(tmp / "nav.csv"),
        method="tikhonov",
    )
    base.update(kw)
    return BatchConfig(**base)


def test_cli_outputs_resume_and_failures(survey, standin, monkeypatch, capsys):
    tmp, names = survey
    monkeypatch.setattr(batch, "_default_factory", standin.factory)
    bad = tmp / "img" / "IMG_bad.png"
    bad.write_bytes(b"\x89PNG garbage")
    args = [
        "restore",
        *names,
        str(bad),
        "--rig",
        str(tmp / "rig.toml"),
        "--water",
        str(tmp / "water.toml"),
        "--nav",
        str(tmp / "nav.csv"),
        "--out",
        str(tmp / "out"),
        "--method",
        "direct",
    ]
    assert main(args) == 1  # one image failed, the others are restored
    out = capsys.readouterr().out
    assert "3 restored" in out and "1 failed" in out and "IMG_bad.png" in out
    a = np.load(tmp / "out" / "IMG_0.albedo.npy")
    assert a.dtype == np.float32 and a.shape == (H, W, 3) and np.isfinite(a).all()
    prev = cv2.imread(str(tmp / "out" / "IMG_0.preview.png"), cv2.IMREAD_UNCHANGED)
    assert prev.dtype == np.uint8 and prev.shape == (H, W, 3)
    side = json.loads((tmp / "out" / "IMG_0.json").read_text())
    assert side["status"] == "ok" and side["parameters"]["method"] == "direct"
    assert {"iterations", "residual_chi2_per_n"} <= side["solver"].keys()
    assert side["timing_s"]["total"] > 0
    assert not list((tmp / "out").glob("*.tmp"))  # atomic writes leave no temp files
    # rerun: finished images are skipped, the bad one fails again
    assert main([*args, "--method", "direct"]) == 1
    assert "3 skipped" in capsys.readouterr().out
    # --overwrite redoes them
    args.remove(str(bad))
    assert main([*args, "--overwrite"]) == 0
    assert "3 restored" in capsys.readouterr().out


def test_missing_geometry_is_a_per_image_error(survey, standin, tmp_path):
    tmp, names = survey
    depth = tmp / "depth"
    depth.mkdir()
    np.save(depth / "IMG_0.depth.npy", np.full((H, W), 2.0))
    np.save(depth / "IMG_1.depth.npy", np.full((H, W + 1), 2.0))
    cfg = _cfg(tmp, nav=None, depth_dir=str(depth), operator_factory=standin.factory)
    rows = run_batch(names, cfg)
    assert [r["status"] for r in rows] == ["ok", "failed", "failed"]
    assert "(36, 48)" in rows[1]["error"] and "no depth map" in rows[2]["error"]


def test_posterior_draws_write_std(survey, standin):
    tmp, names = survey
    cfg = _cfg(tmp, draws=3, method="direct", operator_factory=standin.factory)
    rows = run_batch(names[:1], cfg)
    assert rows[0]["status"] == "ok", rows
    std = np.load(tmp / "out" / "IMG_0.albedo_std.npy")
    assert std.shape == (H, W, 3) and float(np.nanmax(std)) > 0


def test_two_local_workers(survey, standin):
    tmp, names = survey
    spec = f"{standin.__file__}:factory"  # by name: workers are spawned, not forked
    rows = run_batch(names, _cfg(tmp, operator_factory=spec), workers=2)
    assert [r["status"] for r in rows] == ["ok"] * 3


def test_in_process_batch_gives_back_its_threads(survey, standin, monkeypatch):
    """threads=1 caps the batch's own tasks, not the caller's numba after it."""
    numba = pytest.importorskip("numba")
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs numba with 2 or more threads to tell the counts apart")
    tmp, names = survey
    monkeypatch.setattr(batch, "_default_factory", standin.factory)
    seen = []
    real = batch.restore

    def spy(*a, **kw):
        seen.append(numba.get_num_threads())
        return real(*a, **kw)

    monkeypatch.setattr(batch, "restore", spy)
    before = numba.get_num_threads()
    rows = run_batch(names[:1], _cfg(tmp, threads=1), workers=1)
    assert rows[0]["status"] == "ok"
    assert seen == [1]
    assert numba.get_num_threads() == before


def test_dask_local_cluster_on_loopback(survey, standin):
    distributed = pytest.importorskip("dask.distributed")
    tmp, names = survey
    with distributed.LocalCluster(
        n_workers=1,
        processes=False,
        threads_per_worker=1,
        host="127.0.0.1",
        protocol="tcp://",
        dashboard_address=None,
    ) as cluster:
        rows = run_batch(
            names, _cfg(tmp, operator_factory=standin.factory), scheduler=cluster.scheduler_address
        )
    assert [r["status"] for r in rows] == ["ok"] * 3
    assert (tmp / "out" / "IMG_2.albedo.npy").is_file()


def test_cli_rejects_unknown_option_before_writing(survey, capsys):
    tmp, names = survey
    rc = main(
        [
            "restore",
            names[0],
            "--rig",
            str(tmp / "rig.toml"),
            "--water",
            str(tmp / "water.toml"),
            "--nav",
            str(tmp / "nav.csv"),
            "--out",
            str(tmp / "never"),
            "--method",
            "direct",
            "-O",
            "lam=3",
        ]
    )
    assert rc == 2 and "lam" in capsys.readouterr().err
    assert not (tmp / "never").exists()
    args = ["restore", names[0], "--rig", str(tmp / "rig.toml"), "--water"]
    args += [str(tmp / "water.toml"), "--nav", str(tmp / "nav.csv"), "--out", str(tmp / "never")]
    assert main([*args, "--threads", "0"]) == 2
    assert "--threads must be >= 1" in capsys.readouterr().err
    assert not (tmp / "never").exists()


def test_cli_threads_reach_the_tasks(survey, standin, monkeypatch):
    """--threads N caps each task's numba threads (here in process: --workers 1)."""
    numba = pytest.importorskip("numba")
    tmp, names = survey
    monkeypatch.setattr(batch, "_default_factory", standin.factory)
    seen = []
    real = batch.restore

    def spy(*a, **kw):
        seen.append(numba.get_num_threads())
        return real(*a, **kw)

    monkeypatch.setattr(batch, "restore", spy)
    args = ["restore", names[0], "--rig", str(tmp / "rig.toml"), "--water"]
    args += [str(tmp / "water.toml"), "--nav", str(tmp / "nav.csv"), "--out", str(tmp / "o")]
    assert main([*args, "--threads", "1", "--quiet", "--method", "direct"]) == 0
    assert seen == [1]
    cfg = json.loads((tmp / "o" / "restore-config.json").read_text())
    assert cfg["threads"] == 1


def test_npy_radiance_input(survey, standin, tmp_path):
    tmp, _ = survey
    op = standin.StandInOperator(H, W, invalid_corner=False)
    a = standin.test_albedo(H, W, rng=9)
    np.save(tmp / "img" / "IMG_0.npy", op.apply(a).astype(np.float32))
    rows = run_batch(
        [str(tmp / "img" / "IMG_0.npy")],
        _cfg(tmp, method="direct", operator_factory=standin.factory),
    )
    assert rows[0]["status"] == "ok", rows
    got = np.load(tmp / "out" / "IMG_0.albedo.npy")
    direct = (op.apply(a) - op.offset) / op.forward(np.ones(op.shape, np.float32))  # ADR 0055
    np.testing.assert_allclose(got, np.clip(direct, 0, 1), atol=1e-5)


def test_operator_built_once_per_depth_layout(survey, standin, tmp_path):
    # frames at one altitude share their operator: built once per worker, and the
    # albedo is the same as with an operator built for each frame (issue 12)
    tmp, names = survey
    built = []

    def counting(scene):
        built.append(scene)
        return standin.factory(scene)

    fresh = []
    for n in names:  # one batch per image: nothing to reuse
        run_batch([n], _cfg(tmp, out_dir=str(tmp_path / "one"), operator_factory=counting))
        fresh.append(np.load(tmp_path / "one" / f"{n.rsplit('/', 1)[1][:-4]}.albedo.npy"))
    assert len(built) == 3
    rows = run_batch(names, _cfg(tmp, out_dir=str(tmp_path / "all"), operator_factory=counting))
    assert [r["status"] for r in rows] == ["ok"] * 3
    assert len(built) == 4  # one build for the three frames at 2.0 m
    for n, a in zip(names, fresh, strict=True):
        stem = n.rsplit("/", 1)[1][:-4]
        np.testing.assert_array_equal(np.load(tmp_path / "all" / f"{stem}.albedo.npy"), a)
    side = [json.loads((tmp_path / "all" / f"IMG_{i}.json").read_text()) for i in range(3)]
    assert [s["solver"]["operator_reused"] for s in side] == [False, True, True]
    # another altitude is another depth layout: a new operator for that frame
    nav = tmp / "nav.csv"
    nav.write_text(nav.read_text().replace("IMG_1.png,2.0", "IMG_1.png,2.5"))
    run_batch(names, _cfg(tmp, out_dir=str(tmp_path / "alt"), operator_factory=counting))
    assert len(built) == 7  # 2.0, 2.5, 2.0 in turn: the cache holds the last one
    assert {round(float(np.nanmedian(s.surfaces[0].depth)), 2) for s in built[4:]} == {2.0, 2.5}
