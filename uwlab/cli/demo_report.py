"""The demo's summary.json (true vs recovered values) and report.html (pictures)."""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["albedo_truth", "summarise", "write_report"]


def albedo_truth(camera: Any, board: Any, rvec: Any, tvec: Any) -> NDArray[np.float64]:
    """True albedo (H, W, C) of the board seen through ``camera``; NaN off the board."""
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))
    n, t = R[:, 2], np.asarray(tvec, np.float64).reshape(3)
    d = camera.rays()
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (n @ t) / (d @ n)
    ok = np.isfinite(s) & (s > 0)
    local = (d * np.where(ok, s, 0.0)[..., None] - t) @ R
    alb = np.asarray(board.albedo(local[..., 0], local[..., 1]), np.float64)
    alb[~ok] = np.nan
    return alb


def _rel(a: float, b: float) -> float:
    return float(a / b - 1.0)


def summarise(out: Path, calib: Path, *, quick: bool) -> dict[str, Any]:
    """True and recovered values of a finished demo run in ``out``."""
    from uwlab.capture import iter_frames
    from uwlab.optics import load_water_file
    from uwlab.scene import load_rig
    from uwlab.scene.board_file import load_board

    hw = load_rig(out / "plans" / "hardware-rig.toml")
    cam = load_rig(out / "camera.toml").camera
    true_c = hw.camera
    camera = {
        "true": {"fx": true_c.fx, "fy": true_c.fy, "cx": true_c.cx, "cy": true_c.cy,
                 "dist": list(true_c.dist)},
        "recovered": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
                      "dist": list(cam.dist)},
        "fx_rel_error": _rel(cam.fx, true_c.fx),
        "fy_rel_error": _rel(cam.fy, true_c.fy),
        "cx_error_px": cam.cx - true_c.cx,
        "cy_error_px": cam.cy - true_c.cy,
    }  # fmt: skip
    w_true, _ = load_water_file(calib / "demo" / "water.toml")
    w_fit, post = load_water_file(out / "water-fit.toml")
    ch = list(w_true.channels)
    c_true = np.asarray(w_true.absorption) + np.asarray(w_true.scattering)
    c_fit = np.asarray(w_fit.absorption) + np.asarray(w_fit.scattering)
    cal_rig = load_rig(out / "rig-calibrated.toml")
    k_true = np.asarray(hw.sensor.k if hw.sensor is not None else [], np.float64)
    k_fit = np.asarray(cal_rig.sensor.k if cal_rig.sensor is not None else [], np.float64)
    water = {
        "channels": ch,
        "c_true": dict(zip(ch, c_true.tolist(), strict=True)),
        "c_fit": dict(zip(ch, c_fit.tolist(), strict=True)),
        "c_rel_error": {c: _rel(f, t) for c, f, t in zip(ch, c_fit, c_true, strict=True)},
        "k_rel_error": {c: _rel(f, t) for c, f, t in zip(ch, k_fit, k_true, strict=True)},
        "warnings": list((post or {}).get("sampler", {}).get("warnings", [])),
    }
    board = load_board(out / "sessions" / "survey" / "board.toml")
    images: dict[str, Any] = {}
    for path, side in iter_frames(out / "sessions" / "survey"):
        stem = path.name.rsplit(".", 1)[0]
        res = out / "restored" / f"{stem}.albedo.npy"
        if not res.is_file():
            images[path.name] = {"status": "not restored"}
            continue
        alb = np.load(res)
        truth = albedo_truth(hw.camera, board, side["target"]["rvec"], side["target"]["tvec"])
        both = np.isfinite(alb) & np.isfinite(truth)
        white = both & (truth > 0.5)
        rside = json.loads((out / "restored" / f"{stem}.json").read_text())
        images[path.name] = {
            "exposure_s": side["exposure_s"],
            "gain": side["gain"],
            "exposure_used_s": rside["inputs"]["exposure_s"],
            "gain_used": rside["inputs"]["gain"],
            "albedo_rmse": float(np.sqrt(np.mean((alb[both] - truth[both]) ** 2))),
            "white_median": float(np.median(alb[white])) if white.any() else None,
            "white_true": float(np.median(truth[white])) if white.any() else None,
            "pixels_scored": int(both.all(axis=-1).sum()),
            "warnings": rside.get("warnings", []),
        }
    restore = {
        "method": json.loads((out / "restored" / "restore-config.json").read_text())["method"],
        "albedo_rmse": {k: v.get("albedo_rmse") for k, v in images.items()},
        "images": images,
    }
    return {
        "schema": "uwlab.demo-summary/1",
        "quick": quick,
        "camera": camera,
        "water": water,
        "restore": restore,
    }


