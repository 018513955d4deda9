"""Session plans and the resumable runner (in process, stand-in renderer)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from uwlab.capture import iter_frames, load_plan, run_session
from uwlab.capture.cameras import SimulatedCamera
from uwlab.capture.devices import Camera, Frame
from uwlab.capture.firmware_server import PtyServer
from uwlab.capture.lights import SerialLightController, SimulatedLightController
from uwlab.capture.store import file_sha256, read_manifest
from uwlab.errors import ConfigError, DeviceDisconnectedError, DeviceFaultError


def _run(plan, out, renderer, *, inject=None, max_frames=None, on_render=None):
    with PtyServer() as fw, SerialLightController(fw.port, timeout_s=0.2, retries=1) as lights:
        if inject:
            fw.inject(*inject[:1], after=inject[1])

        def render(scene):
            if on_render is not None:
                on_render(fw)
            return renderer(scene)

        cam = SimulatedCamera(
            plan.rig,
            plan.water,
            lights=lights,
            channels=plan.channels,
            board=plan.board,
            renderer=render,
        )
        return run_session(
            plan, out, camera=cam, lights=lights, max_frames=max_frames, progress=False
        )


def _checksums(out: Path) -> dict[str, str]:
    m = read_manifest(out)
    assert m is not None
    return {e["id"]: e["file_sha256"] for e in m["frames"]}


def _assert_complete(out: Path, n: int) -> None:
    m = read_manifest(out)
    assert m is not None and m["complete"] is True
    ids = [e["id"] for e in m["frames"]]
    assert ids == [f"f{i:05d}" for i in range(n)]  # none lost, none duplicated, in order
    for e in m["frames"]:
        assert file_sha256(out / e["file"]) == e["file_sha256"]
        assert file_sha256(out / e["sidecar"]) == e["sidecar_sha256"]
    frames = sorted(p.name for p in (out / "frames").iterdir())
    assert len(frames) == 2 * n  # image + sidecar, nothing else


@pytest.fixture
def plan(small_plan_path):
    return load_plan(small_plan_path)


def test_uninterrupted_and_resumed_sessions_are_identical(plan, renderer, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    r = _run(plan, a, renderer)
    assert (r.n_captured, r.n_resumed) == (10, 0)
    _assert_complete(a, 10)
    r1 = _run(plan, b, renderer, max_frames=3)
    assert read_manifest(b)["complete"] is False
    r2 = _run(plan, b, renderer)
    assert (r1.n_captured, r2.n_captured, r2.n_resumed) == (3, 7, 3)
    _assert_complete(b, 10)
    # per-frame seeded noise: resuming reproduces the very same frames
    assert _checksums(a) == _checksums(b)
    # a third run on a complete session captures nothing
    assert _run(plan, b, renderer).n_captured == 0


def test_disconnect_mid_session_then_resume(plan, renderer, tmp_path):
    ref, out = tmp_path / "ref", tmp_path / "out"
    _run(plan, ref, renderer)
    with pytest.raises(DeviceDisconnectedError):
        _run(plan, out, renderer, inject=("disconnect", 120))
    m = read_manifest(out)
    n_before = len(m["frames"])
    assert 0 < n_before < 10
    r = _run(plan, out, renderer)
    assert r.n_resumed == n_before and r.n_captured == 10 - n_before
    _assert_complete(out, 10)
    assert _checksums(out) == _checksums(ref)


def test_overtemp_mid_session_is_a_fault_and_resumable(plan, renderer, tmp_path):
    calls = {"n": 0}

    def overheat(fw):
        calls["n"] += 1
        if calls["n"] == 2:  # second render: the cooling of channel 0 fails
            fw.model.heat(0, fw.model.overtemp_c + 10)

    with pytest.raises(DeviceFaultError, match="OVERTEMP"):
        _run(plan, tmp_path / "s", renderer, on_render=overheat)
    n = len(read_manifest(tmp_path / "s")["frames"])
    assert n >= 1
    # the frame whose render saw the failure was not recorded with wrong lights
    for _, side in iter_frames(tmp_path / "s"):
        assert all(v["fault"] is None for v in side["lights"].values())
    _run(plan, tmp_path / "s", renderer)  # a cool controller: resumes
    _assert_complete(tmp_path / "s", 10)


def test_orphans_and_corrupt_frames_are_recaptured(plan, renderer, tmp_path):
    out = tmp_path / "s"
    _run(plan, out, renderer, max_frames=4)
    # crash between the frame rename and the manifest update leaves an unlisted frame
    (out / "frames" / "f00004.png").write_bytes(b"half a frame")
    (out / "frames" / ".f00005.png.x.tmp").write_bytes(b"temp")
    # and a listed frame got damaged on disk
    (out / "frames" / "f00001.png").write_bytes(b"bit rot")
    r = _run(plan, out, renderer)
    assert "frames/f00004.png" in r.removed and "frames/.f00005.png.x.tmp" in r.removed
    assert r.n_resumed == 3 and r.n_captured == 7
    _assert_complete(out, 10)


def test_sidecar_contents(plan, renderer, tmp_path):
    out = tmp_path / "s"
    _run(plan, out, renderer)
    session = json.loads((out / "session.json").read_text())
    assert session["schema"] == "uwlab.capture-session/1" and session["n_frames"] == 10
    for name in ("rig.toml", "water.toml", "board.toml", "plan.toml"):
        assert (out / name).is_file()
    frames = list(iter_frames(out))
    img, side = frames[4]
    assert img.name == "f00004.png" and side["id"] == "f00004"
    assert side["exposure_s"] == 0.002 and side["gain"] == 1.0
    assert side["lights"]["port"]["output"] == 0.5 and side["lights"]["starboard"]["output"] == 0.0
    assert (
        side["target"]["tvec"] == [-0.14, -0.1, 0.6]
        and side["target"]["source"] == "simulation truth"
    )
    assert side["sensor"]["k"] == [1.2e6, 1.5e6, 1.0e6] and side["sensor"]["black_level"] == 256
    assert side["controller"]["firmware"] == "UWLC-SIM-1.0"
    assert side["lights"]["port"]["temperature_c"] >= 20.0


def test_other_plan_in_same_dir_refused(plan, renderer, tmp_path, small_plan_path):
    out = tmp_path / "s"
    _run(plan, out, renderer, max_frames=1)
    text = small_plan_path.read_text().replace("seed = 3", "seed = 4")
    other = small_plan_path.parent / "_tmp_other_plan.toml"
    try:
        other.write_text(text)
        plan2 = load_plan(other)
    finally:
        other.unlink()
    with pytest.raises(ConfigError, match="different plan"):
        _run(plan2, out, renderer)
    (out / "my_notes.txt").write_text("keep")
    with PtyServer() as fw, SerialLightController(fw.port) as lights:
        cam = SimulatedCamera(
            plan2.rig,
            plan2.water,
            lights=lights,
            channels=plan2.channels,
            board=plan2.board,
            renderer=renderer,
        )
        r = run_session(plan2, out, camera=cam, lights=lights, overwrite=True, max_frames=2)
    assert r.n_resumed == 0 and len(read_manifest(out)["frames"]) == 2
    assert (out / "my_notes.txt").read_text() == "keep"  # --overwrite removes session files only
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not a capture session"):
        _run(plan, junk, renderer, max_frames=1)
    assert (junk / "notes.txt").read_text() == "mine"


def _write_plan(tmp_path: Path, small_plan_path: Path, edit) -> Path:
    src = small_plan_path.parent
    for f in ("rig_small.toml",):
        shutil.copy(src / f, tmp_path / f)
    text = small_plan_path.read_text().replace("../../calib", str(src.parents[1] / "calib"))
    p = tmp_path / "plan.toml"
    p.write_text(edit(text))
    return p


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda t: t.replace('name = "small-test"', 'name = "x"\ncolour = 1'), "colour"),
        (lambda t: t.replace("seed = 3", 'seed = 3\nframe_format = "jpeg"'), "frame_format"),
        (
            lambda t: t.replace(
                "port = 1.0, starboard = 1.0 }, {", "port = 1.5, starboard = 1.0 }, {"
            ),
            "steps[0].lights[0].port",
        ),
        (
            lambda t: t.replace("exposures_s = [0.004]", "exposures_s = [-1.0]"),
            "steps[1].exposures_s",
        ),
        (lambda t: t.replace("repeats = 2\n", "repeats = 0\n", 1), "steps[0].repeats"),
        (lambda t: t.replace("starboard = 1\n", "bow = 1\n"), "lights.bow"),
        (
            lambda t: t.replace("tvec = [-0.14, -0.10, 0.6]", "tvec = [0, 0, -1]"),
            "steps[0].target.tvec",
        ),
        (lambda t: t.replace('board = "', '# board = "'), "steps[0].target"),
        (lambda t: t.replace('rig = "rig_small.toml"', 'rig = "nope.toml"'), "rig"),
    ],
)
def test_plan_validation_names_key(tmp_path, small_plan_path, edit, key):
    p = _write_plan(tmp_path, small_plan_path, edit)
    with pytest.raises(ConfigError) as ei:
        load_plan(p)
    assert str(p) in str(ei.value) and key in str(ei.value)


def test_plan_expansion_order(plan):
    f = plan.frames
    assert len(f) == 2 * 2 * 2 + 1 * 1 * 2
    assert [x.exposure_s for x in f[:4]] == [0.002, 0.002, 0.004, 0.004]
    assert [x.repeat for x in f[:4]] == [0, 1, 0, 1]
    assert dict(f[4].lights) == {"port": 0.5, "starboard": 0.0}
    assert f[8].step == "tilted" and np.allclose(f[8].target.rvec, [0.3, -0.2, 0.0])


def test_lock_serialises_threads(pty_firmware):
    """Two threads share one driver: every exchange stays paired with its own reply."""
    import threading

    errors = []
    with SerialLightController(pty_firmware.port, timeout_s=0.5) as ctl:

        def worker(ch):
            try:
                for i in range(40):
                    level = round((i % 10) / 10 + 0.01 * ch, 4)
                    assert ctl.set_intensity(ch, level) == level
                    assert ctl.channel_status(ch).setpoint == level
            except Exception as exc:  # pragma: no cover - reported below
                errors.append(exc)

        threads = [threading.Thread(target=worker, args=(ch,)) for ch in (0, 1, 2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert errors == []
        assert ctl.transport.n_retries == 0


def test_transient_faults_are_transparent_to_a_session(plan, renderer, tmp_path):
    """Dropped, garbled and delayed replies all through a session: retried, same frames."""
    ref, out = tmp_path / "ref", tmp_path / "out"
    _run(plan, ref, renderer)
    with PtyServer() as fw, SerialLightController(fw.port, timeout_s=0.2, retries=2) as lights:
        for k, kind in enumerate(["drop", "garble", "delay"] * 6):
            fw.inject(kind, after=7 + 11 * k, delay_s=0.3)
        cam = SimulatedCamera(
            plan.rig,
            plan.water,
            lights=lights,
            channels=plan.channels,
            board=plan.board,
            renderer=renderer,
        )
        run_session(plan, out, camera=cam, lights=lights, progress=False)
        assert lights.transport.n_retries >= 10
    _assert_complete(out, 10)
    assert _checksums(out) == _checksums(ref)


class _OddMetadataCamera(Camera):
    """Delivers a constant frame whose metadata holds values JSON cannot write as such."""

    def _do_set_exposure(self, exposure_s: float) -> float:
        return exposure_s

    def _do_capture(self) -> Frame:
        image = np.full((4, 6, 3), 1000, dtype=np.uint16)
        meta = {"sensor_temp_c": float("nan"), "peak": np.float32("inf"), "roi": (0, 0, 6, 4)}
        return Frame(image=image, metadata=meta)

    def _do_close(self) -> None:
        pass


def test_sidecars_are_strict_json_with_non_finite_values_as_null(plan, tmp_path):
    def strict(name: str) -> None:
        raise AssertionError(f"sidecar holds {name}, which is not JSON")

    out = tmp_path / "s"
    with _OddMetadataCamera() as cam, SimulatedLightController() as lights:
        run_session(plan, out, camera=cam, lights=lights, simulated=False, progress=False)
    _assert_complete(out, 10)
    for _, side in iter_frames(out):
        text = (out / "frames" / (side["id"] + ".json")).read_text()
        camera = json.loads(text, parse_constant=strict)["camera"]
        assert camera == {
            "sensor_temp_c": None,
            "peak": None,
            "roi": [0, 0, 6, 4],
            "exposure_s": side["exposure_s"],
            "gain": side["gain"],
        }
