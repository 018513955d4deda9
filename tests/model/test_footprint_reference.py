"""The box-filtered pixel (issue 10 item 6) against reftrace, an independent path tracer
that jitters its camera rays over the pixel (fixtures/footprint, made by
``fixtures/footprint/make_references.py``; nearly clear water, so the tags compared are
the unscattered ones: 0 = emission seen directly, 1 = direct)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uwlab.model import render
from uwlab.scene import load_scene
from uwlab.scene.footprint import plane_footprint

FIX = Path(__file__).resolve().parents[2] / "fixtures" / "footprint"


def _reference(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the two halves and their noise |A - B| / 2, each (2 tags, H, W, 3)."""
    ref = np.load(FIX / f"{name}.npy").astype(np.float64)
    return ref.mean(axis=0), np.abs(ref[0] - ref[1]) / 2


def _rel_l1(model: np.ndarray, ref: np.ndarray, noise: np.ndarray, mask: np.ndarray) -> tuple:
    m = np.broadcast_to(mask[..., None], model.shape)
    total = ref[m].sum()
    return np.abs(model - ref)[m].sum() / total, noise[m].sum() / total


def _direct(name: str) -> tuple:
    scene = load_scene(FIX / f"{name}.toml")
    out = render(scene, components=["direct"], orders="single")
    return scene, out["direct"].astype(np.float64)


@pytest.mark.parametrize(("surface", "tag"), [(0, 0), (1, 1)])
def test_small_squares_edges_match_reftrace(surface: int, tag: int) -> None:
    """Squares about 3 x 3 pixels wide, rotated and tilted, corners off the pixel grid:
    an emissive one (tag 0) and a lit reflecting one (tag 1). Over the pixels that
    straddle each square's edges the relative L1 error is at reftrace's noise level."""
    scene, direct = _direct("squares")
    ref, noise = _reference("squares")
    cover = plane_footprint(scene.surfaces[surface], scene.camera).cover
    cover = cover.reshape(scene.camera.shape)
    edge = (cover > 0) & (cover < 1)
    assert edge.sum() >= 8
    err, nl1 = _rel_l1(direct, ref[tag], noise[tag], edge)
    assert err <= 1.5 * nl1 + 0.002, (err, nl1)


def test_fine_checker_on_tilted_plane_matches_reftrace() -> None:
    """A checker 0.6 to 1 pixel per square on a plane tilted by 30 deg (direct, tag 1):
    point sampling at the pixel centres aliases it; the footprint mean is within
    reftrace's noise of the box-filtered reference."""
    _, direct = _direct("checker")
    ref, noise = _reference("checker")
    err, nl1 = _rel_l1(direct, ref[1], noise[1], np.ones(direct.shape[:2], dtype=bool))
    assert err <= 1.5 * nl1 + 0.002, (err, nl1)
