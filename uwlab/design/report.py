"""JSON summaries and plots of the design tools' results."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from uwlab.design.visibility import Visibility


def _num(x: float) -> float | None:
    return None if not np.isfinite(x) else round(float(x), 6)


def _arr(a: np.ndarray | None, digits: int = 6) -> Any:
    if a is None:
        return None
    out = np.where(np.isfinite(a), np.round(a.astype(float), digits), np.nan)
    return [[None if not np.isfinite(v) else float(v) for v in row] for row in out]


def near_limit(vis: Visibility, ch: int) -> float | None:
    """Nearest grid range at which channel ``ch`` is visible (None: never)."""
    ok = np.abs(vis.contrast[:, ch]) >= vis.thresholds["contrast"]
    if vis.snr is not None:
        ok &= vis.snr[:, ch] >= vis.thresholds["snr"]
    idx = np.nonzero(ok)[0]
    return None if idx.size == 0 else float(vis.distances[idx[0]])


def gaps(vis: Visibility, ch: int) -> list[list[float]]:
    """Runs of grid ranges, between the nearest visible range and the visibility range,
    at which channel ``ch`` is not visible (e.g. a target saturated close to the lights):
    ``[[first, last], ...]`` in metres."""
    ok = np.abs(vis.contrast[:, ch]) >= vis.thresholds["contrast"]
    if vis.snr is not None:
        ok &= vis.snr[:, ch] >= vis.thresholds["snr"]
    idx = np.nonzero(ok)[0]
    if idx.size == 0:
        return []
    out: list[list[float]] = []
    run: list[float] = []
    for i in range(int(idx[0]), int(idx[-1]) + 1):
        if not ok[i]:
            run.append(float(vis.distances[i]))
        elif run:
            out.append([run[0], run[-1]])
            run = []
    return out


def chart_range(vis: Visibility, ch: int) -> float | None:
    """Farthest grid range at which the chart's detail is resolved (None: nowhere)."""
    if vis.target.detail_m is None:
        return None
    ok = np.nan_to_num(vis.detail_m[:, ch], nan=np.inf) <= vis.target.detail_m
    idx = np.nonzero(ok)[0]
    return None if idx.size == 0 else float(vis.distances[idx[-1]])


def visibility_report(
    vis: Visibility,
    *,
    clear: Visibility | None = None,
    turbid: Visibility | None = None,
    sources: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON summary of ``uwlab visibility`` (docs/reference/visibility-command.md)."""
    best = vis.best
    per: dict[str, Any] = {}
    tau = vis.optical_depth()
    for ch, name in enumerate(vis.channels):
        entry: dict[str, Any] = {
            "range_m": _num(vis.range_m[ch]),
            "limited_by": vis.limited_by[ch],
            "optical_depth_at_range": _num(tau[ch]),
            "near_m": near_limit(vis, ch),
            "gaps_m": gaps(vis, ch),
            "extinction_per_m": float(vis.extinction[ch]),
        }
        if clear is not None and turbid is not None:
            lo, hi = float(turbid.range_m[ch]), float(clear.range_m[ch])
            entry["range_interval_m"] = [_num(min(lo, hi)), _num(max(lo, hi))]
        if vis.target.detail_m is not None:
            entry["chart_resolved_to_m"] = chart_range(vis, ch)
        per[name] = entry
    out: dict[str, Any] = {
        "range_m": _num(vis.range_best_m),
        "range_channel": vis.channels[best],
        "limited_by": vis.limited_by[best],
        "optical_depth_at_range": _num(tau[best]),
        "range_interval_m": per[vis.channels[best]].get("range_interval_m"),
        "channels": per,
        "thresholds": vis.thresholds,
        "target": {
            "albedo": vis.target.albedo.tolist(),
            "background": vis.target.background.tolist(),
            "detail_m": vis.target.detail_m,
            "name": vis.target.name,
        },
        "pixel": list(vis.pixel),
        "model": vis.model,
        "curves": {
            "distance_m": [round(float(x), 6) for x in vis.distances],
            "contrast": _arr(vis.contrast),
            "snr": _arr(vis.snr, 4),
            "detail_mm": _arr(vis.detail_m * 1000.0, 4),
            "radiance_albedo1": {k: _arr(v, 9) for k, v in vis.components.items()},
        },
        "notes": list(vis.notes),
    }
    if clear is not None and turbid is not None:
        out["posterior"] = "range interval: c at its 16th / 84th percentile (uwlab.design.waters)"
    if sources:
        out["inputs"] = sources
    return out


def plot_visibility(
    vis: Visibility,
    path: str | Path,
    *,
    clear: Visibility | None = None,
    turbid: Visibility | None = None,
) -> None:
    """Three panels against range: contrast, SNR, resolvable detail; the range marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uwlab.io import atomic_path

    colours = ["tab:red", "tab:green", "tab:blue"]
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 8.0), sharex=True)
    d = vis.distances
    panels = [
        (vis.contrast, "Weber contrast", vis.thresholds["contrast"]),
        (vis.snr, "SNR (sensor model)", vis.thresholds["snr"]),
        (vis.detail_m * 1000.0, "narrowest bar [mm]", None),
    ]
    for ax, (data, label, th) in zip(axes, panels, strict=True):
        if data is None:
            ax.text(0.5, 0.5, "no [sensor] in the rig", ha="center", transform=ax.transAxes)
        else:
            for ch, name in enumerate(vis.channels):
                col = colours[ch % len(colours)] if len(vis.channels) <= 3 else None
                ax.loglog(d, np.where(np.abs(data[:, ch]) > 0, np.abs(data[:, ch]), np.nan),
                          color=col, label=name)  # fmt: skip
        if th is not None:
            ax.axhline(th, color="k", ls=":", lw=1)
            if data is not None and np.nanmax(np.abs(data)) > th / 100:
                ax.set_ylim(bottom=th / 100)  # the curves far past the range say nothing
        for ch in range(len(vis.channels)):
            if np.isfinite(vis.range_m[ch]):
                col = colours[ch % len(colours)] if len(vis.channels) <= 3 else "grey"
                ax.axvline(vis.range_m[ch], color=col, ls="--", lw=0.8)
                if clear is not None and turbid is not None:
                    lo, hi = sorted((float(turbid.range_m[ch]), float(clear.range_m[ch])))
                    if np.isfinite(lo) and np.isfinite(hi):
                        ax.axvspan(lo, hi, color=col, alpha=0.08)
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(loc="lower left")
    axes[-1].set_xlabel("range along the ray [m]")
    best = vis.best
    r = vis.range_best_m
    tau = vis.optical_depth()[best]
    title = (
        f"visibility range {r:.2f} m ({vis.channels[best]}, optical depth {tau:.2f}, "
        f"{vis.limited_by[best]})"
        if np.isfinite(r)
        else "target not visible on the range grid"
    )
    axes[0].set_title(title + f"\nmodel: {vis.model['orders']} scattering", fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
