"""Spectral -> band ("effective") coefficients: camera sensitivities, light spectra, weighting.

A camera channel k with spectral sensitivity S_k(lambda), lit by a source of spectral
power E(lambda), sees the band weight w_k(lambda) = S_k E / sum(S_k E). Through water of
spectral extinction c(lambda) over a path d it records T_k(d) = sum_lambda w_k e^{-c d}.
:func:`effective_coefficients` turns spectral a, b into one a, b per channel such that

- c_eff = -ln(T_k(d_ref)) / d_ref reproduces the band transmittance at the reference path
  length ``d_ref`` exactly (d_ref = 0: the band-weighted mean of c);
- the albedo b_eff / c_eff is the band albedo of the light that has travelled d_ref,
  w0 = sum(v b) / sum(v c) with v = w_k e^{-c d_ref};
- b_eff = w0 c_eff, a_eff = c_eff - b_eff (both >= 0 by construction).

See ``docs/explanation/optics.md`` and ADR 0010 for why.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.errors import ConfigError

#: default camera of the Jiang et al. (2013) database
DEFAULT_CAMERA = "Canon 5DMarkII"
#: default reference path length for effective coefficients [m]
DEFAULT_PATH_LENGTH_M = 1.0
#: a band whose lost (no-data) weight exceeds this fraction is "partial"
PARTIAL_THRESHOLD = 0.01
#: name of the default light spectrum
EQUAL_ENERGY = "equal-energy"


class PartialBandWarning(UserWarning):
    """An effective band value was formed without part of the band (withheld data)."""


@lru_cache(maxsize=1)
def _camspec() -> tuple[NDArray[np.float64], dict[str, dict[str, NDArray[np.float64]]]]:
    text = resources.files("uwlab").joinpath("data", "camspec_jiang2013.csv").read_text()
    rows = [r for r in csv.reader(line for line in text.splitlines() if not line.startswith("#"))]
    wl = np.array(rows[0][2:], dtype=np.float64)
    cams: dict[str, dict[str, NDArray[np.float64]]] = {}
    for r in rows[1:]:
        if not r:
            continue
        cams.setdefault(r[0], {})[r[1]] = np.array(r[2:], dtype=np.float64)
    return wl, cams


def camera_names() -> list[str]:
    """Labels of the cameras in the Jiang et al. (2013) database (28 cameras)."""
    return list(_camspec()[1])


def camera_sensitivity(
    label: str = DEFAULT_CAMERA,
) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
    """Relative RGB spectral sensitivity of a camera of the Jiang et al. (2013) database.

    Parameters
    ----------
    label : str
        Camera label (case-insensitive), see :func:`camera_names`.

    Returns
    -------
    wavelengths_nm : (33,) ndarray
        400 to 720 nm in 10 nm steps.
    sensitivity : dict
        ``{"R": (33,), "G": (33,), "B": (33,)}``, relative units (peak about 1).

    Examples
    --------
    >>> wl, s = camera_sensitivity("nikon d90")
    >>> wl[0], wl[-1], sorted(s)
    (np.float64(400.0), np.float64(720.0), ['B', 'G', 'R'])
    """
    wl, cams = _camspec()
    by_lower = {k.lower(): k for k in cams}
    key = by_lower.get(str(label).strip().lower())
    if key is None:
        raise ConfigError(f"unknown camera {label!r} (one of {sorted(cams)})", key="camera")
    return wl.copy(), {c: v.copy() for c, v in cams[key].items()}


def light_spectrum(
    light: str | tuple[ArrayLike, ArrayLike] | None, wavelengths_nm: ArrayLike
) -> NDArray[np.float64]:
    """A light's relative spectral power on ``wavelengths_nm``.

    Parameters
    ----------
    light : None, "equal-energy" or (wavelengths_nm, power)
        None or "equal-energy": flat spectrum (CIE illuminant E). A pair of arrays:
        tabulated relative spectral power (>= 0), linearly interpolated; it must cover
        ``wavelengths_nm`` (no extrapolation).
    wavelengths_nm : (K,) array_like

    Returns
    -------
    (K,) ndarray
    """
    wl = np.asarray(wavelengths_nm, dtype=np.float64)
    if light is None or (isinstance(light, str) and light.lower() == EQUAL_ENERGY):
        return np.ones_like(wl)
    if isinstance(light, str):
        raise ConfigError(
            f"unknown light spectrum {light!r} (use {EQUAL_ENERGY!r} or a "
            "(wavelengths_nm, power) pair)",
            key="light",
        )
    try:
        lw = np.asarray(light[0], dtype=np.float64)
        lp = np.asarray(light[1], dtype=np.float64)
    except (TypeError, ValueError, IndexError) as e:
        raise ConfigError(
            f"must be a (wavelengths_nm, power) pair, got {light!r}", key="light"
        ) from e
    if lw.ndim != 1 or lw.shape != lp.shape or lw.size < 2 or np.any(np.diff(lw) <= 0):
        raise ConfigError(
            "must be two equal-length 1-D arrays with increasing wavelengths", key="light"
        )
    if not (np.all(np.isfinite(lp)) and np.all(lp >= 0)):
        raise ConfigError(f"power must be finite and >= 0, got {lp.tolist()}", key="light")
    if wl.min() < lw[0] or wl.max() > lw[-1]:
        raise ConfigError(
            f"spectrum covers {lw[0]:g}-{lw[-1]:g} nm but {wl.min():g}-{wl.max():g} nm is needed",
            key="light",
        )
    return np.interp(wl, lw, lp)


def band_weights(
    channels: Sequence[str] = ("R", "G", "B"),
    *,
    camera: str | Mapping[str, tuple[ArrayLike, ArrayLike]] | None = None,
    light: str | tuple[ArrayLike, ArrayLike] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], str]:
    """Band weights w_k(lambda) = S_k E / sum(S_k E) on the camera's wavelength grid.

    Parameters
    ----------
    channels : sequence of str
        Channel names of the camera ("R", "G", "B"), in output order.
    camera : str or mapping, optional
        A label of :func:`camera_names` (default :data:`DEFAULT_CAMERA`), or
        ``{channel: (wavelengths_nm, sensitivity)}`` with one shared wavelength grid.
    light : see :func:`light_spectrum`

    Returns
    -------
    wavelengths_nm : (K,) ndarray
    weights : (C, K) ndarray
        Non-negative, each row sums to 1 (uniform grid: a sum is the integral).
    camera_label : str
    """
    if camera is None or isinstance(camera, str):
        label = DEFAULT_CAMERA if camera is None else camera
        wl, sens = camera_sensitivity(label)
        label = next(k for k in camera_names() if k.lower() == str(label).strip().lower())
    else:
        label = "custom"
        sens = {}
        wl = np.empty(0)
        for i, (ch, (w, s)) in enumerate(camera.items()):
            w = np.asarray(w, dtype=np.float64)
            if i == 0:
                wl = w
            elif w.shape != wl.shape or not np.allclose(w, wl):
                raise ConfigError("all channels must share one wavelength grid", key="camera")
            sens[ch] = np.asarray(s, dtype=np.float64)
            if sens[ch].shape != wl.shape or np.any(~np.isfinite(sens[ch])) or np.any(sens[ch] < 0):
                raise ConfigError(
                    f"sensitivity of {ch!r} must be finite, >= 0 and match its wavelengths",
                    key="camera",
                )
        if wl.size > 2 and not np.allclose(np.diff(wl), wl[1] - wl[0]):
            raise ConfigError("wavelength grid must be uniform", key="camera")
    e = light_spectrum(light, wl)
    rows = []
    for ch in channels:
        if ch not in sens:
            raise ConfigError(
                f"camera {label!r} has no channel {ch!r} (has {sorted(sens)})", key="channels"
            )
        w = sens[ch] * e
        total = w.sum()
        if not total > 0:
            raise ConfigError(f"channel {ch!r} has zero weight under this light", key="light")
        rows.append(w / total)
    return wl, np.array(rows), label


@dataclass(frozen=True)
class EffectiveIOP:
    """Band-effective inherent optical properties and how they were formed.

    Attributes
    ----------
    channels : tuple of str
    absorption, scattering : (C,) ndarray
        a_eff, b_eff [1/m].
    missing_weight : (C,) ndarray
        Fraction of each band's weight dropped because a, b are unknown there (withheld
        rows or outside the table); the rest was renormalised to 1.
    withheld_weight : (C,) ndarray
        The part of ``missing_weight`` due to withheld (defective) rows.
    partial : bool
        True where any band lost weight to withheld rows or lost more than
        :data:`PARTIAL_THRESHOLD` in all.
    path_length_m : float
        Reference path length d_ref [m].
    camera, light : str
        What weighted the bands.
    """

    channels: tuple[str, ...]
    absorption: NDArray[np.float64]
    scattering: NDArray[np.float64]
    missing_weight: NDArray[np.float64]
    withheld_weight: NDArray[np.float64]
    partial: bool
    path_length_m: float
    camera: str
    light: str

    @property
    def extinction(self) -> NDArray[np.float64]:
        """c_eff = a_eff + b_eff [1/m]."""
        return self.absorption + self.scattering

    def as_dict(self) -> dict[str, Any]:
        return {
            "channels": list(self.channels),
            "absorption": self.absorption.tolist(),
            "scattering": self.scattering.tolist(),
            "missing_weight": self.missing_weight.tolist(),
            "partial": self.partial,
            "path_length_m": self.path_length_m,
            "camera": self.camera,
            "light": self.light,
        }


def effective_coefficients(
    weights: ArrayLike,
    absorption: ArrayLike,
    scattering: ArrayLike,
    *,
    path_length_m: float = DEFAULT_PATH_LENGTH_M,
    withheld: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Effective a, b per band from spectral a, b (see the module docstring).

    Parameters
    ----------
    weights : (C, K) array_like
        Band weights on the wavelength grid (rows sum to 1).
    absorption, scattering : (K,) array_like
        Spectral a, b [1/m]; NaN where unknown (dropped, the weights renormalised).
    path_length_m : float
        Reference path length d_ref >= 0 [m].
    withheld : (K,) bool array_like, optional
        Where the unknown values are withheld defects (for ``withheld_weight``).

    Returns
    -------
    a_eff, b_eff : (C,) ndarray
    missing_weight, withheld_weight : (C,) ndarray

    Notes
    -----
    With w~ the renormalised weights over known wavelengths and v = w~ e^{-c d}::

        c_eff = -ln(sum w~ e^{-c d}) / d   (d > 0),   sum w~ c   (d = 0)
        b_eff = c_eff sum(v b) / sum(v c),  a_eff = c_eff - b_eff

    Examples
    --------
    >>> a, b, _, _ = effective_coefficients([[0.5, 0.5]], [0.1, 0.3], [0.0, 0.0],
    ...                                     path_length_m=0.0)
    >>> a.tolist(), b.tolist()
    ([0.2], [0.0])
    """
    w = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    a = np.asarray(absorption, dtype=np.float64)
    b = np.asarray(scattering, dtype=np.float64)
    d = float(path_length_m)
    if not np.isfinite(d) or d < 0:
        raise ConfigError(f"must be finite and >= 0, got {path_length_m}", key="path_length_m")
    if a.shape != b.shape or a.shape != w.shape[1:]:
        raise ConfigError(
            f"absorption {a.shape}, scattering {b.shape} and weights {w.shape} "
            "must share the wavelength axis"
        )
    known = np.isfinite(a) & np.isfinite(b)
    held = np.zeros_like(known) if withheld is None else np.asarray(withheld, dtype=bool)
    missing = w[:, ~known].sum(axis=1)
    missing_held = w[:, ~known & held].sum(axis=1)
    wk = w[:, known]
    if np.any(wk.sum(axis=1) <= 0):
        raise ConfigError("a band has no wavelength with known a and b")
    wk = wk / wk.sum(axis=1, keepdims=True)
    ak, bk = a[known], b[known]
    ck = ak + bk
    # shifted by min(c) so that long paths in turbid water cannot underflow
    c0 = float(ck.min())
    v = wk * np.exp(-(ck - c0) * d)
    c_eff = c0 - np.log(v.sum(axis=1)) / d if d > 0 else wk @ ck
    albedo = np.divide(v @ bk, v @ ck, out=np.zeros(len(v)), where=(v @ ck) > 0)
    b_eff = albedo * c_eff
    return c_eff - b_eff, b_eff, missing, missing_held
