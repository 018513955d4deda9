"""The model on the board's basis plane: the pieces the surrogate and the first estimate share.

The board's albedo map ``A_ch(x) = black_ch + (white_ch - black_ch) T(x)`` is handled by
two basis textures (:func:`basis_plane`); lights with proportional spectra are grouped
(:func:`light_groups`) and traced with unit intensities (:func:`unit_lights`); a grid of
extinction values is one :class:`~uwlab.optics.Water` with one channel per node
(:func:`grid_water`). Everything is evaluated with the component functions and the blur
operator of :mod:`uwlab.model`, as :func:`uwlab.model.render` does.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from uwlab.calibrate.registration import Registration, board_plane
from uwlab.errors import CalibrationError
from uwlab.model.blur import BlurOperator
from uwlab.model.geometry import Geometry, LightGeometry, light_geometry, trace_surfaces
from uwlab.model.tables import LightTable
from uwlab.optics.phase import PhaseFunction
from uwlab.optics.water import Water
from uwlab.scene.board import Board
from uwlab.scene.camera import Camera
from uwlab.scene.lights import Light
from uwlab.scene.surfaces import Plane

#: reference single-scattering albedo of the tabulation waters (any value in (0, 1): b is
#: an exact factor)
W_REF = 0.5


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


def unit_lights(members: Sequence[tuple[Light, float]], n: int) -> LightTable:
    return LightTable.of(
        [
            Light(lt.position, lt.direction, np.full(n, scale), lt.profile, lt.name)
            for lt, scale in members
        ]
    )


def basis_plane(board: Board, reg: Registration) -> Plane:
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


def frame_geometry(camera: Camera, plane: Plane, lights: LightTable) -> Geometry:
    """:func:`uwlab.model.geometry.trace_surfaces` on the basis plane: the pixel-footprint
    means of the basis texture, as the model renders a scene's board (the means are linear
    in the texture, so white and black stay separable)."""
    return trace_surfaces(camera, [plane], lights, 2)


def grid_water(c_nodes: NDArray[np.float64], phase: PhaseFunction) -> Water:
    c = np.asarray(c_nodes, np.float64)
    return Water(c * (1 - W_REF), c * W_REF, phase, tuple(f"n{i}" for i in range(c.size)))


#: a blur source: (points (K, 3), normals (K, 3), light geometry, lights) -> irradiance
#: (K, n) [W/m^2] at those surface points, one column per water channel
BlurSource = Callable[
    [NDArray[np.float64], NDArray[np.float64], LightGeometry, LightTable], NDArray[np.float64]
]


def blur_basis(
    camera: Camera, plane: Plane, geom: Geometry, water: Water, lights: LightTable
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Blur (N, n) of the two basis textures, as :func:`uwlab.model.render` forms it."""
    return blur_bases(camera, plane, geom, water, lights)[0]


def blur_bases(
    camera: Camera,
    plane: Plane,
    geom: Geometry,
    water: Water,
    lights: LightTable,
    sources: Sequence[BlurSource] | None = None,
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Blur (N, n) of the two basis textures lit by each of ``sources``, one operator.

    The operator is the blur of ``water`` (its scattering, phase function and extinction);
    a source gives the irradiance of the surface points whose reflected light it blurs.
    Default: one source, the direct irradiance in ``water`` (what
    :func:`uwlab.model.render` forms for single scattering). The all-orders model blurs
    with the scattered water the light of the quasi-direct irradiance E(c1) plus the
    wide-angle scattered irradiance E_sc (:class:`uwlab.model.multiple.AllOrdersAssembly`).
    """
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
    if sources is None:

        def direct(
            pts: NDArray[np.float64],
            nrm: NDArray[np.float64],
            lg: LightGeometry,
            lt: LightTable,
        ) -> NDArray[np.float64]:
            return lg.irradiance(lt.intensity, water.extinction)

        sources = [direct]
    if not op.enabled:
        zero = np.zeros((geom.n_pixels, n))
        return [(zero, zero.copy()) for _ in sources]
    outside_hits = []
    for r in op.outside_rays():
        hit = plane.intersect(r, 2)
        valid = np.isfinite(hit.t)
        pts = r * np.where(valid, hit.t, 0.0)[:, None]
        lg = light_geometry(pts, hit.normal, lights)
        lg.g[:, ~valid] = 0.0
        outside_hits.append((hit, pts, lg, valid, np.where(valid, hit.t, 1.0)))
    out: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
    for src in sources:
        e = src(geom.points, geom.hit.normal, geom.light_geom, lights)  # (N, n)
        e_out = []
        for hit, pts, lg, valid, _ in outside_hits:
            eo = np.zeros((pts.shape[0], n))
            if np.any(valid):
                eo[valid] = src(pts[valid], hit.normal[valid], _subset(lg, valid), lights)
            e_out.append(eo)
        pair = []
        for j in range(2):
            lout = geom.hit.albedo[:, j : j + 1] * e / np.pi
            lout[~geom.valid] = 0.0
            outside, outside_range = [], []
            for (hit, _, _, valid, rng), eo in zip(outside_hits, e_out, strict=True):
                o = hit.albedo[:, j : j + 1] * eo / np.pi
                o[~valid] = 0.0
                outside.append(o)
                outside_range.append(rng)
            pair.append(op.forward(lout * geom.solid_angle[:, None], outside, outside_range))
        out.append((pair[0], pair[1]))
    return out


def _subset(lg: LightGeometry, keep: NDArray[np.bool_]) -> LightGeometry:
    return LightGeometry(lg.s[:, keep], lg.g[:, keep])


def block_mean(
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
