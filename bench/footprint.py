"""Cost of the pixel footprint (issue 10 item 6): render time with the box-filtered
albedo and radiance maps against the pixel-centre point sample, same process, same
scenes as ``bench/simulate.py`` (target: overhead below 10 % of the render).

The baseline switches off :func:`uwlab.model.geometry.footprint_textures` (trace keeps the
point-sampled texture, as before issue 10 item 6); silhouette pixels are the same in both
(a few hundred pixels, box-filtered by exact cell covers). Times are process CPU seconds
(all threads), best of ``--repeat``, after a warm-up; the footprint kernel's own time on
every pixel is printed too.

Usage: python bench/footprint.py [--size 1280x800] [--scenes fronto-hg,tilted-hg]
       [--repeat 3] [--orders single]
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Iterator

from simulate import bench_scene, time_render  # bench/ is the script's directory

from uwlab.model import geometry
from uwlab.scene.footprint import pixel_corners, plane_footprint
from uwlab.scene.surfaces import Plane


@contextlib.contextmanager
def point_sampled() -> Iterator[None]:
    """Trace without the footprint means (the texture at the pixel centre)."""
    orig = geometry.footprint_textures
    setattr(geometry, "footprint_textures", lambda *a, **k: None)  # noqa: B010
    try:
        yield
    finally:
        setattr(geometry, "footprint_textures", orig)  # noqa: B010


def kernel_time(name: str, w: int, h: int, repeat: int) -> float:
    """CPU seconds of the footprint of every pixel on the scene's first plane."""
    scene = bench_scene(name, w, h)
    plane = scene.surfaces[0]
    assert isinstance(plane, Plane)
    plane_footprint(plane, scene.camera)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        plane_footprint(plane, scene.camera, corners=pixel_corners(scene.camera))
        best = min(best, time.process_time() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1280x800")
    ap.add_argument("--scenes", default="fronto-hg,tilted-hg")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--orders", default="single", choices=("single", "multiple"))
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    print(f"{w}x{h} RGB, orders = {args.orders}, cpu seconds, best of {args.repeat}")
    print(f"  {'scene':<12}{'point':>9}{'footprint':>11}{'ratio':>8}{'trace':>16}{'kernel':>9}")
    for name in args.scenes.split(","):
        scene = bench_scene(name, w, h)
        with point_sampled():
            _, base = time_render(scene, args.repeat, orders=args.orders)
        _, new = time_render(scene, args.repeat, orders=args.orders)
        k = kernel_time(name, w, h, args.repeat)
        ratio = new["total"] / base["total"]
        tr = f"{base['trace']:.3f}->{new['trace']:.3f}"
        print(
            f"  {name:<12}{base['total']:>9.3f}{new['total']:>11.3f}{ratio:>8.3f}{tr:>16}{k:>9.3f}",
            flush=True,
        )
    print("ratio = footprint / point-sampled render (target < 1.10)")


if __name__ == "__main__":
    main()
