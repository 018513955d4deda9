"""Readers for textures (albedo / radiance maps) and depth maps.

Conventions (formats.md):

- Textures: 8-bit or 16-bit PNG (or integer TIFF) scaled to [0, 1] *linearly* (no sRGB
  decoding: the stored numbers are the albedo), or ``.npy`` / float TIFF holding the
  values as they are. Colour images are returned in R, G, B order (OpenCV reads B, G, R;
  this module swaps). Arrays are channel-last, (H, W) or (H, W, C).
- Depth maps: per-pixel OpenCV camera-frame Z in metres as ``.npy`` or float TIFF, or a
  16-bit PNG (or uint16 TIFF) in millimetres. 0 (and NaN / +inf in float files) means
  "no surface" and comes back as NaN.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError
from uwlab.io.limits import check_image_file, check_image_shape

#: file suffixes the readers understand
TEXTURE_SUFFIXES = (".png", ".npy", ".tif", ".tiff")
DEPTH_SUFFIXES = (".png", ".npy", ".tif", ".tiff")


def _read_raw(path: Path) -> NDArray[np.generic]:
    """The stored array of a PNG / TIFF / NPY file, channel-last, colour in RGB order.

    The header is read first: an image over :data:`uwlab.io.limits.MAX_IMAGE_PIXELS` is
    refused before its pixels are allocated, and any reader failure is an InputError.
    """
    suffix = path.suffix.lower()
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    if suffix not in (".npy", ".tif", ".tiff", ".png"):
        raise InputError(f"{path}: unsupported file type {suffix!r}; use one of .png, .npy, .tif")
    check_image_file(path)
    try:
        arr = _decode(path, suffix)
    except InputError:
        raise
    except (ValueError, OSError, EOFError, MemoryError, KeyError, IndexError, TypeError) as exc:
        raise InputError(f"{path}: cannot be read ({type(exc).__name__}: {exc})"[:300]) from None
    if arr.dtype.kind not in "uif":
        raise InputError(f"{path}: unsupported dtype {arr.dtype}")
    if arr.ndim not in (2, 3) or 0 in arr.shape:
        raise InputError(f"{path}: must be an (H, W) or (H, W, C) image, got shape {arr.shape}")
    check_image_shape(arr.shape[0], arr.shape[1], what="image", file=str(path))
    return arr


def _decode(path: Path, suffix: str) -> NDArray[np.generic]:
    if suffix == ".npy":
        arr = np.load(path, allow_pickle=False)
        return np.asarray(arr)
    if suffix in (".tif", ".tiff"):
        import tifffile

        return np.asarray(tifffile.imread(path))
    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise InputError(f"{path}: cannot be read as a PNG image")
    if arr.ndim == 3:
        if arr.shape[2] == 4:
            raise InputError(
                f"{path}: PNG with an alpha channel is not supported; "
                "save it as grey or RGB (or as .npy)"
            )
        if arr.shape[2] == 3:
            arr = arr[..., ::-1]
    return np.ascontiguousarray(arr)


def read_texture(path: str | Path, *, channels: int | None = None) -> NDArray[np.float64]:
    """Read an albedo or radiance texture.

    Parameters
    ----------
    path : str or Path
        ``.png`` (8 or 16 bit, grey or RGB), ``.npy`` (float, (H, W) or (H, W, C)) or
        ``.tif`` (float as stored, uint8 / uint16 scaled like PNG).
    channels : int, optional
        Number of channels wanted. A single-channel texture is broadcast to it; any other
        mismatch is an error.

    Returns
    -------
    (H, W, C) float64 ndarray
        Integer images scaled to [0, 1] by 1/255 or 1/65535; float files as stored.

    Raises
    ------
    InputError
        Missing or unreadable file, unsupported dtype or shape, non-finite values, or a
        channel count that does not match ``channels``.

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "t.npy")
    >>> np.save(p, np.full((2, 3), 0.25))
    >>> read_texture(p, channels=3).shape
    (2, 3, 3)
    """
    path = Path(path)
    raw = _read_raw(path)
    if raw.dtype == np.uint8:
        arr = raw.astype(np.float64) / 255.0
    elif raw.dtype == np.uint16:
        arr = raw.astype(np.float64) / 65535.0
    elif np.issubdtype(raw.dtype, np.floating):
        if path.suffix.lower() == ".png":  # pragma: no cover - PNG cannot hold floats
            raise InputError(f"{path}: unexpected float PNG")
        arr = raw.astype(np.float64)
    else:
        raise InputError(
            f"{path}: texture must be 8/16-bit integer (PNG, TIFF) or float (.npy, TIFF), "
            f"got dtype {raw.dtype}"
        )
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or arr.shape[0] < 1 or arr.shape[1] < 1 or arr.shape[2] < 1:
        raise InputError(f"{path}: texture must be (H, W) or (H, W, C), got shape {raw.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{path}: texture contains non-finite values")
    if channels is not None and arr.shape[2] != channels:
        if arr.shape[2] == 1:
            arr = np.repeat(arr, channels, axis=2)
        else:
            raise InputError(
                f"{path}: texture has {arr.shape[2]} channels, the scene has {channels}"
            )
    return arr


def read_depth(path: str | Path) -> NDArray[np.float64]:
    """Read a depth map (OpenCV camera-frame Z per pixel) in metres.

    Parameters
    ----------
    path : str or Path
        ``.npy`` or float ``.tif`` in metres; 16-bit ``.png`` (or uint16 ``.tif``) in
        millimetres. Shapes (H, W) or (H, W, 1).

    Returns
    -------
    (H, W) float64 ndarray
        Z [m]; NaN where there is no surface (stored 0, NaN or +inf).

    Raises
    ------
    InputError
        Missing or unreadable file, an 8-bit PNG, several channels, negative or -inf depth.

    Examples
    --------
    >>> import numpy as np, cv2, tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "d.png")
    >>> _ = cv2.imwrite(p, np.array([[1500, 0]], dtype=np.uint16))
    >>> read_depth(p).tolist()
    [[1.5, nan]]
    """
    path = Path(path)
    raw = _read_raw(path)
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[..., 0]
    if raw.ndim != 2:
        raise InputError(f"{path}: depth map must be (H, W), got shape {raw.shape}")
    if raw.dtype == np.uint16:
        z = raw.astype(np.float64) * 1e-3
        z[raw == 0] = np.nan
        return z
    if np.issubdtype(raw.dtype, np.floating) and path.suffix.lower() != ".png":
        z = raw.astype(np.float64)
        if np.any(z < 0) or np.any(np.isneginf(z)):
            raise InputError(f"{path}: depth must be >= 0 (0 or NaN = no surface)")
        z[(z == 0) | ~np.isfinite(z)] = np.nan
        return z
    raise InputError(
        f"{path}: depth map must be float metres (.npy, .tif) or 16-bit millimetres "
        f"(.png, .tif), got dtype {raw.dtype}"
    )
