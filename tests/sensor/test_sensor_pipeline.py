"""End to end: simulated noisy Bayer DN -> real DNG file (pidng) -> rawpy -> radiance."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
from pidng.defs import CFAPattern

from uwlab.sensor import SensorParams, dn_variance, load_radiance, radiance_to_dn

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location(
    "make_fixtures", ROOT / "fixtures/raw/make_fixtures.py"
)
assert _spec is not None and _spec.loader is not None
make_fixtures = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_fixtures)

Z = 5.0
K = np.array([1.0e4, 1.2e4, 0.9e4])


def test_noisy_dng_round_trip_is_unbiased_with_model_variance(tmp_path):
    cam = SensorParams(
        black_level=512, white_level=16383, gain_e=0.5, read_noise_dn=2.0, k=K,
        exposure_s=0.01, bayer="BGGR",
    )  # fmt: skip
    level = np.array([1.0, 2.0, 0.5])
    rad = np.broadcast_to(level, (96, 128, 3))
    dn = radiance_to_dn(rad, cam, rng=2024)
    path = make_fixtures.write_dng(
        tmp_path / "shot.dng", dn, bpp=16, pattern=CFAPattern.BGGR, black=512, white=16383
    )
    # the rig gives gain, k and exposure; levels and pattern must come from the file
    rig = SensorParams(gain_e=0.5, read_noise_dn=2.0, k=K, exposure_s=0.01)
    half, sat, info = load_radiance(path, rig, demosaic_method="half")
    assert info.bayer == "BGGR" and info.black_level == 512 and not sat.any()
    assert half.shape == (48, 64, 3)
    var_dn = dn_variance(rad[:1, :1], dataclasses.replace(cam, bayer=None))[0, 0]
    var_rad = var_dn / (0.5 * K * 0.01) ** 2  # per photosite, in radiance^2
    var_rad[1] /= 2  # the half-resolution G is the mean of two photosites
    n = half.shape[0] * half.shape[1]
    x = half.reshape(-1, 3).astype(np.float64)
    assert np.all(np.abs(x.mean(0) - level) < Z * np.sqrt(var_rad / n))
    assert np.all(np.abs(x.var(0, ddof=1) - var_rad) < Z * var_rad * np.sqrt(2.0 / (n - 1)))
    # full resolution, bilinear: still unbiased
    full, _, _ = load_radiance(path, rig)
    m = full[2:-2, 2:-2].reshape(-1, 3).mean(0)
    assert np.all(np.abs(m - level) < Z * np.sqrt(var_rad * 4 / n))
