"""Regenerate the example dive of docs/how-to/restore-survey.md (deterministic).

    python calib/examples/dive/make_dive.py

Three camera RAW frames (``IMG_000N.dng``: RGGB, 16-bit, black 256, white 16383) of a flat
seafloor textured with ``calib/examples/tank/target.png`` (5 mm per texel), seen by
``rig.toml`` (160x120) through ``calib/examples/tank/water.toml`` at the altitude,
attitude, exposure and gain of ``nav.csv``. Each frame is rendered with the model
(single + multiple scattering), passed through the sensor model (shot and read noise)
and mosaiced; its depth map (the same plane, metres) is written to
``depth/IMG_000N.depth.npy``. Written with pidng, like fixtures/raw/make_fixtures.py.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
sys.path.insert(0, str(ROOT / "fixtures" / "raw"))

from make_fixtures import write_dng  # noqa: E402

from uwlab.model import render  # noqa: E402
from uwlab.optics import load_water_file  # noqa: E402
from uwlab.restore.geometry import plane_depth, read_nav, seafloor_normal  # noqa: E402
from uwlab.scene import Scene, load_rig  # noqa: E402
from uwlab.scene.surfaces import Plane  # noqa: E402
from uwlab.sensor import radiance_to_dn  # noqa: E402

#: RGGB CFA codes (0 = R, 1 = G, 2 = B) as the DNG tag wants them
RGGB = [0, 1, 1, 2]


def seafloor(nav, texture: np.ndarray) -> Plane:
    """The textured seafloor plane of one nav row (3 m x 2 m, centred on the optical axis)."""
    n = seafloor_normal(nav.roll_deg, nav.pitch_deg)
    centre = np.array([0.0, 0.0, -nav.altitude_m / n[2]])
    u = np.array([1.0, 0.0, 0.0]) - n[0] * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    v = v if v[1] > 0 else -v
    return Plane(
        center=centre, u_axis=u, v_axis=v, size=(3.0, 2.0), albedo=texture, name="seafloor"
    )


def main() -> None:
    rig = load_rig(HERE / "rig.toml")
    water, _ = load_water_file(ROOT / "calib" / "examples" / "tank" / "water.toml")
    bgr = cv2.imread(str(ROOT / "calib" / "examples" / "tank" / "target.png"), cv2.IMREAD_COLOR)
    texture = bgr[..., ::-1].astype(np.float64) / 255.0
    (HERE / "depth").mkdir(exist_ok=True)
    rng = np.random.default_rng(7)
    rows = {nav.image: nav for nav in read_nav(HERE / "nav.csv").values()}
    for name, nav in sorted(rows.items()):
        stem = name.rsplit(".", 1)[0]
        scene = Scene(rig=rig, water=water, surfaces=[seafloor(nav, texture)])
        total = render(scene)["total"]
        assert rig.sensor is not None and nav.exposure_s is not None and nav.gain is not None
        params = dataclasses.replace(
            rig.sensor, exposure_s=nav.exposure_s, gain_e=rig.sensor.gain_e * nav.gain
        )
        mosaic = radiance_to_dn(total, params, rng=rng, bayer="RGGB")
        write_dng(HERE / f"{stem}.dng", mosaic, bpp=16, pattern=RGGB, black=256, white=16383)
        depth = plane_depth(rig.camera, nav).astype(np.float32)
        np.save(HERE / "depth" / f"{stem}.depth.npy", depth)
        sat = float((mosaic >= 16383).mean())
        print(f"{stem}: DN {int(mosaic.min())}..{int(mosaic.max())}, saturated {sat:.2%}")


if __name__ == "__main__":
    main()
