"""Display renderings of sensor images: exposure-normalised, sRGB tone curve, 8-bit.

Raw DN (12/14-bit data in a 16-bit container) looks nearly black in an image viewer; these
renderings are for people. The data stay in the raw files (``image.tif``/``.npy``,
session frames). Saturated pixels are painted one colour and named in a legend strip.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["SATURATED_RGB", "add_legend", "display_rgb", "side_by_side", "srgb_encode"]

#: colour of saturated pixels in a display rendering (magenta)
SATURATED_RGB = (255, 0, 255)


def srgb_encode(linear: ArrayLike) -> NDArray[np.uint8]:
    """sRGB transfer curve of linear values in [0, 1] (clipped; NaN -> 0), 8-bit."""
    x = np.clip(np.nan_to_num(np.asarray(linear, np.float64), nan=0.0), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.asarray(np.round(s * 255.0), np.uint8)


def _rgb3(x: NDArray[np.float64]) -> NDArray[np.float64]:
    if x.ndim == 2:
        x = x[..., None]
    if x.shape[2] == 1:
        return np.repeat(x, 3, axis=2)
    return x[..., :3]


def display_rgb(
    dn: ArrayLike,
    *,
    black_level: float = 0.0,
    white_level: float | None = None,
    percentile: float = 99.5,
) -> tuple[NDArray[np.uint8], int]:
    """Display rendering (H, W, 3) uint8 of a DN image, and the number of saturated pixels.

    The signal above black is scaled so that its ``percentile`` (over unsaturated pixels)
    is white, then sRGB-encoded. Pixels at or above ``white_level`` in any channel are
    :data:`SATURATED_RGB`.

    Parameters
    ----------
    dn : (H, W) or (H, W, C) array
        Raw DN (black level included).
    black_level, white_level : float
        Sensor levels; ``white_level`` None: the container's maximum for integers, none
        for floats.
    """
    raw = np.asarray(dn)
    if white_level is None and raw.dtype.kind in "ui":
        white_level = float(np.iinfo(raw.dtype).max)
    x = _rgb3(raw.astype(np.float64))
    sat = np.zeros(x.shape[:2], bool)
    if white_level is not None:
        sat = np.any(x >= white_level, axis=2)
    sig = np.maximum(x - black_level, 0.0)
    ref = sig[~sat] if np.any(~sat) else sig.reshape(-1, 3)
    top = float(np.percentile(ref, percentile)) if ref.size else 0.0
    rgb = srgb_encode(sig / top if top > 0 else sig)
    rgb[sat] = SATURATED_RGB
    return rgb, int(sat.sum())


def add_legend(rgb: NDArray[np.uint8], text: str) -> NDArray[np.uint8]:
    """``rgb`` with a black strip below it holding ``text`` (one line, white)."""
    h, w = rgb.shape[:2]
    scale = max(0.3, min(1.0, w / 900))
    strip_h = int(22 * scale / 0.5) if scale < 0.5 else int(40 * scale)
    strip = np.zeros((max(strip_h, 14), w, 3), np.uint8)
    cv2.putText(
        strip, text, (4, strip.shape[0] - 5), cv2.FONT_HERSHEY_SIMPLEX, scale,
        (255, 255, 255), 1, cv2.LINE_AA,
    )  # fmt: skip
    return np.concatenate([np.ascontiguousarray(rgb), strip], axis=0)


def side_by_side(*images: NDArray[np.uint8], gap: int = 4) -> NDArray[np.uint8]:
    """Images (H, W_i, 3) next to each other with a ``gap`` of grey; heights padded."""
    h = max(im.shape[0] for im in images)
    parts = []
    for i, im in enumerate(images):
        pad = np.zeros((h - im.shape[0], im.shape[1], 3), np.uint8)
        parts.append(np.concatenate([im, pad], axis=0))
        if i < len(images) - 1:
            parts.append(np.full((h, gap, 3), 128, np.uint8))
    return np.concatenate(parts, axis=1)
