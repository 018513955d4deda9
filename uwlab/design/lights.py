"""Light placement: a bounded search of positions, aims, beam widths and powers.

Every light of the rig is described by seven numbers in the search (each mapped to
[0, 1] between its bounds): position x, y, z [m]; aim yaw and pitch [deg] (the axis is
(tan yaw, tan pitch, 1), normalised); beam width [deg] (a spot's cutoff, its beam
scaling with it; a cosine lobe's half-power angle; fixed for isotropic and tabulated
profiles); and a power share. The radiant power of light k is P_k = I_k * Omega_k with
Omega_k = 2 pi int rel(theta) sin(theta) dtheta (:func:`radiant_power`); the shares
split the power budget (default: the starting rig's total), so narrowing a beam at
fixed power raises its on-axis intensity. The channel ratios of each light are kept.

The objective (:mod:`uwlab.design.objectives`) is evaluated with the fast model on a
reduced camera: direct light and backscatter are rendered for each candidate; the blur
and illumination scatter are rendered once with the full model on the starting rig and
scaled in proportion to the local direct light (their ratio to it per pixel, the median
ratio where the starting rig left the surface unlit); with the multiple-scattering
model, its albedo-independent part scales with the single backscatter in the same way.
The search is scipy's bounded Powell method from the best of a few seeded random starts
and the starting rig. The result is re-evaluated with the full model; if the full model
rates it below the starting rig, the starting lights are kept and a note says so.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from uwlab.design.models import check_orders, model_info, render_scene, split_affine
from uwlab.design.objectives import USABLE_FRACTION, Signals, evaluate, signals_from
from uwlab.errors import InputError
from uwlab.scene import (
    Camera,
    CosinePowerProfile,
    Light,
    Profile,
    Rig,
    Scene,
    SpotProfile,
    SurfaceHit,
)

#: default bounds: position box [m], aim angle from +z [deg], beam width [deg]
DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "x": (-0.6, 0.6),
    "y": (-0.6, 0.6),
    "z": (-0.2, 0.05),
    "aim_deg": (-45.0, 45.0),
    "beam_deg": (5.0, 80.0),
    "share": (0.05, 1.0),
}
PARAMS = ("x", "y", "z", "yaw", "pitch", "beam", "share")

Progress = Callable[[int, float], None]


def radiant_power(light: Light) -> NDArray[np.float64]:
    """Radiant power [W] per channel: I0 * 2 pi int_0^pi rel(theta) sin(theta) dtheta."""
    theta = np.linspace(0.0, np.pi, 4001)
    rel = light.profile.relative(np.cos(theta))
    omega = 2 * np.pi * np.trapezoid(rel * np.sin(theta), theta)
    return light.intensity * omega


def _beam_of(profile: Profile) -> float | None:
    if isinstance(profile, SpotProfile):
        return float(np.degrees(profile.cutoff))
    if isinstance(profile, CosinePowerProfile) and profile.exponent > 0:
        return float(np.degrees(np.arccos(0.5 ** (1.0 / profile.exponent))))
    return None


def _with_beam(profile: Profile, beam_deg: float) -> Profile:
    if isinstance(profile, SpotProfile):
        ratio = profile.beam / profile.cutoff
        cut = np.radians(min(beam_deg, 180.0))
        return SpotProfile(cut * ratio, cut)
    if isinstance(profile, CosinePowerProfile) and profile.exponent > 0:
        return CosinePowerProfile(float(np.log(0.5) / np.log(np.cos(np.radians(beam_deg)))))
    return profile


def parse_bounds(text: str | None) -> dict[str, tuple[float, float]]:
    """``"x=-0.5:0.5,z=-0.1:0,aim_deg=-30:30"`` over :data:`DEFAULT_BOUNDS`."""
    out = dict(DEFAULT_BOUNDS)
    if not text:
        return out
    for item in text.split(","):
        key, sep, rng = item.partition("=")
        key = key.strip()
        if not sep or key not in DEFAULT_BOUNDS:
            raise InputError(
                f"--bounds: expected KEY=LO:HI with KEY in {', '.join(DEFAULT_BOUNDS)}, "
                f"got {item!r}"
            )
        try:
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise InputError(f"--bounds: {key}: expected LO:HI, got {rng!r}") from None
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
            raise InputError(f"--bounds: {key}: need LO <= HI, got {rng!r}")
        out[key] = (lo, hi)
    if out["beam_deg"][0] <= 0 or out["beam_deg"][1] >= 90:
        raise InputError("--bounds: beam_deg must lie within (0, 90) deg")
    if out["share"][0] <= 0:
        raise InputError("--bounds: share must be > 0")
    if max(abs(v) for v in out["aim_deg"]) >= 89:
        raise InputError("--bounds: aim_deg must lie within (-89, 89) deg")
    return out


@dataclass
class Placement:
    """Maps the search vector (7 per light, in [0, 1]) to lights and back."""

    lights: list[Light]
    bounds: dict[str, tuple[float, float]]
    power_w: float
    vary: frozenset[str] = frozenset(("position", "direction", "beam", "power"))

    def __post_init__(self) -> None:
        if not self.lights:
            raise InputError("the rig has no lights to place")
        if not self.power_w > 0:
            raise InputError(f"the power budget must be > 0 W, got {self.power_w}")
        self.ratios = [
            light.intensity / max(float(np.mean(light.intensity)), 1e-300)
            for light in self.lights
        ]  # fmt: skip

    def _b(self, name: str) -> tuple[float, float]:
        key = {"yaw": "aim_deg", "pitch": "aim_deg", "beam": "beam_deg"}.get(name, name)
        return self.bounds[key]

    def fixed(self, name: str) -> bool:
        if name in ("position", "direction", "beam", "power"):
            return name not in self.vary
        group = {"x": "position", "y": "position", "z": "position", "yaw": "direction",
                 "pitch": "direction", "beam": "beam", "share": "power"}[name]  # fmt: skip
        return group not in self.vary

    def physical(self, light: Light, share: float) -> dict[str, float]:
        d = light.direction
        beam = _beam_of(light.profile)
        return {
            "x": float(light.position[0]),
            "y": float(light.position[1]),
            "z": float(light.position[2]),
            "yaw": float(np.degrees(np.arctan2(d[0], d[2]))),
            "pitch": float(np.degrees(np.arctan2(d[1], d[2]))),
            "beam": np.nan if beam is None else beam,
            "share": share,
        }

    def start(self) -> tuple[NDArray[np.float64], list[dict[str, float]]]:
        """Search vector of the starting rig (clipped into the bounds) and its values."""
        powers = [float(np.mean(radiant_power(li))) for li in self.lights]
        total = sum(powers) or 1.0
        top = max(powers) / total if total else 1.0
        vals = [self.physical(li, p / total) for li, p in zip(self.lights, powers, strict=True)]
        x = []
        for v in vals:
            for name in PARAMS:
                lo, hi = self._b(name)
                val = v[name] / top if name == "share" else v[name]
                x.append(0.5 if not np.isfinite(val) or hi == lo else (val - lo) / (hi - lo))
        return np.clip(np.array(x), 0.0, 1.0), vals

    def to_lights(self, x: NDArray[np.float64], base: NDArray[np.float64]) -> list[Light]:
        """Lights of search vector ``x``; parameters held fixed come from ``base``."""
        x = np.where([self.fixed(n) for n in PARAMS] * len(self.lights), base, x)
        shares = []
        geo = []
        for k, light in enumerate(self.lights):
            v = {}
            for j, name in enumerate(PARAMS):
                lo, hi = self._b(name)
                v[name] = lo + (hi - lo) * float(x[7 * k + j])
            if self.fixed("position"):
                pos = light.position
            else:
                pos = np.array([v["x"], v["y"], v["z"]])
            if self.fixed("direction"):
                axis = light.direction
            else:
                axis = np.array([np.tan(np.radians(v["yaw"])), np.tan(np.radians(v["pitch"])), 1])
            prof = light.profile if self.fixed("beam") else _with_beam(light.profile, v["beam"])
            geo.append((pos, axis, prof))
            shares.append(v["share"])
        s = np.array(shares) / np.sum(shares)
        out = []
        for k, (light, (pos, axis, prof)) in enumerate(zip(self.lights, geo, strict=True)):
            unit = Light(pos, axis, self.ratios[k], prof, light.name)
            omega = float(np.mean(radiant_power(unit)))
            out.append(Light(pos, axis, self.ratios[k] * self.power_w * s[k] / omega, prof,
                             light.name))  # fmt: skip
        return out


def scaled_camera(camera: Camera, width: int) -> Camera:
    """``camera`` resampled to ``width`` pixels across (same field of view)."""
    s = width / camera.width
    h = max(1, int(round(camera.height * s)))
    return Camera(int(width), h, camera.fx * s, camera.fy * s, (camera.cx + 0.5) * s - 0.5,
                  (camera.cy + 0.5) * s - 0.5, camera.dist)  # fmt: skip


def surface_hits(scene: Scene) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """(H, W) pixels that see a reflecting surface and their albedo (H, W, C)."""
    cam = scene.camera
    h, w = cam.shape
    rays = cam.rays().reshape(-1, 3)
    hit = SurfaceHit.empty(rays.shape[0], scene.n_channels)
    for s in scene.surfaces:
        hit.merge_nearest(s.intersect(rays, scene.n_channels))
    valid = np.isfinite(hit.t) & (hit.albedo.sum(axis=1) > 0)
    return valid.reshape(h, w), hit.albedo.reshape(h, w, -1)


@dataclass
class Evaluation:
    objective: float
    components: dict[str, NDArray[np.float32]]


def full_evaluation(scene: Scene, objective: str, orders: str, floor: float = 0.0) -> Evaluation:
    """The objective with the full model (all components) on ``scene``'s camera;
    ``floor``: usable-signal floor without a sensor model (:class:`Signals`)."""
    comps = render_scene(scene, orders=orders)
    valid, albedo = surface_hits(scene)
    if not np.any(valid):
        raise InputError("no pixel of the view sees a reflecting surface")
    signal, back = split_affine(scene, comps, orders=orders)
    sig = signals_from(comps, albedo, valid, signal, back)
    sig.floor = floor
    return Evaluation(evaluate(objective, sig, scene.rig.sensor), comps)


def _ratio(
    part: NDArray[np.float64], direct: NDArray[np.float64], valid: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """part / direct per pixel and channel where the direct light is more than 1e-3 of
    its mean; elsewhere the median of those ratios."""
    lit = (direct > 1e-3 * max(float(direct[valid].mean()), 1e-300)) & valid[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(lit, part / direct, np.nan)
    fill = float(np.nanmedian(r)) if np.any(lit) else 0.0
    out: NDArray[np.float64] = np.where(lit, r, fill)
    return out


@dataclass
class LightResult:
    rig: Rig
    objective: str
    before: float
    after: float
    before_fast: float
    after_fast: float
    evaluations: int
    start: list[dict[str, float]]
    best: list[dict[str, float]]
    power_w: float
    model: dict[str, Any]
    images: dict[str, Evaluation] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def optimize_lights(
    scene: Scene,
    *,
    objective: str = "contrast",
    bounds: dict[str, tuple[float, float]] | None = None,
    power_w: float | None = None,
    vary: frozenset[str] | None = None,
    search_width: int = 48,
    image_width: int | None = None,
    max_evals: int = 300,
    starts: int = 8,
    orders: str | None = None,
    rng: int | np.random.Generator | None = 0,
    progress: Progress | None = None,
) -> LightResult:
    """Search the lights of ``scene``'s rig for the best ``objective`` over its view.

    Parameters
    ----------
    scene : Scene
        Rig (camera, sensor, lights), water and the surfaces at the working distance.
    objective : {"contrast", "snr", "uniformity", "restorability"}
    bounds : dict, optional
        :data:`DEFAULT_BOUNDS` keys -> (lo, hi); see :func:`parse_bounds`.
    power_w : float, optional
        Total radiant power budget [W] (channel mean); default the rig's.
    vary : set of {"position", "direction", "beam", "power"}, optional
        What the search may change (default all).
    search_width, image_width : int
        Width [px] of the camera for the search and for the before/after evaluation
        (default the rig's width, at most 160).
    max_evals : int
        Budget of fast-model evaluations of the local search.
    starts : int
        Seeded random starts tried before the local search.
    orders : {"single", "multiple"} or None
        Model order of the full evaluation; None (default): the scene's, else the rig's
        ``[model] orders``, else the best available ("multiple"), as
        :func:`uwlab.model.render` and ``uwlab simulate`` resolve it.
    rng : seed or Generator
    progress : callable(evaluations, best objective), optional

    Returns
    -------
    LightResult
        The new rig, the objective before and after with the full model (and with the
        fast model), and the full renders of both rigs in ``images``.
    """
    if orders is None:  # the scene's, else the rig's [model] orders (issue 10), else the best
        orders = getattr(scene, "orders", None) or getattr(scene.rig, "orders", None)
    orders = check_orders(orders)
    if objective not in ("contrast", "snr", "uniformity", "restorability"):
        raise InputError(f"unknown objective {objective!r}")
    if objective in ("snr", "restorability") and scene.rig.sensor is None:
        raise InputError(f"objective {objective!r} needs the rig's [sensor]")
    if not scene.surfaces:
        raise InputError("the scene has no surface at the working distance")
    if max_evals < 1 or starts < 0 or search_width < 4:
        raise InputError("max_evals >= 1, starts >= 0 and search_width >= 4 are required")
    rig = scene.rig
    budget = (
        float(sum(np.mean(radiant_power(li)) for li in rig.lights)) if power_w is None else power_w
    )
    place = Placement(list(rig.lights), bounds or dict(DEFAULT_BOUNDS), budget,
                      vary if vary is not None else Placement.vary)  # fmt: skip
    x0, start_vals = place.start()
    small = Scene(Rig(scaled_camera(rig.camera, search_width), rig.lights, rig.sensor),
                  scene.water, scene.surfaces)  # fmt: skip
    valid, albedo = surface_hits(small)
    if not np.any(valid):
        raise InputError("no pixel of the view sees a reflecting surface")
    ref = render_scene(small, orders=orders)
    direct0 = np.asarray(ref["direct"], dtype=np.float64)
    signal_ref, back_ref = split_affine(small, ref, orders=orders)
    # albedo-carrying light beyond the direct (blur, illumination scatter, higher orders)
    extra = signal_ref - direct0
    # albedo-independent light beyond single-scattering backscatter (higher orders)
    back_extra = back_ref - np.asarray(ref["backscatter"], dtype=np.float64)
    isc0 = np.asarray(ref.get("illumination_scatter", 0 * ref["direct"]), dtype=np.float64)
    # spread light (blur, illumination scatter) in proportion to the local direct light,
    # its ratio to it measured on the starting rig (median ratio where that was unlit)
    kappa = _ratio(extra, direct0, valid)
    kappa_isc = _ratio(isc0, direct0, valid)
    bs0 = np.asarray(ref["backscatter"], dtype=np.float64)
    lam = _ratio(back_extra, bs0, valid) if np.any(back_extra) else 0.0 * bs0
    signal0 = signal_ref[valid]
    floor = USABLE_FRACTION * float(signal0.mean())
    sensor = rig.sensor
    count: dict[str, int] = {"n": 0}
    best_seen = [-np.inf]

    free = np.array([not place.fixed(n) for n in PARAMS] * len(place.lights))
    if not np.any(free):
        raise InputError("nothing to vary")

    def full_x(xf: NDArray[np.float64]) -> NDArray[np.float64]:
        x = x0.copy()
        x[free] = np.clip(xf, 0.0, 1.0)
        return x

    def fast(xf: NDArray[np.float64]) -> float:
        lights = place.to_lights(full_x(xf), x0)
        try:
            sc = Scene(Rig(small.camera, lights, sensor), scene.water, scene.surfaces)
        except InputError:
            return np.inf  # a light on a surface
        r = render_scene(sc, orders="single", components=["direct", "backscatter"])
        d = np.asarray(r["direct"], dtype=np.float64)
        sig = Signals(
            (d * (1.0 + kappa))[valid],
            (d * (1.0 + kappa_isc))[valid],
            (np.asarray(r["backscatter"], dtype=np.float64) * (1.0 + lam))[valid],
            albedo[valid],
            floor,
        )
        val = evaluate(objective, sig, sensor)  # fmt: skip
        count["n"] += 1
        best_seen[0] = max(best_seen[0], val)
        if progress is not None:
            progress(count["n"], best_seen[0])
        return -val

    gen = np.random.default_rng(rng)
    f0 = fast(x0[free])
    best_x, best_f = x0[free], f0
    for _ in range(starts):
        cand = gen.uniform(0, 1, int(free.sum()))
        fc = fast(cand)
        if fc < best_f:
            best_x, best_f = cand, fc
    res = minimize(fast, best_x, method="Powell", bounds=[(0.0, 1.0)] * int(free.sum()),
                   options={"maxfev": int(max_evals), "xtol": 1e-3, "ftol": 1e-4})  # fmt: skip
    xb = np.clip(res.x, 0, 1) if res.fun < best_f else best_x
    fb = min(float(res.fun), best_f)
    new_lights = place.to_lights(full_x(xb), x0)
    new_rig = dataclasses.replace(rig, lights=new_lights)
    width = image_width or min(rig.camera.width, 160)
    cam = scaled_camera(rig.camera, width)
    ev0 = full_evaluation(Scene(Rig(cam, rig.lights, sensor), scene.water, scene.surfaces),
                          objective, orders, floor)  # fmt: skip
    ev1 = full_evaluation(Scene(Rig(cam, new_lights, sensor), scene.water, scene.surfaces),
                          objective, orders, floor)  # fmt: skip
    notes = []
    if ev1.objective < ev0.objective:
        # the fast model misjudged the candidate: never hand back a worse rig
        notes.append(
            f"the full model rates the searched lights lower ({ev1.objective:.5g}) than the "
            f"starting ones ({ev0.objective:.5g}): kept the starting lights"
        )
        new_lights, new_rig, ev1, fb = list(rig.lights), rig, ev0, f0
    best_vals = []
    total_p = sum(float(np.mean(radiant_power(li))) for li in new_lights)
    for li in new_lights:
        best_vals.append(place.physical(li, float(np.mean(radiant_power(li))) / total_p))
    return LightResult(
        rig=new_rig, objective=objective, before=ev0.objective, after=ev1.objective,
        before_fast=-f0, after_fast=-fb, evaluations=count["n"], start=start_vals,
        best=best_vals, power_w=budget, model=model_info(orders),
        images={"before": ev0, "after": ev1}, notes=notes,
    )  # fmt: skip
