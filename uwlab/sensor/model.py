"""Forward sensor model: radiance -> digital numbers (DN).

The model of ``spec/model.md`` ("Sensor model")::

    DN = clip(round(black + gain_e * Poisson(k * L * t_exp * flat) + N(0, read_noise)), 0, white)

Shot noise is drawn on the number of photo-electrons (an integer count), never on DN, so
that its variance scales with ``gain_e`` the way a real sensor's does. See
``docs/explanation/sensor.md``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.errors import InputError
from uwlab.sensor.params import SensorParams

#: Bayer patterns: name -> colour index (0 = R, 1 = G, 2 = B) of the 2x2 tile, row-major.
BAYER_PATTERNS: dict[str, tuple[int, int, int, int]] = {
    "RGGB": (0, 1, 1, 2),
    "BGGR": (2, 1, 1, 0),
    "GRBG": (1, 0, 2, 1),
    "GBRG": (1, 2, 0, 1),
}

#: variance of rounding a continuous value to the nearest integer (uniform on [-1/2, 1/2])
QUANTISATION_VARIANCE_DN2 = 1.0 / 12.0

__all__ = [
    "BAYER_PATTERNS",
    "QUANTISATION_VARIANCE_DN2",
    "bayer_channel_index",
    "mosaic",
    "expected_electrons",
    "expected_dn",
    "dn_variance",
    "radiance_to_dn",
]


def check_pattern(pattern: str) -> str:
    """The Bayer pattern name in upper case; InputError if it is not one of BAYER_PATTERNS."""
    if not isinstance(pattern, str) or pattern.upper() not in BAYER_PATTERNS:
        raise InputError(f"`bayer` must be one of {sorted(BAYER_PATTERNS)}, got {pattern!r}")
    return pattern.upper()


def bayer_channel_index(shape: tuple[int, int], pattern: str) -> NDArray[np.intp]:
    """Colour index (0 = R, 1 = G, 2 = B) of each photosite of a Bayer sensor.

    Parameters
    ----------
    shape : (H, W) tuple of int
        Sensor size in pixels.
    pattern : {"RGGB", "BGGR", "GRBG", "GBRG"}
        Colours of the top-left 2x2 tile, row-major (pixel (0, 0) first).

    Returns
    -------
    index : (H, W) ndarray of intp

    Examples
    --------
    >>> bayer_channel_index((2, 4), "RGGB")
    array([[0, 1, 0, 1],
           [1, 2, 1, 2]])
    """
    tile = np.asarray(BAYER_PATTERNS[check_pattern(pattern)], dtype=np.intp).reshape(2, 2)
    h, w = int(shape[0]), int(shape[1])
    return np.tile(tile, ((h + 1) // 2, (w + 1) // 2))[:h, :w]


def mosaic(image: ArrayLike, pattern: str) -> NDArray[np.float64]:
    """Sample an (H, W, 3) RGB image through a Bayer colour filter array.

    Parameters
    ----------
    image : (H, W, 3) array_like
        Per-channel values (R, G, B order).
    pattern : {"RGGB", "BGGR", "GRBG", "GBRG"}

    Returns
    -------
    mosaic : (H, W) ndarray of float64
        ``image[i, j, bayer_channel_index(...)[i, j]]``.
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"`image` must be (H, W, 3) for a Bayer mosaic, got {img.shape}")
    idx = bayer_channel_index(img.shape[:2], pattern)
    return np.take_along_axis(img, idx[:, :, None], axis=2)[:, :, 0]


def _validate_radiance(radiance: ArrayLike) -> NDArray[np.float64]:
    rad = np.asarray(radiance, dtype=np.float64)
    if rad.ndim != 3:
        raise InputError(f"`radiance` must be (H, W, C), got shape {rad.shape}")
    if not np.all(np.isfinite(rad)):
        raise InputError("`radiance` contains NaN or infinite values")
    return rad


def k_vector(params: SensorParams, n_channels: int) -> NDArray[np.float64]:
    """The radiometric gain ``params.k`` as one value per channel, shape (n_channels,)."""
    if params.k is None:
        return np.ones(n_channels)
    k = np.asarray(params.k, dtype=np.float64).reshape(-1)
    if k.size == 1:
        return np.full(n_channels, float(k[0]))
    if k.size != n_channels:
        raise InputError(f"`params.k` must have one value per channel ({n_channels}), got {k.size}")
    if np.any(k <= 0) or not np.all(np.isfinite(k)):
        raise InputError(f"`params.k` must be positive and finite, got {k.tolist()}")
    return k


