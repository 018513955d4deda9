"""Simulation-based calibration of the water fit: coverage of its 68 % and 95 % intervals.

    python bench/water_fit_sbc.py [--trials 50] [--width 96] [--model-error 0.01]
        [--plot docs/explanation/water-fit-sbc.png] [--json /tmp/sbc.json]
    python bench/water_fit_sbc.py --from-json a.json b.json [--plot ...]

Each trial draws a water and k inside the fit's prior (uwlab.calibrate.fit_sbc.TRUTH_BOX),
renders 3 board frames and one open-water frame with uwlab's model (fixtures/calib_sessions
rig resampled to ``--width``), multiplies each pixel by 1 + model_error N(0, 1), adds the
sensor noise and runs the fit with its defaults. Prints per parameter the coverage of the
68 % and 95 % intervals with its binomial sd (target 68 +- 7 %, 95 +- 4 % at 50 trials)
and the rank counts per quintile, and writes the rank histograms and coverage to
``--plot``. The number printed against a baseline is the coverage of the nominal level
(ratio 1 is calibrated). Two processes: ``--seed0 1000 --trials 25 --json a.json`` and
``--seed0 1025 --trials 25 --json b.json``, then ``--from-json a.json b.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from uwlab.calibrate.fit_sbc import SbcTrial, coverage, run_sbc, scaled_rig
from uwlab.scene import load_board, load_rig

HERE = Path(__file__).resolve().parents[1] / "fixtures" / "calib_sessions"


def plot(trials: list[SbcTrial], path: Path, width: int, model_error: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(trials[0].rank)
    cov = coverage(trials)
    n = len(trials)
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5))
    ax = axes[0]
    bins = 10
    for i, name in enumerate(names):
        ranks = np.array([t.rank[name] for t in trials])
        h, _ = np.histogram(ranks, bins=bins, range=(0, 1))
        ax.bar(i + (np.arange(bins) + 0.5) / bins * 0.9 - 0.45, h, width=0.9 / bins, color="C0")
    exp = n / bins
    sd = np.sqrt(n / bins * (1 - 1 / bins))
    ax.axhspan(exp - 2 * sd, exp + 2 * sd, color="0.85", zorder=0)
    ax.axhline(exp, color="0.5", lw=0.8)
    ax.set_ylim(bottom=0)
    ax.set_xticks(range(len(names)), names)
    ax.set_ylabel("trials per rank decile")
    ax.set_title(
        f"SBC of the water fit: {n} sessions (3 board + 1 open-water frame, {width} px, "
        f"model error {model_error:.0%} per pixel); ranks of the truth (uniform if calibrated, "
        "grey: +-2 sd)",
        fontsize=9,
    )
    ax = axes[1]
    x = np.arange(len(names))
    ax.bar(x - 0.2, [100 * cov[k][0] for k in names], 0.4, label="68 % interval")
    ax.bar(x + 0.2, [100 * cov[k][1] for k in names], 0.4, label="95 % interval")
    for lvl, tol, col in ((68, 7, "C0"), (95, 4, "C1")):
        ax.axhspan(lvl - tol, lvl + tol, color=col, alpha=0.15)
        ax.axhline(lvl, color=col, lw=0.8)
    ax.set_xticks(x, names)
    ax.set_ylim(0, 101)
    ax.set_ylabel("coverage [%]")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--width", type=int, default=96)
    ap.add_argument("--model-error", type=float, default=0.01)
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--plot", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None, help="trials so far, after each")
    ap.add_argument(
        "--from-json",
        type=Path,
        nargs="+",
        default=None,
        help="no new trials: summarise and plot these runs' trials",
    )
    args = ap.parse_args()
    rig = scaled_rig(load_rig(HERE / "rig.toml"), args.width)
    board = load_board(HERE / "board.toml")
    t0 = time.perf_counter()
    done: list[SbcTrial] = []

    def say(i: int, n: int, tr: SbcTrial) -> None:
        el = time.perf_counter() - t0
        done.append(tr)
        if args.json is not None:  # after every trial: a partial run is not lost
            args.json.write_text(json.dumps([t.__dict__ for t in done], indent=1))
        print(
            f"trial {i}/{n}: {tr.seconds:.0f} s, {tr.n_steps} steps ({tr.tau_multiple:.0f} tau), "
            f"model error {tr.model_error:.2%}, per pixel {tr.pixel_error:.2%}, in 95 %: "
            f"{sum(tr.in95.values())}/{len(tr.in95)}; about {el / i * (n - i):.0f} s left",
            file=sys.stderr,
            flush=True,
        )

    if args.from_json:
        trials = [SbcTrial(**d) for f in args.from_json for d in json.loads(f.read_text())]
    else:
        trials = run_sbc(
            rig, board, args.trials, seed0=args.seed0, model_error=args.model_error, progress=say
        )
    cov = coverage(trials)
    n = len(trials)
    sd68, sd95 = (100 * np.sqrt(p * (1 - p) / n) for p in (0.68, 0.95))
    cpu = [t.cpu_seconds for t in trials if np.isfinite(t.cpu_seconds)]
    print(
        f"SBC: {n} trials, {time.perf_counter() - t0:.0f} s"
        + (f"; median {np.median(cpu):.1f} CPU-s a trial" if cpu else "")
    )
    print(
        f"binomial sd of a calibrated coverage at {n} trials: 68 %: {sd68:.1f}, 95 %: {sd95:.1f}"
        " points; issue band 68 +- 7, 95 +- 4"
    )
    print(
        f"{'parameter':12s} {'68 %':>6s} {'95 %':>6s}  (ratio to nominal)  in band  "
        "ranks per quintile"
    )
    for name, (c68, c95) in cov.items():
        ok68 = abs(100 * c68 - 68) <= 7
        ok95 = abs(100 * c95 - 95) <= 4
        q, _ = np.histogram([t.rank[name] for t in trials], bins=5, range=(0, 1))
        print(
            f"{name:12s} {100 * c68:5.0f}% {100 * c95:5.0f}%  ({c68 / 0.68:.2f}, {c95 / 0.95:.2f})"
            f"        {'yes' if ok68 else 'NO ':3s} {'yes' if ok95 else 'NO ':3s}  "
            + " ".join(f"{v:2d}" for v in q)
        )
    all68 = np.mean([v[0] for v in cov.values()])
    all95 = np.mean([v[1] for v in cov.values()])
    print(f"{'all':12s} {100 * all68:5.1f}% {100 * all95:5.1f}%  (pooled over parameters)")
    clean = [t for t in trials if not t.warnings]
    if 0 < len(clean) < n:
        cc = coverage(clean)
        print(
            f"{n - len(clean)} of {n} fits warned (MAP window, short chain); the {len(clean)} "
            f"others: pooled {100 * np.mean([v[0] for v in cc.values()]):.1f}% "
            f"{100 * np.mean([v[1] for v in cc.values()]):.1f}%"
        )
        for t in trials:
            if t.warnings:
                print(f"  warned: {t.warnings[0]}")
    miss = {k: sum(not t.in95[k] for t in trials) for k in cov}
    print(
        "misses of the 95 % interval per parameter: "
        + ", ".join(f"{k} {v}" for k, v in miss.items())
    )
    pp = [t.predictive_inside95 for t in trials if np.isfinite(t.predictive_inside95)]
    if pp:
        print(
            f"held-back observations inside their 95 % posterior-predictive interval: "
            f"median {np.median(pp):.1%}, range {min(pp):.1%} .. {max(pp):.1%}"
        )
    zs = [t for t in trials if t.z]
    if zs:
        print(
            f"z = (posterior mean - truth) / posterior sd, sd over the {len(zs)} trials "
            "(1 if the intervals are as wide as the errors): "
            + ", ".join(f"{k} {np.std([t.z[k] for t in zs], ddof=1):.2f}" for k in cov)
            + f"; pooled rms {np.sqrt(np.mean([[t.z[k] ** 2 for k in cov] for t in zs])):.2f}"
        )
    me = [t.model_error for t in trials]
    px = [t.pixel_error for t in trials if np.isfinite(t.pixel_error)]
    print(
        f"estimated coherent model error: median {np.median(me):.2%}"
        + (f"; per-pixel error: median {np.median(px):.2%}" if px else "")
        + f" (injected: {args.model_error:.2%} per pixel, independent between pixels)"
    )
    print(
        f"chains: median {np.median([t.n_steps for t in trials]):.0f} steps, "
        f"min {min(t.tau_multiple for t in trials):.0f} tau after burn-in"
    )
    if args.plot is not None:
        plot(trials, args.plot, args.width, args.model_error)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
