"""The operator a batch worker keeps between images (ADR 0056).

A survey's frames share the rig and the water, and often the depth layout; the operator
depends on nothing else, so a worker builds it once per layout (:class:`OperatorCache`,
keyed by :func:`operator_key`).
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwlab.restore.outputs import file_digest

__all__ = ["OperatorCache", "operator_key"]


class OperatorCache:
    """The last ``size`` operators a worker built, by :func:`operator_key`.

    A survey's frames share the rig and the water, and often the depth layout (a nav
    altitude held constant, a board at a fixed pose): the operator, its near-field taps
    and Gamma 1 are then built once per worker, not once per image (issue 12). The key
    holds everything the operator depends on; the sensor (exposure, gain) is not part of
    the operator. ``size = 0`` disables it. An operator at 1280x800 holds ~0.5 GB.
    """

    def __init__(self, size: int = 1):
        self.size = size
        self._ops: dict[str, Any] = {}

    def get(self, key: str | None) -> Any:
        return None if key is None else self._ops.get(key)

    def put(self, key: str | None, op: Any) -> None:
        if key is None or self.size <= 0:
            return
        self._ops.pop(key, None)
        self._ops[key] = op
        while len(self._ops) > self.size:
            self._ops.pop(next(iter(self._ops)))

    def clear(self) -> None:
        self._ops.clear()


def operator_key(
    factory: Any, rig_file: str, water_file: str, depth: NDArray[np.float64]
) -> str | None:
    """What the operator of an image depends on: the factory, the rig and water files
    (camera, lights, orders, water and phase) and the depth map; None: do not cache."""
    spec = factory
    if spec is not None and not isinstance(spec, str):
        spec = f"{getattr(spec, '__module__', '')}.{getattr(spec, '__qualname__', '')}:{id(spec)}"
    rig, water = file_digest(rig_file), file_digest(water_file)
    if rig is None or water is None:
        return None
    h = hashlib.sha256(f"{spec}|{rig}|{water}|{depth.shape}|{depth.dtype}".encode())
    h.update(np.ascontiguousarray(depth).tobytes())
    return h.hexdigest()
