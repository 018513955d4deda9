"""Jerlov presets: spectral tables, withheld rows, band-effective coefficients, presets."""

from __future__ import annotations

import csv
import warnings

import numpy as np
import pytest

from uwlab.errors import ConfigError
from uwlab.optics.jerlov import (
    JERLOV_TYPES,
    PartialBandWarning,
    jerlov_at,
    jerlov_effective,
    jerlov_spectral,
    preset_names,
    water_from_preset,
)
from uwlab.optics.phase import FournierForand, HenyeyGreenstein
from uwlab.optics.spectral import (
    DEFAULT_CAMERA,
    band_weights,
    camera_names,
    camera_sensitivity,
    effective_coefficients,
)

SHARED = "/work/shared/data/"


def shared_jerlov():
    out = {}
    with open(SHARED + "solonenko_mobley_2015_tables4-8.csv") as f:
        for r in csv.DictReader(f):
            out[(r["water_type"], float(r["wavelength_nm"]))] = r
    return out


def shared_camera(label):
    with open(SHARED + "camspec_database.csv") as f:
        rows = list(csv.reader(f))
    wl = np.array(rows[0][2:], float)
    return wl, {r[1]: np.array(r[2:], float) for r in rows[1:] if r[0] == label}


REF = shared_jerlov()


@pytest.mark.parametrize("wtype", JERLOV_TYPES)
def test_spectral_matches_published_table(wtype):
    wl, a, b, flags = jerlov_spectral(wtype)
    assert wl.tolist() == [300, 310] + list(range(350, 701, 25))
    for lam in (310.0, 450.0, 550.0, 650.0):
        r = REF[(wtype, lam)]
        k = int(np.flatnonzero(wl == lam)[0])
        if r["flag"]:
            assert np.isnan(a[k]) and np.isnan(b[k]) and flags[k] == r["flag"]
        else:
            assert a[k] == float(r["a_per_m"]) and b[k] == float(r["b_per_m"])
            assert flags[k] == ""


def test_withheld_rows_are_marked_not_invented():
    for wtype, withheld in (("3C", [675, 700]), ("5C", [600, 625, 650, 675, 700])):
        wl, a, b, flags = jerlov_spectral("jerlov-" + wtype.lower())
        bad = np.isnan(a)
        assert wl[bad].tolist() == withheld
        assert np.array_equal(bad, np.isnan(b))
        assert all("withheld" in flags[i] for i in np.flatnonzero(bad))
        assert all(flags[i] == "" for i in np.flatnonzero(~bad))
    for wtype in ("I", "IA", "IB", "II", "III", "1C", "7C", "9C"):
        assert np.all(np.isfinite(jerlov_spectral(wtype)[1]))


def test_jerlov_at_interpolates_and_reports_gaps():
    a, b, held = jerlov_at("II", [450.0, 460.0, 700.0])
    a450, a475 = float(REF[("II", 450.0)]["a_per_m"]), float(REF[("II", 475.0)]["a_per_m"])
    b450, b475 = float(REF[("II", 450.0)]["b_per_m"]), float(REF[("II", 475.0)]["b_per_m"])
    assert a.tolist() == pytest.approx([a450, 0.6 * a450 + 0.4 * a475, 0.582], rel=1e-12)
    assert b[1] == pytest.approx(0.6 * b450 + 0.4 * b475, rel=1e-12)
    assert not held.any()
    a, b, held = jerlov_at("5C", [570.0, 575.0, 580.0, 650.0, 710.0, 290.0])
    assert np.isfinite(a[:2]).all() and a[1] == 0.119
    assert np.isnan(a[2:]).all() and np.isnan(b[2:]).all()
    assert held.tolist() == [False, False, True, True, False, False]


def test_unknown_type():
    with pytest.raises(ConfigError, match="preset"):
        jerlov_spectral("IV")


