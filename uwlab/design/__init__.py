"""Design tools: visibility range of a target and light placement, on the model.

Layer: cli -> design -> model -> scene | optics | sensor | io (like capture, calibrate and
restore, design imports none of them).
"""

from uwlab.design.models import ORDERS, check_orders, model_info, render_scene, supports_orders
from uwlab.design.visibility import (
    CONTRAST_THRESHOLD,
    SNR_THRESHOLD,
    Target,
    Visibility,
    blur_mtf,
    default_distances,
    visibility,
    visibility_range,
)
from uwlab.design.waters import posterior_bracket

__all__ = [
    "CONTRAST_THRESHOLD",
    "ORDERS",
    "SNR_THRESHOLD",
    "Target",
    "Visibility",
    "blur_mtf",
    "check_orders",
    "default_distances",
    "model_info",
    "posterior_bracket",
    "render_scene",
    "supports_orders",
    "visibility",
    "visibility_range",
]
