"""Bayesian fit of the water (a, b per channel, phase parameter), k and the light scale.

The driver: :func:`fit_water` takes the frames and a :class:`FitOptions`. The pipeline
(docs/explanation/water-fit.md), one module per step:

1. :mod:`uwlab.calibrate.fit_frames`: :func:`prepare_frames` poses, bins and registers
   every frame; :func:`build_observations` forms block means of the registered pixels.
2. :mod:`uwlab.calibrate.fit_start`: a first estimate of c per channel from the
   white-minus-black contrast (direct attenuation), which sets the window of the surrogate
   table (:mod:`uwlab.calibrate.surrogate`, the model of :mod:`uwlab.model` on the board's
   basis plane, :mod:`uwlab.calibrate.fit_model`), then the maximum a posteriori point.
3. :mod:`uwlab.calibrate.fit_parameters`: the parameters, bounded priors
   (:data:`PRIOR_BOUNDS`) and the sampling transform.
4. :mod:`uwlab.calibrate.fit_likelihood`: a Student-t likelihood whose scale is the sensor
   noise (shot + read + quantisation, in DN) plus a small relative model-error term.
5. :mod:`uwlab.calibrate.fit_sampler`: ``emcee.EnsembleSampler`` from a ball around the
   MAP, seeded, with convergence diagnostics.

Parameters (names used in files and ``--fix``): ``c_<ch>`` extinction [1/m], ``w_<ch>``
single-scattering albedo, ``g`` (HG) or ``B`` (Fournier-Forand backscatter fraction),
``k_<ch>`` [electrons per (W m^-2 sr^-1 s)], ``light_scale``. ``a = c (1 - w)``,
``b = c w`` are derived.

The public names of the steps are importable from here too (as before the split).
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.fit_frames import (
    FrameData,
    FrameInput,
    ObservationSet,
    auto_bin,
    bin_camera,
    bin_image,
    bin_mask_any,
    build_observations,
    prepare_frames,
)
from uwlab.calibrate.fit_likelihood import (
    MODEL_ERROR,
    QUANT_VAR,
    STUDENT_NU,
    Likelihood,
    estimate_noise_terms,
)
from uwlab.calibrate.fit_parameters import (
    PHASE_RANGES,
    PRIOR_BOUNDS,
    ParameterSpace,
    fixed_values,
    parse_fix,
    phase_of,
    phase_to_x,
)
from uwlab.calibrate.fit_sampler import (
    MIN_TAU_MULTIPLE,
    ShortChainWarning,
    laplace_mode,
    run_sampler,
)
from uwlab.calibrate.fit_start import (
    contrast_estimate,
    first_estimate,
    locate_map,
    maximize_posterior,
)
from uwlab.calibrate.surrogate_pool import start_pool
from uwlab.calibrate.surrogate_table import Surrogate
from uwlab.errors import CalibrationError, InputError
from uwlab.optics.water import Water
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera

__all__ = [
    "MIN_TAU_MULTIPLE",
    "MODEL_ERROR",
    "PRIOR_BOUNDS",
    "QUANT_VAR",
    "STUDENT_NU",
    "FitOptions",
    "FrameData",
    "FrameInput",
    "Likelihood",
    "ObservationSet",
    "ParameterSpace",
    "ShortChainWarning",
    "WaterFit",
    "auto_bin",
    "bin_camera",
    "bin_image",
    "bin_mask_any",
    "contrast_estimate",
    "fit_water",
    "parse_fix",
    "prepare_frames",
]


@dataclass(frozen=True)
class FitOptions:
    """Settings of :func:`fit_water` (the defaults are the fit's).

    Attributes
    ----------
    channels : sequence of str, optional
        Channel names (default R, G, B or c0..).
    phase : {"hg", "ff"}
        Henyey-Greenstein (parameter g) or Fournier-Forand (backscatter fraction B).
    fixed : mapping, optional
        Parameter values to hold fixed (see :func:`parse_fix`).
    free_light_scale : bool
        Fit the light-intensity scale (default: fixed, 1 unless ``fixed`` says otherwise).
        k and the light scale are degenerate: this needs every ``k_<ch>`` fixed.
    k_ref : (C,) array, optional
        Reference k (the rig's) centring the k prior (+/- a factor 100); default from the
        contrast estimate.
    walkers, steps, burn_in, seed
        emcee settings; ``burn_in`` default: ``steps // 4`` (of the steps run).
    stop_when_converged : bool
        ``steps`` is the most: the chain ends once it is :data:`MIN_TAU_MULTIPLE`
        autocorrelation times long after burn-in (checked every 100 steps from 400 on).
    laplace_start : bool
        Start the walkers from the Laplace approximation at the mode (Newton steps from
        the MAP, :func:`~uwlab.calibrate.fit_sampler.laplace_mode`; the inverse Hessian
        of the log posterior) instead of a small ball: the chain starts near equilibrium.
    moves, backend : optional
        Passed to ``emcee.EnsembleSampler`` (default: DEMove 0.8, DESnookerMove 0.2, and
        the in-memory backend).
    block : int, optional
        Side of the pixel blocks averaged into one observation (default: width / 27).
    model_error : float
        Relative model error added in quadrature to the sensor noise while the maximum a
        posteriori point is searched.
    model_error_from_residuals : bool
        Then re-estimate it from the residuals there
        (:func:`~uwlab.calibrate.fit_likelihood.estimate_noise_terms`, with the per-pixel
        relative error) for the sampling; False keeps ``model_error`` (and no per-pixel
        term). The values used are ``fit.likelihood.model_error`` and ``.pixel_error``.
    board_shadow : bool
        Open-water lines of sight lose the stretch the board shades from each light
        (:func:`~uwlab.calibrate.fit_footprint.shadow_interval`); False matches
        :func:`uwlab.model.render`, which has no visibility term (uwlab-made sessions).
    orders : {"multiple", "single"}
        Scattering orders of the fit's model: every order (default, the model's
        default) or single scattering (the paper's); take the rig's ``[model] orders``.
    hold_back : float
        Fraction of the observations (every n-th) left out of the sampled posterior, for
        the report's posterior-predictive check (``fit.likelihood.use``); 0: none.
    min_frames : int
        Fewest frames the fit accepts.
    c_window_factor, n_x, n_c_scatter
        Layout of the refined surrogate tables: c window ``c_map / f .. c_map * f``,
        nodes in the phase coordinate and in log c of the scatter table.
    workers : int, optional
        Processes that build the surrogate tables side by side, one frame per task
        (:mod:`uwlab.calibrate.surrogate_pool`); default :func:`default_workers` (the
        cores this process may use, at most 4); 1: in this process.
    """

    channels: Sequence[str] | None = None
    phase: str = "hg"
    fixed: Mapping[str, float] | None = None
    free_light_scale: bool = False
    k_ref: NDArray[np.float64] | None = None
    walkers: int = 32
    steps: int = 3000
    burn_in: int | None = None
    seed: int | None = 0
    stop_when_converged: bool = True
    laplace_start: bool = True
    moves: Any = None
    backend: Any = None
    block: int | None = None
    model_error: float = MODEL_ERROR
    model_error_from_residuals: bool = True
    hold_back: float = 0.1
    min_frames: int = 2
    c_window_factor: float = 1.3
    n_x: int = 8
    n_c_scatter: int = 7
    board_shadow: bool = True
    #: the model's scattering orders, as the rig's or scene's ``[model] orders``: "multiple"
    #: (every order, :mod:`uwlab.model.multiple`, the default) or "single" (the paper's)
    orders: str = "multiple"
    workers: int | None = None


#: most worker processes :func:`default_workers` gives
MAX_WORKERS = 4


def default_workers() -> int:
    """Worker processes of the table builds: the cores this process may use (at most
    :data:`MAX_WORKERS`)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        n = os.cpu_count() or 1
    return max(1, min(n, MAX_WORKERS))


@dataclass
class WaterFit:
    """Result of :func:`fit_water`."""

    space: ParameterSpace
    chain: NDArray[np.float64]  # (steps, walkers, n_free) sampling coordinates
    log_prob: NDArray[np.float64]  # (steps, walkers)
    burn_in: int
    acceptance: NDArray[np.float64]  # (walkers,)
    tau: NDArray[np.float64]  # (n_free,)
    map_theta: NDArray[np.float64]  # (n_free,)
    seed: int | None
    seconds: dict[str, float]
    surrogate: Surrogate
    likelihood: Likelihood
    warnings: list[str] = field(default_factory=list)
    walker_spread: NDArray[np.float64] | None = None  # (n_free,) std over walkers, last step
    windows: list[Any] = field(default_factory=list)  # surrogate windows tried, MAP c, position

    @property
    def samples(self) -> NDArray[np.float64]:
        """Post-burn-in samples (n, n_free) in sampling coordinates."""
        return self.chain[self.burn_in :].reshape(-1, self.chain.shape[-1])

    def physical_samples(self) -> dict[str, NDArray[np.float64]]:
        """Post-burn-in samples of every parameter, plus derived a_<ch>, b_<ch>."""
        p = self.space.unpack(self.samples)
        for ch in self.space.channels:
            p[f"a_{ch}"] = p[f"c_{ch}"] * (1 - p[f"w_{ch}"])
            p[f"b_{ch}"] = p[f"c_{ch}"] * p[f"w_{ch}"]
        return p

    def summary(self) -> dict[str, dict[str, float]]:
        """median, p16, p84, p2.5, p97.5 per parameter (physical units)."""
        out: dict[str, dict[str, float]] = {}
        for name, v in self.physical_samples().items():
            q = np.percentile(v, [2.5, 16, 50, 84, 97.5])
            out[name] = {
                "median": float(q[2]),
                "p16": float(q[1]),
                "p84": float(q[3]),
                "p2_5": float(q[0]),
                "p97_5": float(q[4]),
            }
        return out

    def water(self) -> Water:
        """The posterior-median water: median c and w per channel, a = c (1 - w), b = c w
        (so that its extinction is the median c; median a + median b is not)."""
        s = self.summary()
        ch = self.space.channels
        c = np.array([s[f"c_{x}"]["median"] for x in ch])
        w = np.array([s[f"w_{x}"]["median"] for x in ch])
        a = c * (1 - w)
        b = c * w
        return Water(a, b, phase_of(self.space.phase, s[self.space.phase_name]["median"]), ch)

    @property
    def n_steps(self) -> int:
        return int(self.chain.shape[0])


def _channels(frames: Sequence[FrameData], board: Board, opt: FitOptions) -> tuple[str, ...]:
    """Check the frames and options; the channel names."""
    if len(frames) < opt.min_frames:
        raise CalibrationError(
            f"{len(frames)} usable frames, the water fit needs at least {opt.min_frames}"
        )
    if opt.phase not in PHASE_RANGES:
        raise InputError(f"`phase` must be 'hg' or 'ff', got {opt.phase!r}")
    if opt.walkers < 2:
        raise InputError(f"`walkers` must be >= 2, got {opt.walkers}")
    if opt.steps < 10:
        raise InputError(f"`steps` must be >= 10, got {opt.steps}")
    if opt.workers is not None and opt.workers < 1:
        raise InputError(f"`workers` must be >= 1, got {opt.workers}")
    nch = frames[0].image.shape[-1]
    chans = (
        tuple(opt.channels)
        if opt.channels is not None
        else (("R", "G", "B") if nch == 3 else tuple(f"c{i}" for i in range(nch)))
    )
    if len(chans) != nch:
        raise InputError(f"{len(chans)} channel names for {nch}-channel images")
    if board.n_channels != nch:
        raise InputError(f"board albedo has {board.n_channels} channels, the images {nch}")
    return chans


def _window_edge_warnings(fit: WaterFit) -> list[str]:
    """Parameters whose posterior reaches the edge of the tabulated window."""
    out: list[str] = []
    space, sur = fit.space, fit.surrogate
    chans = space.channels
    ps = fit.physical_samples()
    for ch in chans:
        cs = ps[f"c_{ch}"]
        lo, hi = sur.c_bounds[chans.index(ch)]
        cedge = 0.08 * (hi - lo)
        if np.mean(np.log(cs) < lo + cedge) > 0.01 or np.mean(np.log(cs) > hi - cedge) > 0.01:
            out.append(f"c_{ch}: posterior reaches the edge of the tabulated window")
        if sur.orders != "single":
            ws = ps[f"w_{ch}"]
            wlo, whi = sur.w_bounds[chans.index(ch)]
            wedge = 0.08 * (whi - wlo)
            if np.mean(ws < wlo + wedge) > 0.01 or np.mean(ws > min(whi, 0.99) - wedge) > 0.01:
                out.append(f"w_{ch}: posterior reaches the edge of the tabulated window")
    if space.phase_name in space.free:
        xs = phase_to_x(space.phase, ps[space.phase_name])
        edge = (xs < sur.x.lo + 0.5 * sur.x.dx) | (xs > sur.x.hi - 0.5 * sur.x.dx)
        if np.mean(edge) > 0.01:
            out.append(f"{space.phase_name}: posterior reaches the edge of the tabulated window")
    return out


def fit_water(
    frames: Sequence[FrameData],
    board: Board,
    camera: Camera,
    options: FitOptions | None = None,
    *,
    progress: Callable[[int, int], None] | None = None,
    note: Callable[[str], None] | None = None,
) -> WaterFit:
    """Fit the water to registered frames by MCMC (emcee).

    Parameters
    ----------
    frames : sequence of FrameData
        From :func:`prepare_frames` (fit resolution).
    board : Board
    camera : Camera
        The fit-resolution camera.
    options : FitOptions, optional
        The fit's settings (default ``FitOptions()``).
    progress : callable (i, steps), optional
        Called during sampling.
    note : callable (str), optional
        Called with one line at the start of each stage (first estimate, each surrogate
        table, each MAP search, sampling).

    Returns
    -------
    WaterFit

    Examples
    --------
    >>> from uwlab.calibrate.water_fit import FitOptions
    >>> FitOptions(steps=500, seed=1).walkers
    32
    """
    opt = FitOptions() if options is None else options
    t0 = time.perf_counter()
    secs: dict[str, float] = {}
    chans = _channels(frames, board, opt)
    blk = opt.block if opt.block is not None else max(2, int(round(camera.width / 27)))
    obs = build_observations(frames, block=blk, board=board)
    secs["observations"] = time.perf_counter() - t0
    fixed_d = fixed_values(opt.fixed, chans, opt.free_light_scale)
    say = note if note is not None else (lambda _msg: None)
    workers = min(
        opt.workers if opt.workers is not None else default_workers(), max(1, len(frames))
    )
    # the table builders start while the first estimate runs
    start_pool(workers)
    say(f"first estimate of c from the board contrast ({obs.n_obs} observations)")
    t1 = time.perf_counter()
    start = first_estimate(frames, obs, board, camera, opt.k_ref)
    secs["first_estimate"] = time.perf_counter() - t1
    for i, ch in enumerate(chans):
        if f"c_{ch}" in fixed_d:
            start.c[i] = fixed_d[f"c_{ch}"]
    kref = np.asarray(opt.k_ref, np.float64) if opt.k_ref is not None else start.k
    space = ParameterSpace(chans, opt.phase, kref, fixed_d)
    found = locate_map(
        frames,
        obs,
        board,
        camera,
        space,
        start,
        model_error=opt.model_error,
        c_window_factor=opt.c_window_factor,
        n_x=opt.n_x,
        n_c_scatter=opt.n_c_scatter,
        board_shadow=opt.board_shadow,
        seconds=secs,
        note=note,
        orders=opt.orders,
        progress=note,  # a line per frame while a table is built
        workers=workers,
    )
    warn_list = list(start.warnings) + found.warnings
    if opt.hold_back > 0:
        every = max(2, int(round(1.0 / opt.hold_back)))
        found.likelihood.use = (np.arange(obs.n_obs) % every) != every - 1
    x_map = found.x
    if opt.model_error_from_residuals:
        lik = found.likelihood
        lik.model_error, lik.pixel_error = estimate_noise_terms(lik, x_map)
        # the MAP of the likelihood that is sampled (its model error, without the held-back
        # observations): the centre of the Laplace approximation; then eps once more there
        t1 = time.perf_counter()
        x_map = maximize_posterior(lik, x_map)
        lik.model_error, lik.pixel_error = estimate_noise_terms(lik, x_map)
        secs["map_final"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    cov = None
    if opt.laplace_start:
        # Newton steps from the optimiser's MAP to the mode, and the Laplace covariance
        x_map, cov = laplace_mode(found.likelihood.log_prob, x_map)
    secs["laplace"] = time.perf_counter() - t1
    say(
        f"model error {found.likelihood.model_error:.2%}, per pixel "
        f"{found.likelihood.pixel_error:.2%} (from the residuals); sampling "
        f"{opt.walkers} walkers, at most {opt.steps} steps"
        + (", until converged" if opt.stop_when_converged else "")
    )
    run = run_sampler(
        found.likelihood.log_prob,
        x_map,
        walkers=opt.walkers,
        steps=opt.steps,
        seed=opt.seed,
        burn_in=opt.burn_in,
        moves=opt.moves,
        backend=opt.backend,
        progress=progress,
        cov=cov,
        stop_when_converged=opt.stop_when_converged,
    )
    secs["mcmc"] = run.seconds
    if run.short_chain is not None:
        warnings.warn(run.short_chain, ShortChainWarning, stacklevel=2)
        warn_list.append(run.short_chain)
    fit = WaterFit(
        space=space,
        chain=run.chain,
        log_prob=run.log_prob,
        burn_in=run.burn_in,
        acceptance=run.acceptance,
        tau=run.tau,
        map_theta=x_map,
        seed=opt.seed,
        seconds=secs,
        surrogate=found.surrogate,
        likelihood=found.likelihood,
        warnings=warn_list,
        walker_spread=run.chain[-1].std(axis=0),
        windows=found.windows,
    )
    fit.warnings.extend(_window_edge_warnings(fit))
    secs["total"] = time.perf_counter() - t0
    return fit
