"""The route-based exact MT optimum (swarm.optimal_mt_routes): pricing, enumeration, cuts and
statuses, against brute force and the layered MILP (solve_mt(method="arcs"))."""

import itertools
import math

import numpy as np
import pytest

from swarm.optimal_mt import brute_force_mt, solve_mt
from swarm.optimal_mt_routes import _Costs, _enumerate, _Master, _price, solve_routes
from swarm.world import generate


def _all_routes(costs, K):
    """(robot, path, cost) of every elementary route of 1..K tasks (tiny worlds)."""
    out = []
    for i in range(costs.R):
        for n in range(1, K + 1):
            for p in itertools.permutations(range(costs.T), n):
                out.append((i, p, costs.path_cost(i, p)))
    return out


def _greedy(world):
    """A feasible but poor allocation: tasks dealt out in index order."""
    R, L = world.n_robots, world.max_tasks
    paths = [[] for _ in range(R)]
    for j in range(world.n_tasks):
        paths[j // L].append(j)
    return [tuple(p) for p in paths]


def _brute(costs, K):
    """The optimum over arbitrary per-robot costs by a DP over (robot, covered set)."""
    R, T = costs.R, costs.T
    best = [{0: 0.0} for _ in range(R)]
    for i, p, c in _all_routes(costs, K):
        m = sum(1 << j for j in p)
        if c < best[i].get(m, math.inf):
            best[i][m] = c
    f = {0: 0.0}
    for i in range(R):
        g = {}
        for done, c0 in f.items():
            for m, c in best[i].items():
                if m & done == 0 and c0 + c < g.get(done | m, math.inf):
                    g[done | m] = c0 + c
        f = g
    return f.get((1 << T) - 1, math.inf)


@pytest.mark.parametrize("seed", range(6))
def test_closed_form_pricing_is_exact(seed):
    # every robot's least reduced cost over all elementary routes, for arbitrary duals
    rng = np.random.default_rng(seed)
    w = generate(3, 7, side=10.0, variant="mt", max_tasks=4, seed=seed)
    costs = _Costs.of(w)
    pi = rng.normal(4.0, 3.0, size=w.n_tasks)
    mu = -np.abs(rng.normal(0.0, 2.0, size=w.n_robots))
    for K in (1, 2, 3, 4):
        least, vals, tasks = _price(costs, pi, mu, K)
        want = np.full(w.n_robots, math.inf)
        for i, p, c in _all_routes(costs, K):
            want[i] = min(want[i], c - pi[list(p)].sum() - mu[i])
        assert least == pytest.approx(want, abs=1e-9)
        # the candidates are real routes with the reduced cost they claim
        for i in range(w.n_robots):
            cs = np.flatnonzero(np.isfinite(vals[i]))
            cs = np.concatenate([cs[:30], cs[-30:]])
            for c, row in zip(cs, tasks(np.full(len(cs), i), cs)):
                p = [int(j) for j in row if j >= 0]
                assert len(set(p)) == len(p) <= K
                assert vals[i, c] == pytest.approx(costs.path_cost(i, p) - pi[p].sum() - mu[i], abs=1e-9)


def test_enumeration_finds_every_route_under_the_threshold():
    rng = np.random.default_rng(3)
    w = generate(2, 6, side=10.0, variant="mt", max_tasks=4, seed=3)
    costs = _Costs.of(w)
    pi = rng.normal(5.0, 2.0, size=w.n_tasks)
    mu = np.array([-1.0, 0.0])
    thr = np.array([2.0, 0.5])
    r, t, v = _enumerate(costs, pi, mu, 4, thr, None)
    got = {(int(i), tuple(sorted(int(j) for j in row if j >= 0))): float(x) for i, row, x in zip(r, t, v)}
    want = {}
    for i, p, c in _all_routes(costs, 4):
        rc = c - pi[list(p)].sum() - mu[i]
        key = (i, tuple(sorted(p)))
        if rc <= thr[i] and rc < want.get(key, math.inf):
            want[key] = rc
    assert set(got) == set(want)
    for k in want:
        assert got[k] == pytest.approx(want[k], abs=1e-9)


def _tiny(seed, count):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        R = int(rng.integers(1, 4))
        T = int(rng.integers(1, 8))
        need = -(-T // R)
        L = int(rng.integers(need, max(need, 6) + 1))
        yield generate(R, T, side=float(rng.choice([5.0, 20.0])), variant="mt", max_tasks=L,
                       seed=int(rng.integers(1 << 30)))


@pytest.mark.parametrize("world", list(_tiny(11, 25)), ids=lambda w: f"{w.n_robots}x{w.n_tasks}L{w.max_tasks}")
def test_from_a_poor_incumbent_matches_brute_force(world):
    # the greedy start forces column generation, enumeration and the MILP to do the work
    # (L_t > 4 exercises the labelling pricing)
    _, bf = brute_force_mt(world)
    out = solve_routes(world, _greedy(world))
    assert out["status"] == "optimal"
    assert out["cost"] == pytest.approx(bf, abs=1e-6)
    assert world.check_paths(out["paths"]) == []
    assert out["lower_bound"] <= bf + 1e-6
    res = solve_mt(world)
    assert res.status == "optimal" and res.cost == pytest.approx(bf, abs=1e-6)


def test_per_robot_costs_and_forbidden_arcs():
    # per-robot speeds (robot 1 drives at half speed) and forbidden arcs (inf) go through _Costs
    w = generate(3, 7, side=10.0, variant="mt", max_tasks=3, seed=5)
    first = np.asarray(w.robot_task, dtype=float).copy()
    step = np.broadcast_to(np.asarray(w.task_task, dtype=float), (3, 7, 7)).copy()
    first[1] *= 2.0
    step[1] *= 2.0
    first[0, :3] = np.inf                         # robot 0 may not start at tasks 0..2
    step[2, :, 4] = np.inf                        # robot 2 may never drive to task 4
    costs = _Costs(first, step)
    start = [(3, 4, 5), (6, 0), (1, 2)]
    assert math.isfinite(sum(costs.path_cost(i, p) for i, p in enumerate(start)))
    out = solve_routes(w, start, costs=costs)
    assert out["status"] == "optimal"
    assert out["cost"] == pytest.approx(_brute(costs, 3), abs=1e-6)
    paths = out["paths"]
    assert not paths[0] or paths[0][0] >= 3
    assert 4 not in paths[2]


def test_subset_row_cuts_are_used_and_the_optimum_agrees_with_the_layered_milp():
    # capacity-tight worlds (N_r L_t = N_t) have fractional LPs that subset-row cuts tighten
    used = 0
    for seed in range(3):
        w = generate(6, 24, side=40.0, variant="mt", max_tasks=4, seed=300 + seed)
        out = solve_routes(w, _greedy(w))
        arcs = solve_mt(w, method="arcs")
        assert out["status"] == arcs.status == "optimal"
        assert out["cost"] == pytest.approx(arcs.cost, abs=1e-6)
        assert out["lp_bound"] <= arcs.cost + 1e-6
        used += out["cuts"]
        if out["cuts"]:
            assert out["lp_bound"] >= out["lp_bound_nocuts"] - 1e-9
    assert used > 0


def test_subset_row_cut_rows_and_penalties_agree():
    m = _Master(3, 8, 4, 1)
    routes = [(0, (0, 1, 2), 1.0), (1, (2, 3), 1.0), (2, (4, 5, 6, 7), 1.0), (0, (1, 5), 1.0)]
    m.add(routes)
    m.add_cuts([(0, 1, 2), (1, 2, 5)])
    sigma = np.array([-1.0, -0.5])
    t = np.array([[0, 1, 2, -1], [2, 3, -1, -1], [4, 5, 6, 7], [1, 5, -1, -1]])
    # route 0 enters both cuts (0,1,2 and 1,2), route 3 the second (1,5), the others none
    assert m.penalty(t, sigma) == pytest.approx([1.5, 0.0, 0.0, 0.5])
    m.add([(1, (1, 2, 7), 1.0)])                 # a column added after the cuts enters both
    assert m._cut_rows_of((1, 2, 7)) == [0, 1]


def test_time_limit_is_honest():
    w = generate(20, 80, side=40.0, variant="mt", max_tasks=4, seed=9)
    for limit in (0.05, 1.0):
        res = solve_mt(w, time_limit=limit)
        assert res.status == "time_limit" and not res.optimal
        assert w.check_paths(res.paths) == []
        lb = res.extra["lower_bound"]
        assert lb <= res.cost + 1e-9
        assert res.gap == pytest.approx((res.cost - lb) / res.cost, abs=1e-9)
        assert 0.0 < res.gap <= 1.0
        assert res.solve_s < limit + 10.0


def test_unknown_method_is_rejected():
    w = generate(2, 3, side=10.0, variant="mt", max_tasks=2, seed=0)
    with pytest.raises(ValueError, match="method"):
        solve_mt(w, method="magic")
