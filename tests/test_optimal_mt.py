"""The exact MT-SR-IA optimum (swarm.optimal_mt) against hand-worked worlds and brute force."""

import math

import numpy as np
import pytest

from swarm.optimal import hungarian, optimal
from swarm.optimal_mt import brute_force_mt, heuristic_mt, solve_mt
from swarm.world import World, generate


def mt(robots, tasks, max_tasks):
    return World(robots=robots, tasks=tasks, variant="mt", max_tasks=max_tasks)


def assert_sound(world, res):
    """Feasible, in execution order, cost recomputed from the paths."""
    assert len(res.paths) == world.n_robots
    assert all(isinstance(p, tuple) for p in res.paths)
    assert world.check_paths(res.paths) == []
    assert res.cost == pytest.approx(world.team_cost(res.paths), abs=1e-9)
    assert res.solve_s >= 0.0
    assert res.gap >= 0.0


# -- hand-worked worlds -------------------------------------------------------------------

def test_two_clusters_each_robot_takes_its_own():
    # r0 at 0 with tasks at 1, 2; r1 at 10 with tasks at 11, 12: each robot sweeps its own
    # pair outwards, 1 + 1 each; giving all to one robot costs 2 + 9 + 1 = 12.
    w = mt([[0, 0], [10, 0]], [[1, 0], [2, 0], [11, 0], [12, 0]], max_tasks=4)
    res = solve_mt(w)
    assert res.status == "optimal" and res.gap == 0.0
    assert res.paths == [(0, 1), (2, 3)]
    assert res.cost == pytest.approx(4.0)
    assert_sound(w, res)


def test_capacity_forces_the_far_robot_in():
    # All tasks next to r0, r1 100 away. L_t = 4: r0 does all, 1 + 1 + 1 + 1 = 4.
    # L_t = 2: r0 takes 1, 2 (cost 2), r1 must take two: 100 -> 4 -> 3, 96 + 1 = 97; total 99.
    robots, tasks = [[0, 0], [100, 0]], [[1, 0], [2, 0], [3, 0], [4, 0]]
    loose = solve_mt(mt(robots, tasks, 4))
    assert loose.status == "optimal"
    assert loose.paths == [(0, 1, 2, 3), ()]
    assert loose.cost == pytest.approx(4.0)
    tight = solve_mt(mt(robots, tasks, 2))
    assert tight.status == "optimal"
    assert tight.paths == [(0, 1), (3, 2)]
    assert tight.cost == pytest.approx(99.0)


def test_open_path_order_and_idle_robot():
    # r0 at 0 with tasks at -1, 1, 2: -1 first then 1, 2 costs 1 + 2 + 1 = 4 (1, 2, -1 costs 5);
    # the task at 49 goes to r1 at 50 (cost 1). No return to the start: total 5.
    w = mt([[0, 0], [50, 0]], [[-1, 0], [1, 0], [2, 0], [49, 0]], max_tasks=4)
    res = solve_mt(w)
    assert res.status == "optimal"
    assert res.paths == [(0, 1, 2), (3,)]
    assert res.cost == pytest.approx(5.0)
    # a third robot far away stays idle
    w3 = mt([[0, 0], [50, 0], [500, 500]], [[-1, 0], [1, 0], [2, 0], [49, 0]], max_tasks=4)
    res3 = solve_mt(w3)
    assert res3.paths == [(0, 1, 2), (3,), ()]
    assert res3.cost == pytest.approx(5.0)


# -- against brute force ------------------------------------------------------------------

