"""Image-quality objectives of a rig over the field of view (higher is better).

Each objective takes the albedo-carrying signal of every pixel and channel and the
backscatter, in radiance [W m^-2 sr^-1], and the sensor model. The model is affine in
the albedo, L = S + B with S = Gamma rho (model.md), so for a small albedo change the
Weber contrast is dL/L = (S/L) d rho/rho: S/L is the contrast transmittance.

==============  ================================================================
contrast        mean over the field of S / (S + B), the contrast transmittance,
                counted 0 where the signal is unusable
snr             10th percentile over the field of S_DN / sigma_DN (sensor model:
                shot, read, quantisation noise); saturated pixels count 0
uniformity      1 - std / mean of the gain S / rho over the field (1 = even light),
                the gain counted 0 where the signal is unusable
restorability   10th percentile of the unblurred signal (direct + illumination
                scatter: what carries detail a restoration can recover) over the
                noise; saturated pixels count 0
==============  ================================================================

The percentiles make the SNR objectives care about the worst-lit tenth of the view, not
just its centre. Contrast and uniformity are ratios that a dark image would maximise
(lights aimed out of the view leave little signal but even less backscatter), so a pixel
only counts where its signal is usable: SNR >= 3 with the rig's sensor model, else a
signal of at least 1 % of the starting rig's mean (:data:`USABLE_FRACTION`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError
from uwlab.sensor import SensorParams, dn_variance, expected_electrons

#: percentile of the field the SNR objectives report
FIELD_PERCENTILE = 10.0
#: SNR below which a pixel's signal counts as unusable (Rose's criterion, as in
#: :data:`uwlab.design.visibility.SNR_THRESHOLD`)
USABLE_SNR = 3.0
#: without a sensor model: the floor is this fraction of the starting rig's mean signal
USABLE_FRACTION = 0.01


@dataclass
class Signals:
    """Per-pixel signals over the field of view, (M, C) for the M pixels that see a surface.

    ``signal``: albedo-carrying radiance S = Gamma rho; ``detail``: its unblurred part
    (direct + illumination scatter); ``backscatter``: B; ``albedo``: rho.
    """

    signal: NDArray[np.float64]
    detail: NDArray[np.float64]
    backscatter: NDArray[np.float64]
    albedo: NDArray[np.float64]
    #: radiance [W m^-2 sr^-1] below which a pixel's signal is unusable, for a rig
    #: without a sensor model (with one, the SNR threshold decides)
    floor: float = 0.0


def _sensor(sensor: SensorParams | None, name: str) -> SensorParams:
    if sensor is None:
        raise InputError(f"objective {name!r} needs the rig's [sensor] (its noise model)")
    return dataclasses.replace(sensor, bayer=None, flat=None)


def _snr(
    s: NDArray[np.float64], total: NDArray[np.float64], sensor: SensorParams
) -> NDArray[np.float64]:
    """Mean DN of the signal ``s`` on top of ``total - s`` over the DN noise of ``total``;
    0 where ``total`` saturates. Float64 means from the expected electrons."""
    lt = total[None]
    e = expected_electrons(lt, sensor)[0]
    e_b = expected_electrons((total - s)[None], sensor)[0]
    var = dn_variance(lt, sensor).astype(np.float64)[0]
    snr = sensor.gain_e * (e - e_b) / np.sqrt(np.maximum(var, 1e-30))
    saturated = sensor.black_level + sensor.gain_e * e >= sensor.white_level
    out: NDArray[np.float64] = np.where(saturated, 0.0, snr)
    return out


def usable(sig: Signals, sensor: SensorParams | None) -> NDArray[np.bool_]:
    """(M,) pixels whose signal can be used: SNR >= :data:`USABLE_SNR` (channel mean) with
    a sensor model, else a mean signal at or above ``sig.floor``."""
    if sensor is not None:
        sp = dataclasses.replace(sensor, bayer=None, flat=None)
        ok: NDArray[np.bool_] = (
            _snr(sig.signal, sig.signal + sig.backscatter, sp).mean(axis=1) >= USABLE_SNR
        )
        return ok
    return np.asarray(sig.signal.mean(axis=1) >= sig.floor) & (sig.signal.mean(axis=1) > 0)


def contrast(sig: Signals, sensor: SensorParams | None = None) -> float:
    total = sig.signal + sig.backscatter
    ratio = np.divide(sig.signal, total, out=np.zeros_like(total), where=total > 0)
    return float(np.mean(np.where(usable(sig, sensor), ratio.mean(axis=1), 0.0)))


def snr(sig: Signals, sensor: SensorParams | None = None) -> float:
    sp = _sensor(sensor, "snr")
    s = _snr(sig.signal, sig.signal + sig.backscatter, sp)
    return float(np.percentile(s.mean(axis=1), FIELD_PERCENTILE))


def uniformity(sig: Signals, sensor: SensorParams | None = None) -> float:
    gain = np.divide(sig.signal, sig.albedo, out=np.zeros_like(sig.signal), where=sig.albedo > 0)
    gain = np.where(usable(sig, sensor)[:, None], gain, 0.0)
    mean = gain.mean(axis=0)
    cv = np.divide(gain.std(axis=0), mean, out=np.ones_like(mean), where=mean > 0)
    return float(1.0 - np.mean(cv))


def restorability(sig: Signals, sensor: SensorParams | None = None) -> float:
    sp = _sensor(sensor, "restorability")
    s = _snr(sig.detail, sig.signal + sig.backscatter, sp)
    return float(np.percentile(s.mean(axis=1), FIELD_PERCENTILE))


#: objective name -> function(Signals, sensor) -> float (higher is better)
OBJECTIVES: dict[str, Callable[[Signals, SensorParams | None], float]] = {
    "contrast": contrast,
    "snr": snr,
    "uniformity": uniformity,
    "restorability": restorability,
}


def signals_from(
    components: dict[str, NDArray[np.float32]],
    albedo: NDArray[np.float64],
    valid: NDArray[np.bool_],
    signal: NDArray[np.float64],
    back: NDArray[np.float64],
) -> Signals:
    """:class:`Signals` on the ``valid`` pixels of a full render: ``signal`` and ``back``
    (H, W, C) are its albedo-carrying and albedo-independent parts
    (:func:`uwlab.design.models.split_affine`); the unblurred detail is direct +
    illumination scatter."""
    detail = np.asarray(components["direct"], dtype=np.float64)[valid]
    if "illumination_scatter" in components:
        detail = detail + np.asarray(components["illumination_scatter"], dtype=np.float64)[valid]
    return Signals(signal[valid], detail, back[valid], albedo[valid])


def evaluate(name: str, sig: Signals, sensor: SensorParams | None) -> float:
    """The objective ``name`` (:data:`OBJECTIVES`) of ``sig``."""
    if name not in OBJECTIVES:
        raise InputError(f"unknown objective {name!r}; choose from {', '.join(OBJECTIVES)}")
    return OBJECTIVES[name](sig, sensor)
