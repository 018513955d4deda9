"""The volume light's second order in the water fit's surrogate (DOUBLE_BACKSCATTER).

The surrogate tabulates the model's :func:`~uwlab.model.double_backscatter.double_backscatter`
per unit b1^2 at the c2 nodes (surrogate_parts.second_order_logs): exact only if L2 is
quadratic in b1 at fixed c2 and phase function (each of its two wide-angle scatterings is
linear in b1; every leg is attenuated by c2, given). Checked here on the model itself.
"""

from __future__ import annotations

import numpy as np

from uwlab.calibrate.surrogate_parts import scatter_water
from uwlab.model.double_backscatter import double_backscatter
from uwlab.model.geometry import trace_surfaces
from uwlab.model.similar_waters import EffectiveWater
from uwlab.model.tables import LightTable
from uwlab.optics.phase import HenyeyGreenstein
from uwlab.scene.camera import Camera
from uwlab.scene.lights import Light, SpotProfile
from uwlab.scene.surfaces import Plane


def test_second_order_is_quadratic_in_b1_at_fixed_c2():
    cam = Camera(24, 18, 22.0, 22.0, 11.5, 8.5)
    lights = LightTable.of(
        [Light([0.2, 0.0, 0.0], [-0.1, 0.0, 1.0], [10.0, 10.0], SpotProfile(0.5, 0.7))]
    )
    # a plane that fills part of the view: rays to the surface and to open water
    plane = Plane([0.3, 0.0, 1.2], [1, 0, 0], [0, 1, 0], (0.8, 3.0), albedo=[0.5, 0.5])
    geom = trace_surfaces(cam, [plane], lights, 2)
    assert np.any(geom.valid) and not np.all(geom.valid)
    w = scatter_water(np.array([0.3, 0.5]), HenyeyGreenstein(0.88), "multiple")
    l2 = double_backscatter(geom, w)
    twice = EffectiveWater(
        w.absorption, 2.0 * w.scattering, w.phase, w.channels, attenuation=w.extinction
    )
    l2_twice = double_backscatter(geom, twice)
    assert np.all(l2 > 0)
    np.testing.assert_allclose(l2_twice, 4.0 * l2, rtol=1e-9)
