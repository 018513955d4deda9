"""Fixtures of the capture tests: a stand-in renderer, small plans, firmware servers."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from uwlab.scene.scene import Scene

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "fixtures" / "capture"


def standin_render(scene: Scene) -> dict[str, np.ndarray]:
    """Direct light only: Lambertian surfaces lit by point lights through Beer-Lambert water.

    L = albedo/pi * sum_l I_l rel_l cos(theta_s) / d_l^2 * exp(-c (d_l + t)) per pixel.
    Independent of uwlab.model (the tests only need a physically sensible, light-dependent
    radiance).
    """
    cam = scene.camera
    dirs = cam.rays().reshape(-1, 3)
    c = scene.water.extinction
    nc = scene.n_channels
    hit = None
    for s in scene.surfaces:
        h = s.intersect(dirs, nc)
        if hit is None:
            hit = h
        else:
            hit.merge_nearest(h)
    out = np.zeros((dirs.shape[0], nc))
    if hit is not None:
        ok = np.isfinite(hit.t)
        p = dirs[ok] * hit.t[ok, None]
        for light in scene.lights:
            v = light.position - p
            d = np.linalg.norm(v, axis=1)
            cos_s = np.clip(np.einsum("ij,ij->i", v / d[:, None], hit.normal[ok]), 0, None)
            rel = light.relative_toward(p)
            e = (light.intensity[None, :] * (rel * cos_s / d**2)[:, None]) * np.exp(
                -c[None, :] * (d + hit.t[ok])[:, None]
            )
            out[ok] += hit.albedo[ok] / np.pi * e
    total = out.reshape(cam.height, cam.width, nc).astype(np.float32)
    return {"total": total, "direct": total}


@pytest.fixture
def renderer():
    return standin_render


@pytest.fixture
def small_plan_path() -> Path:
    return FIXTURES / "session_small.toml"


@pytest.fixture
def pty_firmware() -> Iterator:
    from uwlab.capture.firmware import PtyServer

    server = PtyServer()
    yield server
    server.stop()
