"""A conformance suite every registered algorithm must pass (run by tests/test_conformance.py).

Like PettingZoo's API tests, it checks the protocol, not the algorithm's quality:

- the per-robot state machines (``RobotMachine``, one per robot, exchanging plain
  messages along the comm graph) give the same *whole trace* as the batched engine:
  the same assignment after every iteration and the same iteration count;
- runs are deterministic over whole traces;
- protocol steps and fault hooks (``forget``, ``revive``, ``released``, ``rejoin``) are
  pure (the input state is left untouched);
- under a crash and a restart the per-robot machines (each told of the crash and the
  restart through its hooks) give the same whole trace as the batched form;
- messages are plain, versioned, JSON-serialisable values;
- the final assignment is feasible, and its cost is the cost recomputed from its paths;
- tasks that arrive mid-run (each robot machine told through ``add_tasks``) give the
  engine's whole trace, ``add_tasks`` is pure, and every task is assigned exactly once
  at the end;
- heterogeneous worlds (speeds, capabilities), for the algorithms that take them, pass
  the same checks.

Each check raises ``AssertionError`` with a message that names the algorithm and world.
"""

from __future__ import annotations

import copy
import json

import numpy as np

from . import algorithms
from . import arrivals as arrivals_
from .algorithms.protocol import MESSAGE_VERSION, Inbox, RobotMachine, merge_rows
from .convergence import SyncConvergence
from .engine import DEFAULT_MAX_ITERATIONS, run_sync
from .views import params_for, robot_view, team_view
from .world import World


#: The iteration cap of the arrival checks and of every check on a typed world, where a
#: greedy auction can strand a task that only busy robots can do (runs that converge here
#: take a few dozen iterations); the traces are compared up to it.
SHORT_CAP = 400


def cap_for(world: World) -> int:
    return SHORT_CAP if world.is_heterogeneous else DEFAULT_MAX_ITERATIONS


def per_robot_trace(world: World, algorithm: str, max_iterations: int = DEFAULT_MAX_ITERATIONS,
                    arrivals=None):
    """Run one RobotMachine per robot, passing plain messages along the comm graph; with
    ``arrivals`` (iterations), each machine takes the grown view when they are due.

    Returns (history of assignments, iterations, converged) with the engine's convention.
    """
    alg_cls = type(algorithms.get(algorithm))
    params = params_for(world, {"seed": 0})
    robots = [RobotMachine(alg_cls(), robot_view(world, i, params)) for i in range(world.n_robots)]
    history, rule = [], SyncConvergence(world.check_paths)
    start, schedule = world, arrivals_.parse(arrivals, world, seed=0)
    done = iteration = 0
    while iteration < max_iterations:
        iteration += 1
        now_due = arrivals_.due(schedule, done, iteration)
        if now_due > done:
            done = now_due
            world = arrivals_.grown(start, schedule[:done])
            grown_params = params_for(world, {"seed": 0})
            for i, r in enumerate(robots):
                r.add_tasks(robot_view(world, i, grown_params))
            rule = SyncConvergence(world.check_paths)
        for r in robots:
            r.select()
        sent = [json.loads(json.dumps(r.outgoing(run="conformance"))) for r in robots]
        for i, r in enumerate(robots):
            r.consensus({k: sent[k] for k in world.neighbours(i)})
        paths = [r.assignment() for r in robots]
        history.append(paths)
        if rule.confirms([r.convergence_key() for r in robots], paths):
            if done == len(schedule):
                return history, SyncConvergence.iterations(iteration), True
    return history, max_iterations, False


def check_matches_engine(world: World, algorithm: str) -> None:
    cap = cap_for(world)
    engine = run_sync(world, algorithm, record_history=True, params={"seed": 0}, max_iterations=cap)
    history, iterations, converged = per_robot_trace(world, algorithm, cap)
    where = f"{algorithm} on {world.n_robots}x{world.n_tasks} ({world.meta})"
    assert converged == engine.converged, f"{where}: converged {converged} != engine {engine.converged}"
    assert iterations == engine.iterations, f"{where}: iterations {iterations} != engine {engine.iterations}"
    for t, (a, b) in enumerate(zip(history, engine.history)):
        assert a == b, f"{where}: assignments differ at iteration {t + 1}: {a} != {b}"


def check_deterministic(world: World, algorithm: str) -> None:
    a = run_sync(world, algorithm, record_history=True, max_iterations=cap_for(world))
    b = run_sync(world, algorithm, record_history=True, max_iterations=cap_for(world))
    assert a.history == b.history and a.iterations == b.iterations, \
        f"{algorithm}: two runs on the same world differ"


def _ideal_inbox(world: World, alg, state) -> Inbox:
    """What every robot hears in one synchronous round over ideal links."""
    return Inbox(alg.outgoing(state), None if world.is_complete_graph else world.adjacency.astype(bool))


