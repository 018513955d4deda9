"""Water-fit outputs: the fitted water.toml table, the chain and the report figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.water_fit import WaterFit
from uwlab.io.atomic import atomic_path, save_npy_atomic
from uwlab.optics.config import phase_to_config


def water_table(fit: WaterFit, *, chain_path: str | None, description: str = "") -> dict[str, Any]:
    """The ``uwlab.water/1`` table of the posterior-median water with ``[posterior]``.

    ``[posterior]`` holds, per parameter (free, fixed and derived a, b), ``median``,
    ``p16``, ``p84`` (and ``p2_5``, ``p97_5``; ``fixed = true`` for fixed ones), then the
    sampler diagnostics.
    """
    water = fit.water()
    summ = fit.summary()
    post: dict[str, Any] = {}
    for name in list(fit.space.all_names) + [
        f"{p}_{c}" for p in ("a", "b") for c in fit.space.channels
    ]:
        entry = dict(summ[name])
        if name in fit.space.fixed:
            entry = {
                "median": fit.space.fixed[name],
                "p16": fit.space.fixed[name],
                "p84": fit.space.fixed[name],
                "fixed": True,
            }
        post[name] = entry
    free = fit.space.free
    post["sampler"] = {
        "method": "emcee.EnsembleSampler (DEMove 0.8, DESnookerMove 0.2)",
        "walkers": int(fit.chain.shape[1]),
        "steps": int(fit.chain.shape[0]),
        "burn_in": int(fit.burn_in),
        "seed": -1 if fit.seed is None else int(fit.seed),
        "acceptance_fraction": float(np.mean(fit.acceptance)),
        "acceptance_fraction_min": float(np.min(fit.acceptance)),
        "autocorrelation_time": {n: float(t) for n, t in zip(free, fit.tau, strict=True)},
        "steps_per_tau": float((fit.n_steps - fit.burn_in) / np.nanmax(fit.tau)),
        "walker_spread": {
            n: float(s)
            for n, s in zip(
                free,
                fit.walker_spread if fit.walker_spread is not None else np.zeros(len(free)),
                strict=True,
            )
        },
        "parameters": free,
        "coordinates": "log c, w, "
        + ("atanh g" if fit.space.phase == "hg" else "log B")
        + ", log k, log light_scale",
        "warnings": list(fit.warnings),
        "observations": int(fit.likelihood.obs.n_obs),
        "model_error": float(fit.likelihood.model_error),
        "pixel_error": float(fit.likelihood.pixel_error),
        "student_nu": float(fit.likelihood.nu),
    }
    if chain_path is not None:
        post["chain"] = chain_path
    table: dict[str, Any] = {"schema": "uwlab.water/1"}
    if description:
        table["description"] = description
    table |= {
        "channels": list(water.channels),
        "absorption": [float(v) for v in water.absorption],
        "scattering": [float(v) for v in water.scattering],
        "phase": phase_to_config(water.phase),
        "posterior": post,
    }
    return table


def save_chain(fit: WaterFit, path: Path) -> None:
    """The full chain (steps, walkers, n_free) in sampling coordinates, atomically."""
    save_npy_atomic(path, fit.chain.astype(np.float64))


def _save_fig(fig: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")


def write_report(
    fit: WaterFit, folder: Path, *, frame_names: list[str] | None = None
) -> list[Path]:
    """Corner plot, trace plots, observed vs predicted profiles and residual maps (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    out: list[Path] = []
    free = fit.space.free
    samples = fit.samples
    phys = fit.space.unpack(samples)
    cols = np.stack([phys[n] for n in free], axis=1)
    n = len(free)
    # corner plot
    fig, axes = plt.subplots(n, n, figsize=(1.6 * n, 1.6 * n))
    axes = np.atleast_2d(axes)
    for i in range(n):
        for j in range(n):
            ax = axes[i, j]
            if j > i:
                ax.axis("off")
                continue
            if i == j:
                ax.hist(cols[:, i], bins=40, color="0.3", histtype="step")
            else:
                ax.hist2d(cols[:, j], cols[:, i], bins=40, cmap="Greys")
            if i == n - 1:
                ax.set_xlabel(free[j], fontsize=7)
            if j == 0 and i > 0:
                ax.set_ylabel(free[i], fontsize=7)
            ax.tick_params(labelsize=5)
    fig.tight_layout()
    p = folder / "corner.png"
    _save_fig(fig, p)
    plt.close(fig)
    out.append(p)
    # posterior predictive on the held-back observations
    pp = posterior_predictive(fit)
    if pp is not None:
        obs_h, lo, hi, med, inside = pp
        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        for ch in range(obs_h.shape[1]):
            ax.errorbar(
                med[:, ch],
                obs_h[:, ch],
                xerr=[med[:, ch] - lo[:, ch], hi[:, ch] - med[:, ch]],
                fmt=".",
                ms=3,
                alpha=0.6,
                label=fit.space.channels[ch],
            )
        m0 = float(np.nanmin(np.maximum(obs_h, 1e-3)))
        m1 = float(np.nanmax(obs_h))
        ax.plot([m0, m1], [m0, m1], "k-", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("predicted DN above black (95 % predictive interval)")
        ax.set_ylabel("observed DN above black")
        ax.set_title(
            f"held-back observations: {100 * inside:.0f} % inside their 95 % interval",
            fontsize=8,
        )
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = folder / "posterior_predictive.png"
        _save_fig(fig, p)
        plt.close(fig)
        out.append(p)
    # traces
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.2 * n), sharex=True)
    axes = np.atleast_1d(axes)
    for i in range(n):
        axes[i].plot(fit.chain[:, :, i], color="k", alpha=0.15, lw=0.5)
        axes[i].axvline(fit.burn_in, color="r", lw=0.8)
        axes[i].set_ylabel(free[i], fontsize=7)
        axes[i].tick_params(labelsize=6)
    axes[-1].set_xlabel("step (sampling coordinates; red: end of burn-in)")
    fig.tight_layout()
    p = folder / "trace.png"
    _save_fig(fig, p)
    plt.close(fig)
    out.append(p)
    # observed vs predicted per frame
    lik = fit.likelihood
    med = np.median(samples, axis=0)
    mu = lik.expected_dn(med[None])[0]  # (M, C)
    obs = lik.obs
    sd = np.sqrt(lik.noise_var(mu))
    nfr = int(obs.frame.max()) + 1
    names = frame_names or [f"frame {i}" for i in range(nfr)]
    chn = fit.space.channels
    for fi in range(nfr):
        sel = obs.frame == fi
        if not np.any(sel):
            continue
        uv = obs.centroid_uv[sel]
        h = int(np.ceil(uv[:, 1].max())) + 1
        fig, axes = plt.subplots(2, len(chn), figsize=(3.2 * len(chn), 5.5))
        axes = np.atleast_2d(axes)
        for ci, cn in enumerate(chn):
            # profile: observations near the middle row band, sorted by column
            band = np.abs(uv[:, 1] - np.median(uv[:, 1])) <= max(obs.block, 0.1 * h)
            o = np.argsort(uv[band, 0])
            ax = axes[0, ci]
            ax.plot(uv[band, 0][o], obs.observed[sel][band][o, ci], ".", ms=3, label="observed")
            ax.plot(uv[band, 0][o], mu[sel][band][o, ci], "-", lw=0.8, label="predicted")
            ax.set_title(f"{names[fi]} {cn}", fontsize=8)
            ax.set_xlabel("column (fit px)", fontsize=7)
            ax.set_ylabel("mean DN above black", fontsize=7)
            ax.legend(fontsize=6)
            ax = axes[1, ci]
            z = (obs.observed[sel][:, ci] - mu[sel][:, ci]) / sd[sel][:, ci]
            sc = ax.scatter(
                uv[:, 0], uv[:, 1], c=z, cmap="RdBu_r", vmin=-4, vmax=4, s=6, marker="s"
            )
            ax.invert_yaxis()
            ax.set_title("residual / sigma", fontsize=8)
            fig.colorbar(sc, ax=ax)
        fig.tight_layout()
        p = folder / f"frame{fi:02d}_profiles_residuals.png"
        _save_fig(fig, p)
        plt.close(fig)
        out.append(p)
    return out


