"""Plain JSON for results: NumPy scalars and arrays, and paths, as JSON values."""

from __future__ import annotations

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
