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
experiment ends by healing and checking (Jepsen's discipline).

``FaultState`` is what the schedule has done to the system at a given point: the one
meaning of overlapping faults, which the in-process asynchronous engine and the
emulator's nemesis both consume (neither keeps fault state of its own):

- a directed link is down while *any* partition in force cuts it (reference counts), so
  two overlapping partitions heal link by link only when both have ended;
- a timed link change is in force from its start to *its own* end; the changes in
  force on one link apply in the order they started, over the link's configured spec;
- a robot is paused while any pause in force holds it;
- ``heal-all`` ends every partition and pause still in force.

Its ``link_state()`` is the complete link picture as plain data (what ``ctl/links``
carries); ``swarm.links.LinkTable.apply_state`` turns it into link specs, in the
engine and in every robot process alike.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

from .links import cut_links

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


@dataclass(frozen=True)
class Change:
    """What one action changed, for the adapter that carries it out."""

    crashed: tuple[int, ...] = ()      # robots that stop now (crash, or a restart's start)
    revived: tuple[int, ...] = ()      # robots that come back with fresh state
    paused: tuple[int, ...] = ()       # robots that freeze now
    resumed: tuple[int, ...] = ()      # robots that thaw now
    links: bool = False                # the link state changed


class FaultState:
    """The state a fault schedule puts ``n_robots`` robots and their links in (module doc)."""

    def __init__(self, n_robots: int):
        self.n = int(n_robots)
        self._cuts: collections.Counter = collections.Counter()     # (a, b) -> partitions
        self._pauses: collections.Counter = collections.Counter()   # robot -> pauses
        self._retunes: list[tuple[Fault, str, dict]] = []          # in start order
        self.crashed: set[int] = set()

    @property
    def paused(self) -> set[int]:
        return {r for r, c in self._pauses.items() if c > 0}

    def down(self) -> set[tuple[int, int]]:
        """The directed links (sender, receiver) that are down."""
        return {pair for pair, c in self._cuts.items() if c > 0}

    def link_state(self) -> dict:
        """The complete link picture as plain data: ``{"down": [[a, b], ...], "retune":
        [["A->B", {spec fields}], ...]}`` (changes in force, in start order)."""
        return {"down": sorted([a, b] for a, b in self.down()),
                "retune": [[key, dict(values)] for _, key, values in self._retunes]}

    def apply(self, action: Action) -> Change:
        """Advance by one scheduled action; returns what it changed."""
        f, kind = action.fault, action.kind
        if kind in ("crash", "restart"):
            who = tuple(r for r in f.robots() if r not in self.crashed)
            self.crashed.update(who)
            return Change(crashed=who)
        if kind == "restart-end":
            who = tuple(r for r in f.robots() if r in self.crashed)
            self.crashed.difference_update(who)
            return Change(revived=who)
        if kind in ("pause", "pause-end"):
            before = self.paused
            for r in f.robots():
                self._pauses[r] += 1 if kind == "pause" else -1
            after = self.paused
            return Change(paused=tuple(sorted(after - before)),
                          resumed=tuple(sorted(before - after)))
        if kind in ("partition", "partition-end"):
            before = self.down()
            for pair in cut_links(f.partition(), self.n):
                self._cuts[pair] += 1 if kind == "partition" else -1
            return Change(links=self.down() != before)
        if kind == "link":
            self._retunes.extend((f, str(key), dict(f.link)) for key in f.targets)
            return Change(links=bool(f.targets))
        if kind == "link-end":
            before = len(self._retunes)
            self._retunes = [r for r in self._retunes if r[0] is not f]
            return Change(links=len(self._retunes) != before)
        if kind == "heal-all":
            resumed = tuple(sorted(self.paused))
            had_cuts = bool(self.down())
            self._pauses.clear()
            self._cuts.clear()
            return Change(resumed=resumed, links=had_cuts)
        raise ValueError(f"unknown fault action {kind!r}")
