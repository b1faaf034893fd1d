"""The nemesis against the run's clock, with a stand-in for the emulation (no processes):
a late fault keeps its duration, lateness is reported, and the node and link effects are
the core's FaultState changes."""

from __future__ import annotations

import signal

from orchestrator.nemesis import LATE_WARNING_S, Nemesis


class FakeEmulation:
    def __init__(self, n: int):
        self.n = n
        self.calls: list[tuple] = []
        self.events: list[tuple[str, str]] = []
        self.shown: list[tuple[list, list]] = []      # what the recording's map marks

    def event(self, text, level="info", iteration=None):
        self.events.append((level, text))

    def kill_robot(self, i):
        self.calls.append(("kill", i))

    def respawn_robot(self, i):
        self.calls.append(("respawn", i))

    def signal_robot(self, i, sig):
        self.calls.append(("signal", i, sig))

    def publish_links(self, state):
        self.calls.append(("links", len(state["down"])))

    def show_robots(self, crashed, paused):
        self.shown.append((sorted(crashed), sorted(paused)))


def test_a_late_partition_keeps_its_duration_and_is_reported():
    emu = FakeEmulation(4)
    nem = Nemesis(emu, [{"at": 1.0, "what": "partition", "targets": "halves", "duration": 2.0}])
    nem.step(0.9)
    assert emu.calls == []
    nem.step(2.4)                               # the loop was starved: 1.4 s late
    assert emu.calls == [("links", 8)]
    assert any(level == "warning" and "1.40 s late" in text for level, text in emu.events)
    nem.step(3.1)                               # the scheduled end (3.0) is not due any more
    assert emu.calls == [("links", 8)] and not nem.done
    nem.step(4.4)                               # 2.0 s after it really started
    assert emu.calls[-1] == ("links", 0) and nem.done
    assert [e["action"] for e in nem.log] == ["partition", "partition-end", "heal-all"]
    assert nem.log[0]["late_s"] == 1.4 and abs(nem.log[1]["t"] - nem.log[0]["t"] - 2.0) < 1e-9
    assert nem.last_at == 4.4


def test_on_time_faults_raise_no_warning_and_overlapping_pauses_hold():
    emu = FakeEmulation(3)
    nem = Nemesis(emu, [{"at": 0.0, "what": "pause", "targets": [1], "duration": 3.0},
                        {"at": 1.0, "what": "pause", "targets": [1, 2], "duration": 1.0}])
    for t in (0.01, 1.01, 2.02, 3.0, 3.03):
        nem.step(t)
    assert not [e for e in emu.events if e[0] == "warning" and "late" in e[1]]
    stops = [c for c in emu.calls if c[0] == "signal"]
    assert stops == [("signal", 1, signal.SIGSTOP), ("signal", 2, signal.SIGSTOP),
                     ("signal", 2, signal.SIGCONT), ("signal", 1, signal.SIGCONT)]
    assert nem.done and LATE_WARNING_S > 0.03
    # the recording's map: who is paused after each change (2 resumes while 1 stays)
    assert emu.shown == [([], [1]), ([], [1, 2]), ([], [1]), ([], [])]
