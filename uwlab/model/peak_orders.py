"""Every order of the forward peak's spread (issue 10, ADR 0006).

Of the quasi-direct light exp(-c1 D) of a leg of length D, the part that scattered n times
inside the forward peak is Poisson: exp(-c D) (beta D)^n / n!, beta = c - c1 = b f.
Each peak scattering turns the light by an angle drawn from the peak's one-scattering
point spread K (:func:`uwlab.model.multiple.peak_psf_profile`; small angles, uniform
along the leg), so n of them spread it by the n-fold convolution K^{*n}: the spread
widens like sqrt(n), and in turbid water (beta D of 2-4 at the far edge of a scene at
optical depth 3) most of the peak's light scattered several times. One K for all n
puts too much light back where it came from (bright near surfaces too bright, dim far
ones too dark).

- Return path (surface -> camera): :class:`PeakOrdersBlur`, sum over n of
  K^{*n} * (w_n F), w_n (N, C) the Poisson weights of each pixel's range.
- Lamp -> surface leg: :func:`order_profiles`, the lamps' profiles convolved n times.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sp_fft

from uwlab.model.blur import BlurOperator
from uwlab.model.peak_spread import PeakSpread, SpreadSum

#: the last order kept (its weight takes the Poisson tail beyond it)
MAX_ORDER = 12
#: orders are added until the Poisson tail beyond them is below this at the largest beta D
TAIL = 2e-3


def n_orders(m_max: float) -> int:
    """Orders 1..N of the peak needed for Poisson means up to ``m_max`` (N >= 1).

    Examples
    --------
    >>> n_orders(0.0), n_orders(1.0), n_orders(3.0), n_orders(50.0)
    (1, 5, 9, 12)
    """
    if not np.isfinite(m_max) or m_max <= 0.0:
        return 1
    n = 1
    while n < MAX_ORDER and _poisson_sf(n, m_max) > TAIL:
        n += 1
    return n


def _poisson_sf(n: int, m: float) -> float:
    """P(X > n) for X ~ Poisson(m), by the sum of the first n + 1 terms (absolute error
    ~1e-16, against a tail of ``TAIL``; scipy.stats costs 0.5 s of start-up)."""
    term = math.exp(-m)
    cdf = term
    for k in range(1, n + 1):
        term *= m / k
        cdf += term
    return max(1.0 - cdf, 0.0)


def order_weights(m: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Poisson weights (n, *m.shape) of orders 1..n for means m, the last order with the
    tail: sum = 1 - exp(-m)."""
    # the recursion pmf(k) = pmf(k - 1) m / k (scipy's pmf costs 0.4 s per 1280x800x3
    # call); the last order takes the rest of 1 - exp(-m), so the sum holds to rounding
    m = np.asarray(m, dtype=np.float64)
    w = np.empty((n, *m.shape))
    w[0] = m * np.exp(-m)
    for k in range(1, n):
        np.multiply(w[k - 1], m, out=w[k])
        w[k] *= 1.0 / (k + 1)
    if n > 1:
        w[-1] = np.maximum(-np.expm1(-m) - w[:-1].sum(axis=0), 0.0)
    else:
        w[0] = -np.expm1(-m)
    return w


def order_kernels(kernel: NDArray[np.float64], n: int, limit: int) -> list[NDArray[np.float64]]:
    """K^{*1..n} on the pixel grid (each (2R_i+1)^2, sum 1): repeated convolution of the
    one-scattering ``kernel``, the radius growing by kernel's radius per order up to
    ``limit`` (cropped and renormalised there)."""
    r1 = kernel.shape[0] // 2
    out = [kernel]
    cur = kernel
    for _ in range(1, n):
        r = cur.shape[0] // 2
        # a fast FFT length (2 (r + r1) + 1 is odd, often with a large prime factor):
        # the same linear convolution, no wrap-around reaches it
        size = sp_fft.next_fast_len(2 * (r + r1) + 1, real=True)
        full = sp_fft.irfft2(
            sp_fft.rfft2(cur, s=(size, size)) * sp_fft.rfft2(kernel, s=(size, size)),
            s=(size, size),
        )
        rn = min(r + r1, max(limit, r1))
        c = r + r1
        nxt = np.maximum(full[c - rn : c + rn + 1, c - rn : c + rn + 1], 0.0)
        nxt /= nxt.sum()
        out.append(np.asarray(nxt, dtype=np.float64))
        cur = nxt
    return out


