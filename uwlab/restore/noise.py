"""Noise variance of a radiance image: from the sensor model, or estimated from the image.

The solvers weight the data term by 1 / variance and choose their regularisation by the
discrepancy principle, so they need the variance of every pixel in radiance units.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError
from uwlab.sensor.params import SensorParams

__all__ = ["sensor_noise_variance", "estimate_noise_variance"]


def sensor_noise_variance(
    radiance: NDArray[np.floating], sensor: SensorParams, *, floor: float = 0.0
) -> NDArray[np.float32]:
    """Variance [(W m^-2 sr^-1)^2] of the radiance estimate of every pixel.

    Parameters
    ----------
    radiance : (H, W, C) ndarray
        Radiance recovered from counts (``uwlab.sensor.dn_to_radiance``); NaN allowed.
    sensor : SensorParams
        The sensor that took the image; ``k`` must be set.
    floor : float, optional
        Lower bound on the returned variance (keeps weights finite).

    Returns
    -------
    (H, W, C) float32 ndarray

    Notes
    -----
    With DN = black + g * Poisson(k L t f) + N(0, r^2) and the inversion
    L^ = (DN - black) / (g k t f), the variance is

        var(L^) = L / (k t f) + (r^2 + 1/12) / (g k t f)^2,

    the 1/12 DN^2 accounting for rounding to integer counts.

    Examples
    --------
    >>> import numpy as np
    >>> from uwlab.sensor.params import SensorParams
    >>> s = SensorParams(gain_e=1.0, read_noise_dn=0.0, k=np.array([100.0]), exposure_s=1.0)
    >>> float(sensor_noise_variance(np.full((1, 1, 1), 1.0), s)[0, 0, 0])  # 1/100 + 1/12/1e4
    0.010008...
    """
    L = np.asarray(radiance, dtype=np.float64)
    if L.ndim != 3:
        raise InputError(f"`radiance` must be (H, W, C), got shape {L.shape}")
    if sensor.k is None:
        raise InputError("`sensor.k` is needed for the noise variance (rig.toml [sensor] k)")
    k = np.asarray(sensor.k, dtype=np.float64).reshape(-1)
    if k.size not in (1, L.shape[2]):
        raise InputError(f"`sensor.k` has {k.size} channels, the image {L.shape[2]}")
    flat: NDArray[np.float64] | float = 1.0
    if sensor.flat is not None:
        f = np.asarray(sensor.flat, dtype=np.float64)
        flat = f[..., None] if f.ndim == 2 else f
    kt = k * sensor.exposure_s * flat
    signal = np.where(np.isfinite(L), np.maximum(L, 0.0), 0.0)
    var = signal / kt + (sensor.read_noise_dn**2 + 1.0 / 12.0) / (sensor.gain_e * kt) ** 2
    return np.maximum(var, floor).astype(np.float32)


def estimate_noise_variance(
    image: NDArray[np.floating], mask: NDArray[np.bool_] | None = None
) -> NDArray[np.float32]:
    """Homoscedastic noise variance per channel, estimated from the image itself.

    Parameters
    ----------
    image : (H, W, C) ndarray
        Radiance image.
    mask : (H, W) or (H, W, C) bool ndarray, optional
        Pixels to use (default: all finite ones).

    Returns
    -------
    (C,) float32 ndarray
        Variance per channel.

    Notes
    -----
    Robust MAD estimate on horizontal and vertical first differences,
    sigma = 1.4826 * median(|x_i - x_j|) / sqrt(2); edges are outliers that the median
    ignores. Used only when neither the caller nor the operator gives a variance.
    """
    x = np.asarray(image, dtype=np.float64)
    if x.ndim != 3:
        raise InputError(f"`image` must be (H, W, C), got shape {x.shape}")
    m = np.isfinite(x)
    if mask is not None:
        mm = np.asarray(mask, dtype=bool)
        m &= mm[..., None] if mm.ndim == 2 else mm
    out = np.empty(x.shape[2], dtype=np.float32)
    for c in range(x.shape[2]):
        diffs = []
        for axis in (0, 1):
            d = np.diff(x[..., c], axis=axis)
            ok = np.diff(m[..., c].astype(np.int8), axis=axis) == 0
            ok &= np.take(m[..., c], range(d.shape[axis]), axis=axis)
            diffs.append(np.abs(d[ok]))
        allv = np.concatenate(diffs)
        sigma = 1.4826 * float(np.median(allv)) / np.sqrt(2.0) if allv.size else 0.0
        out[c] = sigma**2
    return out
