"""The session directory (docs/reference/session-directory.md): setup files, frames with
their sidecars, and the manifest that says which frames are captured.

Integrity rules: every file is written to a temporary name, fsynced and renamed
(:func:`uwlab.io.atomic.write_atomic`, then the folder is fsynced); a frame counts as
captured only once ``manifest.json`` (itself replaced atomically) lists it with the SHA-256
of its image and sidecar. :meth:`SessionStore.verify` keeps the listed frames whose files
match, deletes anything not listed (the remains of an interrupted write), and the runner
captures only what is missing, so no frame is lost or duplicated.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import io
import json
import os
import shutil
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.capture.devices import ControllerStatus, Frame
from uwlab.capture.plan import PlannedFrame, SessionPlan
from uwlab.errors import ConfigError, InputError
from uwlab.io.atomic import write_atomic
from uwlab.io.jsonsafe import dumps
from uwlab.scene.scene import Rig

__all__ = [
    "FRAME_SCHEMA",
    "MANIFEST_SCHEMA",
    "SESSION_SCHEMA",
    "SessionStore",
    "encode_image",
    "file_sha256",
    "iter_frames",
    "read_manifest",
    "sha256",
    "utc_now",
]

SESSION_SCHEMA = "uwlab.capture-session/1"
MANIFEST_SCHEMA = "uwlab.capture-manifest/1"
FRAME_SCHEMA = "uwlab.capture-frame/1"


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write(path: Path, data: bytes) -> None:
    """Atomic, fsynced write, then fsync of the folder so that the rename is durable."""
    write_atomic(path, data)
    _fsync_dir(path.parent)


def _json_bytes(obj: Any) -> bytes:
    """Strict JSON (NaN and infinities as null), one key per line, newline-terminated."""
    return (dumps(obj, indent=1) + "\n").encode()


def sha256(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's content (read in 1 MiB chunks)."""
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


def utc_now() -> tuple[str, float]:
    """(ISO 8601 UTC time stamp with milliseconds, Unix time) of now."""
    t = time.time()
    stamp = datetime.datetime.fromtimestamp(t, tz=datetime.UTC).isoformat(timespec="milliseconds")
    return stamp, t


def read_manifest(out: Path) -> dict[str, Any] | None:
    """The ``manifest.json`` of session directory ``out``; None when there is none yet.

    Raises
    ------
    InputError
        The manifest is corrupt or not a ``uwlab.capture-manifest/1``.
    """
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


