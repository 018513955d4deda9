"""Render the four components of a scene (model.md), fast or by brute-force quadrature."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError
from uwlab.model import components as comp
from uwlab.model.assembly import ModelAssembly, has_depth_map
from uwlab.model.exact import exact_blur
from uwlab.model.footprint import footprint_direct
from uwlab.model.geometry import Geometry, intersect_all, trace
from uwlab.model.multiple import AllOrdersAssembly
from uwlab.model.tables import LightTable
from uwlab.scene.scene import ORDERS, Scene

#: the single-scattering components (model.md); "multiple" adds every higher order
COMPONENTS = ("direct", "blur", "backscatter", "illumination_scatter")

Progress = Callable[[str], None]


def _edge_pixels(geom: Geometry, *, tol: float = 0.005) -> NDArray[np.intp]:
    """Pixels next to a silhouette or a depth step: the 3x3 neighbourhood changes between
    surface and open water, or the range's second difference exceeds ``tol`` (relative),
    which a smooth surface seen at any obliquity does not."""
    h, w = geom.shape
    valid = geom.valid.reshape(h, w)
    d = np.where(valid, geom.range.reshape(h, w), 0.0)
    pv = np.pad(valid, 1, mode="edge")
    pd = np.pad(d, 1, mode="reflect", reflect_type="odd")  # linear extrapolation at borders
    edge = np.zeros((h, w), dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            edge |= pv[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] != valid
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        fwd = pd[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        bwd = pd[1 - dy : 1 - dy + h, 1 - dx : 1 - dx + w]
        second = np.abs(fwd - 2 * d + bwd) > tol * np.maximum(d, 1e-12)
        edge |= second & valid
    edge = (
        edge
        | np.pad(edge, 1)[2:, 1:-1]
        | np.pad(edge, 1)[:-2, 1:-1]
        | np.pad(edge, 1)[1:-1, 2:]
        | np.pad(edge, 1)[1:-1, :-2]
    )
    return np.nonzero(edge.reshape(-1))[0]


def _subpixel_offsets(n: int) -> NDArray[np.float64]:
    s = (np.arange(n) + 0.5) / n - 0.5
    su, sv = np.meshgrid(s, s)
    return np.stack([su.reshape(-1), sv.reshape(-1)], axis=1)


def _supersampled_backscatter(
    scene: Scene, pixels: NDArray[np.intp], n: int, quad: comp.Quadrature
) -> NDArray[np.float64]:
    """Cone-mean backscatter radiance (M, C) of ``pixels`` from n x n sub-rays."""
    cam = scene.camera
    h, w = cam.shape
    v, u = np.divmod(pixels, w)
    offs = _subpixel_offsets(n)
    uu = (u[:, None] + offs[None, :, 0]).reshape(-1)
    vv = (v[:, None] + offs[None, :, 1]).reshape(-1)
    rays = cam.rays_at(uu, vv).reshape(-1, 3)
    t = intersect_all(scene, rays, pixel_rays=False).t
    bs = comp.backscatter_rays(rays, t, scene.water, LightTable.of(scene.lights), quad=quad)
    return bs.reshape(pixels.size, n * n, -1).mean(axis=1)


def _multiple_term(
    single: ModelAssembly, every: AllOrdersAssembly, single_blur: NDArray[np.float64] | None
) -> NDArray[np.float64]:
    """Every order beyond the first (N, C): the all-orders model minus single scattering,
    both on the pixels' centre rays (the difference is smooth; edges need no supersampling)."""
    albedo = single.geom.hit.albedo
    gain = every.direct_gain + every.scatter_gain - single.direct_gain - single.scatter_gain
    out = albedo * gain + every.emission_direct - single.emission_direct
    out += every.backscatter - single.backscatter
    if single_blur is None:
        single_blur = single.blur_of_scene()
    out += every.blur_of_scene() - single_blur
    return out


def _share_scatter_irradiance(single: ModelAssembly, every: AllOrdersAssembly) -> None:
    """Where the all-orders E_sc is on single scattering's error-controlled grid (depth
    maps), evaluate both waters' E_sc in one pass on one grid and keep them in both
    assemblies (their cached ``scatter_gain`` / ``scatter_irradiance``): the second
    water costs about a third of the first, not all of it."""
    if (
        not every.scatter_on_single_grid()
        or "scatter_gain" in single.__dict__
        or "scatter_irradiance" in every.__dict__
    ):
        return
    water = single.scene.water
    e_single, e_every = comp.scatter_irradiance_waters(
        single.geom, [water, every.waters.scattered], quad=single.quad
    )
    single.__dict__["scatter_gain"] = comp.scatter_gain_of(single.geom, water, e_single)
    every.__dict__["scatter_irradiance"] = e_every


