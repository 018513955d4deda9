"""Fast surrogate of the image-formation model for the water fit.

The fit's forward model is the model of :mod:`uwlab.model` itself (the same component
functions and blur operator that :func:`uwlab.model.render` uses), tabulated once on a
parameter grid and interpolated. Three exact properties of the single-scattering model
make the table small:

* every component of channel ``ch`` depends only on that channel's extinction ``c`` and
  scattering ``b`` (and the shared phase function), so one evaluation of a
  :class:`~uwlab.optics.Water` whose channels are a grid of ``c`` values gives the whole
  grid at once;
* at fixed ``c`` the backscatter, blur and illumination-scatter components are exactly
  proportional to ``b`` (single scattering: ``beta = b p``), and the direct component does
  not depend on ``b`` nor on the phase function: the table is over ``c`` (and the phase
  parameter) only, ``b`` is an exact factor;
* all components are linear in the light intensity and in the albedo: the light-intensity
  scale and ``k`` are exact factors, and the board's albedo map
  ``A_ch(x) = black_ch + (white_ch - black_ch) T(x)`` is handled by two basis textures
  (1 and the board pattern ``T``).

The observations are block means of registered pixels (:class:`ObservationSet`). Per
observation the surrogate stores ``log`` of the block-mean direct radiance on a fine grid
in ``log c`` and ``log`` of the block-mean scattered radiance per unit ``b`` on a grid in
(``log c``, phase parameter); both are interpolated by 4-point Lagrange (cubic)
interpolation. Direct and blur are exact block means of per-pixel values; backscatter is
evaluated along each block's centroid ray and illumination scatter on a grid of board
points (interpolated bicubically in board coordinates) -- both smooth over a block.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RectBivariateSpline

from uwlab.calibrate.registration import Registration, board_plane
from uwlab.errors import CalibrationError
from uwlab.model import components as comp
from uwlab.model.blur import BlurOperator
from uwlab.model.geometry import Geometry, light_geometry
from uwlab.model.tables import LightTable
from uwlab.optics.phase import FournierForand, HenyeyGreenstein, PhaseFunction
from uwlab.optics.water import Water
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera
from uwlab.scene.lights import Light
from uwlab.scene.surfaces import Plane

#: phase-function families the fit supports, with the range of their parameter
PHASE_RANGES: dict[str, tuple[float, float]] = {
    "hg": (0.30, 0.98),  # Henyey-Greenstein g
    "ff": (0.003, 0.08),  # Fournier-Forand backscatter fraction B (mu = Petzold's 3.5835)
}

#: reference single-scattering albedo of the tabulation waters (any value in (0, 1): b is
#: an exact factor)
W_REF = 0.5


def phase_of(kind: str, value: float) -> PhaseFunction:
    """The phase function of family ``kind`` ("hg" or "ff") at parameter ``value``."""
    if kind == "hg":
        return HenyeyGreenstein(float(value))
    if kind == "ff":
        return FournierForand.from_backscatter_fraction(float(value))
    raise CalibrationError(f"phase family must be 'hg' or 'ff', got {kind!r}")


def phase_to_x(kind: str, value: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Interpolation coordinate of the phase parameter: atanh(g) for HG, log(B) for FF."""
    v = np.asarray(value, dtype=np.float64)
    return np.arctanh(v) if kind == "hg" else np.log(v)


def x_to_phase(kind: str, x: NDArray[np.float64] | float) -> NDArray[np.float64]:
    v = np.asarray(x, dtype=np.float64)
    return np.tanh(v) if kind == "hg" else np.exp(v)


# ----------------------------------------------------------------------------- frames
@dataclass
class FrameData:
    """One registered frame at the fit resolution, with its sensor and light settings.

    ``image`` is in DN (black level included), (H, W, C) float; ``npix`` is the number of
    raw pixels averaged into each fit pixel (the binning factor squared).
    """

    name: str
    registration: Registration
    image: NDArray[np.float64]  # (H, W, C) DN at the fit resolution
    saturated: NDArray[np.bool_]  # (H, W) any raw pixel of the bin at/above the white level
    lights: list[Light]  # rig lights, intensity as applied in this frame
    exposure_s: float
    gain_e: float
    black_level: float
    white_level: float
    read_noise_dn: float
    npix: int = 1
    flat: NDArray[np.float64] | None = None  # (H, W, C) flat field at the fit resolution


