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

    def robots(self) -> list[int]:
        """Target robot ids of a node fault."""
        t = self.targets
        return [int(t)] if isinstance(t, int) else [int(x) for x in t]

    def partition(self):
        """The partition's targets as ``swarm.links.cut_links`` takes them: a name or groups."""
        t = self.targets
        if isinstance(t, str):
            return t
        if isinstance(t, (list, tuple)) and len(t) == 1 and isinstance(t[0], str):
            return t[0]
        return [list(g) if isinstance(g, (list, tuple)) else [g] for g in t]


def _get(f, key, default=None):
    return f.get(key, default) if isinstance(f, Mapping) else getattr(f, key, default)


def from_specs(specs) -> list[Fault]:
    """Scenario faults (a scenario's ``FaultSpec`` values or dicts) as ``Fault`` values.

    The scenario format says more than ``Fault`` does, and this is its meaning, shared
    by the in-process engine and the emulator's nemesis: a crash with a duration is a
    restart after that long; ``what = "heal"`` ends every partition in force at that
    time; a pause, partition or link fault without a duration lasts until the next
    heal, else until the last scheduled action.
    """
    specs = sorted(list(specs), key=lambda f: float(_get(f, "at", 0.0)))
    heals = [float(_get(f, "at")) for f in specs if _get(f, "what") == "heal"]
    last = max((float(_get(f, "at")) + float(_get(f, "duration") or 0.0) for f in specs),
               default=0.0)
    out = []
    for f in specs:
        if isinstance(f, Fault):
            out.append(f)
            continue
        what, at, dur = _get(f, "what"), float(_get(f, "at", 0.0)), _get(f, "duration")
        if what == "heal":
            continue
        if what == "crash" and dur is not None:
            what = "restart"
        if what in ("pause", "partition", "link"):
            later = [h for h in heals if h >= at]
            if what == "partition" and later and (dur is None or at + float(dur) > later[0]):
                dur = later[0] - at
            elif dur is None:
                dur = (later[0] if later else last) - at
        targets = _get(f, "targets", ())
        if isinstance(targets, list):
            targets = tuple(tuple(t) if isinstance(t, list) else t for t in targets)
        out.append(Fault(at=at, what=what, targets=targets,
                         duration=None if dur is None else max(0.0, float(dur)),
                         link=dict(_get(f, "link") or {})))
    return out


@dataclass(frozen=True)
class Action:
    """One step of a schedule: ``kind`` is a fault kind, "<kind>-end", or "heal-all"."""

    at: float
    kind: str
    fault: Fault | None = None


def schedule(faults: Iterable) -> list[Action]:
    """Timed actions for a fault list, each fault followed by its end, then heal-all."""
    faults = from_specs(faults)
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
