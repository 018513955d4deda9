"""Jerlov water types I, IA, IB, II, III, 1C, 3C, 5C, 7C, 9C (Solonenko & Mobley 2015).

Spectral absorption a and scattering b [1/m] at 300, 310, 350, 375, ..., 700 nm from
Tables 4-8 of Solonenko & Mobley (2015), Appl. Opt. 54(17):5392,
doi:10.1364/AO.54.005392 (``uwlab/data/jerlov_solonenko_mobley_2015.csv``).

Withheld rows: the published tables repeat other rows for 3C at 675 and 700 nm and for
5C at 600-700 nm. Those values are withheld: :func:`jerlov_spectral` returns NaN there
with the flag text; :func:`jerlov_at` returns NaN at any wavelength whose interpolation
needs a withheld row (or lies outside 300-700 nm); :func:`water_from_preset` with
spectral bands raises :class:`~uwlab.errors.ConfigError` naming such a wavelength; the
RGB "effective" values drop the affected wavelengths from the band, renormalise the
weights and mark the result ``partial`` with a :class:`PartialBandWarning`.
"""

from __future__ import annotations

import csv
import warnings
from collections.abc import Mapping, Sequence
from functools import lru_cache
from importlib import resources

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.errors import ConfigError
from uwlab.optics.phase import FF_PETZOLD_MU, FF_PETZOLD_N, FournierForand, PhaseFunction
from uwlab.optics.spectral import (
    DEFAULT_PATH_LENGTH_M,
    EQUAL_ENERGY,
    PARTIAL_THRESHOLD,
    EffectiveIOP,
    PartialBandWarning,
    band_weights,
    effective_coefficients,
)
from uwlab.optics.water import Water

#: the Jerlov types, in order of turbidity (oceanic I..III, coastal 1C..9C)
JERLOV_TYPES: tuple[str, ...] = ("I", "IA", "IB", "II", "III", "1C", "3C", "5C", "7C", "9C")
PRESET_PREFIX = "jerlov-"

__all__ = [
    "JERLOV_TYPES",
    "PartialBandWarning",
    "default_preset_phase",
    "jerlov_at",
    "jerlov_effective",
    "jerlov_spectral",
    "preset_names",
    "water_from_preset",
]


@lru_cache(maxsize=1)
def _table() -> dict[
    str, tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], tuple[str, ...]]
]:
    text = resources.files("uwlab").joinpath("data", "jerlov_solonenko_mobley_2015.csv")
    lines = [ln for ln in text.read_text().splitlines() if ln and not ln.startswith("#")]
    rows: dict[str, list[tuple[float, float, float, str]]] = {}
    for r in csv.DictReader(lines):
        a = float(r["a_per_m"]) if r["a_per_m"] else np.nan
        b = float(r["b_per_m"]) if r["b_per_m"] else np.nan
        rows.setdefault(r["water_type"], []).append(
            (float(r["wavelength_nm"]), a, b, r["flag"].strip())
        )
    out = {}
    for t, rr in rows.items():
        arr = np.array([x[:3] for x in rr], dtype=np.float64)
        out[t] = (arr[:, 0], arr[:, 1], arr[:, 2], tuple(x[3] for x in rr))
    return out


def _canonical(water_type: str) -> str:
    name = str(water_type).strip()
    if name.lower().startswith(PRESET_PREFIX):
        name = name[len(PRESET_PREFIX) :]
    up = name.upper()
    if up not in JERLOV_TYPES:
        raise ConfigError(
            f"unknown Jerlov type {water_type!r} (one of "
            f"{[PRESET_PREFIX + t for t in JERLOV_TYPES]})",
            key="preset",
        )
    return up


def preset_names() -> list[str]:
    """The preset names water.toml accepts: ``jerlov-I`` ... ``jerlov-9C``."""
    return [PRESET_PREFIX + t for t in JERLOV_TYPES]


