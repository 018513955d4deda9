"""File input and output shared by every layer: the one atomic writer, the one JSON sanitiser,
the one reader of depth maps and textures, and the TOML reader/writer with its validating
table reader."""

from uwlab.io.arrays import read_depth, read_texture
from uwlab.io.atomic import atomic_path, save_npy_atomic, write_atomic, write_text_atomic
from uwlab.io.toml import dumps_toml, read_toml, write_toml

__all__ = [
    "atomic_path",
    "dumps_toml",
    "read_depth",
    "read_texture",
    "read_toml",
    "save_npy_atomic",
    "write_atomic",
    "write_text_atomic",
    "write_toml",
]
