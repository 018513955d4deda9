"""Per-image geometry for batch restoration: a depth map beside the image or a nav CSV row.

Both give a per-pixel Z map (OpenCV camera-frame Z, metres; NaN = no surface) that becomes
a :class:`uwlab.scene.surfaces.DepthMap` surface (formats.md, "Depth and navigation for
batch restoration").
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import GeometryError, InputError
from uwlab.io import read_depth as io_read_depth
from uwlab.scene.camera import Camera
from uwlab.scene.surfaces import DepthMap

__all__ = [
    "DEPTH_SUFFIXES",
    "NavRecord",
    "find_depth_file",
    "read_depth",
    "read_nav",
    "seafloor_normal",
    "plane_depth",
    "depth_surface",
]

#: file endings of a depth map beside an image, in the order they are looked for
DEPTH_SUFFIXES: tuple[str, ...] = (".depth.npy", ".depth.tif", ".depth.tiff", ".depth.png")

#: plausible range of Z in metres (a float map outside it is most likely in mm)
_Z_RANGE_M = (1e-3, 200.0)


def image_stem(path: str | Path) -> str:
    """File name without its last suffix (``dive/IMG_0001.dng`` -> ``IMG_0001``)."""
    return Path(path).name.rsplit(".", 1)[0] if "." in Path(path).name else Path(path).name


def find_depth_file(image: str | Path, depth_dir: str | Path) -> Path:
    """The depth map of ``image`` in ``depth_dir``: ``<stem>.depth.npy|.tif|.png``.

    Raises
    ------
    InputError
        None or more than one found.
    """
    stem = image_stem(image)
    found = [Path(depth_dir) / (stem + s) for s in DEPTH_SUFFIXES]
    found = [p for p in found if p.is_file()]
    if not found:
        raise InputError(
            f"no depth map for {Path(image).name} in {depth_dir} "
            f"(looked for {stem}{{{','.join(DEPTH_SUFFIXES)}}})"
        )
    if len(found) > 1:
        raise InputError(f"several depth maps for {Path(image).name}: {[p.name for p in found]}")
    return found[0]


def read_depth(path: str | Path, shape: tuple[int, int]) -> NDArray[np.float64]:
    """Read a depth map [m] (:func:`uwlab.io.read_depth`) and check it against the image.

    Parameters
    ----------
    path : path
        ``.npy`` or float TIFF with Z in metres, or 16-bit PNG / uint16 TIFF with Z in
        millimetres (0 = no surface), as for the ``depth_map`` surface (formats.md).
    shape : (H, W)
        The image's size.

    Returns
    -------
    (H, W) float64 ndarray
        Z [m], NaN where there is no surface.

    Raises
    ------
    InputError
        Unreadable file, wrong size, wrong dtype (8-bit PNG), negative depth, no surface
        pixel, or float values that look like millimetres (median above 200 m).
    """
    p = Path(path)
    try:
        zf = io_read_depth(p)
    except InputError as exc:
        raise InputError(f"cannot read depth map {exc}") from exc
    except Exception as exc:  # corrupt file: report, do not crash the batch
        raise InputError(f"{p}: cannot read depth map ({exc})") from exc
    if zf.shape != tuple(shape):
        raise InputError(f"{p}: depth must be (H, W) like the image {tuple(shape)}, got {zf.shape}")
    if np.all(np.isnan(zf)):
        raise InputError(f"{p}: depth map has no surface pixel")
    med = float(np.nanmedian(zf))
    if not (_Z_RANGE_M[0] <= med <= _Z_RANGE_M[1]):
        hint = " (millimetres? .npy/.tif floats are metres)" if med > _Z_RANGE_M[1] else ""
        raise InputError(f"{p}: median depth {med:g} m is implausible{hint}")
    return zf


@dataclass(frozen=True)
class NavRecord:
    """One row of a navigation CSV: ``image,altitude_m,roll_deg,pitch_deg[,exposure_s,gain]``.

    ``exposure_s`` [s] and ``gain`` (analogue gain, x the rig's ``gain_e``) are optional
    columns; None where the column is absent or the cell empty.
    """

    image: str
    altitude_m: float
    roll_deg: float
    pitch_deg: float
    exposure_s: float | None = None
    gain: float | None = None


#: largest navigation CSV read [bytes]
MAX_NAV_BYTES = 64 * 1024 * 1024
#: highest altitude accepted [m]
MAX_ALTITUDE_M = 10_000.0
_CONTROL = re.compile(rb"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")
_CSV_NUMBER = re.compile(r"[-+]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][-+]?[0-9]{1,3})?")


def _nav_number(text: str, *, where: str, column: str) -> float:
    if not _CSV_NUMBER.fullmatch(text):
        raise InputError(f"{where}: {column} {text[:40]!r} is not a number")
    return float(text)


def read_nav(path: str | Path) -> dict[str, NavRecord]:
    """Navigation CSV -> records keyed by image file name and by stem.

    Raises
    ------
    InputError
        Unreadable, binary or non-UTF-8 file, missing columns, a value that is not a plain
        decimal number (``inf``, ``nan``, ``1_0`` are not), altitude outside
        (0, :data:`MAX_ALTITUDE_M`], roll or pitch not within (-90, 90) degrees, an image
        listed twice.
    """
    p = Path(path)
    need = ("image", "altitude_m", "roll_deg", "pitch_deg")
    out: dict[str, NavRecord] = {}
    try:
        if p.stat().st_size > MAX_NAV_BYTES:
            raise InputError(f"{p}: larger than {MAX_NAV_BYTES} bytes")
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc})") from None
    ctrl = _CONTROL.search(data)
    if ctrl is not None:
        raise InputError(f"{p}: not a text file (control byte 0x{data[ctrl.start()]:02x})")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not valid UTF-8 (byte {exc.start})") from None
    rows = csv.reader(io.StringIO(text, newline=""))
    try:
        header = [c.strip() for c in next(rows, [])]
        missing = [c for c in need if c not in header]
        if missing:
            raise InputError(f"{p}: missing column(s) {missing}; need {list(need)}")
        col = {c: header.index(c) for c in need}
        for lineno, fields in enumerate(rows, start=2):
            if not fields or all(not f.strip() for f in fields):
                continue
            if len(fields) != len(header):
                raise InputError(
                    f"{p}:{lineno}: {len(fields)} fields, the header has {len(header)}"
                )
            cells = {c: fields[i].strip() for c, i in col.items()}
            where = f"{p}:{lineno}"
            alt, roll, pitch = (_nav_number(cells[c], where=where, column=c) for c in need[1:])
            if not 0 < alt <= MAX_ALTITUDE_M:
                raise InputError(f"{where}: altitude_m must be in (0, {MAX_ALTITUDE_M:g}]")
            if not (abs(roll) < 90 and abs(pitch) < 90):
                raise InputError(f"{where}: roll_deg and pitch_deg must lie within (-90, 90)")
            if not cells["image"]:
                raise InputError(f"{where}: empty image name")
            extra = []
            for c in ("exposure_s", "gain"):  # optional columns: empty cell = not given
                text = fields[header.index(c)].strip() if c in header else ""
                val = _nav_number(text, where=where, column=c) if text else None
                if val is not None and not 0 < val <= 1e6:
                    raise InputError(f"{where}: {c} must be in (0, 1e6], got {text[:40]!r}")
                extra.append(val)
            rec = NavRecord(cells["image"], alt, roll, pitch, *extra)
            name = Path(rec.image).name
            for key in {name, image_stem(name)}:
                if key in out and out[key] != rec:
                    raise InputError(f"{where}: image {rec.image[:80]!r} listed twice")
                out[key] = rec
    except csv.Error as exc:
        raise InputError(f"{p}: not a valid CSV file ({exc})") from None
    return out


def _rx(a: float) -> NDArray[np.float64]:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> NDArray[np.float64]:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


#: body (x fwd, y starboard, z down) -> camera (x starboard, y aft, z down)
BODY_TO_CAMERA = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def seafloor_normal(roll_deg: float, pitch_deg: float) -> NDArray[np.float64]:
    """Seafloor normal (up, towards the camera) in the camera frame.

    Notes
    -----
    formats.md: R = Ry(pitch) Rx(roll), C = [[0,1,0],[-1,0,0],[0,0,1]],
    n_cam = C R^T (0, 0, -1). Positive roll = starboard down, positive pitch = bow up.
    """
    R = _ry(np.radians(pitch_deg)) @ _rx(np.radians(roll_deg))
    return BODY_TO_CAMERA @ R.T @ np.array([0.0, 0.0, -1.0])


def plane_depth(camera: Camera, nav: NavRecord) -> NDArray[np.float64]:
    """Per-pixel Z [m] of the seafloor plane {X : n_cam . X = -altitude}, (H, W).

    Pixels whose ray does not meet the plane in front of the camera are NaN.
    """
    n = seafloor_normal(nav.roll_deg, nav.pitch_deg)
    d = camera.rays()
    nd = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -nav.altitude_m / nd
    z = np.where((nd < -1e-9) & np.isfinite(t) & (t > 0), t * d[..., 2], np.nan)
    if np.all(np.isnan(z)):
        raise GeometryError(f"{nav.image}: the seafloor plane is not in view (roll/pitch)")
    return z


def depth_surface(
    camera: Camera, depth: NDArray[np.float64], channels: int, *, albedo: float = 0.5
) -> DepthMap:
    """A :class:`DepthMap` surface of uniform placeholder albedo (the operator ignores it)."""
    return DepthMap(depth, camera.rays(), albedo=np.full(channels, float(albedo)), name="seafloor")
