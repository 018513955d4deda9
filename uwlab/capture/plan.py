"""Capture plans: the ``uwlab.session/1`` file, validated and expanded into frames.

Every key of a plan is checked before any device is touched (errors name file, key and
value); the expansion (steps x light settings x exposures x repeats) gives each frame a
position that never changes for a given plan, which is what a resumed session relies on.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uwlab.capture.cameras import TargetPose
from uwlab.errors import ConfigError
from uwlab.io.limits import as_float, check_frame_count
from uwlab.optics.water import Water
from uwlab.scene import (
    dumps_toml,
    load_rig,
    load_water,
    read_toml,
    rig_to_table,
    water_to_table,
)
from uwlab.scene.board import Board
from uwlab.scene.board_file import board_from_dict, load_board
from uwlab.scene.scene import Rig

__all__ = ["PLAN_SCHEMA", "PlannedFrame", "SessionPlan", "load_plan"]

PLAN_SCHEMA = "uwlab.session/1"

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

#: largest target pose components a plan may give: rotation vector [rad], translation [m]
MAX_ROTATION_RAD = 100.0
MAX_DISTANCE_M = 1000.0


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
        try:
            p = (base / value).resolve()
            found = p.is_file()
        except (OSError, ValueError):  # a name too long, a NUL byte
            found = False
        if not found:
            raise ConfigError(
                f"file {_short(value)} not found (relative to the plan)", file=file, key=key
            )
        return p, p
    if isinstance(value, dict):
        return value, None
    raise ConfigError(
        f"must be a file path or an inline table, got {_short(value)}", file=file, key=key
    )


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _number(v: Any, *, file: str, key: str, lo: float, hi: float, open_lo: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(as_float(v)):
        raise ConfigError(f"must be a finite number, got {_short(v)}", file=file, key=key)
    x = float(v)
    if x < lo or x > hi or (open_lo and x == lo):
        raise ConfigError(
            f"must be in {'(' if open_lo else '['}{lo:g}, {hi:g}], got {_short(v)}",
            file=file,
            key=key,
        )
    return x


def load_plan(path: str | os.PathLike[str]) -> SessionPlan:
    """Read and validate a session plan (``uwlab.session/1``).

    Every key is checked before any device is touched; errors name file, key and value.

    Raises
    ------
    ConfigError
    """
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
            f'must be "{PLAN_SCHEMA}", got {_short(data.get("schema"))}', file=file, key="schema"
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
                f"must be a channel number 0..15, got {_short(c)}", file=file, key=f"lights.{n}"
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
        raise ConfigError(
            f'must be "png" or "tiff", got {_short(fmt)}', file=file, key="frame_format"
        )
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ConfigError(
            f"must be an integer 0..2^63-1, got {_short(seed)}", file=file, key="seed"
        )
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
            raise ConfigError(f"duplicate step name {_short(sname)}", file=file, key=f"{key}.name")
        seen_names.add(sname)
        target = None
        if "target" in st:
            t = st["target"]
            if not isinstance(t, dict) or set(t) != {"rvec", "tvec"}:
                raise ConfigError(
                    f"must be {{ rvec = [...], tvec = [...] }}, got {_short(t)}",
                    file=file,
                    key=f"{key}.target",
                )
            try:
                target = TargetPose(tuple(t["rvec"]), tuple(t["tvec"]))
            except (TypeError, ValueError, OverflowError, ConfigError) as exc:
                raise ConfigError(str(exc), file=file, key=f"{key}.target") from None
            if target.tvec[2] <= 0:
                raise ConfigError(
                    f"board must be in front of the camera (z > 0), got {t['tvec']}",
                    file=file,
                    key=f"{key}.target.tvec",
                )
            for part, bound in (("rvec", MAX_ROTATION_RAD), ("tvec", MAX_DISTANCE_M)):
                if any(abs(x) > bound for x in getattr(target, part)):
                    raise ConfigError(
                        f"components must lie within +-{bound:g}, got {_short(t[part])}",
                        file=file,
                        key=f"{key}.target.{part}",
                    )
        prompt = st.get("prompt")
        if prompt is not None and not isinstance(prompt, str):
            raise ConfigError(
                f"must be a string, got {_short(prompt)}", file=file, key=f"{key}.prompt"
            )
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
                    f"must be a table light = level, got {_short(s)}",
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
                f"must be an integer 1..10000, got {_short(repeats)}",
                file=file,
                key=f"{key}.repeats",
            )
        gain = _number(
            st.get("gain", 1.0), file=file, key=f"{key}.gain", lo=0.0, hi=1e6, open_lo=True
        )
        # counted before building: a plan of 10^7 frames must not allocate them first
        check_frame_count(len(frames) + len(resolved) * len(exposures) * repeats, file=file)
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
