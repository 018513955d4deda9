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

from dataclasses import dataclass

import numpy as np
import scipy.fft as sfft
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt

from uwlab.model import blur_kernels
from uwlab.model.tables import PhaseTable
from uwlab.optics.water import Water

ALPHA_MIN = 1e-7
ALPHA_MAX = 1.5
N_ALPHA = 640
N_PSI_NODES = 240


def shape_table(
    water: Water, levels: NDArray[np.float64], alphas: NDArray[np.float64]
) -> NDArray[np.float64]:
    """S(D_k, alpha) for every channel (C, L, A) [1/sr per unit b D exp(-c D)]."""
    pt = PhaseTable.of(water.phase)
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


def cumulative_moment(stab: NDArray[np.float64], alphas: NDArray[np.float64]) -> NDArray[np.float64]:
    """M(a) = int_0^a S(alpha) alpha dalpha on the alpha grid (same shape as stab)."""
    la = np.log(alphas)
    f = stab * alphas**2  # integrand in d log(alpha)
    slope = -(np.log(stab[..., 1]) - np.log(stab[..., 0])) / (la[1] - la[0])
    m0 = stab[..., 0] * alphas[0] ** 2 / np.maximum(2.0 - slope, 0.2)
    inc = 0.5 * (f[..., 1:] + f[..., :-1]) * np.diff(la)
    return np.concatenate([m0[..., None], m0[..., None] + np.cumsum(inc, axis=-1)], axis=-1)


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


@dataclass
class BlurGrid:
    """Coarse equidistant grid: cell size delta [rad], origin, shape, and pixel -> cell map."""

    delta: float
    origin: NDArray[np.float64]  # (2,) equidistant coords of cell (0, 0)
    shape: tuple[int, int]  # (Gy, Gx)
    cell_y: NDArray[np.int64]  # (N,)
    cell_x: NDArray[np.int64]
    box: tuple[int, int, int, int]  # cells receiving: y0, y1, x0, x1 (inclusive)

    @property
    def n_cells(self) -> int:
        return self.shape[0] * self.shape[1]

    @property
    def cell_flat(self) -> NDArray[np.int64]:
        return self.cell_y * self.shape[1] + self.cell_x

    def cell_rays(self) -> NDArray[np.float64]:
        gy, gx = np.mgrid[0 : self.shape[0], 0 : self.shape[1]]
        xy = np.stack([gx.reshape(-1), gy.reshape(-1)], axis=1) * self.delta + self.origin
        return equidistant_rays(xy)

    def cell_solid_angle(self) -> NDArray[np.float64]:
        gy, gx = np.mgrid[0 : self.shape[0], 0 : self.shape[1]]
        xy = np.stack([gx.reshape(-1), gy.reshape(-1)], axis=1) * self.delta + self.origin
        th = np.hypot(xy[:, 0], xy[:, 1])
        s = np.divide(np.sin(th), th, out=np.ones_like(th), where=th > 1e-15)
        return s * self.delta**2


def make_grid(
    rays: NDArray[np.float64],
    focal: float,
    *,
    factor: int,
    margin: float,
    ref: NDArray[np.float64],
    theta_cap: float = 1.45,
) -> BlurGrid:
    """Coarse grid of ``factor`` pixels per cell covering the image plus ``margin`` radians.

    ``ref`` is the equidistant position of a cell centre (chosen so that, near the axis,
    cell boundaries fall between pixel centres and every cell holds factor^2 pixels).
    """
    delta = factor / focal
    xy = equidistant_coords(rays)
    lo = np.maximum(xy.min(axis=0) - margin, -theta_cap)
    hi = np.minimum(xy.max(axis=0) + margin, theta_cap)
    i0 = np.floor((lo - ref) / delta).astype(int)
    i1 = np.ceil((hi - ref) / delta).astype(int)
    origin = ref + i0 * delta
    gx = int(i1[0] - i0[0] + 1)
    gy = int(i1[1] - i0[1] + 1)
    cx = np.rint((xy[:, 0] - origin[0]) / delta).astype(np.int64)
    cy = np.rint((xy[:, 1] - origin[1]) / delta).astype(np.int64)
    box = (int(cy.min()), int(cy.max()), int(cx.min()), int(cx.max()))
    return BlurGrid(delta, origin, (gy, gx), cy, cx, box)