def check_pure_steps(world: World, algorithm: str, rounds: int = 3) -> None:
    """select/consensus never mutate their input state."""
    alg = algorithms.get(algorithm)
    state = alg.init(team_view(world))
    for _ in range(rounds):
        before = copy.deepcopy(state)
        selected = alg.select(state)
        _assert_same_state(before, state, f"{algorithm}.select mutated its input")
        before = copy.deepcopy(selected)
        state = alg.consensus(selected, _ideal_inbox(world, alg, selected))
        _assert_same_state(before, selected, f"{algorithm}.consensus mutated its input")


def check_pure_fault_hooks(world: World, algorithm: str, rounds: int = 2) -> None:
    """forget, revive, released and rejoin never mutate their input state."""
    alg = algorithms.get(algorithm)
    state = alg.init(team_view(world))
    for _ in range(rounds):
        state = alg.select(state)
        state = alg.consensus(state, _ideal_inbox(world, alg, state))
    victim = [world.n_robots - 1]
    hooks = {"forget": lambda s: alg.forget(s, victim), "revive": lambda s: alg.revive(s, victim),
             "released": alg.released, "rejoin": lambda s: alg.rejoin(s, rounds)}
    for name, hook in hooks.items():
        before = copy.deepcopy(state)
        hook(state)
        _assert_same_state(before, state, f"{algorithm}.{name} mutated its input")


#: The crash-and-restart schedule of the fault conformance check: iteration -> (what, robot).
FAULT_SCHEDULE = {2: "crash", 4: "restart"}


def _victim(world: World) -> int:
    return world.n_robots - 1


def batched_fault_trace(world: World, algorithm: str, max_iterations: int = 2000):
    """The whole team as one batch, with the last robot crashing at iteration 2 (the
    survivors ``forget`` it, its messages stop) and restarting with a fresh state at
    iteration 4 (``rejoin`` at the team's round where rounds line up; the others
    ``revive`` it). Returns (history, iterations, converged)."""
    alg = algorithms.get(algorithm)
    team = team_view(world, params_for(world, {"seed": 0}))
    state = alg.init(team)
    n, v = world.n_robots, _victim(world)
    alive = np.ones(n, dtype=bool)
    adjacency = world.adjacency.astype(bool)
    history, rule = [], SyncConvergence(world.check_paths)
    for iteration in range(1, max_iterations + 1):
        what = FAULT_SCHEDULE.get(iteration)
        if what == "crash":
            alive[v] = False
            state = merge_rows(state, alg.forget(state, [v]), alive)
        elif what == "restart":
            fresh = alg.init(team)
            if alg.synchronous_rounds:
                fresh = alg.rejoin(fresh, int(alg.round_of(state)[alive].max()))
            row = np.arange(n) == v
            state = merge_rows(state, fresh, row)
            state = merge_rows(state, alg.revive(state, [v]), alive)
            alive[v] = True
        stepped = merge_rows(state, alg.select(state), alive)
        heard = adjacency & alive[None, :]
        stepped = alg.consensus(stepped, Inbox(alg.outgoing(stepped), heard))
        state = merge_rows(state, stepped, alive)
        paths = [p if alive[i] else () for i, p in enumerate(alg.assignment(state))]
        history.append(paths)
        keys = [k if alive[i] else None for i, k in enumerate(alg.convergence_key(state))]
        if rule.confirms(keys, paths, ready=iteration > max(FAULT_SCHEDULE)):
            return history, SyncConvergence.iterations(iteration), True
    return history, max_iterations, False


def per_robot_fault_trace(world: World, algorithm: str, max_iterations: int = 2000):
    """``batched_fault_trace``'s schedule on one ``RobotMachine`` per robot, each told of
    the crash and the restart through its own hooks, passing plain messages."""
    alg_cls = type(algorithms.get(algorithm))
    params = params_for(world, {"seed": 0})
    n, v = world.n_robots, _victim(world)
    robots = [RobotMachine(alg_cls(), robot_view(world, i, params)) for i in range(n)]
    alive = set(range(n))
    history, rule = [], SyncConvergence(world.check_paths)
    for iteration in range(1, max_iterations + 1):
        what = FAULT_SCHEDULE.get(iteration)
        if what == "crash":
            alive.discard(v)
            for i in alive:
                robots[i].forget([v])
        elif what == "restart":
            robots[v] = RobotMachine(alg_cls(), robot_view(world, v, params))
            if robots[v].algorithm.synchronous_rounds:
                robots[v].rejoin(max(robots[i].round for i in alive))
            for i in alive:
                robots[i].revive([v])
            alive.add(v)
        for i in alive:
            robots[i].select()
        sent = {i: json.loads(json.dumps(robots[i].outgoing(run="conformance"))) for i in alive}
        for i in alive:
            robots[i].consensus({k: sent[k] for k in world.neighbours(i) if k in alive})
        paths = [robots[i].assignment() if i in alive else () for i in range(n)]
        history.append(paths)
        keys = [robots[i].convergence_key() if i in alive else None for i in range(n)]
        if rule.confirms(keys, paths, ready=iteration > max(FAULT_SCHEDULE)):
            return history, SyncConvergence.iterations(iteration), True
    return history, max_iterations, False


