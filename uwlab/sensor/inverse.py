"""Inverse sensor model: digital numbers (DN) -> radiance, with saturated pixels masked.

``L = (DN - black) / (gain_e * k * t_exp * flat)``, the inverse of the mean of
:func:`uwlab.sensor.model.radiance_to_dn`. Bayer mosaics are demosaiced first (OpenCV's
bilinear or edge-aware conversion, or 2x2 binning to half resolution).
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from uwlab.errors import InputError
from uwlab.sensor.model import (
    BAYER_PATTERNS,
    bayer_channel_index,
    check_params,
    check_pattern,
    flat_field_array,
    k_vector,
    mosaic,
)
from uwlab.sensor.params import SensorParams

__all__ = ["DEMOSAIC_METHODS", "cv2_bayer_code", "demosaic", "dn_to_radiance"]

DemosaicMethod = Literal["bilinear", "opencv", "ea", "half"]

#: demosaicing methods -> (description, size of the neighbourhood a sample draws on)
DEMOSAIC_METHODS: dict[str, tuple[str, int]] = {
    "bilinear": (
        "float bilinear by normalised convolution: a linear operator, photosite values kept "
        "exactly (also at the border), no rounding; OpenCV's rule in the interior",
        3,
    ),
    "opencv": ("OpenCV bilinear (cv2.COLOR_Bayer*2RGB), uint8/uint16 input", 3),
    "ea": ("OpenCV edge-aware (cv2.COLOR_Bayer*2RGB_EA), uint8/uint16 input", 5),
    "half": ("2x2 binning: R, mean of the two G, B; output (H/2, W/2, 3)", 2),
}

# OpenCV < 5 names a Bayer conversion after the 2x2 block that starts at pixel (1, 1)
# (row 1, columns 1-2 of the sensor), so a sensor whose pixel (0, 0) is red (RGGB) is
# "BayerBG" there. OpenCV 5 adds names that follow the usual top-left convention
# (COLOR_BayerRGGB2RGB == COLOR_BayerBG2RGB). Both tables are checked by the tests.
_CV2_LEGACY_NAME = {"RGGB": "BG", "BGGR": "RG", "GRBG": "GB", "GBRG": "GR"}


def cv2_bayer_code(pattern: str, *, edge_aware: bool = False) -> int:
    """OpenCV ``cvtColor`` code that demosaics a ``pattern`` sensor to RGB.

    Parameters
    ----------
    pattern : {"RGGB", "BGGR", "GRBG", "GBRG"}
        Colours of the sensor's top-left 2x2 tile, row-major (the DNG / LibRaw convention).
    edge_aware : bool, default False
        The ``_EA`` variant.

    Returns
    -------
    code : int
    """
    pattern = check_pattern(pattern)
    suffix = "2RGB_EA" if edge_aware else "2RGB"
    name = f"COLOR_Bayer{pattern}{suffix}"
    if hasattr(cv2, name):
        return int(getattr(cv2, name))
    return int(getattr(cv2, f"COLOR_Bayer{_CV2_LEGACY_NAME[pattern]}{suffix}"))


_TENT = np.array([[1.0, 2.0, 1.0], [2.0, 4.0, 2.0], [1.0, 2.0, 1.0]])  # R and B lattices
_CROSS = np.array([[0.0, 1.0, 0.0], [1.0, 4.0, 1.0], [0.0, 1.0, 0.0]])  # G (quincunx)


def _bilinear_float(raw: NDArray[np.float64], pattern: str) -> NDArray[np.float64]:
    """Bilinear demosaic by normalised convolution (tent kernel for R/B, cross for G).

    At a site of channel c the value is kept; elsewhere it is the mean of the nearest
    same-channel neighbours (2 or 4: the cross for G, the 3x3 square for R and B), which is
    OpenCV's bilinear rule in the interior. At the border only the neighbours inside the
    image are averaged.
    """
    idx = bayer_channel_index(raw.shape, pattern)
    out = np.empty((*raw.shape, 3))
    for c in range(3):
        m = (idx == c).astype(np.float64)
        kernel = _CROSS if c == 1 else _TENT
        num = ndimage.correlate(raw * m, kernel, mode="constant")
        den = ndimage.correlate(m, kernel, mode="constant")
        out[:, :, c] = num / den
    return out


def demosaic(
    raw: ArrayLike, pattern: str, *, method: DemosaicMethod = "bilinear"
) -> NDArray[np.float64]:
    """Demosaic a Bayer mosaic to (H, W, 3) RGB (or (H/2, W/2, 3) for ``"half"``).

    Parameters
    ----------
    raw : (H, W) array_like
        Mosaic (any real dtype; uint8/uint16 for the OpenCV methods).
    pattern : {"RGGB", "BGGR", "GRBG", "GBRG"}
    method : {"bilinear", "opencv", "ea", "half"}
        See :data:`DEMOSAIC_METHODS`. OpenCV rounds interpolated samples to integers (at
        most 0.5 DN) and fills the one-pixel border from its neighbours instead of the
        border photosites' own values.

    Returns
    -------
    rgb : ndarray of float64
    """
    pattern = check_pattern(pattern)
    arr = np.asarray(raw)
    if arr.ndim != 2:
        raise InputError(f"`raw` must be an (H, W) Bayer mosaic, got shape {arr.shape}")
    if method not in DEMOSAIC_METHODS:
        raise InputError(f"`method` must be one of {sorted(DEMOSAIC_METHODS)}, got {method!r}")
    if arr.shape[0] < 2 or arr.shape[1] < 2:
        raise InputError(f"`raw` must be at least 2x2, got {arr.shape}")
    if method == "half":
        if arr.shape[0] % 2 or arr.shape[1] % 2:
            raise InputError(f"`raw` must have even height and width for 'half', got {arr.shape}")
        a = arr.astype(np.float64)
        tile = BAYER_PATTERNS[pattern]
        blocks = [a[i::2, j::2] for i in (0, 1) for j in (0, 1)]
        out = np.zeros((a.shape[0] // 2, a.shape[1] // 2, 3))
        for pos, c in enumerate(tile):
            out[:, :, c] += blocks[pos]
        out[:, :, 1] *= 0.5
        return out
    if method in ("opencv", "ea"):
        if arr.dtype not in (np.uint8, np.uint16):
            raise InputError(
                f"`raw` must be uint8 or uint16 for method {method!r}, got {arr.dtype}"
            )
        code = cv2_bayer_code(pattern, edge_aware=method == "ea")
        return cv2.cvtColor(np.ascontiguousarray(arr), code).astype(np.float64)
    a = arr.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise InputError("`raw` contains NaN or infinite values")
    return _bilinear_float(a, pattern)


def _spread_mask(sat: NDArray[np.bool_], pattern: str, size: int) -> NDArray[np.bool_]:
    """Per-channel mask of demosaiced samples that draw on a saturated photosite.

    ``size`` 3 is the bilinear footprint (3x3 square for R/B, cross for G); larger sizes
    use a conservative square.
    """
    idx = bayer_channel_index(sat.shape, pattern)
    out = np.empty((*sat.shape, 3), dtype=bool)
    square = np.ones((size, size), dtype=bool)
    for c in range(3):
        foot = _CROSS > 0 if (c == 1 and size == 3) else square
        out[:, :, c] = ndimage.binary_dilation(sat & (idx == c), structure=foot)
    return out


def dn_to_radiance(
    dn: ArrayLike,
    params: SensorParams,
    *,
    exposure_s: float | None = None,
    flat: ArrayLike | None = None,
    black: ArrayLike | None = None,
    demosaic_method: DemosaicMethod = "bilinear",
    saturation_margin: float = 0.0,
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Invert the sensor model: DN -> radiance, and a mask of saturated samples.

    Parameters
    ----------
    dn : (H, W, C) or (H, W) array_like
        Digital numbers (integer or float). A 2-D array is a Bayer mosaic when
        ``params.bayer`` is set, else a single channel.
    params : SensorParams
        black_level, white_level, gain_e, k, exposure_s, bayer, flat.
    exposure_s : float, optional
        Overrides ``params.exposure_s`` (s).
    flat : (H, W) or (H, W, C) array_like, optional
        Overrides ``params.flat``; at full sensor resolution (also for ``"half"``).
    black : float or array_like, optional
        Overrides ``params.black_level``: a scalar, or an array broadcastable to ``dn``
        (e.g. the per-photosite black map of a RAW file whose channels differ).
    demosaic_method : {"bilinear", "opencv", "ea", "half"}
        For a mosaic; see :data:`DEMOSAIC_METHODS`.
    saturation_margin : float, default 0
        DN below the white level from which a photosite counts as saturated.

    Returns
    -------
    radiance : (H, W, C) ndarray of float32
        W m^-2 sr^-1; (H/2, W/2, 3) for ``"half"``. Saturated samples keep their
        (underestimated) value; use the mask.
    saturated : ndarray of bool, same shape as ``radiance``
        True where the sample is, or is interpolated from, a photosite at or above
        ``white_level - saturation_margin``.

    Notes
    -----
    ``L = (DN - black) / (gain_e * k_c * t_exp * flat)``. With a mosaic and the
    ``"bilinear"`` or ``"half"`` methods this is applied at each photosite (its own black,
    k and flat value) and the radiance mosaic is then interpolated or binned: exact for the
    forward model of :func:`~uwlab.sensor.model.radiance_to_dn`. The OpenCV methods need
    integer DN, so they demosaic the DN first and apply black, k and flat per output pixel
    afterwards (exact for a uniform black level and a smooth flat field).

    Examples
    --------
    >>> import numpy as np
    >>> p = SensorParams(black_level=256, gain_e=0.5, k=np.array([1e4, 1e4, 1e4]), exposure_s=0.01)
    >>> L, sat = dn_to_radiance(np.full((1, 1, 3), 356), p)
    >>> L[0, 0], sat.any()
    (array([2., 2., 2.], dtype=float32), np.False_)
    """
    check_params(params)
    arr = np.asarray(dn)
    if arr.ndim not in (2, 3):
        raise InputError(f"`dn` must be (H, W, C) or an (H, W) mosaic, got shape {arr.shape}")
    if arr.dtype.kind not in "uif":
        raise InputError(f"`dn` must be numeric, got dtype {arr.dtype}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise InputError("`dn` contains NaN or infinite values")
    t = params.exposure_s if exposure_s is None else float(exposure_s)
    if not t > 0:
        raise InputError(f"`exposure_s` must be > 0 s, got {t}")
    if demosaic_method not in DEMOSAIC_METHODS:
        raise InputError(
            f"`demosaic_method` must be one of {sorted(DEMOSAIC_METHODS)}, got {demosaic_method!r}"
        )
    flat_in = params.flat if flat is None else flat
    flat_name = "params.flat" if flat is None else "flat"
    margin = float(saturation_margin)
    if margin < 0:
        raise InputError(f"`saturation_margin` must be >= 0 DN, got {margin}")
    threshold = float(params.white_level) - margin

    if black is None:
        blk: NDArray[np.float64] = np.asarray(float(params.black_level))
    else:
        blk = np.asarray(black, dtype=np.float64)
        try:
            np.broadcast_to(blk, arr.shape)
        except ValueError:
            raise InputError(
                f"`black` must be a scalar or broadcastable to `dn` {arr.shape}, got {blk.shape}"
            ) from None

    pattern = params.bayer if arr.ndim == 2 else None
    if pattern is None:
        img = arr if arr.ndim == 3 else arr[:, :, None]
        blk3 = blk if (blk.ndim < 2 or arr.ndim == 3) else blk[:, :, None]
        h, w, c = img.shape
        k = k_vector(params, c)
        f = flat_field_array(flat_in, (h, w, c), flat_name)
        signal = img.astype(np.float64) - blk3
        rad = signal / (params.gain_e * k * t * f)
        sat = np.broadcast_to(img >= threshold, (h, w, c))
        return rad.astype(np.float32), np.array(sat)

    pattern = check_pattern(pattern)
    h, w = arr.shape
    sat_site = arr >= threshold
    k = k_vector(params, 3)
    f = flat_field_array(flat_in, (h, w, 3), flat_name)
    size = DEMOSAIC_METHODS[demosaic_method][1]
    if demosaic_method in ("bilinear", "half"):
        idx = bayer_channel_index((h, w), pattern)
        f_site = mosaic(np.broadcast_to(f, (h, w, 3)), pattern)
        site = (arr.astype(np.float64) - blk) / (params.gain_e * t * k[idx] * f_site)
        rad = demosaic(site, pattern, method=demosaic_method)
        if demosaic_method == "half":
            sat = demosaic(sat_site.astype(np.float64), pattern, method="half") > 0
        else:
            sat = _spread_mask(sat_site, pattern, size)
        return rad.astype(np.float32), sat
    if blk.ndim == 0:
        rgb = demosaic(arr, pattern, method=demosaic_method) - blk
    else:
        shifted = arr.astype(np.float64) - blk
        lift = max(0.0, -float(shifted.min()))  # keep the input of OpenCV non-negative
        shifted = np.rint(shifted + lift)
        if shifted.max() > 65535:
            raise InputError("`dn` minus `black` does not fit uint16 for an OpenCV demosaic")
        rgb = demosaic(shifted.astype(np.uint16), pattern, method=demosaic_method) - lift
    rad = rgb / (params.gain_e * k * t * f)
    sat = _spread_mask(sat_site, pattern, size)
    return rad.astype(np.float32), sat