def grid_reference(shape: tuple[int, int], rays: NDArray[np.float64], factor: int) -> NDArray[np.float64]:
    """Equidistant position of the centre of the factor x factor pixel block nearest the axis."""
    h, w = shape
    xy = equidistant_coords(rays)
    k = int(np.argmin(np.hypot(xy[:, 0], xy[:, 1])))
    v, u = divmod(k, w)
    u0 = min(max(u - (u % factor), 0), w - factor)
    v0 = min(max(v - (v % factor), 0), h - factor)
    block = (np.arange(v0, v0 + factor)[:, None] * w + np.arange(u0, u0 + factor)[None, :]).reshape(-1)
    return xy[block].mean(axis=0)


def range_levels(d: NDArray[np.float64], n_max: int = 4) -> NDArray[np.float64]:
    """Log-spaced range levels spanning the finite ranges ``d``."""
    lo, hi = float(d.min()), float(d.max())
    if hi <= lo * 1.02:
        return np.array([lo, lo * 1.02])
    n = int(min(n_max, max(2, np.ceil(np.log(hi / lo) / np.log(1.25)) + 1)))
    return np.geomspace(lo, hi, n)


class BlurOperator:
    """Linear map from source flux F = L_out * Omega (N, C) to blur radiance (N, C).

    Parameters
    ----------
    rays : (N, 3) pixel rays, omega : (N,) pixel solid angles, shape : (H, W)
    rng : (N,) range of each pixel (inf: open water), water : Water
    focal : mean focal length in pixels
    """

    def __init__(
        self,
        rays: NDArray[np.float64],
        omega: NDArray[np.float64],
        shape: tuple[int, int],
        rng: NDArray[np.float64],
        water: Water,
        focal: float,
        *,
        factor: int | None = None,
        radius: int | None = None,
        margin: float = 1.0,
        n_levels: int = 4,
    ):
        h, w = shape
        self.shape = shape
        self.rays = np.ascontiguousarray(rays)
        self.omega = np.ascontiguousarray(omega)
        self.water = water
        nc = water.n_channels
        valid = np.isfinite(rng)
        self.enabled = bool(np.any(valid)) and bool(np.any(water.scattering > 0))
        if factor is None:
            factor = int(max(1, min(8, round(max(h, w) / 240))))
        if radius is None:
            radius = factor + 1
        self.factor = factor
        self.radius = radius
        # effective range: open-water pixels take the range of the nearest surface pixel
        d_eff = np.where(valid, rng, 0.0).reshape(h, w)
        if self.enabled and not np.all(valid):
            _, (iy, ix) = distance_transform_edt(~valid.reshape(h, w), return_indices=True)
            d_eff = d_eff[iy, ix]
        d_eff = d_eff.reshape(-1)
        self.grid = make_grid(self.rays, focal, factor=factor, margin=margin, ref=grid_reference(shape, self.rays, factor))
        if not self.enabled:
            return
        self.levels = range_levels(d_eff[d_eff > 0], n_levels)
        self.alphas = np.geomspace(ALPHA_MIN, ALPHA_MAX, N_ALPHA)
        self.la0 = float(np.log(self.alphas[0]))
        self.dla = float(np.log(self.alphas[1]) - self.la0)
        self.stab = shape_table(water, self.levels, self.alphas)
        self.mtab = cumulative_moment(self.stab, self.alphas)
        # level interpolation weights in log D
        ld = np.log(np.clip(d_eff, self.levels[0], self.levels[-1]))
        x = np.interp(ld, np.log(self.levels), np.arange(self.levels.size))
        self.lev0 = np.minimum(x.astype(np.int64), self.levels.size - 2)
        self.levf = x - self.lev0
        b, c = water.scattering, water.extinction
        self.amp = np.ascontiguousarray(b[None, :] * d_eff[:, None] * np.exp(-c[None, :] * d_eff[:, None]))
        self.amp[d_eff <= 0] = 0.0
        self.selfw = blur_kernels.self_weights(
            self.omega, self.lev0, self.levf, self.mtab, self.la0, self.dla, *_GL8
        )
        self._build_coarse_kernels()

    # -- coarse kernels ---------------------------------------------------------------
    def _cell_average(self, ch: int, k: int, oy: NDArray[np.float64], ox: NDArray[np.float64]) -> NDArray[np.float64]:
        """Mean of S over source cells at integer offsets (oy, ox) from the receiving cell."""
        stab = self.stab[ch, k]
        lr = np.log(np.maximum(np.hypot(oy, ox) * self.grid.delta, ALPHA_MIN))
        out = np.interp(lr, np.log(self.alphas), stab)
        near = (np.abs(oy) <= 3) & (np.abs(ox) <= 3)
        sub = (np.arange(4) + 0.5) / 4 - 0.5
        su, sv = np.meshgrid(sub, sub)
        for idx in np.nonzero(near)[0]:
            if oy[idx] == 0 and ox[idx] == 0:
                out[idx] = blur_kernels._self_average(
                    self.mtab[ch, k], self.la0, self.dla, self.grid.delta**2, *_GL8
                )
                continue
            rr = np.hypot(oy[idx] + sv, ox[idx] + su).reshape(-1) * self.grid.delta
            out[idx] = np.mean(np.interp(np.log(rr), np.log(self.alphas), stab))
        return out

    def _build_coarse_kernels(self) -> None:
        gy, gx = self.grid.shape
        y0, y1, x0, x1 = self.grid.box
        ny = sfft.next_fast_len(gy + (y1 - y0) + 1, real=True)
        nx = sfft.next_fast_len(gx + (x1 - x0) + 1, real=True)
        self.fft_shape = (ny, nx)
        oy = np.arange(y0 - gy + 1, y1 + 1)
        ox = np.arange(x0 - gx + 1, x1 + 1)
        OY, OX = np.meshgrid(oy, ox, indexing="ij")
        nc = self.water.n_channels
        nl = self.levels.size
        self.k_hat = np.empty((nc, nl, ny, nx // 2 + 1), dtype=np.complex128)
        rc = int(np.ceil(self.radius / self.factor)) + 2
        self.rc = rc
        self.kc_near = np.empty((nc, nl, 2 * rc + 1, 2 * rc + 1))
        ny_off = np.arange(-rc, rc + 1)
        NY, NX = np.meshgrid(ny_off, ny_off, indexing="ij")
        for ch in range(nc):
            for k in range(nl):
                kw = np.zeros((ny, nx))
                vals = self._cell_average(ch, k, OY.reshape(-1).astype(float), OX.reshape(-1).astype(float))
                kw[OY.reshape(-1) % ny, OX.reshape(-1) % nx] = vals
                self.k_hat[ch, k] = sfft.rfft2(kw, workers=-1)
                self.kc_near[ch, k] = self._cell_average(
                    ch, k, NY.reshape(-1).astype(float), NX.reshape(-1).astype(float)
                ).reshape(2 * rc + 1, 2 * rc + 1)

    # -- application -----------------------------------------------------------------
    def _coarse_sources(self, F: NDArray[np.float64]) -> NDArray[np.float64]:
        nc = F.shape[1]
        flat = self.grid.cell_flat
        src = np.zeros((self.grid.n_cells, nc))
        for ch in range(nc):
            src[:, ch] = np.bincount(flat, weights=F[:, ch], minlength=self.grid.n_cells)
        return src

    def uncovered_solid_angle(self, camera_project) -> NDArray[np.float64]:  # type: ignore[no-untyped-def]
        """Solid angle of each coarse cell outside the image that its pixels do not cover.

        Cells whose centre projects inside the image get 0 (their pixels carry the flux);
        ``camera_project`` maps rays (M, 3) to pixel positions (M, 2).
        """
        h, w = self.shape
        cov = np.bincount(self.grid.cell_flat, weights=self.omega, minlength=self.grid.n_cells)
        cr = self.grid.cell_rays()
        uv = np.full((cr.shape[0], 2), -1e9)
        front = cr[:, 2] > 1e-6
        uv[front] = camera_project(cr[front])
        inside = front & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
        out = np.maximum(self.grid.cell_solid_angle() - cov, 0.0)
        out[inside] = 0.0
        return out

    def forward(self, F: NDArray[np.float64], extra: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Blur radiance (N, C) of pixel source flux F (N, C) plus optional cell flux ``extra``
        (n_cells, C) of surfaces outside the pixels' cones."""
        n, nc = F.shape
        if not self.enabled:
            return np.zeros((n, nc))
        F = np.ascontiguousarray(F, dtype=np.float64)
        src = self._coarse_sources(F)
        if extra is not None:
            src = src + extra
        gy, gx = self.grid.shape
        ny, nx = self.fft_shape
        out = np.zeros((n, nc))
        flat_cells = self.grid.cell_flat
        for ch in range(nc):
            s_hat = sfft.rfft2(src[:, ch].reshape(gy, gx), s=(ny, nx), workers=-1)
            acc = np.zeros(n)
            for k in range(self.levels.size):
                conv = sfft.irfft2(s_hat * self.k_hat[ch, k], s=(ny, nx), workers=-1)[:gy, :gx].reshape(-1)
                wk = np.where(self.lev0 == k, 1 - self.levf, 0.0) + np.where(self.lev0 + 1 == k, self.levf, 0.0)
                acc += wk * conv[flat_cells]
            out[:, ch] = acc * self.amp[:, ch]
        out += self._near(F, blur_kernels.near_forward)
        return out

    def adjoint(self, Y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Adjoint of :meth:`forward` with respect to F."""
        n, nc = Y.shape
        if not self.enabled:
            return np.zeros((n, nc))
        Y = np.ascontiguousarray(Y, dtype=np.float64)
        gy, gx = self.grid.shape
        ny, nx = self.fft_shape
        flat_cells = self.grid.cell_flat
        out = np.zeros((n, nc))
        for ch in range(nc):
            ya = Y[:, ch] * self.amp[:, ch]
            acc_hat = None
            for k in range(self.levels.size):
                wk = np.where(self.lev0 == k, 1 - self.levf, 0.0) + np.where(self.lev0 + 1 == k, self.levf, 0.0)
                rec = np.bincount(flat_cells, weights=wk * ya, minlength=gy * gx).reshape(gy, gx)
                term = sfft.rfft2(rec, s=(ny, nx), workers=-1) * np.conj(self.k_hat[ch, k])
                acc_hat = term if acc_hat is None else acc_hat + term
            back = sfft.irfft2(acc_hat, s=(ny, nx), workers=-1)[:gy, :gx].reshape(-1)
            out[:, ch] = back[flat_cells]
        out += self._near(Y, blur_kernels.near_adjoint)
        return out

    def _near(self, X: NDArray[np.float64], fn) -> NDArray[np.float64]:  # type: ignore[no-untyped-def]
        h, w = self.shape
        return fn(
            X, h, w, self.radius, self.rays, self.selfw, self.lev0, self.levf, self.amp,
            self.stab, self.la0, self.dla, self.kc_near, self.rc, self.grid.cell_y, self.grid.cell_x,
        )


_GL8 = np.polynomial.legendre.leggauss(8)


def uniform_plane_blur(water: Water, d: float, *, n: int = 4000) -> NDArray[np.float64]:
    """Closed form of model.md: blur of the central pixel facing a uniform infinite plane of
    unit radiance at range d: b int_0^d exp(-c (d - z)) 2 pi int_0^1 p(mu) exp(-c z / mu) dmu dz."""
    from scipy.integrate import quad

    out = []
    for b, c in zip(water.scattering, water.extinction, strict=True):
        def inner(z: float, c: float = c) -> float:
            return 2 * np.pi * quad(lambda mu: float(water.phase(mu)) * np.exp(-c * z / max(mu, 1e-300)), 0, 1, limit=200, points=[0.99, 0.999])[0]
        out.append(b * quad(lambda z: np.exp(-c * (d - z)) * inner(z), 0, d, limit=200)[0])
    return np.array(out)
