"""Visibility range of a target: contrast, SNR and resolvable detail against distance.

A target of albedo ``rho_t`` against a background ``rho_b`` (both per channel) faces the
camera at range D along one pixel's ray (default: the principal point). The model is
affine in the albedo, L = G(D) rho + B(D) (model.md, "Affine form"), so one render of a
uniform plane of albedo 1 at each range gives everything:

- G = direct + illumination scatter + blur and B = backscatter, at the ray's pixel, from
  :func:`uwlab.model.render` of a small window of the rig's camera around that pixel;
- contrast (Weber, of a target larger than the blur): C = (L_t - L_b) / L_b;
- SNR from the sensor model: (E[DN_t] - E[DN_b]) / sigma_b, with E[DN] and the DN variance
  (shot, read, quantisation noise) of :mod:`uwlab.sensor`, clipped at the white level;
- resolvable detail: the narrowest bar (half period of a bar chart of the same two
  albedos) whose Weber contrast still reaches the threshold, and no narrower than one
  pixel's footprint. The blur's modulation transfer at spatial frequency k on the target
  is the closed form of :func:`blur_mtf`; direct light and illumination scatter carry
  detail at every frequency (they are diagonal in the model).

The visibility range is the largest range at which both contrast and SNR reach their
thresholds (defaults :data:`CONTRAST_THRESHOLD`, :data:`SNR_THRESHOLD`); ``range_m`` is the
best channel's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import j0

from uwlab.design.models import check_orders, model_info, render_scene, split_affine
from uwlab.errors import InputError
from uwlab.optics import Water
from uwlab.scene import Camera, Plane, Rig, Scene
from uwlab.sensor import SensorParams, dn_variance, expected_electrons

#: Weber contrast below which a target is lost: the liminal contrast 0.02 of Koschmieder's
#: visibility theory (Koschmieder 1924; Middleton, *Vision through the Atmosphere*, 1952),
#: used for underwater sighting ranges by Duntley (1963, JOSA 53, 214).
CONTRAST_THRESHOLD = 0.02
#: SNR below which a target is not detected: Rose's criterion (Rose 1948, JOSA 38, 196)
#: puts detection at an SNR of about 3 to 5; 3 is the lower (detection) end.
SNR_THRESHOLD = 3.0
#: half size [px] of the window rendered around the target's pixel
PROBE_HALF = 4
#: side [m] of the probe plane (covers the blur's reach beyond the window)
PROBE_PLANE_M = 400.0

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class Target:
    """Target and background albedo (per channel), and an optional chart detail [m]."""

    albedo: NDArray[np.float64]
    background: NDArray[np.float64]
    detail_m: float | None = None
    name: str = "target"

    def __post_init__(self) -> None:
        for attr in ("albedo", "background"):
            v = np.atleast_1d(np.asarray(getattr(self, attr), dtype=np.float64))
            if v.ndim != 1 or not np.all(np.isfinite(v)) or np.any(v < 0) or np.any(v > 1):
                raise InputError(f"target {attr} must be albedos in [0, 1], got {v.tolist()}")
            object.__setattr__(self, attr, v)
        if np.any(self.background <= 0):
            raise InputError("target background albedo must be > 0 (Weber contrast)")
        if self.detail_m is not None and not self.detail_m > 0:
            raise InputError(f"target detail must be > 0 m, got {self.detail_m}")

    def per_channel(self, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        out = []
        for v in (self.albedo, self.background):
            if v.size not in (1, n):
                raise InputError(f"target albedo has {v.size} values, the water has {n}")
            out.append(np.broadcast_to(v, (n,)).astype(np.float64))
        return out[0], out[1]


@dataclass
class Visibility:
    """Contrast, SNR and detail against range, and the visibility range.

    Arrays are (N,) over ``distances`` [m] and (N, C) over distances and channels.
    ``range_m`` is (C,); NaN where the target is not visible at any range of the grid.
    """

    distances: NDArray[np.float64]
    channels: tuple[str, ...]
    gain: NDArray[np.float64]
    components: dict[str, NDArray[np.float64]]
    contrast: NDArray[np.float64]
    snr: NDArray[np.float64] | None
    detail_m: NDArray[np.float64]
    range_m: NDArray[np.float64]
    limited_by: list[str]
    extinction: NDArray[np.float64]
    thresholds: dict[str, float]
    model: dict[str, Any]
    target: Target
    pixel: tuple[float, float]
    notes: list[str] = field(default_factory=list)

    @property
    def best(self) -> int:
        """Channel with the longest range."""
        r = np.where(np.isfinite(self.range_m), self.range_m, -1.0)
        return int(np.argmax(r))

    @property
    def range_best_m(self) -> float:
        return float(self.range_m[self.best])

    def optical_depth(self) -> NDArray[np.float64]:
        """c * range per channel (camera to target)."""
        return self.extinction * self.range_m


def probe_camera(camera: Camera, pixel: tuple[float, float], half: int = PROBE_HALF) -> Camera:
    """A (2 half + 1)^2 window of ``camera`` centred on ``pixel`` (same intrinsics)."""
    u, v = pixel
    n = 2 * half + 1
    return Camera(n, n, camera.fx, camera.fy, camera.cx - u + half, camera.cy - v + half,
                  camera.dist)  # fmt: skip


def probe_scene(rig: Rig, water: Water, pixel: tuple[float, float], distance: float) -> Scene:
    """A uniform plane of albedo 1 across the ray of ``pixel`` at range ``distance``."""
    cam = probe_camera(rig.camera, pixel)
    ray = cam.rays_at(np.array([float(PROBE_HALF)]), np.array([float(PROBE_HALF)]))[0]
    ref = np.array([1.0, 0.0, 0.0]) if abs(ray[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(ref, ray)
    u /= np.linalg.norm(u)
    v = np.cross(ray, u)
    plane = Plane(
        ray * distance, u, v, (PROBE_PLANE_M, PROBE_PLANE_M),
        albedo=np.ones(water.n_channels), name="target",
    )  # fmt: skip
    return Scene(Rig(cam, list(rig.lights), rig.sensor), water, [plane])


def blur_mtf(water: Water, distance: float, k: ArrayLike, *, n_h: int = 48, n_theta: int = 400):
    """Blur of a sinusoidal plane relative to a uniform one, (K, C), on the axis.

    Parameters
    ----------
    water : Water
    distance : float
        Range D [m] of a fronto-parallel plane.
    k : (K,) array_like
        Spatial frequency on the plane [cycles/m].

    Returns
    -------
    mtf : (K, C) ndarray
        L_blur(k) / L_blur(0); 0 where the water does not scatter.

    Notes
    -----
    The single-scattering blur of a plane of radiance L0 cos(2 pi k x) at the central
    pixel (model.md, component 3, with h = D - t the height of the scattering point above
    the plane and theta the angle of the incoming light from the normal):

        L_blur(k) = L0 b int_0^D e^{-c (D - h)} int_0^{pi/2} 2 pi p(cos theta)
                    J0(2 pi k h tan theta) e^{-c h / cos theta} sin theta dtheta dh

    At k = 0 it is the uniform-plane check of model.md. The plane's radiance is taken as
    locally uniform apart from the pattern (the space-invariant approximation).

    Examples
    --------
    >>> import numpy as np
    >>> from uwlab.optics import Water, HenyeyGreenstein
    >>> w = Water([0.2], [0.3], HenyeyGreenstein(0.9), ("G",))
    >>> m = blur_mtf(w, 2.0, [0.0, 1.0, 10.0])  # cycles per metre on the plane
    >>> print(np.round(m[:, 0], 3))
    [1.    0.615 0.084]
    """
    kk = np.atleast_1d(np.asarray(k, dtype=np.float64))
    xg, wg = np.polynomial.legendre.leggauss(n_h)
    h = 0.5 * distance * (xg + 1.0)
    wh = 0.5 * distance * wg
    # theta nodes: geometric near the forward peak, trapezoid weights
    theta = np.geomspace(1e-6, np.pi / 2 - 1e-6, n_theta)
    wt = np.zeros_like(theta)
    dt = np.diff(theta)
    wt[:-1] += dt / 2
    wt[1:] += dt / 2
    mu = np.cos(theta)
    p = np.nan_to_num(water.phase(mu), nan=0.0, posinf=0.0)  # FF: finite for theta > 0
    x = 2 * np.pi * kk[:, None, None] * h[None, :, None] * np.tan(theta)[None, None, :]
    bess = j0(x)  # (K, Nh, Nt)
    out = np.zeros((kk.size, water.n_channels))
    for ch, c in enumerate(water.extinction):
        att = np.exp(-c * h[:, None] / mu[None, :]) * np.exp(-c * (distance - h))[:, None]
        kern = (2 * np.pi * p * np.sin(theta) * wt)[None, :] * att * wh[:, None]  # (Nh, Nt)
        vals = np.einsum("kht,ht->k", bess, kern)
        base = float(kern.sum())
        out[:, ch] = vals / base if base > 0 else 0.0
    return out


def default_distances(water: Water, n: int = 24) -> NDArray[np.float64]:
    """``n`` ranges, log-spaced from 0.1 m to 8 optical depths of the clearest channel
    (at most 100 m)."""
    c_min = float(np.min(water.extinction))
    far = 100.0 if c_min <= 0.08 else min(100.0, 8.0 / c_min)
    return np.geomspace(0.1, far, int(n))


def _crossing(d: NDArray[np.float64], y: NDArray[np.float64], th: float, i: int) -> float:
    """Range between d[i] (y >= th) and d[i+1] (y < th) where y = th, log-log linear."""
    y0, y1 = max(y[i], 1e-300), max(y[i + 1], 1e-300)
    a, b = np.log(y0 / th), np.log(y1 / th)
    if a == b:
        return float(d[i])
    f = a / (a - b)
    return float(np.exp(np.log(d[i]) + f * (np.log(d[i + 1]) - np.log(d[i]))))


def visibility_range(
    distances: NDArray[np.float64],
    contrast: NDArray[np.float64],
    snr: NDArray[np.float64] | None,
    *,
    contrast_threshold: float = CONTRAST_THRESHOLD,
    snr_threshold: float = SNR_THRESHOLD,
) -> tuple[NDArray[np.float64], list[str]]:
    """Largest visible range per channel and what ends it.

    Visible: |contrast| >= threshold and (without a sensor model, ``snr`` None) SNR >=
    its threshold. The range is interpolated (log-log) between the last visible grid
    range and the next one; ``"beyond-grid"`` when the last grid range is still visible
    (the range is then a lower bound), ``"never"`` (NaN) when no grid range is.
    """
    n, nc = contrast.shape
    out = np.full(nc, np.nan)
    why: list[str] = []
    for ch in range(nc):
        cabs = np.abs(contrast[:, ch])
        ok = cabs >= contrast_threshold
        if snr is not None:
            ok &= snr[:, ch] >= snr_threshold
        idx = np.nonzero(ok)[0]
        if idx.size == 0:
            why.append("never")
            continue
        i = int(idx[-1])
        if i == n - 1:
            out[ch] = distances[-1]
            why.append("beyond-grid")
            continue
        cands = []
        if cabs[i + 1] < contrast_threshold:
            cands.append((_crossing(distances, cabs, contrast_threshold, i), "contrast"))
        if snr is not None and snr[i + 1, ch] < snr_threshold:
            cands.append((_crossing(distances, snr[:, ch], snr_threshold, i), "snr"))
        r, what = min(cands)
        out[ch] = r
        why.append(what)
    return out, why


def sensor_at_pixel(sensor: SensorParams, pixel: tuple[float, float]) -> SensorParams:
    """Per-channel sensor model at one pixel: no mosaic, the flat field's value there."""
    flat = None
    if sensor.flat is not None:
        f = np.asarray(sensor.flat, dtype=np.float64)
        r = int(np.clip(round(pixel[1]), 0, f.shape[0] - 1))
        c = int(np.clip(round(pixel[0]), 0, f.shape[1] - 1))
        flat = f[r, c].reshape(1, 1, -1)
    return dataclasses.replace(sensor, bayer=None, flat=flat)


