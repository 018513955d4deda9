"""`uwlab rig`: write a new rig with calibration results (camera intrinsics, fitted k).

``uwlab rig set-camera RIG CAMERA --out NEW``
    the ``[camera]`` of ``CAMERA`` (``uwlab calibrate camera``'s camera.toml) into the rig.
``uwlab rig set-sensor RIG WATER --out NEW``
    the fitted k (``[posterior].k_<channel>`` medians of ``uwlab calibrate water``'s
    water.toml) into ``[sensor].k``, with ``k_source`` naming the water file.
``uwlab rig update RIG [--camera CAMERA] [--water WATER] --out NEW``
    both at once.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from uwlab.errors import InputError

HELP = "put calibration results (camera.toml, fitted k of water.toml) into a rig"


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("rig", help=HELP, description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="rig_command", required=True, metavar="WHAT")
    a = sub.add_parser("set-camera", help="calibrated intrinsics and distortion into the rig")
    a.add_argument("rig", help="rig.toml")
    a.add_argument("camera", help="camera.toml from `uwlab calibrate camera`")
    b = sub.add_parser("set-sensor", help="the fitted k of a water fit into [sensor].k")
    b.add_argument("rig", help="rig.toml")
    b.add_argument("water", help="water.toml from `uwlab calibrate water`")
    c = sub.add_parser("update", help="set-camera and set-sensor in one step")
    c.add_argument("rig", help="rig.toml")
    c.add_argument("--camera", help="camera.toml from `uwlab calibrate camera`")
    c.add_argument("--water", help="water.toml from `uwlab calibrate water`")
    for q in (a, b, c):
        q.add_argument("--out", required=True, help="the new rig.toml")
        q.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uwlab.optics import load_water_file
    from uwlab.scene import dump_rig, load_rig
    from uwlab.scene.rig_update import fitted_k, rig_with_camera, rig_with_k

    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise InputError(f"--out {out} exists (use --overwrite to replace it)")
    if not out.parent.exists():
        raise InputError(f"--out {out}: folder {out.parent} does not exist")
    camera = getattr(args, "camera", None)
    water = getattr(args, "water", None)
    if args.rig_command == "update" and camera is None and water is None:
        raise InputError("give --camera and/or --water")
    rig = load_rig(args.rig)
    if rig.sensor is not None and rig.sensor.flat is not None:
        raise InputError(f"{args.rig}: a rig with a flat field is not supported here yet")
    changes = []
    if camera is not None:
        cal = load_rig(camera)
        rig = rig_with_camera(rig, cal.camera, name=camera)
        c = cal.camera
        changes.append(f"camera fx {c.fx:.2f} fy {c.fy:.2f} cx {c.cx:.2f} cy {c.cy:.2f}")
    if water is not None:
        w, posterior = load_water_file(water)
        k = fitted_k(posterior, tuple(w.channels), name=water)
        rig = rig_with_k(rig, k, source=str(Path(water).resolve()))
        changes.append("k " + ", ".join(f"{x:.4g}" for x in k))
    dump_rig(rig, out)
    print(f"wrote {out}: " + "; ".join(changes))
    return 0
