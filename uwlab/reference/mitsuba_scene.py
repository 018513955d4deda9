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

from uwlab.errors import ConfigError
from uwlab.reference.mitsuba_dict import DEFAULT_VARIANTS, load_mitsuba, phase_dict, scene_dict
from uwlab.scene.scene import Scene

__all__ = [
    "DEFAULT_VARIANTS",
    "REFERENCE_COMPONENTS",
    "phase_dict",
    "render_components",
    "render_mitsuba",
    "scene_dict",
]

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


class _Session:
    """One loaded Mitsuba scene per channel chunk; configurations switch parameters.

    Switching the medium albedo, reflectances and source intensities through
    ``mi.traverse`` keeps the JIT kernels (one per ``max_depth``), which is much
    cheaper than loading a new scene per configuration.
    """

    def __init__(self, scene: Scene, *, spp: int, variant: str | None) -> None:
        self.mi = mi = load_mitsuba(variant)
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
