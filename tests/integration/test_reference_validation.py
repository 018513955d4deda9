"""Validation suite of issue 2: uwlab's components against Mitsuba 3, per component.

Slow (minutes on two cores) and needs the ``reference`` extra:

    python -m pytest tests/integration/test_reference_validation.py -m "slow and reference"

Scenes: :func:`uwlab.reference.validation.validation_cases` (fronto-parallel and tilted
textured plane, two spot lights, HG g = 0.9 and Fournier-Forand, optical depth 0.3 and 1).
Criteria (block means, see docs/explanation/validation.md): direct and backscatter
within 2 %, blur + illumination scatter within 5 %, where the component is more than
5 % of the single-scattering total, after allowing 3 Monte Carlo standard errors.
``UWLAB_REF_SPP`` (default 4096) and ``UWLAB_REF_WIDTH`` (default 64) set the cost,
``UWLAB_REF_QUALITY`` (default "fast") the uwlab path compared.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("mitsuba")

from uwlab.reference.mitsuba_scene import render_mitsuba  # noqa: E402
from uwlab.reference.validation import (  # noqa: E402
    compare_components,
    multiple_scattering_departure,
    reference_components,
    surface_pixels,
    validation_cases,
    validation_scene,
)

pytestmark = [pytest.mark.slow, pytest.mark.reference]

SPP = int(os.environ.get("UWLAB_REF_SPP", "4096"))
WIDTH = int(os.environ.get("UWLAB_REF_WIDTH", "64"))
HEIGHT = WIDTH * 3 // 4
QUALITY = os.environ.get("UWLAB_REF_QUALITY", "fast")


def _uwlab_render(scene):
    from uwlab.model import render

    return render(scene, quality=QUALITY)


@pytest.mark.parametrize("name", list(validation_cases()))
def test_components_agree_with_mitsuba(name):
    scene = validation_scene(width=WIDTH, height=HEIGHT, **validation_cases()[name])
    ref = reference_components(scene, spp=SPP, seeds=8)
    uw = _uwlab_render(scene)
    for key in ("direct", "blur", "backscatter", "illumination_scatter", "total"):
        assert uw[key].shape == (HEIGHT, WIDTH, 3) and uw[key].dtype == np.float32
    stats = compare_components(uw, ref, mask=surface_pixels(scene))
    print(name, stats)
    assert set(stats) == {"direct", "backscatter", "blur_isc"}
    for comp, st in stats.items():
        assert st["n"] > 0, f"{comp}: no significant block"
        assert st["max_excess"] <= st["tol"], (name, comp, st)


@pytest.mark.parametrize("name", ["fronto-hg-tau0.3", "fronto-hg-tau1", "tilted-ff-tau1"])
def test_single_scattering_total_vs_multiple(name):
    """Reports (prints) how far Mitsuba's all-orders image exceeds the single-scattering
    total; asserts only what physics demands: all orders >= single orders, and the
    excess grows with optical depth."""
    scene = validation_scene(width=WIDTH, height=HEIGHT, **validation_cases()[name])
    single = reference_components(
        scene, spp=SPP, components=("direct", "backscatter", "blur_isc", "single_total")
    )
    multi, _ = render_mitsuba(scene, spp=SPP // 2, components=["multiple"], seed=99)
    dep = multiple_scattering_departure(single.mean["single_total"], multi["multiple"])
    print(name, dep)
    assert dep["median"] > -0.02
    if name.endswith("tau1"):
        thin = validation_scene(
            width=WIDTH, height=HEIGHT, **validation_cases()[name.replace("tau1", "tau0.3")]
        )
        s_thin = reference_components(
            thin, spp=SPP // 2, components=("direct", "backscatter", "blur_isc", "single_total")
        )
        m_thin, _ = render_mitsuba(thin, spp=SPP // 4, components=["multiple"], seed=98)
        dep_thin = multiple_scattering_departure(s_thin.mean["single_total"], m_thin["multiple"])
        assert dep["median"] > dep_thin["median"]
