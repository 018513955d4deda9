"""The image-formation model: the four single-scattering components and the affine operator."""

from uwlab.model.operator import AffineOperator, build_operator
from uwlab.model.render import COMPONENTS, render

__all__ = ["COMPONENTS", "AffineOperator", "build_operator", "render"]