def _share_backscatter(single: ModelAssembly, every: AllOrdersAssembly) -> None:
    """Evaluate both models' backscatter (the true and the scattered water,
    :meth:`AllOrdersAssembly.backscatter_water`) in one pass on the same pixels and keep
    each in its assembly (cached ``backscatter``): each is what it is alone."""
    if "backscatter" in single.__dict__ or "backscatter" in every.__dict__:
        return
    both = comp.backscatter_waters(
        single.geom, [single.scene.water, every.backscatter_water()], quad=single.quad
    )
    single.__dict__["backscatter"] = both[0]
    every.__dict__["backscatter"] = every.with_second_order(both[1])


def render(
    scene: Scene,
    *,
    components: Iterable[str] | None = None,
    quality: str = "fast",
    progress: Progress | None = None,
    timings: dict[str, float] | None = None,
    orders: str | None = None,
) -> dict[str, NDArray[np.float32]]:
    """Render the components of ``scene``: single scattering, and every higher order.

    Parameters
    ----------
    scene : Scene
    components : iterable of str, optional
        Subset of :data:`COMPONENTS` (default: all four).
    quality : {"fast", "exact"}
        ``fast``: the default quadratures, adaptive supersampling at depth edges, the
        split near/far blur operator. ``exact``: brute-force quadrature (slow; small
        images): fine quadratures, 4x4 supersampling of every pixel, illumination scatter
        at every pixel and the blur by direct integration over the sphere at each point of
        the line of sight (:func:`uwlab.model.exact.exact_blur`).
    progress : callable(str), optional
        Called with the name of each component as it starts.
    timings : dict, optional
        Filled with the seconds each step took.
    orders : {"single", "multiple"}, optional
        Default: ``scene.model_orders`` (the ``[model]`` table, else "multiple"). With
        "multiple" the component ``multiple`` (every order beyond the first: the
        all-orders model of :mod:`uwlab.model.multiple` minus the four single-scattering
        components, on the pixels' centre rays) is added when ``components`` is None or
        names it.

    Returns
    -------
    dict of str -> (H, W, C) float32
        The requested components and ``total`` (their sum), mean radiance per pixel
        [W m^-2 sr^-1].
    """
    orders = scene.model_orders if orders is None else orders
    if orders not in ORDERS:
        raise InputError(f"`orders` must be one of {', '.join(ORDERS)}, got {orders!r}")
    names = (*COMPONENTS, "multiple")
    wanted = list(
        (names if orders == "multiple" else COMPONENTS) if components is None else components
    )
    for name in wanted:
        if name not in names:
            raise InputError(f"unknown component {name!r}; choose from {', '.join(names)}")
    if "multiple" in wanted and orders != "multiple":
        raise InputError('component "multiple" needs orders = "multiple"')
    quad = comp.Quadrature.named(quality)
    t_all = time.perf_counter()
    tick = {"t": t_all}

    def lap(name: str) -> None:
        now = time.perf_counter()
        if timings is not None:
            timings[name] = now - tick["t"]
        tick["t"] = now

    def say(name: str) -> None:
        if progress is not None:
            progress(name)

    geom = trace(scene)
    lap("trace")
    h, w = geom.shape
    nc = scene.n_channels
    parts = ModelAssembly(scene, geom, quad)
    albedo = geom.hit.albedo
    out: dict[str, NDArray[np.float64]] = {}
    need_bs = "backscatter" in wanted
    edges = _edge_pixels(geom) if quality == "fast" else np.arange(geom.n_pixels)
    ss = 3 if quality == "fast" else 4
    if "direct" in wanted:
        say("direct")
        direct = albedo * parts.direct_gain + parts.emission_direct
        if edges.size and not has_depth_map(scene):
            # box filter over the pixel: exact cover of each cell by the planes
            direct[edges] = footprint_direct(scene, edges, ss)
        out["direct"] = direct
        lap("direct")
    every = AllOrdersAssembly(scene, geom, quad) if "multiple" in wanted else None
    if need_bs:
        say("backscatter")
        if every is not None:
            _share_backscatter(parts, every)
        bs = parts.backscatter.copy()
        if edges.size and not has_depth_map(scene):
            bs[edges] = _supersampled_backscatter(scene, edges, ss, quad)
        out["backscatter"] = bs
        lap("backscatter")
    if "illumination_scatter" in wanted:
        say("illumination_scatter")
        if every is not None:
            _share_scatter_irradiance(parts, every)
        out["illumination_scatter"] = albedo * parts.scatter_gain
        lap("illumination_scatter")
    if "blur" in wanted:
        say("blur")
        if quality == "exact":
            out["blur"] = exact_blur(scene, geom)
        else:
            out["blur"] = parts.blur_of_scene()
        lap("blur")
    if "multiple" in wanted:
        say("multiple")
        assert every is not None
        fast_blur = out.get("blur") if quality == "fast" else None
        out["multiple"] = _multiple_term(parts, every, fast_blur)
        lap("multiple")
    result = {k: v.reshape(h, w, nc).astype(np.float32) for k, v in out.items()}
    total = np.zeros((h, w, nc), dtype=np.float32)
    for v in result.values():
        total += v
    result["total"] = total
    if timings is not None:
        timings["total"] = time.perf_counter() - t_all
    return result