def test_band_weights_normalised_and_from_the_database():
    wl, w, label = band_weights(("R", "G", "B"), camera="canon 5dmarkii")
    assert label == DEFAULT_CAMERA and w.shape == (3, 33)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-14)
    assert np.all(w >= 0)
    wl_ref, s_ref = shared_camera(DEFAULT_CAMERA)
    np.testing.assert_array_equal(wl, wl_ref)
    np.testing.assert_allclose(w[0], s_ref["R"] / s_ref["R"].sum(), rtol=1e-14)
    assert len(camera_names()) == 28
    # a light spectrum multiplies the sensitivity
    light = (np.array([400.0, 720.0]), np.array([1.0, 3.0]))
    _, w2, _ = band_weights(("G",), light=light)
    e = 1.0 + 2.0 * (wl - 400.0) / 320.0
    np.testing.assert_allclose(w2[0], s_ref["G"] * e / (s_ref["G"] * e).sum(), rtol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"camera": "Leica M"}, "camera"),
        ({"light": "sodium"}, "light"),
        ({"light": ([450.0, 500.0], [1.0, 1.0])}, "light"),
        ({"channels": ("R", "IR")}, "channels"),
    ],
)
def test_band_weights_errors(kwargs, key):
    kwargs.setdefault("channels", ("R", "G", "B"))
    with pytest.raises(ConfigError, match=key):
        band_weights(**kwargs)


def test_effective_constant_spectrum_is_the_constant():
    w = np.array([[0.2, 0.3, 0.5], [0.6, 0.4, 0.0]])
    for d in (0.0, 1.0, 7.0):
        a, b, missing, _ = effective_coefficients(w, [0.3] * 3, [0.1] * 3, path_length_m=d)
        np.testing.assert_allclose(a, 0.3, rtol=1e-13)
        np.testing.assert_allclose(b, 0.1, rtol=1e-13)
        assert missing.tolist() == [0.0, 0.0]


def test_effective_reproduces_band_transmittance_independently():
    """c_eff from the camera CSV and the published a, b, computed here by hand."""
    wl_cam, s = shared_camera(DEFAULT_CAMERA)
    wl_j = np.array(sorted(k[1] for k in REF if k[0] == "II"))
    a_j = np.array([float(REF[("II", x)]["a_per_m"]) for x in wl_j])
    b_j = np.array([float(REF[("II", x)]["b_per_m"]) for x in wl_j])
    keep = wl_cam <= 700.0
    c = np.interp(wl_cam[keep], wl_j, a_j + b_j)
    bb = np.interp(wl_cam[keep], wl_j, b_j)
    for d in (0.0, 1.0, 3.0):
        e = jerlov_effective("II", path_length_m=d)
        for k, ch in enumerate("RGB"):
            w = s[ch][keep] / s[ch][keep].sum()
            if d == 0:
                assert e.extinction[k] == pytest.approx(np.sum(w * c), rel=1e-12)
            else:
                t = np.sum(w * np.exp(-c * d))
                assert np.exp(-e.extinction[k] * d) == pytest.approx(t, rel=1e-12)
            v = w * np.exp(-c * d)
            assert e.scattering[k] / e.extinction[k] == pytest.approx(
                np.sum(v * bb) / np.sum(v * c), rel=1e-12
            )
        assert e.missing_weight == pytest.approx(
            [s[ch][~keep].sum() / s[ch].sum() for ch in "RGB"], rel=1e-12
        )


@pytest.mark.parametrize("wtype", JERLOV_TYPES)
def test_effective_sanity(wtype):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PartialBandWarning)
        e = jerlov_effective(wtype)
        e0 = jerlov_effective(wtype, path_length_m=0.0)
    assert np.all(e.absorption >= 0) and np.all(e.scattering > 0)
    # Jensen: the transmittance-matched c never exceeds the band mean
    assert np.all(e.extinction <= e0.extinction + 1e-15)
    # scattering rises towards the blue for every type (b ~ lambda^-eta in the table)
    assert e.scattering[2] > e.scattering[1] > e.scattering[0]
    assert e.camera == DEFAULT_CAMERA and e.light == "equal-energy"


