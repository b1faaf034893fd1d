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

Times are honoured against the run's clock: an action runs on the first loop step at or
after its time; a fault that starts late keeps its duration (its end moves with it,
``Nemesis.due``), and one later than ``LATE_WARNING_S`` is reported as a warning event.
The realised times are in results.json's ``faults`` (``at``, ``t``, ``late_s``).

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

#: A fault that fires later than this after its scheduled time is reported (warning).
LATE_WARNING_S = 0.25


class Nemesis:
    """Plays a fault schedule on an ``orchestrator.runner.Emulation``; the fault state
    itself (what is down, paused, crashed) is the core's ``swarm.faults.FaultState``."""

    def __init__(self, emu, faults):
        self.emu = emu
        self.n = emu.n
        self.faults = to_faults(faults)
        self.actions = schedule(self.faults)
        self.pending = list(self.actions)
        self._late: dict[int, float] = {}     # id(fault) -> how late its start fired
        self._fired_until = 0.0               # the latest due time of the actions run
        self.faults_state = FaultState(self.n)
        self.log: list[dict] = []
        self.last_at = self.actions[-1].at if self.actions else 0.0
        self.state = self.faults_state.link_state()   # a snapshot other threads may read

    @property
    def done(self) -> bool:
        return not self.pending

    @property
    def node_faults(self) -> bool:
        """Whether the schedule crashes or restarts robots (results then differ from the
        fault-free synchronous engine's)."""
        return any(f.what in ("crash", "restart") for f in self.faults)

    def link_state(self) -> dict:
        self.state = self.faults_state.link_state()
        return self.state

    def step(self, t: float) -> None:
        """Run every action due by ``t`` (seconds after the start signal), in due order."""
        while self.pending:
            due = [self.due(a) for a in self.pending]
            k = min(range(len(due)), key=lambda j: (due[j], j))
            if due[k] > t:
                return
            a = self.pending.pop(k)
            late = t - due[k]
            if a.fault is not None and not a.kind.endswith("-end"):
                self._late[id(a.fault)] = late
            if late > LATE_WARNING_S:
                self.emu.event(f"nemesis: {a.kind} fired {late:.2f} s late (a busy machine?); "
                               "its end moves with it", level="warning")
            self._fired_until = max(self._fired_until, due[k])
            self.last_at = self._fired_until
            self._do(a, t)

    def due(self, a) -> float:
        """When an action is due: its scheduled time, an end moved by its start's lateness
        (a fault keeps its duration), heal-all after every other action."""
        if a.kind == "heal-all":
            return max([a.at, self._fired_until] + [self.due(b) for b in self.pending if b is not a])
        if a.kind.endswith("-end"):
            return a.at + self._late.get(id(a.fault), 0.0)
        return a.at

    def _note(self, a, t: float, text: str) -> None:
        self.log.append({"at": a.at, "t": round(t, 4), "late_s": round(t - a.at, 4),
                         "action": a.kind, "text": text})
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
        if change.crashed or change.revived or change.paused or change.resumed:
            emu.show_robots(self.faults_state.crashed, self.faults_state.paused)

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
