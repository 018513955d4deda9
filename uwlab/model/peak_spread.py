"""The forward peak's spread of images: K * x with the peak's point spread K.

Used by :class:`uwlab.model.multiple.PeakSpreadBlur` (render and operator) and by the
water-fit surrogate's tables, so both spread light the same way.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import fft as sp_fft


class PeakSpread:
    """The peak's spread K * x of images (N, n) of ``shape`` (row-major pixels), the image
    extended beyond its border by ``kernel.shape[0] // 2`` pixels repeating the border;
    all columns in one real FFT of the extended size (no wrap-around reaches the image).
    What :class:`PeakSpreadBlur` adds to the wide blur, for any per-pixel sources (the
    water fit's tables)."""

    def __init__(self, kernel: NDArray[np.float64], shape: tuple[int, int]):
        self.kernel = kernel
        self.shape = (int(shape[0]), int(shape[1]))
        self._pad = kernel.shape[0] // 2
        self._kernel_fft: tuple[tuple[int, int], NDArray[np.complex128]] | None = None
        self._sum = SpreadSum([kernel], self.shape)

    def apply_each(
        self, x: NDArray[np.float64], kernels: Sequence[NDArray[np.float64]]
    ) -> Iterator[NDArray[np.float64]]:
        """K_i * x (N, n) for each of ``kernels`` (each the shape of ``kernel``), the
        extended x transformed once."""
        h, w = self.shape
        r = self._pad
        size = (
            sp_fft.next_fast_len(h + 2 * r, real=True),
            sp_fft.next_fast_len(w + 2 * r, real=True),
        )
        img = x.reshape(h, w, -1)
        xf = sp_fft.rfft2(img[mirror_index(h, r)][:, mirror_index(w, r)], s=size, axes=(0, 1))
        for k in kernels:
            if k.shape != self.kernel.shape:
                raise ValueError(f"kernel shape {k.shape} is not {self.kernel.shape}")
            kf = sp_fft.rfft2(k, s=size)[..., None]
            conv = sp_fft.irfft2(xf * kf, s=size, axes=(0, 1))
            yield np.ascontiguousarray(conv[2 * r : 2 * r + h, 2 * r : 2 * r + w]).reshape(x.shape)

    def apply(self, x: NDArray[np.float64], adjoint: bool = False) -> NDArray[np.float64]:
        """K * x (N, n) (or its adjoint)."""
        if not adjoint:
            return self._sum.apply([x])
        h, w = self.shape
        r = self._pad
        img = x.reshape(h, w, -1)
        rows = mirror_index(h, r)
        cols = mirror_index(w, r)
        size = (
            sp_fft.next_fast_len(h + 2 * r, real=True),
            sp_fft.next_fast_len(w + 2 * r, real=True),
        )
        if self._kernel_fft is None or self._kernel_fft[0] != size:
            self._kernel_fft = (size, sp_fft.rfft2(self.kernel, s=size)[..., None])
        kf = self._kernel_fft[1]
        placed = np.zeros((*size, img.shape[2]))
        placed[2 * r : 2 * r + h, 2 * r : 2 * r + w] = img
        corr = sp_fft.irfft2(sp_fft.rfft2(placed, axes=(0, 1)) * np.conj(kf), s=size, axes=(0, 1))[
            : h + 2 * r, : w + 2 * r
        ]
        folded = np.zeros((h, w + 2 * r, img.shape[2]))
        np.add.at(folded, rows, corr)
        back = np.zeros((w, h, img.shape[2]))
        np.add.at(back, cols, folded.transpose(1, 0, 2))
        return np.ascontiguousarray(back.transpose(1, 0, 2)).reshape(x.shape)


class SpreadSum:
    """sum_i K_i * x_i (N, n) of images of ``shape`` for kernels of any odd sizes: every
    x_i extended by the largest kernel's radius R (repeating the border, as
    :class:`PeakSpread`), each transformed once and multiplied by its kernel's spectrum,
    the products summed and transformed back once (n + 1 FFTs of the images, not 2 n).

    In single precision (rounding ~1e-7 of the image's largest value, far below the
    model's error) with the channels first (contiguous planes): the largest FFTs of a
    render. The kernels' spectra are kept for the next call (the affine operator applies
    the same kernels many times).
    """

    def __init__(self, kernels: Sequence[NDArray[np.float64]], shape: tuple[int, int]):
        self.kernels = list(kernels)
        self.shape = (int(shape[0]), int(shape[1]))
        self.radius = max(k.shape[0] // 2 for k in self.kernels)
        h, w = self.shape
        r = self.radius
        self.size = (
            sp_fft.next_fast_len(h + 2 * r, real=True),
            sp_fft.next_fast_len(w + 2 * r, real=True),
        )
        self._spectra: list[NDArray[np.complex64]] | None = None

    def spectra(self) -> list[NDArray[np.complex64]]:
        """The kernels' spectra, each kernel centred in a (2R + 1)^2 square (one offset)."""
        if self._spectra is None:
            r = self.radius
            out = []
            for k in self.kernels:
                rk = k.shape[0] // 2
                placed = np.zeros((2 * r + 1, 2 * r + 1), dtype=np.float32)
                placed[r - rk : r + rk + 1, r - rk : r + rk + 1] = k
                out.append(sp_fft.rfft2(placed, s=self.size))
            self._spectra = out
        return self._spectra

    def apply(self, xs: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
        """sum_i K_i * xs[i] (N, n), one x per kernel."""
        if len(xs) != len(self.kernels):
            raise ValueError(f"{len(xs)} images for {len(self.kernels)} kernels")
        h, w = self.shape
        r = self.radius
        acc: NDArray[np.complex64] | None = None
        nc = xs[0].reshape(h * w, -1).shape[1]
        # the extended images in place in a buffer of the FFT's size (zeros beyond), so
        # the transform pads nothing
        ext = np.zeros((nc, *self.size), dtype=np.float32)
        for x, kf in zip(xs, self.spectra(), strict=True):
            planes = x.reshape(h, w, nc).transpose(2, 0, 1)
            ext[:, r : r + h, r : r + w] = planes
            ext[:, :r, r : r + w] = planes[:, :1]
            ext[:, r + h : h + 2 * r, r : r + w] = planes[:, -1:]
            ext[:, : h + 2 * r, :r] = ext[:, : h + 2 * r, r : r + 1]
            ext[:, : h + 2 * r, r + w : w + 2 * r] = ext[:, : h + 2 * r, r + w - 1 : r + w]
            spec = sp_fft.rfft2(ext, axes=(1, 2))
            spec *= kf
            if acc is None:
                acc = spec
            else:
                acc += spec
        assert acc is not None
        conv = sp_fft.irfft2(acc, s=self.size, axes=(1, 2))
        crop = conv[:, 2 * r : 2 * r + h, 2 * r : 2 * r + w]
        return np.ascontiguousarray(crop.transpose(1, 2, 0), dtype=np.float64).reshape(xs[0].shape)


def mirror_index(n: int, r: int) -> NDArray[np.intp]:
    """Indices of a length-n axis extended by r on both sides by repeating the border."""
    return np.clip(np.arange(-r, n + r), 0, n - 1).astype(np.intp)
