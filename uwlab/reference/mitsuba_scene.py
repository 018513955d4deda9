"""Independent reference renderer: a uwlab :class:`~uwlab.scene.Scene` rendered by Mitsuba 3.

The scene is converted into a Mitsuba 3 scene dictionary (``volpath`` integrator,
homogeneous medium enclosing camera, lights and surfaces) and rendered once per
*path class*; the model's components are obtained from those renders by the rules of
:data:`REFERENCE_COMPONENTS` (see docs/explanation/validation.md and ADR 0060).

Conventions checked by the tests (tests/integration/test_reference_mitsuba.py):

- camera frame = OpenCV (``look_at(origin=0, target=+z, up=-y)``), pixel values are the
  mean radiance over each pixel's viewing cone (box reconstruction filter, linear film);
- ``near_clip`` is set to 1e-6 m: Mitsuba's default (1 cm) would start the camera rays
  1 cm into the water and bias the attenuation by exp(+0.01 c);
- a plane's texel (0, 0) lies at ``center - u w/2 - v h/2``, columns along ``u``, rows
  along ``v`` (formats.md), bilinear, clamped;
- spot lights are Mitsuba's own ``spot`` (the definition uwlab's SpotProfile copies).

Mitsuba is an optional dependency (extra ``reference``); it is imported lazily.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import ConfigError, InputError
from uwlab.scene.lights import IsotropicProfile, SpotProfile
from uwlab.scene.scene import Scene
from uwlab.scene.surfaces import Plane

#: Components the reference renderer can return, and how each is obtained.
#: Depth d means Mitsuba ``max_depth = d`` (d - 1 scattering or reflection events
#: before the light is reached by next-event estimation).
REFERENCE_COMPONENTS: dict[str, str] = {
    "direct": "max_depth 2 (lights) / 1 (emission), medium albedo 0 (same c)",
    "backscatter": "max_depth 2, surfaces black and non-emitting",
    "blur_isc": "blur + illumination scatter: [A3 - B3] - [A2 - B2] for the lights, "
    "[A2 - A1] for emissive surfaces (A = scene, B = black surfaces, same seed)",
    "single_total": "direct + backscatter + blur_isc",
    "multiple": "all orders: max_depth = -1 (unbounded, Russian roulette after depth 5)",
}

DEFAULT_VARIANTS: tuple[str, ...] = ("llvm_ad_rgb", "scalar_rgb")
_TABPHASE_NODES = 4097


def _mitsuba(variant: str | None = None) -> Any:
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
    mi = _mitsuba(variant)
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


class _Session:
    """One loaded Mitsuba scene per channel chunk; configurations switch parameters.

    Switching the medium albedo, reflectances and source intensities through
    ``mi.traverse`` keeps the JIT kernels (one per ``max_depth``), which is much
    cheaper than loading a new scene per configuration.
    """

    def __init__(self, scene: Scene, *, spp: int, variant: str | None) -> None:
        self.mi = mi = _mitsuba(variant)
        self.scene = scene
        self.spp = int(spp)
        nc = scene.n_channels
        self.chunks = [slice(k, min(k + 3, nc)) for k in range(0, nc, 3)]
        self.loaded = []
        for sl in self.chunks:
            msc = mi.load_dict(
                scene_dict(scene, max_depth=2, spp=spp, channels=sl, variant=variant)
            )
            params = mi.traverse(msc)
            orig = {k: self._get(params[k]) for k in params.keys() if self._switchable(k)}
            self.loaded.append((msc, params, orig))
        self.integrators: dict[int, Any] = {}

    @staticmethod
    def _switchable(key: str) -> bool:
        return (
            key == "water_medium.albedo.value.value"
            or key.endswith(
                (
                    ".bsdf.reflectance.value",
                    ".bsdf.reflectance.data",
                    ".emitter.radiance.value",
                    ".emitter.radiance.data",
                    ".intensity.value",
                )
            )
            and not key.startswith("water_medium")
        )

    @staticmethod
    def _get(v: Any) -> NDArray[np.float64]:
        return np.array(v, dtype=np.float64)

    def _set(self, params: Any, key: str, value: NDArray[np.float64]) -> None:
        mi = self.mi
        if key.endswith(".data"):
            params[key] = mi.TensorXf(np.asarray(value, dtype=np.float32))
        else:
            params[key] = mi.Color3f(*[float(x) for x in np.asarray(value).reshape(-1)[:3]])

    def render(
        self,
        *,
        depth: int,
        seed: int,
        absorb: bool = False,
        black: bool = False,
        src: str = "lights",
    ) -> NDArray[np.float64]:
        mi = self.mi
        if depth not in self.integrators:
            self.integrators[depth] = mi.load_dict({"type": "volpath", "max_depth": depth})
        out = np.zeros(self.scene.camera.shape + (self.scene.n_channels,))
        for sl, (msc, params, orig) in zip(self.chunks, self.loaded, strict=True):
            for key, val in orig.items():
                zero = (
                    (key.startswith("water_medium") and absorb)
                    or (".bsdf." in key and black)
                    or (".emitter." in key and (black or src != "emission"))
                    or (key.startswith("light_") and src != "lights")
                )
                self._set(params, key, np.zeros_like(val) if zero else val)
            params.update()
            img = mi.render(msc, integrator=self.integrators[depth], seed=int(seed), spp=self.spp)
            out[..., sl] = np.asarray(img, dtype=np.float64)[..., : sl.stop - sl.start]
        return out


def render_components(
    scene: Scene,
    *,
    spp: int,
    components: Iterable[str],
    seeds: Sequence[int] = (0,),
    variant: str | None = None,
) -> tuple[list[dict[str, NDArray[np.float64]]], float]:
    """Like :func:`render_mitsuba` for several seeds at once (one kernel compilation).

    Returns one component dictionary (float64 images) per seed and the total time.
    """
    comps = ["single_total" if c == "total" else c for c in components]
    for c in comps:
        if c not in REFERENCE_COMPONENTS:
            raise ConfigError(f"unknown component {c!r}; known: {sorted(REFERENCE_COMPONENTS)}")
    if int(spp) < 1:
        raise ConfigError(f"must be >= 1, got {spp}", key="spp")
    t0 = time.perf_counter()
    has_emission = any(getattr(s, "radiance", None) is not None for s in scene.surfaces)
    has_lights = any(np.any(light.intensity > 0) for light in scene.lights)
    session = _Session(scene, spp=spp, variant=variant)
    results = []
    for seed in seeds:
        cache: dict[tuple[Any, ...], NDArray[np.float64]] = {}

        def r(
            depth: int,
            *,
            absorb: bool = False,
            black: bool = False,
            src: str = "lights",
            cache: dict[tuple[Any, ...], NDArray[np.float64]] = cache,
            seed: int = seed,
        ) -> NDArray[np.float64]:
            key = (depth, absorb, black, src)
            if src == "lights" and not has_lights:
                return np.zeros(scene.camera.shape + (scene.n_channels,))
            if key not in cache:
                cache[key] = session.render(
                    depth=depth, seed=seed, absorb=absorb, black=black, src=src
                )
            return cache[key]

        out: dict[str, NDArray[np.float64]] = {}
        need = set(comps)
        if "single_total" in need:
            need |= {"direct", "backscatter", "blur_isc"}
        if "direct" in need:
            out["direct"] = r(2, absorb=True)
            if has_emission:
                out["direct"] = out["direct"] + r(1, absorb=True, src="emission")
        if "backscatter" in need:
            out["backscatter"] = r(2, black=True)
        if "blur_isc" in need:
            out["blur_isc"] = (r(3) - r(3, black=True)) - (r(2) - r(2, black=True))
            if has_emission:
                out["blur_isc"] = out["blur_isc"] + r(2, src="emission") - r(1, src="emission")
        if "single_total" in need:
            out["single_total"] = out["direct"] + out["backscatter"] + out["blur_isc"]
        if "multiple" in need:
            out["multiple"] = r(-1)
            if has_emission:
                out["multiple"] = out["multiple"] + r(-1, src="emission")
        results.append({k: out[k] for k in comps})
    return results, time.perf_counter() - t0


def render_mitsuba(
    scene: Scene,
    *,
    spp: int,
    max_depth: int = 3,
    components: Iterable[str] = ("direct", "backscatter", "blur_isc", "single_total"),
    seed: int = 0,
    variant: str | None = None,
) -> tuple[dict[str, NDArray[np.float32]], float]:
    """Render the model's components of ``scene`` with Mitsuba 3.

    Parameters
    ----------
    scene : Scene
        The uwlab scene (planes, isotropic/spot lights, undistorted square pixels).
    spp : int
        Samples per pixel of every render.
    max_depth : int
        Depth of the single-scattering renders; must be 3 (at most one scattering
        event in the medium plus one reflection); kept for an explicit API.
    components : iterable of str
        Keys of :data:`REFERENCE_COMPONENTS` (``"total"`` is an alias of
        ``"single_total"``).
    seed : int
        Sampler seed (renders of one call share it, see :func:`scene_dict`).
    variant : str, optional
        Mitsuba variant; default the first available of :data:`DEFAULT_VARIANTS`.

    Returns
    -------
    images : dict of str -> (H, W, C) float32
        Mean radiance per pixel [W m^-2 sr^-1], OpenCV axes like uwlab's.
    seconds : float
        Wall-clock time spent in Mitsuba (loading, compiling and rendering).

    Examples
    --------
    >>> imgs, sec = render_mitsuba(scene, spp=64, components=["direct"])  # doctest: +SKIP
    """
    if max_depth != 3:
        raise ConfigError(f"single-scattering renders use max_depth 3, got {max_depth}")
    comps = list(components)
    res, seconds = render_components(
        scene, spp=spp, components=comps, seeds=[seed], variant=variant
    )
    return {
        ("single_total" if k == "total" else k): v.astype(np.float32) for k, v in res[0].items()
    } | {k: res[0]["single_total"].astype(np.float32) for k in comps if k == "total"}, seconds
