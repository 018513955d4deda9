"""Light profiles against their definitions (Mitsuba 3's spot: linear in angle)."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.scene import CosinePowerProfile, Light, SpotProfile, TabulatedProfile, load_rig

BEAM_DEG, CUTOFF_DEG = 25.0, 40.0


def mitsuba_spot_falloff(theta_deg: np.ndarray, beam_deg: float, cutoff_deg: float) -> np.ndarray:
    """Mitsuba 3 spot.cpp falloff_curve, written out: 1 for cos >= cos(beam), else
    (cutoff - acos(cos)) / (cutoff - beam), and 0 unless cos > cos(cutoff)."""
    cos_t = np.cos(np.radians(theta_deg))
    beam, cutoff = np.radians(beam_deg), np.radians(cutoff_deg)
    ramp = (cutoff - np.arccos(cos_t)) / (cutoff - beam)
    inside = np.where(cos_t >= np.cos(beam), 1.0, ramp)
    return np.where(cos_t > np.cos(cutoff), inside, 0.0)


def test_spot_profile_is_linear_in_angle():
    prof = SpotProfile(np.radians(BEAM_DEG), np.radians(CUTOFF_DEG))
    theta = np.array([0.0, 10.0, 25.0, 28.0, 32.5, 37.0, 39.9, 40.0, 60.0, 120.0])
    # by hand: (40 - theta) / 15 between 25 and 40 deg
    expected = [1.0, 1.0, 1.0, 12 / 15, 7.5 / 15, 3 / 15, 0.1 / 15, 0.0, 0.0, 0.0]
    got = prof.relative(np.cos(np.radians(theta)))
    np.testing.assert_allclose(got, expected, atol=1e-9)
    np.testing.assert_allclose(got, mitsuba_spot_falloff(theta, BEAM_DEG, CUTOFF_DEG), atol=1e-12)


@pytest.mark.reference
def test_spot_profile_matches_mitsuba3_emitter():
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    emitter = mi.load_dict(
        {
            "type": "spot",
            "cutoff_angle": CUTOFF_DEG,
            "beam_width": BEAM_DEG,
            "intensity": {"type": "uniform", "value": 1.0},
        }
    )
    prof = SpotProfile(np.radians(BEAM_DEG), np.radians(CUTOFF_DEG))
    it = mi.Interaction3f()
    for theta in [0.0, 20.0, 26.0, 30.0, 35.0, 39.0, 41.0]:
        r = np.radians(theta)
        dist = 2.0
        it.p = mi.Point3f(dist * np.sin(r), 0.0, dist * np.cos(r))
        _, weight = emitter.sample_direction(it, mi.Point2f(0.5, 0.5))
        # Mitsuba returns intensity * falloff / dist^2 for a point light
        ref = float(weight[0]) * dist**2
        assert float(prof.relative(np.cos(r))) == pytest.approx(ref, abs=1e-5), theta


def test_cosine_and_tabulated_profiles():
    cos_p = CosinePowerProfile(3.0)
    np.testing.assert_allclose(cos_p.relative([1.0, 0.5, 0.0, -0.5]), [1.0, 0.125, 0.0, 0.0])
    tab = TabulatedProfile(tuple(np.radians([0.0, 20.0, 60.0])), (1.0, 0.5, 0.1))
    theta = np.radians([0.0, 10.0, 40.0, 60.0, 61.0])
    np.testing.assert_allclose(tab.relative(np.cos(theta)), [1.0, 0.75, 0.3, 0.1, 0.0])


def test_light_relative_toward_uses_angle_from_axis():
    light = Light([0.25, 0.0, 0.0], [0.0, 0.0, 2.0], [1.0], SpotProfile(0.0, np.radians(45.0)))
    # point 30 deg off the axis: (45 - 30) / 45
    p = np.array([0.25 + np.tan(np.radians(30.0)), 0.0, 1.0])
    assert light.relative_toward(p[None])[0] == pytest.approx(15 / 45)


def test_profile_degrees_in_file_radians_in_objects(tmp_path):
    (tmp_path / "rig.toml").write_text(
        """schema = "uwlab.rig/1"
[camera]
width = 4
height = 3
fx = 5.0
fy = 5.0
cx = 1.5
cy = 1.0
[[lights]]
position = [0.0, 0.0, 0.0]
direction = [0.0, 0.0, 3.0]
intensity = [2.0]
profile = { model = "spot", beam_deg = 30.0, cutoff_deg = 45.0 }
"""
    )
    light = load_rig(tmp_path / "rig.toml").lights[0]
    assert light.name == "light0"
    np.testing.assert_array_equal(light.direction, [0.0, 0.0, 1.0])
    assert isinstance(light.profile, SpotProfile)
    assert light.profile.beam == pytest.approx(np.pi / 6, rel=1e-15)
    assert light.profile.cutoff == pytest.approx(np.pi / 4, rel=1e-15)
