"""CBBA (swarm.algorithms.cbba) and its consensus table (swarm.algorithms.bundle_consensus)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import swarm
from swarm import World, algorithms
from swarm.algorithms import bundle_consensus as bc
from swarm.algorithms.bundle_consensus import LEAVE, RESET, UPDATE, table_actions
from swarm.algorithms.protocol import NO_ROBOT, Bids, Inbox, RobotMachine
from swarm.views import params_for, robot_view, team_view
from swarm.world import generate, generate_mt

NONE = NO_ROBOT


def _run_states(world: World, iterations: int):
    """(state after select, state after consensus) for each of the first iterations."""
    alg = algorithms.get("cbba")
    st = alg.init(team_view(world, params_for(world)))
    heard = None if world.is_complete_graph else world.adjacency.astype(bool)
    out = []
    for _ in range(iterations):
        sel = alg.select(st)
        st = alg.consensus(sel, Inbox(alg.outgoing(sel), heard))
        out.append((sel, st))
    return out


# -- hand-worked worlds ----------------------------------------------------------------

def test_hand_worked_symmetric_line():
    """r0 at x=0, r1 at x=10, tasks at x = 1, 2, 9, 8 (all on the x axis), L_t = 4.

    K = 22 (max d_ij 9 + max task-task 8 < 22). Robot 0 adds t0 (Delta D 1, bid 21),
    t1 (appended, Delta D 1, raw 21, cap 21 -> 21), t3 (appended, Delta D 6 -> 16),
    t2 (appended, Delta D 1 -> raw 21, capped to 16): bundle [0, 1, 3, 2], bids
    [21, 21, 16, 16]. Robot 1 symmetrically: bundle [2, 3, 1, 0], bids [21, 21, 16, 16].
    Consensus: t0, t1 go to r0 (21 > 16), t2, t3 to r1. Robot 0 lost t3 at bundle
    position 2 and releases t3 and t2 (both already r1's, nothing to reset); robot 1
    releases t1, t0. Iteration 2 changes nothing (appending t3 to r0 gives 16 < 21), so
    the answer is [(0, 1), (2, 3)], cost 4 (the optimum), after 1 iteration.
    """
    w = World([[0, 0], [10, 0]], [[1, 0], [2, 0], [9, 0], [8, 0]], variant="mt", max_tasks=4)
    assert w.reward_constant() == 22.0
    (sel, st), = _run_states(w, 1)
    assert sel.bundle.tolist() == [[0, 1, 3, 2], [2, 3, 1, 0]]
    assert sel.path.tolist() == [[0, 1, 3, 2], [2, 3, 1, 0]]
    assert sel.bids.tolist() == [[21, 21, 16, 16], [21, 21, 16, 16]]
    assert st.z.tolist() == [[0, 0, 1, 1], [0, 0, 1, 1]]
    assert st.y.tolist() == [[21, 21, 21, 21]] * 2
    assert st.bundle.tolist() == [[0, 1, -1, -1], [2, 3, -1, -1]]
    r = swarm.solve(w, "cbba")
    assert r.paths == [(0, 1), (2, 3)] and r.converged and r.iterations == 1
    assert r.cost == pytest.approx(4.0)
    assert swarm.optimal(w).cost == pytest.approx(4.0)


def test_hand_worked_insertion_and_release():
    """r0 (0,0), r1 (10,0); tasks t0 (1,0), t1 (8,0), t2 (3,4), t3 (9,0); L_t = 4; K = 22.

    Robot 0: t0 (d 1, bid 21); then t2 appended (|t0 t2| = sqrt 20 = 4.472, bid 17.528;
    t1 would cost 7, t3 8); then t1 appended (|t2 t1| = sqrt 41 = 6.403, bid 15.597;
    inserting it between t0 and t2 would add 8.93); then t3 appended (|t1 t3| = 1, raw 21,
    capped at 15.597). Bundle [0, 2, 1, 3], path [0, 2, 1, 3].
    Robot 1: t3 (bid 21), t1 appended (Delta D 1; before t3 it would add 2), t2 appended
    (6.403 -> 15.597), t0 appended (4.472, raw 17.528, capped at 15.597).
    Consensus: r0 wins t0 (21 > 15.6) and t2 (17.5 > 15.6); r1 wins t1 and t3 (21).
    Robot 0 loses t1 at position 2 and releases t1 and t3; robot 1 loses t2 at
    position 2 and releases t2, t0. No later bid beats the winners: [(0, 2), (3, 1)],
    cost (1 + sqrt 20) + (1 + 1), optimal.
    """
    w = World([[0, 0], [10, 0]], [[1, 0], [8, 0], [3, 4], [9, 0]], variant="mt", max_tasks=4)
    (sel, st), = _run_states(w, 1)
    assert sel.bundle.tolist() == [[0, 2, 1, 3], [3, 1, 2, 0]]
    assert sel.path.tolist() == [[0, 2, 1, 3], [3, 1, 2, 0]]
    np.testing.assert_allclose(sel.bids, [[21, 22 - math.sqrt(20), 22 - math.sqrt(41), 22 - math.sqrt(41)],
                                          [21, 21, 22 - math.sqrt(41), 22 - math.sqrt(41)]])
    assert st.z.tolist() == [[0, 1, 0, 1]] * 2
    assert st.path.tolist() == [[0, 2, -1, -1], [3, 1, -1, -1]]
    r = swarm.solve(w, "cbba")
    assert r.paths == [(0, 2), (3, 1)] and r.iterations == 1
    assert r.cost == pytest.approx(3 + math.sqrt(20))
    assert swarm.optimal(w).cost == pytest.approx(r.cost)


def test_bundle_release_resets_later_tasks():
    """Robot 0 of the world above learns that robot 1 bids 30 on t2 (its bundle position 1):
    it keeps t0, drops t2, t1, t3, and resets t1 and t3 (still its own bids) to nobody,
    while t2 takes robot 1's bid."""
    w = World([[0, 0], [10, 0]], [[1, 0], [8, 0], [3, 4], [9, 0]], variant="mt", max_tasks=4)
    m = RobotMachine(algorithms.get("cbba"), robot_view(w, 0))
    m.select()
    assert m.state.bundle.tolist() == [[0, 2, 1, 3]]
    msg = {"v": 1, "alg": "cbba", "run": "", "sender": 1, "round": 0,
           "fields": {"y": [0.0, 0.0, 30.0, 0.0], "z": [NONE, NONE, 1, NONE], "s": [0, 1]}}
    m.consensus({1: msg})
    st = m.state
    assert st.bundle.tolist() == [[0, -1, -1, -1]] and st.length.tolist() == [1]
    assert m.assignment() == (0,)
    assert st.z.tolist() == [[0, NONE, 1, NONE]]
    assert st.y.tolist() == [[21.0, 0.0, 30.0, 0.0]]
    assert st.s.tolist() == [[1, 1]]
    assert st.bids.tolist() == [[21.0, 0.0, 0.0, 0.0]]


def test_release_unit_keeps_other_winners_and_path_order():
    ids = np.array([0, 1])
    bundle = np.array([[3, 0, 2], [1, -1, -1]])
    path = np.array([[0, 3, 2], [1, -1, -1]])
    length = np.array([3, 1])
    z = np.array([[1, 0, 0, 0], [NONE, 1, NONE, NONE]])      # robot 0 lost t0 (position 1)
    y = np.array([[9.0, 5.0, 4.0, 7.0], [0.0, 6.0, 0.0, 0.0]])
    nb, nl, npath, ny, nz, nbar = bc.release(ids, bundle, length, path, y, z)
    assert nbar.tolist() == [1, 1]
    assert nb.tolist() == [[3, -1, -1], [1, -1, -1]] and nl.tolist() == [1, 1]
    assert npath.tolist() == [[3, -1, -1], [1, -1, -1]]
    # t2 (after the lost t0, still robot 0's) is reset; t0 keeps robot 1's bid.
    assert nz[0].tolist() == [1, 0, NONE, 0] and ny[0].tolist() == [9.0, 5.0, 0.0, 7.0]
    assert nz[1].tolist() == z[1].tolist() and ny[1].tolist() == y[1].tolist()


# -- the consensus table, row by row -----------------------------------------------------
# Receiver i = 0, sender k = 1, third robot m = 2, fourth robot n = 3, one task.
I, K, M, N = 0, 1, 2, 3


def _act(zk, zi, yk=5.0, yi=5.0, sk=None, si=None):
    sk = np.array(sk if sk is not None else [1, 1, 1, 1])
    si = np.array(si if si is not None else [1, 1, 1, 1])
    a = table_actions(np.array([I]), np.array([[yi]]), np.array([[zi]], dtype=np.int64),
                      si[None, :], K, np.array([yk]), np.array([zk], dtype=np.int64), sk)
    return int(a[0, 0])


NEW_M = dict(sk=[1, 1, 5, 1], si=[1, 1, 2, 1])      # s_km > s_im
OLD_M = dict(sk=[1, 1, 2, 1], si=[1, 1, 5, 1])      # s_im > s_km
EQ = dict(sk=[1, 1, 3, 3], si=[1, 1, 3, 3])         # same news of m and n
NEW_N = dict(sk=[1, 1, 1, 5], si=[1, 1, 1, 2])      # s_kn > s_in only
NEW_MN = dict(sk=[1, 1, 5, 5], si=[1, 1, 2, 2])
NEWN_OLDM = dict(sk=[1, 1, 2, 5], si=[1, 1, 5, 2])  # s_kn > s_in and s_im > s_km

TABLE_ROWS = [
    # (sender thinks, receiver thinks, yk, yi, timestamps, expected, row of Table I)
    (K, I, 6.0, 5.0, {}, UPDATE, "k/i: y_kj > y_ij -> update"),
    (K, I, 4.0, 5.0, {}, LEAVE, "k/i: y_kj < y_ij -> leave"),
    (K, I, 5.0, 5.0, {}, LEAVE, "k/i: tie goes to the lower index i=0 -> leave"),
    (K, K, 1.0, 5.0, {}, UPDATE, "k/k: update (even to a lower bid)"),
    (K, M, 4.0, 5.0, NEW_M, UPDATE, "k/m: s_km > s_im -> update"),
    (K, M, 6.0, 5.0, EQ, UPDATE, "k/m: y_kj > y_ij -> update"),
    (K, M, 4.0, 5.0, EQ, LEAVE, "k/m: neither -> leave"),
    (K, M, 5.0, 5.0, EQ, UPDATE, "k/m: tie, k=1 < m=2 -> update"),
    (K, NONE, 1.0, 0.0, {}, UPDATE, "k/none: update"),
    (I, I, 9.0, 5.0, {}, LEAVE, "i/i: leave"),
    (I, K, 9.0, 5.0, {}, RESET, "i/k: reset"),
    (I, M, 9.0, 5.0, NEW_M, RESET, "i/m: s_km > s_im -> reset"),
    (I, M, 9.0, 5.0, EQ, LEAVE, "i/m: otherwise leave"),
    (I, NONE, 9.0, 0.0, {}, LEAVE, "i/none: leave"),
    (M, I, 6.0, 5.0, NEW_M, UPDATE, "m/i: s_km > s_im and y_kj > y_ij -> update"),
    (M, I, 4.0, 5.0, NEW_M, LEAVE, "m/i: lower bid -> leave"),
    (M, I, 6.0, 5.0, EQ, LEAVE, "m/i: no newer news of m -> leave"),
    (M, K, 1.0, 5.0, NEW_M, UPDATE, "m/k: s_km > s_im -> update"),
    (M, K, 9.0, 5.0, EQ, RESET, "m/k: otherwise reset"),
    (M, M, 1.0, 5.0, NEW_M, UPDATE, "m/m: s_km > s_im -> update"),
    (M, M, 9.0, 5.0, EQ, LEAVE, "m/m: otherwise leave"),
    (M, N, 1.0, 5.0, NEW_MN, UPDATE, "m/n: s_km > s_im and s_kn > s_in -> update"),
    (M, N, 6.0, 5.0, NEW_M, UPDATE, "m/n: s_km > s_im and y_kj > y_ij -> update"),
    (M, N, 4.0, 5.0, NEW_M, LEAVE, "m/n: s_km > s_im, lower bid, no news of n -> leave"),
    (M, N, 9.0, 5.0, NEWN_OLDM, RESET, "m/n: s_kn > s_in and s_im > s_km -> reset"),
    (M, N, 9.0, 5.0, NEW_N, LEAVE, "m/n: s_kn > s_in but s_km = s_im -> leave"),
    (M, N, 9.0, 5.0, EQ, LEAVE, "m/n: no newer news -> leave"),
    (M, NONE, 1.0, 0.0, NEW_M, UPDATE, "m/none: s_km > s_im -> update"),
    (M, NONE, 1.0, 0.0, EQ, LEAVE, "m/none: otherwise leave"),
    (NONE, I, 0.0, 5.0, {}, LEAVE, "none/i: leave"),
    (NONE, K, 0.0, 5.0, {}, UPDATE, "none/k: update"),
    (NONE, M, 0.0, 5.0, NEW_M, UPDATE, "none/m: s_km > s_im -> update"),
    (NONE, M, 0.0, 5.0, EQ, LEAVE, "none/m: otherwise leave"),
    (NONE, NONE, 0.0, 0.0, {}, LEAVE, "none/none: leave"),
]


@pytest.mark.parametrize("zk,zi,yk,yi,stamps,expected,row", TABLE_ROWS, ids=[r[-1] for r in TABLE_ROWS])
def test_table_row(zk, zi, yk, yi, stamps, expected, row):
    assert _act(zk, zi, yk, yi, **stamps) == expected, row


def test_m_n_tie_goes_to_lower_index():
    """m/n with s_km > s_im, no news of n and equal bids: the lower of m and n wins."""
    assert _act(M, N, 5.0, 5.0, **NEW_M) == UPDATE          # sender's m = 2 < receiver's n = 3
    newer_n_as_m = dict(sk=[1, 1, 1, 5], si=[1, 1, 1, 2])  # now the sender names 3, fresh
    assert _act(N, M, 5.0, 5.0, **newer_n_as_m) == LEAVE    # 3 > 2: the receiver's 2 stays


def _reference_action(i, k, zk, zi, yk, yi, sk, si):
    """Table I written as plain nested ifs, one task at a time."""
    better = yk > yi or (yk == yi and zk < zi)
    if zk == k:
        if zi in (k, NONE):
            return UPDATE
        if zi == i:
            return UPDATE if better else LEAVE
        return UPDATE if (sk[zi] > si[zi] or better) else LEAVE
    if zk == i:
        if zi in (i, NONE):
            return LEAVE
        if zi == k:
            return RESET
        return RESET if sk[zi] > si[zi] else LEAVE
    if zk == NONE:
        if zi in (i, NONE):
            return LEAVE
        if zi == k:
            return UPDATE
        return UPDATE if sk[zi] > si[zi] else LEAVE
    m = zk
    newer_m = sk[m] > si[m]
    if zi == i:
        return UPDATE if newer_m and better else LEAVE
    if zi == k:
        return UPDATE if newer_m else RESET
    if zi in (m, NONE):
        return UPDATE if newer_m else LEAVE
    n = zi
    if newer_m and (sk[n] > si[n] or better):
        return UPDATE
    if sk[n] > si[n] and si[m] > sk[m]:
        return RESET
    return LEAVE


def test_table_matches_reference_on_random_inputs():
    rng = np.random.default_rng(7)
    n_robots, R, T = 5, 5, 40
    ids = np.arange(R)
    for trial in range(60):
        k = int(rng.integers(n_robots))
        who = np.append(np.arange(n_robots), NONE)
        z = rng.choice(who, size=(R, T))
        zk = rng.choice(who, size=T)
        y = rng.integers(0, 4, size=(R, T)).astype(float)       # small ints: many ties
        yk = rng.integers(0, 4, size=T).astype(float)
        s = rng.integers(0, 3, size=(R, n_robots))
        sk = rng.integers(0, 3, size=n_robots)
        got = table_actions(ids, y, z, s, k, yk, zk, sk)
        for r in range(R):
            if r == k:
                continue
            for j in range(T):
                want = _reference_action(r, k, zk[j], z[r, j], yk[j], y[r, j], sk, s[r])
                assert got[r, j] == want, (trial, r, j, k, zk[j], z[r, j])


def test_bundle_consensus_batch_equals_rows():
    """The whole-batch consensus equals each receiver processed as a batch of one."""
    rng = np.random.default_rng(3)
    n, T = 6, 12
    ids = np.arange(n)
    who = np.append(np.arange(n), NONE)
    y = rng.random((n, T)).round(1)
    z = rng.choice(who, size=(n, T))
    s = rng.integers(0, 4, size=(n, n))
    msgs = Bids(sender=ids, round=np.zeros(n, np.int64),
                fields={"y": rng.random((n, T)).round(1), "z": rng.choice(who, size=(n, T)),
                        "s": rng.integers(0, 4, size=(n, n))})
    heard = rng.random((n, n)) < 0.6
    np.fill_diagonal(heard, False)
    for h in (None, heard):
        Y, Z, S = bc.bundle_consensus(ids, y, z, s, Inbox(msgs, h))
        for r in range(n):
            rows_heard = (np.arange(n) != r) if h is None else h[r]
            sel = np.flatnonzero(rows_heard)
            sub = Bids(sender=msgs.sender[sel], round=msgs.round[sel],
                       fields={f: a[sel] for f, a in msgs.fields.items()})
            y1, z1, s1 = bc.bundle_consensus(ids[r:r + 1], y[r:r + 1], z[r:r + 1], s[r:r + 1],
                                             Inbox(sub, np.ones((1, len(sel)), bool)))
            assert np.array_equal(y1[0], Y[r]) and np.array_equal(z1[0], Z[r]) and np.array_equal(s1[0], S[r])


# -- properties over random worlds -------------------------------------------------------

GRAPHS = ("complete", "ring", "line", "disk", "random")


def _n_min(w: World) -> int:
    return min(w.n_tasks, w.max_tasks * w.n_robots)


# Worlds (graph, seed of the heavy sweep below) on which CBBA keeps a conflict forever: two
# robots each keep naming themselves winner of one task (the consensus table's m/i rule
# needs newer news of m, which never comes). Found by the heavy sweep; see the xfail below.
CBBA_STALLS = {("random", 95): 18, ("random", 137): 20}       # -> number of robots


def _check_conflict_free(graph, seeds, sizes):
    for seed in seeds:
        if (graph, seed) in CBBA_STALLS:
            continue
        n = 3 + seed % sizes
        w = generate_mt(n, seed=seed, graph=graph)
        r = swarm.solve(w, "cbba")
        assert r.converged, (graph, seed)
        assert w.check_paths(r.paths) == [], (graph, seed)
        assert all(len(p) <= w.max_tasks for p in r.paths)
        assert r.iterations <= _n_min(w) * w.diameter, (graph, seed, r.iterations)
        assert r.cost == pytest.approx(w.team_cost(r.paths))


@pytest.mark.parametrize("graph", GRAPHS)
def test_conflict_free_capacity_and_iteration_bound(graph):
    _check_conflict_free(graph, range(24), sizes=8)           # 3 to 10 robots, 3 seeds each


@pytest.mark.heavy
@pytest.mark.parametrize("graph", GRAPHS)
def test_conflict_free_capacity_and_iteration_bound_over_many_bigger_worlds(graph):
    _check_conflict_free(graph, range(24, 224), sizes=20)     # 3 to 22 robots, 10 seeds each


@pytest.mark.xfail(strict=True, reason="CBBA stalls with a lasting conflict on these worlds")
@pytest.mark.parametrize("graph,seed", sorted(CBBA_STALLS))
def test_known_cbba_stalls(graph, seed):
    w = generate_mt(CBBA_STALLS[graph, seed], seed=seed, graph=graph)
    r = swarm.solve(w, "cbba", max_iterations=300)
    assert r.converged and w.check_paths(r.paths) == []


@pytest.mark.parametrize("graph", ("complete", "ring", "disk"))
def test_small_capacity_worlds(graph):
    """Tight capacity (N_t = L_t N_r) and L_t = 2."""
    for seed in range(20):
        w = generate(4, 8, side=30.0, variant="mt", max_tasks=2, seed=seed, graph=graph)
        r = swarm.solve(w, "cbba")
        assert r.converged and w.check_paths(r.paths) == []
        assert r.iterations <= _n_min(w) * w.diameter


def test_bids_are_positive_and_non_increasing_along_bundles():
    for seed in range(10):
        w = generate_mt(6, seed=seed, graph="ring")
        for sel, _ in _run_states(w, 6):
            for r in range(w.n_robots):
                b = sel.bids[r, :sel.length[r]]
                assert (b > 0).all() and (np.diff(b) <= 0).all()


def test_converged_state_is_a_fixed_point():
    """After convergence a further iteration changes nothing: paths, bids, winners."""
    alg = algorithms.get("cbba")
    for graph in ("line", "disk"):
        for seed in range(8):
            w = generate_mt(7, seed=seed, graph=graph)
            r = swarm.solve(w, "cbba")
            states = _run_states(w, r.iterations + 3)
            last = states[-1][1]
            assert alg.assignment(last) == r.paths
            for _, st in states[r.iterations:]:
                assert np.array_equal(st.y, last.y) and np.array_equal(st.z, last.z)


def _check_lt1_equals_cbaa(seeds):
    count = 0
    for seed in seeds:
        n = 2 + seed % 12
        for w in (generate(n, seed=seed), generate(n + 2, n, variant="st", seed=seed)):
            a = swarm.solve(w, "cbaa")
            b = swarm.solve(w, "cbba")
            assert b.paths == a.paths, seed
            assert b.iterations == a.iterations, seed
            count += 1
    assert count == 2 * len(seeds)


def test_cbba_lt1_equals_cbaa_on_complete_graphs():
    _check_lt1_equals_cbaa(range(48))                         # 2 to 13 robots, 4 seeds each


@pytest.mark.heavy
def test_cbba_lt1_equals_cbaa_on_complete_graphs_over_many_seeds():
    _check_lt1_equals_cbaa(range(48, 1200))


def test_mt_world_with_lt1_runs_like_st():
    w = generate(6, 6, side=30.0, variant="mt", max_tasks=1, seed=4)
    st = World(w.robots, w.tasks, "st", 1)
    assert swarm.solve(w, "cbba").paths == swarm.solve(st, "cbaa").paths


# -- robot processes: one RobotMachine per robot equals the batched engine ----------------

def _per_robot(world: World, cap: int = 500):
    params = params_for(world, {"seed": 0})
    robots = [RobotMachine(algorithms.get("cbba"), robot_view(world, i, params)) for i in range(world.n_robots)]
    history, previous = [], None
    for it in range(1, cap + 1):
        for m in robots:
            m.select()
        sent = [json.loads(json.dumps(m.outgoing(run="t"))) for m in robots]
        for i, m in enumerate(robots):
            # Deliver in a scrambled order: the machine sorts by sender itself.
            nbrs = list(world.neighbours(i))[::-1]
            m.consensus({k: sent[k] for k in nbrs})
        paths = [m.assignment() for m in robots]
        history.append(paths)
        key = [m.convergence_key() for m in robots]
        if key == previous and not world.check_paths(paths):
            return history, it - 1, robots
        previous = key
    return history, cap, robots


@pytest.mark.parametrize("graph,seed", [("complete", 0), ("complete", 1), ("ring", 2), ("line", 3),
                                        ("disk", 4), ("random", 5)])
def test_robot_machines_equal_engine(graph, seed):
    w = generate_mt(6, seed=seed, graph=graph)
    eng = swarm.solve(w, "cbba", record_history=True)
    history, iterations, robots = _per_robot(w)
    assert iterations == eng.iterations
    assert history == eng.history
    assert history[-1] == eng.paths
    # Bit-identical internal state, not only equal paths.
    final = _run_states(w, len(history))[-1][1]
    for i, m in enumerate(robots):
        assert np.array_equal(m.state.y[0], final.y[i]) and np.array_equal(m.state.z[0], final.z[i])
        assert np.array_equal(m.state.s[0], final.s[i])


def test_message_schema_and_round_trip():
    w = generate_mt(3, seed=1)
    alg = algorithms.get("cbba")
    assert set(alg.message_schema(w.n_tasks, w.n_robots, w.max_tasks)) == {"y", "z", "s"}
    m = RobotMachine(alg, robot_view(w, 1))
    m.select()
    msg = m.outgoing()
    assert msg["fields"]["s"][1] == 1            # own entry: the current iteration
    assert json.loads(json.dumps(msg)) == msg


def test_registry_and_variants():
    alg = algorithms.get("cbba")
    assert alg.name == "cbba" and set(alg.variants) == {"mt", "st"}
