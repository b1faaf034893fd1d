"""ST-SR-IA algorithms: worlds worked by hand, the authors' ACALM, properties over random worlds."""

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from swarm import World, generate, optimal, solve
from swarm.algorithms import get
from swarm.algorithms.acalm import initial_losses
from swarm.algorithms.protocol import Inbox
from swarm.engine import params_for
from swarm.views import team_view

ST_ALGORITHMS = ("cbaa", "gcaa", "acalm")

# r0 at 0, r1 at 2 on a line; t0 at 1 (both 1 away), t1 at -2 (2 from r0, 4 from r1).
# Greedy bidders tie on t0 and give it to r0 (lower index): cost 1 + 4 = 5.
# ACALM: r0 loses 1 if denied t0, r1 loses 3, so r1 wins t0 and r0 takes t1: cost 3, optimal.
TWO_ROBOTS = World(robots=[[0, 0], [2, 0]], tasks=[[1, 0], [-2, 0]])


@pytest.mark.parametrize("algorithm, paths, cost, iterations", [
    ("cbaa", [(0,), (1,)], 5.0, 2),
    ("gcaa", [(0,), (1,)], 5.0, 2),
    ("acalm", [(1,), (0,)], 3.0, 2),
])
def test_two_robots_by_hand(algorithm, paths, cost, iterations):
    r = solve(TWO_ROBOTS, algorithm)
    assert r.paths == paths and r.cost == pytest.approx(cost) and r.iterations == iterations
    assert r.converged
    assert optimal(TWO_ROBOTS).cost == pytest.approx(3.0)


def test_acalm_losses_by_hand():
    # rewards for one robot: t2 > t0 > t1 (K - d); losses are the gaps, last one inf (4.4).
    order, loss, options = initial_losses(np.array([[9.0, 4.0, 10.0]]), n_robots=3)
    assert order.tolist() == [[2, 0, 1]]
    assert loss.tolist() == [[5.0, np.inf, 1.0]]
    assert options.tolist() == [3]
    # more robots than tasks: the idle alternative (reward 0) ends the vector
    _, loss_idle, _ = initial_losses(np.array([[9.0, 4.0, 10.0]]), n_robots=4)
    assert loss_idle.tolist() == [[5.0, 4.0, 1.0]]
    # a task the robot cannot do (reward -inf) is never in its walk: its last task is t0
    order, loss, options = initial_losses(np.array([[9.0, -np.inf, 10.0]]), n_robots=3)
    assert order.tolist() == [[2, 0, 1]] and options.tolist() == [2]
    assert loss.tolist() == [[np.inf, -np.inf, 1.0]]


def test_three_robots_loss_propagation_by_hand():
    # Three robots want t0 first. Losing it costs r0 little, so it must move on;
    # the answer is the optimum, which ACALM finds here.
    w = World(robots=[[0, 0], [1, 0], [2, 0]], tasks=[[1, 0.5], [-3, 0], [5, 0]])
    r, o = solve(w, "acalm"), optimal(w)
    assert r.converged and not w.check_paths(r.paths)
    assert r.cost == pytest.approx(o.cost)


REFERENCE = json.loads((Path(__file__).parent / "data" / "acalm_reference.json").read_text())


@pytest.mark.parametrize("case", REFERENCE["cases"], ids=lambda c: f"n{len(c['robots'])}")
def test_acalm_equals_the_authors_code(case):
    """Same assignment and iteration count as the authors' notebook on complete graphs."""
    w = World(robots=case["robots"], tasks=case["tasks"])
    r = solve(w, "acalm")
    assert r.converged
    assert [list(p) for p in r.paths] == case["paths"]
    assert r.iterations == case["iterations"]


def _check_conflict_free(algorithm, graph, seeds, shapes):
    for seed in seeds:
        for n_r, n_t in shapes:
            w = generate(n_r, n_t, graph=graph, seed=seed)
            r = solve(w, algorithm)
            assert r.converged, (algorithm, graph, seed)
            assert w.check_paths(r.paths) == [], (algorithm, graph, seed)
            assert all(len(p) <= 1 for p in r.paths)


@pytest.mark.parametrize("graph", ["complete", "ring", "line", "disk", "random"])
@pytest.mark.parametrize("algorithm", ST_ALGORITHMS)
def test_conflict_free_on_every_graph(algorithm, graph):
    _check_conflict_free(algorithm, graph, range(8), ((7, 7), (9, 6)))


@pytest.mark.heavy
@pytest.mark.parametrize("graph", ["complete", "ring", "line", "disk", "random"])
@pytest.mark.parametrize("algorithm", ST_ALGORITHMS)
def test_conflict_free_on_every_graph_over_many_bigger_worlds(algorithm, graph):
    _check_conflict_free(algorithm, graph, range(8, 40), ((7, 7), (9, 6), (20, 20), (30, 18), (45, 45)))


world_strategy = st.builds(
    lambda n, extra, seed, graph: generate(n + extra, n, graph=graph, seed=seed),
    st.integers(1, 10), st.integers(0, 3), st.integers(0, 10_000),
    st.sampled_from(["complete", "ring", "disk"]))


def _check_properties(w):
    opt = optimal(w)
    assert w.check_paths(opt.paths) == []
    for algorithm in ST_ALGORITHMS:
        r = solve(w, algorithm)
        assert r.converged
        assert w.check_paths(r.paths) == []                        # each task once, <= 1 per robot
        assert r.cost == pytest.approx(w.team_cost(r.paths))        # cost recomputed from paths
        assert opt.cost <= r.cost + 1e-9                            # optimum is a lower bound
        again = solve(w, algorithm)
        assert again.paths == r.paths and again.iterations == r.iterations


@settings(max_examples=40, deadline=None)
@given(world_strategy)
def test_properties_over_random_worlds(w):
    _check_properties(w)


@pytest.mark.heavy
@settings(max_examples=600, deadline=None)
@given(world_strategy)
def test_properties_over_many_random_worlds(w):
    _check_properties(w)


def test_acalm_survivors_take_up_a_task_freed_after_they_walked():
    """Robot 3 crashes at iteration 24 (seed 14) and the survivors forget it. A survivor
    that loses its task after the release, its walk already past the freed task, must
    walk again: without that it stays idle beside the free task, for good."""
    w = generate(12, 11, seed=14)
    alg = get("acalm")
    state = alg.init(team_view(w, params_for(w, None)))
    heard = np.ones((12, 12), dtype=bool)
    for iteration in range(1, 200):
        if iteration == 24:
            heard[:, 3] = False
            state = alg.forget(state, [3])
        state = alg.select(state)
        state = alg.consensus(state, Inbox(alg.outgoing(state), heard))
    paths = alg.assignment(state)
    survivors = [p for i, p in enumerate(paths) if i != 3]
    assert sorted(j for p in survivors for j in p) == list(range(11))


def test_timeout_is_reported_not_hidden():
    w = generate(30, 30, seed=1)
    r = solve(w, "acalm", max_iterations=2)
    assert not r.converged and r.iterations == 2


def test_acalm_beats_cbaa_on_average():
    pct = {a: [] for a in ST_ALGORITHMS}
    for seed in range(25):
        w = generate(15, 15, seed=seed)
        o = optimal(w).cost
        for a in ST_ALGORITHMS:
            pct[a].append(o / solve(w, a).cost)
    assert np.median(pct["acalm"]) > 0.95
    assert np.mean(pct["acalm"]) > np.mean(pct["cbaa"]) and np.mean(pct["acalm"]) > np.mean(pct["gcaa"])
