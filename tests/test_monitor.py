"""The orchestrator's monitor on synthetic robot states: no Zenoh, no processes."""

from __future__ import annotations

from orchestrator.monitor import (STATUS_CONVERGED, STATUS_FAILED, STATUS_TIMEOUT, Monitor, Note,
                                  Verdict)
from swarm import wire

RUN = "mon-test"


def covers(n_tasks):
    """A feasibility check: every task in exactly one path."""
    def problems(paths):
        owned = [j for p in paths for j in p]
        return [] if sorted(owned) == list(range(n_tasks)) else ["not a complete assignment"]
    return problems


def frame(i, it, path, key=None, *, settled=False, final=False, y=None):
    buf = wire.encode_state(run=RUN, alg="cbaa", sender=i, iteration=it, round=it, path=path,
                            counters={}, y=y, ckey=repr(key if key is not None else path).encode(),
                            settled=settled, final=final)
    return wire.decode_state(buf, run=RUN, sender=i)


def monitor(n=3, **kw):
    m = Monitor(n, covers(n), **kw)
    for i in range(n):
        m.robot_up(i)
    m.ready = True
    m.start()
    return m


def feed(m, t, paths, now=0.0, skip=()):
    for i, p in enumerate(paths):
        if i not in skip:
            m.state(i, frame(i, t, p), now)


def checked(m, now=0.0, faults_over=True):
    out = []
    while (it := m.next_iteration(now, faults_over)) is not None:
        out.append(it)
        if it.verdict is not None:
            break
    return out


def test_converges_once_the_keys_repeat():
    m = monitor(window=2)
    feed(m, 1, [(0,), (0,), (2,)])           # conflict: no convergence
    feed(m, 2, [(0,), (1,), (2,)])
    feed(m, 3, [(0,), (1,), (2,)])
    its = checked(m)
    assert [it.t for it in its] == [1, 2, 3]
    assert its[0].horizon == 3 and its[1].horizon == 4
    assert its[-1].verdict == Verdict(STATUS_CONVERGED, 2)
    assert m.paths == [(0,), (1,), (2,)] and len(m.history) == 3


def test_an_incomplete_iteration_waits_and_states_may_come_ahead():
    m = monitor()
    feed(m, 2, [(0,), (1,), (2,)])            # iteration 2 before iteration 1
    feed(m, 1, [(0,), (1,), (2,)], skip={1})
    assert checked(m) == []
    m.state(1, frame(1, 1, (1,)), 0.0)
    its = checked(m)
    assert [it.t for it in its] == [1, 2] and its[-1].verdict.status == STATUS_CONVERGED


def test_not_converged_while_faults_are_scheduled():
    m = monitor()
    for t in (1, 2, 3):
        feed(m, t, [(0,), (1,), (2,)])
    assert all(it.verdict is None for it in checked(m, faults_over=False))


def test_timeout_at_the_cap():
    m = monitor(max_iterations=3, window=5)
    for t in (1, 2, 3):
        feed(m, t, [(t % 3,), ((t + 1) % 3,), ((t + 2) % 3,)])     # keys change every time
    its = checked(m)
    assert m.horizon == 3 and all(it.horizon is None for it in its)      # never past the cap
    assert its[-1].t == 3 and its[-1].verdict == Verdict(STATUS_TIMEOUT, 3, "max_iterations (3) reached")


def test_infeasible_paths_never_converge():
    m = monitor(max_iterations=100)
    for t in range(1, 6):
        feed(m, t, [(0,), (0,), (1,)])
    assert all(it.verdict is None for it in checked(m))


def test_a_crashed_robot_is_excluded_and_never_indexed():
    m = monitor()
    feed(m, 1, [(0,), (1,), (2,)])
    m.crashed(2)
    assert m.robot_down(2, 1.0) is None               # expected: no verdict (the nemesis said so)
    assert m.robot_exited(2, "robot 2 killed by signal 9") is None
    feed(m, 2, [(0, 2), (1,), ()], skip={2})
    feed(m, 3, [(0, 2), (1,), ()], skip={2})
    its = checked(m)                                 # unchecked states of robot 2 dropped
    assert [sorted(it.got) for it in its] == [[0, 1], [0, 1], [0, 1]]
    assert its[-1].paths == [(0, 2), (1,), ()]
    assert its[-1].verdict == Verdict(STATUS_CONVERGED, 2)
    assert m.dead() == [2] and m.live() == [0, 1]


def test_a_crashed_robots_states_ahead_never_confirm_convergence():
    """Robots run up to a window ahead: robot 2 sent iterations 2 and 3 before it was
    killed. Those states are dropped, so the survivors must confirm convergence alone
    (here robot 1 takes task 2 over), never with the dead robot's stale path."""
    m = monitor(max_iterations=100)
    feed(m, 1, [(0,), (1,), (2,)])
    for t in (2, 3):
        m.state(2, frame(2, t, (2,)), 0.0)
    m.crashed(2)
    feed(m, 2, [(0,), (1,), ()], skip={2})           # task 2 not yet re-auctioned
    feed(m, 3, [(0,), (1, 2), ()], skip={2})
    feed(m, 4, [(0,), (1, 2), ()], skip={2})
    its = checked(m)
    assert [sorted(it.got) for it in its] == [[0, 1], [0, 1], [0, 1], [0, 1]]
    assert its[-1].verdict == Verdict(STATUS_CONVERGED, 3) and its[-1].paths[2] == ()