def test_clear_ocean_red_attenuates_most():
    e = jerlov_effective("I")
    c_r, c_g, c_b = e.extinction
    assert c_r > c_g > c_b
    # red band lies between the published c at 575 and 650 nm
    c575 = float(REF[("I", 575.0)]["a_per_m"]) + float(REF[("I", 575.0)]["b_per_m"])
    c650 = float(REF[("I", 650.0)]["a_per_m"]) + float(REF[("I", 650.0)]["b_per_m"])
    assert c575 < c_r < c650
    assert not e.partial


def test_partial_presets_warn_and_say_so():
    with pytest.warns(PartialBandWarning, match="jerlov-5C"):
        e5 = jerlov_effective("5C")
    assert e5.partial and e5.withheld_weight[0] > 0.5
    assert e5.missing_weight[0] >= e5.withheld_weight[0]
    with pytest.warns(PartialBandWarning, match="jerlov-3C"):
        e3 = jerlov_effective("3C")
    assert e3.partial and 0 < e3.withheld_weight[0] < 0.2
    with warnings.catch_warnings():
        warnings.simplefilter("error", PartialBandWarning)
        for t in ("I", "IA", "IB", "II", "III", "1C", "7C", "9C"):
            assert not jerlov_effective(t).partial


def test_narrow_light_picks_the_spectral_value():
    light = (np.array([400.0, 440.0, 450.0, 460.0, 720.0]), np.array([0, 0, 1.0, 0, 0]))
    e = jerlov_effective("1C", channels=("B",), light=light, path_length_m=0.0)
    assert e.absorption[0] == pytest.approx(float(REF[("1C", 450.0)]["a_per_m"]), rel=1e-12)
    assert e.scattering[0] == pytest.approx(float(REF[("1C", 450.0)]["b_per_m"]), rel=1e-12)


def test_water_from_preset_rgb_and_names():
    assert preset_names()[0] == "jerlov-I" and len(preset_names()) == 10
    w = water_from_preset("jerlov-II")
    w2 = water_from_preset("JERLOV-ii")
    np.testing.assert_array_equal(w.absorption, w2.absorption)
    e = jerlov_effective("II")
    np.testing.assert_array_equal(w.absorption, e.absorption)
    np.testing.assert_array_equal(w.scattering, e.scattering)
    assert w.channels == ("R", "G", "B")
    assert isinstance(w.phase, FournierForand) and (w.phase.n, w.phase.mu) == (1.10, 3.5835)
    g = water_from_preset("jerlov-II", channels=("G",), phase=HenyeyGreenstein(0.9))
    assert g.channels == ("G",) and g.absorption[0] == e.absorption[1]
    assert isinstance(g.phase, HenyeyGreenstein)
    other = water_from_preset("jerlov-II", camera="Nikon D90")
    assert not np.allclose(other.absorption, w.absorption)


def test_water_from_preset_spectral():
    w = water_from_preset("jerlov-9C", wavelengths_nm=[400, 550.0, 700])
    assert w.channels == ("400nm", "550nm", "700nm")
    assert w.absorption.tolist() == [1.613, 0.348, 0.651]
    assert w.scattering.tolist() == [5.36, 3.12, 2.07]


@pytest.mark.parametrize(
    ("name", "wl", "fragment"),
    [
        ("jerlov-5C", [500, 650], "withheld"),
        ("jerlov-3C", [690], "withheld"),
        ("jerlov-I", [720], "outside"),
        ("jerlov-IV", None, "unknown"),
        ("II", None, "unknown"),
        ("petzold", None, "unknown"),
    ],
)
def test_water_from_preset_errors(name, wl, fragment):
    with pytest.raises(ConfigError, match=fragment):
        water_from_preset(name, wavelengths_nm=wl)


def test_camera_sensitivity_copy():
    wl, s = camera_sensitivity()
    s["R"][:] = 0
    assert camera_sensitivity()[1]["R"].max() > 0.5
