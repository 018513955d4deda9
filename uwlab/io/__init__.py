"""Small shared readers for image-like arrays: textures and depth maps."""

from uwlab.io.arrays import read_depth, read_texture

__all__ = ["read_depth", "read_texture"]
