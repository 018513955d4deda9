"""The multiple-scattering term: similarity truncation (closed forms) and all orders (reftrace)."""

from __future__ import annotations

import numpy as np
import pytest

from uwlab.model.multiple import TruncatedPhase, scaled_water
from uwlab.optics import FournierForand, HenyeyGreenstein, Water
from uwlab.optics.phase import Petzold


def hg_forward_probability(g: float, psi: float) -> float:
    """P(scattering angle < psi) for Henyey-Greenstein, in closed form."""
    return (1 - g * g) / (2 * g) * (1 / (1 - g) - 1 / np.sqrt(1 + g * g - 2 * g * np.cos(psi)))


@pytest.mark.parametrize("g,psi_c", [(0.9, 0.05), (0.9, 0.2), (0.8, 0.4), (0.95, 0.1)])
def test_truncated_fraction_matches_hg_closed_form(g, psi_c):
    hg = HenyeyGreenstein(g)
    cap = 2 * np.pi * float(hg.at_angle(np.array(psi_c))) * (1 - np.cos(psi_c))
    assert TruncatedPhase(hg, psi_c).fraction == pytest.approx(
        hg_forward_probability(g, psi_c) - cap, rel=1e-9
    )


@pytest.mark.parametrize("phase", [HenyeyGreenstein(0.9), FournierForand(1.10, 3.5835), Petzold()])
def test_truncated_phase_is_normalised_and_keeps_the_wide_angles(phase):
    tp = TruncatedPhase(phase, 0.2)
    assert tp.normalisation() == pytest.approx(1.0, abs=2e-5)  # table knots of Petzold
    psi = np.array([0.3, 1.0, 2.0, 3.0])
    # b' p' = b p beyond the cut: the wide-angle volume scattering function is unchanged
    np.testing.assert_allclose(
        (1 - tp.fraction) * tp.at_angle(psi), phase.at_angle(psi), rtol=1e-12
    )
    water = Water([0.1, 0.2], [0.5, 0.3], phase, ("G", "B"))
    sw = scaled_water(water, 0.2)
    np.testing.assert_allclose(sw.scattering, water.scattering * (1 - tp.fraction))
    np.testing.assert_allclose(sw.absorption, water.absorption)
