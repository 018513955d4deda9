"""Parameters of the water fit: names, priors, bounds and the sampling transform.

Parameters (names used in files and ``--fix``): ``c_<ch>`` extinction [1/m], ``w_<ch>``
single-scattering albedo, ``g`` (HG) or ``B`` (Fournier-Forand backscatter fraction),
``k_<ch>`` [electrons per (W m^-2 sr^-1 s)], ``light_scale``. ``a = c (1 - w)``,
``b = c w`` are derived. The sampling coordinates are log c, w, atanh g | log B, log k and
log light_scale; the priors are uniform in them, inside :data:`PRIOR_BOUNDS`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import CalibrationError, InputError
from uwlab.optics.phase import FournierForand, HenyeyGreenstein, PhaseFunction

#: phase-function families the fit supports, with the range of their parameter
PHASE_RANGES: dict[str, tuple[float, float]] = {
    "hg": (0.30, 0.98),  # Henyey-Greenstein g
    "ff": (0.003, 0.08),  # Fournier-Forand backscatter fraction B (mu = Petzold's 3.5835)
}


def phase_of(kind: str, value: float) -> PhaseFunction:
    """The phase function of family ``kind`` ("hg" or "ff") at parameter ``value``."""
    if kind == "hg":
        return HenyeyGreenstein(float(value))
    if kind == "ff":
        return FournierForand.from_backscatter_fraction(float(value))
    raise CalibrationError(f"phase family must be 'hg' or 'ff', got {kind!r}")


def phase_to_x(kind: str, value: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Interpolation coordinate of the phase parameter: atanh(g) for HG, log(B) for FF."""
    v = np.asarray(value, dtype=np.float64)
    return np.arctanh(v) if kind == "hg" else np.log(v)


def x_to_phase(kind: str, x: NDArray[np.float64] | float) -> NDArray[np.float64]:
    v = np.asarray(x, dtype=np.float64)
    return np.tanh(v) if kind == "hg" else np.exp(v)


#: prior bounds (uniform in the sampling coordinate: log c, w, atanh g | log B, log k,
#: log light_scale). c: the Jerlov effective RGB range (0.03 .. 4.7 1/m, types I .. 9C),
#: widened; w: Jerlov types span 0.007 .. 0.87.
PRIOR_BOUNDS: dict[str, tuple[float, float]] = {
    "c": (0.02, 6.0),
    "w": (0.002, 0.99),
    "g": PHASE_RANGES["hg"],
    "B": PHASE_RANGES["ff"],
    "k_factor": (0.01, 100.0),  # k / k_rig
    "light_scale": (0.1, 10.0),
}


