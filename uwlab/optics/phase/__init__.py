"""Phase functions p(cos psi) [1/sr], normalised so that 2 pi * int_{-1}^{1} p(mu) dmu = 1.

psi is the angle between the propagation directions before and after scattering
(psi = 0: straight on). The volume scattering function is beta(psi) = b * p(psi).

Every phase function is evaluable two ways: ``p(mu)`` with mu = cos psi (the ABC's
``__call__``) and ``p.at_angle(psi)`` with psi in radians (more accurate near psi = 0,
where mu = cos psi loses digits). For the renderer, :meth:`PhaseFunction.tabulate_psi`
and :meth:`PhaseFunction.lookup_table` give plain float64 arrays on a geometric psi grid
with O(1) index arithmetic (see :class:`PhaseTable`).

Moments (normalisation, mean cosine, backscatter fraction) are computed by composite
Gauss-Legendre quadrature in psi on panels that are geometric near psi = 0 and psi = pi
and linear in between, with the cone psi < 1e-8 rad added analytically from the local power law
(see ``docs/explanation/optics.md``), unless a subclass knows them in closed form.
"""

from uwlab.optics.phase.analytic import (
    FF_N_RANGE,
    FF_PETZOLD_MU,
    FF_PETZOLD_N,
    FournierForand,
    HenyeyGreenstein,
    Isotropic,
    TwoTermHG,
)
from uwlab.optics.phase.base import FOUR_PI, PhaseFunction, psi_from_mu
from uwlab.optics.phase.quadrature import QUAD_ORDER, QUAD_PSI_MIN
from uwlab.optics.phase.table import KERNEL_N_PSI, KERNEL_PSI_MIN, TABLE_PSI_MIN, PhaseTable
from uwlab.optics.phase.tabulated import PETZOLD_FORWARD_EXPONENT, Petzold, Tabulated

__all__ = [
    "FF_N_RANGE",
    "FF_PETZOLD_MU",
    "FF_PETZOLD_N",
    "FOUR_PI",
    "KERNEL_N_PSI",
    "KERNEL_PSI_MIN",
    "PETZOLD_FORWARD_EXPONENT",
    "QUAD_ORDER",
    "QUAD_PSI_MIN",
    "TABLE_PSI_MIN",
    "FournierForand",
    "HenyeyGreenstein",
    "Isotropic",
    "Petzold",
    "PhaseFunction",
    "PhaseTable",
    "Tabulated",
    "TwoTermHG",
    "psi_from_mu",
]
