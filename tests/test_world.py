import json

import numpy as np
import pytest

from swarm import World, generate, generate_mt, generate_st
from swarm import graphs


def test_distances_and_costs_by_hand():
    w = World(robots=[[0, 0], [3, 0]], tasks=[[0, 4], [3, 4], [6, 8]], variant="mt", max_tasks=2)
    assert w.robot_task[0, 0] == 4.0 and w.robot_task[1, 0] == 5.0     # eq. 3.4
    assert w.task_task[1, 2] == 5.0                                    # eq. 3.5
    assert w.path_cost(0, (0, 1)) == 4.0 + 3.0                         # eq. 3.26, open path
    assert w.path_cost(1, ()) == 0.0
    assert w.team_cost([(0, 1), (2,)]) == 7.0 + np.hypot(3, 8)         # eq. 3.29
    edges = w.allocation_edges([(0, 1), (2,)])
    assert [(a, b) for a, b, _ in edges] == [("r0", "t0"), ("t0", "t1"), ("r1", "t2")]


@pytest.mark.parametrize("kwargs, fragment", [
    (dict(robots=[[0, 0, 0]], tasks=[[1, 1]]), "robots: expected shape (N, 2)"),
    (dict(robots=[[0, np.nan]], tasks=[[1, 1]]), "robots[0]: coordinates must be finite"),
    (dict(robots=[[0, 0]], tasks=[[1, 1], [np.inf, 0]]), "tasks[1]: coordinates must be finite"),
    (dict(robots=[[0, 0]], tasks=[[1, 1], [2, 2]]), "capacity"),
    (dict(robots=[[0, 0]], tasks=[[1, 1]], variant="xx"), "variant"),
    (dict(robots=[[0, 0]], tasks=[[1, 1]], variant="st", max_tasks=2), "one task per robot"),
    (dict(robots=[[0, 0], [1, 0]], tasks=[[1, 1]], comm=[[0, 0], [0, 0]]), "connected"),
    (dict(robots=[[0, 0], [1, 0]], tasks=[[1, 1]], comm=[[0, 1], [0, 0]]), "symmetric"),
    (dict(robots=[[0, 0], [1, 0]], tasks=[[1, 1]], comm=[[0, 1]]), "comm: expected shape"),
    (dict(robots=[], tasks=[[1, 1]]), "robots"),
    (dict(robots=[[0, 0]], tasks=[[1e10, 0]]), "tasks[0]: coordinates must lie within +-1e+09"),
    (dict(robots=[[0, 0]], tasks=[[1, 1]], speeds=[1e-7]), "speeds[0]: must lie within [1e-06, 1e+06]"),
])
def test_validation_errors_name_the_problem(kwargs, fragment):
    with pytest.raises(ValueError, match=None) as info:
        World(**kwargs)
    assert fragment in str(info.value)


def test_json_round_trip(tmp_path):
    w = generate(6, 6, graph="ring", seed=4)
    path = tmp_path / "w.json"
    w.save(path)
    data = json.loads(path.read_text())
    assert set(data) >= {"robots", "tasks", "variant", "max_tasks", "comm"}
    back = World.load(path)
    assert np.array_equal(back.robots, w.robots) and np.array_equal(back.tasks, w.tasks)
    assert np.array_equal(back.adjacency, w.adjacency)
    assert World.from_dict({"robots": [[0, 0]], "tasks": [[1, 1]], "variant": "st",
                            "max_tasks": 1, "comm": None}).is_complete_graph


def test_load_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json: invalid JSON at line 1"):
        World.load(bad)
    with pytest.raises(ValueError, match="cannot read"):
        World.load(tmp_path / "missing.json")
    odd = tmp_path / "odd.json"
    odd.write_text(json.dumps({"robots": [[0, 0]], "tasks": [[1, 1]], "robot": 3}))
    with pytest.raises(ValueError, match="odd.json: unknown key"):
        World.load(odd)


def test_generators_are_seeded_and_follow_the_thesis():
    a, b = generate_st(15, seed=3), generate_st(15, seed=3)
    assert np.array_equal(a.robots, b.robots) and not np.array_equal(a.robots, generate_st(15, seed=4).robots)
    assert a.n_robots == a.n_tasks == 15 and a.robots.max() <= 15.0 and a.reward_constant() == 22.0
    for seed in range(20):
        w = generate_mt(5, seed=seed)
        assert w.variant == "mt" and w.max_tasks == 4
        assert 10 <= w.n_tasks <= 20 and 25 <= w.meta["side"] <= 55
        assert w.reward_constant() > w.robot_task.max()


def test_check_paths_reports_conflicts_capacity_and_missing():
    w = World(robots=[[0, 0], [1, 0]], tasks=[[0, 1], [1, 1], [2, 2]], variant="mt", max_tasks=2)
    assert w.check_paths([(0, 1), (2,)]) == []
    problems = " ".join(w.check_paths([(0, 1, 2), (2,)]))
    assert "max_tasks" in problems and "task 2 held by robots 0 and 1" in problems
    assert "not assigned: [2]" in " ".join(w.check_paths([(0,), (1,)]))


def test_graph_builders():
    assert graphs.diameter(graphs.complete(5)) == 1
    assert graphs.diameter(graphs.ring(8)) == 4
    assert graphs.diameter(graphs.line(6)) == 5
    rng = np.random.default_rng(0)
    for n in (2, 5, 20):
        g = graphs.random_connected(n, 0.1, rng)
        assert graphs.is_connected(g) and (g == g.T).all() and not g.diagonal().any()
    pts = rng.uniform(0, 15, (30, 2))
    g = graphs.build("disk", 30, positions=pts)
    assert graphs.is_connected(g)
    assert not graphs.is_connected(graphs.disk(pts, 0.5 * graphs.min_connected_range(pts)))
    with pytest.raises(ValueError, match="disconnected"):
        graphs.diameter(np.zeros((3, 3), dtype=int))
    with pytest.raises(ValueError, match="unknown graph kind"):
        graphs.build("star", 3)


def test_the_api_names_a_wrong_argument():
    from swarm import optimal, solve
    w = generate(4, seed=1)
    with pytest.raises(TypeError, match="world: expected a swarm.World, got dict"):
        solve({"robots": [[0, 0]], "tasks": [[1, 1]]})
    with pytest.raises(TypeError, match="world: expected a swarm.World, got str"):
        optimal("w.json")
    for bad in (1.7, True, "5"):
        with pytest.raises(ValueError, match="max_iterations: expected an integer"):
            solve(w, max_iterations=bad)
    assert solve(w, max_iterations=np.int64(50)).converged
