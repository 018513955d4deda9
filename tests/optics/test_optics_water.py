"""Water: validation and derived quantities."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.errors import ConfigError
from uwlab.optics import FournierForand, Water


def test_extinction_and_albedo():
    w = Water([0.3, 0.0], [0.1, 0.0], phase=FournierForand(1.1, 3.5835), channels=("R", "G"))
    np.testing.assert_allclose(w.extinction, [0.4, 0.0])
    np.testing.assert_allclose(w.albedo, [0.25, 0.0])
    assert w.n_channels == 2


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"absorption": [-0.1, 0, 0], "scattering": [0, 0, 0]}, "absorption"),
        ({"absorption": [0, 0, 0], "scattering": [0, np.nan, 0]}, "scattering"),
        ({"absorption": [0, 0, 0], "scattering": [0, 0, 0], "phase": 0.9}, "phase"),
    ],
)
def test_rejects(kwargs, key):
    with pytest.raises(ConfigError, match=key):
        Water(**kwargs)