@dataclass
class ParameterSpace:
    """Names, fixed values and the sampling transform of the fit parameters."""

    channels: tuple[str, ...]
    phase: str
    k_ref: NDArray[np.float64]  # (C,) reference k (rig) for the k prior
    fixed: dict[str, float] = field(default_factory=dict)

    @property
    def phase_name(self) -> str:
        return "g" if self.phase == "hg" else "B"

    @property
    def all_names(self) -> list[str]:
        ch = self.channels
        return (
            [f"c_{c}" for c in ch]
            + [f"w_{c}" for c in ch]
            + [self.phase_name]
            + [f"k_{c}" for c in ch]
            + ["light_scale"]
        )

    @property
    def free(self) -> list[str]:
        return [n for n in self.all_names if n not in self.fixed]

    def bounds(self, name: str) -> tuple[float, float]:
        """Bounds of the sampling coordinate of parameter ``name``."""
        kind = name.split("_")[0] if name != "light_scale" else "light_scale"
        if kind == "c":
            lo, hi = PRIOR_BOUNDS["c"]
            return math.log(lo), math.log(hi)
        if kind == "w":
            return PRIOR_BOUNDS["w"]
        if kind in ("g", "B"):
            lo, hi = PRIOR_BOUNDS[kind]
            return float(phase_to_x(self.phase, lo)), float(phase_to_x(self.phase, hi))
        if kind == "k":
            ref = float(self.k_ref[self.channels.index(name[2:])])
            lo, hi = PRIOR_BOUNDS["k_factor"]
            return math.log(ref * lo), math.log(ref * hi)
        lo, hi = PRIOR_BOUNDS["light_scale"]
        return math.log(lo), math.log(hi)

    def to_coord(self, name: str, value: float) -> float:
        kind = name.split("_")[0] if name != "light_scale" else "light_scale"
        if kind in ("c", "k", "light_scale"):
            return math.log(value)
        if kind in ("g", "B"):
            return float(phase_to_x(self.phase, value))
        return float(value)

    def from_coord(self, name: str, x: NDArray[np.float64]) -> NDArray[np.float64]:
        kind = name.split("_")[0] if name != "light_scale" else "light_scale"
        if kind in ("c", "k", "light_scale"):
            return np.exp(x)
        if kind in ("g", "B"):
            return x_to_phase(self.phase, x)
        return np.asarray(x, np.float64)

    def unpack(self, theta: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        """Physical values (W,) of every parameter for sampling coordinates (W, n_free)."""
        theta = np.atleast_2d(theta)
        out: dict[str, NDArray[np.float64]] = {}
        free = self.free
        for name in self.all_names:
            if name in self.fixed:
                out[name] = np.full(theta.shape[0], self.fixed[name])
            else:
                out[name] = self.from_coord(name, theta[:, free.index(name)])
        return out


def parse_fix(
    items: Sequence[str], channels: Sequence[str], phase: str, k_rig: NDArray[np.float64] | None
) -> dict[str, float]:
    """``--fix`` values: ``name=value`` with name a parameter (``c_R``, ``g``, ...) or a
    per-channel family (``c``, ``w``, ``k``) given one value or one per channel
    (comma-separated); ``k=rig`` takes the rig's k."""
    out: dict[str, float] = {}
    pname = "g" if phase == "hg" else "B"
    for item in items:
        if "=" not in item:
            raise InputError(f"--fix {item!r}: expected name=value")
        name, _, val = item.partition("=")
        name = name.strip()
        val = val.strip()
        if name in ("c", "w", "k"):
            if name == "k" and val == "rig":
                if k_rig is None:
                    raise InputError("--fix k=rig: the rig has no [sensor] k")
                vals = [float(v) for v in k_rig]
            else:
                try:
                    vals = [float(v) for v in val.split(",")]
                except ValueError:
                    raise InputError(f"--fix {item!r}: not a number") from None
            if len(vals) == 1:
                vals = vals * len(channels)
            if len(vals) != len(channels):
                raise InputError(f"--fix {item!r}: give 1 or {len(channels)} values")
            for ch, v in zip(channels, vals, strict=True):
                out[f"{name}_{ch}"] = v
            continue
        valid = {f"{f}_{c}" for f in ("c", "w", "k") for c in channels} | {pname, "light_scale"}
        if name not in valid:
            raise InputError(
                f"--fix {item!r}: unknown parameter (one of {', '.join(sorted(valid))}, c, w, k)"
            )
        try:
            out[name] = float(val)
        except ValueError:
            raise InputError(f"--fix {item!r}: not a number") from None
    for name, v in out.items():
        if not math.isfinite(v):
            raise InputError(f"--fix {name}={v}: must be finite")
        if name.startswith(("c_", "k_")) or name == "light_scale":
            if v <= 0:
                raise InputError(f"--fix {name}={v}: must be > 0")
        if name.startswith("w_") and not 0 <= v < 1:
            raise InputError(f"--fix {name}={v}: must be in [0, 1)")
        if name in ("g", "B"):
            lo, hi = PHASE_RANGES[phase]
            if not lo <= v <= hi:
                raise InputError(f"--fix {name}={v}: the fit supports [{lo}, {hi}]")
    return out


def fixed_values(
    fixed: Mapping[str, float] | None, channels: Sequence[str], free_light_scale: bool
) -> dict[str, float]:
    """The fixed parameters of a fit: ``fixed`` plus ``light_scale = 1`` unless it is free.

    k and the light scale are degenerate: a free light scale needs every ``k_<ch>`` fixed.
    """
    fixed_d = dict(fixed or {})
    k_fixed = all(f"k_{c}" in fixed_d for c in channels)
    if free_light_scale:
        if not k_fixed:
            raise CalibrationError(
                "k and light_scale are degenerate: fix k (all channels) to free light_scale"
            )
        fixed_d.pop("light_scale", None)
    else:
        fixed_d.setdefault("light_scale", 1.0)
    return fixed_d
