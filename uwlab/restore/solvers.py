"""Regularised inversion of the affine image model g = Gamma albedo + b.

Every solver sees the model only through an *operator* with the interface of
``uwlab.model.build_operator``:

========================  ==================================================================
``op.shape``              (H, W, C)
``op.forward(x)``         Gamma x for an albedo x (H, W, C)
``op.adjoint(y)``         Gamma^T y for a radiance y (H, W, C)
``op.diagonal``           (H, W, C) Gamma_dir + Gamma_isc (the non-blur part)
``op.offset``             (H, W, C) backscatter b (+ emission)
``op.valid``              (H, W) bool, the pixel sees a surface
``op.noise_variance``     optional (H, W, C) or (C,) variance of g [radiance^2]
========================  ==================================================================

Gamma is element-wise non-negative (it is built from radiances), so its row and column
sums, ``forward(1)`` and ``adjoint(1)``, bound its norm: the primal-dual step sizes come
from them (Pock & Chambolle 2011 diagonal preconditioning).

The front function is :func:`restore`; :data:`METHODS` maps each ``method`` name to its
solver. Regularisation is chosen automatically by the discrepancy principle (the whitened
residual chi^2 per measurement equals ``tau``, default 1) unless ``lam`` is given.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.sparse.linalg import LinearOperator, cg

from uwlab.errors import InputError, SolverError
from uwlab.restore import _kernels
from uwlab.restore.noise import estimate_noise_variance

__all__ = [
    "AffineOperator",
    "RestoreResult",
    "METHODS",
    "DEFAULT_CLIP",
    "restore",
    "restore_direct",
    "restore_tikhonov",
    "restore_wiener",
    "restore_tv",
    "restore_richardson_lucy",
    "gradient",
    "divergence",
]

F32 = NDArray[np.float32]

#: albedo range the restored values are clipped to (a Lambertian albedo lies in [0, 1])
DEFAULT_CLIP: tuple[float, float] = (0.0, 1.0)


class AffineOperator(Protocol):
    """What the solvers need of ``uwlab.model.build_operator(scene)``."""

    @property
    def shape(self) -> tuple[int, int, int]: ...

    @property
    def diagonal(self) -> NDArray[np.floating]: ...

    @property
    def offset(self) -> NDArray[np.floating]: ...

    @property
    def valid(self) -> NDArray[np.bool_]: ...

    def forward(self, x: NDArray[np.floating]) -> NDArray[np.floating]: ...

    def adjoint(self, y: NDArray[np.floating]) -> NDArray[np.floating]: ...


@dataclass
class RestoreResult:
    """Restored albedo and what the solver did.

    Attributes
    ----------
    albedo : (H, W, C) float32
        Albedo in ``clip`` range; NaN where no surface is seen, the pixel is saturated or
        masked out.
    method : str
    iterations : int
        Solver iterations (CG iterations summed over the regularisation search, CP or RL
        iterations; 0 for ``direct``).
    residual : float
        Whitened residual chi^2 per measurement, sum(m (Gamma x + b - g)^2 / var) / N.
    lam : float or None
        Regularisation weight used (``None`` for the constrained TV form and ``direct``).
    converged : bool
        The stopping rule was met before ``max_iter``.
    seconds : float
    info : dict
        Method-specific details (discrepancy target, search history, tiles ...).
    """

    albedo: F32
    method: str
    iterations: int = 0
    residual: float = float("nan")
    lam: float | None = None
    converged: bool = True
    seconds: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- helpers


def gradient(x: NDArray[np.floating]) -> F32:
    """Forward differences with Neumann (replicate) boundary, (2, H, W, C).

    ``[0]`` along columns (x), ``[1]`` along rows (y); the last difference is 0, so no
    wrap-around or zero padding creates border artefacts.
    """
    g = np.zeros((2,) + x.shape, dtype=np.float32)
    np.subtract(x[:, 1:], x[:, :-1], out=g[0, :, :-1])
    np.subtract(x[1:], x[:-1], out=g[1, :-1])
    return g


def divergence(p: NDArray[np.floating]) -> F32:
    """Negative adjoint of :func:`gradient`: ``<gradient(x), p> = -<x, divergence(p)>``."""
    px, py = p[0], p[1]
    d = np.zeros(px.shape, dtype=np.float32)
    d[:, :-1] += px[:, :-1]
    d[:, 1:] -= px[:, :-1]
    d[:-1] += py[:-1]
    d[1:] -= py[:-1]
    return d


@dataclass
class _Problem:
    """Masked, whitened data of one restoration."""

    op: AffineOperator
    y: F32  # g - b, 0 outside the mask
    mask: NDArray[np.bool_]  # (H, W, C)
    var: F32  # (H, W, C)
    w: F32  # mask / var
    diag: F32
    n: int
    tau: float
    clip: tuple[float, float]

    @property
    def target(self) -> float:
        """Discrepancy target sum(w r^2) = tau * N."""
        return self.tau * self.n

    def chi2(self, x: NDArray[np.floating], gx: NDArray[np.floating] | None = None) -> float:
        if gx is None:
            gx = self.op.forward(x)
        r = np.asarray(gx, dtype=np.float32) - self.y
        return float(np.sum(self.w * r * r, dtype=np.float64))

    def finish(self, x: NDArray[np.floating]) -> F32:
        lo, hi = self.clip
        out = np.clip(np.nan_to_num(np.asarray(x, dtype=np.float32), nan=lo), lo, hi)
        out[~self.mask] = np.nan
        return out.astype(np.float32)

    def direct(self) -> F32:
        """(g - b) / diagonal on the mask, 0 elsewhere (unclipped)."""
        out = np.zeros_like(self.y)
        np.divide(self.y, self.diag, out=out, where=self.mask)
        return out


def _prepare(
    image: NDArray[np.floating],
    op: AffineOperator,
    *,
    noise_variance: NDArray[np.floating] | float | None,
    mask: NDArray[np.bool_] | None,
    tau: float,
    clip: tuple[float, float],
) -> _Problem:
    shape = tuple(int(s) for s in op.shape)
    g = np.asarray(image, dtype=np.float32)
    if g.ndim == 2 and len(shape) == 3 and shape[2] == 1:
        g = g[..., None]
    if g.shape != shape:
        raise InputError(f"`image` must be {shape} like the operator, got {g.shape}")
    lo, hi = (float(c) for c in clip)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise InputError(f"`clip` must be (low, high) with low < high, got {clip}")
    if not (np.isfinite(tau) and tau > 0):
        raise InputError(f"`tau` must be > 0, got {tau}")
    diag = np.asarray(op.diagonal, dtype=np.float32)
    offset = np.asarray(op.offset, dtype=np.float32)
    valid = np.asarray(op.valid, dtype=bool)
    m = np.isfinite(g) & np.isfinite(diag) & (diag > 0) & np.isfinite(offset)
    m &= valid[..., None]
    if mask is not None:
        mm = np.asarray(mask, dtype=bool)
        if mm.shape not in (shape[:2], shape):
            raise InputError(f"`mask` must be {shape[:2]} or {shape}, got {mm.shape}")
        m &= mm[..., None] if mm.ndim == 2 else mm
    y = np.where(m, g - offset, 0.0).astype(np.float32)
    if noise_variance is None:
        noise_variance = getattr(op, "noise_variance", None)
    if noise_variance is None:
        var = np.broadcast_to(estimate_noise_variance(np.where(m, g, np.nan)), shape)
    else:
        var = np.broadcast_to(np.asarray(noise_variance, dtype=np.float32), shape)
    var = np.asarray(var, dtype=np.float32)
    pos = var[m & np.isfinite(var) & (var > 0)]
    floor = float(np.median(pos)) * 1e-6 if pos.size else 1e-30
    var = np.where(np.isfinite(var) & (var > floor), var, floor).astype(np.float32)
    w = np.where(m, 1.0 / var, 0.0).astype(np.float32)
    return _Problem(op, y, m, var, w, diag, int(m.sum()), float(tau), (lo, hi))


def _fill_masked(x: F32, mask: NDArray[np.bool_], sigma: float = 4.0) -> F32:
    """Replace masked-out values by a normalised Gaussian average of their neighbours."""
    if mask.all():
        return x
    mf = mask.astype(np.float32)
    num = cv2.GaussianBlur(np.where(mask, x, 0).astype(np.float32), (0, 0), sigma)
    den = cv2.GaussianBlur(mf, (0, 0), sigma)
    num = num.reshape(x.shape)
    den = den.reshape(x.shape)
    fill = np.divide(num, den, out=np.zeros_like(num), where=den > 1e-6)
    return np.where(mask, x, fill).astype(np.float32)


# --------------------------------------------------------------------------- direct


def restore_direct(
    prob: _Problem, *, gain: str = "diagonal", residual: bool = False
) -> RestoreResult:
    """Subtract the backscatter, divide by the gain: x = (g - b) / diag (no deblurring).

    Parameters
    ----------
    gain : {"diagonal", "rowsum"}
        ``"diagonal"`` (default, issue 3's definition): divide by ``op.diagonal`` =
        Gamma_dir + Gamma_isc. ``"rowsum"``: divide by Gamma 1 (one extra operator call),
        which also removes the blur's flux (not its spread).
    residual : bool
        Compute the model residual chi^2/N (one operator application; default off, so
        that ``direct`` stays a per-pixel operation). NaN when off.

    Notes
    -----
    Exact when the blur is negligible. With ``"diagonal"`` the blur remains in the
    estimate as a glow of the bright neighbours and a bias of about Gamma_blur 1 / diag
    (20 % when the blur is a fifth of the direct radiance). No iterations, no
    regularisation.
    """
    if gain == "diagonal":
        x = prob.direct()
    elif gain == "rowsum":
        g1 = np.asarray(prob.op.forward(np.ones(prob.y.shape, np.float32)), np.float32)
        x = np.zeros_like(prob.y)
        np.divide(prob.y, g1, out=x, where=prob.mask & (g1 > 0))
    else:
        raise InputError(f"`gain` must be 'diagonal' or 'rowsum', got {gain!r}")
    chi2 = prob.chi2(x) / max(prob.n, 1) if residual else float("nan")
    res = RestoreResult(prob.finish(x), "direct", 0, chi2)
    res.info["gain"] = gain
    return res


# --------------------------------------------------------------------------- tikhonov


def _discrepancy_search(
    solve: Callable[[float, F32 | None], tuple[F32, float, int]],
    lam0: float,
    target: float,
    *,
    rtol: float,
    max_evals: int,
) -> tuple[F32, float, float, int, list[tuple[float, float]], bool]:
    """Find lam with chi2(lam) = target (chi2 increases with lam), Illinois on log(lam).

    Returns x, lam, chi2, iterations, history [(lam, chi2/target)], reached.
    """
    hist: list[tuple[float, float]] = []
    iters = 0
    sols: dict[float, tuple[F32, float]] = {}
    x_prev: F32 | None = None

    def f(lam: float) -> float:
        nonlocal iters, x_prev
        x, c2, it = solve(lam, x_prev)
        x_prev = x
        iters += it
        sols[lam] = (x, c2)
        hist.append((lam, c2 / target))
        return float(np.log(max(c2, 1e-300) / target))

    a = lam0
    fa = f(a)
    step = 10.0 if fa < 0 else 0.1
    b, fb = a, fa
    evals = 1
    while evals < max_evals and np.sign(fb) == np.sign(fa) and abs(fa) > np.log1p(rtol):
        a, fa = b, fb
        b = b * step
        fb = f(b)
        evals += 1
    reached = np.sign(fb) != np.sign(fa) or abs(fb) <= np.log1p(rtol)
    if reached:
        la, lb = np.log(a), np.log(b)
        side = 0
        while evals < max_evals and min(abs(fa), abs(fb)) > np.log1p(rtol):
            lc = (la * fb - lb * fa) / (fb - fa)
            c = float(np.exp(lc))
            fc = f(c)
            evals += 1
            if np.sign(fc) == np.sign(fb):
                lb, fb = lc, fc
                if side == -1:
                    fa /= 2
                side = -1
            else:
                la, fa = lc, fc
                if side == 1:
                    fb /= 2
                side = 1
    # best: the largest lam whose chi2 <= target (1 + rtol), else the smallest chi2
    ok = [lam for lam, r in hist if r <= 1 + rtol]
    best = max(ok) if ok else min(hist, key=lambda t: t[1])[0]
    x, c2 = sols[best]
    return x, best, c2, iters, hist, bool(reached)


def restore_tikhonov(
    prob: _Problem,
    *,
    lam: float | None = None,
    rtol_cg: float = 1e-3,
    max_iter: int = 400,
    max_evals: int = 7,
    search_rtol: float = 0.1,
) -> RestoreResult:
    """Gradient-Tikhonov by preconditioned conjugate gradients.

    Minimises ``0.5 * sum(w (Gamma x - y)^2) + 0.5 * lam * |grad x|^2`` by CG on the
    normal equations ``(Gamma^T W Gamma + lam grad^T grad) x = Gamma^T W y`` (a
    ``scipy.sparse.linalg.LinearOperator``, Jacobi preconditioner ``w diag^2 + 8 lam``).

    Parameters
    ----------
    lam : float, optional
        Regularisation weight; default: the discrepancy principle picks it
        (``chi2 = tau N`` within ``search_rtol``, Illinois iteration on ``log lam``, at
        most ``max_evals`` solves, each warm-started from the previous one).
    rtol_cg : float
        CG stopping rule: relative residual of the normal equations.
    max_iter : int
        CG iterations per solve.

    Notes
    -----
    The gradient (not the identity) is penalised, so flat regions are not pulled to 0;
    grad uses Neumann boundaries (no border artefacts). Masked pixels have w = 0 and are
    filled by the smoothness term (and set to NaN in the output).
    """
    op = prob.op
    shape = prob.y.shape
    size = int(np.prod(shape))
    b = np.asarray(op.adjoint(prob.w * prob.y), dtype=np.float64).ravel()
    wd2 = prob.w * prob.diag * prob.diag

    def solve(lam_: float, x0: F32 | None) -> tuple[F32, float, int]:
        def mv(v: NDArray[np.float64]) -> NDArray[np.float64]:
            x = v.reshape(shape).astype(np.float32)
            out = np.asarray(op.adjoint(prob.w * np.asarray(op.forward(x), np.float32)))
            out = out - lam_ * divergence(gradient(x))
            return np.asarray(out, dtype=np.float64).ravel()

        pre = (1.0 / (wd2 + 8.0 * lam_)).astype(np.float64).ravel()
        A = LinearOperator((size, size), matvec=mv, dtype=np.float64)
        M = LinearOperator((size, size), matvec=lambda v: pre * v, dtype=np.float64)
        count = [0]

        def cb(_: Any) -> None:
            count[0] += 1

        start = prob.direct() if x0 is None else x0
        sol, info = cg(
            A,
            b,
            x0=start.astype(np.float64).ravel(),
            rtol=rtol_cg,
            maxiter=max_iter,
            M=M,
            callback=cb,
        )
        x = sol.reshape(shape).astype(np.float32)
        if not np.all(np.isfinite(x)):
            raise SolverError("tikhonov: CG produced non-finite values")
        return x, prob.chi2(x), count[0]

    if lam is not None:
        if not (np.isfinite(lam) and lam >= 0):
            raise InputError(f"`lam` must be >= 0, got {lam}")
        x, c2, iters = solve(float(lam), None)
        info: dict[str, Any] = {"lam_choice": "user"}
        lam_used = float(lam)
        reached = True
    else:
        lam0 = 0.02 * float(np.median(wd2[prob.mask])) if prob.n else 1.0
        x, lam_used, c2, iters, hist, reached = _discrepancy_search(
            solve, lam0, prob.target, rtol=search_rtol, max_evals=max_evals
        )
        info = {
            "lam_choice": "discrepancy",
            "target_chi2_per_n": prob.tau,
            "search": [[float(a), float(r)] for a, r in hist],
            "discrepancy_reached": reached,
        }
    return RestoreResult(
        prob.finish(x), "tikhonov", iters, c2 / max(prob.n, 1), lam_used, reached, info=info
    )


# --------------------------------------------------------------------------- wiener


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
    prob: _Problem, *, step: int = 64, psf_radius: int = 24, nsr: float | None = None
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
    y = _fill_masked(prob.y, prob.mask)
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
    rows = _fill_masked(np.where(prob.mask & (rows > 0), rows, 0), prob.mask & (rows > 0))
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


# --------------------------------------------------------------------------- TV


def restore_tv(
    prob: _Problem,
    *,
    lam: float | None = None,
    max_iter: int = 200,
    tol: float = 1e-3,
    balance: float = 0.02,
    relax: float = 1.9,
    stall: float = 0.3,
    x0: NDArray[np.floating] | None = None,
) -> RestoreResult:
    """Total variation by the (diagonally preconditioned) Chambolle-Pock primal-dual method.

    Without ``lam`` it solves the *constrained* form (Morozov's discrepancy principle
    built in, one solve)::

        min TV(x)  s.t.  sum(w (Gamma x - y)^2) <= tau N,  clip[0] <= x <= clip[1]

    and with ``lam`` the penalised form ``0.5 sum(w (Gamma x - y)^2) + lam TV(x)``.
    TV is isotropic per channel with Neumann forward differences.

    Parameters
    ----------
    lam : float, optional
        TV weight of the penalised form.
    max_iter : int
        Iteration cap.
    tol : float
        Stopping rule: mean relative change ``|x_k - x_{k-10}| / (10 |x_k|) < tol`` and,
        for the constrained form, ``chi2 <= tau N (1 + 10 tol)`` (checked every 10 steps).
    balance : float
        Scales the TV block against the data block (changes only the convergence speed of
        the constrained form).
    stall : float
        Also stop (``converged = False``) when the change falls below ``stall * tol``
        while the residual stays above the target: the discrepancy cannot be met, which
        happens when the image holds light the model does not (multiple scattering).
    relax : float
        Over-relaxation in (0, 2) of the primal-dual step (Chambolle & Pock 2016); 1.9
        needs about 40 % fewer iterations than 1.
    x0 : (H, W, C) ndarray, optional
        Starting albedo (default: the direct estimate, clipped).

    Notes
    -----
    K = [S Gamma; mu grad] with S = sqrt(w). Gamma >= 0 element-wise, so the row sums
    S Gamma 1 and column sums Gamma^T S 1 give valid steps: tau_j = 1 / (Gamma^T s + 4 mu)_j,
    sigma_data = 1 / max(S Gamma 1) (a scalar, so that the prox of the ball is a
    projection), sigma_tv = 1 / (2 mu). The box constraint is the primal prox (a clip).
    """
    op = prob.op
    lo, hi = prob.clip
    s = np.sqrt(prob.w).astype(np.float32)
    sy = s * prob.y
    ones = np.ones(prob.y.shape, dtype=np.float32)
    gamma1 = np.asarray(op.forward(ones), dtype=np.float32)
    row = s * gamma1
    col = np.asarray(op.adjoint(s), dtype=np.float32)
    med = float(np.median(col[prob.mask])) if prob.n else 1.0
    if lam is None:
        mu = balance * med / 4.0
    else:
        if not (np.isfinite(lam) and lam > 0):
            raise InputError(f"`lam` must be > 0, got {lam}")
        mu = float(lam)
    if not 0.0 < relax < 2.0:
        raise InputError(f"`relax` must be in (0, 2), got {relax}")
    tau_p = (1.0 / (col + 4.0 * mu)).astype(np.float32)
    sig_d = 1.0 / max(float(row.max()), 1e-30)
    sig_t = 1.0 / (2.0 * mu)
    eps = float(np.sqrt(prob.target))
    if x0 is None:
        # (g - b) / (Gamma 1): the direct estimate with the blur's flux accounted for
        x = np.zeros_like(prob.y)
        np.divide(prob.y, gamma1, out=x, where=prob.mask & (gamma1 > 0))
        x = np.clip(_fill_masked(x, prob.mask), lo, hi).astype(np.float32)
    else:
        x = np.clip(np.asarray(x0, dtype=np.float32), lo, hi)
    x = np.ascontiguousarray(x, dtype=np.float32)
    xbar = x.copy()
    p1 = np.zeros_like(x)
    p2 = np.zeros((2,) + x.shape, dtype=np.float32)
    x_check = x.copy()
    converged = False
    it = 0
    c2 = float("nan")
    q = np.empty_like(x)
    changes: list[float] = []
    for k in range(1, max_iter + 1):
        it = k
        # primal step (prox of the box = clip), extrapolation and over-relaxation
        at = np.ascontiguousarray(op.adjoint(s * p1), dtype=np.float32)
        _kernels.tv_primal_step(x, xbar, at, p2, mu, tau_p, lo, hi, relax)
        # data dual: q = p1 + sig (S Gamma xbar - S y), then the prox of F*
        gx = np.ascontiguousarray(op.forward(xbar), dtype=np.float32)
        q2 = _kernels.data_dual_q(q, p1, s, gx, sy, sig_d)
        if lam is None:  # q - sig proj_ball(q / sig): shrink q by the ball radius
            nz = float(np.sqrt(q2)) / sig_d
            shrink = 1.0 - eps / nz if nz > eps else 0.0
        else:
            shrink = 1.0 / (1.0 + sig_d)
        p1 *= np.float32(1.0 - relax)
        p1 += np.float32(relax * shrink) * q
        _kernels.tv_dual_step(xbar, p2, sig_t * mu, relax)
        if k % 10 == 0:
            dx = float(np.linalg.norm((x - x_check)[prob.mask]))
            nx = float(np.linalg.norm(x[prob.mask])) + 1e-30
            x_check = x.copy()
            if not np.isfinite(dx):
                raise SolverError("tv: Chambolle-Pock produced non-finite values")
            change = dx / (10.0 * nx)
            changes.append(change)
            if change < tol:
                c2 = prob.chi2(x)
                if lam is not None or c2 <= prob.target * (1.0 + 10.0 * tol):
                    converged = True
                    break
                if change < stall * tol:
                    break  # stationary but the discrepancy cannot be met (model mismatch)
    c2 = prob.chi2(x)
    info = {
        "form": "constrained" if lam is None else "penalised",
        "relative_change": changes[-1] if changes else None,
        "target_chi2_per_n": prob.tau,
        "mu": mu,
        "sigma_data": sig_d,
    }
    return RestoreResult(prob.finish(x), "tv", it, c2 / max(prob.n, 1), lam, converged, info=info)


# --------------------------------------------------------------------------- RL


def restore_richardson_lucy(
    prob: _Problem, *, max_iter: int = 100, tol: float = 1e-4
) -> RestoreResult:
    """Richardson-Lucy for y = Gamma x (backscatter subtracted), non-negative.

    ``x <- x * Gamma^T(m y / Gamma x) / Gamma^T m`` from the flux-matched constant
    ``x0 = sum(m y) / sum(Gamma^T m)`` per channel. Every iteration keeps
    ``sum(m Gamma x) = sum(m y)`` (flux preservation) and x >= 0.

    Stopping rule (early stopping is RL's regularisation): the discrepancy principle,
    ``chi2 <= tau N``, or a mean relative change below ``tol``, or ``max_iter``.

    Notes
    -----
    y = g - b is clipped at a tiny positive value (RL needs non-negative data); the
    upper clip of the albedo range is applied to the output only, so the flux identity
    holds for the iterates.
    """
    op = prob.op
    mf = prob.mask.astype(np.float32)
    tiny = 1e-12
    y = np.maximum(prob.y, tiny) * mf
    norm = np.asarray(op.adjoint(mf), dtype=np.float32)
    x = np.zeros_like(y)
    for ch in range(y.shape[2]):
        den = float(norm[..., ch].sum(dtype=np.float64))
        x[..., ch] = float(y[..., ch].sum(dtype=np.float64)) / den if den > 0 else 0.0
    safe = norm > 0
    converged = False
    it = 0
    for k in range(1, max_iter + 1):
        it = k
        gx = np.asarray(op.forward(x), dtype=np.float32)
        ratio = np.zeros_like(y)
        np.divide(y, gx, out=ratio, where=prob.mask & (gx > 0))
        corr = np.ones_like(y)
        np.divide(np.asarray(op.adjoint(ratio), dtype=np.float32), norm, out=corr, where=safe)
        x_new = x * corr
        if not np.all(np.isfinite(x_new)):
            raise SolverError("richardson-lucy produced non-finite values")
        change = float(np.linalg.norm(x_new - x)) / (float(np.linalg.norm(x_new)) + 1e-30)
        x = x_new
        if change < tol or prob.chi2(x) <= prob.target:
            converged = True
            break
    info = {"target_chi2_per_n": prob.tau}
    return RestoreResult(
        prob.finish(x),
        "richardson-lucy",
        it,
        prob.chi2(x) / max(prob.n, 1),
        None,
        converged,
        info=info,
    )


# --------------------------------------------------------------------------- front

#: method name -> solver(problem, **options) -> RestoreResult
METHODS: dict[str, Callable[..., RestoreResult]] = {
    "direct": restore_direct,
    "tikhonov": restore_tikhonov,
    "wiener": restore_wiener,
    "tv": restore_tv,
    "richardson-lucy": restore_richardson_lucy,
}


def check_options(method: str, options: dict[str, Any]) -> None:
    """Raise InputError for an option the solver of ``method`` does not take."""
    import inspect

    if method not in METHODS:
        raise InputError(f"`method` must be one of {sorted(METHODS)}, got {method!r}")
    params = inspect.signature(METHODS[method]).parameters
    known = {k for k, p in params.items() if p.kind is p.KEYWORD_ONLY}
    known |= {"noise_variance", "mask", "tau", "clip"}
    bad = sorted(set(options) - known)
    if bad:
        raise InputError(f"method {method!r} has no option {bad}; options: {sorted(known)}")


def restore(
    image: NDArray[np.floating],
    operator: AffineOperator,
    method: str = "tv",
    *,
    noise_variance: NDArray[np.floating] | float | None = None,
    mask: NDArray[np.bool_] | None = None,
    tau: float = 1.0,
    clip: tuple[float, float] = DEFAULT_CLIP,
    **options: Any,
) -> RestoreResult:
    """Restore the albedo from a radiance image with the affine model g = Gamma x + b.

    Parameters
    ----------
    image : (H, W, C) ndarray
        Radiance [W m^-2 sr^-1]; NaN marks unusable (e.g. saturated) pixels.
    operator : AffineOperator
        From ``uwlab.model.build_operator(scene)`` (see the module docstring).
    method : {"direct", "tikhonov", "wiener", "tv", "richardson-lucy"}
        Key of :data:`METHODS`.
    noise_variance : (H, W, C), (C,) ndarray or float, optional
        Variance of ``image`` [radiance^2]; default ``operator.noise_variance`` if the
        operator has one, else a robust estimate from the image
        (:func:`uwlab.restore.noise.estimate_noise_variance`).
    mask : (H, W) or (H, W, C) bool ndarray, optional
        Pixels to use (e.g. not saturated); the output is NaN where False.
    tau : float
        Discrepancy target: the whitened residual chi^2 per measurement (1 = the noise).
    clip : (float, float)
        Albedo range of the output (default (0, 1); TV enforces it as a constraint).
    **options
        Passed to the solver (``lam``, ``max_iter``, ``tol``, ``step``, ``nsr`` ...).

    Returns
    -------
    RestoreResult
        ``albedo`` (H, W, C) float32, NaN where no surface, masked or invalid.

    Examples
    --------
    >>> import numpy as np
    >>> class Diag:  # Gamma = 0.5 I, b = 0.1
    ...     shape = (4, 4, 1); diagonal = np.full(shape, 0.5, np.float32)
    ...     offset = np.full(shape, 0.1, np.float32); valid = np.ones((4, 4), bool)
    ...     def forward(self, x): return 0.5 * x
    ...     def adjoint(self, y): return 0.5 * y
    >>> g = np.full((4, 4, 1), 0.1 + 0.5 * 0.6, np.float32)
    >>> r = restore(g, Diag(), "direct", noise_variance=1e-4)
    >>> round(float(r.albedo[0, 0, 0]), 4)
    0.6
    """
    if method not in METHODS:
        raise InputError(f"`method` must be one of {sorted(METHODS)}, got {method!r}")
    check_options(method, options)
    t0 = time.perf_counter()
    prob = _prepare(image, operator, noise_variance=noise_variance, mask=mask, tau=tau, clip=clip)
    if prob.n == 0:  # nothing to restore: every pixel invalid, saturated or masked
        nan = np.full(prob.y.shape, np.nan, dtype=np.float32)
        res = RestoreResult(nan, method, 0, float("nan"), None, True, info={"empty": True})
    else:
        res = METHODS[method](prob, **options)
    if not np.all(np.isfinite(res.albedo[prob.mask])):
        raise SolverError(f"{method}: non-finite albedo on valid pixels")
    res.seconds = time.perf_counter() - t0
    res.info.setdefault("n_measurements", prob.n)
    res.info["clip"] = list(prob.clip)
    return res
