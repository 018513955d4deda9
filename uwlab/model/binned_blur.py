"""The all-orders model's wide-angle blur on blocks of 2 x 2 pixels (issue 10 item 4: cost).

The blur of light that scattered at a wide angle (:mod:`uwlab.model.multiple`: the phase
function with its forward peak cut at psi_c) has no sharp peak: its kernel is about
A / alpha, whose first two pixels hold about 2 / focal of its integral (0.2 % at a focal
length of 1000 px). It is computed by the same :class:`~uwlab.model.blur.BlurOperator`
on a camera of half the resolution (each coarse pixel one 2 x 2 block: the block's flux
summed, its ray the mean ray, its range the mean range of the block's surface pixels),
then brought back to the pixels by bilinear interpolation of the blur divided by its
receiver amplitude b D exp(-c D), multiplied by each pixel's own amplitude: what varies
from pixel to pixel (the range at a depth step) is the pixel's, what is interpolated is
smooth. The map is linear, with its exact adjoint, so render and the affine operator use
it alike. It costs a quarter of the full-resolution operator.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from uwlab.model.blur import BlurOperator
from uwlab.model.geometry import Geometry
from uwlab.optics.water import Water

__all__ = ["BinnedBlur", "binned_blur", "bilinear_upsampling"]


def bilinear_upsampling(n: int, nc: int) -> sp.csr_matrix:
    """(n, nc) weights: pixel x from block centres at 2 k + 0.5 (clamped at the ends)."""
    u = np.clip((np.arange(n) - 0.5) / 2.0, 0.0, nc - 1.0)
    k0 = np.minimum(np.floor(u).astype(np.int64), max(nc - 2, 0))
    f = u - k0
    k1 = np.minimum(k0 + 1, nc - 1)
    rows = np.concatenate([np.arange(n), np.arange(n)])
    cols = np.concatenate([k0, k1])
    vals = np.concatenate([1.0 - f, f])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, nc))


class BinnedBlur(BlurOperator):
    """A :class:`BlurOperator` of 2 x 2 blocks, read back at the pixels (module docstring).

    Only the methods the model uses are defined (``forward``, ``adjoint``,
    ``outside_rays``, ``precompute_near``); ``inner`` is the blocks' operator.
    """

    def __init__(
        self,
        inner: BlurOperator,
        shape: tuple[int, int],
        block: NDArray[np.intp],
        up: sp.csr_matrix,
        amp: NDArray[np.float64],
    ):
        # no BlurOperator.__init__: every table is the inner operator's
        self.inner = inner
        self.shape = shape
        self.water = inner.water
        self.extend = inner.extend
        self.enabled = inner.enabled
        self.block = block
        self.n_blocks = int(inner.rays.shape[0])
        self.up = up
        self.up_t = up.T.tocsr()
        self.amp = amp
        if self.enabled:
            self.inv_amp_c = 1.0 / np.maximum(inner.amp, 1e-300)

    def _bin(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Block sums (n_blocks, C) of pixel values x (N, C) (bincount sums in pixel
        order, as np.add.at does, at a sixth of its cost)."""
        out = np.empty((self.n_blocks, x.shape[1]))
        for ch in range(x.shape[1]):
            out[:, ch] = np.bincount(self.block, weights=x[:, ch], minlength=self.n_blocks)
        return out

    def forward(
        self,
        F: NDArray[np.float64],
        outside: list[NDArray[np.float64]] | None = None,
        outside_range: list[NDArray[np.float64]] | None = None,
    ) -> NDArray[np.float64]:
        F = np.asarray(F, dtype=np.float64)
        if not self.enabled:
            return np.zeros(F.shape)
        yc = self.inner.forward(self._bin(F), outside, outside_range)
        return np.asarray(self.up @ (yc * self.inv_amp_c)) * self.amp

    def adjoint(self, Y: NDArray[np.float64]) -> NDArray[np.float64]:
        Y = np.asarray(Y, dtype=np.float64)
        if not self.enabled:
            return np.zeros(Y.shape)
        zc = np.asarray(self.up_t @ (Y * self.amp)) * self.inv_amp_c
        return np.asarray(self.inner.adjoint(zc)[self.block])

    def outside_rays(self) -> list[NDArray[np.float64]]:
        return self.inner.outside_rays()

    def precompute_near(self, *, max_elements: int = 400_000_000, lazy: bool = False) -> bool:
        return self.inner.precompute_near(max_elements=max_elements, lazy=lazy)


def binned_blur(
    geom: Geometry,
    water: Water,
    focal: float,
    project: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    *,
    extend: str,
) -> BinnedBlur:
    """The wide-angle blur of ``water`` seen through ``geom``, on 2 x 2 blocks."""
    h, w = geom.shape
    hc, wc = (h + 1) // 2, (w + 1) // 2
    yy, xx = np.divmod(np.arange(h * w), w)
    block = (yy // 2) * wc + xx // 2
    nb = hc * wc

    def block_sum(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(np.bincount(block, weights=x, minlength=nb), dtype=np.float64)

    valid = geom.valid
    cnt = block_sum(valid.astype(np.float64))
    d = np.where(valid, geom.range, 0.0)
    d_sum = block_sum(d)
    rng_c = np.where(cnt > 0, d_sum / np.maximum(cnt, 1.0), np.inf)
    rays_c = np.stack([block_sum(geom.rays[:, i]) for i in range(3)], axis=1)
    rays_c /= np.linalg.norm(rays_c, axis=1, keepdims=True)
    nrm = np.where(valid[:, None], geom.hit.normal, 0.0)
    normals_c = np.stack([block_sum(nrm[:, i]) for i in range(3)], axis=1)
    norm = np.linalg.norm(normals_c, axis=1, keepdims=True)
    normals_c = np.divide(normals_c, norm, out=np.zeros_like(normals_c), where=norm > 0)
    omega_c = block_sum(geom.solid_angle)

    def project_c(rays: NDArray[np.float64]) -> NDArray[np.float64]:
        return (np.asarray(project(rays)) - 0.5) / 2.0

    inner = BlurOperator(
        rays_c,
        omega_c,
        (hc, wc),
        rng_c,
        water,
        focal / 2.0,
        project_c,
        extend=extend,
        normals=normals_c,
    )
    up = sp.kron(bilinear_upsampling(h, hc), bilinear_upsampling(w, wc), format="csr")
    if inner.enabled:
        # each pixel's own receiver amplitude b D exp(-c D) (open water: the blocks')
        amp_up = np.asarray(up @ inner.amp)
        b, c = water.scattering, water.extinction
        own = b[None, :] * d[:, None] * np.exp(-c[None, :] * d[:, None])
        amp = np.where(valid[:, None], own, amp_up)
    else:
        amp = np.zeros((h * w, water.n_channels))
    return BinnedBlur(inner, (h, w), block, up, np.ascontiguousarray(amp))
