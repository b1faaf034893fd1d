"""Files that several processes share: atomic writes (a reader sees the old file or the
new one, never half of one) and one writer per folder (``folder_lock``).

The data goes to a temporary file beside the target (same file system) that then
replaces it (``os.replace``); the temporary name carries the process id, so processes
writing the same target do not share one. The target's folder is created if missing.
"""

from __future__ import annotations

import contextlib
import fcntl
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


class FolderBusy(Exception):
    """Another process holds the folder's lock (``holder``: its pid, as it wrote it)."""

    def __init__(self, folder: Path, holder: str):
        super().__init__(f"{folder}: in use by another process (pid {holder})")
        self.folder, self.holder = folder, holder


@contextlib.contextmanager
def folder_lock(folder: str | Path):
    """Hold an exclusive lock on ``folder/.lock`` for one writer at a time, with the
    holder's pid in it; raises ``FolderBusy`` at once if another process holds it. The
    kernel drops the lock when the holder dies, however it dies."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "a+") as lock:
        try:
            fcntl.flock(lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.seek(0)
            raise FolderBusy(folder, lock.read().strip() or "?") from None
        lock.seek(0)
        lock.truncate()
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        yield folder
