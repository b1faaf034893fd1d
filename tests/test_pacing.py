"""An asynchronous robot's pace: it slows down when its neighbours' copies stop
arriving (an overloaded host) and comes back when they arrive."""

import pytest

from robot_agent.pacing import MAX_STRETCH, Pacer


def test_a_robot_that_hears_too_little_slows_down_within_bounds_and_recovers():
    p = Pacer(0.05)
    t = 0.0
    assert p.next_period(t, 10) == pytest.approx(0.05)
    for _ in range(20):         # one copy per period from 10 neighbours would be 10
        t += p.period
        p.arrived(2)
        p.next_period(t, 10)
    assert p.stretch == MAX_STRETCH
    for _ in range(80):         # every neighbour heard at this pace (judged every 2nd)
        t += p.period
        p.arrived(10)
        p.next_period(t, 10)
    assert p.stretch == 1.0


def test_few_copies_expected_are_not_judged():
    p = Pacer(0.05)
    p.next_period(0.0, 2)
    assert p.next_period(0.05, 2) == pytest.approx(0.05)     # 2 expected: too few to judge
    assert p.stretch == 1.0
