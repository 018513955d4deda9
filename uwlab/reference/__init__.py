"""Independent reference renderer (Mitsuba 3, optional extra ``reference``) and validation.

Mitsuba is imported only when a render is requested.
"""

from uwlab.reference.mitsuba_scene import (
    REFERENCE_COMPONENTS,
    render_components,
    render_mitsuba,
    scene_dict,
)

__all__ = ["REFERENCE_COMPONENTS", "render_components", "render_mitsuba", "scene_dict"]