def jerlov_spectral(
    water_type: str,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], tuple[str, ...]]:
    """Tabulated spectral a and b of a Jerlov type.

    Parameters
    ----------
    water_type : str
        "I", "IA", "IB", "II", "III", "1C", "3C", "5C", "7C", "9C" (case-insensitive,
        optional prefix "jerlov-").

    Returns
    -------
    wavelengths_nm : (17,) ndarray
        300, 310, 350, 375, ..., 700 nm.
    a, b : (17,) ndarray
        Absorption and scattering [1/m]; NaN at withheld rows.
    flags : tuple of 17 str
        "" for a published value, else why it is withheld.

    Examples
    --------
    >>> wl, a, b, flags = jerlov_spectral("jerlov-5C")
    >>> float(a[wl == 500][0]), bool(np.isnan(a[wl == 650][0])), flags[-1][:9]
    (0.151, True, 'published')
    """
    wl, a, b, flags = _table()[_canonical(water_type)]
    return wl.copy(), a.copy(), b.copy(), flags


def jerlov_at(
    water_type: str, wavelengths_nm: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """a, b of a Jerlov type at arbitrary wavelengths (linear interpolation).

    Parameters
    ----------
    water_type : str
    wavelengths_nm : (K,) array_like

    Returns
    -------
    a, b : (K,) ndarray
        [1/m]; NaN where unknown: outside 300-700 nm, or where the interpolation would
        use a withheld row (a wavelength exactly on a published row is always known).
    withheld : (K,) bool ndarray
        True where the NaN is due to a withheld row.
    """
    wl, a, b, _ = _table()[_canonical(water_type)]
    x = np.atleast_1d(np.asarray(wavelengths_nm, dtype=np.float64))
    out_a = np.full(x.shape, np.nan)
    out_b = np.full(x.shape, np.nan)
    held = np.zeros(x.shape, dtype=bool)
    inside = (x >= wl[0]) & (x <= wl[-1]) & np.isfinite(x)
    i = np.clip(np.searchsorted(wl, x, side="right") - 1, 0, wl.size - 2)
    exact = inside & (x == wl[i])
    exact_hi = inside & (x == wl[i + 1])
    f = np.where(inside, (x - wl[i]) / (wl[i + 1] - wl[i]), 0.0)
    lin_a = (1.0 - f) * a[i] + f * a[i + 1]
    lin_b = (1.0 - f) * b[i] + f * b[i + 1]
    lin_a = np.where(exact, a[i], np.where(exact_hi, a[i + 1], lin_a))
    lin_b = np.where(exact, b[i], np.where(exact_hi, b[i + 1], lin_b))
    out_a[inside] = lin_a[inside]
    out_b[inside] = lin_b[inside]
    held = inside & ~(np.isfinite(out_a) & np.isfinite(out_b))
    return out_a, out_b, held


def default_preset_phase() -> PhaseFunction:
    """Phase function of the presets: Fournier-Forand n = 1.10, mu = 3.5835 (Petzold fit)."""
    return FournierForand(FF_PETZOLD_N, FF_PETZOLD_MU)


def _light_label(light: str | tuple[ArrayLike, ArrayLike] | None) -> str:
    if light is None:
        return EQUAL_ENERGY
    return light if isinstance(light, str) else "tabulated"


def jerlov_effective(
    water_type: str,
    *,
    channels: Sequence[str] = ("R", "G", "B"),
    camera: str | Mapping[str, tuple[ArrayLike, ArrayLike]] | None = None,
    light: str | tuple[ArrayLike, ArrayLike] | None = None,
    path_length_m: float = DEFAULT_PATH_LENGTH_M,
    warn: bool = True,
    _stacklevel: int = 2,
) -> EffectiveIOP:
    """Band-effective a, b of a Jerlov type for a camera and light.

    Parameters
    ----------
    water_type : str
        See :func:`jerlov_spectral`.
    channels : sequence of str
        Camera channels, default ("R", "G", "B").
    camera : str or mapping, optional
        Camera label (default :data:`~uwlab.optics.spectral.DEFAULT_CAMERA`) or custom
        sensitivities, see :func:`~uwlab.optics.spectral.band_weights`.
    light : None, "equal-energy" or (wavelengths_nm, power)
        Light spectrum; default equal-energy (flat).
    path_length_m : float
        Reference path length d_ref [m] (default 1 m); 0 gives band-weighted means.
    warn : bool
        Issue a :class:`PartialBandWarning` when the result is partial.

    Returns
    -------
    EffectiveIOP

    Notes
    -----
    The spectral a, b are interpolated linearly onto the camera grid (400-720 nm,
    10 nm) with :func:`jerlov_at`; unknown wavelengths (withheld rows, above 700 nm)
    are dropped and the band weights renormalised; see
    :func:`~uwlab.optics.spectral.effective_coefficients` for the formulas.

    Examples
    --------
    >>> e = jerlov_effective("II")
    >>> bool(e.extinction[0] > e.extinction[2]), e.partial
    (True, False)
    """
    name = _canonical(water_type)
    wl, w, label = band_weights(channels, camera=camera, light=light)
    a, b, held = jerlov_at(name, wl)
    a_eff, b_eff, missing, missing_held = effective_coefficients(
        w, a, b, path_length_m=path_length_m, withheld=held
    )
    partial = bool(np.any(missing_held > 0) or np.any(missing > PARTIAL_THRESHOLD))
    if partial and warn:
        lost = ", ".join(f"{c} {100 * m:.1f} %" for c, m in zip(channels, missing, strict=True))
        warnings.warn(
            f"jerlov-{name}: effective values are partial, band weight without published "
            f"a, b (withheld defective rows) was dropped and the rest renormalised: {lost}",
            PartialBandWarning,
            stacklevel=_stacklevel,
        )
    return EffectiveIOP(
        channels=tuple(channels),
        absorption=a_eff,
        scattering=b_eff,
        missing_weight=missing,
        withheld_weight=missing_held,
        partial=partial,
        path_length_m=float(path_length_m),
        camera=label,
        light=_light_label(light),
    )


def water_from_preset(
    name: str,
    *,
    channels: Sequence[str] = ("R", "G", "B"),
    wavelengths_nm: ArrayLike | None = None,
    camera: str | Mapping[str, tuple[ArrayLike, ArrayLike]] | None = None,
    light: str | tuple[ArrayLike, ArrayLike] | None = None,
    phase: PhaseFunction | None = None,
    path_length_m: float = DEFAULT_PATH_LENGTH_M,
) -> Water:
    """A :class:`Water` from a preset name such as ``"jerlov-II"``.

    Parameters
    ----------
    name : str
        ``"jerlov-<type>"`` (case-insensitive), see :func:`preset_names`.
    channels : sequence of str
        Camera channels for effective bands (ignored when ``wavelengths_nm`` is given).
    wavelengths_nm : (K,) array_like, optional
        Spectral bands instead: a, b at these wavelengths (linear interpolation of the
        table); channel names ``"<wavelength>nm"``.
    camera, light, path_length_m
        For effective bands, see :func:`jerlov_effective`.
    phase : PhaseFunction, optional
        Default :func:`default_preset_phase` (Fournier-Forand fit to Petzold).

    Returns
    -------
    Water

    Raises
    ------
    ConfigError
        Unknown preset (key ``preset``); a spectral wavelength outside 300-700 nm or
        needing a withheld row (key ``wavelengths_nm``).

    Examples
    --------
    >>> w = water_from_preset("jerlov-IB", wavelengths_nm=[450, 550])
    >>> w.channels, w.absorption.tolist()
    (('450nm', '550nm'), [0.0235, 0.0623])
    """
    if not str(name).strip().lower().startswith(PRESET_PREFIX):
        raise ConfigError(f"unknown preset {name!r} (one of {preset_names()})", key="preset")
    wtype = _canonical(name)
    phase = default_preset_phase() if phase is None else phase
    if wavelengths_nm is not None:
        wl = np.atleast_1d(np.asarray(wavelengths_nm, dtype=np.float64))
        if wl.ndim != 1 or wl.size == 0:
            raise ConfigError(
                f"must be a non-empty list, got {wavelengths_nm!r}", key="wavelengths_nm"
            )
        a, b, held = jerlov_at(wtype, wl)
        bad = ~(np.isfinite(a) & np.isfinite(b))
        if np.any(bad):
            x = float(wl[bad][0])
            why = (
                "needs a withheld (defective) row of the published table"
                if held[bad][0]
                else "is outside the table (300-700 nm)"
            )
            raise ConfigError(
                f"jerlov-{wtype} has no a, b at {x:g} nm: it {why}", key="wavelengths_nm"
            )
        return Water(
            absorption=a, scattering=b, phase=phase, channels=tuple(f"{x:g}nm" for x in wl)
        )
    eff = jerlov_effective(
        wtype,
        channels=channels,
        camera=camera,
        light=light,
        path_length_m=path_length_m,
        _stacklevel=3,
    )
    return Water(
        absorption=eff.absorption, scattering=eff.scattering, phase=phase, channels=eff.channels
    )
