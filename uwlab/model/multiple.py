"""Every order of scattering by two-level similarity (issue 10, ADR 0006).

In forward-peaked water most scatterings turn light by a few degrees: light that took them
still travels as if unscattered. The model splits the phase function at ``psi_c``:

1. **Forward peak** (psi < psi_c, probability f): treated as no scattering (similarity,
   as in delta-M scaling). The quasi-direct light of every leg (light -> surface, surface
   -> camera, light -> scattering point) is attenuated by c1 = a + b (1 - f).
2. **Wide angles** (the rest, p1 = the phase function with its peak cut to p(psi_c),
   renormalised; b1 = b (1 - f)): one wide-angle scattering is computed by the existing
   single-scattering kernels; the light it sends on is attenuated by
   c2 = a + b1 (1 - kappa g1) (g1 the mean cosine of p1): of its further wide-angle
   scatterings the part kappa g1 goes on forward and is kept (a similarity closure of
   the orders beyond the second).

3. **The peak's light is spread**: of the quasi-direct light exp(-c1 D) leaving the
   surface, exp(-c D) is unscattered and the rest is spread over the image by the peak's
   small-angle point spread function (:func:`peak_kernel`, :class:`PeakSpreadBlur`), so
   that every order adds light, at sharp edges too.

4. **The volume light's second wide-angle scattering** (:data:`DOUBLE_BACKSCATTER`, on
   by default): backscatter(b1 p1, c1) plus the light scattered at a wide angle twice,
   explicit (:mod:`uwlab.model.double_backscatter`), instead of backscatter(b1 p1, c2);
   with it the closure is kappa = ``KAPPA_TWO_ORDERS`` on every leg.

The all-orders image is then unscattered(c) + peak spread + backscatter(b1 p1, c2) +
illumination scatter(b1 p1, c2) + blur(b1 p1, c2) of the light leaving the surface
(direct(c1) + illumination scatter); still affine in the albedo. ``psi_c`` and ``kappa`` were chosen
by measurement against the all-orders path tracer (docs/explanation/validity.md).
Everything here is a function of (geometry, water), like :mod:`uwlab.model.components`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from uwlab.model import components as comp
from uwlab.model.assembly import (
    ModelAssembly,
    OutsideSources,
    has_depth_map,
    make_blur_operator,
    outside_hits,
)
from uwlab.model.beam_spread import hit_quasi_direct, quasi_direct_irradiance, spread_profiles
from uwlab.model.binned_blur import binned_blur
from uwlab.model.blur import BlurOperator
from uwlab.model.components import Quadrature
from uwlab.model.double_backscatter import double_backscatter
from uwlab.model.geometry import Geometry, intersect_all
from uwlab.model.outside_scatter import scatter_irradiance_along
from uwlab.model.peak_orders import PeakOrdersBlur, n_orders, order_kernels, order_weights
from uwlab.model.similar_waters import (
    KAPPA,
    KAPPA_TWO_ORDERS,
    PSI_C,
    EffectiveWater,
    SimilarWaters,
    TruncatedPhase,
    scaled_water,
)
from uwlab.model.tables import LightTable
from uwlab.optics.phase import PhaseFunction
from uwlab.optics.water import Water
from uwlab.scene.scene import Scene
from uwlab.scene.surfaces import SurfaceHit

#: plane scenes of at least this many pixels get the wide-angle blur on 2 x 2 blocks
#: (:mod:`uwlab.model.binned_blur`; at 1280x800 the total within 2e-3 of the full
#: resolution's, p99 6e-4); depth maps keep full resolution (their depth steps: up to 9 %
#: at the step's pixels at 320x200)
BIN_MIN_PIXELS = 250_000

ORDERS = ("single", "multiple")

#: default of :attr:`AllOrdersAssembly.peak_orders` (every order of the peak's spread, ADR
#: 0006 step 4); the water fit's surrogate tabulates the same terms. Off: at 1280x800 it
#: costs about 2.5x single scattering (its n-fold kernels reach the image's size) for a
#: smaller gain than the volume light's second order (ADR 0006, "Cost, session 5")
PEAK_ORDERS = False

#: default of :attr:`AllOrdersAssembly.double_backscatter`: the second wide-angle scattering
#: of the volume light explicit and the closure kappa = KAPPA_TWO_ORDERS (ADR 0006 step 5;
#: on by default since session 6, the water fit's surrogate tabulates it); off: one
#: wide-angle scattering of the volume light with the closure c2 on both legs, kappa = KAPPA
DOUBLE_BACKSCATTER = True


def volume_light(
    geom: Geometry, waters: SimilarWaters, *, quad: Quadrature | None = None
) -> NDArray[np.float64]:
    """All-orders backscatter (N, C): backscatter(b1 p1, c1), the first wide-angle
    scattering of the quasi-direct lamp light seen along a quasi-direct line of sight,
    plus :func:`~uwlab.model.double_backscatter.double_backscatter` (b1 p1, c2), the
    light scattered at a wide angle twice (out of the beams and back into the line of
    sight) with the closure c2 for the orders beyond."""
    q = Quadrature() if quad is None else quad
    first = comp.backscatter(geom, waters.direct, quad=q)
    return first + double_backscatter(geom, waters.scattered, quad=q)


def multiple_direct_gain(geom: Geometry, water: Water) -> NDArray[np.float64]:
    """Gamma_dir of every order (N, C): E(c1) / pi * exp(-c1 D), c1 = a + b (1 - f)."""
    return comp.direct_gain(geom, SimilarWaters.of(water).direct)


def multiple_scatter_irradiance(
    geom: Geometry, water: Water, *, quad: Quadrature | None = None
) -> NDArray[np.float64]:
    """Irradiance (N, C) [W/m^2] at each pixel's surface point from light that scattered
    at a wide angle (once, with the closure of the higher orders)."""
    q = Quadrature() if quad is None else quad
    return comp.scatter_irradiance(geom, SimilarWaters.of(water).scattered, quad=q)


# --------------------------------------------------------------- the forward peak's spread


def peak_psf_profile(
    phase: PhaseFunction, psi_c: float = PSI_C, n: int = 400
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Angular point spread function K(theta) of light scattered in the forward peak.

    Light leaving a surface point at range D and scattered once at an angle psi < psi_c
    (phase p_pk = (p - p(psi_c))+ / f, the part of p the truncation removed) at a fraction
    u of the way to the camera arrives at theta = psi (1 - u) from the point's direction
    (small angles). Averaging over u (uniform: the peak's scattering events are uniform
    along the leg) gives K(theta) = (1 / theta) int_theta^psi_c p_pk(psi) dpsi, the same
    for every D; 2 pi int K theta dtheta = 1 (small angles).

    Returns
    -------
    theta : (n,) ndarray
        Geometric grid of angles in (0, psi_c] [rad].
    k : (n,) ndarray
        K(theta) [1/sr].
    """
    tp = TruncatedPhase(phase, psi_c)
    psi = np.geomspace(1e-5, psi_c, n)
    pk = np.maximum(phase.at_angle(psi) - tp.p_c, 0.0) / max(tp.fraction, 1e-300)
    seg = 0.5 * (pk[1:] + pk[:-1]) * np.diff(psi)
    tail = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])  # int_psi^psi_c p_pk
    return psi, tail / psi