def weights_per_delta(delta: float, d: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """(n, *d.shape) Poisson weights of orders 1..n for the means delta d over delta
    (:func:`order_weights` / delta): smooth in delta down to 0, where the first order's is
    d and the others' 0. Tables in delta of light spread by the peak divide it out."""
    d = np.asarray(d, np.float64)
    if delta <= 0.0:
        out = np.zeros((n, *d.shape))
        out[0] = d
        return out
    return order_weights(delta * d, n) / delta


def spread_orders(
    sources: list[NDArray[np.float64]],
    kernels: list[list[NDArray[np.float64]]],
    shape: tuple[int, int],
) -> list[NDArray[np.float64]]:
    """sum_n K_n * sources[n] (N, k) for each kernel set ``kernels[j]`` (the orders' K^{*n},
    :func:`order_kernels`), as :class:`PeakOrdersBlur` spreads them (each image extended
    beyond its border by repeating it; the extension is the same for every order, so one
    FFT size, that of the largest kernel, serves all and the orders are summed in the
    frequency domain: one inverse transform per kernel set)."""
    h, w = int(shape[0]), int(shape[1])
    r = max(k.shape[0] // 2 for ks in kernels for k in ks)
    size = (
        sp_fft.next_fast_len(h + 2 * r, real=True),
        sp_fft.next_fast_len(w + 2 * r, real=True),
    )
    rows, cols = _clip_index(h, r), _clip_index(w, r)
    spectra = [
        sp_fft.rfft2(
            np.asarray(x, np.float64).reshape(h, w, -1)[rows][:, cols], s=size, axes=(0, 1)
        )
        for x in sources
    ]
    out = []
    for ks in kernels:
        if len(ks) != len(sources):
            raise ValueError(f"{len(ks)} kernels for {len(sources)} orders of sources")
        acc = np.zeros_like(spectra[0])
        for k, xf in zip(ks, spectra, strict=True):
            rk = k.shape[0] // 2
            big = np.zeros((2 * r + 1, 2 * r + 1))
            big[r - rk : r + rk + 1, r - rk : r + rk + 1] = k
            acc += sp_fft.rfft2(big, s=size)[..., None] * xf
        conv = sp_fft.irfft2(acc, s=size, axes=(0, 1))
        out.append(
            np.ascontiguousarray(conv[2 * r : 2 * r + h, 2 * r : 2 * r + w]).reshape(h * w, -1)
        )
    return out


def _clip_index(n: int, r: int) -> NDArray[np.intp]:
    return np.clip(np.arange(-r, n + r), 0, n - 1).astype(np.intp)


class PeakOrdersBlur(BlurOperator):
    """The wide-angle blur plus the spread of the light scattered in the forward peak,
    every order of the peak: forward(F) = wide blur(F) + sum_n K^{*n} * (w_n F).

    w_n (N, C) = exp(-c D) (beta D)^n / n! / Omega (the last with the Poisson tail), so
    sum_n w_n = (exp(-c1 D) - exp(-c D)) / Omega as in
    :class:`uwlab.model.multiple.PeakSpreadBlur` (which is the n = 1 kernel for all).
    Every other attribute is the wide blur's (the arrays are shared, not copied); the wide
    blur is applied by its own methods.
    """

    def __init__(
        self,
        wide: BlurOperator,
        kernels: list[NDArray[np.float64]],
        weights: NDArray[np.float64],
    ):
        self.__dict__.update(wide.__dict__)
        self.wide = wide
        self.kernels = kernels
        self.weights = weights  # (n, N, C)
        self.peaks = [PeakSpread(k, self.shape) for k in kernels]
        #: the forward spread of every order at once (one inverse FFT)
        self.spread_sum = SpreadSum(kernels, self.shape)

    def outside_rays(self) -> list[NDArray[np.float64]]:
        return self.wide.outside_rays()

    def precompute_near(self, *, max_elements: int = 400_000_000, lazy: bool = False) -> bool:
        return self.wide.precompute_near(max_elements=max_elements, lazy=lazy)

    @property
    def weight(self) -> NDArray[np.float64]:
        """Sum of the orders' weights (N, C)."""
        return np.asarray(self.weights.sum(axis=0), dtype=np.float64)

    def forward(
        self,
        F: NDArray[np.float64],
        outside: list[NDArray[np.float64]] | None = None,
        outside_range: list[NDArray[np.float64]] | None = None,
    ) -> NDArray[np.float64]:
        out = self.wide.forward(F, outside, outside_range)
        if self.enabled:
            x = np.asarray(F, dtype=np.float64)
            out += self.spread_sum.apply([x * w for w in self.weights])
        return out

    def adjoint(self, Y: NDArray[np.float64]) -> NDArray[np.float64]:
        out = self.wide.adjoint(Y)
        if self.enabled:
            y = np.asarray(Y, dtype=np.float64)
            for peak, w in zip(self.peaks, self.weights, strict=True):
                out += w * peak.apply(y, adjoint=True)
        return out
