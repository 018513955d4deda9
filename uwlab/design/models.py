"""Which image-formation model the design tools evaluate, and a render that says so.

The design tools (visibility range, light placement) call the model's public
:func:`uwlab.model.render`. Today that is the paper's single-scattering model. Issue 10
adds a multiple-scattering term selected by an ``orders`` option; :func:`render_scene`
passes ``orders`` through whenever the installed model accepts it, so the tools use the
new term as soon as it lands, and every result records the model it came from
(:func:`model_info`).
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.errors import InputError
from uwlab.model import COMPONENTS, render
from uwlab.scene import Scene

#: model orders a caller may ask for: the paper's single scattering, or all orders
ORDERS = ("single", "multiple")


def supports_orders() -> bool:
    """True when the installed model's ``render`` takes an ``orders`` option (issue 10)."""
    return "orders" in inspect.signature(render).parameters


def check_orders(orders: str | None) -> str:
    """The model order to use: ``None`` is the best one available; errors are one line."""
    if orders is None:
        return "multiple" if supports_orders() else "single"
    if orders not in ORDERS:
        raise InputError(f"`orders` must be one of {', '.join(ORDERS)}, got {orders!r}")
    if orders == "multiple" and not supports_orders():
        raise InputError(
            "`orders='multiple'`: this uwlab's model has single scattering only "
            "(the multiple-scattering term of issue 10 is not installed)"
        )
    return orders


def model_info(orders: str) -> dict[str, Any]:
    """A description of the model, for the JSON and the reports."""
    name = {
        "single": "single scattering (Stephan & Beyerer 2014, model.md)",
        "multiple": "single scattering plus the multiple-scattering term (issue 10)",
    }[orders]
    return {"orders": orders, "name": name, "components": list(COMPONENTS)}


def render_scene(
    scene: Scene,
    *,
    orders: str = "single",
    components: Iterable[str] | None = None,
) -> dict[str, NDArray[np.float32]]:
    """:func:`uwlab.model.render` of ``scene`` with the chosen model order.

    Parameters
    ----------
    scene : Scene
    orders : {"single", "multiple"}
        Passed to the renderer as ``orders=`` when it accepts the option; "multiple"
        without that support is an :class:`~uwlab.errors.InputError`.
    components : iterable of str, optional
        Subset of :data:`uwlab.model.COMPONENTS` (default all; the renderer adds the new
        multiple-scattering component itself when ``orders="multiple"``).

    Returns
    -------
    dict of str -> (H, W, C) float32
        The components and ``total`` [W m^-2 sr^-1].
    """
    orders = check_orders(orders)
    kwargs: dict[str, Any] = {}
    if components is not None:
        kwargs["components"] = list(components)
    if supports_orders():
        kwargs["orders"] = orders
    return render(scene, **kwargs)


#: the single-scattering components whose albedo dependence is known: all but
#: backscatter are linear in the albedo (Gamma), backscatter does not depend on it
KNOWN_COMPONENTS = frozenset(COMPONENTS)


def dark_scene(scene: Scene) -> Scene:
    """``scene`` with every reflecting surface's albedo set to 0 (emission kept).

    By the affine form L = Gamma rho + b, a render of the dark scene is b: the part of
    any component that does not depend on the albedo (for a model term, such as the
    multiple-scattering one of issue 10, that mixes both).
    """
    surfaces = []
    for s in scene.surfaces:
        albedo = getattr(s, "albedo", None)
        if albedo is not None:
            s = dataclasses.replace(s, albedo=np.zeros_like(np.asarray(albedo, dtype=float)))  # type: ignore[type-var]
        surfaces.append(s)
    return Scene(scene.rig, scene.water, surfaces)


def split_affine(
    scene: Scene, result: dict[str, NDArray[np.float32]], *, orders: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(albedo-carrying S, albedo-independent B) of a render ``result`` of ``scene``.

    S + B = total. Backscatter is B and the other single-scattering components are S;
    any further component (the multiple-scattering term) is split by a second render of
    :func:`dark_scene`, which is only made when such a component is present.
    """
    total = np.asarray(result["total"], dtype=np.float64)
    back = np.asarray(result.get("backscatter", 0.0 * total), dtype=np.float64)
    extra = [k for k in result if k != "total" and k not in KNOWN_COMPONENTS]
    if extra:
        dark = render_scene(dark_scene(scene), orders=orders, components=extra)
        for key in extra:
            back = back + np.asarray(dark[key], dtype=np.float64)
    return total - back, back