def check_matches_under_faults(world: World, algorithm: str) -> None:
    cap = min(2000, cap_for(world))
    batched = batched_fault_trace(world, algorithm, cap)
    per_robot = per_robot_fault_trace(world, algorithm, cap)
    where = f"{algorithm} on {world.n_robots}x{world.n_tasks} ({world.meta}) with a crash and a restart"
    assert per_robot[1:] == batched[1:], \
        f"{where}: per-robot (iterations, converged) {per_robot[1:]} != batched {batched[1:]}"
    # on typed worlds a greedy auction may strand a task that only busy robots can do, so
    # there only the traces must agree
    assert batched[2] or world.is_heterogeneous, f"{where}: no convergence after the restart"
    for t, (a, b) in enumerate(zip(per_robot[0], batched[0])):
        assert a == b, f"{where}: assignments differ at iteration {t + 1}: {a} != {b}"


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
    assert set(msg["fields"]) == set(machine.algorithm.message_schema(world.n_tasks, world.n_robots, world.max_tasks))


def check_result(world: World, algorithm: str) -> None:
    r = run_sync(world, algorithm, max_iterations=cap_for(world))
    # typed worlds: a stranded task is the algorithm's limit, a task a robot cannot do a bug
    assert r.converged or world.is_heterogeneous, f"{algorithm}: timeout on {world.meta}"
    problems = world.check_paths(r.paths, complete=r.converged)
    assert not problems, f"{algorithm}: infeasible on {world.meta}: {problems}"
    assert abs(r.cost - world.team_cost(r.paths)) < 1e-9


def arrival_schedule(world: World) -> list[dict]:
    """Two arrivals for a conformance world: one task at iteration 2, two at iteration 6
    (as many as its robots can still take), inside its square."""
    room = world.n_robots * world.max_tasks - world.n_tasks
    if room < 1:
        return []
    rng = np.random.default_rng(world.n_tasks)
    side = float(world.meta.get("side", 15.0))
    out = [{"at": 2, "tasks": rng.uniform(0, side, (1, 2)).tolist()}]
    if room >= 3:
        out.append({"at": 6, "tasks": rng.uniform(0, side, (2, 2)).tolist()})
    return out


def check_arrivals(world: World, algorithm: str) -> None:
    """Arrivals: per-robot machines equal the engine, add_tasks is pure, every task of the
    final set is assigned exactly once."""
    schedule = arrival_schedule(world)
    if not schedule:
        return
    where = f"{algorithm} with arrivals on {world.n_robots}x{world.n_tasks} ({world.meta})"
    cap = SHORT_CAP
    engine = run_sync(world, algorithm, record_history=True, params={"seed": 0}, arrivals=schedule,
                      max_iterations=cap)
    history, iterations, converged = per_robot_trace(world, algorithm, cap, arrivals=schedule)
    assert converged == engine.converged, f"{where}: converged {converged} != engine {engine.converged}"
    assert iterations == engine.iterations, f"{where}: iterations {iterations} != engine {engine.iterations}"
    for t, (a, b) in enumerate(zip(history, engine.history)):
        assert a == b, f"{where}: assignments differ at step {t + 1}: {a} != {b}"
    final = arrivals_.grown(world, arrivals_.parse(schedule, world))
    if engine.converged:
        assert not final.check_paths(engine.paths), f"{where}: {final.check_paths(engine.paths)}"
        assert abs(engine.cost - final.team_cost(engine.paths)) < 1e-9
    alg = algorithms.get(algorithm)
    state = alg.select(alg.init(team_view(world, params_for(world, {"seed": 0}))))
    before = copy.deepcopy(state)
    alg.add_tasks(state, team_view(final, params_for(final, {"seed": 0})))
    _assert_same_state(before, state, f"{where}: add_tasks mutated its input")


ALL_CHECKS = (check_matches_engine, check_deterministic, check_pure_steps, check_pure_fault_hooks,
              check_matches_under_faults, check_messages, check_result, check_arrivals)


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
        out.append(_typed(out[-1], seed))
    return out


def _typed(world: World, seed) -> World:
    """A world whose robots differ: two robot types (speeds 0.5 and 2), three task types,
    each robot type able to do two of them."""
    from .world import with_types
    kinds = [{"speed": 0.5, "tasks": ["a", "b"]}, {"speed": 2.0, "tasks": ["b", "c"]}]
    for k in range(20):
        try:
            return with_types(world, kinds, ["a", "b", "c"], seed=[seed, k])
        except ValueError:     # a draw the robots cannot cover: draw again
            continue
    return world


def run_all(algorithm: str, worlds: list[World] | None = None) -> int:
    """Run every check on every world for one algorithm; returns the number of checks run."""
    alg = algorithms.get(algorithm)
    count = 0
    for variant in alg.variants:
        for world in worlds if worlds is not None else conformance_worlds(variant):
            if world.variant != variant or (world.is_heterogeneous and not alg.heterogeneous):
                continue
            for check in ALL_CHECKS:
                check(world, algorithm)
                count += 1
    return count
