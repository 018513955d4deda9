"""Scores of a restored albedo against the truth: RMSE and SSIM (own implementation)."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError

__all__ = ["rmse", "ssim", "fit_gain"]


def _check(est: NDArray[np.floating], truth: NDArray[np.floating]) -> None:
    if np.shape(est) != np.shape(truth):
        raise InputError(f"`est` {np.shape(est)} and `truth` {np.shape(truth)} must match")


def rmse(
    est: NDArray[np.floating], truth: NDArray[np.floating], mask: NDArray[np.bool_] | None = None
) -> float:
    """Root-mean-square error over the pixels where ``mask`` (and both arrays) are finite."""
    _check(est, truth)
    e = np.asarray(est, np.float64)
    t = np.asarray(truth, np.float64)
    ok = np.isfinite(e) & np.isfinite(t)
    if mask is not None:
        m = np.asarray(mask, bool)
        ok &= m[..., None] if m.ndim == e.ndim - 1 else m
    if not ok.any():
        raise InputError("no finite pixel to score")
    return float(np.sqrt(np.mean((e[ok] - t[ok]) ** 2)))


def ssim(
    est: NDArray[np.floating],
    truth: NDArray[np.floating],
    *,
    data_range: float = 1.0,
    sigma: float = 1.5,
    mask: NDArray[np.bool_] | None = None,
) -> float:
    """Mean structural similarity (Wang et al. 2004), Gaussian window, per channel.

    Parameters
    ----------
    est, truth : (H, W) or (H, W, C) ndarray
    data_range : float
        L of the constants C1 = (0.01 L)^2, C2 = (0.03 L)^2.
    sigma : float
        Gaussian window (truncated at 3.5 sigma, as scikit-image's gaussian_weights=True).
    mask : (H, W) bool ndarray, optional
        Pixels averaged in the final mean (non-finite pixels are set to 0 before
        filtering and left out).

    Notes
    -----
    SSIM = (2 mu_x mu_y + C1)(2 s_xy + C2) / ((mu_x^2 + mu_y^2 + C1)(s_x^2 + s_y^2 + C2))
    with local (population) moments; equals
    ``skimage.metrics.structural_similarity(..., gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False)`` away from the border.
    """
    _check(est, truth)
    x = np.asarray(est, np.float64)
    y = np.asarray(truth, np.float64)
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]
    ok = np.isfinite(x).all(axis=2) & np.isfinite(y).all(axis=2)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    x = np.where(np.isfinite(x), x, 0.0)
    y = np.where(np.isfinite(y), y, 0.0)
    r = int(3.5 * sigma + 0.5)
    k = (2 * r + 1, 2 * r + 1)

    def f(a: NDArray[np.float64]) -> NDArray[np.float64]:
        out = cv2.GaussianBlur(a, k, sigma, borderType=cv2.BORDER_REFLECT)
        return np.asarray(out, np.float64).reshape(a.shape)

    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    vals = []
    pad = r  # skimage crops the border of width (win - 1) / 2 before averaging
    inner = np.zeros_like(ok)
    inner[pad:-pad, pad:-pad] = True
    sel = ok & inner if (ok & inner).any() else ok
    for ch in range(x.shape[2]):
        a, b = x[..., ch], y[..., ch]
        ma, mb = f(a), f(b)
        va = f(a * a) - ma * ma
        vb = f(b * b) - mb * mb
        cov = f(a * b) - ma * mb
        s = ((2 * ma * mb + c1) * (2 * cov + c2)) / ((ma * ma + mb * mb + c1) * (va + vb + c2))
        vals.append(float(np.mean(s[sel])))
    return float(np.mean(vals))


def fit_gain(
    est: NDArray[np.floating], truth: NDArray[np.floating], mask: NDArray[np.bool_] | None = None
) -> NDArray[np.float32]:
    """``est`` scaled per channel by the least-squares gain onto ``truth`` (an oracle).

    Used to put the unrestored image and the dark-channel-prior output, which are not in
    albedo units, on the albedo scale before scoring (this favours the baselines).
    """
    _check(est, truth)
    e = np.asarray(est, np.float64)
    t = np.asarray(truth, np.float64)
    ok = np.isfinite(e) & np.isfinite(t)
    if mask is not None:
        m = np.asarray(mask, bool)
        ok &= m[..., None] if m.ndim == e.ndim - 1 else m
    out = np.empty_like(e)
    for ch in range(e.shape[-1]):
        o = ok[..., ch]
        den = float(np.sum(e[..., ch][o] ** 2))
        gain = float(np.sum(e[..., ch][o] * t[..., ch][o])) / den if den > 0 else 0.0
        out[..., ch] = e[..., ch] * gain
    return out.astype(np.float32)