#: cells of :func:`peak_kernel` within this many pixels of the centre (in x and y) take
#: 4 x 4 sub-samples of K, the others 2 x 2
PEAK_FINE_PX = 12


def _cell_means(
    theta: NDArray[np.float64], k: NDArray[np.float64], focal: float, r: int, n: int
) -> NDArray[np.float64]:
    """Mean of K over the pixel cells of offsets 0..r in x and y ((r + 1, r + 1), n x n
    sub-samples per cell, in float32: a quarter of the memory traffic), per pixel."""
    s = (np.arange(n) + 0.5) / n - 0.5
    ax = (np.arange(0, r + 1)[:, None] + s[None, :]).ravel().astype(np.float32)
    rr = np.hypot(ax[:, None], ax[None, :]) * np.float32(1.0 / focal)
    kk = np.interp(rr, theta, k, left=k[0], right=0.0).reshape(r + 1, n, r + 1, n)
    return np.asarray(kk.mean(axis=(1, 3)) / focal**2, dtype=np.float64)


def peak_kernel(
    phase: PhaseFunction, focal: float, limit: int, psi_c: float = PSI_C
) -> NDArray[np.float64]:
    """The peak's point spread in pixels (2R+1, 2R+1), sum 1: K over each pixel's cell
    (4 x 4 sub-samples near the centre, 2 x 2 beyond :data:`PEAK_FINE_PX`; the centre
    pixel from the disc of equal area) for a pinhole of
    ``focal`` [px]; R = psi_c * focal, at most ``limit``."""
    theta, k = peak_psf_profile(phase, psi_c)
    r = int(min(np.ceil(psi_c * focal), limit))
    # K is even in both axes: one quadrant (offsets 0..r) is computed and mirrored; 2 x 2
    # sub-samples per cell beyond PEAK_FINE_PX pixels from the centre, where K varies
    # slowly over a pixel (a quarter of the points: at 1280x800 the kernel is 1201 px
    # across), 4 x 4 within
    quad = _cell_means(theta, k, focal, r, 2)
    fine = min(r, PEAK_FINE_PX)
    quad[: fine + 1, : fine + 1] = _cell_means(theta, k, focal, fine, 4)
    ker = np.empty((2 * r + 1, 2 * r + 1))
    ker[r:, r:] = quad
    ker[r:, :r] = quad[:, :0:-1]
    ker[:r] = ker[:r:-1]
    # centre: 2 pi int_0^rho K theta dtheta over the disc of the pixel's area
    rho = 1.0 / (np.sqrt(np.pi) * focal)
    t = np.concatenate([[0.0], theta[theta < rho], [rho]])
    kt = np.interp(t, theta, k) * t
    ker[r, r] = 2.0 * np.pi * float(np.sum(0.5 * (kt[1:] + kt[:-1]) * np.diff(t)))
    return np.asarray(ker / ker.sum(), dtype=np.float64)


