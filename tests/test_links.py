"""Link fault models: statistics within binomial tolerances, replay, overrides, partitions."""

import math

import numpy as np
import pytest

from swarm.links import Link, LinkSpec, LinkTable, cut_links, parse_link_key

N = 20_000


def binomial_tolerance(n, p, sigmas=5.0):
    return sigmas * math.sqrt(n * p * (1 - p)) / n


def send_many(link, n=N, period=0.01):
    return [link.transmit(k * period) for k in range(n)]


@pytest.mark.parametrize("p", [0.05, 0.3, 0.6])
def test_drop_rate_matches_probability(p):
    out = send_many(Link(LinkSpec(drop=p), seed=7, sender=0, receiver=1))
    lost = sum(not c for c in out) / N
    assert abs(lost - p) <= binomial_tolerance(N, p)


def test_duplicate_rate():
    out = send_many(Link(LinkSpec(duplicate=0.2), seed=3, sender=2, receiver=1))
    dup = sum(len(c) == 2 for c in out) / N
    assert abs(dup - 0.2) <= binomial_tolerance(N, 0.2)


@pytest.mark.parametrize("kind", ["constant", "uniform", "exponential"])
def test_delay_distributions_have_the_requested_mean(kind):
    link = Link(LinkSpec(delay_ms=40.0, jitter_ms=10.0, delay_kind=kind), seed=1, sender=0, receiver=1)
    delays = np.array([c[0] - k * 0.01 for k, c in enumerate(send_many(link))])
    assert delays.min() >= 0.0
    expected = 0.040 + 0.005                    # mean delay + mean of U[0, jitter]
    sd = {"constant": 0.010 / math.sqrt(12), "uniform": math.sqrt(0.08 ** 2 / 12 + 0.01 ** 2 / 12),
          "exponential": math.sqrt(0.04 ** 2 + 0.01 ** 2 / 12)}[kind]
    assert abs(delays.mean() - expected) <= 5 * sd / math.sqrt(N)
    if kind == "constant":
        assert delays.max() <= 0.050 + 1e-12


def test_same_seed_replays_and_links_are_independent():
    spec = LinkSpec(drop=0.3, delay_ms=5, jitter_ms=5, duplicate=0.1, reorder_window=2)
    a = send_many(Link(spec, 11, 0, 1), 2000)
    b = send_many(Link(spec, 11, 0, 1), 2000)
    c = send_many(Link(spec, 11, 1, 0), 2000)
    d = send_many(Link(spec, 12, 0, 1), 2000)
    assert a == b and a != c and a != d
    # Replay does not depend on the order in which links are used.
    t1, t2 = LinkTable(spec, seed=5), LinkTable(spec, seed=5)
    x = [t1.link(0, 1).transmit(k) for k in range(50)] + [t1.link(1, 0).transmit(k) for k in range(50)]
    y_rev = [t2.link(1, 0).transmit(k) for k in range(50)]
    y = [t2.link(0, 1).transmit(k) for k in range(50)] + y_rev
    assert x == y


def test_reorder_overtakes_within_the_window():
    link = Link(LinkSpec(reorder_window=3), seed=2, sender=0, receiver=1)
    times = [c[0] for c in send_many(link, 2000, period=0.01)]
    order = np.argsort(times, kind="stable")
    displaced = np.abs(order - np.arange(len(order)))
    assert displaced.max() > 0                       # some messages were overtaken
    assert displaced.max() <= 3 + 1                  # ... but only within the window


def test_rate_limit_drops_the_excess():
    link = Link(LinkSpec(rate_per_s=10.0), seed=0, sender=0, receiver=1)
    out = send_many(link, 1000, period=0.01)          # 100 messages/s offered for 10 s
    delivered = sum(bool(c) for c in out)
    assert 95 <= delivered <= 115


def test_down_links_lose_everything_until_healed():
    table = LinkTable(LinkSpec(), seed=0)
    pairs = [(0, 1), (1, 0)]
    table.apply_state({"down": [[0, 1]]}, pairs)
    assert table.link(0, 1).transmit(0.0) == [] and table.link(1, 0).transmit(0.0) == [0.0]
    table.apply_state({"down": []}, pairs)
    assert table.link(0, 1).transmit(1.0) == [1.0]


def test_overrides_most_specific_wins_and_errors_are_clear():
    table = LinkTable.from_config({"drop": 0.1, "overrides": {"3->5": {"drop": 0.9}, "*->5": {"drop": 0.5},
                                                               "2->*": {"delay_ms": 30}}})
    assert table.spec(3, 5).drop == 0.9 and table.spec(1, 5).drop == 0.5
    assert table.spec(2, 4).delay_ms == 30 and table.spec(2, 4).drop == 0.1
    assert table.spec(0, 1).drop == 0.1 and not table.ideal and LinkTable().ideal
    with pytest.raises(ValueError, match=r"links: drop.*probability"):
        LinkTable.from_config({"drop": 1.5})
    with pytest.raises(ValueError, match="unknown key"):
        LinkTable.from_config({"dorp": 0.1})
    with pytest.raises(ValueError, match="must look like"):
        LinkTable.from_config({"overrides": {"3-5": {"drop": 0.1}}})
    assert parse_link_key("*->7") == (None, 7)


