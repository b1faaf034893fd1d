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

Link state travels on ``ctl/links`` as the *complete* state (every directed link that is
down, every link change in force), so a message is idempotent and a robot that starts
late needs only the newest one. Robots apply it to their own receive links.

Scenario entries are translated by ``swarm.faults.from_specs`` (a crash with a
duration is a restart after that long, ``what = "heal"`` ends the partitions in force,
a fault without a duration lasts until the next heal), the same translation the
in-process engine uses.
"""

from __future__ import annotations

import collections
import signal

from swarm.faults import from_specs, schedule
from swarm.links import cut_links


#: The scenario format's meaning of [[faults]] entries lives in the core, shared with
#: the in-process engine.
to_faults = from_specs


class Nemesis:
    """Plays a fault schedule on an ``orchestrator.runner.Emulation``."""

    def __init__(self, emu, faults):
        self.emu = emu
        self.n = emu.n
        self.faults = to_faults(faults)
        self.actions = schedule(self.faults)
        self.next = 0
        self.down: collections.Counter = collections.Counter()
        self.retune: list[list] = []          # [key, values] in force, in order
        self.paused: set[int] = set()
        self.log: list[dict] = []
        self.last_at = self.actions[-1].at if self.actions else 0.0
        self.state = self.link_state()        # a snapshot other threads may read

    @property
    def done(self) -> bool:
        return self.next >= len(self.actions)

    @property
    def node_faults(self) -> bool:
        """Whether the schedule crashes or restarts robots (results then differ from the
        fault-free synchronous engine's)."""
        return any(f.what in ("crash", "restart") for f in self.faults)

    def link_state(self) -> dict:
        self.state = {"down": sorted([a, b] for (a, b), c in self.down.items() if c > 0),
                      "retune": [list(r) for r in self.retune]}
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

    def _do(self, a, t: float) -> None:
        f, emu = a.fault, self.emu
        kind = a.kind
        if kind in ("crash", "restart"):
            who = f.robots()
            for i in who:
                emu.kill_robot(i)
            self._note(a, t, f"{kind} robots {who} (SIGKILL)"
                       + (f", back after {f.duration or 0.0:g} s" if kind == "restart" else ""))
        elif kind == "restart-end":
            who = f.robots()
            for i in who:
                emu.respawn_robot(i)
            self._note(a, t, f"restart robots {who}: respawned with fresh state")
        elif kind == "pause":
            who = f.robots()
            for i in who:
                emu.signal_robot(i, signal.SIGSTOP)
            self.paused.update(who)
            self._note(a, t, f"pause robots {who} (SIGSTOP) for {f.duration:g} s")
        elif kind == "pause-end":
            who = f.robots()
            for i in who:
                emu.signal_robot(i, signal.SIGCONT)
            self.paused.difference_update(who)
            self._note(a, t, f"resume robots {who} (SIGCONT)")
        elif kind in ("partition", "partition-end"):
            cut = cut_links(f.partition(), self.n)
            for pair in cut:
                self.down[pair] += 1 if kind == "partition" else -1
            emu.publish_links(self.link_state())
            self._note(a, t, (f"partition {f.targets!r}: {len(cut)} directed links down for {f.duration:g} s"
                              if kind == "partition" else f"partition {f.targets!r} healed"))
        elif kind == "link":
            for key in f.targets:
                self.retune.append([key, dict(f.link)])
            emu.publish_links(self.link_state())
            self._note(a, t, f"links {list(f.targets)} changed to {dict(f.link)} for {f.duration:g} s")
        elif kind == "link-end":
            for key in f.targets:
                entry = [key, dict(f.link)]
                if entry in self.retune:
                    self.retune.remove(entry)
            emu.publish_links(self.link_state())
            self._note(a, t, f"links {list(f.targets)} restored")
        elif kind == "heal-all":
            self.heal()
            self._note(a, t, "heal-all: every robot resumed, every link up")

    def heal(self) -> None:
        """Resume every paused robot and bring every link up (also used on stop)."""
        for i in sorted(self.paused):
            self.emu.signal_robot(i, signal.SIGCONT)
        self.paused.clear()
        if any(c > 0 for c in self.down.values()):
            self.down.clear()
            self.emu.publish_links(self.link_state())
        self.down.clear()
