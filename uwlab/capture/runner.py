"""Running a capture plan against a camera and a light controller, resumably.

:func:`run_session` opens the session directory (:class:`~uwlab.capture.store.SessionStore`),
keeps the frames already captured, and for every missing frame of the plan sets the lights
(checking they reached the planned levels), the exposure and the gain, captures, and hands
the frame to the store. Re-running the same command on the same directory continues where
an interrupted run stopped.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uwlab.capture.cameras import SimulatedCamera
from uwlab.capture.devices import Camera, ControllerStatus, LightController
from uwlab.capture.plan import SessionPlan
from uwlab.capture.store import SessionStore, utc_now
from uwlab.errors import DeviceFaultError

__all__ = ["SessionResult", "run_session"]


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
    store = SessionStore(out, plan, overwrite=overwrite)
    dropped, removed = store.verify()
    done = store.done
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
            stamp, t_unix = utc_now()
            frame = camera.capture()
            after = lights.status()
            store.add_frame(
                f, frame, before=status, after=after, stamp=stamp, t_unix=t_unix, simulated=sim
            )
            captured += 1
            if bar is not None:
                bar.update(1)
        store.finish()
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