class SessionStore:
    """The session directory of one plan, opened for writing (created, or continued).

    Opening creates the directory and its setup files (``plan.toml``, ``rig.toml``...,
    ``session.json``) or checks that an existing one holds a session of the same plan.

    Parameters
    ----------
    out : path
        Session directory.
    plan : SessionPlan
    overwrite : bool
        Replace a session of a different plan (only the files a session writes are
        deleted). A non-empty directory that is not a session is always refused.

    Raises
    ------
    ConfigError
        ``out`` holds another plan's session (without ``overwrite``) or other files.
    InputError
        A corrupt ``session.json`` or ``manifest.json``.
    """

    def __init__(self, out: str | os.PathLike[str], plan: SessionPlan, *, overwrite: bool = False):
        self.out = Path(out)
        self.plan = plan
        #: the manifest as it will next be written; ``frames`` lists the captured frames
        self.manifest = self._prepare(overwrite=overwrite)

    # ------------------------------------------------------------------ setup
    def _prepare(self, *, overwrite: bool) -> dict[str, Any]:
        """Create or check the session directory; return the manifest to continue."""
        out, plan = self.out, self.plan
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
                _write(out / name, text.encode())
            _write(out / "plan.toml", plan.source_text.encode())
            stamp, _ = utc_now()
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
            _write(session_file, _json_bytes(session))
        manifest = read_manifest(out)
        if manifest is None:
            manifest = {
                "schema": MANIFEST_SCHEMA,
                "plan_sha256": plan.digest,
                "complete": False,
                "frames": [],
            }
        return manifest

    # ------------------------------------------------------------------ resume
    def verify(self) -> tuple[list[str], list[str]]:
        """Keep the manifest's frames whose files match their checksums; delete the rest.

        Files in ``frames/`` that the kept entries do not list, and temporary files, are
        deleted (the remains of an interrupted write). The manifest on disk is rewritten
        with the next frame.

        Returns
        -------
        dropped : list of str
            Ids of listed frames that failed their checksum (to be captured again).
        removed : list of str
            Paths (relative to the directory) of the files deleted.
        """
        good: list[dict[str, Any]] = []
        dropped: list[str] = []
        for e in self.manifest["frames"]:
            ok = True
            for k in ("file", "sidecar"):
                p = self.out / e[k]
                if not p.is_file() or file_sha256(p) != e[f"{k}_sha256"]:
                    ok = False
            if ok:
                good.append(e)
            else:
                dropped.append(e["id"])
        keep = {e["file"] for e in good} | {e["sidecar"] for e in good}
        removed = _clean_orphans(self.out, keep)
        self.manifest["frames"] = good
        return dropped, removed

    @property
    def done(self) -> set[int]:
        """Plan indices of the frames listed as captured."""
        return {e["index"] for e in self.manifest["frames"]}

    # ------------------------------------------------------------------ frames
    def add_frame(
        self,
        f: PlannedFrame,
        frame: Frame,
        *,
        before: ControllerStatus,
        after: ControllerStatus,
        stamp: str,
        t_unix: float,
        simulated: bool,
    ) -> None:
        """Write one frame's image and sidecar, then list it in the manifest.

        ``before`` is the controller state the frame was taken under, ``after`` the one
        read right after the exposure (for the temperatures); ``stamp``, ``t_unix`` the
        time of the exposure (:func:`utc_now`).
        """
        plan, out = self.plan, self.out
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
        side_bytes = _json_bytes(
            _sidecar(plan, f, frame, before, after, stamp, t_unix, simulated, rel, image_sha)
        )
        _write(out / rel, data)
        _write(out / rel_side, side_bytes)
        self.manifest["frames"].append(
            {
                "index": f.index,
                "id": f.id,
                "file": rel,
                "file_sha256": image_sha,
                "sidecar": rel_side,
                "sidecar_sha256": sha256(side_bytes),
            }
        )
        self.write_manifest()

    def finish(self) -> bool:
        """Mark the session complete if every planned frame is listed; returns whether."""
        if len(self.manifest["frames"]) != len(self.plan.frames):
            return False
        self.manifest["complete"] = True
        self.write_manifest()
        return True

    def write_manifest(self) -> None:
        """Replace ``manifest.json`` atomically (frames in plan order)."""
        self.manifest["frames"].sort(key=lambda e: e["index"])
        _write(self.out / "manifest.json", _json_bytes(self.manifest))


def _sidecar(
    plan: SessionPlan,
    f: PlannedFrame,
    frame: Frame,
    before: ControllerStatus,
    after: ControllerStatus,
    stamp: str,
    t_unix: float,
    sim: bool,
    rel: str,
    image_sha: str,
) -> dict[str, Any]:
    """The ``uwlab.capture-frame/1`` sidecar of one frame."""
    meta = {
        k: v
        for k, v in frame.metadata.items()
        if k not in ("controller", "light_outputs", "target")
    }
    shape = None if frame.image is None else list(np.shape(frame.image))
    exposure_s = float(frame.metadata.get("exposure_s", f.exposure_s))
    gain = float(frame.metadata.get("gain", f.gain))
    return {
        "schema": FRAME_SCHEMA,
        "id": f.id,
        "index": f.index,
        "step": f.step,
        "repeat": f.repeat,
        "file": Path(rel).name,
        "sha256": image_sha,
        "time_utc": stamp,
        "time_unix": t_unix,
        "exposure_s": exposure_s,
        "gain": gain,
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
        "sensor": _sensor_record(plan.rig, exposure_s, gain),
        "camera": meta,
        "simulated": sim,
    }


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