def snr_of(
    l_t: NDArray[np.float64], l_b: NDArray[np.float64], sensor: SensorParams
) -> NDArray[np.float64]:
    """(E[DN_t] - E[DN_b]) / sigma_b per row, DN clipped at the white level; (N, C).

    The mean DN are formed in float64 from :func:`uwlab.sensor.expected_electrons`
    (far ranges give differences far below one DN on top of the black level).
    """

    def dn(radiance: NDArray[np.float64]) -> NDArray[np.float64]:
        e = expected_electrons(radiance[None], sensor)[0]
        return np.minimum(sensor.black_level + sensor.gain_e * e, sensor.white_level)

    dn_t, dn_b = dn(l_t), dn(l_b)
    var_b = dn_variance(l_b[None], sensor)[0].astype(np.float64)
    out: NDArray[np.float64] = np.abs(dn_t - dn_b) / np.sqrt(np.maximum(var_b, 1e-30))
    return out


def detail_of(
    distances: NDArray[np.float64],
    comp: dict[str, NDArray[np.float64]],
    water: Water,
    rho_t: NDArray[np.float64],
    rho_b: NDArray[np.float64],
    focal_px: float,
    threshold: float,
    *,
    n_k: int = 48,
) -> NDArray[np.float64]:
    """Narrowest resolvable bar [m] per range and channel (NaN: no bar is resolved).

    A bar chart of the two albedos has mean rho_m = (rho_t + rho_b)/2 and amplitude
    a = (rho_t - rho_b)/2; at spatial frequency k its image has mean rho_m G + B and
    amplitude a (G_dir + G_isc + G_blur MTF(k)) (sinusoidal approximation). Its Weber
    contrast, peak-to-trough over trough, must reach ``threshold``; the bar is at least
    one pixel's footprint D / f wide (Nyquist).
    """
    n, nc = comp["direct"].shape
    out = np.full((n, nc), np.nan)
    rho_m, amp = (rho_t + rho_b) / 2, np.abs(rho_t - rho_b) / 2
    g = comp["direct"] + comp["illumination_scatter"] + comp["blur"]
    for i, d in enumerate(distances):
        k_nyq = focal_px / (2.0 * d)
        k = np.concatenate([[0.0], np.geomspace(k_nyq * 1e-3, k_nyq, n_k)])
        mtf = blur_mtf(water, float(d), k)  # (K, C)
        diag = comp["direct"][i] + comp["illumination_scatter"][i]
        dl = amp * (diag[None] + comp["blur"][i][None] * mtf)
        mean = rho_m * g[i] + comp["backscatter"][i]
        trough = np.maximum(mean[None] - dl, 1e-300)
        weber = 2 * dl / trough
        for ch in range(nc):
            ok = np.nonzero(weber[:, ch] >= threshold)[0]
            if ok.size and ok[0] == 0:
                # resolvable up to the first frequency that fails
                bad = np.nonzero(weber[:, ch] < threshold)[0]
                top = k[-1] if bad.size == 0 else k[bad[0] - 1]
                if top > 0:
                    out[i, ch] = 1.0 / (2.0 * top)
    return out


