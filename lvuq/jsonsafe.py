"""The one JSON sanitiser of lvuq: numpy scalars and arrays, paths, NaN/inf.

Used for analysis documents, query records and study specs alike.
"""

from __future__ import annotations

import math
from pathlib import PurePath

import numpy as np

__all__ = ["to_json"]


def to_json(obj):
    """A copy of obj that :func:`json.dumps` writes as strict JSON.

    numpy scalars become Python numbers, arrays and tuples lists, paths
    strings, and NaN / inf become None.

    >>> to_json({"a": np.float64("nan"), "b": (np.int64(2), 1.5), 3: PurePath("m.msh")})
    {'a': None, 'b': [2, 1.5], '3': 'm.msh'}
    """
    if isinstance(obj, dict):
        return {str(k): to_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_json(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, PurePath):
        return str(obj)
    return obj
