"""Validation of uwlab's model against Mitsuba 3: scenes, statistics, equal-error sample counts.

The validation scenes are built here (not read from files) so that the slow test suite,
the benchmark and the documentation use the same ones. Comparisons are made on block
means (``block`` x ``block`` pixels) with the Monte Carlo standard error of Mitsuba's
block means estimated from independent seeds; see docs/explanation/validation.md.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import ConfigError
from uwlab.optics import Water
from uwlab.optics.phase import FournierForand, HenyeyGreenstein, PhaseFunction
from uwlab.reference.mitsuba_scene import render_components, render_mitsuba
from uwlab.scene import Camera, Light, Plane, Rig, Scene, SpotProfile

#: relative tolerances of issue 2 ("How it is judged")
TOLERANCES: dict[str, float] = {"direct": 0.02, "backscatter": 0.02, "blur_isc": 0.05}
#: a block is compared only where the component is more than this fraction of the total
SIGNIFICANT = 0.05
#: block sizes (pixels) of the comparison: blur + illumination scatter is smooth and is
#: estimated by Mitsuba with a heavy-tailed error, so it is compared on larger blocks
BLOCKS: dict[str, int] = {"direct": 8, "backscatter": 8, "blur_isc": 16, "single_total": 8}


def _texture(shape: tuple[int, int] = (6, 8)) -> NDArray[np.float64]:
    """A smooth RGB albedo texture (bilinear between few texels), values in [0.15, 0.85]."""
    j, i = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    r = 0.5 + 0.35 * np.sin(0.9 * i + 0.3) * np.cos(0.7 * j)
    g = 0.5 + 0.35 * np.cos(0.6 * i - 0.8 * j)
    b = 0.5 + 0.35 * np.sin(0.5 * (i + j) + 1.0)
    return np.stack([r, g, b], axis=-1)


def validation_scene(
    *,
    geometry: str = "fronto",
    phase: str = "hg",
    optical_depth: float = 1.0,
    width: int = 80,
    height: int = 60,
) -> Scene:
    """One validation scene: a textured plane, two spot lights, homogeneous water.

    Parameters
    ----------
    geometry : {"fronto", "tilted"}
        Fronto-parallel plane at 1.5 m, or the same plane rotated by 35 deg about the
        camera's y axis (range 1.5 m on the optical axis).
    phase : {"hg", "ff"}
        Henyey-Greenstein g = 0.9, or Fournier-Forand n = 1.10, mu = 3.5835.
    optical_depth : float
        c * D of the green channel on the optical axis (D = 1.5 m); red has c 25 %
        higher, blue 25 % lower. Single-scattering albedo b / c = 0.6, 0.7, 0.8 (R, G, B).
    width, height : int
        Image size; fx = fy = 0.9 * width (about 58 deg horizontal field of view).

    Returns
    -------
    Scene
    """
    if geometry not in ("fronto", "tilted"):
        raise ConfigError(f"must be 'fronto' or 'tilted', got {geometry!r}", key="geometry")
    if phase not in ("hg", "ff"):
        raise ConfigError(f"must be 'hg' or 'ff', got {phase!r}", key="phase")
    if not optical_depth > 0:
        raise ConfigError(f"must be > 0, got {optical_depth}", key="optical_depth")
    depth = 1.5
    f = 0.9 * width
    cam = Camera(width, height, f, f, (width - 1) / 2, (height - 1) / 2)
    spot = SpotProfile(np.radians(30.0), np.radians(45.0))
    lights = [
        Light(
            np.array([-0.25, -0.05, 0.0]),
            np.array([0.15, 0.03, 1.0]),
            np.full(3, 20.0),
            spot,
            name="port",
        ),
        Light(
            np.array([0.25, -0.05, 0.0]),
            np.array([-0.15, 0.03, 1.0]),
            np.array([16.0, 18.0, 20.0]),
            spot,
            name="starboard",
        ),
    ]
    c = optical_depth / depth * np.array([1.25, 1.0, 0.75])
    b = c * np.array([0.6, 0.7, 0.8])
    pf: PhaseFunction = HenyeyGreenstein(0.9) if phase == "hg" else FournierForand(1.10, 3.5835)
    water = Water(c - b, b, pf)
    if geometry == "fronto":
        u, v = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    else:
        a = np.radians(35.0)
        u, v = np.array([np.cos(a), 0.0, np.sin(a)]), np.array([0.0, 1.0, 0.0])
    plane = Plane(np.array([0.0, 0.0, depth]), u, v, (4.0, 3.0), albedo=_texture(), name="target")
    return Scene(Rig(cam, lights), water, [plane])


def validation_cases() -> dict[str, dict[str, Any]]:
    """Names and :func:`validation_scene` keywords of the validation suite (8 scenes)."""
    cases: dict[str, dict[str, Any]] = {}
    for geometry in ("fronto", "tilted"):
        for phase in ("hg", "ff"):
            for tau in (0.3, 1.0):
                cases[f"{geometry}-{phase}-tau{tau:g}"] = {
                    "geometry": geometry,
                    "phase": phase,
                    "optical_depth": tau,
                }
    return cases


@dataclass
class ReferenceImages:
    """Mitsuba component images, their block-mean standard errors and the time taken."""

    mean: dict[str, NDArray[np.float64]]  # (H, W, C) per component
    block_se: dict[str, NDArray[np.float64]]  # (H//b, W//b, C), b = blocks[component]
    seconds: float
    spp: int
    blocks: dict[str, int]


def block_mean(img: NDArray[np.floating[Any]], block: int) -> NDArray[np.float64]:
    """Means over non-overlapping ``block`` x ``block`` tiles, (H//block, W//block, ...)."""
    h, w = img.shape[0] // block * block, img.shape[1] // block * block
    x = np.asarray(img[:h, :w], dtype=np.float64)
    return x.reshape(h // block, block, w // block, block, *x.shape[2:]).mean(axis=(1, 3))


def reference_components(
    scene: Scene,
    *,
    spp: int,
    seeds: int = 4,
    blocks: Mapping[str, int] | None = None,
    components: tuple[str, ...] = ("direct", "backscatter", "blur_isc", "single_total"),
    variant: str | None = None,
) -> ReferenceImages:
    """Mitsuba components averaged over ``seeds`` independent renders of spp/seeds each.

    The standard error of each block mean (block sizes ``blocks``, default
    :data:`BLOCKS`) is std over seeds / sqrt(seeds).
    """
    bl = {**BLOCKS, **(blocks or {})}
    if seeds < 2:
        raise ConfigError(f"must be >= 2 to estimate the error, got {seeds}", key="seeds")
    per = max(1, spp // seeds)
    runs, total = render_components(
        scene,
        spp=per,
        components=components,
        seeds=[1000 + k for k in range(seeds)],
        variant=variant,
    )
    mean = {c: np.asarray(np.mean([r[c] for r in runs], axis=0), np.float64) for c in components}
    se = {
        c: np.std([block_mean(r[c], bl.get(c, 8)) for r in runs], axis=0, ddof=1) / np.sqrt(seeds)
        for c in components
    }
    return ReferenceImages(mean, se, total, per * seeds, bl)


def surface_pixels(scene: Scene) -> NDArray[np.bool_]:
    """Pixels whose centre ray sees a surface, (H, W) bool."""
    cam = scene.camera
    rays = cam.rays().reshape(-1, 3)
    seen = np.zeros(rays.shape[0], dtype=bool)
    for s in scene.surfaces:
        seen |= np.isfinite(s.intersect(rays, scene.n_channels).t)
    return seen.reshape(cam.shape)


def compare_components(
    model: Mapping[str, NDArray[np.floating[Any]]],
    ref: ReferenceImages,
    *,
    mask: NDArray[np.bool_] | None = None,
) -> dict[str, dict[str, float]]:
    """Block-mean relative differences model / Mitsuba - 1 per component.

    Parameters
    ----------
    model : mapping
        uwlab's components, (H, W, C) each; ``"blur_isc"`` may be given or is formed
        from ``"blur"`` + ``"illumination_scatter"``.
    ref : ReferenceImages
    mask : (H, W) bool, optional
        Pixels that see a surface (e.g. :func:`surface_pixels`); blocks not entirely
        inside it are not compared for direct and blur + illumination scatter.

    Returns
    -------
    dict
        Per component: ``median`` and ``max`` |relative difference| over significant
        blocks and channels, ``max_excess`` = max(|diff| - 3 se) relative (the part
        Monte Carlo noise cannot explain), ``mc_rel`` median relative standard error,
        ``n`` significant entries, ``tol`` and ``ok``.
    """
    m = dict(model)
    if "blur_isc" not in m and "blur" in m and "illumination_scatter" in m:
        m["blur_isc"] = np.asarray(m["blur"], np.float64) + m["illumination_scatter"]
    out: dict[str, dict[str, float]] = {}
    for comp, tol in TOLERANCES.items():
        if comp not in m or comp not in ref.mean:
            continue
        b = ref.blocks[comp]
        total = block_mean(ref.mean["single_total"], b)
        r = block_mean(ref.mean[comp], b)
        u = block_mean(m[comp], b)
        se = ref.block_se[comp]
        sig = r > SIGNIFICANT * total
        if mask is not None and comp != "backscatter":
            sig &= (block_mean(mask.astype(float), b) == 1.0)[..., None]
        if not np.any(sig):
            out[comp] = {
                "n": 0.0,
                "median": np.nan,
                "max": np.nan,
                "max_excess": np.nan,
                "mc_rel": np.nan,
                "tol": tol,
                "ok": 1.0,
            }
            continue
        rel = (u - r)[sig] / r[sig]
        excess = (np.abs(u - r) - 3.0 * se)[sig] / r[sig]
        out[comp] = {
            "n": float(sig.sum()),
            "median": float(np.median(np.abs(rel))),
            "max": float(np.max(np.abs(rel))),
            "bias": float(np.median(rel)),
            "max_excess": float(max(np.max(excess), 0.0)),
            "mc_rel": float(np.median(se[sig] / r[sig])),
            "tol": tol,
            "ok": float(np.max(excess) <= tol),
        }
    return out


def multiple_scattering_departure(
    single_total: NDArray[np.floating[Any]],
    multiple: NDArray[np.floating[Any]],
    *,
    block: int = 8,
) -> dict[str, Any]:
    """How much the full multiple-scattering render exceeds the single-scattering total.

    Returns median, 90th percentile and max of multiple / single - 1 over blocks and
    channels, the median over the central 2 x 2 blocks (``centre``), over the four corner
    blocks (``corners``), and the median per channel (``per_channel``).
    """
    s = block_mean(single_total, block)
    mm = block_mean(multiple, block)
    with np.errstate(all="ignore"):
        r = np.where(s > 0, mm / s - 1.0, np.nan)
    hb, wb = r.shape[:2]
    centre = r[hb // 2 - 1 : hb // 2 + 1, wb // 2 - 1 : wb // 2 + 1]
    corners = r[[0, 0, -1, -1], [0, -1, 0, -1]]
    return {
        "median": float(np.nanmedian(r)),
        "p90": float(np.nanpercentile(r, 90)),
        "max": float(np.nanmax(r)),
        "centre": float(np.nanmedian(centre)),
        "corners": float(np.nanmedian(corners)),
        "per_channel": [float(x) for x in np.nanmedian(r.reshape(-1, r.shape[-1]), axis=0)],
    }


def spp_for_error(
    scene: Scene,
    *,
    target: float = 0.01,
    component: str = "single_total",
    reference_spp: int = 4096,
    start_spp: int = 4,
    max_spp: int = 4096,
    block: int = 1,
    variant: str | None = None,
) -> dict[str, float]:
    """Smallest power-of-two spp whose render is within ``target`` of a high-spp reference.

    The error is the relative RMS over pixels (``block`` = 1) or over ``block`` x ``block``
    block means, ||x - ref|| / ||ref|| (all channels), of ``component``
    (:func:`render_mitsuba` keys). Per-pixel RMS of components containing illumination
    scatter is dominated by volpath's heavy-tailed fireflies; block means measure the
    error a smooth comparison sees. The reference uses another seed; its own
    noise (estimated from its two halves) is subtracted in quadrature.

    Returns
    -------
    dict
        ``spp``, ``seconds`` (Mitsuba time at that spp), ``error``, ``reference_spp``,
        ``reference_error``; if ``max_spp`` is reached first, ``spp_extrapolated`` and
        ``seconds_extrapolated`` scale spp and time by (error / target)^2.
    """
    runs, _ = render_components(
        scene, spp=reference_spp // 2, components=[component], seeds=[77, 78], variant=variant
    )
    halves = [block_mean(r[component], block) for r in runs]
    ref = 0.5 * (halves[0] + halves[1])
    norm = float(np.linalg.norm(ref))
    ref_err = 0.5 * float(np.linalg.norm(halves[0] - halves[1])) / norm
    spp = start_spp
    while True:
        t0 = time.perf_counter()
        img = render_mitsuba(scene, spp=spp, components=[component], seed=5, variant=variant)[0]
        sec = time.perf_counter() - t0
        raw = float(np.linalg.norm(block_mean(img[component], block) - ref)) / norm
        err = float(np.sqrt(max(raw**2 - ref_err**2, 0.0)))
        if err <= target or spp >= max_spp:
            # Monte Carlo error ~ 1/sqrt(spp): the spp (and time) that would reach target
            scale = (err / target) ** 2 if err > 0 else 1.0
            return {
                "spp_extrapolated": spp * scale,
                "seconds_extrapolated": sec * scale,
                "spp": float(spp),
                "seconds": sec,
                "error": err,
                "reference_spp": float(reference_spp),
                "reference_error": ref_err,
                "block": float(block),
            }
        spp *= 2