def test_partitions_cut_the_right_links():
    cut = set(cut_links("halves", 4))
    assert cut == {(a, b) for a in (0, 1) for b in (2, 3)} | {(b, a) for a in (0, 1) for b in (2, 3)}
    assert set(cut_links("isolate:2", 3)) == {(2, 0), (2, 1), (0, 2), (1, 2)}
    bridge = set(cut_links("bridge", 4))
    assert (1, 2) not in bridge and (2, 1) not in bridge and (0, 3) in bridge
    assert set(cut_links([[0], [1]], 3)) == {(0, 1), (1, 0), (0, 2), (2, 0), (1, 2), (2, 1)}
    with pytest.raises(ValueError, match="no robot"):
        cut_links("isolate:9", 3)


def test_apply_state_stacks_timed_link_changes_over_each_links_own_spec():
    """A timed link change touches only the links its key matches, changes stack in the
    order given, and without them every link is back to its own spec (an override stays
    an override)."""
    table = LinkTable(LinkSpec(delay_ms=5.0), {"2->0": LinkSpec(delay_ms=50.0)}, seed=1)
    pairs = [(i, k) for i in range(3) for k in range(3) if i != k]
    before = {ik: table.link(*ik).spec for ik in pairs}
    table.apply_state({"down": [[1, 2]], "retune": [["*->0", {"drop": 1.0}], ["2->*", {"jitter_ms": 3.0}]]},
                      pairs)
    assert table.link(1, 0).spec.drop == 1.0 and table.link(1, 0).spec.delay_ms == 5.0
    assert table.link(2, 0).spec == LinkSpec(delay_ms=50.0, drop=1.0, jitter_ms=3.0)
    assert table.link(0, 1).spec == before[(0, 1)]
    assert table.link(1, 2).down and not table.link(2, 1).down
    assert table.describe(pairs)["down"] == [[1, 2]]
    table.apply_state({"down": [], "retune": []}, pairs)
    assert {ik: table.link(*ik).spec for ik in pairs} == before
    assert not any(table.link(*ik).down for ik in pairs)
    assert table.describe(pairs) == {"down": [], "changed": {}}


def _state_after(faults, n, t):
    from swarm.faults import FaultState, schedule
    state = FaultState(n)
    for a in schedule(faults):
        if a.at <= t:
            state.apply(a)
    return state


def test_overlapping_partitions_are_reference_counted():
    """halves 0-5 s and isolate:0 2-8 s: at t = 5 the links between robot 0 and the other
    half stay down (isolate:0 still holds them); the rest of the halves cut heals."""
    faults = [{"at": 0.0, "what": "partition", "targets": "halves", "duration": 5.0},
              {"at": 2.0, "what": "partition", "targets": "isolate:0", "duration": 6.0}]
    n = 6
    at5 = _state_after(faults, n, 5.0).down()
    assert at5 == set(cut_links("isolate:0", n))
    assert (0, 4) in at5 and (4, 0) in at5 and (1, 4) not in at5
    assert _state_after(faults, n, 4.0).down() == set(cut_links("halves", n)) | set(cut_links("isolate:0", n))
    assert _state_after(faults, n, 8.0).down() == set()


def test_a_timed_link_change_ends_only_at_its_own_end():
    faults = [{"at": 0.0, "what": "link", "targets": ["*->1"], "duration": 4.0, "link": {"drop": 0.5}},
              {"at": 1.0, "what": "link", "targets": ["0->1"], "duration": 1.0, "link": {"delay_ms": 9.0}}]
    assert _state_after(faults, 3, 1.5).link_state()["retune"] == [["*->1", {"drop": 0.5}], ["0->1", {"delay_ms": 9.0}]]
    assert _state_after(faults, 3, 2.5).link_state()["retune"] == [["*->1", {"drop": 0.5}]]
    assert _state_after(faults, 3, 4.0).link_state()["retune"] == []


def test_overlapping_pauses_hold_until_the_last_ends():
    from swarm.faults import FaultState, schedule
    state = FaultState(3)
    changes = {}
    for a in schedule([{"at": 0.0, "what": "pause", "targets": [1], "duration": 3.0},
                       {"at": 1.0, "what": "pause", "targets": [1, 2], "duration": 1.0}]):
        changes[(a.at, a.kind)] = state.apply(a)
    assert changes[(0.0, "pause")].paused == (1,)
    assert changes[(1.0, "pause")].paused == (2,)
    assert changes[(2.0, "pause-end")].resumed == (2,)
    assert changes[(3.0, "pause-end")].resumed == (1,)
    assert state.paused == set()
