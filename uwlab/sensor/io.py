"""Pixel I/O: read PNG, TIFF and camera RAW as linear DN; write 16-bit PNG and float TIFF.

RAW files are decoded through rawpy (LibRaw) without any tone processing. The default
route returns the sensor's own numbers (``raw_image_visible``, the Bayer mosaic in DN,
black level *not* subtracted) with the black and white levels LibRaw found in the file's
metadata, so that :func:`uwlab.sensor.inverse.dn_to_radiance` and the sensor noise model
work in the camera's native DN. See ``docs/how-to/raw-decoding.md`` and ADR 0020.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import tifffile
from numpy.typing import ArrayLike, NDArray

from uwlab.errors import InputError
from uwlab.io.atomic import atomic_path, write_atomic
from uwlab.sensor.inverse import DemosaicMethod, dn_to_radiance
from uwlab.sensor.model import BAYER_PATTERNS
from uwlab.sensor.params import SensorParams

__all__ = [
    "PNG_SUFFIXES",
    "TIFF_SUFFIXES",
    "RAW_SUFFIXES",
    "ImageInfo",
    "read_image",
    "load_radiance",
    "write_png16",
    "write_float_tiff",
]

PNG_SUFFIXES = frozenset({".png"})
TIFF_SUFFIXES = frozenset({".tif", ".tiff"})
#: camera RAW formats handed to rawpy / LibRaw (DNG is TIFF-based but goes here)
RAW_SUFFIXES = frozenset(
    {
        ".dng",
        ".cr2",
        ".cr3",
        ".crw",
        ".nef",
        ".nrw",
        ".arw",
        ".srf",
        ".sr2",
        ".raf",
        ".orf",
        ".rw2",
        ".pef",
        ".srw",
        ".raw",
        ".rwl",
        ".3fr",
        ".erf",
        ".kdc",
        ".mrw",
        ".mos",
        ".iiq",
        ".x3f",
        ".dcr",
    }
)

RawMode = Literal["mosaic", "postprocess"]


@dataclass(frozen=True)
class ImageInfo:
    """What :func:`read_image` learned about a file.

    Attributes
    ----------
    path : str
    format : {"png", "tiff", "raw"}
    dtype : str
        dtype of the returned array.
    bits : int
        Bits per sample of the returned array (8, 16, 32).
    black_level, white_level : float or None
        Levels of the *returned* array, in its DN (RAW only; None for PNG/TIFF, whose
        levels come from the rig's ``[sensor]``). In ``"postprocess"`` mode the black level
        is already subtracted, so ``black_level`` is 0 and ``white_level`` is white - black.
    black_level_per_channel : tuple of float or None
        Black level of each CFA colour, as LibRaw reports it (``color_desc`` order).
    raw_black_level, raw_white_level : float or None
        The file's metadata: mean black level and LibRaw's white level (``maximum``).
    black_map : (H, W) ndarray or None
        Per-photosite black level of the returned mosaic, only when the per-channel black
        levels differ (pass it as ``black=`` to ``dn_to_radiance``).
    bayer : str or None
        "RGGB", "BGGR", "GRBG" or "GBRG" when the returned array is a Bayer mosaic.
    raw_mode : {"mosaic", "postprocess"} or None
    alpha_dropped : bool
        A PNG/TIFF alpha channel was present and removed.
    """

    path: str
    format: str
    dtype: str
    bits: int
    black_level: float | None = None
    white_level: float | None = None
    black_level_per_channel: tuple[float, ...] | None = None
    raw_black_level: float | None = None
    raw_white_level: float | None = None
    black_map: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)
    bayer: str | None = None
    raw_mode: str | None = None
    alpha_dropped: bool = False


def _check_file(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such image file")
    return p


def _read_png(p: Path) -> tuple[NDArray[Any], ImageInfo]:
    data = np.fromfile(p, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise InputError(f"{p}: not a readable PNG image (corrupt or truncated?)")
    alpha = False
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
            alpha = True
        if img.shape[2] == 3:
            img = img[:, :, ::-1]  # OpenCV decodes to BGR
    img = np.ascontiguousarray(img)
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(f"{p}: unsupported PNG sample type {img.dtype}")
    info = ImageInfo(str(p), "png", str(img.dtype), img.dtype.itemsize * 8, alpha_dropped=alpha)
    return img, info


def _read_tiff(p: Path) -> tuple[NDArray[Any], ImageInfo]:
    try:
        img = tifffile.imread(p)
    except Exception as exc:  # tifffile raises many types for a bad file
        raise InputError(f"{p}: not a readable TIFF image ({exc})") from exc
    img = np.asarray(img)
    if img.size == 0:
        raise InputError(f"{p}: not a readable TIFF image (no image data)")
    alpha = False
    if img.ndim == 3 and img.shape[0] in (3, 4) and img.shape[2] not in (1, 3, 4):
        img = np.moveaxis(img, 0, -1)  # planar (C, H, W) storage
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
        alpha = True
    if img.ndim not in (2, 3):
        raise InputError(f"{p}: expected an (H, W) or (H, W, C) TIFF, got shape {img.shape}")
    if img.dtype == np.float64 or img.dtype == np.float16:
        img = img.astype(np.float32)
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        raise InputError(f"{p}: unsupported TIFF sample type {img.dtype}")
    img = np.ascontiguousarray(img)
    info = ImageInfo(str(p), "tiff", str(img.dtype), img.dtype.itemsize * 8, alpha_dropped=alpha)
    return img, info


def _bayer_name(raw: Any, p: Path) -> str | None:
    pattern = raw.raw_pattern
    if pattern is None or np.asarray(pattern).shape != (2, 2):
        return None
    desc = raw.color_desc.decode("ascii", "replace")
    try:
        name = "".join(desc[int(i)] for i in np.asarray(pattern).reshape(-1))
    except IndexError:
        return None
    return name if name in BAYER_PATTERNS else None


def _read_raw(p: Path, mode: str) -> tuple[NDArray[Any], ImageInfo]:
    import rawpy

    if mode not in ("mosaic", "postprocess"):
        raise InputError(f"`raw_mode` must be 'mosaic' or 'postprocess', got {mode!r}")
    try:
        raw = rawpy.imread(str(p))
    except (rawpy.LibRawError, OSError, ValueError) as exc:
        raise InputError(f"{p}: not a readable camera RAW file ({exc})") from exc
    with raw:
        try:
            blacks = tuple(float(b) for b in raw.black_level_per_channel)
            white = float(raw.white_level)
            if mode == "mosaic":
                bayer = _bayer_name(raw, p)
                if bayer is None:
                    raise InputError(
                        f"{p}: not a 2x2 Bayer sensor (pattern {raw.raw_pattern}, colours "
                        f"{raw.color_desc!r}); read it with raw_mode='postprocess'"
                    )
                img = np.array(raw.raw_image_visible, dtype=np.uint16, copy=True)
                colors = np.asarray(raw.raw_colors_visible)
                bmap = np.asarray(blacks, dtype=np.float64)[colors]
                uniform = bool(np.all(bmap == bmap.flat[0]))
                info = ImageInfo(
                    str(p),
                    "raw",
                    "uint16",
                    16,
                    black_level=float(bmap.flat[0]) if uniform else float(bmap.mean()),
                    white_level=white,
                    black_level_per_channel=blacks,
                    raw_black_level=float(np.mean(blacks)),
                    raw_white_level=white,
                    black_map=None if uniform else bmap,
                    bayer=bayer,
                    raw_mode="mosaic",
                )
                return img, info
            rgb = raw.postprocess(
                gamma=(1, 1),
                no_auto_bright=True,
                no_auto_scale=True,
                output_bps=16,
                user_wb=[1.0, 1.0, 1.0, 1.0],
                output_color=rawpy.ColorSpace.raw,
                adjust_maximum_thr=0.0,
                user_flip=0,
                demosaic_algorithm=rawpy.DemosaicAlgorithm.LINEAR,
                highlight_mode=rawpy.HighlightMode.Clip,
            )
        except rawpy.LibRawError as exc:
            raise InputError(f"{p}: RAW decoding failed ({exc})") from exc
    img = np.ascontiguousarray(rgb, dtype=np.uint16)
    info = ImageInfo(
        str(p),
        "raw",
        "uint16",
        16,
        black_level=0.0,
        white_level=white - max(blacks),
        black_level_per_channel=blacks,
        raw_black_level=float(np.mean(blacks)),
        raw_white_level=white,
        raw_mode="postprocess",
    )
    return img, info


def read_image(
    path: str | os.PathLike[str], *, raw_mode: RawMode = "mosaic"
) -> tuple[NDArray[Any], ImageInfo]:
    """Read an image file as linear digital numbers.

    Parameters
    ----------
    path : str or path-like
        ``.png`` (8/16-bit), ``.tif``/``.tiff`` (8/16-bit integer or float), or a camera
        RAW file (``.dng``, ``.cr2``, ``.nef``, ``.arw``, ... see :data:`RAW_SUFFIXES`).
    raw_mode : {"mosaic", "postprocess"}
        RAW only. ``"mosaic"`` (default): the visible raw mosaic, (H, W) uint16 in native
        DN with the black level still in. ``"postprocess"``: LibRaw's linear bilinear
        demosaic, (H, W, 3) uint16 = DN - black, in the camera's raw colour space, for
        sensors that are not 2x2 Bayer.

    Returns
    -------
    array : (H, W) or (H, W, C) ndarray
        uint8, uint16 or float32; RGB channel order. PNG/TIFF values are taken as linear DN
        (no sRGB decoding).
    info : ImageInfo

    Raises
    ------
    InputError
        Missing, corrupt or unsupported file (the message names it).
    """
    p = _check_file(path)
    suffix = p.suffix.lower()
    if suffix in PNG_SUFFIXES:
        return _read_png(p)
    if suffix in TIFF_SUFFIXES:
        return _read_tiff(p)
    if suffix in RAW_SUFFIXES:
        return _read_raw(p, raw_mode)
    raise InputError(
        f"{p}: unsupported image type {suffix!r} (PNG, TIFF or camera RAW such as DNG)"
    )


def load_radiance(
    path: str | os.PathLike[str],
    params: SensorParams,
    *,
    raw_mode: RawMode = "mosaic",
    demosaic_method: DemosaicMethod = "bilinear",
    exposure_s: float | None = None,
    flat: ArrayLike | None = None,
    saturation_margin: float = 0.0,
) -> tuple[NDArray[np.float32], NDArray[np.bool_], ImageInfo]:
    """Read an image and invert the sensor model to radiance.

    For RAW files the black level, white level and Bayer pattern come from the file's
    metadata (replacing those of ``params``); gain_e, k, exposure and flat field come from
    ``params`` (the rig). For PNG/TIFF all levels come from ``params``, except that the
    white level is capped at the integer container's maximum (255 or 65535); a 2-D image
    is a mosaic when ``params.bayer`` is set.

    Parameters
    ----------
    path : str or path-like
    params : SensorParams
    raw_mode, demosaic_method, exposure_s, flat, saturation_margin
        As in :func:`read_image` and :func:`uwlab.sensor.inverse.dn_to_radiance`.

    Returns
    -------
    radiance : (H, W, C) ndarray of float32
        W m^-2 sr^-1.
    saturated : ndarray of bool, like ``radiance``
    info : ImageInfo
    """
    img, info = read_image(path, raw_mode=raw_mode)
    black: NDArray[np.float64] | None = None
    if info.format == "raw":
        assert info.black_level is not None and info.white_level is not None
        params = dataclasses.replace(
            params,
            black_level=info.black_level,
            white_level=info.white_level,
            bayer=info.bayer,
        )
        black = info.black_map
    elif img.dtype.kind == "u":
        # a sample at the container's maximum is clipped whatever the rig says
        top = float(np.iinfo(img.dtype).max)
        if params.white_level > top:
            params = dataclasses.replace(params, white_level=top)
    try:
        rad, sat = dn_to_radiance(
            img,
            params,
            exposure_s=exposure_s,
            flat=flat,
            black=black,
            demosaic_method=demosaic_method,
            saturation_margin=saturation_margin,
        )
    except InputError as exc:
        raise InputError(f"{info.path}: {exc}") from exc
    return rad, sat, info


def _check_target(path: str | os.PathLike[str], overwrite: bool) -> Path:
    """The output path, after the overwrite and folder checks (nothing is written here)."""
    target = Path(path)
    if target.exists() and not overwrite:
        raise InputError(f"{target}: exists (pass overwrite=True to replace it)")
    if not target.parent.is_dir():
        raise InputError(f"{target}: directory {target.parent} does not exist")
    return target


def write_png16(path: str | os.PathLike[str], array: ArrayLike, *, overwrite: bool = True) -> Path:
    """Write a 16-bit PNG atomically (temporary file in the same folder + ``os.replace``).

    Parameters
    ----------
    path : str or path-like
    array : (H, W), (H, W, 3) or (H, W, 4) array_like
        uint16, or integers in [0, 65535]; RGB(A) channel order.
    overwrite : bool, default True
        False raises InputError if ``path`` exists.

    Returns
    -------
    path : pathlib.Path
    """
    arr = np.asarray(array)
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (1, 3, 4)):
        raise InputError(f"`array` must be (H, W), (H, W, 3) or (H, W, 4), got {arr.shape}")
    if arr.dtype != np.uint16:
        if arr.dtype.kind not in "ui":
            raise InputError(
                f"`array` must be uint16 or integer DN for a 16-bit PNG, got {arr.dtype}"
            )
        if arr.size and (arr.min() < 0 or arr.max() > 65535):
            raise InputError("`array` values must lie in [0, 65535] for a 16-bit PNG")
        arr = arr.astype(np.uint16)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim == 3:
        arr = arr[:, :, [2, 1, 0]] if arr.shape[2] == 3 else arr[:, :, [2, 1, 0, 3]]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(arr))
    if not ok:
        raise InputError(f"{path}: PNG encoding failed")
    write_atomic(_check_target(path, overwrite), buf.tobytes())
    return Path(path)


def write_float_tiff(
    path: str | os.PathLike[str], array: ArrayLike, *, overwrite: bool = True
) -> Path:
    """Write a float32 TIFF atomically (temporary file + ``os.replace``).

    Parameters
    ----------
    path : str or path-like
    array : (H, W) or (H, W, C) array_like
        Converted to float32. Non-finite values are allowed (e.g. NaN for "no data").
    overwrite : bool, default True
        False raises InputError if ``path`` exists.

    Returns
    -------
    path : pathlib.Path
    """
    arr = np.asarray(array)
    if arr.ndim not in (2, 3):
        raise InputError(f"`array` must be (H, W) or (H, W, C), got {arr.shape}")
    if arr.dtype.kind not in "uif":
        raise InputError(f"`array` must be numeric, got {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    photometric = "rgb" if arr.ndim == 3 and arr.shape[2] == 3 else "minisblack"
    planar = "contig" if arr.ndim == 3 else None
    with atomic_path(_check_target(path, overwrite)) as tmp:
        tifffile.imwrite(tmp, arr, photometric=photometric, planarconfig=planar)
    return Path(path)