def _assemble(
    cache: dict[float, dict[str, NDArray[np.float64]]], grid: NDArray[np.float64]
) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.float64], NDArray[np.float64]]:
    """Components (N, C) on ``grid`` from the probe cache; the gain G (albedo-carrying
    radiance at albedo 1) and the albedo-independent B (:func:`split_affine`)."""
    keys = [k for k in cache[float(grid[0])] if k not in ("gain", "albedo_independent")]
    comp = {k: np.stack([cache[float(x)][k] for x in grid]) for k in keys}
    gain = np.stack([cache[float(x)]["gain"] for x in grid])
    back = np.stack([cache[float(x)]["albedo_independent"] for x in grid])
    return comp, gain, back


def visibility(
    rig: Rig,
    water: Water,
    *,
    target: Target | None = None,
    pixel: tuple[float, float] | None = None,
    distances: Sequence[float] | NDArray[np.float64] | None = None,
    contrast_threshold: float = CONTRAST_THRESHOLD,
    snr_threshold: float = SNR_THRESHOLD,
    orders: str | None = None,
    refine: int = 2,
    progress: Progress | None = None,
) -> Visibility:
    """Contrast, SNR and resolvable detail of a target against range; visibility range.

    Parameters
    ----------
    rig : Rig
        Camera, sensor (optional: without it there is no SNR) and lights.
    water : Water
    target : Target, optional
        Default: albedo 0.8 against an 18 % grey background, every channel.
    pixel : (u, v), optional
        The target lies on this pixel's ray (default: the principal point).
    distances : (N,) array_like, optional
        Ranges [m] along the ray, increasing; default :func:`default_distances`.
    contrast_threshold, snr_threshold : float
        Defaults :data:`CONTRAST_THRESHOLD` (0.02) and :data:`SNR_THRESHOLD` (3).
    orders : {"single", "multiple"} or None
        Model order (:mod:`uwlab.design.models`); None (default): the rig's ``[model]
        orders`` when the installed model has it, else the best available ("multiple"),
        the order :func:`uwlab.model.render` and ``uwlab simulate`` use for the same rig.
    refine : int
        Renders added at each channel's interpolated crossing, up to ``refine`` rounds
        (the curves then hold those ranges too).
    progress : callable(done, total), optional

    Returns
    -------
    Visibility
    """
    # None: the rig's [model] orders where the model has them (issue 10), else the best
    orders = check_orders(orders if orders is not None else getattr(rig, "orders", None))
    target = target or Target(np.array([0.8]), np.array([0.18]))
    nc = water.n_channels
    rho_t, rho_b = target.per_channel(nc)
    cam = rig.camera
    px = (float(cam.cx), float(cam.cy)) if pixel is None else (float(pixel[0]), float(pixel[1]))
    d = default_distances(water) if distances is None else np.asarray(distances, dtype=float)
    if d.ndim != 1 or d.size < 2 or not np.all(np.isfinite(d)) or np.any(d <= 0):
        raise InputError(f"`distances` must be >= 2 finite ranges > 0 m, got {d.tolist()}")
    if np.any(np.diff(d) <= 0):
        raise InputError("`distances` must increase")
    if not (contrast_threshold > 0 and snr_threshold > 0):
        raise InputError("thresholds must be > 0")
    cache: dict[float, dict[str, NDArray[np.float64]]] = {}
    sensor = None if rig.sensor is None else sensor_at_pixel(rig.sensor, px)
    grid = d
    for step in range(refine + 1):
        todo = [float(x) for x in grid if float(x) not in cache]
        for j, dist in enumerate(todo):
            probe = probe_scene(rig, water, px, dist)
            res = render_scene(probe, orders=orders)
            sig, bck = split_affine(probe, res, orders=orders)
            cache[dist] = {
                key: np.asarray(arr[PROBE_HALF, PROBE_HALF], dtype=np.float64)
                for key, arr in res.items()
                if key != "total"
            }
            cache[dist]["gain"] = sig[PROBE_HALF, PROBE_HALF]
            cache[dist]["albedo_independent"] = bck[PROBE_HALF, PROBE_HALF]
            if progress is not None:
                progress(j + 1, len(todo))
        comp, gain, back = _assemble(cache, grid)
        l_t = rho_t * gain + back
        l_b = rho_b * gain + back
        contrast = (l_t - l_b) / np.maximum(l_b, 1e-300)
        snr = None if sensor is None else snr_of(l_t, l_b, sensor)
        rng, why = visibility_range(
            grid, contrast, snr, contrast_threshold=contrast_threshold, snr_threshold=snr_threshold
        )
        new = [
            float(r)
            for r, w in zip(rng, why, strict=True)
            if w in ("contrast", "snr") and np.min(np.abs(grid / r - 1.0)) > 1e-4
        ]
        if step == refine or not new:
            break
        grid = np.unique(np.concatenate([grid, new]))
    d = grid
    notes = []
    if sensor is None:
        notes.append("the rig has no [sensor]: SNR not computed, range from contrast only")
    focal = float(np.sqrt(cam.fx * cam.fy))
    parts = {k: comp[k] for k in ("direct", "illumination_scatter")}
    parts["blur"] = gain - parts["direct"] - parts["illumination_scatter"]  # all spread light
    parts["backscatter"] = back
    detail = detail_of(d, parts, water, rho_t, rho_b, focal, contrast_threshold)
    return Visibility(
        distances=d,
        channels=tuple(water.channels),
        gain=gain,
        components=comp,
        contrast=contrast,
        snr=snr,
        detail_m=detail,
        range_m=rng,
        limited_by=why,
        extinction=np.asarray(water.extinction, dtype=np.float64),
        thresholds={"contrast": float(contrast_threshold), "snr": float(snr_threshold)},
        model=model_info(orders),
        target=target,
        pixel=px,
        notes=notes,
    )
