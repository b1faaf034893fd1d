"""Atomic file writes: a reader sees the old file or the new one, never half of one.

The data goes to a temporary file beside the target (same file system) that then
replaces it (``os.replace``); the temporary name carries the process id, so processes
writing the same target do not share one. The target's folder is created if missing.
"""

from __future__ import annotations

import json
import os
from pathlib import Path


def write_atomic(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data, encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_json_atomic(path: str | Path, obj, **dumps) -> None:
    """``json.dumps(obj, **dumps)`` and a newline, written to ``path`` atomically."""
    write_atomic(path, json.dumps(obj, **dumps) + "\n")