def test_an_unexpected_death_is_a_failure():
    m = monitor()
    assert m.robot_exited(0, "robot 0 exited with status 1") == Verdict(STATUS_FAILED, None,
                                                                        "robot 0 exited with status 1")


def test_a_vanished_token_is_waited_for_before_the_robot_is_lost():
    """A starved process can miss its lease: the monitor waits for the token to come back
    (the robot was slow) and declares the robot lost only after the grace period."""
    m = monitor()
    note = m.robot_down(1, 10.0, running=True)
    assert isinstance(note, Note) and note.level == "warning" and "still runs" in note.text
    assert m.lost(10.0 + m.liveness_grace_s - 1) is None
    assert "slow, not dead" in m.robot_up(1).text and m.lost(100.0) is None
    m.robot_down(1, 50.0)
    v = m.lost(50.0 + m.liveness_grace_s + 0.5)
    assert isinstance(v, Verdict) and v.status == STATUS_FAILED and "robot 1 lost" in v.reason


def test_a_restarted_robot_is_required_from_the_iteration_it_joined():
    m = monitor(max_iterations=100)
    feed(m, 1, [(0,), (1,), (2,)])
    m.crashed(2)
    m.robot_down(2, 1.0)
    m.restarted(2)
    assert m.robot_up(2).text == "robot 2 back (liveliness token)"
    feed(m, 2, [(0, 2), (1,), ()], skip={2})
    feed(m, 3, [(0, 2), (1,), ()], skip={2})
    its = checked(m)                                 # robot 2 not required while it rejoins,
    assert [it.t for it in its] == [1, 2, 3]         # and nothing converges meanwhile
    assert sorted(its[-1].got) == [0, 1] and all(it.verdict is None for it in its)
    m.state(2, frame(2, 4, (2,)), 1.0)               # it joins at iteration 4
    assert m.joined_at == {2: 4} and not m.rejoining
    feed(m, 4, [(0,), (1,), (2,)], skip={2})
    its = checked(m)
    assert [it.t for it in its] == [4] and sorted(its[0].got) == [0, 1, 2]
    feed(m, 5, [(0,), (1,), (2,)], skip={2})
    assert checked(m) == []                          # iteration 5 needs robot 2's state
    m.state(2, frame(2, 5, (2,)), 1.0)
    its = checked(m)
    assert [it.t for it in its] == [5] and its[0].verdict == Verdict(STATUS_CONVERGED, 4)


def test_wall_clock_timeout_names_the_robots_behind():
    m = monitor()
    feed(m, 1, [(0,), (1,), (2,)], skip={1})
    v = m.timeout(4.0, faults_over=True)
    assert v.status == STATUS_TIMEOUT and v.iterations == 0 and v.behind == (1,)
    assert "iteration 1 never completed: no state from robots 1" in v.reason


def async_monitor(n=3):
    return monitor(n, mode="async", settle_margin=0.5)


def test_async_converges_when_every_live_robot_settled_after_the_last_fault():
    m = async_monitor()
    last_fault = 10.0
    for i, p in enumerate([(0,), (1,), (2,)]):
        m.state(i, frame(i, 5, p, settled=True), 10.2)    # settled, but too soon after it
    snap, v = m.check_async(10.3, True, last_fault)
    assert v is None and snap is not None and snap.t == 1
    for i, p in enumerate([(0,), (1,), (2,)]):
        m.state(i, frame(i, 8 + i, p, settled=i != 1), 11.0)
    assert m.check_async(11.1, True, last_fault)[1] is None     # robot 1 not settled
    assert m.check_async(11.1, False, last_fault)[1] is None    # faults still scheduled
    m.state(1, frame(1, 12, (1,), settled=True), 11.2)
    snap, v = m.check_async(11.3, True, last_fault)
    assert snap is None                                         # snapshots every 0.25 s
    assert v == Verdict(STATUS_CONVERGED, 12)


def test_async_waits_after_a_token_change_and_ignores_crashed_robots():
    m = async_monitor()
    m.crashed(2)
    m.token_changed(20.0)
    m.robot_down(2, 1.0)
    for i, p in enumerate([(0, 2), (1,)]):
        m.state(i, frame(i, 3, p, settled=True), 20.3)
    assert m.check_async(20.4, True, 0.0)[1] is None
    for i, p in enumerate([(0, 2), (1,)]):
        m.state(i, frame(i, 4, p, settled=True), 20.6)
    snap, v = m.check_async(20.7, True, 0.0)
    assert v == Verdict(STATUS_CONVERGED, 4)
    assert sorted(snap.got) == [0, 1, 2] and snap.got[2] == ((), None, None)


def test_async_infeasible_paths_never_converge():
    m = async_monitor()
    for i, p in enumerate([(0,), (0,), (1,)]):
        m.state(i, frame(i, 9, p, settled=True), 5.0)
    assert m.check_async(9.0, True, 0.0)[1] is None
    v = m.timeout(9.0, True)
    assert v.status == STATUS_TIMEOUT and v.iterations == 9 and "every live robot settled" in v.reason
