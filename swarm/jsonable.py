"""Plain JSON for results: NumPy scalars and arrays, and paths, as JSON values."""

from __future__ import annotations

import math
from pathlib import PurePath

import numpy as np


def json_default(o):
    """``json.dumps(..., default=json_default)``: what the standard encoder refuses."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, PurePath):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def strict(obj):
    """``obj`` with every NaN or infinite float as None: what other programs read as JSON
    (``json.dumps`` would write the non-standard ``NaN``/``Infinity``)."""
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict(obj.tolist())
    if isinstance(obj, (float, np.floating)) and not math.isfinite(obj):
        return None
    return obj