def flat_field_array(
    flat: ArrayLike | None, shape: tuple[int, int, int], name: str = "params.flat"
) -> NDArray[np.float64] | float:
    """The flat field as (H, W, 1 or C) for an image of ``shape``; 1.0 when there is none."""
    if flat is None:
        return 1.0
    f = np.asarray(flat, dtype=np.float64)
    h, w, c = shape
    if f.ndim == 2 and f.shape == (h, w):
        f = f[:, :, None]
    elif not (f.ndim == 3 and f.shape[:2] == (h, w) and f.shape[2] in (1, c)):
        raise InputError(
            f"`{name}` must be (H, W) or (H, W, C) like the image {(h, w, c)}, got {f.shape}"
        )
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise InputError(f"`{name}` must be positive and finite everywhere")
    return f


def check_params(params: SensorParams) -> None:
    """InputError unless ``params`` is a SensorParams with a consistent sensor."""
    if not isinstance(params, SensorParams):
        raise InputError(f"`params` must be a SensorParams, got {type(params).__name__}")
    if not params.gain_e > 0:
        raise InputError(f"`params.gain_e` must be > 0 DN per electron, got {params.gain_e}")
    if not params.exposure_s > 0:
        raise InputError(f"`params.exposure_s` must be > 0 s, got {params.exposure_s}")
    if params.read_noise_dn < 0:
        raise InputError(f"`params.read_noise_dn` must be >= 0, got {params.read_noise_dn}")
    if not params.white_level > params.black_level >= 0:
        raise InputError(
            "`params` needs 0 <= black_level < white_level, got "
            f"black_level={params.black_level}, white_level={params.white_level}"
        )


def _resolve_bayer(params: SensorParams, bayer: str | None, n_channels: int) -> str | None:
    pattern = bayer if bayer is not None else params.bayer
    if pattern is None:
        return None
    pattern = check_pattern(pattern)
    if n_channels != 3:
        raise InputError(
            f"`radiance` must have C = 3 (R, G, B) for a Bayer mosaic, got {n_channels}"
        )
    return pattern


def expected_electrons(
    radiance: ArrayLike, params: SensorParams, *, bayer: str | None = None
) -> NDArray[np.float64]:
    """Mean photo-electron count ``k * L * t_exp * flat`` per pixel.

    Parameters
    ----------
    radiance : (H, W, C) array_like
        Mean radiance per pixel, W m^-2 sr^-1 (per channel). Negative values (numerical
        noise of a renderer) count as 0.
    params : SensorParams
    bayer : str, optional
        Bayer pattern; default ``params.bayer``. With a pattern the result is the (H, W)
        mosaic of the per-channel expectation.

    Returns
    -------
    electrons : (H, W, C) or (H, W) ndarray of float64
    """
    check_params(params)
    rad = _validate_radiance(radiance)
    h, w, c = rad.shape
    k = k_vector(params, c)
    flat = flat_field_array(params.flat, (h, w, c))
    lam = np.maximum(rad, 0.0) * k * params.exposure_s * flat
    lam = np.broadcast_to(lam, (h, w, c))
    pattern = _resolve_bayer(params, bayer, c)
    if pattern is not None:
        return mosaic(lam, pattern)
    return np.array(lam, dtype=np.float64)


def expected_dn(
    radiance: ArrayLike,
    params: SensorParams,
    *,
    bayer: str | None = None,
    clip: bool = False,
) -> NDArray[np.float32]:
    """Noise-free mean DN: ``black + gain_e * k * L * t_exp * flat``.

    Parameters
    ----------
    radiance : (H, W, C) array_like
        W m^-2 sr^-1.
    params : SensorParams
    bayer : str, optional
        Default ``params.bayer``; with a pattern the result is an (H, W) mosaic.
    clip : bool, default False
        Clip to ``[0, white_level]``. The unclipped value is the mean of the noisy DN only
        where the pixel is far (several sigma) from both limits.

    Returns
    -------
    dn : (H, W, C) or (H, W) ndarray of float32
        Not rounded.

    Examples
    --------
    >>> import numpy as np
    >>> p = SensorParams(black_level=256, gain_e=0.5, k=np.array([1e4, 1e4, 1e4]), exposure_s=0.01)
    >>> expected_dn(np.full((1, 1, 3), 2.0), p)[0, 0]
    array([356., 356., 356.], dtype=float32)
    """
    mean = params.black_level + params.gain_e * expected_electrons(radiance, params, bayer=bayer)
    if clip:
        mean = np.clip(mean, 0.0, params.white_level)
    return mean.astype(np.float32)


