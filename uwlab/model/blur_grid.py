"""The blur's far field: convolution on grids uniform in angle (azimuthal equidistant
projection around the optical axis), and the range levels its kernels are tabulated at."""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft
from numpy.typing import NDArray

from uwlab.model import blur_kernels

__all__ = [
    "GridConvolution",
    "equidistant_coords",
    "equidistant_rays",
    "grid_reference",
    "range_levels",
    "taper",
]


def equidistant_coords(rays: NDArray[np.float64]) -> NDArray[np.float64]:
    """Azimuthal-equidistant coordinates (theta cos phi, theta sin phi) of unit rays (N, 2)."""
    rho = np.hypot(rays[:, 0], rays[:, 1])
    theta = np.arctan2(rho, rays[:, 2])
    scale = np.divide(theta, rho, out=np.ones_like(rho), where=rho > 1e-15)
    return np.stack([rays[:, 0] * scale, rays[:, 1] * scale], axis=1)


def equidistant_rays(xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit rays of equidistant coordinates (inverse of :func:`equidistant_coords`)."""
    theta = np.hypot(xy[:, 0], xy[:, 1])
    s = np.divide(np.sin(theta), theta, out=np.ones_like(theta), where=theta > 1e-15)
    return np.stack([xy[:, 0] * s, xy[:, 1] * s, np.cos(theta)], axis=1)


def taper(r: NDArray[np.float64], r1: float, r2: float) -> NDArray[np.float64]:
    """Partition of unity: 1 below r1, raised-cosine to 0 at r2 (same units as r)."""
    t = np.clip((r - r1) / (r2 - r1), 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * t))


#: FFT size (cells) from which the grid's FFTs use every core
FFT_THREADS_FROM = 200_000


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
        # per column: a reduction over axis 0 of an (N, 2) array is ~20x slower
        cols = (xy[:, 0], xy[:, 1])
        lo = np.maximum(np.array([c.min() for c in cols]) - margin, -theta_cap)
        hi = np.minimum(np.array([c.max() for c in cols]) + margin, theta_cap)
        i0 = np.floor((lo - ref) / delta).astype(int)
        i1 = np.ceil((hi - ref) / delta).astype(int)
        self.origin = ref + i0 * delta
        gx = int(i1[0] - i0[0] + 1)
        gy = int(i1[1] - i0[1] + 1)
        self.shape = (gy, gx)
        xy = np.ascontiguousarray(xy, dtype=np.float64)
        ox0, oy0 = float(self.origin[0]), float(self.origin[1])
        cells = blur_kernels.grid_cells(xy, ox0, oy0, float(delta), gx, gy, bilinear)
        self.cell_x, self.cell_y, self.cell_flat = cells[:3]
        self.bilinear = bilinear
        #: cells (K, N) and weights (K, N) each receiver reads: nearest (K = 1) or bilinear
        self.read_idx, self.read_w = cells[3], cells[4]
        if bilinear:
            self._corners = [(self.read_idx[q], self.read_w[q]) for q in range(4)]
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
        #: FFT threads: one below FFT_THREADS_FROM cells (threads cost more than they save)
        self.workers = -1 if self.fft_shape[0] * self.fft_shape[1] >= FFT_THREADS_FROM else 1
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
        gy, gx = self.shape
        ox0, oy0 = float(self.origin[0]), float(self.origin[1])
        return blur_kernels.cell_solid_angles(gx, gy, float(self.delta), ox0, oy0)  # type: ignore[no-any-return]

    def set_kernels(self, values: NDArray[np.float64], values_b: NDArray[np.float64]) -> None:
        """Kernels ``values`` (for F) and ``values_b`` (for range-weighted sources), each
        (C, L, len(oy), len(ox)) on :attr:`offsets`; stored as FFTs."""
        ny, nx = self.fft_shape
        oy, ox = self.offsets
        nc, nl = values.shape[:2]
        flat = ((oy % ny) * nx + (ox % nx)).ravel()
        hats = []
        for vals in (values, values_b):
            kw = np.zeros((nc * nl, ny * nx), dtype=np.float32)
            kw[:, flat] = vals.reshape(nc * nl, -1)
            hat = sfft.rfft2(kw.reshape(nc * nl, ny, nx), workers=self.workers)
            hats.append(hat.astype(np.complex64, copy=False).reshape(nc, nl, ny, nx // 2 + 1))
        self.k_hat, self.k_hat_b = hats

    def bin_sources(self, f: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.bincount(self.cell_flat, weights=f, minlength=self.n_cells).astype(np.float64)

    def _fft(self, a: NDArray[np.float64]) -> NDArray[np.complex64]:
        gy, gx = self.shape
        return sfft.rfft2(
            a.reshape(gy, gx).astype(np.float32), s=self.fft_shape, workers=self.workers
        )

    def _ifft_into(self, a: NDArray[np.complex64], out: NDArray[np.floating]) -> None:
        gy, gx = self.shape
        out.reshape(gy, gx)[...] = sfft.irfft2(a, s=self.fft_shape, workers=self.workers)[:gy, :gx]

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


def grid_reference(
    shape: tuple[int, int], xy: NDArray[np.float64], factor: int
) -> NDArray[np.float64]:
    """Equidistant position of the centre of the factor x factor pixel block nearest the axis."""
    h, w = shape
    k = int(np.argmin(np.hypot(xy[:, 0], xy[:, 1])))
    v, u = divmod(k, w)
    u0 = min(max(u - (u % factor), 0), max(w - factor, 0))
    v0 = min(max(v - (v % factor), 0), max(h - factor, 0))
    block = (
        np.arange(v0, min(v0 + factor, h))[:, None] * w
        + np.arange(u0, min(u0 + factor, w))[None, :]
    ).reshape(-1)
    return xy[block].mean(axis=0)


def range_levels(d: NDArray[np.float64], n_max: int = 4) -> NDArray[np.float64]:
    """Log-spaced range levels spanning the finite ranges ``d`` (at least two)."""
    lo, hi = float(d.min()), float(d.max())
    if hi <= lo * 1.02:
        return np.array([lo, lo * 1.02])
    n = int(min(n_max, max(2, np.ceil(np.log(hi / lo) / np.log(1.3)) + 1)))
    return np.geomspace(lo, hi, n)
