"""Tasks that arrive during a run: what an arrival schedule means, in one place.

An arrival is ``{"at": K, "tasks": [[x, y], ...]}`` (or ``"count": N`` tasks drawn
uniformly from the world's square, seeded) and, in a world whose robots have
capabilities, ``"capable"``: one 0/1 row per robot for the new tasks (absent: every
robot can do them). ``at`` is the iteration of the synchronous engine (an integer
>= 1: the tasks are known from that iteration's Phase 1 on) or, for asynchronous runs,
seconds since the start. New tasks take the next indices, in schedule order.

Robots do not move during the auction, so every comparison uses their start positions:
the *offline* optimum is the optimum of the final task set, known from the start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .world import World

ARRIVAL_KEYS = ("at", "tasks", "count", "capable")


@dataclass(frozen=True)
class Arrival:
    at: float                  # iteration (sync) or seconds (async)
    tasks: np.ndarray          # (n, 2) the new tasks' positions
    capable: np.ndarray | None  # (N_r, n) bool, or None: every robot can do them


def parse(arrivals, world: World, *, timed: bool = False, seed=0, where: str = "arrivals") -> list[Arrival]:
    """Validated arrivals in time order; a ValueError naming the entry and key at fault.

    ``timed``: ``at`` is seconds (asynchronous runs), else an iteration >= 1.
    The final world (``grown``) must still be coverable: N_r x max_tasks slots, and every
    new task doable by some robot."""
    if arrivals is None:
        return []
    if not isinstance(arrivals, (list, tuple)):
        raise ValueError(f"{where}: expected a list of {{at, tasks}} entries, got {type(arrivals).__name__}")
    rng = np.random.default_rng([*np.atleast_1d(seed).astype(int).tolist(), 17])
    out = []
    for k, a in enumerate(arrivals):
        here = f"{where}[{k}]"
        if not isinstance(a, dict):
            raise ValueError(f"{here}: expected a table with 'at' and 'tasks' (or 'count')")
        unknown = sorted(set(a) - set(ARRIVAL_KEYS))
        if unknown:
            raise ValueError(f"{here}: unknown key(s) {unknown}; expected {list(ARRIVAL_KEYS)}")
        tasks = _tasks(a, here, world, rng)
        out.append(Arrival(_at(a, here, timed), tasks, _capable(a, here, world, len(tasks))))
    out.sort(key=lambda x: x.at)
    grown(world, out)        # the final world must be valid: capacity, coverage
    return out


def _at(a: dict, here: str, timed: bool) -> float:
    if "at" not in a:
        raise ValueError(f"{here}.at: missing")
    v = a["at"]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{here}.at: expected a number, got {v!r}")
    if timed:
        if v < 0:
            raise ValueError(f"{here}.at: seconds must be >= 0, got {v}")
        return float(v)
    if int(v) != v or v < 1:
        raise ValueError(f"{here}.at: expected an iteration (an integer >= 1), got {v!r}")
    return int(v)


def _tasks(a: dict, here: str, world: World, rng) -> np.ndarray:
    if ("tasks" in a) == ("count" in a):
        raise ValueError(f"{here}: give exactly one of 'tasks' (positions) or 'count'")
    if "count" in a:
        n = a["count"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"{here}.count: expected an integer >= 1, got {n!r}")
        side = float(world.meta.get("side") or max(1.0, float(np.max(np.abs(world.tasks)))))
        return rng.uniform(0.0, side, size=(n, 2))
    try:
        t = np.asarray(a["tasks"], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{here}.tasks: expected a list of [x, y] pairs") from None
    if t.ndim != 2 or t.shape[1] != 2 or len(t) == 0:
        raise ValueError(f"{here}.tasks: expected a non-empty list of [x, y] pairs, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError(f"{here}.tasks: coordinates must be finite")
    return t


def _capable(a: dict, here: str, world: World, n: int) -> np.ndarray | None:
    if "capable" not in a:
        return None
    try:
        c = np.asarray(a["capable"], dtype=float)
    except (TypeError, ValueError):
        c = None
    if c is None or c.shape != (world.n_robots, n) or not np.isin(c, (0, 1)).all():
        raise ValueError(f"{here}.capable: expected a {world.n_robots} x {n} 0/1 matrix "
                         "(robots x the new tasks)")
    return c.astype(bool)


def due(arrivals: list[Arrival], done: int, now: float) -> int:
    """How many arrivals are due by ``now`` (an iteration or seconds), given ``done`` applied."""
    while done < len(arrivals) and arrivals[done].at <= now:
        done += 1
    return done


def first_tasks(world: World, arrivals: list[Arrival]) -> list[int]:
    """The index of each arrival's first task (new tasks take the next indices)."""
    out, first = [], world.n_tasks
    for a in arrivals:
        out.append(first)
        first += len(a.tasks)
    return out


def grown(world: World, arrivals: list[Arrival], upto: int | None = None) -> World:
    """The world after the first ``upto`` arrivals (all by default): the new tasks
    appended in order, each robot keeping its speed; ValueError if it cannot be covered."""
    chosen = arrivals if upto is None else arrivals[:upto]
    if not chosen:
        return world
    tasks = np.concatenate([world.tasks] + [a.tasks for a in chosen])
    capable = None
    if world.capable is not None or any(a.capable is not None for a in chosen):
        capable = np.concatenate(
            [world.can] + [np.ones((world.n_robots, len(a.tasks)), bool) if a.capable is None
                           else a.capable for a in chosen], axis=1)
    try:
        return World(world.robots, tasks, world.variant, world.max_tasks, world.comm,
                     dict(world.meta), world.speeds, capable)
    except ValueError as exc:
        raise ValueError(f"arrivals: the final world is not valid: {exc}") from None


def churn(before: list, after: list, n_before: int) -> int:
    """How many of the first ``n_before`` tasks changed owner between two assignments."""
    def owners(paths):
        out = {}
        for i, p in enumerate(paths):
            for j in p:
                out[int(j)] = i
        return out
    a, b = owners(before), owners(after)
    return sum(1 for j in range(n_before) if a.get(j) != b.get(j))
