"""Capture sessions: the ``uwlab.session/1`` plan, its expansion into frames, and a
resumable runner that writes the session directory (docs/reference/session-directory.md).

Integrity rules: every file is written to a temporary name, fsynced and renamed; a frame
counts as captured only once ``manifest.json`` (itself replaced atomically) lists it with
the SHA-256 of its image and sidecar. Re-running the same command on the same directory
verifies the listed frames, deletes anything not listed (the remains of an interrupted
write) and captures only what is missing, so no frame is lost or duplicated.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.capture.cameras import SimulatedCamera, TargetPose
from uwlab.capture.devices import Camera, ControllerStatus, Frame, LightController
from uwlab.errors import ConfigError, DeviceFaultError, InputError
from uwlab.optics.water import Water
from uwlab.scene.scene import Rig

if TYPE_CHECKING:
    from uwlab.scene.board import Board

PLAN_SCHEMA = "uwlab.session/1"
SESSION_SCHEMA = "uwlab.capture-session/1"
MANIFEST_SCHEMA = "uwlab.capture-manifest/1"
FRAME_SCHEMA = "uwlab.capture-frame/1"

_PLAN_KEYS = {
    "schema",
    "name",
    "rig",
    "water",
    "board",
    "lights",
    "steps",
    "frame_format",
    "seed",
    "settle_timeout_s",
}
_STEP_KEYS = {"name", "target", "prompt", "lights", "exposures_s", "repeats", "gain"}


# ------------------------------------------------------------------------------ plan
@dataclass(frozen=True)
class PlannedFrame:
    """One frame of the expanded plan (its position never changes for a given plan)."""

    index: int
    id: str
    step: str
    step_index: int
    lights: tuple[tuple[str, float], ...]  # rig light name -> level (all rig lights)
    exposure_s: float
    gain: float
    repeat: int
    target: TargetPose | None
    prompt: str | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "id": self.id,
            "step": self.step,
            "step_index": self.step_index,
            "lights": dict(self.lights),
            "exposure_s": self.exposure_s,
            "gain": self.gain,
            "repeat": self.repeat,
            "target": None if self.target is None else self.target.to_dict(),
            "prompt": self.prompt,
        }


@dataclass
class SessionPlan:
    """A validated ``uwlab.session/1`` plan."""

    name: str
    rig: Rig
    water: Water | None
    board: Board | None
    channels: dict[str, int]
    frames: list[PlannedFrame]
    frame_format: str = "png"
    seed: int = 0
    settle_timeout_s: float = 5.0
    source: Path | None = None
    source_text: str = ""
    extra_files: dict[str, str] = field(default_factory=dict)

    @property
    def digest(self) -> str:
        """SHA-256 of the resolved plan (frames, rig, water, board): what resume compares."""
        h = hashlib.sha256()
        h.update(json.dumps([f.to_dict() for f in self.frames], sort_keys=True).encode())
        h.update(json.dumps(self.channels, sort_keys=True).encode())
        h.update(f"{self.frame_format}|{self.seed}".encode())
        for name in sorted(self.extra_files):
            h.update(name.encode() + b"\0" + self.extra_files[name].encode())
        return h.hexdigest()

    def describe(self) -> str:
        """Human-readable table of the expanded plan (``--dry-run``)."""
        names = [light.name for light in self.rig.lights]
        lines = [
            f"session {self.name!r}: {len(self.frames)} frames, "
            f"{len({f.step_index for f in self.frames})} steps, format {self.frame_format}",
            f"lights -> channels: {', '.join(f'{n}={self.channels[n]}' for n in names)}",
            "  id      step                 exposure_s  gain  rep  "
            "lights                target/prompt",
        ]
        for f in self.frames:
            lv = " ".join(f"{v:.2f}" for _, v in f.lights)
            where = f"t={list(f.target.tvec)}" if f.target is not None else (f.prompt or "-")
            lines.append(
                f"  {f.id}  {f.step[:20]:<20} {f.exposure_s:>10.4g}  {f.gain:>4.3g}  "
                f"{f.repeat:>3}  "
                f"{lv:<20}  {where}"
            )
        return "\n".join(lines)


def _sub_source(value: Any, base: Path, key: str, file: str) -> tuple[Any, Path | None]:
    if isinstance(value, str):
        p = (base / value).resolve()
        if not p.is_file():
            raise ConfigError(
                f"file {value!r} not found (relative to the plan)", file=file, key=key
            )
        return p, p
    if isinstance(value, dict):
        return value, None
    raise ConfigError(f"must be a file path or an inline table, got {value!r}", file=file, key=key)


def _number(v: Any, *, file: str, key: str, lo: float, hi: float, open_lo: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise ConfigError(f"must be a number, got {v!r}", file=file, key=key)
    x = float(v)
    if x < lo or x > hi or (open_lo and x == lo):
        raise ConfigError(
            f"must be in {'(' if open_lo else '['}{lo:g}, {hi:g}], got {v!r}", file=file, key=key
        )
    return x


def load_plan(path: str | os.PathLike[str]) -> SessionPlan:
    """Read and validate a session plan (``uwlab.session/1``).

    Every key is checked before any device is touched; errors name file, key and value.

    Raises
    ------
    ConfigError
    """
    from uwlab.scene.config import (
        dumps_toml,
        load_rig,
        load_water,
        read_toml,
        rig_to_table,
        water_to_table,
    )

    p = Path(path)
    file = str(p)
    data = read_toml(p)
    text = p.read_text(encoding="utf-8")
    unknown = sorted(set(data) - _PLAN_KEYS)
    if unknown:
        raise ConfigError(
            f"unknown key (allowed: {', '.join(sorted(_PLAN_KEYS))})", file=file, key=unknown[0]
        )
    if data.get("schema") != PLAN_SCHEMA:
        raise ConfigError(
            f'must be "{PLAN_SCHEMA}", got {data.get("schema")!r}', file=file, key="schema"
        )
    for k in ("rig", "lights", "steps"):
        if k not in data:
            raise ConfigError("missing key", file=file, key=k)
    base = p.parent
    name = str(data.get("name", p.stem))
    rig_src, rig_path = _sub_source(data["rig"], base, "rig", file)
    rig = load_rig(rig_src, file=rig_path or file)
    extra = {"rig.toml": dumps_toml(rig_to_table(rig))}
    water = None
    if "water" in data:
        w_src, w_path = _sub_source(data["water"], base, "water", file)
        water = load_water(w_src, file=w_path or file)
        extra["water.toml"] = dumps_toml(water_to_table(water))
    board = None
    if "board" in data:
        from uwlab.scene.board_file import board_from_dict, load_board

        b_src, b_path = _sub_source(data["board"], base, "board", file)
        board = (
            load_board(b_path) if b_path is not None else board_from_dict(dict(b_src), source=file)
        )
        extra["board.toml"] = board.to_toml()

    names = [light.name for light in rig.lights]
    chans = data["lights"]
    if not isinstance(chans, dict):
        raise ConfigError(
            "must be a table: rig light name = controller channel", file=file, key="lights"
        )
    channels: dict[str, int] = {}
    for n, c in chans.items():
        if n not in names:
            raise ConfigError(
                f"no light {n!r} in the rig (lights: {names})", file=file, key=f"lights.{n}"
            )
        if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < 16:
            raise ConfigError(
                f"must be a channel number 0..15, got {c!r}", file=file, key=f"lights.{n}"
            )
        channels[n] = c
    missing = [n for n in names if n not in channels]
    if missing:
        raise ConfigError(
            f"rig lights {missing} have no controller channel", file=file, key="lights"
        )
    if len(set(channels.values())) != len(channels):
        raise ConfigError(f"two lights share a channel: {channels}", file=file, key="lights")

    fmt = data.get("frame_format", "png")
    if fmt not in ("png", "tiff"):
        raise ConfigError(f'must be "png" or "tiff", got {fmt!r}', file=file, key="frame_format")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"must be an integer >= 0, got {seed!r}", file=file, key="seed")
    settle = _number(
        data.get("settle_timeout_s", 5.0),
        file=file,
        key="settle_timeout_s",
        lo=0.0,
        hi=600.0,
        open_lo=True,
    )

    steps = data["steps"]
    if not isinstance(steps, list) or not steps or not all(isinstance(s, dict) for s in steps):
        raise ConfigError("must be a non-empty array of tables [[steps]]", file=file, key="steps")
    frames: list[PlannedFrame] = []
    seen_names: set[str] = set()
    for si, st in enumerate(steps):
        key = f"steps[{si}]"
        unknown = sorted(set(st) - _STEP_KEYS)
        if unknown:
            raise ConfigError(
                f"unknown key (allowed: {', '.join(sorted(_STEP_KEYS))})",
                file=file,
                key=f"{key}.{unknown[0]}",
            )
        sname = str(st.get("name", f"step{si}"))
        if sname in seen_names:
            raise ConfigError(f"duplicate step name {sname!r}", file=file, key=f"{key}.name")
        seen_names.add(sname)
        target = None
        if "target" in st:
            t = st["target"]
            if not isinstance(t, dict) or set(t) != {"rvec", "tvec"}:
                raise ConfigError(
                    f"must be {{ rvec = [...], tvec = [...] }}, got {t!r}",
                    file=file,
                    key=f"{key}.target",
                )
            try:
                target = TargetPose(tuple(t["rvec"]), tuple(t["tvec"]))
            except (TypeError, ValueError, ConfigError) as exc:
                raise ConfigError(str(exc), file=file, key=f"{key}.target") from None
            if target.tvec[2] <= 0:
                raise ConfigError(
                    f"board must be in front of the camera (z > 0), got {t['tvec']}",
                    file=file,
                    key=f"{key}.target.tvec",
                )
        prompt = st.get("prompt")
        if prompt is not None and not isinstance(prompt, str):
            raise ConfigError(f"must be a string, got {prompt!r}", file=file, key=f"{key}.prompt")
        if "target" in st and board is None:
            raise ConfigError(
                "a target pose needs `board` at the top of the plan", file=file, key=f"{key}.target"
            )
        settings = st.get("lights", [{n: 1.0 for n in names}])
        if isinstance(settings, dict):
            settings = [settings]
        if not isinstance(settings, list) or not settings:
            raise ConfigError(
                "must be a table or a non-empty array of tables", file=file, key=f"{key}.lights"
            )
        resolved: list[tuple[tuple[str, float], ...]] = []
        for li, s in enumerate(settings):
            if not isinstance(s, dict):
                raise ConfigError(
                    f"must be a table light = level, got {s!r}",
                    file=file,
                    key=f"{key}.lights[{li}]",
                )
            for n in s:
                if n not in names:
                    raise ConfigError(
                        f"no light {n!r} in the rig", file=file, key=f"{key}.lights[{li}].{n}"
                    )
            resolved.append(
                tuple(
                    (
                        n,
                        _number(
                            s.get(n, 0.0), file=file, key=f"{key}.lights[{li}].{n}", lo=0.0, hi=1.0
                        ),
                    )
                    for n in names
                )
            )
        exps = st.get("exposures_s")
        if exps is None:
            raise ConfigError("missing key", file=file, key=f"{key}.exposures_s")
        if not isinstance(exps, list) or not exps:
            exps = [exps]
        exposures = [
            _number(e, file=file, key=f"{key}.exposures_s", lo=0.0, hi=3600.0, open_lo=True)
            for e in exps
        ]
        repeats = st.get("repeats", 1)
        if isinstance(repeats, bool) or not isinstance(repeats, int) or not 1 <= repeats <= 10000:
            raise ConfigError(
                f"must be an integer 1..10000, got {repeats!r}", file=file, key=f"{key}.repeats"
            )
        gain = _number(
            st.get("gain", 1.0), file=file, key=f"{key}.gain", lo=0.0, hi=1e6, open_lo=True
        )
        for lights in resolved:
            for e in exposures:
                for r in range(repeats):
                    i = len(frames)
                    frames.append(
                        PlannedFrame(i, f"f{i:05d}", sname, si, lights, e, gain, r, target, prompt)
                    )
    if len(frames) > 100000:
        raise ConfigError(
            f"plan expands to {len(frames)} frames (limit 100000)", file=file, key="steps"
        )
    return SessionPlan(
        name=name,
        rig=rig,
        water=water,
        board=board,
        channels=channels,
        frames=frames,
        frame_format=fmt,
        seed=seed,
        settle_timeout_s=settle,
        source=p,
        source_text=text,
        extra_files=extra,
    )


# ---------------------------------------------------------------------- atomic files
def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a fsynced temporary file in the same folder + rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def encode_image(image: NDArray[Any], fmt: str) -> tuple[bytes, str]:
    """Encode DN as 16-bit (or 8-bit, as delivered) PNG, or TIFF; returns (bytes, suffix).

    PNG holds (H, W), (H, W, 3) (RGB order in the file's sense) or (H, W, 4); other channel
    counts go to TIFF.
    """
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(f"frame must be uint8 or uint16 DN, got {img.dtype}")
    c = 1 if img.ndim == 2 else img.shape[2]
    if fmt == "png" and c in (1, 3, 4):
        arr = img if img.ndim == 2 else img[..., 0] if c == 1 else img
        if arr.ndim == 3:
            arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR if c == 3 else cv2.COLOR_RGBA2BGRA)
        ok, buf = cv2.imencode(".png", arr)
        if not ok:
            raise InputError(f"cannot encode frame {img.shape} {img.dtype} as PNG")
        return buf.tobytes(), ".png"
    import tifffile

    bio = io.BytesIO()
    tifffile.imwrite(bio, img, photometric="rgb" if c == 3 else "minisblack")
    return bio.getvalue(), ".tif"


# --------------------------------------------------------------------------- runner
@dataclass
class SessionResult:
    out: Path
    n_planned: int
    n_captured: int  # this run
    n_resumed: int  # already there
    removed: list[str]

    def to_dict(self) -> dict[str, Any]:
        return {
            "out": str(self.out),
            "frames_planned": self.n_planned,
            "frames_captured": self.n_captured,
            "frames_resumed": self.n_resumed,
            "removed_incomplete": self.removed,
        }


def _now() -> tuple[str, float]:
    t = time.time()
    return _dt.datetime.fromtimestamp(t, tz=_dt.UTC).isoformat(timespec="milliseconds"), t


def read_manifest(out: Path) -> dict[str, Any] | None:
    p = out / "manifest.json"
    if not p.exists():
        return None
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: corrupt manifest ({exc})") from exc
    if data.get("schema") != MANIFEST_SCHEMA:
        raise InputError(f"{p}: not a {MANIFEST_SCHEMA} manifest")
    return dict(data)


def _prepare_dir(out: Path, plan: SessionPlan, *, overwrite: bool) -> dict[str, Any]:
    """Create or check the session directory; return the manifest to continue."""
    session_file = out / "session.json"
    if out.exists() and any(out.iterdir()):
        if session_file.exists():
            try:
                old = json.loads(session_file.read_text(encoding="utf-8"))
            except json.JSONDecodeError as exc:
                raise InputError(f"{session_file}: corrupt ({exc})") from exc
            if old.get("plan_sha256") != plan.digest:
                if not overwrite:
                    raise ConfigError(
                        f"{out} holds a session of a different plan "
                        f"(sha256 {str(old.get('plan_sha256'))[:12]}..., "
                        f"this plan {plan.digest[:12]}...); use another --out or --overwrite"
                    )
                _remove_session(out)
        elif _only_setup_files(out):
            pass  # interrupted while setting up: start afresh
        else:
            # never delete what is not ours, not even with --overwrite
            raise ConfigError(f"{out} exists and is not a capture session; use another --out")
    (out / "frames").mkdir(parents=True, exist_ok=True)
    if not session_file.exists():
        for name, text in plan.extra_files.items():
            write_atomic(out / name, text.encode())
        write_atomic(out / "plan.toml", plan.source_text.encode())
        stamp, _ = _now()
        session = {
            "schema": SESSION_SCHEMA,
            "name": plan.name,
            "plan_sha256": plan.digest,
            "plan": "plan.toml",
            "rig": "rig.toml",
            "water": "water.toml" if plan.water is not None else None,
            "board": "board.toml" if plan.board is not None else None,
            "channels": plan.channels,
            "frame_format": plan.frame_format,
            "seed": plan.seed,
            "n_frames": len(plan.frames),
            "created_utc": stamp,
            "frames": [f.to_dict() for f in plan.frames],
        }
        write_atomic(session_file, (json.dumps(session, indent=1) + "\n").encode())
    manifest = read_manifest(out)
    if manifest is None:
        manifest = {
            "schema": MANIFEST_SCHEMA,
            "plan_sha256": plan.digest,
            "complete": False,
            "frames": [],
        }
    return manifest


_SETUP_FILES = {"plan.toml", "rig.toml", "water.toml", "board.toml", "frames"}


def _only_setup_files(out: Path) -> bool:
    for p in out.iterdir():
        if p.name == "frames":
            if p.is_dir() and not any(p.iterdir()):
                continue
            return False
        if p.name not in _SETUP_FILES and not (p.name.startswith(".") and p.name.endswith(".tmp")):
            return False
    return True


def _remove_session(out: Path) -> None:
    """Delete the files of a session (only those a session writes), for --overwrite."""
    frames = out / "frames"
    if frames.is_dir():
        shutil.rmtree(frames)
    for name in (*_SETUP_FILES - {"frames"}, "session.json", "manifest.json"):
        with contextlib.suppress(FileNotFoundError):
            (out / name).unlink()
    for p in out.glob(".*.tmp"):
        p.unlink()


def _verify(out: Path, manifest: dict[str, Any]) -> tuple[list[dict[str, Any]], list[str]]:
    """Keep manifest entries whose files exist with the recorded checksums."""
    good: list[dict[str, Any]] = []
    dropped: list[dict[str, Any]] = []
    for e in manifest["frames"]:
        ok = True
        for k in ("file", "sidecar"):
            p = out / e[k]
            if not p.is_file() or file_sha256(p) != e[f"{k}_sha256"]:
                ok = False
        (good if ok else dropped).append(e)
    return good, [e["id"] for e in dropped]


def _clean_orphans(out: Path, keep: set[str]) -> list[str]:
    removed = []
    for p in sorted((out / "frames").iterdir()):
        rel = f"frames/{p.name}"
        if rel not in keep:
            if p.is_dir():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(rel)
    for p in out.glob(".*.tmp"):
        p.unlink()
        removed.append(p.name)
    return removed


def _light_record(status: ControllerStatus, channels: Mapping[str, int]) -> dict[str, Any]:
    by = {c.channel: c for c in status.channels}
    rec = {}
    for name, ch in channels.items():
        c = by[ch]
        rec[name] = {
            "channel": ch,
            "enabled": c.enabled,
            "setpoint": c.setpoint,
            "level": c.level,
            "output": c.output,
            "temperature_c": c.temperature_c,
            "fault": c.fault,
            "pulse_width_s": c.pulse_width_s,
        }
    return rec


def _sensor_record(rig: Rig, exposure_s: float, gain: float) -> dict[str, Any] | None:
    s = rig.sensor
    if s is None:
        return None
    return {
        "black_level": float(s.black_level),
        "white_level": float(s.white_level),
        "gain_e": float(s.gain_e) * gain,
        "read_noise_dn": float(s.read_noise_dn),
        "k": None if s.k is None else [float(x) for x in np.atleast_1d(s.k)],
        "exposure_s": exposure_s,
        "bayer": s.bayer,
    }


def _apply_lights(
    lights: LightController, plan: SessionPlan, levels: Mapping[str, float]
) -> ControllerStatus:
    for name, ch in plan.channels.items():
        level = levels[name]
        lights.set_intensity(ch, level)
        lights.set_enabled(ch, level > 0)
    status = lights.wait_settled(timeout_s=plan.settle_timeout_s)
    _check_lights(status, plan, levels)
    return status


def _check_lights(status: ControllerStatus, plan: SessionPlan, levels: Mapping[str, float]) -> None:
    by = {c.channel: c for c in status.channels}
    bad = []
    for name, ch in plan.channels.items():
        c = by[ch]
        if c.fault or abs(c.output - levels[name]) > 1e-3:
            bad.append(
                f"{name} (ch{ch}): wanted {levels[name]:.4f}, reads {c.output:.4f}"
                + (f", fault {c.fault}" if c.fault else "")
            )
    if bad:
        raise DeviceFaultError("light controller is not at the planned levels: " + "; ".join(bad))


def run_session(
    plan: SessionPlan,
    out: str | os.PathLike[str],
    *,
    camera: Camera,
    lights: LightController,
    overwrite: bool = False,
    progress: bool | None = None,
    prompt: Callable[[str], None] | None = None,
    simulated: bool | None = None,
    max_frames: int | None = None,
) -> SessionResult:
    """Run (or resume) a capture session into ``out``.

    Parameters
    ----------
    plan : SessionPlan
    out : path
        Session directory; an existing session of the same plan is resumed.
    camera, lights : Camera, LightController
    overwrite : bool
        Replace a session of a different plan in ``out`` (only the files a session
        writes are deleted). A non-empty directory that is not a session is always refused.
    progress : bool, optional
        Progress bar on stderr; default: only when stderr is a TTY.
    prompt : callable, optional
        Called with a step's operator prompt when the step begins (default: print it to
        stderr). A :class:`SimulatedCamera` is moved to the step's target pose instead.
    simulated : bool, optional
        Whether the target poses are simulation truth (default: camera is simulated).
    max_frames : int, optional
        Stop after capturing this many frames in this run (tests, partial runs).

    Returns
    -------
    SessionResult
    """
    out = Path(out)
    manifest = _prepare_dir(out, plan, overwrite=overwrite)
    entries, dropped = _verify(out, manifest)
    keep = {e["file"] for e in entries} | {e["sidecar"] for e in entries}
    removed = _clean_orphans(out, keep)
    done = {e["index"] for e in entries}
    manifest["frames"] = entries
    if dropped:
        print(
            f"uwlab capture: {len(dropped)} frames failed their checksum "
            f"and are recaptured: {dropped}",
            file=sys.stderr,
        )
    sim = isinstance(camera, SimulatedCamera) if simulated is None else simulated
    todo = [f for f in plan.frames if f.index not in done]
    n_resumed = len(plan.frames) - len(todo)
    bar = _progress(len(plan.frames), n_resumed, progress)
    captured = 0
    current_levels: tuple[tuple[str, float], ...] | None = None
    current_step: int | None = None
    status: ControllerStatus | None = None
    try:
        for f in todo:
            if max_frames is not None and captured >= max_frames:
                break
            if f.step_index != current_step:
                current_step = f.step_index
                if bar is not None:
                    bar.set_postfix_str(f.step)
                if isinstance(camera, SimulatedCamera):
                    camera.set_target(f.target)
                if f.prompt:
                    if sim or prompt is None:
                        print(f"uwlab capture: step {f.step}: {f.prompt}", file=sys.stderr)
                    else:
                        prompt(f.prompt)
            if f.lights != current_levels:
                status = _apply_lights(lights, plan, dict(f.lights))
                current_levels = f.lights
            else:
                status = lights.status()
                _check_lights(status, plan, dict(f.lights))
            camera.set_exposure(f.exposure_s)
            camera.set_gain(f.gain)
            if isinstance(camera, SimulatedCamera):
                camera.rng = np.random.default_rng([plan.seed, f.index])
            stamp, t_unix = _now()
            frame = camera.capture()
            after = lights.status()
            _write_frame(out, plan, f, frame, status, after, stamp, t_unix, sim, manifest)
            captured += 1
            if bar is not None:
                bar.update(1)
        if len(manifest["frames"]) == len(plan.frames):
            manifest["complete"] = True
            _write_manifest(out, manifest)
    finally:
        if bar is not None:
            bar.close()
    return SessionResult(out, len(plan.frames), captured, n_resumed, removed)


def _progress(total: int, initial: int, enabled: bool | None) -> Any:
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, file=sys.stderr, unit="frame", desc="capture")


def _write_manifest(out: Path, manifest: dict[str, Any]) -> None:
    manifest["frames"].sort(key=lambda e: e["index"])
    write_atomic(out / "manifest.json", (json.dumps(manifest, indent=1) + "\n").encode())


def _write_frame(
    out: Path,
    plan: SessionPlan,
    f: PlannedFrame,
    frame: Frame,
    before: ControllerStatus,
    after: ControllerStatus,
    stamp: str,
    t_unix: float,
    sim: bool,
    manifest: dict[str, Any],
) -> None:
    if frame.raw_path is not None:
        data = Path(frame.raw_path).read_bytes()
        suffix = Path(frame.raw_path).suffix.lower()
    else:
        if frame.image is None:
            raise InputError(f"camera delivered neither an image nor a file for frame {f.id}")
        data, suffix = encode_image(frame.image, plan.frame_format)
    rel = f"frames/{f.id}{suffix}"
    rel_side = f"frames/{f.id}.json"
    image_sha = sha256(data)
    meta = {
        k: v
        for k, v in frame.metadata.items()
        if k not in ("controller", "light_outputs", "target")
    }
    shape = None if frame.image is None else list(np.shape(frame.image))
    sidecar = {
        "schema": FRAME_SCHEMA,
        "id": f.id,
        "index": f.index,
        "step": f.step,
        "repeat": f.repeat,
        "file": Path(rel).name,
        "sha256": image_sha,
        "time_utc": stamp,
        "time_unix": t_unix,
        "exposure_s": float(frame.metadata.get("exposure_s", f.exposure_s)),
        "gain": float(frame.metadata.get("gain", f.gain)),
        "shape": shape,
        "dtype": None if frame.image is None else str(np.asarray(frame.image).dtype),
        "lights": _light_record(before, plan.channels),
        "temperatures_after_c": {
            n: after.channels[ch].temperature_c for n, ch in plan.channels.items()
        },
        "controller": {
            "firmware": before.firmware,
            "faults": before.faults,
            "pulse_count": before.pulse_count,
        },
        "target": None
        if f.target is None
        else {
            **f.target.to_dict(),
            "frame": "camera (OpenCV), board origin",
            "source": "simulation truth" if sim else "plan (nominal)",
        },
        "prompt": f.prompt,
        "sensor": _sensor_record(
            plan.rig,
            float(frame.metadata.get("exposure_s", f.exposure_s)),
            float(frame.metadata.get("gain", f.gain)),
        ),
        "camera": _json_safe(meta),
        "simulated": sim,
    }
    side_bytes = (json.dumps(sidecar, indent=1) + "\n").encode()
    write_atomic(out / rel, data)
    write_atomic(out / rel_side, side_bytes)
    manifest["frames"].append(
        {
            "index": f.index,
            "id": f.id,
            "file": rel,
            "file_sha256": image_sha,
            "sidecar": rel_side,
            "sidecar_sha256": sha256(side_bytes),
        }
    )
    _write_manifest(out, manifest)


def _json_safe(obj: Any) -> Any:
    from uwlab.capture.cameras import _jsonable

    return _jsonable(obj)


def iter_frames(session_dir: str | os.PathLike[str]) -> Iterator[tuple[Path, dict[str, Any]]]:
    """(image path, sidecar) of every frame the manifest lists, in plan order.

    Checks each file's SHA-256 against the manifest.

    Raises
    ------
    InputError
        Missing manifest, or a file that does not match its checksum.
    """
    out = Path(session_dir)
    manifest = read_manifest(out)
    if manifest is None:
        raise InputError(f"{out}: no manifest.json (not a capture session)")
    for e in manifest["frames"]:
        img, side = out / e["file"], out / e["sidecar"]
        for p, k in ((img, "file_sha256"), (side, "sidecar_sha256")):
            if not p.is_file() or file_sha256(p) != e[k]:
                raise InputError(f"{p}: missing or does not match its SHA-256 in the manifest")
        yield img, json.loads(side.read_text(encoding="utf-8"))