@dataclass
class ObservationSet:
    """Block means of registered pixels over all frames.

    Arrays over the M observations; ``members`` gives each one's flat pixel indices.
    """

    frame: NDArray[np.intp]  # (M,) frame index
    kind: NDArray[np.int8]  # (M,) 0 open water, 1 board
    albedo: NDArray[np.float64]  # (M, C) board albedo (0 for water)
    observed: NDArray[np.float64]  # (M, C) mean DN above black
    n_eff: NDArray[np.float64]  # (M,) raw pixels averaged
    centroid_uv: NDArray[np.float64]  # (M, 2) fit-resolution pixel position of the centroid
    members: list[NDArray[np.intp]] = field(default_factory=list)
    block: int = 4

    @property
    def n_obs(self) -> int:
        return int(self.frame.size)


def build_observations(
    frames: Sequence[FrameData], *, block: int = 4, min_pixels: int = 2, water_factor: int = 2
) -> ObservationSet:
    """Group each frame's selected board pixels and open-water pixels into block means.

    Board pixels are grouped per ``block`` x ``block`` image block and per albedo (white
    and black separately), open-water pixels per ``water_factor * block`` blocks (the
    backscatter is smooth); saturated pixels are left out; groups with fewer than
    ``min_pixels`` pixels are dropped.
    """
    if block < 1:
        raise CalibrationError(f"`block` must be >= 1, got {block}")
    fr, kind, alb, obs, neff, cuv, members = [], [], [], [], [], [], []
    for fi, f in enumerate(frames):
        reg = f.registration
        h, w = reg.image_shape
        img = f.image
        black = f.black_level
        sat = f.saturated
        groups: list[tuple[NDArray[np.intp], NDArray[np.intp], int, NDArray[np.float64]]] = []
        # board pixels, split by albedo
        if reg.n_samples:
            a = np.asarray(reg.albedo, np.float64)
            _, inv = np.unique(np.round(a, 9), axis=0, return_inverse=True)
            inv = inv.reshape(-1)
            for lab in np.unique(inv):
                sel = inv == lab
                groups.append((reg.rows[sel], reg.cols[sel], 1, a[sel][0]))
        if reg.n_water:
            groups.append((reg.water_rows, reg.water_cols, 0, np.zeros(img.shape[-1])))
        for rows, cols, kd, albedo in groups:
            ok = ~sat[rows, cols]
            rows, cols = rows[ok], cols[ok]
            bl = block if kd == 1 else water_factor * block
            key = (rows // bl) * ((w + bl - 1) // bl) + cols // bl
            order = np.argsort(key, kind="stable")
            key, rows, cols = key[order], rows[order], cols[order]
            starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
            ends = np.r_[starts[1:], key.size]
            for s, e in zip(starts, ends, strict=True):
                if e - s < min_pixels:
                    continue
                rr, cc = rows[s:e], cols[s:e]
                fr.append(fi)
                kind.append(kd)
                alb.append(albedo)
                obs.append(img[rr, cc].mean(axis=0) - black)
                neff.append((e - s) * f.npix)
                cuv.append([cc.mean(), rr.mean()])
                members.append(rr * w + cc)
    if not fr:
        raise CalibrationError("no usable pixels (all saturated or no board/water seen)")
    return ObservationSet(
        frame=np.array(fr, np.intp),
        kind=np.array(kind, np.int8),
        albedo=np.array(alb, np.float64),
        observed=np.array(obs, np.float64),
        n_eff=np.array(neff, np.float64),
        centroid_uv=np.array(cuv, np.float64),
        members=members,
        block=block,
    )


# ------------------------------------------------------------------------- surrogate
def lagrange4(
    grid_x0: float, dx: float, n: int, x: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.bool_]]:
    """Start index (..,) and 4 weights (.., 4) of cubic Lagrange interpolation on a
    uniform grid ``x0 + dx * i`` (i < n), and whether x lies inside the grid."""
    t = (np.asarray(x, np.float64) - grid_x0) / dx
    inside = (t >= 0) & (t <= n - 1)
    i = np.clip(np.floor(t).astype(np.intp) - 1, 0, n - 4)
    s = t - i  # position relative to node i, nominally in [1, 2]
    w0 = -(s - 1) * (s - 2) * (s - 3) / 6
    w1 = s * (s - 2) * (s - 3) / 2
    w2 = -s * (s - 1) * (s - 3) / 2
    w3 = s * (s - 1) * (s - 2) / 6
    return i, np.stack([w0, w1, w2, w3], axis=-1), inside