def _save_png(path: Path, rgb: NDArray[np.uint8]) -> None:
    import cv2

    from uwlab.io.atomic import write_atomic

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if ok:
        write_atomic(path, buf.tobytes())


def _table(rows: Sequence[tuple[str, ...]]) -> str:
    head, *body = rows
    out = ["<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"]
    out += ["<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in body]
    return "\n".join(out + ["</table>"])


def write_report(out: Path, summary: dict[str, Any]) -> None:
    """DIR/summary.json and DIR/report.html (tables, survey frames beside their albedo)."""
    from uwlab.io.atomic import write_text_atomic
    from uwlab.io.jsonsafe import dumps

    write_text_atomic(out / "summary.json", dumps(summary, indent=2) + "\n")
    cam, wat, res = summary["camera"], summary["water"], summary["restore"]
    parts = [
        "<!doctype html><meta charset='utf-8'><title>uwlab demo</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
        "td,th{padding:2px 8px;border-bottom:1px solid #ccc}img{max-width:100%}</style>",
        "<h1>uwlab lab pipeline demo</h1>",
        "<p>Simulated devices; every number compares a recovered value with the "
        "simulation's truth. Raw data stay in <code>sessions/</code> and "
        "<code>restored/</code>.</p>",
        "<h2>Camera calibration</h2>",
        _table(
            [("parameter", "true", "recovered", "error")]
            + [
                (
                    k,
                    f"{cam['true'][k]:.2f}",
                    f"{cam['recovered'][k]:.2f}",
                    f"{100 * cam['fx_rel_error' if k == 'fx' else 'fy_rel_error']:+.2f} %"
                    if k in ("fx", "fy")
                    else f"{cam[k + '_error_px']:+.2f} px",
                )
                for k in ("fx", "fy", "cx", "cy")
            ]
        ),  # fmt: skip
        "<h2>Water fit</h2>",
        _table(
            [("channel", "c true [1/m]", "c fitted [1/m]", "c error", "k error")]
            + [
                (
                    c,
                    f"{wat['c_true'][c]:.3f}",
                    f"{wat['c_fit'][c]:.3f}",
                    f"{100 * wat['c_rel_error'][c]:+.1f} %",
                    f"{100 * wat['k_rel_error'][c]:+.1f} %",
                )
                for c in wat["channels"]
            ]
        ),  # fmt: skip
        (
            "<p>Fit figures: <a href='water-report/'>water-report/</a></p>"
            if (out / "water-report").is_dir()
            else "<p>Fit figures: not drawn (run <code>uwlab demo --fit-figures</code>).</p>"
        ),
        f"<h2>Restored survey ({html.escape(str(res['method']))})</h2>",
        "<p>Left: the frame (display rendering, magenta = saturated); right: the restored "
        "albedo (sRGB).</p>",
    ]
    rows = [("image", "exposure", "gain", "albedo RMSE", "white median (true)")]
    pictures = []
    for name, r in res["images"].items():
        if "albedo_rmse" not in r:
            rows.append((name, "-", "-", r.get("status", ""), "-"))
            continue
        wm = (
            "-" if r["white_median"] is None else f"{r['white_median']:.3f} ({r['white_true']:.2f})"
        )
        rows.append(
            (name, f"{1000 * r['exposure_s']:.2f} ms", f"{r['gain']:g}",
             f"{r['albedo_rmse']:.4f}", wm)
        )  # fmt: skip
        cmp_png = out / "restored" / f"{name.rsplit('.', 1)[0]}.compare.png"
        if cmp_png.is_file():
            pictures.append(f"<p>{html.escape(name)}<br><img src='restored/{cmp_png.name}'></p>")
    parts += [_table(rows), *pictures]
    t = summary.get("timing_s", {})
    parts.append("<h2>Timing</h2>")
    parts.append(_table([("step", "s")] + [(k, f"{v:.1f}") for k, v in t.items()]))
    write_text_atomic(out / "report.html", "\n".join(parts) + "\n")
