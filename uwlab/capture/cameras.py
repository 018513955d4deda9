"""Cameras: the physically based :class:`SimulatedCamera`, :class:`OpenCVCamera` (UVC via
cv2.VideoCapture) and :class:`RawFolderCamera` (RAW files written by a tethering tool).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.capture.devices import Camera, Frame, LightController
from uwlab.errors import ConfigError, DeviceDisconnectedError, DeviceTimeoutError, InputError
from uwlab.io.jsonsafe import to_jsonable
from uwlab.optics.water import Water
from uwlab.scene.board import Board
from uwlab.scene.scene import Rig, Scene
from uwlab.scene.surfaces import Plane, Surface
from uwlab.sensor.params import SensorParams

#: a renderer takes a Scene and returns model.render's dict (at least "total": (H, W, C))
Renderer = Callable[[Scene], Mapping[str, NDArray[np.floating[Any]]]]


@dataclass(frozen=True)
class TargetPose:
    """Pose of the target board in the camera frame (OpenCV's solvePnP convention).

    X_cam = R(rvec) X_board + tvec; ``rvec`` a Rodrigues vector (rad), ``tvec`` in m.
    """

    rvec: tuple[float, float, float]
    tvec: tuple[float, float, float]

    def __post_init__(self) -> None:
        for name in ("rvec", "tvec"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3 or not all(np.isfinite(v)):
                raise ConfigError(
                    f"must be 3 finite numbers, got {list(getattr(self, name))}",
                    key=f"target.{name}",
                )
            object.__setattr__(self, name, v)

    @property
    def rotation(self) -> NDArray[np.float64]:
        """(3, 3) rotation board -> camera."""
        r, _ = cv2.Rodrigues(np.asarray(self.rvec, dtype=np.float64))
        return np.asarray(r)

    def to_dict(self) -> dict[str, list[float]]:
        return {"rvec": list(self.rvec), "tvec": list(self.tvec)}


def board_plane(board: Board, pose: TargetPose, *, texels_per_m: float) -> Plane:
    """The board as a textured :class:`Plane` at ``pose`` (texel (0, 0) at the board origin)."""
    r = pose.rotation
    w, h = board.size_m
    t = np.asarray(pose.tvec)
    center = t + r @ np.array([w / 2, h / 2, 0.0])
    tex = board.render_texture(texels_per_m, supersample=2).astype(np.float64)
    return Plane(
        center=center, u_axis=r[:, 0], v_axis=r[:, 1], size=(w, h), albedo=tex, name="board"
    )


def _default_renderer(quality: str) -> Renderer:
    def render(scene: Scene) -> Mapping[str, NDArray[np.floating[Any]]]:
        from uwlab.model import render as model_render

        return model_render(scene, components=None, quality=quality)

    return render


class SimulatedCamera(Camera):
    """A camera that renders the tank with the model, lit by what the controller reports.

    At each capture it reads every light's output level back from ``lights`` (for the
    serial driver: over the wire, from the firmware), scales the rig's lights by those
    levels, renders the scene (rig, water, target board at the current pose) and passes
    the radiance through the sensor model (shot and read noise, black level, clipping)
    with the current exposure and gain.

    Parameters
    ----------
    rig : Rig
        Camera, sensor (``rig.sensor``; an ideal sensor if None) and lights at level 1.
    water : Water
    lights : LightController
        Read at every capture.
    channels : mapping of str to int
        Rig light name -> controller channel; every rig light must be mapped.
    board : Board, optional
        The target; without one (or with pose None) the camera sees open water.
    renderer : callable, optional
        ``renderer(scene) -> {"total": (H, W, C)}``; default :func:`uwlab.model.render`.
    quality : str
        Passed to the default renderer.
    rng : int or numpy.random.Generator, optional
        Seed of the sensor noise.
    noise : bool
        False gives the noise-free expected DN (rounded).

    Notes
    -----
    Gain multiplies the sensor's ``gain_e`` (DN per electron). Renders are cached per
    (light outputs, pose): repeats and exposure brackets cost only the sensor model.
    Strobe timing is not modelled: a channel's output level is taken as constant during
    the whole exposure.
    """

    gain_range = (1.0, 16.0)

    def __init__(
        self,
        rig: Rig,
        water: Water,
        *,
        lights: LightController,
        channels: Mapping[str, int],
        board: Board | None = None,
        renderer: Renderer | None = None,
        quality: str = "fast",
        rng: int | np.random.Generator | None = None,
        noise: bool = True,
    ):
        super().__init__()
        names = [light.name for light in rig.lights]
        missing = [n for n in names if n not in channels]
        unknown = [n for n in channels if n not in names]
        if missing or unknown:
            raise ConfigError(
                f"every rig light needs a controller channel: missing {missing}, "
                f"not in the rig {unknown}",
                key="lights",
            )
        self.rig = rig
        self.water = water
        self.lights = lights
        self.channels = {k: int(v) for k, v in channels.items()}
        self.board = board
        self.sensor = rig.sensor or SensorParams()
        self._exposure_s = self.sensor.exposure_s
        self.renderer = renderer or _default_renderer(quality)
        self.rng = np.random.default_rng(rng)
        self.noise = noise
        self.pose: TargetPose | None = None
        self._cache_key: tuple[Any, ...] | None = None
        self._cache: NDArray[np.float32] | None = None
        self._textures: dict[float, Plane] = {}
        #: radiance (H, W, C) float32 of the last capture, before the sensor
        self.last_radiance: NDArray[np.float32] | None = None

    def set_target(self, pose: TargetPose | None) -> None:
        """Move the board (None: take it out of view)."""
        if pose is not None and self.board is None:
            raise ConfigError("a target pose needs a board", key="board")
        self.pose = pose

    def _do_set_exposure(self, exposure_s: float) -> float:
        return exposure_s

    def _do_set_gain(self, gain: float) -> float:
        return gain

    def scene(self, outputs: Mapping[str, float]) -> Scene:
        """The scene for given light outputs (rig light name -> level)."""
        lights = [light.scaled(outputs[light.name]) for light in self.rig.lights]
        surfaces: list[Surface] = []
        if self.pose is not None and self.board is not None:
            z = max(float(self.pose.tvec[2]), 0.05)
            # 8 texels per pixel width at the board's distance: the renderer's footprint
            # mean of the bilinear texture blurs each edge by about a texel (at 2 per pixel,
            # black pixels beside a white edge came out up to 2.4x their albedo)
            tpm = float(min(8.0 * self.rig.camera.fx / z, 4000.0))
            surfaces.append(board_plane(self.board, self.pose, texels_per_m=tpm))
        rig = Rig(
            camera=self.rig.camera, lights=lights, sensor=self.rig.sensor, orders=self.rig.orders
        )
        return Scene(rig=rig, water=self.water, surfaces=surfaces)

    def _do_capture(self) -> Frame:
        from uwlab.sensor import radiance_to_dn

        status = self.lights.status()
        outputs = {name: status.channels[ch].output for name, ch in self.channels.items()}
        key = (tuple(sorted(outputs.items())), self.pose)
        if key != self._cache_key or self._cache is None:
            total = np.asarray(self.renderer(self.scene(outputs))["total"], dtype=np.float32)
            self._cache, self._cache_key = total, key
        radiance = self._cache
        params = dataclasses.replace(
            self.sensor, exposure_s=self._exposure_s, gain_e=self.sensor.gain_e * self._gain
        )
        dn = radiance_to_dn(radiance, params, rng=self.rng, noise=self.noise)
        self.last_radiance = radiance
        meta: dict[str, Any] = {
            "exposure_s": self._exposure_s,
            "gain": self._gain,
            "camera": "simulated",
            "light_outputs": outputs,
            "controller": status.to_dict(),
            "target": None if self.pose is None else self.pose.to_dict(),
        }
        return Frame(image=dn, metadata=meta)

    def _do_close(self) -> None:
        self._cache = None


class OpenCVCamera(Camera):
    """A UVC (or any cv2.VideoCapture) camera.

    Parameters
    ----------
    source : int or str
        Device index (``0``), device path or URL, or a video / image-sequence file.
    backend : int
        cv2 API preference (``cv2.CAP_V4L2`` for Linux UVC; default any).
    exposure_unit_s : float
        Seconds per unit of ``CAP_PROP_EXPOSURE``; V4L2's absolute exposure counts 100 us,
        so the default is 1e-4. Check your backend: DirectShow uses log2 seconds.
    manual_exposure : float
        Value written to ``CAP_PROP_AUTO_EXPOSURE`` to select manual exposure (V4L2: 1).

    Notes
    -----
    Frames are delivered as the backend gives them (uint8 RGB for most UVC cameras); the
    metadata records whether the exposure the backend reports matches the request.
    """

    exposure_range = (1e-4, 10.0)
    gain_range = (0.0 + 1e-9, 1e6)

    def __init__(
        self,
        source: int | str,
        *,
        backend: int = cv2.CAP_ANY,
        exposure_unit_s: float = 1e-4,
        manual_exposure: float = 1.0,
        timeout_s: float = 5.0,
    ):
        super().__init__()
        self.source = source
        self.exposure_unit_s = float(exposure_unit_s)
        self._cap = cv2.VideoCapture(source, backend)
        if not self._cap.isOpened():
            self._closed = True
            raise DeviceDisconnectedError(f"cv2.VideoCapture cannot open {source!r}")
        self._manual = manual_exposure
        self._exposure_applied: bool | None = None
        self.timeout_s = timeout_s

    def _do_set_exposure(self, exposure_s: float) -> float:
        self._cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, self._manual)
        self._exposure_applied = bool(
            self._cap.set(cv2.CAP_PROP_EXPOSURE, exposure_s / self.exposure_unit_s)
        )
        return exposure_s

    def _do_set_gain(self, gain: float) -> float:
        self._cap.set(cv2.CAP_PROP_GAIN, gain)
        return gain

    def _do_capture(self) -> Frame:
        t0 = time.monotonic()
        ok, img = self._cap.read()
        if not ok or img is None:
            if not self._cap.isOpened():
                raise DeviceDisconnectedError(f"camera {self.source!r} went away")
            raise DeviceTimeoutError(
                f"camera {self.source!r} delivered no frame ({time.monotonic() - t0:.2f} s)"
            )
        if img.ndim == 3 and img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        reported = self._cap.get(cv2.CAP_PROP_EXPOSURE) * self.exposure_unit_s
        return Frame(
            image=np.ascontiguousarray(img),
            metadata={
                "camera": "opencv",
                "source": str(self.source),
                "exposure_applied": bool(self._exposure_applied),
                "exposure_reported_s": float(reported),
                "bit_depth": int(img.dtype.itemsize * 8),
            },
        )

    def _do_close(self) -> None:
        self._cap.release()


class RawFolderCamera(Camera):
    """Picks up RAW files that a tethering tool (gphoto2, digiCamControl...) writes.

    ``capture()`` waits for a file that was not in ``folder`` before, whose size has been
    stable for ``settle_s``, decodes it with :func:`uwlab.sensor.read_image` (rawpy) and
    returns the mosaic in native DN plus the file itself (``Frame.raw_path``), which the
    session stores as delivered. Exposure and gain are set on the camera body; the values
    given here are recorded (``exposure_source = "requested"``).

    Parameters
    ----------
    folder : path
    extensions : sequence of str
        Lower-case suffixes to accept.
    timeout_s, poll_s, settle_s : float
        Longest wait for a new file, polling interval, size-stability time (s).
    trigger : callable, optional
        Called at the start of each capture (e.g. to run ``gphoto2 --capture-image``).
    """

    exposure_range = (1e-5, 3600.0)
    gain_range = (1.0, 1e6)

    def __init__(
        self,
        folder: str | Path,
        *,
        extensions: Sequence[str] = (
            ".dng",
            ".nef",
            ".cr2",
            ".cr3",
            ".arw",
            ".orf",
            ".rw2",
            ".raf",
            ".pef",
        ),
        timeout_s: float = 60.0,
        poll_s: float = 0.05,
        settle_s: float = 0.2,
        trigger: Callable[[], None] | None = None,
    ):
        super().__init__()
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise InputError(f"`folder` {self.folder} is not a directory")
        self.extensions = tuple(e.lower() for e in extensions)
        self.timeout_s, self.poll_s, self.settle_s = (
            float(timeout_s),
            float(poll_s),
            float(settle_s),
        )
        self.trigger = trigger
        self._seen = set(self._candidates())

    def _candidates(self) -> list[Path]:
        return sorted(
            p for p in self.folder.iterdir() if p.suffix.lower() in self.extensions and p.is_file()
        )

    def _do_set_exposure(self, exposure_s: float) -> float:
        return exposure_s

    def _do_set_gain(self, gain: float) -> float:
        return gain

    def wait_new_file(self) -> Path:
        """Block until a new, complete RAW file appears; returns its path."""
        deadline = time.monotonic() + self.timeout_s
        sizes: dict[Path, tuple[int, float]] = {}
        while time.monotonic() < deadline:
            now = time.monotonic()
            for p in self._candidates():
                if p in self._seen:
                    continue
                try:
                    size = p.stat().st_size
                except OSError:
                    continue
                prev = sizes.get(p)
                if prev is None or prev[0] != size:
                    sizes[p] = (size, now)
                elif size > 0 and now - prev[1] >= self.settle_s:
                    self._seen.add(p)
                    return p
            time.sleep(self.poll_s)
        raise DeviceTimeoutError(f"no new RAW file in {self.folder} within {self.timeout_s} s")

    def _do_capture(self) -> Frame:
        from uwlab.sensor import read_image

        if self.trigger is not None:
            self.trigger()
        path = self.wait_new_file()
        image, info = read_image(path)
        meta: dict[str, Any] = {
            "camera": "raw-folder",
            "exposure_source": "requested",
            "source_file": path.name,
            "raw_info": to_jsonable(dataclasses.asdict(info))
            if dataclasses.is_dataclass(info)
            else str(info),
        }
        return Frame(image=np.asarray(image), metadata=meta, raw_path=path)

    def _do_close(self) -> None:
        pass


def as_pose(value: ArrayLike | Mapping[str, Any] | TargetPose | None) -> TargetPose | None:
    """Coerce ``{"rvec": ..., "tvec": ...}`` or a TargetPose (or None)."""
    if value is None or isinstance(value, TargetPose):
        return value
    if isinstance(value, Mapping):
        return TargetPose(tuple(value["rvec"]), tuple(value["tvec"]))  # type: ignore[arg-type]
    raise ConfigError(f"target must be a table with rvec and tvec, got {value!r}", key="target")
