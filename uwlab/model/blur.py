"""Space-variant blur operator: light leaving the surface, scattered once into the line of
sight (model.md component 3), as a linear map of the surface's outgoing flux.

For a receiving pixel i at range D and a source direction at angle alpha from its ray,
with the surface locally perpendicular to the ray, the blur integral reduces to

    K(D, alpha) = b D exp(-c D) S(D, alpha),
    S(D, alpha) = 1/(cos^2 alpha sin alpha) int_alpha^{pi/2} cos psi p(psi)
                  exp(-c D tan(alpha) tan(psi/2)) dpsi,

so that L_blur,i = sum_j K(D_i, alpha_ij) L_out,j Omega_j (exact for a fronto-parallel
plane; see docs/decisions/0002-blur-operator.md). K ~ 1/alpha is integrable but singular,
so the operator is split (ADR 0002):

* far field: a shift-invariant convolution on a coarse grid uniform in angle (azimuthal
  equidistant projection around the optical axis), extended beyond the field of view, by
  FFT at a few range levels interpolated in log D (a piecewise-interpolated PSF in range,
  after Nagy & O'Leary);
* near field: an exact sum over a (2R+1)^2 pixel window using the true angles between
  pixel rays, with the pixel's own cone integrated analytically, minus the coarse-grid
  representation of the same sources.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from uwlab.model import blur_geometry, blur_kernels
from uwlab.model.blur_grid import (
    GridConvolution,
    equidistant_coords,
    equidistant_rays,
    grid_reference,
    range_levels,
    taper,
)
from uwlab.model.blur_tables import (
    ALPHA_MAX,
    ALPHA_MIN,
    N_ALPHA,
    N_PSI_NODES,
    cumulative_moment,
    oblique_plane_blur,
    range_derivative,
    shape_table,
    uniform_plane_blur,
)
from uwlab.optics.water import Water

__all__ = [
    "ALPHA_MAX",
    "ALPHA_MIN",
    "N_ALPHA",
    "N_PSI_NODES",
    "BlurOperator",
    "GridConvolution",
    "cumulative_moment",
    "equidistant_coords",
    "equidistant_rays",
    "grid_reference",
    "oblique_plane_blur",
    "range_derivative",
    "range_levels",
    "shape_table",
    "taper",
    "uniform_plane_blur",
]

#: 8-point Gauss-Legendre nodes and weights for the pixel's own cone
_GL8 = np.polynomial.legendre.leggauss(8)


class BlurOperator:
    """Linear map from source flux F = L_out * Omega (N, C) to blur radiance (N, C).

    Parameters
    ----------
    rays : (N, 3) unit pixel rays; omega : (N,) pixel solid angles [sr]; shape : (H, W)
    rng : (N,) range of each pixel [m] (inf: open water); water : Water
    focal : mean focal length [px]
    project : callable mapping rays (M, 3) to pixel positions (M, 2) (cells outside the image)
    extend : "none" | "replicate"
        How sources beyond the field of view are formed inside the operator: not at all
        (pass them to :meth:`forward` as ``outside``) or from the nearest image pixel.
    """

    #: taper between the fine and the coarse grid [fine cells ~ pixels]
    TAPER = (20.0, 40.0)
    #: pixels per coarse cell
    COARSE = 8
    #: near-field window half-width [px]
    RADIUS = 2
    #: angular extent covered beyond the image [rad]
    MARGIN = 1.2
    #: angles [rad] between which the range-derivative correction is switched on
    K1_ONSET = (0.01, 0.03)

    def __init__(
        self,
        rays: NDArray[np.float64],
        omega: NDArray[np.float64],
        shape: tuple[int, int],
        rng: NDArray[np.float64],
        water: Water,
        focal: float,
        project,  # type: ignore[no-untyped-def]
        *,
        extend: str = "none",
        n_levels: int = 4,
        normals: NDArray[np.float64] | None = None,
    ):
        h, w = shape
        self.shape = shape
        self.rays = np.ascontiguousarray(rays, dtype=np.float64)
        self.omega = np.ascontiguousarray(omega, dtype=np.float64)
        self.water = water
        self.extend = extend
        valid = np.isfinite(rng)
        self.enabled = bool(np.any(valid)) and bool(np.any(water.scattering > 0))
        if not self.enabled:
            return
        geo = blur_geometry.geometry(
            self.rays,
            self.omega,
            shape,
            np.asarray(rng, dtype=np.float64),
            focal,
            project,
            normals,
            n_levels,
            self.TAPER,
            self.COARSE,
            self.MARGIN,
        )
        self.levels = geo.levels
        self.d_eff = geo.d_eff
        self.lev0, self.levf = geo.lev0, geo.levf
        self._level_weight_stack = geo.level_weight_stack  # (L, N)
        self._inv_d = geo.inv_d
        self.grid_scale = geo.grid_scale
        self.fine, self.coarse = geo.grids()
        self._outside, self._outside_d = geo.outside, geo.outside_d
        self._outside_rays = geo.outside_rays
        self.alphas = np.geomspace(ALPHA_MIN, ALPHA_MAX, N_ALPHA)
        self._la = np.log(self.alphas)
        self.la0 = float(np.log(self.alphas[0]))
        self.dla = float(np.log(self.alphas[1]) - self.la0)
        self.stab = shape_table(water, self.levels, self.alphas)
        self.mtab = cumulative_moment(self.stab, self.alphas)
        b, c = water.scattering, water.extinction
        d_raw = geo.d_raw
        self.amp = np.ascontiguousarray(
            b[None, :] * d_raw[:, None] * np.exp(-c[None, :] * d_raw[:, None])
        )
        self.selfw = self._self_weights()
        delta = 1.0 / focal
        fc = self.COARSE
        # sources off the receiver's perpendicular plane: K = S + dK/drho (rho - 1) with
        # rho_ij = D_j cos(alpha_ij) / D_i, i.e. (S - K1) * F + (K1 cos alpha) * (D F) / D_i
        self.k1tab = range_derivative(
            water, self.levels, self.alphas, self.stab, onset=self.K1_ONSET
        )
        self.k1cos = self.k1tab * np.cos(self.alphas)
        for grid, cpx, mode in ((self.fine, 1.0, 0), (self.coarse, float(fc), 1)):
            k_s, k_1, k_b = self._cell_kernels(
                grid.offsets, cpx * delta, cpx, mode, (self.stab, self.k1tab, self.k1cos)
            )
            grid.set_kernels(k_s - k_1, k_b)
        # fine-grid kernel on the near window, for the near-field correction
        rc = self.RADIUS + 2
        self.rc = rc
        off = np.arange(-rc, rc + 1)
        (self.kc_near,) = self._cell_kernels(
            np.meshgrid(off, off, indexing="ij"), delta, 1.0, 0, (self.stab,)
        )
        # near-field taps: ratio of the kernel's mean over a pixel to its centre value
        R = self.RADIUS
        poff = np.arange(-R, R + 1)
        taps = np.meshgrid(poff, poff, indexing="ij")
        (mean,) = self._cell_kernels(taps, delta, 1.0, 2, (self.stab,))
        (centre,) = self._cell_kernels(taps, delta, 1.0, 2, (self.stab,), near=-1)
        self.rho = np.ascontiguousarray(mean / centre)

    # -- kernels ---------------------------------------------------------------------
    def _self_weights(self) -> NDArray[np.float64]:
        """Kernel mean over each pixel's own cone (N, C), interpolated in solid angle and range."""
        lo, hi = float(self.omega.min()), float(self.omega.max())
        grid = (
            np.geomspace(lo, hi * 1.000001, 33) if hi > lo * 1.0001 else np.array([lo, lo * 1.0001])
        )
        nc, nl = self.stab.shape[:2]
        mtab = np.ascontiguousarray(self.mtab.reshape(nc * nl, -1))
        tab = blur_kernels.self_average_table(mtab, self.la0, self.dla, grid, *_GL8)
        return blur_kernels.level_interp(  # type: ignore[no-any-return]
            np.log(self.omega), np.log(grid), tab.reshape(nc, nl, -1), self.lev0, self.levf
        )

    def _cell_kernels(
        self,
        offsets: tuple[NDArray[np.int64], NDArray[np.int64]] | list[NDArray[np.int64]],
        cell_angle: float,
        cell_px: float,
        mode: int,
        tables: tuple[NDArray[np.float64], ...],
        *,
        near: int = 3,
    ) -> list[NDArray[np.float64]]:
        """Cell means of table * window at integer cell offsets, (C, L, *offsets.shape) per
        table (the first is ``self.stab``, whose origin cell is integrated analytically).

        ``cell_angle``: cell size [rad]; the window (``mode``: 0 the fine grid's taper, 1
        its complement, 2 none) takes distances in pixels (``cell_px`` pixels per cell).
        Cells within ``near`` of the origin are averaged over 4x4 sub-samples
        (:func:`uwlab.model.blur_kernels.cell_means`, one pass for every table)."""
        oy, ox = (np.asarray(o, dtype=np.float64) for o in offsets)
        nc, nl = self.stab.shape[:2]
        tab_t = np.ascontiguousarray(np.concatenate([t.reshape(nc * nl, -1) for t in tables]).T)
        r1, r2 = self.TAPER
        vals = blur_kernels.cell_means(
            oy.ravel(),
            ox.ravel(),
            cell_angle,
            cell_px,
            mode,
            r1,
            r2,
            self._la,
            tab_t,
            ALPHA_MIN,
            near,
        ).T
        at = np.flatnonzero((oy.ravel() == 0) & (ox.ravel() == 0))
        if near >= 0 and at.size:
            t0 = float(taper(np.array(0.0), r1, r2))
            w0 = (t0, 1.0 - t0, 1.0)[mode]
            mtab = np.ascontiguousarray(self.mtab.reshape(nc * nl, -1))
            own = blur_kernels.self_average_table(
                mtab, self.la0, self.dla, np.array([cell_angle**2]), *_GL8
            )
            vals[: nc * nl, at[0]] = w0 * own[:, 0]
        return [v.reshape((nc, nl) + oy.shape) for v in np.split(vals, len(tables))]

    def outside_rays(self) -> list[NDArray[np.float64]]:
        """Rays of the cells beyond the image, per grid (fine, coarse) (kept from the
        set-up; callers must not modify them)."""
        return list(self._outside_rays)

    # -- application -------------------------------------------------------------------
    def forward(
        self,
        F: NDArray[np.float64],
        outside: list[NDArray[np.float64]] | None = None,
        outside_range: list[NDArray[np.float64]] | None = None,
    ) -> NDArray[np.float64]:
        """Blur radiance (N, C) of pixel source flux F (N, C).

        ``outside``: per grid, the outgoing radiance (M, C) seen along :meth:`outside_rays`
        (surfaces beyond the field of view) and ``outside_range`` their range (M,) [m];
        with ``extend="replicate"`` the nearest pixel's radiance F/Omega is used instead,
        at the range of the nearest pixel's plane continued.
        """
        n, nc = F.shape
        if not self.enabled:
            return np.zeros((n, nc))
        F = np.ascontiguousarray(F, dtype=np.float64)
        out = np.zeros((n, nc))
        for gi, grid in enumerate((self.fine, self.coarse)):
            cells, unc, nearest = self._outside[gi]
            for ch in range(nc):
                src = grid.bin_sources(F[:, ch])
                src_b = grid.bin_sources(F[:, ch] * self.d_eff)
                extra = None
                if outside is not None:
                    extra = unc * outside[gi][:, ch]
                elif self.extend == "replicate":
                    extra = unc * F[nearest, ch] / self.omega[nearest]
                if extra is not None:
                    d_out = self._outside_d[gi] if outside_range is None else outside_range[gi]
                    src[cells] += extra
                    src_b[cells] += extra * d_out
                conv_a, conv_b = grid.convolve(src, src_b, ch)  # (L, n_cells)
                blur_kernels.far_gather(
                    conv_a,
                    conv_b,
                    grid.read_idx,
                    grid.read_w,
                    self._level_weight_stack,
                    self._inv_d,
                    self.amp[:, ch] * self.grid_scale,
                    out,
                    ch,
                )
        out += self._near(F, adjoint=False)
        return out

    def adjoint(self, Y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Adjoint of :meth:`forward` with respect to F (``outside`` = None)."""
        n, nc = Y.shape
        if not self.enabled:
            return np.zeros((n, nc))
        Y = np.ascontiguousarray(Y, dtype=np.float64)
        out = np.zeros((n, nc))
        for gi, grid in enumerate((self.fine, self.coarse)):
            cells, unc, nearest = self._outside[gi]
            for ch in range(nc):
                ya = Y[:, ch] * self.amp[:, ch] * self.grid_scale
                rec = np.zeros((self.levels.size, grid.n_cells))
                rec_b = np.zeros_like(rec)
                blur_kernels.far_scatter(
                    ya,
                    grid.read_idx,
                    grid.read_w,
                    self._level_weight_stack,
                    self._inv_d,
                    rec,
                    rec_b,
                )
                back, back_b = grid.correlate(rec, rec_b, ch)
                out[:, ch] += back[grid.cell_flat] + back_b[grid.cell_flat] * self.d_eff
                if self.extend == "replicate":
                    both = back[cells] + back_b[cells] * self._outside_d[gi]
                    out[:, ch] += np.bincount(nearest, weights=both * unc, minlength=n) / self.omega
        out += self._near(Y, adjoint=True)
        return out

    #: near-field weights held at once (entries); larger images are done in row chunks
    NEAR_CHUNK = 60_000_000

    def _near_rows(self, row0: int, row1: int) -> NDArray[np.float32]:
        h, w = self.shape
        return blur_kernels.near_weights(row0, row1, h, w, *self._near_args())  # type: ignore[no-any-return]

    def precompute_near(self, *, max_elements: int = 400_000_000, lazy: bool = False) -> bool:
        """Store the near-field weights (N, (2R+1)^2, C) float32 for repeated application
        (restoration, fitting); skipped (False) above ``max_elements`` entries.

        ``lazy``: only mark them to be stored; the first application (forward or adjoint)
        builds them (:attr:`near_build_seconds` then holds that build's wall time), so an
        operator that is built but never applied does not pay for them."""
        if not self.enabled:
            return False
        n, nc = self.amp.shape
        side = 2 * self.RADIUS + 1
        if n * side * side * nc > max_elements:
            return False
        if lazy:
            self._near_pending = True
            return True
        self._store_near()
        return True

    #: wall seconds the stored near-field weights took to build (None: not built)
    near_build_seconds: float | None = None

    def _store_near(self) -> NDArray[np.float32]:
        t0 = time.perf_counter()
        self._near_w = self._near_rows(0, self.shape[0])
        self._near_pending = False
        self.near_build_seconds = time.perf_counter() - t0
        return self._near_w

    def _near_args(self) -> tuple:  # type: ignore[type-arg]
        return (
            self.RADIUS,
            self.rays,
            self.selfw,
            self.lev0,
            self.levf,
            self.amp,
            self.stab,
            self.la0,
            self.dla,
            self.kc_near.reshape(*self.kc_near.shape[:2], -1),
            self.rc,
            self.fine.cell_y,
            self.fine.cell_x,
            self.rho.reshape(*self.rho.shape[:2], -1),
            self.grid_scale,
        )

    def _near(self, X: NDArray[np.float64], *, adjoint: bool) -> NDArray[np.float64]:
        """Near-field part (N, C): stored weights, or weights built a few rows at a time."""
        h, w = self.shape
        apply = blur_kernels.apply_weights_adjoint if adjoint else blur_kernels.apply_weights
        out = np.zeros_like(X)
        if not np.any(X):  # e.g. the offset of a scene without emission
            return out
        stored = getattr(self, "_near_w", None)
        if stored is None and getattr(self, "_near_pending", False):
            stored = self._store_near()
        if stored is not None:
            apply(stored, X, h, w, self.RADIUS, 0, out)
            return out
        if not adjoint:  # one forward application (render): weights built on the fly
            blur_kernels.near_forward(
                np.ascontiguousarray(X, dtype=np.float64), out, h, w, *self._near_args()
            )
            return out
        side = 2 * self.RADIUS + 1
        rows = max(1, self.NEAR_CHUNK // (w * side * side * X.shape[1]))
        for row0 in range(0, h, rows):
            row1 = min(h, row0 + rows)
            apply(self._near_rows(row0, row1), X, h, w, self.RADIUS, row0, out)
        return out
