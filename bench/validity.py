"""Where the model holds: the paper's figures 7 and 8 redone against every order (issue 10).

    python bench/validity.py [--out docs/explanation/validity.png] [NAME ...]

For every reference under ``fixtures/multiple/`` (reftrace, every order tagged; see
``fixtures/multiple/make_references.py``) it renders the scene with uwlab (single and
multiple) and prints, on 8 x 8 block means over all channels:

* the share of the all-orders image that is unscattered (direct), once scattered
  (backscatter + blur + illumination scatter) and scattered two or more times;
* single model / all orders - 1 and multiple model / all orders - 1 (median |.|, p90 |.|,
  median signed), and the multiple term alone against the reference's higher orders;
* per component, uwlab's single-scattering components against the matching tags;
* the multiple model with every order of the forward peak's spread
  (``uwlab.model.multiple.PEAK_ORDERS``, off by default; the "multiple model" columns
  are the model with one peak scattering) against all orders;
* the multiple model with the volume light's second wide-angle scattering explicit
  (``uwlab.model.multiple.DOUBLE_BACKSCATTER``, off by default), alone and with every
  peak order, against all orders; where the reference has a black-plane render
  (``black_blocks.npy``: the volume light alone), the model's volume light against it.

and draws ``validity.png``: top row (figure 7) the share of each order against optical
depth for the paper's set-up (the validation scenes: plane at 1.5 m, fronto-parallel or
tilted by 35 deg, HG 0.9 and Fournier-Forand) and the tank set-up (the example tank rig,
Petzold water), bottom row (figure 8) the error of the single and of the multiple model
against all orders (and against Mitsuba's all orders where ``mitsuba_blocks.npy`` exists).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

import uwlab.model.multiple as mm
from uwlab.model import render
from uwlab.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]
FIX = ROOT / "fixtures" / "multiple"
BLOCK = 8
SETUPS = {
    "paper set-up, HG g = 0.9": "fronto-hg",
    "paper set-up, Fournier-Forand": "fronto-ff",
    "paper set-up tilted 35 deg, HG": "tilted-hg",
    "paper set-up tilted 35 deg, FF": "tilted-ff",
    "tank set-up, Petzold": "tank-petzold",
}


def block_means(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    t = img[: h // BLOCK * BLOCK, : w // BLOCK * BLOCK].astype(np.float64)
    return t.reshape(h // BLOCK, BLOCK, w // BLOCK, BLOCK, -1).mean(axis=(1, 3))


def _err(model: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    r = (model / ref - 1).ravel()
    return {
        "median": float(np.median(np.abs(r))),
        "p90": float(np.percentile(np.abs(r), 90)),
        "bias": float(np.median(r)),
    }


def evaluate(name: str) -> dict[str, object]:
    """Statistics of one reference scene (see the module docstring)."""
    blocks = np.load(FIX / name / "blocks.npy").astype(np.float64)
    tags = blocks.mean(axis=0)  # (by, bx, 8, C)
    ref_all = tags.sum(axis=2)
    noise = np.abs(blocks[0].sum(axis=2) - blocks[1].sum(axis=2)) / 2 / ref_all
    scene = load_scene(FIX / name / "scene.toml")
    default = mm.PEAK_ORDERS, mm.DOUBLE_BACKSCATTER
    try:
        mm.PEAK_ORDERS, mm.DOUBLE_BACKSCATTER = False, False  # "multiple model": one peak
        r = {k: block_means(v) for k, v in render(scene, orders="multiple").items()}
    finally:
        mm.PEAK_ORDERS, mm.DOUBLE_BACKSCATTER = default
    switched = {}
    for key, peak, double in (
        ("peak_orders", True, False),
        ("double", False, True),
        ("double_peak", True, True),
    ):
        mm.PEAK_ORDERS, mm.DOUBLE_BACKSCATTER = peak, double
        try:
            switched[key] = block_means(render(scene, orders="multiple")["total"])
        finally:
            mm.PEAK_ORDERS, mm.DOUBLE_BACKSCATTER = default
    volume = None
    if (FIX / name / "black_blocks.npy").is_file():  # the plane black: volume light only
        from uwlab.model.components import Quadrature
        from uwlab.model.geometry import trace

        black = np.load(FIX / name / "black_blocks.npy").astype(np.float64).mean(axis=0)
        geom = trace(scene)
        volume = {}
        for key, double in (("one order", False), ("two orders", True)):
            parts = mm.AllOrdersAssembly(scene, geom, Quadrature(), double_backscatter=double)
            bs = block_means(parts.backscatter.reshape(*geom.shape, -1))
            volume[key] = _err(bs, black.sum(axis=2))
    single = r["total"] - r["multiple"]
    ref_multi = tags[:, :, 5] + tags[:, :, 6] + tags[:, :, 7]
    tau = float(name.rsplit("tau", 1)[1])
    comps = {
        "direct": (r["direct"], tags[:, :, 1]),
        "backscatter": (r["backscatter"], tags[:, :, 2]),
        "blur+isc": (r["blur"] + r["illumination_scatter"], tags[:, :, 3] + tags[:, :, 4]),
    }
    mitsuba = None
    if (FIX / name / "mitsuba_blocks.npy").is_file():  # every order, Mitsuba 3 (max_depth -1)
        mi = np.load(FIX / name / "mitsuba_blocks.npy").astype(np.float64)
        mitsuba = {"vs_reftrace": _err(mi, ref_all), "model": _err(r["total"], mi)}
    return {
        "name": name,
        "tau": tau,
        "mitsuba": mitsuba,
        "noise": float(np.median(noise)),
        "share": {
            "direct": float(tags[:, :, 1].sum() / ref_all.sum()),
            "single": float(tags[:, :, 2:5].sum() / ref_all.sum()),
            "multiple": float(ref_multi.sum() / ref_all.sum()),
        },
        "model_share": {
            "direct": float(r["direct"].sum() / ref_all.sum()),
            "single": float((single - r["direct"]).sum() / ref_all.sum()),
            "multiple": float(r["multiple"].sum() / ref_all.sum()),
        },
        "single": _err(single, ref_all),
        "multiple": _err(r["total"], ref_all),
        "peak_orders": _err(switched["peak_orders"], ref_all),
        "double": _err(switched["double"], ref_all),
        "double_peak": _err(switched["double_peak"], ref_all),
        "volume": volume,
        "multiple_term": _err(r["multiple"], ref_multi),
        "components": {k: _err(m, ref) for k, (m, ref) in comps.items()},
    }


def table(rows: list[dict]) -> str:  # type: ignore[type-arg]
    out = [
        "| scene | MC noise | share direct / 1 / >=2 orders | single model: median, p90, bias "
        "| multiple model: median, p90, bias | multiple term alone: median, bias "
        "| single components vs tags (median): direct, backsc., blur+isc "
        "| every peak order: median, p90, bias "
        "| volume's 2nd order: median, p90, bias | both: median, p90, bias |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s, m, t, c = r["single"], r["multiple"], r["multiple_term"], r["components"]
        po = r["peak_orders"]
        sh = r["share"]
        out.append(
            f"| {r['name']} | {r['noise']:.1%} "
            f"| {sh['direct']:.2f} / {sh['single']:.2f} / {sh['multiple']:.2f} "
            f"| {s['median']:.1%}, {s['p90']:.1%}, {s['bias']:+.1%} "
            f"| {m['median']:.1%}, {m['p90']:.1%}, {m['bias']:+.1%} "
            f"| {t['median']:.1%}, {t['bias']:+.1%} "
            f"| {c['direct']['median']:.1%}, {c['backscatter']['median']:.1%}, "
            f"{c['blur+isc']['median']:.1%} "
            f"| {po['median']:.1%}, {po['p90']:.1%}, {po['bias']:+.1%} "
            + "".join(
                f"| {r[k]['median']:.1%}, {r[k]['p90']:.1%}, {r[k]['bias']:+.1%} "
                for k in ("double", "double_peak")
            )
            + "|"
        )
    return "\n".join(out).replace("%", " %")


def plot(rows: list[dict], path: Path) -> None:  # type: ignore[type-arg]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(SETUPS), figsize=(3.6 * len(SETUPS), 7.0), sharex=True)
    colours = {"direct": "tab:blue", "single": "tab:orange", "multiple": "tab:red"}
    labels = {"direct": "unscattered", "single": "scattered once", "multiple": "twice or more"}
    for j, (title, prefix) in enumerate(SETUPS.items()):
        sel = [r for r in rows if r["name"].startswith(prefix + "-")]
        sel.sort(key=lambda r: r["tau"])
        if not sel:
            continue
        tau = [r["tau"] for r in sel]
        ax = axes[0, j]
        for k in ("direct", "single", "multiple"):
            ax.plot(tau, [r["share"][k] for r in sel], "o-", color=colours[k], label=labels[k])
            ax.plot(tau, [r["model_share"][k] for r in sel], "x--", color=colours[k])
        ax.set_title(title, fontsize=10)
        ax.set_ylabel("share of the all-orders image")
        ax.set_ylim(0, 1)
        if j == 0:
            ax.legend(fontsize=8, title="reftrace (o), uwlab (x)", title_fontsize=8)
        ax = axes[1, j]
        ax.plot(tau, [r["single"]["bias"] for r in sel], "s-", label="single model: median")
        ax.plot(tau, [r["multiple"]["bias"] for r in sel], "o-", label="multiple model: median")
        ax.fill_between(
            tau,
            [-r["single"]["p90"] for r in sel],
            [-r["single"]["median"] for r in sel],
            color="tab:blue",
            alpha=0.15,
            label="single model: median to p90 |.|",
        )
        ax.plot(
            tau,
            [r["peak_orders"]["p90"] for r in sel],
            "^:",
            color="tab:purple",
            label="every peak order: p90 |.|",
        )
        mi = [r for r in sel if r["mitsuba"] is not None]
        if mi:
            ax.plot(
                [r["tau"] for r in mi],
                [r["mitsuba"]["model"]["bias"] for r in mi],
                "D",
                color="tab:green",
                label="multiple model / Mitsuba all orders - 1",
            )
        ax.fill_between(
            tau,
            [-r["multiple"]["p90"] for r in sel],
            [r["multiple"]["p90"] for r in sel],
            color="tab:orange",
            alpha=0.2,
            label="multiple model: p90 |.|",
        )
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel("optical depth on the axis (green)")
        ax.set_ylabel("model / all orders - 1 (8x8 blocks)")
        ax.set_ylim(-1, 0.3)
        if j == 0:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "explanation" / "validity.png")
    ap.add_argument("names", nargs="*")
    args = ap.parse_args()
    names = args.names or sorted(p.name for p in FIX.iterdir() if (p / "blocks.npy").is_file())
    rows = []
    for name in names:
        rows.append(evaluate(name))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(table(rows))
    for r in rows:
        vol: Any = r["volume"]
        if vol is not None:
            print(
                f"{r['name']} with its plane black (volume light only), model / all orders - 1: "
                + "; ".join(
                    f"{k}: median {v['median']:.1%}, p90 {v['p90']:.1%}, bias {v['bias']:+.1%}"
                    for k, v in vol.items()
                )
            )
    for r in rows:
        mi: Any = r["mitsuba"]
        if mi is not None:
            a, b = mi["vs_reftrace"], mi["model"]
            print(
                f"{r['name']}: Mitsuba all orders / reftrace - 1: median {a['median']:.1%}, "
                f"p90 {a['p90']:.1%}, bias {a['bias']:+.1%}; uwlab / Mitsuba - 1: median "
                f"{b['median']:.1%}, p90 {b['p90']:.1%}, bias {b['bias']:+.1%}"
            )
    plot(rows, args.out)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
