"""Waters at the edges of a fitted water's posterior, for ranges given as intervals.

A fitted water.toml (``uwlab calibrate water``) carries a ``[posterior]`` table with each
parameter's median and 16th / 84th percentiles (formats.md). The visibility range falls
with the extinction c, so the range's 68 % interval is bracketed by the "clear" water (c
at its 16th percentile in every channel) and the "turbid" one (c at its 84th), with the
single-scattering albedo w and the phase function at their medians. This brackets the
interval when c dominates the range (it does: the range is a few optical depths); it
is not a full propagation of the correlated posterior.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from uwlab.errors import ConfigError
from uwlab.optics import Water

_LO = ("p16", "q16")
_HI = ("p84", "q84")


def _q(entry: Any, names: tuple[str, ...], key: str) -> float:
    if not isinstance(entry, Mapping):
        raise ConfigError("must be a table with median, p16 and p84", key=f"posterior.{key}")
    for n in names:
        if n in entry:
            return float(np.asarray(entry[n], dtype=float))
    raise ConfigError(f"needs one of {list(names)}", key=f"posterior.{key}")


def posterior_bracket(water: Water, posterior: Mapping[str, Any]) -> tuple[Water, Water]:
    """(clear, turbid): the water with c at its 16th and at its 84th percentile.

    Recognised entries per channel ``ch``: ``c_<ch>`` (with ``w_<ch>``, else the median
    water's w), or ``a_<ch>`` and ``b_<ch>`` (both moved to the percentile). Channels the
    posterior does not mention keep the median water's coefficients.

    Raises
    ------
    ConfigError
        The posterior names no extinction or coefficient of any channel.
    """
    a = {"lo": water.absorption.copy(), "hi": water.absorption.copy()}
    b = {"lo": water.scattering.copy(), "hi": water.scattering.copy()}
    found = False
    for i, ch in enumerate(water.channels):
        if f"c_{ch}" in posterior:
            key = f"c_{ch}"
            w = float(water.albedo[i])
            if f"w_{ch}" in posterior and isinstance(posterior[f"w_{ch}"], Mapping):
                w = float(posterior[f"w_{ch}"].get("median", w))
            for side, names in (("lo", _LO), ("hi", _HI)):
                c = max(_q(posterior[key], names, key), 0.0)
                a[side][i], b[side][i] = c * (1 - w), c * w
            found = True
        elif f"a_{ch}" in posterior and f"b_{ch}" in posterior:
            for side, names in (("lo", _LO), ("hi", _HI)):
                a[side][i] = max(_q(posterior[f"a_{ch}"], names, f"a_{ch}"), 0.0)
                b[side][i] = max(_q(posterior[f"b_{ch}"], names, f"b_{ch}"), 0.0)
            found = True
    if not found:
        raise ConfigError(
            "names no c_<channel> or a_<channel>/b_<channel> entry "
            f"for the channels {list(water.channels)}",
            key="posterior",
        )
    clear = dataclasses.replace(water, absorption=a["lo"], scattering=b["lo"])
    turbid = dataclasses.replace(water, absorption=a["hi"], scattering=b["hi"])
    return clear, turbid
