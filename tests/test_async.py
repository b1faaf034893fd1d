"""The asynchronous engine: ideal links equal the synchronous engine; loss, delay,
partitions, pauses, crashes and restarts still end conflict-free, and runs replay."""

import pytest

from swarm import generate, generate_mt, solve
from swarm.async_engine import AsyncConfig, run_async

ST = ("cbaa", "gcaa", "acalm")


def algorithms_and_worlds():
    for a in ST:
        yield a, lambda seed: generate(10, 10, seed=seed)
    yield "cbba", lambda seed: generate_mt(6, seed=seed)


CASES = list(algorithms_and_worlds())


def _check_ideal_links(algorithm, make, seeds):
    for seed in seeds:
        w = make(seed)
        s, a = solve(w, algorithm), run_async(w, algorithm, seed=seed)
        assert a.converged and a.paths == s.paths and a.cost == s.cost
        assert a.false_settles == 0 and a.messages_dropped == 0


@pytest.mark.parametrize("algorithm, make", CASES, ids=[c[0] for c in CASES])
def test_ideal_links_equal_the_synchronous_engine(algorithm, make):
    _check_ideal_links(algorithm, make, range(4))


@pytest.mark.heavy
@pytest.mark.parametrize("algorithm, make", CASES, ids=[c[0] for c in CASES])
def test_ideal_links_equal_the_synchronous_engine_over_many_seeds(algorithm, make):
    _check_ideal_links(algorithm, make, range(4, 40))


def _check_lossy(algorithm, make, drop, seeds):
    for seed in seeds:
        w = make(seed)
        r = run_async(w, algorithm, seed=seed,
                      links={"drop": drop, "delay_ms": 30, "jitter_ms": 40, "duplicate": 0.1,
                             "reorder_window": 2},
                      config=AsyncConfig(activation=0.8))
        assert r.converged, (algorithm, seed, r.problems)
        assert w.check_paths(r.paths) == []
        assert r.messages_dropped > 0


@pytest.mark.parametrize("drop", [0.3, 0.5])
@pytest.mark.parametrize("algorithm, make", CASES, ids=[c[0] for c in CASES])
def test_lossy_delayed_links_still_converge(algorithm, make, drop):
    _check_lossy(algorithm, make, drop, range(4))


@pytest.mark.heavy
@pytest.mark.parametrize("drop", [0.3, 0.5, 0.6])
@pytest.mark.parametrize("algorithm, make", CASES, ids=[c[0] for c in CASES])
def test_lossy_delayed_links_still_converge_over_many_seeds(algorithm, make, drop):
    _check_lossy(algorithm, make, drop, range(4, 24))


def test_same_seed_replays_exactly():
    w = generate(10, 10, seed=1)
    kw = dict(links={"drop": 0.4, "delay_ms": 20, "jitter_ms": 20}, config=AsyncConfig(activation=0.7))
    a, b = run_async(w, "acalm", seed=5, **kw), run_async(w, "acalm", seed=5, **kw)
    c = run_async(w, "acalm", seed=6, **kw)
    assert a.to_dict() | {"wall_s": 0} == b.to_dict() | {"wall_s": 0}
    assert (a.messages_dropped, a.time_s) != (c.messages_dropped, c.time_s)


@pytest.mark.parametrize("algorithm", ST + ("cbba",))
def test_partition_into_halves_then_heal(algorithm):
    w = generate_mt(8, seed=3) if algorithm == "cbba" else generate(10, 10, seed=3)
    r = run_async(w, algorithm, seed=3, faults=[{"at": 0.0, "what": "partition",
                                                 "targets": "halves", "duration": 2.0}])
    assert r.converged, r.problems
    assert r.time_s >= 2.0           # nobody can settle a partitioned auction early for good
    s = solve(w, algorithm)
    assert w.check_paths(r.paths) == [] and s.converged


def _check_crash(algorithm, seeds):
    for seed in seeds:
        w = generate(12, 9, seed=seed)
        first = solve(w, algorithm)
        victim = next(i for i, p in enumerate(first.paths) if p)      # a robot that wins a task
        r = run_async(w, algorithm, seed=seed,
                      faults=[{"at": 0.1, "what": "crash", "targets": [victim]}])
        assert r.converged, r.problems
        assert victim not in r.live and r.paths[victim] == ()
        owned = sorted(j for p in r.paths for j in p)
        assert owned == list(range(w.n_tasks))                        # every task, by a live robot


@pytest.mark.parametrize("algorithm", ST)
def test_crash_mid_run_tasks_are_re_auctioned(algorithm):
    _check_crash(algorithm, range(4))


@pytest.mark.heavy
@pytest.mark.parametrize("algorithm", ST)
def test_crash_mid_run_tasks_are_re_auctioned_over_many_seeds(algorithm):
    _check_crash(algorithm, range(4, 30))


def test_pause_and_restart_recover():
    w = generate(12, 10, seed=2)
    r = run_async(w, "acalm", seed=2, faults=[{"at": 0.05, "what": "pause", "targets": [0, 1], "duration": 1.0},
                                             {"at": 0.2, "what": "restart", "targets": [5], "duration": 0.5}])
    assert r.converged, r.problems
    assert 5 in r.live and r.live == list(range(w.n_robots))       # the restarted robot is back
    assert w.check_paths(r.paths) == []


def test_timeout_is_reported():
    w = generate(10, 10, seed=0)
    r = run_async(w, "acalm", seed=0, links={"drop": 1.0}, config=AsyncConfig(max_time_s=1.0))
    assert not r.converged and not r.settled


def _check_gcaa_restart(graph, seeds):
    for seed in seeds:
        w = generate(8, 8, seed=seed, graph=graph)
        r = run_async(w, "gcaa", seed=seed,
                      faults=[{"at": 0.1 + 0.05 * (seed % 4), "what": "restart", "targets": [seed % 8],
                               "duration": 0.3}])
        assert r.converged and not r.problems, (seed, r.problems)
        assert seed % 8 in r.live and r.time_s < 5.0


@pytest.mark.parametrize("graph", ["complete", "ring"])
def test_gcaa_restart_rejoins_its_neighbours_round(graph):
    """GCAA's rounds must line up (lockstep): a restarted robot continues at its neighbours'
    round (at round 0 it would wait for round-0 messages nobody sends while its neighbours
    wait for it), and every run converges conflict-free."""
    _check_gcaa_restart(graph, range(4))


@pytest.mark.heavy
@pytest.mark.parametrize("graph", ["complete", "ring", "line", "disk", "random"])
def test_gcaa_restart_rejoins_its_neighbours_round_over_many_seeds(graph):
    _check_gcaa_restart(graph, range(4, 24))
