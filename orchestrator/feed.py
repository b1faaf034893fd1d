"""What the orchestrator observes, fed to the Rerun recording (``orchestrator.recording``).

The recording must never break a run: any error while recording is reported once and
the recording is switched off. Events logged before the recorder opens (importing
rerun costs ~0.6 s, so it opens while the robots start) are replayed into it.
Iteration t of the recording is the monitor's iteration t (``orchestrator.monitor``): a
complete sync iteration, or an async snapshot. Rerun's batcher writes to the file as the
run goes, so a recording whose orchestrator is killed reads back up to its last batch
(``tests/test_orphans.py``); ``events.jsonl`` (``orchestrator.history``) holds the rest.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

COUNTERS = ("messages_sent", "messages_received", "messages_dropped", "messages_lost")


def winning_bids(n_tasks: int, paths, got) -> np.ndarray:
    """Each assigned task's winning bid as its owner sees it (NaN where unknown)."""
    wb = np.full(n_tasks, np.nan)
    for i, p in enumerate(paths):
        y = got[i][1] if i in got else None      # a crashed robot sent no state
        if y is not None and len(y) <= n_tasks:  # before an arrival a robot knows fewer tasks
            for j in p:
                if j < len(y):
                    wb[j] = y[j]
    return wb


def usable_links(adjacency, down) -> np.ndarray | None:
    """The links usable in both directions (None once every link is up)."""
    if not down:
        return None
    adj = np.array(adjacency, dtype=np.int8)
    for a, b in down:
        adj[a, b] = 0
    return adj & adj.T


class RecordingFeed:
    def __init__(self, say):
        self.say = say                 # where recording errors are reported
        self.recorder = None

    @property
    def on(self) -> bool:
        return self.recorder is not None

    @property
    def url(self) -> str | None:
        """The web viewer's address while the recording is served."""
        return getattr(self.recorder, "url", None)

    def open(self, path: Path, world, run_id: str, *, algorithm: str, serve: bool,
             events: list[dict], known_tasks: int | None = None) -> None:
        try:
            from .recording import Recorder
        except ImportError as exc:
            self.say(f"[run] no recording ({exc})")
            return
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.recorder = Recorder(str(path), world, run_id, algorithm=algorithm, serve=serve,
                                     known_tasks=known_tasks)
            for e in events:
                self.recorder.log_event(e["text"], level=e["level"], wall_time_s=e["t"])
        except Exception as exc:
            self.say(f"[run] recording disabled: {exc}")
            self.recorder = None

    def event(self, text: str, level: str, iteration: int | None, wall_s: float) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.log_event(text, level=level, iteration=iteration, wall_time_s=wall_s)
        except Exception as exc:
            self.say(f"[run] recording: {exc}")
            self.recorder = None

    def iteration(self, t: int, wall_s: float, world, paths, got, latest: dict) -> None:
        if self.recorder is None:
            return
        wb = winning_bids(world.n_tasks, paths, got)
        counters = {}
        for i, f in latest.items():
            c = f.counters()
            counters[i] = {k: c.get(k, 0) for k in COUNTERS}
        try:
            self.recorder.log_iteration(t, wall_s, paths, winning_bids=wb, counters=counters)
        except Exception as exc:
            self.say(f"[run] recording: {exc}")
            self.recorder = None

    def arrival(self, t: int, first: int, count: int, wall_s: float) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.log_arrival(t, first, count, wall_time_s=wall_s)
        except Exception as exc:
            self.say(f"[run] recording: {exc}")
            self.recorder = None

    def robot_status(self, crashed, paused, wall_s: float) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.log_robot_status(crashed, paused, wall_time_s=wall_s)
        except Exception as exc:
            self.say(f"[run] recording: {exc}")
            self.recorder = None

    def links(self, world, state: dict, wall_s: float) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.log_comm(usable_links(world.adjacency, state["down"]), wall_time_s=wall_s)
        except Exception as exc:
            self.say(f"[run] recording: {exc}")

    def close(self) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.close()
        except Exception as exc:
            self.say(f"[run] recording: {exc}")
