"""Measurement: backscatter against light separation, for two waters (docs demonstration).

    python bench/lights_separation.py [--width 80] [--distance 1.5]

Two spot lights (beam 25 deg, cutoff 40 deg, 25 W/sr each) at x = -s/2 and +s/2 beside
the camera, aimed at the centre of a uniform wall (albedo 0.5) at --distance, the tank
camera (640x480, f = 600 px) resampled to --width. For each separation s the full
single-scattering model (uwlab.model.render, all four components) gives the mean over
the view of the backscatter B, of the albedo-carrying signal S = total - B, and the
contrast objective of uwlab.design (mean of S / (S + B)). Waters: the example tank water
(HG g = 0.9, c = 0.55 / 0.37 / 0.40 1/m) and Jerlov III (Fournier-Forand fitted to
Petzold, c = 1.07 / 1.11 / 1.33 1/m). Prints one table per water (G channel) and the
ratio of the backscatter at each separation to that at the smallest.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uwlab.design.lights import scaled_camera
from uwlab.design.models import render_scene
from uwlab.optics import HenyeyGreenstein, Water, water_from_preset
from uwlab.scene import Camera, Light, Plane, Rig, Scene, SpotProfile

SEPARATIONS = (0.1, 0.2, 0.4, 0.6, 0.8, 1.0)


def waters() -> dict[str, Water]:
    tank = Water(np.array([0.35, 0.12, 0.10]), np.array([0.20, 0.25, 0.30]), HenyeyGreenstein(0.9))
    return {"tank (HG 0.9)": tank, "Jerlov III (FF)": water_from_preset("jerlov-III")}


def scene_for(sep: float, water: Water, width: int, distance: float) -> Scene:
    cam = scaled_camera(Camera(640, 480, 600.0, 600.0, 319.5, 239.5), width)
    spot = SpotProfile(np.radians(25.0), np.radians(40.0))
    lights = [
        Light(np.array([-sep / 2, 0, 0]), np.array([sep / 2, 0, distance]), np.full(3, 25.0),
              spot, "port"),
        Light(np.array([sep / 2, 0, 0]), np.array([-sep / 2, 0, distance]), np.full(3, 25.0),
              spot, "starboard"),
    ]  # fmt: skip
    wall = Plane(np.array([0, 0, distance]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]),
                 (6.0, 4.0), albedo=np.full(3, 0.5))  # fmt: skip
    return Scene(Rig(cam, lights, None), water, [wall])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=80)
    ap.add_argument("--distance", type=float, default=1.5)
    args = ap.parse_args()
    t0 = time.perf_counter()
    for name, water in waters().items():
        print(f"\n{name}: wall at {args.distance} m, G channel, means over the view")
        print("separation_m  backscatter   signal      B/S      contrast  B/B(0.1 m)")
        b_ref = None
        for sep in SEPARATIONS:
            r = render_scene(scene_for(sep, water, args.width, args.distance))
            b = r["backscatter"][..., 1].astype(np.float64)
            s = r["total"][..., 1].astype(np.float64) - b
            contrast = float(np.mean(s / (s + b)))
            b_ref = b_ref or float(b.mean())
            print(f"{sep:10.2f}  {b.mean():11.4g}  {s.mean():9.4g}  {b.mean() / s.mean():7.4f}"
                  f"  {contrast:8.4f}  {b.mean() / b_ref:8.3f}")  # fmt: skip
    print(f"\n{time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
