"""Albedo uncertainty from the water posterior: restore with N posterior draws.

A fitted water.toml (``uwlab calibrate water``) carries a ``[posterior]`` table with, for
each fitted parameter, its median and 16th / 84th percentiles (formats.md). This module
reads the parameters it understands, draws N waters and restores the image once per
water; the per-pixel standard deviation of the N albedos is the uncertainty map.

Recognised posterior entries (each a table with ``median``, ``p16``, ``p84``; scalars
or per-channel lists)::

    absorption, scattering          per-channel lists
    absorption_<ch>, scattering_<ch>, a_<ch>, b_<ch>   one channel (name or index)
    c_<ch>, w_<ch>                  extinction and single-scattering albedo (the
                                    calibration's sampling coordinates; preferred over
                                    a_<ch>, b_<ch> when both pairs are present)
    g                               Henyey-Greenstein asymmetry (only for an HG water)

The percentile keys may also be spelled ``q16``/``q84``, ``p16``/``p84``,
``percentile_16``/``percentile_84``. Each parameter is drawn from a split normal with
the lower / upper half-widths median - p16 and p84 - median (independent parameters; the
chain file, when present, is not needed).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import ConfigError
from uwlab.optics.phase import HenyeyGreenstein
from uwlab.optics.water import Water

__all__ = ["posterior_parameters", "draw_waters", "albedo_std"]

_LO = ("p16", "q16", "percentile_16", "p16th")
_HI = ("p84", "q84", "percentile_84", "p84th")


def _pick(table: Mapping[str, Any], names: tuple[str, ...], key: str) -> Any:
    for n in names:
        if n in table:
            return table[n]
    raise ConfigError(f"needs one of {list(names)}", key=f"posterior.{key}")


def posterior_parameters(
    posterior: Mapping[str, Any], water: Water
) -> dict[tuple[str, int], tuple[float, float, float]]:
    """(parameter, channel) -> (median, p16, p84) for the entries this module uses.

    ``("g", -1)`` is the HG asymmetry. Unknown entries (diagnostics, chain path) are
    ignored.
    """
    out: dict[tuple[str, int], tuple[float, float, float]] = {}
    chans = list(water.channels)
    for key, val in posterior.items():
        if not isinstance(val, Mapping) or "median" not in val:
            continue
        med, lo, hi = val["median"], _pick(val, _LO, key), _pick(val, _HI, key)
        base, _, ch = key.partition("_")
        base = {"a": "absorption", "b": "scattering", "c": "extinction", "w": "ss_albedo"}.get(
            base, base
        )
        if key in ("absorption", "scattering"):
            trip = [np.atleast_1d(np.asarray(v, float)) for v in (med, lo, hi)]
            if any(t.size != water.n_channels for t in trip):
                raise ConfigError(f"must have {water.n_channels} values", key=f"posterior.{key}")
            for c in range(water.n_channels):
                out[(key, c)] = (float(trip[0][c]), float(trip[1][c]), float(trip[2][c]))
        elif base in ("absorption", "scattering", "extinction", "ss_albedo") and ch:
            idx = chans.index(ch) if ch in chans else (int(ch) if ch.isdigit() else -2)
            if not 0 <= idx < water.n_channels:
                raise ConfigError(
                    f"unknown channel {ch!r} (channels {chans})", key=f"posterior.{key}"
                )
            out[(base, idx)] = (float(med), float(lo), float(hi))
        elif key == "g":
            out[("g", -1)] = (float(med), float(lo), float(hi))
    return out


def draw_waters(
    water: Water,
    posterior: Mapping[str, Any],
    n: int,
    *,
    rng: int | np.random.Generator | None = None,
) -> list[Water]:
    """``n`` waters with parameters drawn from the posterior (split normals).

    Raises
    ------
    ConfigError
        The posterior has no parameter this module understands.
    """
    params = posterior_parameters(posterior, water)
    if not params:
        raise ConfigError("no usable parameter (absorption/scattering/g)", key="posterior")
    gen = np.random.default_rng(rng)
    out = []
    for _ in range(int(n)):
        a = water.absorption.copy()
        b = water.scattering.copy()
        phase = water.phase
        drawn: dict[tuple[str, int], float] = {}
        for (name, c), (med, lo, hi) in params.items():
            z = gen.standard_normal()
            drawn[(name, c)] = med + z * ((med - lo) if z < 0 else (hi - med))
        for (name, c), v in drawn.items():
            if name == "absorption" and (("extinction", c) not in drawn):
                a[c] = max(v, 0.0)
            elif name == "scattering" and (("extinction", c) not in drawn):
                b[c] = max(v, 0.0)
            elif name == "extinction" and ("ss_albedo", c) in drawn:
                # the sampled coordinates of the calibration: c and w -> a, b
                w = float(np.clip(drawn[("ss_albedo", c)], 0.0, 1.0))
                a[c], b[c] = max(v, 0.0) * (1 - w), max(v, 0.0) * w
            elif name == "g" and isinstance(phase, HenyeyGreenstein):
                phase = HenyeyGreenstein(float(np.clip(v, -0.999, 0.999)))
        out.append(dataclasses.replace(water, absorption=a, scattering=b, phase=phase))
    return out


def albedo_std(
    restore_with: Callable[[Water], NDArray[np.floating]], waters: list[Water]
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Per-pixel mean and standard deviation of the albedos restored with each water.

    Parameters
    ----------
    restore_with : callable
        water -> albedo (H, W, C) (builds the operator and restores).
    waters : list of Water

    Returns
    -------
    mean, std : (H, W, C) float32
        NaN where any draw is NaN (no surface / saturated).
    """
    if len(waters) < 2:
        raise ConfigError(f"needs >= 2 draws, got {len(waters)}", key="draws")
    n = 0
    mean: NDArray[np.float64] | None = None
    m2: NDArray[np.float64] | None = None
    for w in waters:
        x = np.asarray(restore_with(w), np.float64)
        n += 1
        if mean is None or m2 is None:
            mean, m2 = x.copy(), np.zeros_like(x)
            continue
        d = x - mean
        mean += d / n
        m2 += d * (x - mean)
    assert mean is not None and m2 is not None
    return mean.astype(np.float32), np.sqrt(m2 / (n - 1)).astype(np.float32)
