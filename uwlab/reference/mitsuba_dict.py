"""A uwlab :class:`~uwlab.scene.Scene` as a Mitsuba 3 scene dictionary (the converter of
the reference renderer, :mod:`uwlab.reference.mitsuba_scene`).

Conventions (checked by tests/integration/test_reference_mitsuba.py): camera frame =
OpenCV, ``near_clip`` 1e-6 m, plane texel (0, 0) at ``center - u w/2 - v h/2``, spot lights
as Mitsuba's ``spot``; see the renderer module for the details. Mitsuba is imported lazily.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError
from uwlab.scene.lights import IsotropicProfile, SpotProfile
from uwlab.scene.scene import Scene
from uwlab.scene.surfaces import Plane

__all__ = ["DEFAULT_VARIANTS", "load_mitsuba", "phase_dict", "scene_dict"]

DEFAULT_VARIANTS: tuple[str, ...] = ("llvm_ad_rgb", "scalar_rgb")
_TABPHASE_NODES = 4097


def load_mitsuba(variant: str | None = None) -> Any:
    """Import mitsuba and select a variant (the fastest available unless named)."""
    try:
        import mitsuba as mi
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise InputError(
            "the reference renderer needs Mitsuba 3: pip install 'uwlab[reference]'"
        ) from exc
    if variant is not None:
        if mi.variant() != variant:
            mi.set_variant(variant)
        return mi
    if mi.variant() is None:
        avail = set(mi.variants())
        for v in DEFAULT_VARIANTS:
            if v in avail:
                mi.set_variant(v)
                break
    return mi


# --------------------------------------------------------------------------- conversion


def phase_dict(phase: Any, *, nodes: int = _TABPHASE_NODES) -> dict[str, Any]:
    """Mitsuba phase-function dictionary for a uwlab phase function.

    Henyey-Greenstein and isotropic map to Mitsuba's own plugins; every other phase
    function becomes a ``tabphase``: p(mu) on ``nodes`` equally spaced mu in [-1, 1]
    (Mitsuba's convention, mu = 1 forward, linear interpolation, renormalised).

    Notes
    -----
    Forward-peaked functions (Fournier-Forand, Petzold) are singular or very steep
    at mu = 1; the last node's value is set so that the trapezoid over the last
    interval carries the exact probability 2 pi int_{mu_{n-2}}^{1} p dmu, computed by
    quadrature in psi. The table then differs from p only inside the last interval
    (psi < ~1.8 deg for 4097 nodes) and conserves its mass.
    """
    model = getattr(phase, "model", "")
    if model == "isotropic":
        return {"type": "isotropic"}
    if model == "hg":
        return {"type": "hg", "g": float(phase.g)}
    mu = np.linspace(-1.0, 1.0, nodes)
    with np.errstate(all="ignore"):
        vals = np.asarray(phase(mu[:-1]), dtype=np.float64)
    if not np.all(np.isfinite(vals)) or np.any(vals < 0):
        raise InputError(f"phase function {phase!r} is not finite and >= 0 on [-1, 1)")
    # probability of the last interval [mu_{n-2}, 1], by quadrature in psi
    psi_hi = np.arccos(mu[-2])
    psi = np.concatenate([[0.0], np.geomspace(1e-7, psi_hi, 4000)])
    with np.errstate(all="ignore"):
        dens = 2.0 * np.pi * np.asarray(phase(np.cos(psi)), dtype=np.float64) * np.sin(psi)
    dens[0] = 0.0  # p(1) may be infinite (Fournier-Forand); sin(0) = 0
    mass = float(np.trapezoid(dens, psi))
    dmu = mu[1] - mu[0]
    # trapezoid of the last interval: dmu/2 (p_{n-2} + p_last) / (2 pi) ... in units of p
    last = 2.0 * mass / (2.0 * np.pi * dmu) - vals[-1]
    values = np.append(vals, max(last, 0.0))
    return {"type": "tabphase", "values": ", ".join(f"{v:.9g}" for v in values)}


def _rgb(values: Sequence[float]) -> dict[str, Any]:
    return {"type": "rgb", "value": [float(x) for x in values]}


def _chunk(values: NDArray[np.float64], sl: slice) -> list[float]:
    v = np.asarray(values, dtype=np.float64)[..., sl]
    out = np.zeros(v.shape[:-1] + (3,))
    out[..., : v.shape[-1]] = v
    return [float(x) for x in out.reshape(-1)]


def _texture(values: NDArray[np.float64], sl: slice, mi: Any) -> dict[str, Any]:
    """Uniform rgb or a bitmap (rows along v, columns along u, texel (0,0) at the corner)."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 1:
        return _rgb(_chunk(arr, sl))
    tex = np.zeros(arr.shape[:2] + (3,), dtype=np.float32)
    part = arr[..., sl]
    tex[..., : part.shape[-1]] = part
    # Mitsuba's rectangle has uv = ((x+1)/2, (y+1)/2) with local x -> u, y -> v (see
    # _plane_transform) and its bitmap has row 0 at uv v = 0: no flip needed here.
    tex = np.ascontiguousarray(tex)
    return {
        "type": "bitmap",
        "bitmap": mi.Bitmap(tex),
        "raw": True,
        "filter_type": "bilinear",
        "wrap_mode": "clamp",
    }


def _plane_transform(plane: Plane, mi: Any) -> tuple[Any, bool]:
    """to_world of a Mitsuba rectangle for a uwlab plane, and whether v was flipped.

    The rectangle's local z (its one-sided normal) must be the plane's front normal;
    local x -> u * w/2. If u x v is the back normal, local y -> -v (no mirror matrix)
    and the caller flips texture rows.
    """
    u, v, n = plane.u_axis, plane.v_axis, plane.normal
    w, h = plane.size
    flipped = float(np.cross(u, v) @ n) < 0
    vv = -v if flipped else v
    m = np.eye(4)
    m[:3, 0] = u * w / 2
    m[:3, 1] = vv * h / 2
    m[:3, 2] = n
    m[:3, 3] = plane.center
    return mi.ScalarTransform4f(m.tolist()), flipped


def _scene_extent(scene: Scene) -> float:
    pts = [np.zeros(3)] + [light.position for light in scene.lights]
    for s in scene.surfaces:
        if isinstance(s, Plane):
            for a in (-0.5, 0.5):
                for b in (-0.5, 0.5):
                    pts.append(s.center + a * s.size[0] * s.u_axis + b * s.size[1] * s.v_axis)
    return float(max(np.linalg.norm(p) for p in pts))


def _check_supported(scene: Scene) -> None:
    cam = scene.camera
    if cam.distorted:
        raise InputError("the Mitsuba reference supports undistorted cameras only (dist = 0)")
    if not np.isclose(cam.fx, cam.fy, rtol=1e-9):
        raise InputError(f"the Mitsuba reference needs square pixels, got fx={cam.fx}, fy={cam.fy}")
    for light in scene.lights:
        if not isinstance(light.profile, IsotropicProfile | SpotProfile):
            raise InputError(
                f"light '{light.name}': profile '{light.profile.model}' has no Mitsuba "
                "equivalent (isotropic and spot are supported)"
            )
    for s in scene.surfaces:
        if not isinstance(s, Plane):
            raise InputError(f"surface '{s.name}': only planes are supported by the reference")


def scene_dict(
    scene: Scene,
    *,
    max_depth: int,
    spp: int,
    seed: int = 0,
    channels: slice = slice(0, 3),
    medium_albedo_zero: bool = False,
    black_surfaces: bool = False,
    lights_on: bool = True,
    emission_on: bool = True,
    variant: str | None = None,
) -> dict[str, Any]:
    """Mitsuba 3 scene dictionary of ``scene`` (three channels of it, zero padded).

    Parameters
    ----------
    scene : Scene
        Undistorted square-pixel camera, isotropic or spot lights, planes.
    max_depth : int
        Mitsuba ``volpath`` max_depth (-1 = unbounded).
    spp : int
        Samples per pixel of the ``independent`` sampler.
    seed : int
        Sampler seed; renders with the same seed trace the same paths (see Notes).
    channels : slice
        Which three (or fewer) of the scene's channels to put into R, G, B.
    medium_albedo_zero : bool
        Purely absorbing water with the same extinction c (direct transmission only).
    black_surfaces : bool
        Surfaces with albedo 0 and no emission (keeps their emitters, at radiance 0).
    lights_on, emission_on : bool
        Point/spot lights and emissive surfaces on or at zero intensity.

    Notes
    -----
    Zeroed sources are kept (at zero intensity) rather than removed, so that the
    emitter-selection probabilities, and therefore the random-number streams, are the
    same in all renders of one scene: differences of renders with the same seed then
    isolate path classes without extra noise.
    """
    mi = load_mitsuba(variant)
    _check_supported(scene)
    cam = scene.camera
    water = scene.water
    T = mi.ScalarTransform4f
    fov = float(np.degrees(2.0 * np.arctan(cam.width / (2.0 * cam.fx))))
    sigma_t = _chunk(water.extinction, channels)
    albedo = [0.0, 0.0, 0.0] if medium_albedo_zero else _chunk(water.albedo, channels)
    extent = _scene_extent(scene)
    c_min = max(float(np.min(water.extinction)), 1e-3)
    radius = float(min(max(8.0 * extent, 8.0 / c_min, 1.0), 200.0))
    sensor: dict[str, Any] = {
        "type": "perspective",
        "fov": fov,
        "fov_axis": "x",
        "near_clip": 1e-6,
        "far_clip": 10.0 * radius,
        # OpenCV: optical axis at ((W-1)/2, (H-1)/2) when centred; Mitsuba's offsets
        # are fractions of the film size with the opposite sign (checked by a test)
        "principal_point_offset_x": float(((cam.width - 1) / 2.0 - cam.cx) / cam.width),
        "principal_point_offset_y": float(((cam.height - 1) / 2.0 - cam.cy) / cam.height),
        "to_world": T.look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, -1, 0]),
        "medium": {"type": "ref", "id": "water_medium"},
        "film": {
            "type": "hdrfilm",
            "width": cam.width,
            "height": cam.height,
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
            "component_format": "float32",
        },
        "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
    }
    d: dict[str, Any] = {
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": int(max_depth)},
        "water_medium": {
            "type": "homogeneous",
            "sigma_t": _rgb(sigma_t),
            "albedo": _rgb(albedo),
            "phase": phase_dict(water.phase),
        },
        "sensor": sensor,
        "water": {
            "type": "sphere",
            "radius": radius,
            "interior": {"type": "ref", "id": "water_medium"},
            "bsdf": {"type": "null"},
        },
    }
    for k, light in enumerate(scene.lights):
        intensity = _chunk(light.intensity, channels)
        if not lights_on:
            intensity = [0.0, 0.0, 0.0]
        if isinstance(light.profile, SpotProfile):
            axis = light.direction
            up = np.array([0.0, -1.0, 0.0]) if abs(axis[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
            d[f"light_{k}"] = {
                "type": "spot",
                "intensity": _rgb(intensity),
                "cutoff_angle": float(np.degrees(light.profile.cutoff)),
                "beam_width": float(np.degrees(light.profile.beam)),
                "to_world": T.look_at(
                    origin=light.position.tolist(),
                    target=(light.position + axis).tolist(),
                    up=up.tolist(),
                ),
            }
        else:
            d[f"light_{k}"] = {
                "type": "point",
                "position": light.position.tolist(),
                "intensity": _rgb(intensity),
            }
    for k, s in enumerate(scene.surfaces):
        assert isinstance(s, Plane)
        to_world, flipped = _plane_transform(s, mi)

        def tex(values: NDArray[np.float64], flipped: bool = flipped) -> dict[str, Any]:
            arr = np.asarray(values)
            if arr.ndim == 3 and flipped:
                arr = arr[::-1]
            return _texture(arr, channels, mi)

        shape: dict[str, Any] = {"type": "rectangle", "to_world": to_world}
        if s.albedo is not None and not black_surfaces:
            shape["bsdf"] = {"type": "diffuse", "reflectance": tex(s.albedo)}
        else:
            shape["bsdf"] = {"type": "diffuse", "reflectance": _rgb([0.0, 0.0, 0.0])}
        if s.radiance is not None:
            if black_surfaces or not emission_on:
                shape["emitter"] = {"type": "area", "radiance": _rgb([0.0, 0.0, 0.0])}
            else:
                shape["emitter"] = {"type": "area", "radiance": tex(s.radiance)}
        d[f"surface_{k}"] = shape
    return d


# --------------------------------------------------------------------------- rendering
