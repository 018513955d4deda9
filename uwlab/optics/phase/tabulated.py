"""Phase functions from tables: a user table (:class:`Tabulated`) and Petzold's."""

from __future__ import annotations

from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwlab.errors import ConfigError
from uwlab.optics.phase.base import PhaseFunction, psi_from_mu

__all__ = ["PETZOLD_FORWARD_EXPONENT", "Petzold", "Tabulated"]

_INTERPOLATIONS = ("loglog", "linear")


class Tabulated(PhaseFunction):
    """A phase function from a user table, normalised on construction.

    Parameters
    ----------
    angles_deg : (K,) array_like
        Scattering angles [deg], strictly increasing, within [0, 180], K >= 2.
    values : (K,) array_like
        p (or beta, or any quantity proportional to p) at ``angles_deg``, >= 0 and
        not all 0; > 0 for ``interpolation="loglog"``. Scaled on construction so that
        2 pi int p sin psi dpsi = 1; the factor is :attr:`scale`.
    interpolation : {"loglog", "linear"}
        "loglog" (default): log p linear in log psi between knots (a power law per
        segment, the natural form for forward-peaked data); a segment starting at 0 deg is
        log p linear in psi. "linear": p linear in psi.
    forward_exponent : float, optional
        Below the first angle, p = p_0 (psi / psi_0)^forward_exponent (must be > -2).
        Default: p held constant at its first value. Above the last angle p is held at
        its last value.

    Raises
    ------
    ConfigError
        For a bad table; the key is ``phase.angles_deg``, ``phase.values`` or
        ``phase.interpolation``.
    """

    model = "tabulated"

    def __init__(
        self,
        angles_deg: ArrayLike,
        values: ArrayLike,
        *,
        interpolation: str = "loglog",
        forward_exponent: float | None = None,
    ):
        try:
            ang = np.asarray(angles_deg, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ConfigError(
                f"must be a list of numbers, got {angles_deg!r}", key="phase.angles_deg"
            ) from e
        try:
            val = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ConfigError(
                f"must be a list of numbers, got {values!r}", key="phase.values"
            ) from e
        if ang.ndim != 1 or ang.size < 2:
            raise ConfigError(
                f"must be a list of >= 2 angles, got {ang.tolist()}", key="phase.angles_deg"
            )
        if val.shape != ang.shape:
            raise ConfigError(
                f"must have as many entries as angles_deg ({ang.size}), got {val.size}",
                key="phase.values",
            )
        if not np.all(np.isfinite(ang)) or ang[0] < 0.0 or ang[-1] > 180.0:
            raise ConfigError(
                f"must be finite and within [0, 180], got {ang.tolist()}", key="phase.angles_deg"
            )
        if np.any(np.diff(ang) <= 0.0):
            raise ConfigError(
                f"must be strictly increasing, got {ang.tolist()}", key="phase.angles_deg"
            )
        if interpolation not in _INTERPOLATIONS:
            raise ConfigError(
                f"must be one of {_INTERPOLATIONS}, got {interpolation!r}",
                key="phase.interpolation",
            )
        if not np.all(np.isfinite(val)) or np.any(val < 0.0) or not np.any(val > 0.0):
            raise ConfigError(
                f"must be finite, >= 0 and not all 0, got {val.tolist()}", key="phase.values"
            )
        if interpolation == "loglog" and np.any(val <= 0.0):
            raise ConfigError(
                f"must be > 0 for interpolation 'loglog' (use 'linear'), got {val.tolist()}",
                key="phase.values",
            )
        if forward_exponent is not None:
            forward_exponent = float(forward_exponent)
            if not np.isfinite(forward_exponent) or forward_exponent <= -2.0:
                raise ConfigError(
                    f"must be > -2, got {forward_exponent}", key="phase.forward_exponent"
                )
        self.angles_deg = ang
        self.values = val
        self.interpolation = interpolation
        self.forward_exponent = forward_exponent
        self._psi = np.deg2rad(ang)
        self._scale = 1.0
        with np.errstate(divide="ignore"):
            self._log_psi = np.log(self._psi)
            self._log_val = np.log(val)
        total = self._moment(lambda m: np.ones_like(m))
        if not np.isfinite(total) or total <= 0.0:
            raise ConfigError(f"table integrates to {total}", key="phase.values")
        self._scale = 1.0 / total
        self.__dict__.pop("_quad", None)  # moments were cached with the unscaled table
        self.__dict__.pop("_forward_tail", None)

    @property
    def scale(self) -> float:
        """Factor applied to ``values`` so that the table is normalised."""
        return self._scale

    def params(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "angles_deg": self.angles_deg.tolist(),
            "values": self.values.tolist(),
        }
        if self.interpolation != "loglog":
            out["interpolation"] = self.interpolation
        return out

    def _breakpoints(self) -> NDArray[np.float64]:
        return self._psi

    def _interp(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        psi, val = self._psi, self.values
        x = np.clip(x, 0.0, np.pi)
        if self.interpolation == "linear":
            out = np.interp(x, psi, val)
        else:
            with np.errstate(divide="ignore"):
                lx = np.log(x)
            if psi[0] == 0.0:
                out = np.exp(np.interp(lx, self._log_psi[1:], self._log_val[1:]))
                first = x < psi[1]
                out[first] = np.exp(np.interp(x[first], psi[:2], self._log_val[:2]))
            else:
                out = np.exp(np.interp(lx, self._log_psi, self._log_val))
        if self.forward_exponent is not None and psi[0] > 0.0:
            below = x < psi[0]
            with np.errstate(divide="ignore"):
                out[below] = val[0] * (x[below] / psi[0]) ** self.forward_exponent
        return out * self._scale

    def __call__(self, mu: ArrayLike) -> NDArray[np.float64]:
        return self.at_angle(psi_from_mu(mu))

    def at_angle(self, psi: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(psi, dtype=np.float64)
        return self._interp(np.atleast_1d(x)).reshape(x.shape)


#: power-law index of the Petzold function below 0.1 deg (Mobley 1994)
PETZOLD_FORWARD_EXPONENT = -1.346


def _petzold_table() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    text = resources.files("uwlab").joinpath("data", "petzold_average_particle.txt").read_text()
    data = np.loadtxt(text.splitlines(), comments="#", dtype=np.float64)
    return data[:, 0], data[:, 1]


class Petzold(Tabulated):
    """Petzold's "average particle" phase function (Petzold 1972, tabulated by Mobley 1994).

    55 angles from 0.1 to 180 deg (``uwlab/data/petzold_average_particle.txt``),
    log p interpolated linearly in log psi, extended below 0.1 deg by the power law
    psi^-1.346 (the table ends at 180 deg). The table integrates to
    1 within 1e-3 with this interpolation; it is rescaled to exactly 1 (:attr:`scale`).
    Mean cosine about 0.924, backscatter fraction about 0.0183.
    """

    model = "petzold"

    def __init__(self) -> None:
        psi, p = _petzold_table()
        super().__init__(
            np.rad2deg(psi),
            p,
            interpolation="loglog",
            forward_exponent=PETZOLD_FORWARD_EXPONENT,
        )
        self.angles_deg = np.rad2deg(psi)

    def params(self) -> dict[str, Any]:
        return {}
