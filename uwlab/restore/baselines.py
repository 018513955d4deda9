"""Baselines the model-based restoration is compared with: the dark channel prior."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError

__all__ = ["dark_channel", "dark_channel_prior"]


def dark_channel(image: NDArray[np.floating], patch: int = 15) -> NDArray[np.float32]:
    """min over channels and a ``patch`` x ``patch`` window (erosion, replicated border)."""
    x = np.asarray(image, np.float32)
    m = np.min(x, axis=2)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (patch, patch))
    return np.asarray(cv2.erode(m, kernel, borderType=cv2.BORDER_REPLICATE), np.float32)


def dark_channel_prior(
    image: NDArray[np.floating],
    *,
    patch: int = 15,
    omega: float = 0.95,
    t0: float = 0.1,
    top: float = 0.001,
    guided_radius: int = 40,
    guided_eps: float = 1e-3,
) -> NDArray[np.float32]:
    """Dark-channel-prior dehazing (He, Sun & Tang 2009/2011).

    Parameters
    ----------
    image : (H, W, C) ndarray
        Linear radiance (any scale; it is normalised by its maximum); NaN allowed.
    patch, omega, t0, top : float
        Dark-channel window, haze kept (1 - omega), transmission floor, fraction of the
        brightest dark-channel pixels for the airlight A.
    guided_radius, guided_eps : float
        Guided-filter refinement of the transmission (``cv2.ximgproc`` when available,
        else a box-filter implementation of the same guided filter).

    Returns
    -------
    (H, W, C) float32 ndarray
        J = (I - A) / max(t, t0) + A, in the input's scale.

    Notes
    -----
    The prior assumes a homogeneous ambient light A; under artificial light it is a
    baseline, not a model (see docs/explanation/restoration.md).
    """
    x = np.asarray(image, np.float64)
    if x.ndim != 3:
        raise InputError(f"`image` must be (H, W, C), got {x.shape}")
    finite = np.isfinite(x)
    scale = float(np.nanmax(np.where(finite, x, np.nan))) if finite.any() else 1.0
    scale = scale if scale > 0 else 1.0
    i = np.where(finite, x, 0.0) / scale
    dc = dark_channel(i, patch)
    n = max(1, int(top * dc.size))
    idx = np.argsort(dc.ravel())[-n:]
    flat = i.reshape(-1, i.shape[2])
    brightest = idx[np.argmax(flat[idx].sum(axis=1))]
    A = np.maximum(flat[brightest], 1e-6)
    t = 1.0 - omega * dark_channel(i / A, patch)
    guide = np.mean(i, axis=2).astype(np.float32)
    t = _guided(guide, t.astype(np.float32), guided_radius, guided_eps)
    t = np.maximum(t, t0)[..., None]
    j = (i - A) / t + A
    j = np.where(finite, j * scale, np.nan)
    return j.astype(np.float32)


def _guided(
    guide: NDArray[np.float32], src: NDArray[np.float32], r: int, eps: float
) -> NDArray[np.float32]:
    try:
        return np.asarray(cv2.ximgproc.guidedFilter(guide, src, r, eps), np.float32)
    except AttributeError:  # opencv without contrib
        pass

    def box(a: NDArray[np.floating]) -> NDArray[np.float32]:
        out = cv2.boxFilter(a, -1, (2 * r + 1, 2 * r + 1), borderType=cv2.BORDER_REFLECT)
        return np.asarray(out, np.float32)

    mi, ms = box(guide), box(src)
    cov = box(guide * src) - mi * ms
    var = box(guide * guide) - mi * mi
    a = cov / (var + eps)
    b = ms - a * mi
    return (box(a) * guide + box(b)).astype(np.float32)
