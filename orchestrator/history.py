"""``events.jsonl``: what the orchestrator saw, appended to the run folder as it happens.

results.json is written whole at the end of a run (atomically); a run whose orchestrator
is killed with SIGKILL never gets there. This file is its history up to the moment it
died: one JSON object a line, ``{"kind": "event", "wall", "t", "level", "text",
"iteration"}`` for every event and ``{"kind": "iteration", "wall", "t", "iteration",
"paths"}`` for every
iteration the monitor observed (a complete sync iteration or an async snapshot). Each
line reaches the operating system when it is written, so a killed process loses none.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from swarm.jsonable import json_default


class History:
    def __init__(self, path: Path):
        self.path = Path(path)
        self._fh = None

    def open(self, earlier_events=()) -> None:
        """Start the file (a run owns its folder: an older file there is replaced) with
        the events logged before it opened."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "w", buffering=1, encoding="utf-8")
        for e in earlier_events:
            self.write("event", **e)

    def write(self, kind: str, **fields) -> None:
        if self._fh is None:
            return
        try:
            line = {"kind": kind, "wall": round(time.time(), 3), **fields}
            self._fh.write(json.dumps(line, default=json_default) + "\n")
        except (OSError, ValueError):     # a full disk must not end the run
            pass

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_history(path: str | Path) -> list[dict]:
    """The lines of an ``events.jsonl`` (a last line cut off by a kill is skipped)."""
    out = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out
