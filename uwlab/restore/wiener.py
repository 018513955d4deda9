"""Wiener deconvolution per PSF tile, blended by cos^2 windows (ADR 0052)."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError
from uwlab.restore.problem import Problem, RestoreResult, fill_masked

__all__ = ["restore_wiener"]


def _tile_centres(n: int, step: int) -> NDArray[np.intp]:
    k = int(np.ceil((n - 1) / step)) + 1
    return np.arange(k) * step


def _hann_weights(n: int, centres: NDArray[np.intp], step: int) -> list[NDArray[np.float32]]:
    """1-D cos^2 windows of half-width ``step`` around the centres (partition of unity)."""
    pos = np.arange(n)
    return [
        np.where(np.abs(pos - c) < step, np.cos(np.pi * (pos - c) / (2 * step)) ** 2, 0.0).astype(
            np.float32
        )
        for c in centres
    ]


def restore_wiener(
    prob: Problem, *, step: int = 64, psf_radius: int = 24, nsr: float | None = None
) -> RestoreResult:
    """Wiener deconvolution per PSF tile, blended by overlapping cos^2 windows.

    Gamma is factored as K diag(d) with d the diagonal: the solver deconvolves the
    "direct radiance" u = d x from y = g - b with the local PSF of K, measured by applying
    the operator to impulses 1/d at the tile centres (four interleaved combs, so PSFs
    within ``step`` of each other do not mix), then x = u / d.

    Parameters
    ----------
    step : int
        Tile spacing in pixels; tiles are 2*step wide with cos^2 weights that sum to 1.
    psf_radius : int
        Half-width of the PSF window cut around every impulse (<= step).
    nsr : float, optional
        Noise-to-signal ratio K of the filter conj(H) / (|H|^2 + K); default: per tile and
        channel, the discrepancy principle in the Fourier domain
        (sum |G|^2 K^2 / (|H|^2 + K)^2 = tau * sum(var) over the tile), by bisection.

    Notes
    -----
    Tiles are padded by symmetric reflection (``numpy.pad(mode='symmetric')``) before
    the FFT, so neither the image border nor the tile border wraps around.
    """
    op = prob.op
    h, w, c = prob.y.shape
    step = int(step)
    psf_radius = int(min(psf_radius, step))
    if step < 4:
        raise InputError(f"`step` must be >= 4, got {step}")
    cy, cx = _tile_centres(h, step), _tile_centres(w, step)
    # PSFs of K = Gamma diag(1/d) at the tile centres
    psfs = np.zeros((cy.size, cx.size, 2 * psf_radius + 1, 2 * psf_radius + 1, c), np.float32)
    have = np.zeros((cy.size, cx.size, c), dtype=bool)
    calls = 0
    for oy in (0, 1):
        for ox in (0, 1):
            comb = np.zeros((h, w, c), dtype=np.float32)
            sel = []
            for i in range(oy, cy.size, 2):
                for j in range(ox, cx.size, 2):
                    # measured away from the border, where the PSF is not truncated
                    yy = int(
                        np.clip(cy[i], min(psf_radius, h // 2), max(h - 1 - psf_radius, h // 2))
                    )
                    xx = int(
                        np.clip(cx[j], min(psf_radius, w // 2), max(w - 1 - psf_radius, w // 2))
                    )
                    ok = prob.mask[yy, xx]
                    comb[yy, xx, ok] = 1.0 / prob.diag[yy, xx, ok]
                    have[i, j] = ok
                    sel.append((i, j, yy, xx))
            if not sel:
                continue
            resp = np.asarray(op.forward(comb), dtype=np.float32)
            calls += 1
            pad = cv2.copyMakeBorder(
                resp, psf_radius, psf_radius, psf_radius, psf_radius, cv2.BORDER_CONSTANT, value=0
            ).reshape(h + 2 * psf_radius, w + 2 * psf_radius, c)
            for i, j, yy, xx in sel:
                psfs[i, j] = pad[yy : yy + 2 * psf_radius + 1, xx : xx + 2 * psf_radius + 1]
    # data with masked pixels filled smoothly (no holes ringing through the FFT)
    y = fill_masked(prob.y, prob.mask)
    var = np.where(prob.mask, prob.var, 0.0)
    size = 2 * step + 2 * psf_radius
    fsize = cv2.getOptimalDFTSize(size)
    pad_lo = psf_radius
    pads = ((step + pad_lo, step + fsize), (step + pad_lo, step + fsize), (0, 0))
    ext = np.pad(y, pads, mode="symmetric")
    # row sums of K: where the operator's blur is truncated (image border, holes) the data
    # is rescaled to what a full PSF would give, so the FFT's periodic model fits it
    inv_d = np.zeros_like(prob.y)
    np.divide(1.0, prob.diag, out=inv_d, where=prob.mask)
    rows = np.asarray(op.forward(inv_d), dtype=np.float32)
    calls += 1
    rows = fill_masked(np.where(prob.mask & (rows > 0), rows, 0), prob.mask & (rows > 0))
    ext_r = np.pad(np.maximum(rows, 1e-30), pads, mode="symmetric")
    wy, wx = _hann_weights(h, cy, step), _hann_weights(w, cx, step)
    u = np.zeros((h, w, c), dtype=np.float64)
    wsum = np.zeros((h, w), dtype=np.float64)
    ks: list[float] = []
    for i, yc in enumerate(cy):
        for j, xc in enumerate(cx):
            y0, x0 = int(yc) - step, int(xc) - step  # tile origin in image coordinates
            blk = ext[y0 + step : y0 + step + fsize, x0 + step : x0 + step + fsize]
            blk = blk.astype(np.float64)  # blk[pad_lo + k] = image[y0 + k]
            blk_r = ext_r[y0 + step : y0 + step + fsize, x0 + step : x0 + step + fsize]
            ylo, yhi = max(y0, 0), min(y0 + 2 * step, h)
            xlo, xhi = max(x0, 0), min(x0 + 2 * step, w)
            if yhi <= ylo or xhi <= xlo:
                continue
            win = wy[i][ylo:yhi, None] * wx[j][None, xlo:xhi]
            for ch in range(c):
                if have[i, j, ch]:
                    k = np.zeros((fsize, fsize))
                    p = psfs[i, j, :, :, ch].astype(np.float64)
                    k[: p.shape[0], : p.shape[1]] = p
                    k = np.roll(k, (-psf_radius, -psf_radius), axis=(0, 1))
                    H = np.fft.rfft2(k)
                    gain = float(p.sum()) / blk_r[..., ch].astype(np.float64)
                    Gc = np.fft.rfft2(blk[..., ch] * gain)
                else:
                    H = np.ones((fsize, fsize // 2 + 1), dtype=np.complex128)
                    Gc = np.fft.rfft2(blk[..., ch])
                H2 = np.abs(H) ** 2
                if nsr is None:
                    # white noise of variance v has E|N_f|^2 = fsize^2 v per frequency
                    G2 = np.abs(Gc) ** 2
                    vmean = float(np.mean(var[ylo:yhi, xlo:xhi, ch]))
                    noise = vmean * fsize * fsize * G2.size
                    kk = _wiener_k(G2, H2, prob.tau * noise)
                else:
                    kk = float(nsr)
                ks.append(kk)
                U = np.conj(H) * Gc / (H2 + kk)
                ut = np.fft.irfft2(U, s=(fsize, fsize))
                core = ut[
                    pad_lo + (ylo - y0) : pad_lo + (yhi - y0),
                    pad_lo + (xlo - x0) : pad_lo + (xhi - x0),
                ]
                u[ylo:yhi, xlo:xhi, ch] += win * core
            wsum[ylo:yhi, xlo:xhi] += win
    u /= np.maximum(wsum, 1e-12)[..., None]
    x = np.zeros((h, w, c), dtype=np.float32)
    np.divide(u.astype(np.float32), prob.diag, out=x, where=prob.mask)
    ks_arr = np.asarray(ks) if ks else np.zeros(1)
    info = {
        "tiles": [int(cy.size), int(cx.size)],
        "step": step,
        "psf_radius": psf_radius,
        "nsr_median": float(np.median(ks_arr)),
        "operator_calls": calls,
    }
    return RestoreResult(
        prob.finish(x),
        "wiener",
        0,
        prob.chi2(x) / max(prob.n, 1),
        None if nsr is None else float(nsr),
        True,
        info=info,
    )


def _wiener_k(G2: NDArray[np.float64], H2: NDArray[np.float64], noise: float) -> float:
    """K with sum(G2 K^2 / (H2 + K)^2) = noise (increasing in K), by bisection in log K."""
    if noise <= 0:
        return 1e-12
    total = float(G2.sum())
    if total <= noise:
        return 1e6  # all noise: suppress everything
    lo, hi = -12.0, 6.0
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        k = 10.0**mid
        r = float(np.sum(G2 * (k / (H2 + k)) ** 2))
        if r > noise:
            hi = mid
        else:
            lo = mid
    return float(10.0 ** (0.5 * (lo + hi)))
