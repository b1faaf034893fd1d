"""Robots that differ: speeds (cost = travel time) and capabilities, in every algorithm
and both optima (swarm.world, the ST algorithms, CBBA, swarm.optimal)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from swarm import World, algorithms, generate, generate_st, optimal, solve
from swarm.optimal_mt import brute_force_mt
from swarm.world import with_types

ST_ALGORITHMS = ("cbaa", "gcaa", "acalm", "cbba")
TYPES = [{"speed": 0.5, "tasks": ["a", "b"]}, {"speed": 1.0, "tasks": ["b", "c"]},
         {"speed": 2.0, "tasks": ["a", "c"]}]


@pytest.mark.parametrize("alg", ST_ALGORITHMS)
def test_the_fast_robot_takes_the_far_task(alg):
    # robot 0 next to the near task, robot 1 four times faster: identical robots would
    # send robot 0 to the far task (14 + 5 < 1 + 20); with speeds robot 1 takes it
    # (1 + 20 / 4 < 14 + 5 / 4)
    robots, tasks = [[6, 0], [0, 0]], [[5, 0], [20, 0]]
    assert optimal(World(robots, tasks)).paths == [(1,), (0,)]
    w = World(robots, tasks, speeds=[1.0, 4.0])
    assert optimal(w).paths == [(0,), (1,)]
    assert optimal(w).cost == pytest.approx(1.0 + 20.0 / 4.0)
    r = solve(w, alg)
    assert r.converged and r.paths == [(0,), (1,)]
    assert r.cost == pytest.approx(6.0)


@pytest.mark.parametrize("alg", ST_ALGORITHMS)
def test_an_incapable_robot_never_gets_the_task(alg):
    # robot 0 is nearest task 0 but cannot do it (identical robots: it would win it)
    robots, tasks = [[0, 1], [2, 0]], [[0, 0], [10, 10]]
    assert solve(World(robots, tasks), alg).paths[0] == (0,)
    w = World(robots, tasks, capable=[[0, 1], [1, 1]])
    r = solve(w, alg)
    assert r.converged and r.paths == [(1,), (0,)]
    assert optimal(w).paths == [(1,), (0,)]


def test_cbba_respects_speed_and_capability_on_mt():
    w = World([[0, 0], [20, 0]], [[1, 0], [2, 0], [21, 0], [22, 0]], "mt", 3,
              speeds=[1.0, 3.0], capable=[[1, 1, 0, 0], [1, 1, 1, 1]])
    r = solve(w, "cbba")
    assert r.converged and not w.check_paths(r.paths)
    assert all(j in (0, 1) for j in r.paths[0])
    opt = optimal(w)
    assert opt.cost == pytest.approx(brute_force_mt(w)[1])
    assert opt.cost <= r.cost + 1e-9


def test_cost_is_travel_time():
    w = World([[0, 0], [0, 0]], [[3, 4], [6, 8]], "mt", 2, speeds=[2.0, 0.5])
    assert w.path_cost(0, (0, 1)) == pytest.approx(10 / 2.0)
    assert w.path_cost(1, (1,)) == pytest.approx(10 / 0.5)
    assert w.team_cost([(0,), (1,)]) == pytest.approx(2.5 + 20.0)


@pytest.mark.parametrize("kwargs, message", [
    ({"speeds": [1.0]}, "speeds: expected 2 numbers"),
    ({"speeds": [1.0, 0.0]}, "speeds[1]: must be a finite number > 0"),
    ({"speeds": [1.0, float("nan")]}, "speeds[1]"),
    ({"capable": [[1, 1]]}, "capable: expected shape (2, 2)"),
    ({"capable": [[1, 2], [1, 1]]}, "capable[0][1]: entries must be 0 or 1"),
    ({"capable": [[1, 0], [1, 0]]}, "capable: no robot can do task 1"),
])
def test_bad_heterogeneity_is_one_clear_error(kwargs, message):
    with pytest.raises(ValueError) as exc:
        World([[0, 0], [1, 1]], [[2, 2], [3, 3]], **kwargs)
    assert message in str(exc.value)


def test_more_tasks_than_capable_robots_can_take():
    # tasks 0 and 1 only robot 0 can do, and it takes one task
    with pytest.raises(ValueError, match="at most 2 of the 3 tasks"):
        World([[0, 0], [1, 1], [2, 2]], [[0, 1], [1, 0], [2, 1]],
              capable=[[1, 1, 1], [0, 0, 1], [0, 0, 1]])
    # with room for two tasks per robot (MT) it is feasible
    World([[0, 0], [1, 1], [2, 2]], [[0, 1], [1, 0], [2, 1]], "mt", 2,
          capable=[[1, 1, 1], [0, 0, 1], [0, 0, 1]])


def test_json_round_trip_and_cli_error(tmp_path):
    w = with_types(generate_st(6, seed=1), TYPES, ["a", "b", "c"], seed=1)
    back = World.from_dict(json.loads(w.to_json()))
    assert back.speeds.tolist() == w.speeds.tolist()
    assert np.array_equal(back.can, w.can)
    assert solve(back, "acalm").paths == solve(w, "acalm").paths
    bad = dict(w.to_dict(), speeds=[1.0] * 5 + [-1.0])
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    r = subprocess.run([sys.executable, "-m", "swarm", "solve", "--world", str(path)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "speeds[5]" in r.stderr and "Traceback" not in r.stderr


def test_learned_bidders_refuse_heterogeneous_worlds():
    w = generate(4, 8, variant="mt", max_tasks=3, side=30.0, seed=0)
    w = World(w.robots, w.tasks, "mt", 3, speeds=[1, 2, 1, 2])
    with pytest.raises(algorithms.VariantError, match="identical robots only"):
        solve(w, "learned-nam")


def _random_heterogeneous(k: int, variant: str) -> World | None:
    rng = np.random.default_rng([5, k])
    n, t = (6, 6) if variant == "st" else (3, 6)
    try:
        return World(rng.uniform(0, 15, (n, 2)), rng.uniform(0, 15, (t, 2)), variant,
                     1 if variant == "st" else 3, speeds=rng.choice([0.5, 1.0, 2.0], n),
                     capable=(rng.random((n, t)) < 0.7).astype(int))
    except ValueError:
        return None


@pytest.mark.parametrize("variant", ["st", "mt"])
def test_properties_over_random_heterogeneous_worlds(variant):
    checked = 0
    for k in range(30):
        w = _random_heterogeneous(k, variant)
        if w is None:
            continue
        opt = optimal(w)
        assert opt.optimal and not w.check_paths(opt.paths)
        if variant == "mt":
            assert opt.cost == pytest.approx(brute_force_mt(w)[1])
        for alg in (ST_ALGORITHMS if variant == "st" else ("cbba",)):
            r = solve(w, alg, max_iterations=300)
            # capabilities hold even in a run that strands a task; every task once when done
            assert not w.check_paths(r.paths, complete=False), (k, alg)
            assert r.cost == pytest.approx(sum(w.path_cost(i, p) for i, p in enumerate(r.paths)))
            if r.converged:
                assert not w.check_paths(r.paths)
                assert opt.cost <= r.cost + 1e-9
        checked += 1
    assert checked >= 15


def test_acalm_completes_typed_worlds():
    """The benchmark's world family (three robot types in turn, each task type doable by
    two of them): ACALM assigns every task."""
    for k in range(10):
        w = with_types(generate_st(15, seed=[2, k]), TYPES, ["a", "b", "c"], seed=[3, k])
        r = solve(w, "acalm")
        assert r.converged and not w.check_paths(r.paths)


@pytest.mark.parametrize("alg, graph", [("acalm", "ring"), ("gcaa", "complete")])
def test_emulator_equals_the_engine_on_typed_worlds(alg, graph, tmp_path):
    """Real robot processes, recording and security on (the defaults): each robot's view
    carries its speed and capabilities, and the run equals the in-process engine."""
    from orchestrator.recording import read_recording

    types = ", ".join(f'{{speed = {t["speed"]}, tasks = {json.dumps(t["tasks"])}}}' for t in TYPES)
    sc = tmp_path / "typed.toml"
    sc.write_text(f'[run]\nname = "typed"\nseed = 4\n[world]\nrobots = 6\nrobot_types = [{types}]\n'
                  f'task_types = ["a", "b", "c"]\n[network]\ngraph = "{graph}"\n'
                  f'[algorithm]\nname = "{alg}"\n')
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "swarm", "run", str(sc), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    res = json.loads((out / "results.json").read_text())
    world = World.load(out / "world.json")
    assert world.is_heterogeneous
    assert res["converged"] and res["matches_engine"] is True
    paths = [tuple(p) for p in res["paths"]]
    assert paths == solve(world, alg).paths and not world.check_paths(paths)
    assert res["cost"] == pytest.approx(world.team_cost(paths))
    assert "world/robots" in read_recording(out / "recording.rrd")["entities"]


@pytest.mark.parametrize("world, message", [
    ('robot_types = [{speed = 1.0}]', "[world] task_types: missing"),
    ('task_types = ["a"]', "[world] robot_types: missing"),
    ('robot_types = [{speed = 0, tasks = ["a"]}]\ntask_types = ["a"]', "[world] robot_types[0] speed"),
    ('robot_types = [{speed = 1, tasks = ["z"]}]\ntask_types = ["a"]', "unknown task type 'z'"),
    ('robot_types = [{speed = 1, tasks = ["a"]}]\ntask_types = ["a", "b"]', "no robot type can do task type 'b'"),
    ('robot_types = [{speed = 1, can = ["a"]}]\ntask_types = ["a"]', "[world] robot_types[0]"),
])
def test_bad_robot_types_are_one_line(world, message, tmp_path):
    sc = tmp_path / "bad.toml"
    sc.write_text(f"[world]\nrobots = 4\n{world}\n[algorithm]\nname = \"acalm\"\n")
    proc = subprocess.run([sys.executable, "-m", "swarm", "run", str(sc)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2
    assert message in proc.stderr and proc.stderr.strip().count("\n") == 0, proc.stderr


def test_a_scenario_refuses_a_learned_bidder_on_typed_robots(tmp_path):
    sc = tmp_path / "bad.toml"
    sc.write_text('[world]\nvariant = "mt"\nrobots = 4\nrobot_types = [{speed = 1}, {speed = 2}]\n'
                  'task_types = ["a"]\n[algorithm]\nname = "learned-nam"\n')
    proc = subprocess.run([sys.executable, "-m", "swarm", "run", str(sc)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "identical robots only" in proc.stderr, proc.stderr


def test_unit_speeds_and_full_capabilities_are_identical_robots():
    w = generate(4, 8, variant="mt", max_tasks=3, side=30.0, seed=1)
    same = World(w.robots, w.tasks, "mt", 3, speeds=[1.0] * 4, capable=np.ones((4, 8)))
    assert not same.is_heterogeneous
    assert solve(same, "learned-nam").paths == solve(w, "learned-nam").paths
    assert optimal(same).cost == pytest.approx(optimal(w).cost)
    assert World(w.robots, w.tasks, "mt", 3, speeds=[2.0] * 4).is_heterogeneous
