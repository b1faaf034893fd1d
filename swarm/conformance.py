"""A conformance suite every registered algorithm must pass (run by tests/test_conformance.py).

Like PettingZoo's API tests, it checks the protocol, not the algorithm's quality:

- the per-robot state machines (``RobotMachine``, one per robot, exchanging plain
  messages along the comm graph) give the same *whole trace* as the batched engine:
  the same assignment after every iteration and the same iteration count;
- runs are deterministic over whole traces;
- protocol steps are pure (the input state is left untouched);
- messages are plain, versioned, JSON-serialisable values;
- the final assignment is feasible, and its cost is the cost recomputed from its paths.

Each check raises ``AssertionError`` with a message that names the algorithm and world.
"""

from __future__ import annotations

import copy
import json

import numpy as np

from . import algorithms
from .algorithms.protocol import MESSAGE_VERSION, RobotMachine
from .engine import DEFAULT_MAX_ITERATIONS, run_sync
from .views import params_for, robot_view
from .world import World


def per_robot_trace(world: World, algorithm: str, max_iterations: int = DEFAULT_MAX_ITERATIONS):
    """Run one RobotMachine per robot, passing plain messages along the comm graph.

    Returns (history of assignments, iterations, converged) with the engine's convention.
    """
    alg_cls = type(algorithms.get(algorithm))
    params = params_for(world, {"seed": 0})
    robots = [RobotMachine(alg_cls(), robot_view(world, i, params)) for i in range(world.n_robots)]
    history, previous = [], None
    for iteration in range(1, max_iterations + 1):
        for r in robots:
            r.select()
        sent = [json.loads(json.dumps(r.outgoing(run="conformance"))) for r in robots]
        for i, r in enumerate(robots):
            r.consensus({k: sent[k] for k in world.neighbours(i)})
        paths = [r.assignment() for r in robots]
        history.append(paths)
        key = [r.convergence_key() for r in robots]   # the engine's rule
        if key == previous and not world.check_paths(paths):
            return history, iteration - 1, True
        previous = key
    return history, max_iterations, False


def check_matches_engine(world: World, algorithm: str) -> None:
    engine = run_sync(world, algorithm, record_history=True, params={"seed": 0})
    history, iterations, converged = per_robot_trace(world, algorithm)
    where = f"{algorithm} on {world.n_robots}x{world.n_tasks} ({world.meta})"
    assert converged == engine.converged, f"{where}: converged {converged} != engine {engine.converged}"
    assert iterations == engine.iterations, f"{where}: iterations {iterations} != engine {engine.iterations}"
    for t, (a, b) in enumerate(zip(history, engine.history)):
        assert a == b, f"{where}: assignments differ at iteration {t + 1}: {a} != {b}"


def check_deterministic(world: World, algorithm: str) -> None:
    a = run_sync(world, algorithm, record_history=True)
    b = run_sync(world, algorithm, record_history=True)
    assert a.history == b.history and a.iterations == b.iterations, \
        f"{algorithm}: two runs on the same world differ"


def check_pure_steps(world: World, algorithm: str, rounds: int = 3) -> None:
    """select/consensus never mutate their input state."""
    from .algorithms.protocol import Inbox
    from .views import team_view
    alg = algorithms.get(algorithm)
    state = alg.init(team_view(world))
    heard = None if world.is_complete_graph else world.adjacency.astype(bool)
    for _ in range(rounds):
        before = copy.deepcopy(state)
        selected = alg.select(state)
        _assert_same_state(before, state, f"{algorithm}.select mutated its input")
        before = copy.deepcopy(selected)
        state = alg.consensus(selected, Inbox(alg.outgoing(selected), heard))
        _assert_same_state(before, selected, f"{algorithm}.consensus mutated its input")


def _assert_same_state(a, b, message: str) -> None:
    for key, va in vars(a).items():
        vb = getattr(b, key)
        if isinstance(va, np.ndarray):
            assert np.array_equal(va, vb, equal_nan=True), f"{message} (field {key})"
        else:
            assert va == vb, f"{message} (field {key})"


def check_messages(world: World, algorithm: str) -> None:
    machine = RobotMachine(algorithms.get(algorithm), robot_view(world, 0))
    machine.select()
    msg = machine.outgoing(run="r1")
    text = json.dumps(msg)
    assert json.loads(text)["v"] == MESSAGE_VERSION
    assert msg["sender"] == 0 and msg["run"] == "r1" and msg["alg"] == algorithm
    assert set(msg["fields"]) == set(machine.algorithm.message_schema(world.n_tasks, world.n_robots))


def check_result(world: World, algorithm: str) -> None:
    r = run_sync(world, algorithm)
    assert r.converged, f"{algorithm}: timeout on {world.meta}"
    problems = world.check_paths(r.paths)
    assert not problems, f"{algorithm}: infeasible on {world.meta}: {problems}"
    assert abs(r.cost - world.team_cost(r.paths)) < 1e-9


ALL_CHECKS = (check_matches_engine, check_deterministic, check_pure_steps, check_messages,
              check_result)


def conformance_worlds(variant: str, seeds=range(3)) -> list[World]:
    """Small worlds over complete and incomplete graphs for one variant."""
    from .world import generate
    out = []
    for seed in seeds:
        for graph in ("complete", "ring", "disk"):
            if variant == "st":
                out.append(generate(6, 6, variant="st", seed=seed, graph=graph))
                out.append(generate(7, 5, variant="st", seed=seed, graph=graph))
            else:
                out.append(generate(4, 9, variant="mt", max_tasks=3, side=30.0, seed=seed, graph=graph))
    return out


def run_all(algorithm: str, worlds: list[World] | None = None) -> int:
    """Run every check on every world for one algorithm; returns the number of checks run."""
    alg = algorithms.get(algorithm)
    count = 0
    for variant in alg.variants:
        for world in worlds if worlds is not None else conformance_worlds(variant):
            if world.variant != variant:
                continue
            for check in ALL_CHECKS:
                check(world, algorithm)
                count += 1
    return count
