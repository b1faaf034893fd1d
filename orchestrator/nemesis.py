"""The emulator's nemesis: a scenario's ``[[faults]]`` played on real robot processes.

The schedule is ``swarm.faults.schedule`` (the one the in-process asynchronous engine
plays), so both see the same timed actions, each fault followed by its heal and a final
``heal-all``. Times are seconds after the start signal. The orchestrator's main loop
calls ``Nemesis.step(t)`` every few tens of milliseconds (no thread: every action runs
on the loop that also watches the robots, so nothing races).

    crash        SIGKILL to the robot's process group (expected: not a run failure)
    restart      SIGKILL now, and at ``restart-end`` the same robot id is spawned again;
                 it starts with fresh state and learns the current link state, the dead
                 robots and the horizon from its view
    pause        SIGSTOP; ``pause-end`` SIGCONT
    partition    the cut directed links (``swarm.links.cut_links``) are marked down;
                 ``partition-end`` brings them back up
    link         timed link changes (``[[faults]] link = {...}`` on link keys "A->B")
    heal-all     SIGCONT to every paused robot, every link up

What is down, paused or crashed is the core's ``swarm.faults.FaultState`` (reference
counts: overlapping faults mean the same here as in the in-process engine); the nemesis
only carries out each ``Change`` on real processes. Link state travels on ``ctl/links``
as the *complete* state (``FaultState.link_state()``), so a message is idempotent and a
robot that starts late needs only the newest one. Robots apply it to their own receive
links with ``swarm.links.LinkTable.apply_state``, as the engine does.

Scenario entries are translated by ``swarm.faults.from_specs`` (a crash with a
duration is a restart after that long, ``what = "heal"`` ends the partitions in force,
a fault without a duration lasts until the next heal), the same translation the
in-process engine uses.
"""

from __future__ import annotations

import signal

from swarm.faults import Action, FaultState, from_specs, schedule
from swarm.links import cut_links


#: The scenario format's meaning of [[faults]] entries lives in the core, shared with
#: the in-process engine.
to_faults = from_specs


class Nemesis:
    """Plays a fault schedule on an ``orchestrator.runner.Emulation``; the fault state
    itself (what is down, paused, crashed) is the core's ``swarm.faults.FaultState``."""

    def __init__(self, emu, faults):
        self.emu = emu
        self.n = emu.n
        self.faults = to_faults(faults)
        self.actions = schedule(self.faults)
        self.next = 0
        self.faults_state = FaultState(self.n)
        self.log: list[dict] = []
        self.last_at = self.actions[-1].at if self.actions else 0.0
        self.state = self.faults_state.link_state()   # a snapshot other threads may read

    @property
    def done(self) -> bool:
        return self.next >= len(self.actions)

    @property
    def node_faults(self) -> bool:
        """Whether the schedule crashes or restarts robots (results then differ from the
        fault-free synchronous engine's)."""
        return any(f.what in ("crash", "restart") for f in self.faults)

    def link_state(self) -> dict:
        self.state = self.faults_state.link_state()
        return self.state

    def step(self, t: float) -> None:
        """Run every action due by ``t`` (seconds after the start signal)."""
        while self.next < len(self.actions) and self.actions[self.next].at <= t:
            a = self.actions[self.next]
            self.next += 1
            self._do(a, t)

    def _note(self, a, t: float, text: str) -> None:
        self.log.append({"at": a.at, "t": round(t, 4), "action": a.kind, "text": text})
        self.emu.event(f"nemesis: {text}", level="warning" if not a.kind.endswith(("-end", "all"))
                       else "info")

    def _carry_out(self, change) -> None:
        emu = self.emu
        for i in change.crashed:
            emu.kill_robot(i)
        for i in change.revived:
            emu.respawn_robot(i)
        for i in change.paused:
            emu.signal_robot(i, signal.SIGSTOP)
        for i in change.resumed:
            emu.signal_robot(i, signal.SIGCONT)
        if change.links:
            emu.publish_links(self.link_state())

    def _do(self, a, t: float) -> None:
        f, kind = a.fault, a.kind
        change = self.faults_state.apply(a)
        self._carry_out(change)
        if kind in ("crash", "restart"):
            self._note(a, t, f"{kind} robots {f.robots()} (SIGKILL)"
                       + (f", back after {f.duration or 0.0:g} s" if kind == "restart" else ""))
        elif kind == "restart-end":
            self._note(a, t, f"restart robots {f.robots()}: respawned with fresh state")
        elif kind == "pause":
            self._note(a, t, f"pause robots {f.robots()} (SIGSTOP) for {f.duration:g} s")
        elif kind == "pause-end":
            still = sorted(set(f.robots()) - set(change.resumed))
            self._note(a, t, f"resume robots {list(change.resumed)} (SIGCONT)"
                       + (f"; {still} stay paused by another pause" if still else ""))
        elif kind == "partition":
            self._note(a, t, f"partition {f.targets!r}: {len(cut_links(f.partition(), self.n))} "
                             f"directed links cut for {f.duration:g} s")
        elif kind == "partition-end":
            self._note(a, t, f"partition {f.targets!r} healed ({len(self.state['down'])} "
                             "directed links still down)")
        elif kind == "link":
            self._note(a, t, f"links {list(f.targets)} changed to {dict(f.link)} for {f.duration:g} s")
        elif kind == "link-end":
            self._note(a, t, f"links {list(f.targets)}: change ended")
        elif kind == "heal-all":
            self._note(a, t, "heal-all: every robot resumed, every link up")

    def heal(self) -> None:
        """Resume every paused robot and bring every link up (also used on stop)."""
        self._carry_out(self.faults_state.apply(Action(0.0, "heal-all")))