@dataclass
class UniformGrid:
    """Uniform grid ``x0 + dx * arange(n)`` in an interpolation coordinate."""

    x0: float
    dx: float
    n: int

    @classmethod
    def spanning(cls, lo: float, hi: float, n: int) -> UniformGrid:
        if n < 4:
            raise CalibrationError(f"a grid needs >= 4 nodes, got {n}")
        return cls(float(lo), float(hi - lo) / (n - 1), int(n))

    @property
    def nodes(self) -> NDArray[np.float64]:
        return np.asarray(self.x0 + self.dx * np.arange(self.n), np.float64)

    @property
    def lo(self) -> float:
        return self.x0

    @property
    def hi(self) -> float:
        return self.x0 + self.dx * (self.n - 1)


@dataclass
class Surrogate:
    """Tabulated model radiance of every observation (see the module docstring).

    ``log_direct[ch]``: (M, n_cd) log block-mean direct radiance [W m^-2 sr^-1] at the
    ``c_direct[ch]`` nodes (log c); ``log_scatter[ch]``: (M, n_cs, n_x) log block-mean
    scattered radiance per unit b at the ``c_scatter[ch]`` nodes and the phase nodes
    ``x``. One entry per light group (lights with proportional spectra); ``group_q[gi]``
    (C,) is the group's relative spectrum. ``has_direct`` (M,) is False for open water.
    """

    phase: str
    c_direct: list[UniformGrid]
    c_scatter: list[UniformGrid]
    x: UniformGrid
    log_direct: list[list[NDArray[np.float64]]]  # [group][ch] (M, n_cd)
    log_scatter: list[list[NDArray[np.float64]]]  # [group][ch] (M, n_cs, n_x)
    group_q: list[NDArray[np.float64]]
    has_direct: NDArray[np.bool_]
    build_seconds: float = 0.0

    @property
    def n_channels(self) -> int:
        return len(self.c_direct)

    def inside(self, c: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(W,) whether every channel's c (W, C) and phase coordinate x (W,) are tabulated."""
        ok = (x >= self.x.lo) & (x <= self.x.hi)
        lc = np.log(c)
        for ch in range(self.n_channels):
            for g in (self.c_direct[ch], self.c_scatter[ch]):
                ok &= (lc[:, ch] >= g.lo) & (lc[:, ch] <= g.hi)
        return ok

    def radiance(
        self, c: NDArray[np.float64], b: NDArray[np.float64], x: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Model radiance (W, M, C) of every observation for W parameter sets.

        c, b : (W, C) [1/m]; x : (W,) phase coordinate (:func:`phase_to_x`). Light
        intensity scale 1.
        """
        c = np.atleast_2d(c)
        b = np.atleast_2d(b)
        x = np.atleast_1d(x)
        nw, nc = c.shape
        m = self.has_direct.size
        out = np.zeros((nw, m, nc))
        ix, wx, _ = lagrange4(self.x.x0, self.x.dx, self.x.n, x)  # (W,), (W, 4)
        for gi, q in enumerate(self.group_q):
            for ch in range(nc):
                lc = np.log(c[:, ch])
                gd = self.c_direct[ch]
                i_d, w_d, _ = lagrange4(gd.x0, gd.dx, gd.n, lc)
                ld = self.log_direct[gi][ch]  # (M, n)
                logd = np.empty((nw, m))
                for i in np.unique(i_d):
                    wsel = i_d == i
                    logd[wsel] = (ld[:, i : i + 4] @ w_d[wsel].T).T
                gs = self.c_scatter[ch]
                i_s, w_s, _ = lagrange4(gs.x0, gs.dx, gs.n, lc)
                ls = self.log_scatter[gi][ch]  # (M, n_cs, n_x)
                w2 = (w_s[:, :, None] * wx[:, None, :]).reshape(nw, 16)
                logs = np.empty((nw, m))
                pairs = i_s * self.x.n + ix
                for pr in np.unique(pairs):
                    wsel = pairs == pr
                    i, j = divmod(int(pr), self.x.n)
                    blk = ls[:, i : i + 4, j : j + 4].reshape(m, 16)
                    logs[wsel] = (blk @ w2[wsel].T).T
                direct = np.where(self.has_direct[None, :], np.exp(logd), 0.0)
                out[:, :, ch] += q[ch] * (direct + b[:, ch : ch + 1] * np.exp(logs))
        return out


def light_groups(
    lights: Sequence[Light], *, rtol: float = 1e-9
) -> list[tuple[list[tuple[Light, float]], NDArray[np.float64]]]:
    """Group lights whose per-channel intensities are proportional.

    Returns a list of (members, q): members are (light, scale) with intensity = scale * q,
    q (C,) the group's spectrum normalised to max 1.
    """
    groups: list[tuple[list[tuple[Light, float]], NDArray[np.float64]]] = []
    for lt in lights:
        inten = np.asarray(lt.intensity, np.float64)
        peak = float(inten.max())
        if peak <= 0:
            continue
        q = inten / peak
        for members, gq in groups:
            if np.allclose(q, gq, rtol=rtol, atol=1e-12):
                members.append((lt, peak))
                break
        else:
            groups.append(([(lt, peak)], q))
    return groups


def _unit_lights(members: Sequence[tuple[Light, float]], n: int) -> LightTable:
    return LightTable.of(
        [
            Light(lt.position, lt.direction, np.full(n, scale), lt.profile, lt.name)
            for lt, scale in members
        ]
    )


def _basis_plane(board: Board, reg: Registration) -> Plane:
    """The board plane at the frame's pose with a 2-channel texture: [1, T(x)], T the
    (anti-aliased) pattern, 0 on black and 1 on white."""
    base = board_plane(board, reg.R, reg.t)
    tex = np.asarray(base.albedo, np.float64)
    white = np.asarray(board.albedo_white, np.float64)
    black = np.asarray(board.albedo_black, np.float64)
    ch = int(np.argmax(np.abs(white - black)))
    span = white[ch] - black[ch]
    if abs(span) < 1e-6:
        raise CalibrationError("board white and black albedo are equal: no pattern to fit")
    t = np.clip((tex[..., ch] - black[ch]) / span, 0.0, 1.0)
    basis = np.stack([np.ones_like(t), t], axis=-1)
    return Plane(base.center, base.u_axis, base.v_axis, base.size, albedo=basis, name="board-basis")


def _frame_geometry(camera: Camera, plane: Plane, lights: LightTable) -> Geometry:
    """Same tracing as :func:`uwlab.model.geometry.trace`, on the basis plane."""
    rays = camera.rays().reshape(-1, 3)
    omega = camera.pixel_solid_angle().reshape(-1)
    hit = plane.intersect(rays, 2)
    valid = np.isfinite(hit.t)
    pts = rays * np.where(valid, hit.t, 0.0)[:, None]
    lg = light_geometry(pts, hit.normal, lights)
    lg.g[:, ~valid] = 0.0
    return Geometry(camera.shape, rays, omega, hit, lights, lg)


def _grid_water(c_nodes: NDArray[np.float64], phase: PhaseFunction) -> Water:
    c = np.asarray(c_nodes, np.float64)
    return Water(c * (1 - W_REF), c * W_REF, phase, tuple(f"n{i}" for i in range(c.size)))


def _blur_basis(
    camera: Camera, plane: Plane, geom: Geometry, water: Water, lights: LightTable
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Blur (N, n) of the two basis textures, as :func:`uwlab.model.render` forms it."""
    op = BlurOperator(
        geom.rays,
        geom.solid_angle,
        geom.shape,
        geom.range,
        water,
        float(np.sqrt(camera.fx * camera.fy)),
        camera.project,
        extend="none",
        normals=geom.hit.normal,
    )
    n = water.n_channels
    e = geom.light_geom.irradiance(lights.intensity, water.extinction)  # (N, n)
    outs: list[NDArray[np.float64]] = []
    outside_hits = []
    if op.enabled:
        for r in op.outside_rays():
            hit = plane.intersect(r, 2)
            valid = np.isfinite(hit.t)
            pts = r * np.where(valid, hit.t, 0.0)[:, None]
            lg = light_geometry(pts, hit.normal, lights)
            lg.g[:, ~valid] = 0.0
            eo = lg.irradiance(lights.intensity, water.extinction)
            outside_hits.append((hit.albedo, eo, valid, np.where(valid, hit.t, 1.0)))
    for j in range(2):
        lout = geom.hit.albedo[:, j : j + 1] * e / np.pi
        lout[~geom.valid] = 0.0
        outside = outside_range = None
        if op.enabled:
            outside, outside_range = [], []
            for alb, eo, valid, rng in outside_hits:
                o = alb[:, j : j + 1] * eo / np.pi
                o[~valid] = 0.0
                outside.append(o)
                outside_range.append(rng)
        outs.append(
            op.forward(lout * geom.solid_angle[:, None], outside, outside_range)
            if op.enabled
            else np.zeros((geom.n_pixels, n))
        )
    return outs[0], outs[1]


def _quadratic_weights(grid: UniformGrid, sel: Sequence[int], nc: int) -> NDArray[np.float64]:
    """(nc*3, nc*n) block-diagonal Lagrange weights from the 3 selected nodes to all nodes."""
    t = np.arange(grid.n, dtype=np.float64)
    xs = np.asarray(sel, dtype=np.float64)
    w = np.empty((3, grid.n))
    for a in range(3):
        others = [xs[b] for b in range(3) if b != a]
        w[a] = (t - others[0]) * (t - others[1]) / ((xs[a] - others[0]) * (xs[a] - others[1]))
    out = np.zeros((nc * 3, nc * grid.n))
    for ch in range(nc):
        out[ch * 3 : ch * 3 + 3, ch * grid.n : (ch + 1) * grid.n] = w
    return out


def _expand_blur(values: NDArray[np.float64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Blur at the 3 nodes per channel (N, 3C) -> at every scatter node (N, nC), in log."""
    lv = np.log(np.maximum(values, 1e-300))
    return np.exp(lv @ weights)


def _block_mean(
    values: NDArray[np.float64],
    members: Sequence[NDArray[np.intp]],
    weights: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Mean of values (N, n) over each member list -> (M, n); optional per-pixel weights (N,)."""
    idx = np.concatenate(members)
    lab = np.repeat(np.arange(len(members)), [m.size for m in members])
    v = values[idx] if weights is None else values[idx] * weights[idx, None]
    out = np.zeros((len(members), values.shape[1]))
    np.add.at(out, lab, v)
    return out / np.array([m.size for m in members], np.float64)[:, None]


def _sigma_points(members: Sequence[NDArray[np.intp]], width: int) -> NDArray[np.float64]:
    """(M, 4, 2) pixel positions (u, v): centroid +/- sqrt(2 lambda_i) e_i of each member
    set's covariance -- equal-weight points whose mean of a quadratic field is its exact
    mean over the set."""
    out = np.empty((len(members), 4, 2))
    for i, m in enumerate(members):
        v, u = np.divmod(m, width)
        pts = np.stack([u, v], axis=1).astype(np.float64)
        c = pts.mean(axis=0)
        cov = np.cov(pts.T, bias=True) if m.size > 1 else np.zeros((2, 2))
        lam, vec = np.linalg.eigh(np.atleast_2d(cov))
        lam = np.maximum(lam, 0.0)
        d0 = np.sqrt(2 * lam[0]) * vec[:, 0]
        d1 = np.sqrt(2 * lam[1]) * vec[:, 1]
        out[i] = [c + d0, c - d0, c + d1, c - d1]
    return out


def _board_grid_points(
    board: Board, reg: Registration, spacing: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    w, h = board.size_m
    nx = max(4, int(np.ceil(w / spacing)) + 1)
    ny = max(4, int(np.ceil(h / spacing)) + 1)
    gx = np.linspace(0.0, w, nx)
    gy = np.linspace(0.0, h, ny)
    xx, yy = np.meshgrid(gx, gy, indexing="ij")
    pb = np.stack([xx.reshape(-1), yy.reshape(-1), np.zeros(xx.size)], axis=1)
    pc = pb @ reg.R.T + reg.t
    return gx, gy, pc


def build_surrogate(
    frames: Sequence[FrameData],
    obs: ObservationSet,
    board: Board,
    camera: Camera,
    *,
    phase: str,
    c_windows: Sequence[tuple[float, float]],
    x_window: tuple[float, float],
    n_c_direct: int = 16,
    n_c_scatter: int = 6,
    n_x: int = 8,
    isc_spacing_m: float | None = None,
) -> Surrogate:
    """Tabulate the model for every observation.

    Parameters
    ----------
    frames, obs : the frames at the fit resolution and their observations
    board : Board
    camera : Camera
        The camera at the fit resolution.
    phase : {"hg", "ff"}
    c_windows : per channel (c_lo, c_hi) [1/m]
        Range of extinction tabulated (log-uniform nodes).
    x_window : (x_lo, x_hi)
        Range of the phase coordinate (:func:`phase_to_x`).
    n_c_direct, n_c_scatter, n_x : int
        Nodes of the direct table in log c, of the scatter table in log c and in x.
    isc_spacing_m : float, optional
        Spacing of the board points where the illumination scatter is evaluated
        (default: one square).
    """
    import time

    t0 = time.perf_counter()
    nc = len(c_windows)
    gd = [UniformGrid.spanning(np.log(lo), np.log(hi), n_c_direct) for lo, hi in c_windows]
    gs = [UniformGrid.spanning(np.log(lo), np.log(hi), n_c_scatter) for lo, hi in c_windows]
    gx = UniformGrid.spanning(x_window[0], x_window[1], n_x)
    cd_all = np.concatenate([np.exp(g.nodes) for g in gd])
    cs_all = np.concatenate([np.exp(g.nodes) for g in gs])
    # the blur (the costliest component, smooth in c) on 3 nodes per channel, interpolated
    # quadratically in log c to the scatter nodes (its log is nearly linear in c)
    bsel = [0, (n_c_scatter - 1) // 2, n_c_scatter - 1]
    cb_all = np.concatenate([np.exp(g.nodes[bsel]) for g in gs])
    blur_w = _quadratic_weights(gs[0], bsel, nc)
    spacing = board.square_m if isc_spacing_m is None else isc_spacing_m
    # light groups must agree over frames (same rig), intensities may differ per frame
    groups0 = light_groups(frames[0].lights)
    group_q = [q for _, q in groups0]
    m = obs.n_obs
    log_direct = [[np.zeros((m, n_c_direct)) for _ in range(nc)] for _ in group_q]
    log_scatter = [[np.zeros((m, n_c_scatter, n_x)) for _ in range(nc)] for _ in group_q]
    tiny = 1e-300
    for fi, f in enumerate(frames):
        sel = np.flatnonzero(obs.frame == fi)
        if sel.size == 0:
            continue
        members = [obs.members[i] for i in sel]
        alb = obs.albedo[sel]  # (Ms, C)
        is_board = obs.kind[sel] == 1
        groups = light_groups(f.lights)
        if len(groups) != len(group_q):
            raise CalibrationError(f"{f.name}: light spectra differ from the first frame's")
        plane = _basis_plane(board, f.registration)
        flat = None if f.flat is None else f.flat.reshape(-1, f.flat.shape[-1])
        # 4 sigma points per observation (exact block mean of a quadratic field) and
        # their ranges on the board plane
        h_img, w_img = f.registration.image_shape
        uv = _sigma_points(members, w_img).reshape(-1, 2)  # (Ms * 4, 2)
        dirs = camera.rays_at(uv[:, 0], uv[:, 1]).reshape(-1, 3)
        chit = plane.intersect(dirs, 2)
        board4 = np.repeat(is_board, 4)
        tmax = np.where(board4 & np.isfinite(chit.t), chit.t, np.inf)
        # board coordinates of the centroids, for the illumination-scatter interpolation
        reg = f.registration
        cpts = dirs * np.where(np.isfinite(tmax), tmax, 0.0)[:, None]
        cboard = (cpts - reg.t) @ reg.R
        bx, by, bpts = _board_grid_points(board, reg, spacing)
        bnorm = np.tile(reg.normal, (bpts.shape[0], 1))
        for gi, ((members_l, _), q) in enumerate(zip(groups, group_q, strict=True)):
            if not np.allclose(groups[gi][1], q, rtol=1e-9, atol=1e-12):
                raise CalibrationError(f"{f.name}: light spectra differ from the first frame's")
            # ---- direct (phase independent) on the fine c grid
            lt_d = _unit_lights(members_l, cd_all.size)
            geom_d = _frame_geometry(camera, plane, lt_d)
            water_d = _grid_water(cd_all, HenyeyGreenstein(0.0))
            dg = comp.direct_gain(geom_d, water_d)  # (N, n_all)  E/pi exp(-cD), albedo 1
            for ch in range(nc):
                cols = slice(ch * n_c_direct, (ch + 1) * n_c_direct)
                wgt = None if flat is None else flat[:, ch]
                dm = _block_mean(dg[:, cols], members, wgt) * alb[:, ch : ch + 1]
                log_direct[gi][ch][sel] = np.log(np.maximum(dm, tiny))
            # ---- scatter per unit b on the (c, x) grid
            lt_s = _unit_lights(members_l, cs_all.size)
            geom_s = _frame_geometry(camera, plane, lt_s)
            lt_b = _unit_lights(members_l, cb_all.size)
            depth = np.where(geom_s.valid, geom_s.range, 0.0)
            att = np.exp(-depth[:, None] * cs_all[None, :])  # (N, n_all)
            att[~geom_s.valid] = 0.0
            for xi, xv in enumerate(gx.nodes):
                ph = phase_of(phase, float(x_to_phase(phase, xv)))
                water_s = _grid_water(cs_all, ph)
                bvec = water_s.scattering
                bs4 = comp.backscatter_rays(dirs, tmax, water_s, lt_s)  # (Ms * 4, n_all)
                bs = bs4.reshape(sel.size, 4, -1).mean(axis=1)
                esc = comp.scatter_irradiance_points(bpts, bnorm, water_s, lt_s)  # (P, n_all)
                esc_c = np.empty((sel.size * 4, cs_all.size))
                for j in range(cs_all.size):
                    spl = RectBivariateSpline(
                        bx, by, esc[:, j].reshape(bx.size, by.size), kx=3, ky=3
                    )
                    esc_c[:, j] = spl.ev(cboard[:, 0], cboard[:, 1])
                esc_c[~board4] = 0.0
                esc_c = esc_c.reshape(sel.size, 4, -1).mean(axis=1)
                b1s, bts = _blur_basis(camera, plane, geom_s, _grid_water(cb_all, ph), lt_b)
                b1 = _expand_blur(b1s, blur_w)
                bt = _expand_blur(bts, blur_w)
                for ch in range(nc):
                    cols = slice(ch * n_c_scatter, (ch + 1) * n_c_scatter)
                    wgt = None if flat is None else flat[:, ch]
                    white = float(board.albedo_white[ch])
                    black = float(board.albedo_black[ch])
                    blur = _block_mean(
                        black * b1[:, cols] + (white - black) * bt[:, cols], members, wgt
                    )
                    attm = _block_mean(att[:, cols], members, wgt)
                    isc = alb[:, ch : ch + 1] * esc_c[:, cols] / np.pi * attm
                    bsw = (
                        bs[:, cols]
                        if flat is None
                        else bs[:, cols] * _block_mean(flat[:, ch : ch + 1], members)
                    )
                    tot = (bsw + isc + blur) / bvec[None, cols]
                    log_scatter[gi][ch][sel, :, xi] = np.log(np.maximum(tot, tiny))
    return Surrogate(
        phase=phase,
        c_direct=gd,
        c_scatter=gs,
        x=gx,
        log_direct=log_direct,
        log_scatter=log_scatter,
        group_q=group_q,
        has_direct=obs.kind == 1,
        build_seconds=time.perf_counter() - t0,
    )