def dn_variance(
    radiance: ArrayLike,
    params: SensorParams,
    *,
    bayer: str | None = None,
    quantisation: bool = True,
) -> NDArray[np.float32]:
    """Variance of the DN in DN^2: ``gain_e^2 * electrons + read_noise_dn^2 (+ 1/12)``.

    Parameters
    ----------
    radiance : (H, W, C) array_like
        W m^-2 sr^-1.
    params : SensorParams
    bayer : str, optional
        Default ``params.bayer``; with a pattern the result is an (H, W) mosaic.
    quantisation : bool, default True
        Add 1/12 DN^2, the variance of rounding to an integer DN. It is accurate when the
        noise before rounding spans at least about one DN (std >~ 0.5 DN); with an integer
        ``gain_e`` and no read noise the DN are already integers and the term must be left
        out.

    Returns
    -------
    var : (H, W, C) or (H, W) ndarray of float32

    Notes
    -----
    The Poisson electron count n has Var n = E n = lambda, so gain_e * n has variance
    gain_e^2 lambda; read noise is independent and Gaussian. Clipping at 0 and at the white
    level is not modelled (the variance there is smaller).
    """
    var = params.gain_e**2 * expected_electrons(radiance, params, bayer=bayer)
    var = var + float(params.read_noise_dn) ** 2
    if quantisation:
        var = var + QUANTISATION_VARIANCE_DN2
    return var.astype(np.float32)


def radiance_to_dn(
    radiance: ArrayLike,
    params: SensorParams,
    *,
    rng: int | np.random.Generator | None = None,
    noise: bool = True,
    bayer: str | None = None,
) -> NDArray[np.uint16]:
    """Simulate the digital numbers a sensor records for a radiance image.

    Parameters
    ----------
    radiance : (H, W, C) array_like
        Mean radiance per pixel, W m^-2 sr^-1, channels in the order of ``params.k``
        (R, G, B for a Bayer sensor). Negative values count as 0.
    params : SensorParams
        Black and white level (DN), gain_e (DN per electron), read noise (DN rms), k
        (electrons per W m^-2 sr^-1 s, per channel; default 1), exposure (s), flat field
        ((H, W) or (H, W, C), default 1) and Bayer pattern.
    rng : int or numpy.random.Generator, optional
        Seed or generator for the shot and read noise.
    noise : bool, default True
        False gives ``clip(round(expected_dn))``.
    bayer : str, optional
        Bayer pattern; default ``params.bayer``. With a pattern the output is the (H, W)
        raw mosaic, sampled from the per-channel expectation before the noise is drawn.

    Returns
    -------
    dn : (H, W, C) or (H, W) ndarray of uint16

    Notes
    -----
    DN = clip(round(black + gain_e * Poisson(k L t_exp flat) + N(0, read_noise_dn)), 0, white)

    Rounding is to the nearest integer (ties to even, ``numpy.rint``); a white level above
    65535 is capped at 65535, the uint16 range.

    Examples
    --------
    >>> import numpy as np
    >>> p = SensorParams(black_level=64, white_level=4095, gain_e=0.5, read_noise_dn=2.0,
    ...                  k=np.array([1e4, 1e4, 1e4]), exposure_s=0.01, bayer="RGGB")
    >>> radiance_to_dn(np.ones((4, 6, 3)), p, rng=0).shape
    (4, 6)
    """
    lam = expected_electrons(radiance, params, bayer=bayer)
    if noise:
        gen = np.random.default_rng(rng)
        electrons = gen.poisson(lam).astype(np.float64)
        dn = params.black_level + params.gain_e * electrons
        if params.read_noise_dn > 0:
            dn = dn + gen.normal(0.0, float(params.read_noise_dn), size=lam.shape)
    else:
        dn = params.black_level + params.gain_e * lam
    top = min(float(params.white_level), 65535.0)
    return np.clip(np.rint(dn), 0.0, top).astype(np.uint16)
