"""Baseline for bench/blur.py's operator build: uwlab/model/blur.py of main at e21c204
(before session 5's set-up work), verbatim but for this docstring's head and
blur_grid.GridConvolution, blur_tables.shape_table and range_derivative of that commit
(below). Not part of the package; do not import
it from uwlab.

Space-variant blur operator: light leaving the surface, scattered once into the line of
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
import scipy.fft as sfft
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt

from uwlab.model import blur_kernels
from uwlab.model.blur_grid import (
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
    uniform_plane_blur,
)
from uwlab.optics.phase import PhaseTable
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


# main's blur_tables.shape_table and range_derivative, verbatim
def shape_table(
    water: Water, levels: NDArray[np.float64], alphas: NDArray[np.float64]
) -> NDArray[np.float64]:
    """S(D_k, alpha) for every channel (C, L, A) [1/sr per unit b D exp(-c D)]."""
    pt = PhaseTable.log_uniform(water.phase)
    c = water.extinction
    la = np.log(alphas)
    # psi = exp(u), u uniform from log(alpha) to log(pi/2): Simpson rule
    t = np.linspace(0.0, 1.0, N_PSI_NODES + 1)
    u = la[:, None] + (np.log(np.pi / 2) - la[:, None]) * t[None, :]
    psi = np.exp(u)
    du = (np.log(np.pi / 2) - la)[:, None] / N_PSI_NODES
    wts = np.ones(N_PSI_NODES + 1)
    wts[1:-1:2] = 4.0
    wts[2:-1:2] = 2.0
    wts = wts / 3.0
    base = np.cos(psi) * pt(psi) * psi * wts[None, :] * du
    ta = np.tan(alphas)[:, None] * np.tan(psi / 2)
    pref = 1.0 / (np.cos(alphas) ** 2 * np.sin(alphas))
    out = np.empty((c.size, levels.size, alphas.size))
    for ch in range(c.size):
        for k, d in enumerate(levels):
            out[ch, k] = pref * np.sum(base * np.exp(-c[ch] * d * ta), axis=1)
    return out


def range_derivative(
    water: Water,
    levels: NDArray[np.float64],
    alphas: NDArray[np.float64],
    stab: NDArray[np.float64],
    *,
    onset: tuple[float, float] = (0.01, 0.03),
    h: float = 0.05,
    n_alpha: int = 48,
    n_z: int = 1200,
) -> NDArray[np.float64]:
    """dK/drho (C, L, A), in the units of S, for a source at range rho * D / cos(alpha).

    The kernel S assumes the source on the plane perpendicular to the receiving ray
    (rho = 1). For a source at another range the exact pairwise integral of model.md,

        K(D, rho, alpha) = D_j^3 / D^2 int_0^D exp(c z) p(psi) exp(-c r) z / r^3 dz,
        D_j = rho D / cos(alpha),

    (normalised like S; equal to S at rho = 1) is linearised in rho. The derivative is
    switched on smoothly between ``onset`` angles: closer to the ray the kernel's ridge
    moves with rho and no linearisation holds (there the ranges of neighbours agree).
    """
    pt = PhaseTable.log_uniform(water.phase)
    a_c = np.geomspace(onset[0] * 0.5, ALPHA_MAX, n_alpha)
    out = np.zeros((water.n_channels, levels.size, alphas.size))
    u = np.concatenate([np.geomspace(1e-9, 1.0, n_z // 2), np.linspace(0.0, 1.0, n_z // 2)[1:]])
    u = np.unique(u)
    ramp = np.clip(
        (np.log(alphas) - np.log(onset[0])) / (np.log(onset[1]) - np.log(onset[0])), 0, 1
    )
    ramp = 0.5 - 0.5 * np.cos(np.pi * ramp)
    for k, d in enumerate(levels):
        z = u * d
        t = d - z
        vals = []
        for rho in (1.0 - h, 1.0 + h):
            dj = rho * d / np.cos(a_c)
            dx = dj * np.sin(a_c)
            dz = t[None, :] - (dj * np.cos(a_c))[:, None]
            r = np.sqrt(dx[:, None] ** 2 + dz**2)
            psi = np.arccos(np.clip(-dz / r, -1.0, 1.0))
            geo = pt(psi) * z[None, :] / r**3
            per_ch = []
            for c in water.extinction:
                f = np.exp(c * z)[None, :] * geo * np.exp(-c * r)
                per_ch.append((dj**3 / d**2) * np.trapezoid(f, z, axis=1))
            vals.append(np.array(per_ch))
        deriv = (vals[1] - vals[0]) / (2 * h)  # (C, n_alpha)
        for ch in range(water.n_channels):
            s_c = np.interp(np.log(a_c), np.log(alphas), stab[ch, k])
            beta = np.interp(np.log(alphas), np.log(a_c), deriv[ch] / s_c)
            out[ch, k] = beta * stab[ch, k] * ramp
    return out


# main's blur_grid.GridConvolution, verbatim
class GridConvolution:
    """Shift-invariant convolution on a grid uniform in equidistant-angle coordinates.

    Sources (pixel flux) are binned into the nearest cell; receivers read their cell
    (``bilinear=False``, exact counterpart of the binning) or interpolate bilinearly.
    The kernel is given per channel and range level as a function of cell offsets.
    """

    def __init__(
        self,
        xy: NDArray[np.float64],
        delta: float,
        ref: NDArray[np.float64],
        margin: float,
        *,
        support: float | None,
        bilinear: bool,
        theta_cap: float = 1.45,
    ):
        self.delta = delta
        lo = np.maximum(xy.min(axis=0) - margin, -theta_cap)
        hi = np.minimum(xy.max(axis=0) + margin, theta_cap)
        i0 = np.floor((lo - ref) / delta).astype(int)
        i1 = np.ceil((hi - ref) / delta).astype(int)
        self.origin = ref + i0 * delta
        gx = int(i1[0] - i0[0] + 1)
        gy = int(i1[1] - i0[1] + 1)
        self.shape = (gy, gx)
        fx = (xy[:, 0] - self.origin[0]) / delta
        fy = (xy[:, 1] - self.origin[1]) / delta
        self.cell_x = np.rint(fx).astype(np.int64)
        self.cell_y = np.rint(fy).astype(np.int64)
        self.cell_flat = self.cell_y * gx + self.cell_x
        self.bilinear = bilinear
        if bilinear:
            x0 = np.clip(np.floor(fx).astype(np.int64), 0, gx - 2)
            y0 = np.clip(np.floor(fy).astype(np.int64), 0, gy - 2)
            ax = fx - x0
            ay = fy - y0
            self._corners = [
                (y0 * gx + x0, (1 - ax) * (1 - ay)),
                (y0 * gx + x0 + 1, ax * (1 - ay)),
                ((y0 + 1) * gx + x0, (1 - ax) * ay),
                ((y0 + 1) * gx + x0 + 1, ax * ay),
            ]
        #: cells (K, N) and weights (K, N) each receiver reads: nearest (K = 1) or bilinear
        if bilinear:
            self.read_idx = np.ascontiguousarray(np.stack([c for c, _ in self._corners]))
            self.read_w = np.ascontiguousarray(np.stack([wt for _, wt in self._corners]))
        else:
            self.read_idx = self.cell_flat[None, :].copy()
            self.read_w = np.ones((1, self.cell_flat.size))
        by0, by1 = int(self.cell_y.min()), int(self.cell_y.max())
        bx0, bx1 = int(self.cell_x.min()), int(self.cell_x.max())
        if support is None:
            ny = gy + (by1 - by0) + 1
            nx = gx + (bx1 - bx0) + 1
            oy = np.arange(by0 - gy + 1, by1 + 1)
            ox = np.arange(bx0 - gx + 1, bx1 + 1)
        else:
            r = int(np.ceil(support))
            ny, nx = gy + 1, gx + 1
            oy = np.arange(-r, r + 1)
            ox = np.arange(-r, r + 1)
        self.fft_shape = (sfft.next_fast_len(ny, real=True), sfft.next_fast_len(nx, real=True))
        self.offsets = np.meshgrid(oy, ox, indexing="ij")

    @property
    def n_cells(self) -> int:
        return self.shape[0] * self.shape[1]

    def cell_xy(self, cells: NDArray[np.int64] | None = None) -> NDArray[np.float64]:
        """Equidistant coordinates (M, 2) of the cells (flat indices; default: all)."""
        if cells is None:
            cells = np.arange(self.n_cells)
        gy, gx = np.divmod(cells, self.shape[1])
        return np.stack([gx, gy], axis=1) * self.delta + self.origin

    def cell_solid_angle(self) -> NDArray[np.float64]:
        th = np.hypot(*self.cell_xy().T)
        s = np.divide(np.sin(th), th, out=np.ones_like(th), where=th > 1e-15)
        return s * self.delta**2

    def set_kernels(self, values: NDArray[np.float64], values_b: NDArray[np.float64]) -> None:
        """Kernels ``values`` (for F) and ``values_b`` (for range-weighted sources), each
        (C, L, len(oy), len(ox)) on :attr:`offsets`; stored as FFTs."""
        ny, nx = self.fft_shape
        oy, ox = self.offsets
        nc, nl = values.shape[:2]
        self.k_hat = np.empty((nc, nl, ny, nx // 2 + 1), dtype=np.complex64)
        self.k_hat_b = np.empty_like(self.k_hat)
        for target, vals in ((self.k_hat, values), (self.k_hat_b, values_b)):
            for ch in range(nc):
                for k in range(nl):
                    kw = np.zeros((ny, nx), dtype=np.float32)
                    kw[oy % ny, ox % nx] = vals[ch, k]
                    target[ch, k] = sfft.rfft2(kw, workers=-1)

    def bin_sources(self, f: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.bincount(self.cell_flat, weights=f, minlength=self.n_cells).astype(np.float64)

    def _fft(self, a: NDArray[np.float64]) -> NDArray[np.complex64]:
        gy, gx = self.shape
        return sfft.rfft2(a.reshape(gy, gx).astype(np.float32), s=self.fft_shape, workers=-1)

    def _ifft_into(self, a: NDArray[np.complex64], out: NDArray[np.floating]) -> None:
        gy, gx = self.shape
        out.reshape(gy, gx)[...] = sfft.irfft2(a, s=self.fft_shape, workers=-1)[:gy, :gx]

    def _ifft(self, a: NDArray[np.complex64]) -> NDArray[np.float64]:
        out = np.empty(self.n_cells)
        self._ifft_into(a, out)
        return out

    def convolve(
        self, src: NDArray[np.float64], src_b: NDArray[np.float64], ch: int
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Per range level, K_a * src and K_b * src_b as (L, n_cells) float32 arrays."""
        s_hat, b_hat = self._fft(src), self._fft(src_b)
        nl = self.k_hat.shape[1]
        a = np.empty((nl, self.n_cells), dtype=np.float32)
        b = np.empty_like(a)
        for k in range(nl):
            self._ifft_into(s_hat * self.k_hat[ch, k], a[k])
            self._ifft_into(b_hat * self.k_hat_b[ch, k], b[k])
        return a, b

    def correlate(
        self, rec: NDArray[np.float64], rec_b: NDArray[np.float64], ch: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Adjoint of :meth:`convolve`, on (L, n_cells) arrays:
        (sum_k K_a,k^T rec_k, sum_k K_b,k^T rec_b_k)."""
        nl = self.k_hat.shape[1]
        acc = sum(self._fft(rec[k]) * np.conj(self.k_hat[ch, k]) for k in range(nl))
        acc_b = sum(self._fft(rec_b[k]) * np.conj(self.k_hat_b[ch, k]) for k in range(nl))
        return self._ifft(acc), self._ifft(acc_b)  # type: ignore[arg-type]

    @property
    def _read_matrix(self):  # type: ignore[no-untyped-def]
        """Sparse (N, n_cells) matrix of the bilinear read, and its transpose (CSR both)."""
        if not hasattr(self, "_rm"):
            import scipy.sparse as sp

            n = self.cell_flat.size
            rows = np.tile(np.arange(n), 4)
            cols = np.concatenate([idx for idx, _ in self._corners])
            vals = np.concatenate([w for _, w in self._corners])
            m = sp.csr_matrix((vals, (rows, cols)), shape=(n, self.n_cells))
            self._rm = (m, m.T.tocsr())
        return self._rm

    def read(self, cells: NDArray[np.float64]) -> NDArray[np.float64]:
        """Receiver values (N, ...) of cell values (n_cells, ...)."""
        if not self.bilinear:
            return cells[self.cell_flat]
        return np.asarray(self._read_matrix[0] @ cells)

    def read_adjoint(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Adjoint of :meth:`read`: (N, ...) -> (n_cells, ...)."""
        if not self.bilinear:
            if y.ndim == 1:
                return np.bincount(self.cell_flat, weights=y, minlength=self.n_cells).astype(
                    np.float64
                )
            return np.stack([self.read_adjoint(y[:, k]) for k in range(y.shape[1])], axis=1)
        return np.asarray(self._read_matrix[1] @ y)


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
        # open-water pixels take the range of the nearest surface pixel
        d_img = np.where(valid, rng, 0.0).reshape(h, w)
        if not np.all(valid):
            _, (iy, ix) = distance_transform_edt(~valid.reshape(h, w), return_indices=True)
            d_img = d_img[iy, ix]
        d_eff = d_img.reshape(-1)
        self.levels = range_levels(d_eff, n_levels)
        self.d_eff = np.where(d_eff > 0, d_eff, 1.0)
        self.alphas = np.geomspace(ALPHA_MIN, ALPHA_MAX, N_ALPHA)
        self.la0 = float(np.log(self.alphas[0]))
        self.dla = float(np.log(self.alphas[1]) - self.la0)
        self.stab = shape_table(water, self.levels, self.alphas)
        self.mtab = cumulative_moment(self.stab, self.alphas)
        ld = np.log(np.clip(d_eff, self.levels[0], self.levels[-1]))
        x = np.interp(ld, np.log(self.levels), np.arange(self.levels.size))
        self.lev0 = np.minimum(x.astype(np.int64), self.levels.size - 2)
        self.levf = x - self.lev0
        b, c = water.scattering, water.extinction
        self.amp = np.ascontiguousarray(
            b[None, :] * d_eff[:, None] * np.exp(-c[None, :] * d_eff[:, None])
        )
        self.selfw = self._self_weights()
        self._level_weights = [
            np.where(self.lev0 == k, 1 - self.levf, 0.0)
            + np.where(self.lev0 + 1 == k, self.levf, 0.0)
            for k in range(self.levels.size)
        ]
        self._level_weight_stack = np.ascontiguousarray(np.stack(self._level_weights))  # (L, N)
        self._inv_d = 1.0 / self.d_eff
        xy = equidistant_coords(self.rays)
        # the equidistant grid stretches tangential distances by theta / sin(theta): a
        # shift-invariant kernel on it underestimates the local integral by that factor
        th = np.hypot(xy[:, 0], xy[:, 1])
        self.grid_scale = np.ascontiguousarray(
            np.divide(th, np.sin(th), out=np.ones_like(th), where=th > 1e-8)
        )
        delta = 1.0 / focal
        r1, r2 = self.TAPER
        self.fine = GridConvolution(
            xy, delta, grid_reference(shape, xy, 1), (r2 + 2) * delta, support=r2, bilinear=False
        )
        fc = self.COARSE
        self.coarse = GridConvolution(
            xy, fc * delta, grid_reference(shape, xy, fc), self.MARGIN, support=None, bilinear=True
        )
        # sources off the receiver's perpendicular plane: K = S + dK/drho (rho - 1) with
        # rho_ij = D_j cos(alpha_ij) / D_i, i.e. (S - K1) * F + (K1 cos alpha) * (D F) / D_i
        self.k1tab = range_derivative(
            water, self.levels, self.alphas, self.stab, onset=self.K1_ONSET
        )
        self.k1cos = self.k1tab * np.cos(self.alphas)
        for grid, cpx, win in (
            (self.fine, 1.0, lambda r: taper(r, r1, r2)),
            (self.coarse, float(fc), lambda r: 1.0 - taper(r, r1, r2)),
        ):
            k_s = self._cell_kernel(grid.offsets, cpx * delta, cpx, win)
            k_1 = self._cell_kernel(grid.offsets, cpx * delta, cpx, win, table=self.k1tab)
            k_b = self._cell_kernel(grid.offsets, cpx * delta, cpx, win, table=self.k1cos)
            grid.set_kernels(k_s - k_1, k_b)
        # fine-grid kernel on the near window, for the near-field correction
        rc = self.RADIUS + 2
        self.rc = rc
        off = np.arange(-rc, rc + 1)
        self.kc_near = self._cell_kernel(
            np.meshgrid(off, off, indexing="ij"), delta, 1.0, lambda r: taper(r, r1, r2)
        )
        # near-field taps: ratio of the kernel's mean over a pixel to its centre value
        R = self.RADIUS
        poff = np.arange(-R, R + 1)
        PY, PX = np.meshgrid(poff, poff, indexing="ij")
        mean = self._cell_kernel((PY, PX), delta, 1.0, lambda r: np.ones_like(r))
        centre = np.stack(
            [
                np.stack(
                    [
                        np.interp(
                            np.log(np.maximum(np.hypot(PY, PX) * delta, ALPHA_MIN)),
                            np.log(self.alphas),
                            self.stab[ch, k],
                        )
                        for k in range(self.levels.size)
                    ]
                )
                for ch in range(self.stab.shape[0])
            ]
        )
        self.rho = np.ascontiguousarray(mean / centre)
        # cells beyond the image: solid angle not covered by pixels, and nearest pixel
        self._outside = [self._outside_cells(g, project, focal) for g in (self.fine, self.coarse)]
        # range of the surface beyond the image, continued from the nearest pixel's plane
        self._outside_d = []
        for g, (cells, _, nearest) in zip((self.fine, self.coarse), self._outside, strict=True):
            d_near = self.d_eff[nearest]
            if normals is None or cells.size == 0:
                self._outside_d.append(d_near)
                continue
            rays_c = equidistant_rays(g.cell_xy(cells))
            nrm = normals[nearest]
            num = np.einsum("ij,ij->i", nrm, self.rays[nearest])
            den = np.einsum("ij,ij->i", nrm, rays_c)
            ok = (den < -0.05) & (num < 0)
            self._outside_d.append(np.where(ok, d_near * num / np.where(ok, den, 1.0), d_near))

    # -- kernels ---------------------------------------------------------------------
    def _self_weights(self) -> NDArray[np.float64]:
        """Kernel mean over each pixel's own cone (N, C), interpolated in solid angle and range."""
        lo, hi = float(self.omega.min()), float(self.omega.max())
        grid = (
            np.geomspace(lo, hi * 1.000001, 33) if hi > lo * 1.0001 else np.array([lo, lo * 1.0001])
        )
        nc, nl = self.stab.shape[:2]
        tab = np.array(
            [
                [
                    [
                        blur_kernels.self_average(self.mtab[ch, k], self.la0, self.dla, om, *_GL8)
                        for om in grid
                    ]
                    for k in range(nl)
                ]
                for ch in range(nc)
            ]
        )
        lo_g = np.log(grid)
        lom = np.log(self.omega)
        out = np.empty((self.omega.size, nc))
        for ch in range(nc):
            per_level = np.stack([np.interp(lom, lo_g, tab[ch, k]) for k in range(nl)])
            i = np.arange(self.omega.size)
            out[:, ch] = (
                per_level[self.lev0, i] * (1 - self.levf) + per_level[self.lev0 + 1, i] * self.levf
            )
        return out

    def _cell_kernel(
        self, offsets, cell_angle: float, cell_px: float, window, table=None
    ) -> NDArray[np.float64]:  # type: ignore[no-untyped-def]
        """Cell mean of S * window at integer cell offsets, (C, L, *offsets.shape).

        ``cell_angle``: cell size [rad]; ``window`` takes distances in pixels
        (``cell_px`` pixels per cell). Cells within 3 of the origin are averaged over 4x4
        sub-samples, the origin's own cell analytically.
        """
        oy, ox = (np.asarray(o, dtype=np.float64) for o in offsets)
        r = np.hypot(oy, ox)
        la = np.log(self.alphas)
        tab = self.stab if table is None else table
        nc, nl = self.stab.shape[:2]
        out = np.empty((nc, nl) + oy.shape)
        lr = np.log(np.maximum(r * cell_angle, ALPHA_MIN))
        win = window(r * cell_px)
        near = np.nonzero((np.abs(oy) <= 3) & (np.abs(ox) <= 3))
        sub = (np.arange(4) + 0.5) / 4 - 0.5
        su, sv = (m.reshape(-1) for m in np.meshgrid(sub, sub))
        w0 = float(window(np.array(0.0)))
        # the near cells' 4x4 sub-samples, all at once: (n_near, 16)
        rr = np.hypot(oy[near][:, None] + sv[None, :], ox[near][:, None] + su[None, :])
        lrr = np.log(np.maximum(rr * cell_angle, ALPHA_MIN))
        wrr = window(rr * cell_px)
        origin = (oy[near] == 0) & (ox[near] == 0) & (table is None)
        for ch in range(nc):
            for k in range(nl):
                vals = np.interp(lr, la, tab[ch, k]) * win
                sub_mean = np.mean(np.interp(lrr, la, tab[ch, k]) * wrr, axis=1)
                if np.any(origin):
                    sub_mean[origin] = w0 * blur_kernels.self_average(
                        self.mtab[ch, k], self.la0, self.dla, cell_angle**2, *_GL8
                    )
                vals[near] = sub_mean
                out[ch, k] = vals
        return out

    def _outside_cells(
        self, grid: GridConvolution, project, focal: float
    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:  # type: ignore[no-untyped-def]
        h, w = self.shape
        cov = np.bincount(grid.cell_flat, weights=self.omega, minlength=grid.n_cells)
        dom = grid.cell_solid_angle()
        unc = np.maximum(dom - cov, 0.0)
        cand = np.nonzero(unc > 1e-3 * dom)[0]
        rays = equidistant_rays(grid.cell_xy(cand))
        uv = np.full((cand.size, 2), -1e9)
        front = rays[:, 2] > 1e-6
        uv[front] = project(rays[front])
        # a cell is fully inside (its pixels carry its flux) when its centre lies deeper in
        # the image than its own size; border cells are topped up to their solid angle
        m = 0.75 * grid.delta * focal + 0.5
        inside = (
            front
            & (uv[:, 0] >= m - 0.5)
            & (uv[:, 0] <= w - 0.5 - m)
            & (uv[:, 1] >= m - 0.5)
            & (uv[:, 1] <= h - 0.5 - m)
        )
        keep = ~inside & front
        cells = cand[keep]
        uv = uv[keep]
        px = np.clip(np.rint(uv), [0, 0], [w - 1, h - 1]).astype(np.int64)
        nearest = px[:, 1] * w + px[:, 0]
        return cells, unc[cells], nearest

    def outside_rays(self) -> list[NDArray[np.float64]]:
        """Rays of the cells beyond the image, per grid (fine, coarse)."""
        return [
            equidistant_rays(g.cell_xy(cells))
            for g, (cells, _, _) in zip((self.fine, self.coarse), self._outside, strict=True)
        ]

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
