"""The orchestrator's monitor: robot states in, verdicts out.

Pure bookkeeping (no Zenoh, no processes, no clock of its own: every call that needs
the time is given ``now``). The coordinator (``orchestrator.runner.Emulation``) feeds it
decoded state frames, liveliness changes, process deaths and the nemesis' crashes and
restarts, and acts on what it answers.

Synchronous mode: the states of iteration t from every *required* robot make iteration t
complete. Required are all robots, less the crashed ones and restarted ones that joined
after t (or have not sent a state yet): a crashed robot has no entry in an iteration's
states. Complete iterations are checked in order with the one synchronous rule,
``swarm.convergence.SyncConvergence``: converged at t when every robot's
``convergence_key`` (robots send a 128-bit digest of it) equals iteration t-1's, the
assignment is feasible and the fault schedule is over with no robot rejoining;
``iterations = t - 1``. ``max_iterations`` gives a timeout with ``iterations = cap``. The
count comes from the states alone. After each complete iteration the horizon moves to
``t + window`` (never past the cap), so robots stay at most ``window`` iterations ahead.

Asynchronous mode: there are no common iterations. Converged when the schedule is over,
no robot is rejoining, every live robot's newest state arrived more than
``settle_margin`` after the last fault action and the last liveliness change and says
*settled*, and the live robots' paths are conflict-free and complete. Snapshots of the
live robots' paths are taken every ``snapshot_s`` for the recording.

Failure: a robot's token vanishing or its process exiting, unless the nemesis crashed it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

from swarm.convergence import SyncConvergence

STATUS_CONVERGED, STATUS_TIMEOUT, STATUS_FAILED, STATUS_INTERRUPTED = (
    "converged", "timeout", "failed", "interrupted")


@dataclass(frozen=True)
class Verdict:
    """How the run ends."""

    status: str
    iterations: int | None = None      # None: leave the count as it is
    reason: str = ""
    behind: tuple[int, ...] = ()       # a timeout: the robots whose state was missing


@dataclass(frozen=True)
class Note:
    """Something worth an event line, no verdict."""

    text: str
    level: str = "info"


@dataclass
class Checked:
    """One iteration as the monitor saw it (a complete sync iteration, or an async
    snapshot): what the recording shows."""

    t: int
    paths: list
    #: robot -> (path, winning bids or None, convergence-key digest or None); only robots
    #: whose state belongs to this iteration have an entry
    got: dict
    verdict: Verdict | None = None
    horizon: int | None = None         # a new horizon to publish before recording


#: How long a robot's liveliness token may stay away, its process not known to have exited,
#: before the robot is declared lost (a starved process is not a crashed one; a real crash
#: closes the robot's connection and its process exits, which is seen at once).
LIVENESS_GRACE_S = 30.0
#: How often an asynchronous run's team is snapshot for the recording, at most.
SNAPSHOT_S = 0.25


class Monitor:
    def __init__(self, n: int, problems: Callable[[Sequence], list], *, mode: str = "sync",
                 max_iterations: int = 10_000, window: int = 5, settle_margin: float = 0.2,
                 snapshot_s: float = SNAPSHOT_S, liveness_grace_s: float = LIVENESS_GRACE_S,
                 last_arrival: int = 0):
        self.n = n
        #: the iteration of the last task arrival: as the engine's rule starts afresh there,
        #: nothing confirms convergence up to it (``problems`` is the final task set's)
        self.last_arrival = last_arrival
        self.problems = problems
        self.mode = mode
        self.max_iterations = max_iterations
        self.window = window
        self.settle_margin = settle_margin
        self.snapshot_s = snapshot_s
        self.liveness_grace_s = liveness_grace_s
        self.rule = SyncConvergence(problems)
        # membership
        self.alive: set[int] = set()           # robots whose liveliness token is up
        self.ever_alive: set[int] = set()
        self.killed: set[int] = set()          # crashed by the nemesis (expected deaths)
        self.rejoining: set[int] = set()       # restarted, no state from them yet
        self.joined_at: dict[int, int] = {}    # restarted robot -> first iteration it sent
        self.gone_since: dict[int, float] = {}  # token gone, not crashed by the nemesis
        self.ready = False                     # every robot came up once
        self.started = False
        # states
        self.latest: dict = {}                 # robot -> newest state frame
        self.latest_t: dict[int, float] = {}   # when it arrived
        self.final: dict = {}                  # robot -> final state frame
        self.rounds: dict[int, dict[int, tuple]] = {}   # iteration -> robot -> (path, y, ckey)
        self.history: list[list] = []          # checked iterations (async: snapshots)
        self.paths: list = []
        self._prev_paths = None
        self.horizon = 0
        self.last_change_t: float | None = None   # last time a robot's path changed
        self.t_liveliness = 0.0                # last token change after the start
        self._last_snapshot = 0.0

    # -- inputs -------------------------------------------------------------------------
    def start(self) -> int:
        """The start signal goes out now; returns its horizon."""
        self.started = True
        self.horizon = min(self.window, self.max_iterations)
        return self.horizon

    def token_changed(self, now: float) -> None:
        """Some robot's liveliness token came or went (async settling waits after it)."""
        if self.started:
            self.t_liveliness = now

    def robot_up(self, i: int) -> Note | None:
        note = None
        if i not in self.ever_alive and not self.ready:
            note = Note(f"robot {i} ready")
        elif i in self.killed and i not in self.alive:
            note = Note(f"robot {i} back (liveliness token)")
            self.killed.discard(i)
        elif self.gone_since.pop(i, None) is not None:
            note = Note(f"robot {i}'s liveliness token is back: it was slow, not dead")
        self.alive.add(i)
        self.ever_alive.add(i)
        return note

    def robot_down(self, i: int, now: float, running: bool = False) -> Note | None:
        """Robot i's liveliness token vanished. A crash the nemesis made is expected; any
        other is a failure only if the process exits (``robot_exited``) or the token stays
        away for ``liveness_grace_s`` (``lost``): a starved process or a dropped link
        looks the same for a while, and a slow robot is not a dead one."""
        was = i in self.alive
        self.alive.discard(i)
        if i in self.killed:          # crashed by the nemesis, which said so
            return None
        if self.ready and was:
            self.gone_since.setdefault(i, now)
            why = "its process still runs" if running else "no process of it here to ask"
            return Note(f"robot {i}'s liveliness token vanished ({why}); waiting up to "
                        f"{self.liveness_grace_s:g} s for it", level="warning")
        return None

    def lost(self, now: float) -> Verdict | None:
        """A robot whose token stayed away for the grace period is lost: a failure."""
        for i, since in sorted(self.gone_since.items()):
            if now - since > self.liveness_grace_s:
                return Verdict(STATUS_FAILED, reason=f"robot {i} lost: its liveliness token "
                               f"vanished {now - since:.1f} s ago and did not come back")
        return None

    def robot_exited(self, i: int, how: str) -> Verdict | None:
        """A robot's process ended (``how`` says how): a failure unless it was crashed."""
        return None if i in self.killed else Verdict(STATUS_FAILED, reason=how)

    def crashed(self, i: int) -> None:
        """The nemesis crashed robot i: its death is expected, and from now on no
        iteration needs it. States it sent for iterations not yet checked are dropped
        (robots run up to a window ahead): convergence must be confirmed by the survivors
        alone, never by a dead robot's last word."""
        self.killed.add(i)
        self.alive.discard(i)
        for got in self.rounds.values():
            got.pop(i, None)

    def restarted(self, i: int) -> None:
        """Robot i runs again with fresh state: what it sent before no longer counts."""
        for d in (self.latest, self.latest_t, self.final, self.joined_at):
            d.pop(i, None)
        self.rejoining.add(i)

    def state(self, i: int, frame, now: float) -> None:
        """A decoded state frame of robot i (``swarm.wire.Frame``)."""
        prev = self.latest.get(i)
        if prev is not None and not frame.final and prev.path() != frame.path():
            self.last_change_t = now
        if i in self.rejoining and not frame.final:
            self.rejoining.discard(i)
            self.joined_at[i] = frame.iteration
            self.last_change_t = now
        self.latest[i] = frame
        self.latest_t[i] = now
        if frame.final:
            self.final[i] = frame
        elif frame.iteration >= 1:
            self.rounds.setdefault(frame.iteration, {})[i] = (frame.path(), frame.arrays.get("y"),
                                                              frame.ckey())

    # -- views --------------------------------------------------------------------------
    def dead(self) -> list[int]:
        """Robots crashed and not back: what a restarted robot must forget."""
        return sorted(self.killed - self.alive - self.rejoining)

    def live(self) -> list[int]:
        return [i for i in range(self.n) if i not in self.killed]

    def required(self, t: int) -> list[int]:
        """The robots whose state iteration t needs: all, less crashed ones and restarted
        ones that joined later (or not yet)."""
        if not self.killed and not self.joined_at and not self.rejoining:
            return list(range(self.n))
        return [i for i in range(self.n) if i in self.alive and i not in self.rejoining
                and self.joined_at.get(i, 0) <= t]

    # -- verdicts -----------------------------------------------------------------------
    def next_iteration(self, now: float, faults_over: bool = True) -> Checked | None:
        """Synchronous mode: check the next complete iteration, or None while it is not."""
        t = len(self.history) + 1
        got = self.rounds.get(t)
        if got is None:
            return None
        req = self.required(t)
        if len(req) == self.n:
            if len(got) < self.n:
                return None
        elif not req or any(i not in got for i in req):
            return None
        paths = [got[i][0] if i in req else () for i in range(self.n)]
        # What the engine compares: Algorithm.convergence_key (digests of it).
        key = [(got[i][2] if got[i][2] is not None else got[i][0]) if i in req else None
               for i in range(self.n)]
        del self.rounds[t]
        self.history.append(paths)
        self.paths = paths
        if self._prev_paths != paths:
            self.last_change_t = now
        self._prev_paths = paths
        out = Checked(t, paths, got)
        cap = self.max_iterations
        ready = faults_over and not self.rejoining and t > self.last_arrival
        if self.rule.confirms(key, paths, ready=ready):
            out.verdict = Verdict(STATUS_CONVERGED, SyncConvergence.iterations(t))
        elif t >= cap:
            out.verdict = Verdict(STATUS_TIMEOUT, cap, f"max_iterations ({cap}) reached")
        else:
            h = min(t + self.window, cap)
            if h > self.horizon:
                self.horizon = out.horizon = h
        return out

    def check_async(self, now: float, faults_over: bool, last_fault_t: float
                    ) -> tuple[Checked | None, Verdict | None]:
        """Asynchronous mode: a snapshot for the recording (at most every ``snapshot_s``)
        and the verdict, if any. ``last_fault_t``: when the last fault action was due."""
        live = sorted(self.alive)
        latest = self.latest
        paths = [latest[i].path() if (i in live and i in latest) else () for i in range(self.n)]
        self.paths = paths
        snap = None
        if now - self._last_snapshot >= self.snapshot_s:
            self._last_snapshot = now
            got = {i: (paths[i], latest[i].arrays.get("y") if i in latest else None, None)
                   for i in range(self.n)}
            self.history.append(paths)
            snap = Checked(len(self.history), paths, got)
        if not faults_over or self.rejoining or not live:
            return snap, None
        # States must postdate the last fault action and the last liveliness change by a
        # margin: robots learn of both (ctl/links, tokens) a little after the orchestrator.
        t_last = max(last_fault_t, self.t_liveliness) + self.settle_margin
        for i in live:
            f = latest.get(i)
            if f is None or not f.settled or f.final or self.latest_t[i] <= t_last:
                return snap, None
        if self.problems(paths):
            return snap, None
        return snap, Verdict(STATUS_CONVERGED, max(latest[i].iteration for i in live))

    def timeout(self, timeout_s: float, faults_over: bool) -> Verdict:
        """The wall-clock limit passed: the verdict names what was missing."""
        t = len(self.history) + 1
        if self.mode != "async":
            behind = sorted(set(range(self.n)) - set(self.rounds.get(t, {})))
            reason = (f"timeout_s ({timeout_s:g} s) reached; iteration {t} never "
                      f"completed: no state from robots {', '.join(map(str, behind[:20]))}"
                      + (" ..." if len(behind) > 20 else ""))
            return Verdict(STATUS_TIMEOUT, len(self.history), reason, tuple(behind))
        live = sorted(self.alive)
        latest = self.latest
        behind = [i for i in live if not (i in latest and latest[i].settled)]
        iterations = max((latest[i].iteration for i in live if i in latest), default=0)
        problems = self.problems(self.paths) if self.paths else ["no states"]
        reason = (f"timeout_s ({timeout_s:g} s) reached; "
                  + (f"not settled: robots {', '.join(map(str, behind[:20]))}" if behind
                     else "every live robot settled")
                  + (f"; assignment: {problems[0]}" if problems else "")
                  + ("" if faults_over else "; fault schedule not over"))
        return Verdict(STATUS_TIMEOUT, iterations, reason, tuple(behind))
