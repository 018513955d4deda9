"""Benchmark: the water fit's first surrogate table with main's blur operator and with this
one, in the same process (issue 9 item 4, issue 12 item 2).

    python bench/blur_fit.py [--frames 6] [--size 480x360]

Simulates ``bench/calibrate.py``'s session (its rig scaled to ``--size``, board, water and
poses), registers and bins it as ``uwlab calibrate water`` does, then builds the fit's
first surrogate table twice: with main's ``BlurOperator`` at e21c204
(``bench/_blur_build_baseline.py``, every kernel parallel as on main) and with this
branch's (the geometry cache cleared first). Prints CPU seconds of each table, of the
operator builds inside it, their ratios and the largest difference between the two
tables (they hold logs).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _blur_build_baseline as old  # noqa: E402
import calibrate as cb  # noqa: E402

from uwlab.calibrate import fit_model, fit_start  # noqa: E402
from uwlab.calibrate.fit_frames import prepare_frames  # noqa: E402
from uwlab.calibrate.fit_sbc import scaled_rig  # noqa: E402
from uwlab.calibrate.fit_sim import centred_tvec, pose_from_rt, simulate_frames  # noqa: E402
from uwlab.calibrate.water_fit import FitOptions, fit_water  # noqa: E402
from uwlab.model import blur_geometry  # noqa: E402
from uwlab.model import blur_kernels as bk  # noqa: E402
from uwlab.scene import load_board, load_rig, load_water  # noqa: E402

NEW = fit_model.BlurOperator
ORIG = fit_start.build_surrogate


class _Done(Exception):
    pass


def _arrays(sur: Any) -> list[np.ndarray]:
    out: list[np.ndarray] = []

    def walk(v: Any) -> None:
        if isinstance(v, np.ndarray) and v.dtype.kind == "f":
            out.append(v)
        elif isinstance(v, list | tuple):
            for x in v:
                walk(x)

    for v in vars(sur).values():
        walk(v)
    return out


def _twice(*a: Any, **k: Any) -> Any:
    rec = {"cpu": 0.0, "n": 0}

    def timed(cls: Any) -> Any:
        def make(*args: Any, **kw: Any) -> Any:
            t0 = time.process_time()
            op = cls(*args, **kw)
            rec["cpu"] += time.process_time() - t0
            rec["n"] += 1
            return op

        return make

    res = {}
    for name, cls in (("main", old.BlurOperator), ("branch", NEW)):
        blur_geometry.clear_cache()
        bk.SERIAL_PIXELS = 0 if name == "main" else 100_000  # main: every kernel parallel
        fit_model.BlurOperator = timed(cls)  # type: ignore[misc]
        rec.update(cpu=0.0, n=0)
        t0 = time.process_time()
        sur = ORIG(*a, **k)
        res[name] = (time.process_time() - t0, rec["cpu"], rec["n"], sur)
        print(
            f"surrogate table with {name}'s blur: {res[name][0]:.1f} CPU-s, of which "
            f"{int(rec['n'])} operator builds {rec['cpu']:.1f}",
            flush=True,
        )
    fit_model.BlurOperator = NEW  # type: ignore[misc]
    d = 0.0
    for x, y in zip(_arrays(res["branch"][3]), _arrays(res["main"][3]), strict=True):
        fin = np.isfinite(x) & np.isfinite(y)
        if fin.any():
            d = max(d, float(np.max(np.abs(x - y)[fin])))
    print(
        f"ratios branch / main: table {res['branch'][0] / res['main'][0]:.2f}, operator "
        f"builds {res['branch'][1] / res['main'][1]:.2f}; largest table difference {d:.1e}",
        flush=True,
    )
    raise _Done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--size", default="480x360")
    args = ap.parse_args()
    w_px, h_px = (int(v) for v in args.size.lower().split("x"))
    rig = scaled_rig(load_rig(cb.HERE / "rig.toml"), w_px, h_px)
    water = load_water(cb.HERE / "water.toml")
    board = load_board(cb.HERE / "board.toml")
    poses = [pose_from_rt(rv, centred_tvec(board, d, rv)) for d, rv in cb.POSES[: args.frames]]
    frames_in, _ = simulate_frames(
        rig, water, board, poses, exposures_s=cb.EXPOSURES[: args.frames], rng=1
    )
    sensor = rig.sensor
    assert sensor is not None  # the session's rig has one
    frames, _, fcam = prepare_frames(frames_in, board, rig.camera, dataclasses.replace(sensor))
    print(f"{len(frames)} frames, fit resolution {fcam.width}x{fcam.height}", flush=True)
    opts = FitOptions(
        seed=1,
        k_ref=np.asarray(sensor.k),
        board_shadow=False,
        orders=rig.orders or "multiple",
    )
    fit_start.build_surrogate = _twice  # type: ignore[assignment]
    try:
        fit_water(frames, board, fcam, opts)
    except _Done:
        pass
    finally:
        fit_start.build_surrogate = ORIG


if __name__ == "__main__":
    main()
