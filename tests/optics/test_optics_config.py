"""water.toml phase tables: parsing, round trips and errors."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from uwlab.errors import ConfigError
from uwlab.optics.config import phase_from_config, phase_to_config
from uwlab.optics.phase import (
    FournierForand,
    HenyeyGreenstein,
    Isotropic,
    Petzold,
    Tabulated,
    TwoTermHG,
)

# the inline tables exactly as formats.md lists them
WATER_TOML = """
a = { model = "hg", g = 0.9 }
b = { model = "two-term-hg", g1 = 0.95, g2 = -0.3, alpha = 0.9 }
c = { model = "fournier-forand", n = 1.10, mu = 3.5835 }
d = { model = "fournier-forand", backscatter_fraction = 0.0183 }
e = { model = "petzold" }
f = { model = "tabulated", angles_deg = [0.0, 30.0, 90.0, 180.0], values = [10.0, 2.0, 0.5, 0.4] }
g = { model = "isotropic" }
"""


def test_parse_every_model_of_formats_md():
    t = tomllib.loads(WATER_TOML)
    a = phase_from_config(t["a"])
    assert isinstance(a, HenyeyGreenstein) and a.g == 0.9
    b = phase_from_config(t["b"])
    assert isinstance(b, TwoTermHG) and (b.g1, b.g2, b.alpha) == (0.95, -0.3, 0.9)
    c = phase_from_config(t["c"])
    assert isinstance(c, FournierForand) and (c.n, c.mu) == (1.10, 3.5835)
    d = phase_from_config(t["d"])
    assert isinstance(d, FournierForand)
    assert d.backscatter_fraction() == pytest.approx(0.0183, rel=1e-10) and d.mu == 3.5835
    assert isinstance(phase_from_config(t["e"]), Petzold)
    f = phase_from_config(t["f"])
    assert isinstance(f, Tabulated) and f.normalisation() == pytest.approx(1.0, abs=1e-12)
    assert isinstance(phase_from_config(t["g"]), Isotropic)


@pytest.mark.parametrize(
    "phase",
    [
        Isotropic(),
        HenyeyGreenstein(0.87),
        TwoTermHG(0.9, -0.2, 0.8),
        FournierForand(1.08, 3.7),
        FournierForand.from_backscatter_fraction(0.02, mu=3.9),
        Petzold(),
        Tabulated([1.0, 10.0, 100.0, 180.0], [50.0, 3.0, 0.1, 0.2]),
        Tabulated([0.0, 90.0, 180.0], [2.0, 0.0, 1.0], interpolation="linear"),
    ],
    ids=repr,
)
def test_round_trip(phase):
    table = phase_to_config(phase)
    assert table["model"] == phase.model
    # survives TOML-compatible types (lists of floats, floats, strings)
    again = phase_from_config(dict(table))
    assert type(again) is type(phase)
    assert phase_to_config(again) == table
    psi = np.linspace(1e-4, np.pi, 50)
    np.testing.assert_allclose(again.at_angle(psi), phase.at_angle(psi), rtol=1e-12)


@pytest.mark.parametrize(
    ("table", "key", "fragment"),
    [
        ({"g": 0.9}, "phase", "missing key 'model'"),
        ({"model": "mie"}, "phase.model", "'mie'"),
        ({"model": "hg"}, "phase.g", "missing"),
        ({"model": "hg", "g": 0.9, "h": 1}, "phase.h", "unknown key"),
        ({"model": "hg", "g": 1.2}, "phase.g", "1.2"),
        ({"model": "hg", "g": "0.9"}, "phase.g", "'0.9'"),
        ({"model": "hg", "g": True}, "phase.g", "True"),
        ({"model": "two-term-hg", "g1": 0.9, "g2": 0.1, "alpha": 1.5}, "phase.alpha", "1.5"),
        ({"model": "fournier-forand", "n": 0.9, "mu": 3.5}, "phase.n", "0.9"),
        ({"model": "fournier-forand", "n": 1.1, "mu": 6.0}, "phase.mu", "6.0"),
        ({"model": "fournier-forand", "n": 1.1}, "phase.mu", "needs"),
        (
            {"model": "fournier-forand", "backscatter_fraction": 0.7},
            "phase.backscatter_fraction",
            "0.7",
        ),
        ({"model": "fournier-forand", "n": 1.1, "backscatter_fraction": 0.01}, "phase.n", "either"),
        ({"model": "petzold", "scale": 2.0}, "phase.scale", "unknown"),
        ({"model": "tabulated", "angles_deg": [0.0, 10.0]}, "phase.values", "missing"),
        (
            {"model": "tabulated", "angles_deg": [0.0, 10.0], "values": [1.0, -2.0]},
            "phase.values",
            "-2.0",
        ),
        (
            {"model": "tabulated", "angles_deg": [20.0, 10.0], "values": [1.0, 2.0]},
            "phase.angles_deg",
            "[20.0, 10.0]",
        ),
        (
            {"model": "tabulated", "angles_deg": "0 10", "values": [1.0, 2.0]},
            "phase.angles_deg",
            "'0 10'",
        ),
        (
            {
                "model": "tabulated",
                "angles_deg": [0.0, 10.0],
                "values": [1.0, 2.0],
                "interpolation": "spline",
            },
            "phase.interpolation",
            "'spline'",
        ),
    ],
)
def test_errors_name_file_key_and_value(table, key, fragment):
    with pytest.raises(ConfigError) as info:
        phase_from_config(table, file="water.toml")
    e = info.value
    assert e.file == "water.toml" and e.key == key
    msg = str(e)
    assert msg.startswith(f"water.toml: {key}: ")
    assert fragment in msg
    assert msg.count("water.toml") == 1


def test_prefix_for_inline_water():
    with pytest.raises(ConfigError) as info:
        phase_from_config({"model": "hg", "g": 2.0}, file="scene.toml", prefix="water.phase")
    assert info.value.key == "water.phase.g"
    assert str(info.value).startswith("scene.toml: water.phase.g: ")


def test_not_a_table():
    with pytest.raises(ConfigError, match="phase"):
        phase_from_config("hg")  # type: ignore[arg-type]
