"""The in-process engine: synchronous auction-consensus rounds over the comm graph.

One iteration = every robot runs ``select`` (Phase 1), broadcasts ``outgoing`` to its
neighbours, and runs ``consensus`` (Phase 2) on what it heard. The whole team is one
batch of the algorithm's state machine (see ``swarm.algorithms.protocol``), so this
engine runs exactly the code a robot process runs.

Convergence is ``swarm.convergence.SyncConvergence`` (thesis 3.5, the rule every runner
shares). A run that reaches ``max_iterations`` is a timeout, reported with
``converged=False``.

Tasks that arrive (``swarm.arrivals``): at iteration K the new tasks join every robot's
view before Phase 1 (``Algorithm.add_tasks``); a team that converged earlier keeps
iterating until then, as robot processes do. Convergence is declared only after the last arrival; ``extra["arrivals"]`` holds,
per arrival, the iterations it took to re-converge and the churn (earlier tasks whose
owner changed because of it). The result's paths and cost refer to the final task set.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import algorithms
from . import arrivals as arrivals_
from .algorithms.protocol import Inbox
from .convergence import SyncConvergence
from .views import params_for, team_view
from .world import World

#: The iteration cap of a run when none is given: the engines, sweeps, scenarios and the
#: emulator all default to it, so a run means the same everywhere.
DEFAULT_MAX_ITERATIONS = 10_000


@dataclass
class Result:
    """What a solver returns: docs/architecture.md's public fields plus run details."""

    paths: list[tuple[int, ...]]
    cost: float
    iterations: int
    converged: bool
    algorithm: str = ""
    wall_s: float = 0.0
    messages: int = 0
    history: list[list[tuple[int, ...]]] | None = None
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = {"algorithm": self.algorithm, "paths": [list(p) for p in self.paths],
               "cost": self.cost, "iterations": self.iterations, "converged": self.converged,
               "wall_s": self.wall_s, "messages": self.messages}
        out.update(self.extra)
        return out


def _heard_matrix(world: World) -> np.ndarray | None:
    """Inbox.heard for ideal links: None on a complete graph (the fast path)."""
    return None if world.is_complete_graph else world.adjacency.astype(bool)


def run_sync(world: World, algorithm: str = "acalm", *, max_iterations: int | None = None,
             params: dict | None = None, record_history: bool = False, arrivals=None) -> Result:
    """Run one algorithm on one world with ideal, synchronous links; ``arrivals``: tasks
    that arrive at given iterations (``swarm.arrivals``), the result over the final set."""
    World.expect(world)
    if max_iterations is not None and (isinstance(max_iterations, bool) or
                                       not isinstance(max_iterations, (int, np.integer))):
        raise ValueError(f"max_iterations: expected an integer, got {max_iterations!r}")
    final = world
    schedule = arrivals_.parse(arrivals, world, seed=(params or {}).get("seed", 0))
    if schedule:
        final = arrivals_.grown(world, schedule)
    alg = algorithms.get(algorithm, world.variant, final.is_heterogeneous)
    cap = DEFAULT_MAX_ITERATIONS if max_iterations is None else int(max_iterations)
    if cap < 1:
        raise ValueError(f"max_iterations must be >= 1, got {cap}")
    if schedule and schedule[-1].at > cap:
        raise ValueError(f"arrivals: iteration {schedule[-1].at} is past max_iterations ({cap})")
    start = time.perf_counter()
    state = alg.init(team_view(world, params_for(world, params)))
    heard = _heard_matrix(world)
    per_round = int(world.adjacency.sum())
    history = [] if record_history else None
    rule = SyncConvergence(world.check_paths)
    converged = False
    iteration = 0
    done = 0                    # arrivals applied
    log: list[dict] = []
    paths = alg.assignment(state)
    while iteration < cap:
        iteration += 1
        now_due = arrivals_.due(schedule, done, iteration)
        if now_due > done:
            state, world, rule = _arrive(alg, state, world, schedule[done:now_due], params, paths,
                                         iteration, log)
            done = now_due
        state = alg.select(state)
        state = alg.consensus(state, Inbox(alg.outgoing(state), heard))
        paths = alg.assignment(state)
        if history is not None:
            history.append(paths)
        if rule.confirms(alg.convergence_key(state), paths):
            for entry in log:
                if "reconverge_iterations" not in entry:
                    entry["reconverge_iterations"] = SyncConvergence.iterations(iteration - entry["at"] + 1)
                    entry["churn"] = arrivals_.churn(entry.pop("before"), paths, entry["known"])
            if done == len(schedule):
                converged = True
                break
    iterations = SyncConvergence.iterations(iteration) if converged else cap
    for entry in log:
        entry.pop("before", None)
    extra = {"arrivals": log} if schedule else {}
    return Result(paths=paths, cost=world.team_cost(paths), iterations=iterations,
                  converged=converged, algorithm=algorithm,
                  wall_s=time.perf_counter() - start, messages=per_round * iteration,
                  history=history, extra=extra)


def _arrive(alg, state, world, arriving, params, paths, iteration, log):
    """Apply the ``arriving`` tasks at ``iteration``: the grown world, the state over it, a
    fresh convergence rule, and one log entry per arrival."""
    for a in arriving:
        known = world.n_tasks
        world = arrivals_.grown(world, [a])
        state = alg.add_tasks(state, team_view(world, params_for(world, params)))
        log.append({"at": iteration, "tasks": list(range(known, world.n_tasks)), "known": known,
                    "before": paths})
    return state, world, SyncConvergence(world.check_paths)
