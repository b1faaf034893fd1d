"""Faults as data: a schedule of node and link faults, expanded into timed actions.

A fault is ``{"at": seconds, "what": ..., "targets": ..., "duration": seconds | None}``:

    crash       robots stop for good (SIGKILL in the emulator)
    pause       robots freeze for ``duration`` (SIGSTOP / SIGCONT)
    restart     robots crash and come back with fresh state after ``duration`` (default 0)
    partition   the links between groups are cut for ``duration`` ("halves", "bridge",
                "isolate:<id>" or a list of groups; see ``swarm.links.cut_links``)
    link        the link spec of some directed links changes for ``duration``
                (``targets``: link keys like "3->5", ``link``: {"drop": 0.5, ...})

``schedule`` turns a list of faults into (time, action) pairs, ordered, each fault
followed by its heal, and always ends with a ``heal-all`` after the last fault: every
experiment ends by healing and checking (Jepsen's discipline). The in-process
asynchronous engine and the emulator's nemesis both play the same schedule.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

FAULT_KINDS = ("crash", "pause", "restart", "partition", "link")


@dataclass(frozen=True)
class Fault:
    at: float
    what: str
    targets: Any = ()
    duration: float | None = None
    link: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.what not in FAULT_KINDS:
            raise ValueError(f"fault 'what': expected one of {FAULT_KINDS}, got {self.what!r}")
        if not (isinstance(self.at, (int, float)) and self.at >= 0):
            raise ValueError(f"fault 'at': expected seconds >= 0, got {self.at!r}")
        if self.duration is not None and not self.duration >= 0:
            raise ValueError(f"fault 'duration': expected seconds >= 0, got {self.duration!r}")
        if self.what in ("pause", "partition", "link") and self.duration is None:
            raise ValueError(f"fault {self.what!r} needs a duration (every fault is healed)")

    @classmethod
    def from_obj(cls, f) -> "Fault":
        """From a dict or any object with at/what/targets/duration (e.g. a scenario's FaultSpec)."""
        get = f.get if isinstance(f, Mapping) else (lambda k, d=None: getattr(f, k, d))
        targets = get("targets", ())
        if isinstance(targets, list):
            targets = tuple(tuple(t) if isinstance(t, list) else t for t in targets)
        return cls(at=float(get("at", 0.0)), what=str(get("what")), targets=targets,
                   duration=None if get("duration") is None else float(get("duration")),
                   link=dict(get("link") or {}))

    def robots(self) -> list[int]:
        """Target robot ids of a node fault."""
        t = self.targets
        return [int(t)] if isinstance(t, int) else [int(x) for x in t]


@dataclass(frozen=True)
class Action:
    """One step of a schedule: ``kind`` is a fault kind, "<kind>-end", or "heal-all"."""

    at: float
    kind: str
    fault: Fault | None = None


def schedule(faults: Iterable) -> list[Action]:
    """Timed actions for a fault list, each fault followed by its end, then heal-all."""
    faults = [f if isinstance(f, Fault) else Fault.from_obj(f) for f in faults]
    actions = []
    for f in faults:
        actions.append(Action(f.at, f.what, f))
        if f.what == "restart":
            actions.append(Action(f.at + (f.duration or 0.0), "restart-end", f))
        elif f.what != "crash":
            actions.append(Action(f.at + f.duration, f"{f.what}-end", f))
    if actions:
        actions.append(Action(max(a.at for a in actions), "heal-all"))
    order = {"heal-all": 2}
    return sorted(actions, key=lambda a: (a.at, order.get(a.kind, 0 if a.kind.endswith("-end") else 1)))


def last_fault_time(faults: Iterable) -> float:
    acts = schedule(faults)
    return acts[-1].at if acts else 0.0
