"""Simulation-based calibration (SBC) of the water fit: do its intervals cover the truth?

Each trial draws a water (c, w per channel, the HG g) and k from a box inside the fit's
prior (uniform in the fit's sampling coordinates: log c, w, atanh g, log k, as the prior
itself), renders a small session with :func:`uwlab.model.render` -- three board frames
(:data:`SBC_POSES`) and one open-water frame, as a real session has: white and black
board observations and backscatter-only open water --, multiplies every pixel by
``1 + model_error * N(0, 1)`` (a stated model error the fit does not know; independent
between pixels, so the fit's per-pixel term should find it, and its coherent term
nothing), adds the
sensor's noise (:func:`uwlab.sensor.model.radiance_to_dn`) and runs
:func:`~uwlab.calibrate.water_fit.fit_water` with its defaults (except the settings that
match a uwlab render: pixel-centre albedo classes, ``footprint=False``, with a
:data:`SBC_MARGIN_PX` margin, and no board shadow, ``board_shadow=False``;
:func:`uwlab.model.render` box-filters the texture over each pixel, so a pixel wholly in
one class has the class's albedo, and has no visibility term). Over many trials the
rank of the truth among the posterior draws is uniform, and the central 68 % and 95 %
intervals hold the truth 68 % and 95 % of the time, when the inference is
self-consistent (Talts et al. 2018, "Validating Bayesian inference algorithms with
simulation-based calibration").

The sessions are rendered by uwlab's own model: SBC tests the inference (surrogate,
likelihood, model-error estimate, sampler), not the physics. The box is narrower than the
prior (the prior reaches waters in which a 1 m board is invisible); as the posteriors are
far narrower than the box, coverage inside the box is what the prior-wide SBC measures
where the data decide.

Used by ``bench/water_fit_sbc.py`` (the full run and its plot) and the slow test.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.fit_frames import FrameInput, prepare_frames
from uwlab.calibrate.fit_sim import centred_tvec, pose_from_rt
from uwlab.calibrate.registration import Pose, board_plane
from uwlab.calibrate.report import posterior_predictive
from uwlab.calibrate.water_fit import FitOptions, WaterFit, fit_water
from uwlab.model import render
from uwlab.optics.phase import HenyeyGreenstein
from uwlab.optics.water import Water
from uwlab.scene.board import Board
from uwlab.scene.scene import Rig, Scene
from uwlab.scene.surfaces import Surface
from uwlab.sensor.model import radiance_to_dn

#: the box the truths are drawn from (uniform in log c, w, atanh g, log k/k_rig)
TRUTH_BOX: dict[str, tuple[float, float]] = {
    "c": (0.15, 0.9),
    "w": (0.3, 0.8),
    "g": (0.80, 0.95),
    "k_factor": (0.7, 1.4),
}
#: default poses of an SBC session: (distance [m], rvec)
SBC_POSES: tuple[tuple[float, tuple[float, float, float]], ...] = (
    (0.6, (0.2, 0.1, 0.0)),
    (0.9, (0.1, -0.3, 0.0)),
    (1.3, (-0.15, 0.0, 0.1)),
)
#: exposures [s] of the SBC frames (one per pose)
SBC_EXPOSURES = (0.002, 0.003, 0.005)
#: exposure [s] of the session's open-water frame (no board: backscatter only)
SBC_OPEN_WATER_EXPOSURE = 0.02
#: registration margin [px] of the SBC fits: a pixel whose centre is farther than
#: sqrt(2)/2 px from every albedo edge lies wholly in one class, so render's box filter
#: gives it the class's albedo (the registration's default 1.5 px keeps no white pixel
#: at the small SBC widths)
SBC_MARGIN_PX = 0.75


@dataclass
class SbcTrial:
    """One SBC trial: the truth, and per parameter the rank and the interval hits."""

    truth: dict[str, float]
    rank: dict[str, float]  # fraction of posterior draws below the truth
    in68: dict[str, bool]
    in95: dict[str, bool]
    model_error: float  # the fit's estimate (coherent over a block)
    n_steps: int
    tau_multiple: float  # chain length after burn-in / max tau
    seconds: float  # wall
    warnings: list[str] = field(default_factory=list)
    cpu_seconds: float = float("nan")  # this process's CPU time (render, fit, scoring)
    #: fraction of the held-back observations inside their 95 % posterior-predictive
    #: interval (the report's panel, :func:`uwlab.calibrate.report.posterior_predictive`)
    predictive_inside95: float = float("nan")
    #: the fit's estimate of the per-pixel relative error (NaN: runs before it existed)
    pixel_error: float = float("nan")
    #: per parameter (posterior mean - truth) / posterior sd (sampling coordinates)
    z: dict[str, float] = field(default_factory=dict)


def scaled_rig(rig: Rig, width: int, height: int | None = None) -> Rig:
    """``rig`` with its camera resampled to ``width`` x ``height`` (same field of view)."""
    cam = rig.camera
    f = width / cam.width
    h = int(round(cam.height * f)) if height is None else int(height)
    return dataclasses.replace(
        rig,
        camera=dataclasses.replace(
            cam,
            width=int(width),
            height=h,
            fx=cam.fx * f,
            fy=cam.fy * f,
            cx=(cam.cx + 0.5) * f - 0.5,
            cy=(cam.cy + 0.5) * f - 0.5,
        ),
    )


def draw_truth(
    channels: Sequence[str], k_rig: NDArray[np.float64], rng: np.random.Generator
) -> dict[str, float]:
    """A truth from :data:`TRUTH_BOX` (uniform in the fit's sampling coordinates)."""
    out: dict[str, float] = {}
    lo, hi = TRUTH_BOX["c"]
    for ch in channels:
        out[f"c_{ch}"] = math.exp(rng.uniform(math.log(lo), math.log(hi)))
    for ch in channels:
        out[f"w_{ch}"] = float(rng.uniform(*TRUTH_BOX["w"]))
    glo, ghi = TRUTH_BOX["g"]
    out["g"] = math.tanh(rng.uniform(math.atanh(glo), math.atanh(ghi)))
    klo, khi = TRUTH_BOX["k_factor"]
    for i, ch in enumerate(channels):
        out[f"k_{ch}"] = float(k_rig[i]) * math.exp(rng.uniform(math.log(klo), math.log(khi)))
    return out


def simulate_session(
    rig: Rig,
    board: Board,
    truth: dict[str, float],
    channels: Sequence[str],
    *,
    model_error: float,
    rng: np.random.Generator,
    poses: Sequence[tuple[float, tuple[float, float, float]]] = SBC_POSES,
    exposures_s: Sequence[float] = SBC_EXPOSURES,
    open_water_exposure_s: float | None = SBC_OPEN_WATER_EXPOSURE,
) -> list[FrameInput]:
    """Board frames of the water and k of ``truth`` (known poses) and, unless
    ``open_water_exposure_s`` is None, one open-water frame (no board), with the model
    error and the sensor noise."""
    assert rig.sensor is not None
    c = np.array([truth[f"c_{ch}"] for ch in channels])
    w = np.array([truth[f"w_{ch}"] for ch in channels])
    water = Water(c * (1 - w), c * w, HenyeyGreenstein(truth["g"]), tuple(channels))
    k = np.array([truth[f"k_{ch}"] for ch in channels])
    sensor = dataclasses.replace(rig.sensor, k=k)
    shots: list[tuple[Pose | None, float]] = [
        (pose_from_rt(rv, [float(v) for v in centred_tvec(board, dist, rv)]), t)
        for (dist, rv), t in zip(poses, exposures_s, strict=True)
    ]
    if open_water_exposure_s is not None:
        shots.append((None, float(open_water_exposure_s)))
    frames = []
    for i, (pose, t) in enumerate(shots):
        planes: list[Surface] = [] if pose is None else [board_plane(board, pose.R, pose.t)]
        scene = Scene(rig, water, planes)
        rad = np.asarray(render(scene, orders="single")["total"], np.float64)
        rad = rad * (1.0 + model_error * rng.standard_normal(rad.shape))
        dn = radiance_to_dn(
            np.maximum(rad, 0.0).astype(np.float32),
            dataclasses.replace(sensor, exposure_s=t),
            rng=rng,
        )
        name = "sbc-open-water" if pose is None else f"sbc{i}"
        frames.append(
            FrameInput(
                name, dn, t, sensor.gain_e, list(rig.lights), pose=pose, open_water=pose is None
            )
        )
    return frames


def score(fit: WaterFit, truth: dict[str, float]) -> tuple[dict[str, float], ...]:
    """Per free parameter: rank (fraction of draws below the truth), in 68 %, in 95 %, and
    the z-score (posterior mean - truth) / posterior sd in the sampling coordinate (its sd
    over trials is 1 when the intervals are as wide as the errors)."""
    ps = fit.physical_samples()
    tau = float(np.nanmax(fit.tau)) if np.all(np.isfinite(fit.tau)) else 1.0
    thin = max(1, int(round(tau)))
    x = fit.samples
    rank, i68, i95, z = {}, {}, {}, {}
    for j, name in enumerate(fit.space.free):
        if name not in truth:
            continue
        v = ps[name].reshape(-1, fit.chain.shape[1])[::thin].reshape(-1)
        t = truth[name]
        rank[name] = float(np.mean(v < t))
        q = np.percentile(v, [2.5, 16, 84, 97.5])
        i68[name] = float(q[1] <= t <= q[2])
        i95[name] = float(q[0] <= t <= q[3])
        xt = fit.space.to_coord(name, t)
        z[name] = float((x[:, j].mean() - xt) / x[:, j].std())
    return rank, i68, i95, z


def run_trial(
    rig: Rig,
    board: Board,
    *,
    seed: int,
    model_error: float = 0.01,
    options: FitOptions | None = None,
    margin_px: float = SBC_MARGIN_PX,
) -> SbcTrial:
    """Draw a truth, simulate its session, fit it and score the posterior."""
    assert rig.sensor is not None and rig.sensor.k is not None
    rng = np.random.default_rng(seed)
    channels = ("R", "G", "B")
    k_rig = np.atleast_1d(np.asarray(rig.sensor.k, np.float64))
    truth = draw_truth(channels, k_rig, rng)
    t0, c0 = time.perf_counter(), time.process_time()
    frames_in = simulate_session(rig, board, truth, channels, model_error=model_error, rng=rng)
    # uwlab's renders point-sample the board texture at pixel centres and have no
    # visibility term: fit them with the pixel-centre classes and without the board's
    # shadow on open-water sight lines (as the recovery tests do)
    frames, _, cam = prepare_frames(
        frames_in, board, rig.camera, rig.sensor, footprint=False, margin_px=margin_px
    )
    opt = (
        options
        if options is not None
        else FitOptions(
            seed=seed,
            k_ref=k_rig,
            board_shadow=False,
            orders="single",  # rendered single above
        )
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_water(frames, board, cam, opt)
    rank, i68, i95, z = score(fit, truth)
    pp = posterior_predictive(fit, seed=seed)
    tau = float(np.nanmax(fit.tau))
    return SbcTrial(
        truth=truth,
        rank=rank,
        in68={k: bool(v) for k, v in i68.items()},
        in95={k: bool(v) for k, v in i95.items()},
        model_error=float(fit.likelihood.model_error),
        n_steps=fit.n_steps,
        tau_multiple=(fit.n_steps - fit.burn_in) / tau if tau > 0 else float("nan"),
        seconds=time.perf_counter() - t0,
        warnings=list(fit.warnings),
        cpu_seconds=time.process_time() - c0,
        predictive_inside95=float(pp[-1]) if pp is not None else float("nan"),
        pixel_error=float(fit.likelihood.pixel_error),
        z=z,
    )


def coverage(trials: Sequence[SbcTrial]) -> dict[str, tuple[float, float]]:
    """Per parameter: fraction of trials whose 68 % and 95 % intervals hold the truth."""
    names = list(trials[0].rank)
    return {
        n: (
            float(np.mean([t.in68[n] for t in trials])),
            float(np.mean([t.in95[n] for t in trials])),
        )
        for n in names
    }


def run_sbc(
    rig: Rig,
    board: Board,
    n: int,
    *,
    seed0: int = 1000,
    model_error: float = 0.01,
    progress: Callable[[int, int, SbcTrial], None] | None = None,
) -> list[SbcTrial]:
    """``n`` trials with seeds ``seed0 .. seed0 + n - 1``."""
    out = []
    for i in range(n):
        tr = run_trial(rig, board, seed=seed0 + i, model_error=model_error)
        out.append(tr)
        if progress is not None:
            progress(i + 1, n, tr)
    return out