def _tiny_worlds(seed=2024, count=30):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        R = int(rng.integers(1, 4))
        T = int(rng.integers(1, 7))
        need = -(-T // R)                                 # ceil(T / R): the least feasible L_t
        if k % 3 == 0:
            L = need                                      # tight capacity
        else:
            L = int(rng.integers(need, max(need, 5) + 1))
        side = float(rng.choice([5.0, 20.0]))
        out.append(generate(R, T, side=side, variant="mt", max_tasks=L, seed=int(rng.integers(1 << 30))))
    return out


@pytest.mark.parametrize("world", _tiny_worlds(), ids=lambda w: f"{w.n_robots}x{w.n_tasks}L{w.max_tasks}")
def test_matches_brute_force(world):
    bf_paths, bf_cost = brute_force_mt(world)
    assert world.check_paths(bf_paths) == []
    res = solve_mt(world)
    assert res.status == "optimal"
    assert res.cost == pytest.approx(bf_cost, abs=1e-6)
    assert_sound(world, res)


@pytest.mark.heavy
def test_matches_brute_force_on_many_tiny_worlds():
    worlds = _tiny_worlds(seed=7, count=300)
    for world in worlds:
        bf_paths, bf_cost = brute_force_mt(world)
        res = solve_mt(world)
        assert res.status == "optimal", world.meta
        assert res.cost == pytest.approx(bf_cost, abs=1e-6), world.meta
        assert_sound(world, res)
    assert len(worlds) == 300


def test_tight_capacity_worlds_match_brute_force():
    # L_t * N_r == N_t exactly, and L_t < N_t / N_r + 1: every robot is (nearly) full.
    for seed in range(6):
        w = generate(2, 6, side=10.0, variant="mt", max_tasks=3, seed=seed)
        _, bf = brute_force_mt(w)
        res = solve_mt(w)
        assert res.status == "optimal"
        assert res.cost == pytest.approx(bf, abs=1e-6)
        assert all(len(p) == 3 for p in res.paths)


@pytest.mark.parametrize("seed", range(5))
def test_max_tasks_one_is_the_st_optimum(seed):
    w = generate(6, 5 if seed % 2 else 6, side=15.0, variant="mt", max_tasks=1, seed=seed)
    _, h_cost = hungarian(w)
    res = solve_mt(w)
    assert res.status == "optimal"
    assert res.cost == pytest.approx(h_cost, abs=1e-6)
    assert all(len(p) <= 1 for p in res.paths)
    # an ST world is the same problem
    st = World(w.robots, w.tasks, "st", 1)
    assert solve_mt(st).cost == pytest.approx(h_cost, abs=1e-6)


def test_pruning_is_exact_on_medium_worlds():
    # too big for brute force: the pruned model (LP cuts, restricted MILP, reduced-cost
    # fixing) must agree with the plain layered MILP over all arcs.
    for seed in range(3):
        w = generate(5, 13, side=20.0, variant="mt", max_tasks=3, seed=100 + seed)
        fast = solve_mt(w, method="arcs")
        plain = solve_mt(w, prune=False)
        routes = solve_mt(w)
        assert fast.status == plain.status == routes.status == "optimal"
        assert fast.cost == pytest.approx(plain.cost, abs=1e-6)
        assert routes.cost == pytest.approx(plain.cost, abs=1e-6)
        assert fast.extra["arcs"] <= fast.extra["arcs_full"]
        assert_sound(w, fast)
        assert_sound(w, routes)


def test_a_proven_optimum_is_the_solution_handed_back():
    """HiGHS can prove an optimum yet return its start solution: on world 71 of the shipped
    dev set, started from the allocation of cost 99.07, HiGHS proved 96.33 and handed back
    the start. The MILP step must return the allocation with the proven objective (the
    exact situation of solve_mt's last step: LP bound, reduced-cost fixing, warm MILP)."""
    from swarm.learn import data
    from swarm.optimal_mt import _Arcs, _keep, _lp_bound, _solve_mip
    w = data.dev_set(100).world(71)
    start = [(9, 8), (4,), (), (6, 2, 7), (3, 1, 5, 0)]
    plain = solve_mt(w, prune=False)
    assert plain.status == "optimal" and w.team_cost(start) > plain.cost + 1.0
    arcs = _Arcs(w)
    _, lower, d, _ = _lp_bound(arcs, w.team_cost(start), None)
    inc = arcs.incumbent_mask(start)
    keep = _keep(lower, d, w.team_cost(start), inc)
    arcs.subset(keep)
    r = _solve_mip(w, arcs, inc[keep], None, None, {})
    assert r["proven"] and r["cost"] == pytest.approx(plain.cost, abs=1e-6)
    assert r["cost"] == pytest.approx(w.team_cost(r["paths"]), abs=1e-9)
    # and the whole solver, started from that allocation
    fast = solve_mt(w, warm_start=start)
    assert fast.status == "optimal" and fast.cost == pytest.approx(plain.cost, abs=1e-6)
    assert_sound(w, fast)


def _cuts_needed(world):
    from swarm.optimal_mt import _Arcs, _lp_bound
    arcs = _Arcs(world)
    _lp_bound(arcs, math.inf, None)
    return len(arcs.cuts2) + len(arcs.cuts3)


def test_worlds_that_need_the_elimination_cuts():
    # these worlds' LPs violate 2-cycle and 3-cycle cuts (checked below), so the cuts are
    # exercised: the optimum must still match brute force / the plain layered MILP
    for seed in (201, 205):
        w = generate(2, 8, side=20.0, variant="mt", max_tasks=4, seed=seed)
        assert _cuts_needed(w) > 0
        res = solve_mt(w)
        assert res.status == "optimal"
        assert res.cost == pytest.approx(brute_force_mt(w, max_tasks_bf=8)[1], abs=1e-6)
    for seed in (204, 205):
        w = generate(4, 12, side=20.0, variant="mt", max_tasks=5, seed=seed)
        assert _cuts_needed(w) > 0
        res = solve_mt(w)
        assert res.cost == pytest.approx(solve_mt(w, prune=False).cost, abs=1e-6)
        assert_sound(w, res)


# -- API, warm start, edge cases --------------------------------------------------------

def test_optimal_dispatches_mt_and_reports_extra():
    w = generate(4, 10, side=20.0, variant="mt", max_tasks=4, seed=7)
    res = optimal(w)
    assert res.status == "optimal" and res.optimal
    assert res.solver in ("highs", "cbc", "highs-lp")
    for key in ("heuristic_cost", "method", "lower_bound"):
        assert key in res.extra
    arcs = optimal(w, method="arcs")
    for key in ("heuristic_cost", "arcs_full", "arcs"):
        assert key in arcs.extra
    assert arcs.cost == pytest.approx(res.cost, abs=1e-6)
    assert res.extra["heuristic_cost"] >= res.cost - 1e-9
    assert math.isfinite(res.objective)
    assert res.objective == pytest.approx(res.cost, abs=1e-6)
    d = res.to_dict()
    assert d["status"] == "optimal" and len(d["paths"]) == 4


def test_warm_start_used_and_validated():
    w = generate(4, 9, side=20.0, variant="mt", max_tasks=3, seed=3)
    ref = solve_mt(w)
    again = solve_mt(w, warm_start=ref.paths)
    assert again.status == "optimal"
    assert again.cost == pytest.approx(ref.cost, abs=1e-9)
    assert again.extra["warm_start_cost"] == pytest.approx(ref.cost)
    bad = [tuple(range(w.n_tasks))] + [()] * (w.n_robots - 1)     # over capacity
    with pytest.raises(ValueError, match="warm_start is not a feasible allocation"):
        solve_mt(w, warm_start=bad)


def test_heuristic_is_feasible_upper_bound():
    w = generate(5, 15, side=30.0, variant="mt", max_tasks=3, seed=11)
    paths, cost = heuristic_mt(w, time_budget=0.05)
    assert w.check_paths(paths) == []
    assert cost >= solve_mt(w).cost - 1e-9


def test_edge_cases():
    # a single task, a single robot
    w = mt([[0, 0]], [[3, 4]], max_tasks=1)
    res = solve_mt(w)
    assert res.status == "optimal" and res.paths == [(0,)] and res.cost == pytest.approx(5.0)
    # tasks on top of robots, duplicated positions: zero cost, still feasible
    w = mt([[1, 1], [2, 2]], [[1, 1], [1, 1], [2, 2]], max_tasks=2)
    res = solve_mt(w)
    assert res.status == "optimal" and res.cost == pytest.approx(0.0, abs=1e-9)
    assert_sound(w, res)
    # more robots than tasks, L_t larger than N_t
    w = generate(5, 2, side=10.0, variant="mt", max_tasks=6, seed=1)
    res = solve_mt(w)
    assert res.cost == pytest.approx(brute_force_mt(w)[1], abs=1e-6)
    assert sum(1 for p in res.paths if p) <= 2
    # infeasible capacity is rejected when the world is built
    with pytest.raises(ValueError, match="capacity"):
        mt([[0, 0]], [[1, 0], [2, 0], [3, 0]], max_tasks=2)
    with pytest.raises(ValueError, match="tiny worlds"):
        brute_force_mt(generate(3, 9, side=10.0, variant="mt", max_tasks=3, seed=0))


def test_time_limit_is_not_reported_optimal():
    w = generate(20, 60, side=40.0, variant="mt", max_tasks=4, seed=5)
    res = solve_mt(w, time_limit=0.05)
    assert res.status != "optimal" and not res.optimal
    assert res.status == "time_limit"
    assert_sound(w, res)                      # the incumbent is a full, feasible allocation
    assert 0.0 <= res.gap <= 1.0
    assert res.extra["lower_bound"] <= res.cost + 1e-9
    assert res.gap == pytest.approx((res.cost - res.extra["lower_bound"]) / res.cost, abs=1e-9)
    assert res.solve_s < 10.0


def test_moderate_time_limit_semantics():
    # whichever way it ends, the status, gap and bound must be consistent
    w = generate(20, 80, side=40.0, variant="mt", max_tasks=4, seed=9)
    res = solve_mt(w, time_limit=1.5)
    assert_sound(w, res)
    assert res.status in ("optimal", "time_limit")
    if res.status == "optimal":
        assert res.gap == 0.0
    else:
        assert res.gap > 0.0
        assert res.extra["lower_bound"] < res.cost
    assert res.solve_s < 15.0


def test_cbc_fallback(monkeypatch):
    import pulp

    import swarm.optimal_mt as mod
    if not pulp.PULP_CBC_CMD(msg=False).available():
        pytest.skip("CBC not available")
    monkeypatch.setattr(mod, "pulp_solver", lambda time_limit=None, threads=None: pulp.PULP_CBC_CMD(msg=False))
    for seed in range(3):
        w = generate(3, 6, side=10.0, variant="mt", max_tasks=3, seed=seed)
        res = mod.solve_mt(w, heuristic_s=0.0, method="arcs")
        assert res.status == "optimal" and res.solver in ("cbc", "highs-lp")
        assert res.cost == pytest.approx(brute_force_mt(w)[1], abs=1e-6)
    w = generate(8, 20, side=20.0, variant="mt", max_tasks=3, seed=4)
    res = mod.solve_mt(w, method="arcs")
    assert res.status == "optimal"
    assert res.cost == pytest.approx(solve_mt(w).cost, abs=1e-6)


@pytest.mark.parametrize("scale", [1e-9, 1e-7, 1e8])
def test_the_optimum_does_not_depend_on_the_unit_of_length(scale):
    """The solvers' tolerances are absolute: a world of tiny or huge distances is solved in
    units of its longest cost, and reported in its own."""
    g = np.random.default_rng(2)
    st = World(robots=g.random((6, 2)), tasks=g.random((6, 2)))
    mt = World(robots=g.random((3, 2)), tasks=g.random((7, 2)), variant="mt", max_tasks=3)
    for w in (st, mt):
        ref = optimal(w)
        small = optimal(World(robots=w.robots * scale, tasks=w.tasks * scale, variant=w.variant,
                              max_tasks=w.max_tasks))
        assert small.status == "optimal"
        assert small.cost == pytest.approx(ref.cost * scale, rel=1e-9)
        assert small.objective == pytest.approx(ref.objective * scale, rel=1e-6)
        if w.variant == "mt":
            assert small.extra["lower_bound"] == pytest.approx(ref.extra["lower_bound"] * scale, rel=1e-6)
        else:
            assert small.extra["hungarian_cost"] == pytest.approx(small.cost, rel=1e-12)


def test_a_small_world_far_from_the_origin_is_solved_where_it_lies():
    """Solved in units of its longest cost, from its own corner: its coordinates in those
    units stay inside the bounds a world may have."""
    g = np.random.default_rng(5)
    w = World(robots=9e8 + g.random((3, 2)) * 1e-3, tasks=9e8 + g.random((6, 2)) * 1e-3, variant="mt", max_tasks=3)
    res = optimal(w)
    assert res.status == "optimal"
    assert res.cost == pytest.approx(brute_force_mt(w)[1], rel=1e-9)