class PeakSpreadBlur(PeakOrdersBlur):
    """The wide-angle blur plus the spread of the light scattered in the forward peak, one
    peak scattering: forward(F) = wide blur(F) + K * (w F) (per channel, K
    :func:`peak_kernel`, images extended beyond the border by mirroring); w (N, C) =
    (exp(-c1 D) - exp(-c D)) / Omega turns the source flux into the radiance that scattered
    in the peak on the way to the camera (all of it: exp(-c1 D) is the quasi-direct light,
    exp(-c D) the unscattered). The one-kernel case of
    :class:`~uwlab.model.peak_orders.PeakOrdersBlur`, whose wide blur (a
    :class:`BlurOperator` or a :class:`~uwlab.model.binned_blur.BinnedBlur`) is applied by
    its own methods.
    """

    def __init__(
        self, wide: BlurOperator, kernel: NDArray[np.float64], weight: NDArray[np.float64]
    ):
        super().__init__(wide, [kernel], weight[None])
        self.kernel = kernel


@dataclass
class AllOrdersAssembly(ModelAssembly):
    """The parts of the all-orders model (every order of scattering), like
    :class:`~uwlab.model.assembly.ModelAssembly` for single scattering and with the same
    attributes, so :func:`uwlab.model.render` and :func:`uwlab.model.build_operator` use
    either. ``scene`` keeps the true water; the parts use :class:`SimilarWaters`.

    - ``direct_gain``: E(c1) / pi * exp(-c1 D) (the forward peak taken as unscattered);
    - ``scatter_gain``: E_sc(b1 p1, c2) / pi * exp(-c1 D);
    - ``backscatter``: backscatter(b1 p1, c2);
    - ``blur``: the blur operator of the scattered water (b1 p1, c2), whose source is all
      the light leaving the surface, albedo (E(c1) + E_sc) / pi (+ emission).

    ``peak_orders`` (default :data:`PEAK_ORDERS`): every order of the forward peak's
    spread (Poisson in b f D; n-fold kernels on the return path, :class:`PeakOrdersBlur`,
    and the lamps' profiles spread n times on the lamp leg, E(c1) -> E_qd); off: one peak
    scattering on the return path (:class:`PeakSpreadBlur`) and none on the lamp leg.
    """

    peak_orders: bool = field(default_factory=lambda: PEAK_ORDERS)
    double_backscatter: bool = field(default_factory=lambda: DOUBLE_BACKSCATTER)

    @cached_property
    def waters(self) -> SimilarWaters:
        if self.double_backscatter:  # the closure after the volume's second order
            return SimilarWaters.of(self.scene.water, kappa=KAPPA_TWO_ORDERS)
        return SimilarWaters.of(self.scene.water)

    @cached_property
    def _unscattered(self) -> NDArray[np.float64]:
        """exp(-c D) (N, C) of the true water, 0 where no surface is seen."""
        d = np.where(self.geom.valid, self.geom.range, 0.0)
        t = np.exp(-d[:, None] * self.scene.water.extinction[None, :])
        t[~self.geom.valid] = 0.0
        return t

    @cached_property
    def spread_profiles(self) -> NDArray[np.float64]:
        """The lamps' profiles spread by the forward peak (:mod:`uwlab.model.beam_spread`)."""
        geom, water = self.geom, self.scene.water
        beta = float(np.max(water.extinction - self.waters.direct.extinction))
        s = geom.light_geom.s[:, geom.valid]
        m = beta * float(s.max()) if s.size else 0.0
        return spread_profiles(geom.lights, peak_psf_profile(water.phase, PSI_C), n_orders(m))

    @cached_property
    def quasi_direct(self) -> NDArray[np.float64]:
        """E_qd (N, C): the quasi-direct irradiance E(c1), its peak-scattered part
        exp(-c1 s) - exp(-c s) following the lamps' spread profiles (beam spread)."""
        geom = self.geom
        if not self.peak_orders:
            return geom.irradiance(self.waters.direct.extinction)
        e = quasi_direct_irradiance(
            geom.points,
            geom.hit.normal,
            geom.lights,
            self.spread_profiles,
            self.scene.water.extinction,
            self.waters.direct.extinction,
            geometry=geom.light_geom,
        )
        e[~geom.valid] = 0.0
        return e

    @cached_property
    def direct_gain(self) -> NDArray[np.float64]:
        """E_qd / pi * exp(-c D): the quasi-direct irradiance, seen without scattering."""
        return self.quasi_direct / np.pi * self._unscattered

    @cached_property
    def emission_direct(self) -> NDArray[np.float64]:
        return comp.emission_direct(self.geom, self.scene.water)

    @cached_property
    def scatter_irradiance(self) -> NDArray[np.float64]:
        """E_sc (N, C) of the scattered water at each pixel's surface point.

        Without the forward peak E_sc is smoother than single scattering's: it is
        evaluated on a grid twice as coarse (a quarter of ``quad.isc_points``) and
        interpolated, re-evaluating only where the range changes by more than 15 %
        between grid points (5 % for single scattering). Depth maps, whose relief changes
        the range over most grid cells (every pixel re-evaluated: 870 CPU s at 1280x800),
        take single scattering's error-controlled grid
        (:func:`~uwlab.model.components.scatter_irradiance`).
        """
        geom, water, quad = self.geom, self.waters.scattered, self.quad
        h, w = geom.shape
        if self.scatter_on_single_grid():
            return comp.scatter_irradiance(geom, water, quad=quad)
        pts = geom.points

        def evaluate(idx: NDArray[np.intp]) -> NDArray[np.float64]:
            return comp.scatter_irradiance_points(
                pts[idx], geom.hit.normal[idx], water, geom.lights, quad=quad
            )

        step = 2 * max(2, int(np.ceil(np.sqrt(h * w / quad.isc_points))))
        return comp.interpolate_smooth(
            geom, step, evaluate, water.n_channels, surface_only=True, range_tol=0.15
        )

    def scatter_on_single_grid(self) -> bool:
        """:attr:`scatter_irradiance` is on single scattering's grid (depth maps, small
        images, ``isc_points = 0``): :func:`uwlab.model.render` then evaluates both waters
        in one pass (:func:`~uwlab.model.components.scatter_irradiance_waters`)."""
        h, w = self.geom.shape
        q = self.quad
        return q.isc_points <= 0 or h * w <= 4 * q.isc_points or has_depth_map(self.scene)

    @cached_property
    def scatter_gain(self) -> NDArray[np.float64]:
        geom = self.geom
        g = self.scatter_irradiance / np.pi * self._unscattered
        g[~geom.valid] = 0.0
        return g

    def backscatter_water(self) -> Water:
        """The water of the volume light's first wide-angle scattering: the scattered
        water, or with :attr:`double_backscatter` the quasi-direct one (c1)
        (:func:`uwlab.model.render` evaluates it with the true water's in one pass)."""
        return self.waters.direct if self.double_backscatter else self.waters.scattered

    def with_second_order(self, first: NDArray[np.float64]) -> NDArray[np.float64]:
        """The volume light from its first wide-angle scattering ``first`` (the
        backscatter of :meth:`backscatter_water`): plus the second one explicit
        (:func:`volume_light`) when :attr:`double_backscatter`."""
        if not self.double_backscatter:
            return first
        return first + double_backscatter(self.geom, self.waters.scattered, quad=self.quad)

    @cached_property
    def backscatter(self) -> NDArray[np.float64]:
        """The volume light: one wide-angle scattering with quasi-direct legs,
        backscatter(b1 p1, c1), plus the second wide-angle scattering explicit, its
        once-scattered legs attenuated by c2 (:func:`volume_light`); without
        :attr:`double_backscatter`, backscatter(b1 p1, c2)."""
        first = comp.backscatter(self.geom, self.backscatter_water(), quad=self.quad)
        return self.with_second_order(first)

    @cached_property
    def blur(self) -> BlurOperator:
        geom, cam = self.geom, self.scene.camera
        focal = float(np.sqrt(cam.fx * cam.fy))
        wide: BlurOperator
        if geom.n_pixels >= BIN_MIN_PIXELS and not has_depth_map(self.scene):
            wide = binned_blur(geom, self.waters.scattered, focal, cam.project, extend="none")
        else:
            wide = make_blur_operator(replace(self.scene, water=self.waters.scattered), geom)
        d = np.where(geom.valid, geom.range, 0.0)[:, None]
        c1 = self.waters.direct.extinction[None, :]
        limit = max(geom.shape)
        kernel = peak_kernel(self.scene.water.phase, focal, limit)
        if not self.peak_orders:
            weight = (np.exp(-d * c1) - self._unscattered) / geom.solid_angle[:, None]
            weight[~geom.valid] = 0.0
            return PeakSpreadBlur(wide, kernel, np.ascontiguousarray(weight))
        beta = np.maximum(self.scene.water.extinction[None, :] - c1, 0.0)
        n = n_orders(float(np.max(d * beta)))
        weights = order_weights(d * beta, n) * (np.exp(-d * c1) / geom.solid_angle[:, None])[None]
        weights[:, ~geom.valid] = 0.0
        return PeakOrdersBlur(wide, order_kernels(kernel, n, limit), np.ascontiguousarray(weights))

    @cached_property
    def outside(self) -> OutsideSources | None:
        blur = self.blur
        if not (blur.enabled and blur.extend == "none"):
            return None
        lights = LightTable.of(self.scene.lights)
        grids = blur.outside_rays()
        hits = [intersect_all(self.scene, rays, pixel_rays=False) for rays in grids]
        found = [
            self._outside_quasi_direct(h, rays, lights) for h, rays in zip(hits, grids, strict=True)
        ]
        # like `outgoing` in view: the surface also reflects the wide-angle scattered
        # irradiance E_sc, not only the quasi-direct E_qd; one smooth E_sc for both grids
        oks = [np.isfinite(h.t) & np.any(h.albedo > 0, axis=1) for h in hits]
        radiance = [out.copy() for out, _ in found]
        if any(np.any(ok) for ok in oks):
            e_sc = scatter_irradiance_along(
                np.concatenate([r[ok] for r, ok in zip(grids, oks, strict=True)]),
                np.concatenate([h.t[ok] for h, ok in zip(hits, oks, strict=True)]),
                np.concatenate([h.normal[ok] for h, ok in zip(hits, oks, strict=True)]),
                self.waters.scattered,
                lights,
                self.quad,
            )
            start = 0
            for out, h, ok in zip(radiance, hits, oks, strict=True):
                n = int(np.count_nonzero(ok))
                out[ok] += h.albedo[ok] * e_sc[start : start + n] / np.pi
                start += n
        ranges = [t for _, t in found]
        return radiance, ranges

    def _outside_quasi_direct(
        self, hit: SurfaceHit, rays: NDArray[np.float64], lights: LightTable
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Outgoing radiance (M, C) and range (M,) beyond the view (like outside_hits)."""
        if not self.peak_orders:
            return outside_hits(replace(self.scene, water=self.waters.direct), rays, hit)
        c, c1 = self.scene.water.extinction, self.waters.direct.extinction
        return hit_quasi_direct(hit, rays, lights, self.spread_profiles, c, c1)

    @cached_property
    def irradiance(self) -> NDArray[np.float64]:
        """All the irradiance at each pixel's surface point: E_qd + E_sc."""
        e = self.quasi_direct + self.scatter_irradiance
        e[~self.geom.valid] = 0.0
        return e


def assembly(scene: Scene, geom: Geometry, quad: comp.Quadrature, orders: str) -> ModelAssembly:
    """The model's parts for ``orders`` ("single": the paper's; "multiple": every order)."""
    if orders == "single":
        return ModelAssembly(scene, geom, quad)
    if orders == "multiple":
        return AllOrdersAssembly(scene, geom, quad)
    raise ValueError(f"`orders` must be one of {', '.join(ORDERS)}, got {orders!r}")


__all__ = [
    "BIN_MIN_PIXELS",
    "DOUBLE_BACKSCATTER",
    "KAPPA",
    "AllOrdersAssembly",
    "assembly",
    "multiple_direct_gain",
    "multiple_scatter_irradiance",
    "ORDERS",
    "PSI_C",
    "EffectiveWater",
    "PeakSpreadBlur",
    "SimilarWaters",
    "TruncatedPhase",
    "peak_kernel",
    "peak_psf_profile",
    "scaled_water",
    "volume_light",
]
