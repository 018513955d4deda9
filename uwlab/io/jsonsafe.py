"""The one JSON sanitiser: turn numpy scalars, arrays, paths and tuples into JSON values.

Non-finite floats become ``None`` (``null``): ``json.dumps`` would otherwise write
``NaN``/``Infinity``, which is not JSON and which other tools reading our sidecars reject.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["dumps", "is_jsonable", "to_jsonable"]


def to_jsonable(obj: Any) -> Any:
    """A copy of ``obj`` made only of dict, list, str, int, float (finite), bool and None."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str | int | bool):
        return obj
    return str(obj)


def is_jsonable(value: Any) -> bool:
    """True when ``json.dumps`` accepts ``value`` as it is (strict: no NaN or Infinity)."""
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        return False
    return True


def dumps(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`to_jsonable` (strict JSON)."""
    return json.dumps(to_jsonable(obj), allow_nan=False, **kwargs)