def residual_z(fit: WaterFit) -> NDArray[np.float64]:
    """Normalised residuals (M, C) at the posterior median."""
    lik = fit.likelihood
    med = np.median(fit.samples, axis=0)
    mu = lik.expected_dn(med[None])[0]
    sd = np.sqrt(lik.noise_var(mu))
    return np.asarray((lik.obs.observed - mu) / sd, np.float64)


def posterior_predictive(
    fit: WaterFit, *, n_draws: int = 200, seed: int = 0
) -> tuple[NDArray[np.float64], ...] | None:
    """Observed vs posterior-predictive DN of the observations held back from the fit.

    Returns (observed, p2.5, p97.5, median) each (H, C) over the H held-back observations,
    and the fraction of observed values inside their 95 % predictive interval (posterior
    draws of the prediction plus the likelihood's noise, sensor and model error); None
    when nothing was held back.
    """
    lik = fit.likelihood
    if lik.use is None or np.all(lik.use):
        return None
    held = ~lik.use
    gen = np.random.default_rng(seed)
    s = fit.samples
    draws = s[gen.choice(s.shape[0], size=min(n_draws, s.shape[0]), replace=False)]
    mu = lik.expected_dn(draws)[:, held]  # (D, H, C)
    var = lik.noise_var(mu, np.flatnonzero(held))
    pred = mu + np.sqrt(var) * gen.standard_normal(mu.shape)
    lo, med, hi = np.percentile(pred, [2.5, 50, 97.5], axis=0)
    obs_h = lik.obs.observed[held]
    inside = float(np.mean((obs_h >= lo) & (obs_h <= hi)))
    return obs_h, lo, hi, med, np.asarray(inside)
