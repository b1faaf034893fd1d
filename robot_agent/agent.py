"""One robot as one OS process: the core's ``RobotMachine`` driven over Zenoh.

Life of a robot (keys in ``robot_agent.net.Keys``):

1. open a session (client of the orchestrator's router by default);
2. subscribe to ``ctl/**`` (start, horizon, stop, links, final) and to the orchestrator's liveliness
   token; query ``ctl/view/<i>`` until the orchestrator answers with the robot's
   ``View``, the algorithm and the mode;
3. declare one subscriber per neighbour on ``robot/<k>/bids``, the bid and state
   publishers (``CongestionControl.BLOCK``), and only then its liveliness token
   ``alive/<i>``: once the orchestrator has seen every token, every subscription is in
   place and no round-0 message can be lost;
4. wait for ``ctl/start``, then run the synchroniser (below) until ``ctl/stop``,
   SIGTERM/SIGINT, or the orchestrator's token going away (or, when started by the
   orchestrator, its parent process dying);
5. publish a final state (counters, peak RSS), again every 0.2 s until the orchestrator
   lists this robot in ``ctl/final`` (at most 2 s), and close the session.

Synchronous mode (the local synchroniser). Iteration ``t`` (0-based) is: ``select``,
publish the round-t bid frame, wait until the round-t frame of *every* neighbour is
held (frames of later iterations from faster neighbours are buffered, older or
duplicate ones are dropped and counted), ``consensus`` on exactly those, publish the
state of iteration t+1 (assignment, round, counters). There is no central barrier:
the only thing a robot waits for besides its neighbours is the orchestrator's
*horizon*, a sliding window (``ctl/start``/``ctl/horizon`` carry ``horizon`` = how many
iterations a robot may complete). The orchestrator advances it as complete iterations
are observed, so robots stay at most a window ahead of the convergence check and never
run away past it, nor past ``max_iterations``.

Link faults. Every copy a robot receives from neighbour k goes through the directed
link ``swarm.links.LinkTable.link(k, i)`` (the same models as the in-process engine,
seeded per link from the scenario seed), evaluated at the receiver's wall-clock time
since its start signal: lost copies are discarded (``messages_lost``), delayed and
duplicated ones wait on a timer heap of the main loop until their delivery time.
``ctl/links`` (from the orchestrator's nemesis) carries the complete set of directed
links that are down (partitions) and the timed link changes in force; a robot applies
them to its own receive links (``LinkTable.apply_state``). Over a non-ideal link the synchroniser
retransmits: while it waits, every ``period`` it republishes its current and previous
iteration's frame for as long as some live neighbour has not yet been heard at a later
iteration (so a loss is only a delay and sync results stay the engine's, bit for bit).

Asynchronous mode (``swarm.async_engine``'s semantics on a wall clock): every
``period`` a robot runs ``consensus`` on the newest frame from each neighbour that has
arrived since it last acted, then ``select``, then broadcasts; algorithms with
``synchronous_rounds`` (GCAA) step only once they hold the current round's frame of every
live neighbour and resend the current and previous round's frame meanwhile. A robot is
*settled* after ``settle_activations`` quiet activations (convergence key and winning
bids unchanged), each having brought a frame from every live neighbour; the flag rides
on its state frames, and it keeps bidding until ``ctl/stop``.

Crashes: each robot watches every robot's liveliness token (``alive/*``). A token that
vanishes, and stays gone LOSS_GRACE_S with no ``ctl/stop`` in between, is a crash:
``RobotMachine.forget([k])`` (its bids are dropped, its tasks
auctioned again) and, in sync mode, k leaves the set the synchroniser waits for; a token
that comes back (a restart) is ``revive([k])`` (buffered frames of its old incarnation are
dropped). A restarted robot starts fresh; in sync mode it joins at the lowest iteration
its live neighbours are retransmitting, once it holds every live neighbour's frame of
that iteration (the first frames heard may be a neighbour's previous iteration).

The Zenoh side (declarations, callbacks that only enqueue bytes, the view query, control
payloads) is ``robot_agent.transport``; here everything runs on the main thread:
``RobotAgent`` (events, link models, waits, sending, the final state) and the run logic
of one mode, ``SyncRun`` (the local synchroniser) or ``AsyncRun``, both driving the
core's ``RobotMachine``.
"""

from __future__ import annotations

import heapq
import json
import math
import os
import resource
import signal
import sys
import time

import numpy as np
import zenoh

from swarm import algorithms, wire
from swarm.algorithms.protocol import RobotMachine, View
from swarm.convergence import Mailbox, Settler, settle_keys
from swarm.links import LinkTable

from .net import read_proc_status
from .pacing import Pacer
from .control import parse_control
from .transport import BID, BIDS, CTL, LIVE, ORCH, SIGNAL, Transport

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_NO_VIEW = 3
EXIT_ORCHESTRATOR_LOST = 4

#: Sync frames more than this many iterations past max(own iteration, horizon) are dropped
#: (no honest neighbour can be there: none runs past the horizon), so a flood of
#: well-formed future frames costs no memory.
MAX_AHEAD = 16
#: Async frames more than this many rounds past the robot's own round are dropped (a
#: restarted robot may be far behind honest neighbours, never this far).
MAX_ROUNDS_AHEAD = 100_000
#: Seconds a robot started by hand waits for a vanished orchestrator token or router
#: before it gives up (a spawned robot waits as long as its parent runs).
ORCHESTRATOR_GRACE_S = 30.0
#: the final state is re-published every FINAL_RESEND_S until the orchestrator confirms it
#: (``ctl/final``), for at most FINAL_ACK_S: a put still queued in the session when it
#: closes can be lost on a loaded host
FINAL_RESEND_S = 0.2
FINAL_ACK_S = 2.0
#: a vanished token is forgotten only after this long: at the end of a run a neighbour
#: exits once its final state is confirmed, and on a loaded link its token's going (a
#: declaration) can reach this robot ahead of the ``ctl/stop`` sent before it (data)
LOSS_GRACE_S = 0.3


def _cpu_ms() -> float:
    t = os.times()
    return 1000.0 * (t.user + t.system)


def log(robot, text: str) -> None:
    """One line of the robot's log, stamped with the wall clock (comparable across the
    processes of a host: what a crash-detection measurement reads)."""
    print(f"robot {robot} [{time.time():.3f}]: {text}", file=sys.stderr, flush=True)


class Stop(Exception):
    """Leave the run loop (stop command, signal, orchestrator lost)."""


class RobotAgent:
    """Events, link models, waiting and sending; the mode's logic is ``self.logic``."""

    def __init__(self, session: zenoh.Session, run: str, robot: int, *,
                 view_timeout_s: float = 60.0, parent_pid: int | None = None):
        self.net = Transport(session, run, robot)
        self.run = run
        self.robot = robot
        self.view_timeout_s = view_timeout_s
        self.parent_pid = parent_pid
        self.pending = self.net.pending
        self._wake = self.net.wake
        self.final_acked = False
        self.orchestrator_gone = False
        self.counters = {k: 0 for k in wire.STATE_COUNTERS}
        self.counters["pid"] = os.getpid()
        self.started = False
        self.restarted = False
        self.horizon = 0
        self.stop_reason: str | None = None
        self.exit_code = EXIT_OK
        self.iteration = 0
        self._ahead_counted = 0       # of the transport's dropped_ahead, in the counters
        self._last_check = time.monotonic()
        self._router_seen = False
        self._router_lost_at = None
        self._orchestrator_lost_at: float | None = None
        self.mode = "sync"
        self.logic: SyncRun | AsyncRun | None = None
        # faults (see the module doc)
        self.links: LinkTable | None = None       # None: ideal links, no link model at all
        self.t_origin = time.monotonic()
        self.timers: list = []                    # (delivery time, seq, sender, payload)
        self._tseq = 0
        self.dead: set[int] = set()
        self.losses: dict[int, float] = {}       # vanished token -> when it is forgotten
        self.sent_frames: dict[int, bytes] = {}   # iteration (sync) / round (async) -> frame
        self.next_resend = math.inf
        self.period_s = 0.05
        self.lockstep = False

    def notify(self, ev) -> None:
        self.net.notify(ev)

    # -- set-up ---------------------------------------------------------------------
    def setup(self) -> None:
        self.net.listen_control()
        # A spawned robot waits for its view as long as its parent, the orchestrator, runs
        # (a busy host starting hundreds of robots answers late; the orchestrator's own
        # ready timeout decides); a robot started by hand gives up after view_timeout_s.
        wait = math.inf if self.parent_pid is not None else self.view_timeout_s
        info = self.net.fetch_view(wait, self._poll_control)
        self.view = View.from_dict(info["view"])
        if self.view.robot != self.robot:
            raise RuntimeError(f"orchestrator sent the view of robot {self.view.robot}")
        self.mode = info.get("mode", "sync")
        self.alg_name = info["algorithm"]
        self.machine = RobotMachine(algorithms.get(self.alg_name), self.view)
        self.lockstep = self.machine.algorithm.synchronous_rounds
        self.schema = self.machine.algorithm.message_schema(len(self.view.tasks), self.view.n_robots, self.view.max_tasks)
        self.max_frame = int(info.get("max_frame_bytes", wire.MAX_FRAME_BYTES))
        self.period_s = float(info.get("period_s", self.period_s))
        self.neighbours = tuple(self.view.neighbours)
        if self.mode == "sync":
            self.logic = SyncRun(self)
            self.track_ceiling()
        else:
            self.logic = AsyncRun(self, int(info.get("settle_activations", Settler().activations)))
        if info.get("links") is not None:
            self.links = LinkTable.from_config(info["links"], seed=int(info.get("seed", 0)))
            self._apply_links(info.get("link_state"))
        dead = sorted(int(k) for k in info.get("dead", ()) if int(k) != self.robot)
        if dead:
            self.dead.update(dead)
            self.machine.forget(dead)
        if info.get("started"):        # a restart: the start signal went out long ago
            self.restarted = True
            self.started = True
            self.horizon = int(info.get("horizon", 0))
            self.track_ceiling()
        self.layout = wire.BidLayout(run=self.run, alg=self.alg_name, schema=self.schema,
                                     max_bytes=self.max_frame)
        # tasks that arrive (synchronous runs): from iteration ``at`` on, this robot's view
        # grows, and so do the frames (a layout per stage; 0-based iterations here)
        self.stages = []
        for entry in sorted(info.get("arrivals") or (), key=lambda e: int(e["at"])):
            view = View.from_dict(entry["view"])
            schema = self.machine.algorithm.message_schema(len(view.tasks), view.n_robots, view.max_tasks)
            self.stages.append((int(entry["at"]) - 1, view, wire.BidLayout(
                run=self.run, alg=self.alg_name, schema=schema, max_bytes=self.max_frame)))
        self.stage = 0
        self.due_stage = min(int(info.get("stage", 0)), len(self.stages))   # async: announced
        self.base_layout = self.layout
        self._senders = frozenset(self.neighbours) - {self.robot}
        self.net.declare_robot(self.neighbours, self.view.n_robots, lossless=self.mode == "sync")
        self.counters["cpu_ready_ms"] = int(_cpu_ms())
        self.t_origin = time.monotonic()

    # -- link faults ----------------------------------------------------------------
    def _apply_links(self, body) -> None:
        """The nemesis' link state (``FaultState.link_state``) on this robot's receive
        links, by the rule the in-process engine uses (``LinkTable.apply_state``)."""
        if self.links is None or not isinstance(body, dict):
            return
        pairs = [(k, self.robot) for k in self.neighbours]
        try:
            self.links.apply_state(body, pairs)
        except (TypeError, ValueError, AttributeError) as exc:
            log(self.robot, f"ignored a malformed ctl/links payload: {exc}")
            return
        log(self.robot, "links applied " + json.dumps(self.links.describe(pairs), sort_keys=True))

    def _on_copy(self, k: int, payload: bytes, t_arrived: float) -> None:
        """One copy from neighbour k reached this robot: through the link model."""
        c = self.counters
        c["messages_link_in"] += 1
        times = self.links.link(k, self.robot).transmit(t_arrived - self.t_origin)
        if not times:
            c["messages_lost"] += 1
            c["messages_dropped"] += 1
            return
        now = time.monotonic() - self.t_origin
        for d in times:
            if d <= now:
                self._on_bid(k, payload)
            else:
                self._tseq += 1
                heapq.heappush(self.timers, (d, self._tseq, k, payload))

    def _fire_timers(self) -> None:
        timers = self.timers
        if not timers:
            return
        now = time.monotonic() - self.t_origin
        while timers and timers[0][0] <= now:
            _, _, k, payload = heapq.heappop(timers)
            self._on_bid(k, payload)

    # -- events ---------------------------------------------------------------------
    def _handle(self, ev) -> None:
        kind, key, payload = ev
        if kind == BID:     # over ideal links ``_handle_pending`` takes copies straight in
            self._on_copy(key, payload[0], payload[1])
        elif kind == BIDS:
            for k, frame in zip(key, payload[0]):
                self._on_copy(k, frame, payload[1])
        elif kind == CTL:
            self._on_control(key, payload)
        elif kind == LIVE:
            self._on_liveliness(key, payload)
        elif kind == ORCH:
            self._on_orchestrator(up=payload)
        elif kind == SIGNAL:
            self.stop_reason = f"signal {key}"

    def _on_orchestrator(self, up: bool) -> None:
        """The orchestrator's token came or went. After a stop its going is the normal
        end; otherwise it may only be slow (or this robot's link may have dropped and be
        reconnecting), so the robot waits (``_check_alive``)."""
        self.orchestrator_gone = not up
        if up:
            if self._orchestrator_lost_at is not None:
                log(self.robot, "orchestrator's token back")
            self._orchestrator_lost_at = None
        elif not self.stop_reason and self._orchestrator_lost_at is None:
            self._orchestrator_lost_at = time.monotonic()
            log(self.robot, "orchestrator's token vanished: waiting for it"
                + (" (its process, our parent, still runs)" if self.parent_pid is not None else ""))

    def _on_liveliness(self, k: int, up: bool) -> None:
        """A robot's token went (forgotten LOSS_GRACE_S later, ``_forget_losses``) or came
        back (revived). Not once this robot has stopped: its allocation is final, and at the
        end of a run every neighbour's token goes as it exits."""
        if k == self.robot or not 0 <= k < self.view.n_robots or self.stop_reason:
            return
        if not up and k not in self.dead:
            if k not in self.losses:
                self.losses[k] = time.monotonic() + LOSS_GRACE_S
                log(self.robot, f"robot {k} token gone (liveliness): forgotten in {LOSS_GRACE_S} s "
                                "unless the run stops")
            return
        if up and self.losses.pop(k, None) is not None:     # back at once: a restart too
            self._forget(k)
        if up and k in self.dead:
            self.dead.discard(k)
            self.machine.revive([k])
            self.logic.revive(k)
            log(self.robot, f"robot {k} back (liveliness): revived")

    def _forget_losses(self) -> None:
        """Forget the robots whose token has been gone LOSS_GRACE_S (none after a stop)."""
        now = time.monotonic()
        for k, due in sorted(self.losses.items()):
            if due <= now and not self.stop_reason:
                del self.losses[k]
                self._forget(k)

    def _forget(self, k: int) -> None:
        self.dead.add(k)
        self.machine.forget([k])
        self.logic.forget(k)
        log(self.robot, f"robot {k} lost (liveliness): forgotten")

    def _on_bid(self, k: int, payload: bytes) -> None:
        self._on_bids([k], [payload])

    def take_up_arrivals(self, t: int | None = None) -> bool:
        """Take up the arrival stages due (``Algorithm.add_tasks``): in sync mode those of
        iterations up to ``t`` (before its Phase 1), in async mode those the orchestrator
        announced on ``ctl/arrivals``. Returns whether any was taken up."""
        took = False
        while self.stage < len(self.stages) and (
                self.stages[self.stage][0] <= t if t is not None else self.stage < self.due_stage):
            _, view, layout = self.stages[self.stage]
            self.machine.add_tasks(view)
            self.view, self.layout = view, layout
            self.schema = layout.schema
            self.stage += 1
            took = True
            log(self.robot, f"iteration {self.iteration}: {len(view.tasks)} tasks known (tasks arrived)")
        return took

    def _stage_check(self, k: int, buf: bytes):
        """A frame that another stage's layout accepts for one of that stage's iterations
        (a neighbour already past an arrival, or a late copy from before one), else None."""
        starts = [0] + [s for s, _, _ in self.stages] + [math.inf]
        layouts = [self.base_layout] + [lay for _, _, lay in self.stages]
        for i, layout in enumerate(layouts):
            if layout is self.layout:
                continue
            try:
                rnd, it, frame = layout.check(buf, k)
            except wire.WireError:
                continue
            if self.mode != "sync":          # async: a frame of another stage is only stale
                return OTHER_STAGE
            if starts[i] <= it < starts[i + 1]:
                return rnd, it, frame
        return None

    def _on_bids(self, ks: list[int], payloads: list[bytes]) -> None:
        """Bid copies from senders ``ks`` reached this robot: checked together
        (``BidLayout.check_many``), then kept for their round or counted as dropped."""
        c, senders, dead, keep = self.counters, self._senders, self.dead, self.logic.keep
        received = 0
        checked = self.layout.check_many(payloads, ks)
        if self.stages:
            checked = [got if got.__class__ is tuple else (self._stage_check(k, buf) or got)
                       for k, buf, got in zip(ks, payloads, checked)]
        for k, got in zip(ks, checked):
            if got is OTHER_STAGE:
                dropped = "messages_stale"
            elif got.__class__ is tuple and k in senders and k not in dead:     # the usual case
                dropped = keep(k, *got)
                if dropped is None:
                    received += 1
                    continue
            elif k not in senders or isinstance(got, wire.WireError):
                dropped = "messages_invalid"
            else:
                dropped = "messages_stale"
            c[dropped] += 1
            c["messages_dropped"] += 1
        c["messages_received"] += received

    def _on_control(self, key: str, payload: bytes) -> None:
        control = parse_control(key, payload, self.robot)
        if control is None:
            return
        what, value = control
        if what == "links":
            self._apply_links(value)
        elif what == "final":
            self.final_acked = value
        elif what == "start":
            self.started = True
            self.horizon = max(self.horizon, value)
            self.track_ceiling()
        elif what == "horizon":
            self.horizon = max(self.horizon, value)
            self.track_ceiling()
        elif what == "stop":
            self.stop_reason = f"stop ({value})"
        elif what == "arrivals":
            self.due_stage = max(self.due_stage, min(value, len(self.stages)))

    def _poll_control(self) -> None:
        self._handle_pending()
        self._check_alive()
        if self.stop_reason:
            raise Stop

    def _check_alive(self) -> None:
        now = time.monotonic()
        if now - self._last_check < 1.0:
            return
        self._last_check = now
        if self.parent_pid is not None and os.getppid() != self.parent_pid:
            self.stop_reason = "parent process gone"
            self.exit_code = EXIT_ORCHESTRATOR_LOST
            return
        # A spawned robot's orchestrator is its parent: while that runs (a robot dies with
        # it), a vanished token or router only means slow. A robot started by hand has
        # only the token and the router to go by, and gives up after ORCHESTRATOR_GRACE_S.
        if self.net.has_router():
            self._router_seen, self._router_lost_at = True, None
        elif self._router_seen and self._router_lost_at is None:
            self._router_lost_at = now
        if self.parent_pid is not None:
            return
        if self._router_lost_at is not None and now - self._router_lost_at > ORCHESTRATOR_GRACE_S:
            self.stop_reason = "router gone"
            self.exit_code = EXIT_ORCHESTRATOR_LOST
        elif self._orchestrator_lost_at is not None and now - self._orchestrator_lost_at > ORCHESTRATOR_GRACE_S:
            self.stop_reason = "orchestrator gone"
            self.exit_code = EXIT_ORCHESTRATOR_LOST

    def _handle_pending(self) -> None:
        """Handle queued events in order; without a link model, runs of bid copies go
        straight in together (``_on_bids``). Every copy that arrived counts towards the
        robot's pace, before the link model (whose losses are the experiment's)."""
        pending, handle = self.pending, self._handle
        direct = self.links is None
        ks, payloads = [], []
        arrived = 0
        while pending:
            ev = pending.popleft()
            kind = ev[0]
            if kind == BIDS:
                n = len(ev[1])
                arrived += n
                self.net.taken += n
                if direct:
                    ks += ev[1]
                    payloads += ev[2][0]
                    continue
            elif kind == BID:
                arrived += 1
                if direct:
                    ks.append(ev[1])
                    payloads.append(ev[2][0])
                    continue
            if ks:
                self._on_bids(ks, payloads)
                ks, payloads = [], []
            handle(ev)
        if ks:
            self._on_bids(ks, payloads)
        if arrived:
            self.logic.arrived(arrived)
        if self.timers:
            self._fire_timers()
        if self.losses:
            self._forget_losses()

    def _wait(self, done, missing=None, timeout: float = 0.5, deadline: float | None = None) -> None:
        """Handle events until ``done()``; raises Stop. ``missing()``: how many more
        items are needed at least (wake-up threshold), default 1. Meanwhile delayed
        copies are delivered on time and, over lossy links, frames retransmitted."""
        lossy = self.links is not None
        resending = lossy and self.logic.resends
        net = self.net
        while True:
            self._handle_pending()
            if self.stop_reason:
                raise Stop
            if done():
                return
            if resending:
                self.logic.resend()
            net.wake_at = max(1, missing()) if (missing is not None and not lossy) else 1
            self._wake.clear()
            if not self.pending:
                wait = timeout
                now = time.monotonic()
                if deadline is not None:
                    wait = min(wait, deadline - now)
                if resending:
                    wait = min(wait, self.next_resend - now)
                if self.timers:
                    wait = min(wait, self.timers[0][0] - (now - self.t_origin))
                if self.losses:
                    wait = min(wait, min(self.losses.values()) - now)
                if wait > 0:
                    self._wake.wait(wait)
            self._check_alive()

    # -- sending ----------------------------------------------------------------------
    def _put(self, frame: bytes, resent: bool = False) -> None:
        self.net.bid_pub.put(frame)
        self.counters["messages_sent"] += 1
        if resent:
            self.counters["messages_resent"] += 1

    def _keep_sent(self, key: int, frame: bytes) -> None:
        """Keep a frame (and the previous one) for retransmission."""
        self.sent_frames[key] = frame
        for old in [r for r in self.sent_frames if r < key - 1]:
            del self.sent_frames[old]

    def _send(self, key: int, frame: bytes) -> None:
        """Publish a new frame and keep it (and the previous one) for retransmission."""
        self._put(frame)
        if self.links is not None or self.lockstep:
            self._keep_sent(key, frame)
            self.next_resend = time.monotonic() + self.period_s

    def stack(self, frames: dict[int, bytes]):
        """Checked frames by sender as the core's ``Bids`` (sorted by sender)."""
        return self.layout.stack([frames[k] for k in sorted(frames)])

    def live_neighbours(self) -> list[int]:
        return [k for k in self.neighbours if k not in self.dead]

    def bid_frame(self, iteration: int) -> bytes:
        """This robot's current bid message as a frame of ``iteration``."""
        b = self.machine.outgoing_bids()
        return self.layout.encode(self.robot, int(b.round[0]), iteration,
                                  {name: a[0] for name, a in b.fields.items()})

    def track_ceiling(self) -> None:
        """Sync frames past max(iteration, horizon) + MAX_AHEAD are dropped (no honest
        neighbour can be there): the transport drops them on arrival, counted as invalid
        (``publish_state``). Called whenever either bound moves."""
        if isinstance(self.logic, SyncRun):
            self.net.ceiling = max(self.iteration, self.horizon) + MAX_AHEAD

    def publish_state(self, final: bool = False) -> None:
        c = self.counters
        ahead = self.net.dropped_ahead - self._ahead_counted      # dropped on arrival
        if ahead:
            c["messages_invalid"] += ahead
            c["messages_dropped"] += ahead
            self._ahead_counted += ahead
        if final:
            c.update(read_proc_status())
        else:       # the peak RSS without reading /proc (which costs ~0.5 ms at 120 robots)
            c["vmhwm_kb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        c["cpu_ms"] = int(_cpu_ms())
        m = self.machine
        y = m.algorithm.winning_bids(m.state)
        y = None if y is None else np.asarray(y[0], dtype=np.float64).ravel()
        path = m.assignment()
        self.net.state_pub.put(wire.encode_state(
            run=self.run, alg=self.alg_name, sender=self.robot, iteration=self.iteration,
            round=m.round, path=path, counters=c, y=y, ckey=repr(m.convergence_key()).encode(),
            final=final, settled=self.logic is not None and self.logic.settled))

    # -- the run ----------------------------------------------------------------------
    def main(self) -> int:
        try:
            self.setup()
        except Stop:
            return self.exit_code
        except (TimeoutError, RuntimeError, ValueError, KeyError) as exc:
            log(self.robot, f"cannot start: {exc}")
            return EXIT_NO_VIEW
        try:
            self._wait(lambda: self.started)
            self.logic.run()
        except Stop:
            pass
        self._send_final_state()
        c = self.counters
        log(self.robot, f"done after {self.iteration} iterations ({self.stop_reason or 'end'}); "
                        f"sent {c['messages_sent']}, received {c['messages_received']}, dropped "
                        f"{c['messages_dropped']} (lost on links {c['messages_lost']}); "
                        f"cpu s per thread: {_thread_cpu()}")
        return self.exit_code

    def _send_final_state(self) -> None:
        """Publish the final state until the orchestrator confirms it (``ctl/final``), at
        most FINAL_ACK_S; not at all waiting when the orchestrator is known to be gone."""
        deadline = time.monotonic() + FINAL_ACK_S
        while True:
            try:
                self.publish_state(final=True)
            except Exception as exc:     # the session may already be gone
                log(self.robot, f"final state not sent: {exc}")
                return
            if self.exit_code == EXIT_ORCHESTRATOR_LOST:
                return
            resend_at = min(deadline, time.monotonic() + FINAL_RESEND_S)
            while not (self.final_acked or self.orchestrator_gone) and time.monotonic() < resend_at:
                self._wake.clear()
                if not self.pending:
                    self._wake.wait(max(0.0, resend_at - time.monotonic()))
                self._handle_pending()
            if self.final_acked or self.orchestrator_gone or time.monotonic() >= deadline:
                if not self.final_acked:
                    log(self.robot, "final state not confirmed by the orchestrator")
                return

    def close(self) -> None:
        self.net.close()


#: ``_stage_check``'s answer for an asynchronous robot's frame of another arrival stage.
OTHER_STAGE = object()


class SyncRun:
    """The local synchroniser (module doc): per-iteration buffers of neighbours' frames."""

    settled = False
    resends = True      # over lossy links, frames a neighbour may still wait for

    def __init__(self, agent: RobotAgent):
        self.agent = agent
        self.buffer: dict[int, dict[int, dict]] = {}
        self.seen_iter: dict[int, int] = {}       # newest iteration heard from each neighbour

    def keep(self, k: int, rnd: int, it: int, frame: bytes) -> str | None:
        """Buffer a checked frame; the counter it is dropped under, or None when kept."""
        a = self.agent
        now = a.iteration
        seen = self.seen_iter
        if it > seen.get(k, -1):
            seen[k] = it
        if it < now:                        # a past iteration
            return "messages_stale"
        slot = self.buffer.get(it)
        if slot is None:
            slot = self.buffer[it] = {}
        elif k in slot:                     # a duplicate
            return "messages_stale"
        slot[k] = frame
        return None

    def arrived(self, copies: int) -> None:
        pass        # a synchronous robot keeps its neighbours' pace

    def forget(self, k: int) -> None:
        pass

    def revive(self, k: int) -> None:
        for slot in self.buffer.values():     # frames of its previous incarnation
            slot.pop(k, None)
        self.seen_iter.pop(k, None)

    def resend(self) -> None:
        """Republish the current and previous iteration's frames, each only while some
        live neighbour has not been heard at a later iteration (it may still be waiting
        for it)."""
        a = self.agent
        now = time.monotonic()
        if now < a.next_resend:
            return
        a.next_resend = now + a.period_s     # also with nothing sent yet: no busy wait
        if not a.sent_frames:
            return
        live = a.live_neighbours()
        for r, frame in sorted(a.sent_frames.items()):
            if any(self.seen_iter.get(k, -1) <= r for k in live):
                a._put(frame, resent=True)

    def _join_point(self) -> int | None:
        """The iteration a restarted robot can join at, or None while it cannot yet tell:
        the lowest of its live neighbours' newest iterations, and only once it holds
        *every* live neighbour's frame of that iteration."""
        live = self.agent.live_neighbours()
        if any(self.seen_iter.get(k, -1) < 0 for k in live):
            return None
        t = min((self.seen_iter[k] for k in live), default=0)
        slot = self.buffer.get(t, {})
        return t if all(k in slot for k in live) else None

    def _join(self) -> None:
        """A restarted robot: join at the lowest iteration that its live neighbours are
        (re)transmitting; they resend while it has not caught up.

        The first frames to arrive can understate a neighbour's iteration: one at s
        resends s-1 before s, so "heard at s-1" may be all that is known of it while a
        neighbour already at s+1 resends only s and s+1. Joining at s-1 then waits for a
        frame nobody sends any more while the others wait for this robot (a deadlock),
        so the join waits until every live neighbour's frame of the join iteration is
        held (the neighbours keep resending it: this robot is in their wait set)."""
        a = self.agent
        a._wait(lambda: self._join_point() is not None)
        a.iteration = self._join_point()
        a.track_ceiling()
        for it in [x for x in self.buffer if x < a.iteration]:
            del self.buffer[it]
        log(a.robot, f"restarted: joining at iteration {a.iteration}")

    def run(self) -> None:
        a = self.agent
        m = a.machine
        need = len(a.neighbours)
        if a.restarted:
            self._join()
        while True:
            a._wait(lambda: a.iteration < a.horizon)
            t = a.iteration
            if a.stages:
                a.take_up_arrivals(t)
            m.select()
            a._send(t, a.bid_frame(t))
            slot = self.buffer.setdefault(t, {})
            if a.dead or a.links is not None:
                live = a.live_neighbours
                a._wait(lambda: all(k in slot for k in live()))
                inbox = {k: v for k, v in self.buffer.pop(t).items() if k not in a.dead}
            else:
                a._wait(lambda: len(slot) >= need, lambda: need - len(slot))
                inbox = self.buffer.pop(t)
            m.consensus_bids(a.stack(inbox))
            a.iteration = t + 1
            a.track_ceiling()
            a.publish_state()


class AsyncRun:
    """``swarm.async_engine``'s semantics on a wall clock: act every period on what has
    arrived (``Mailbox``), settle locally (``Settler``)."""

    resends = False     # it broadcasts every period anyway

    def __init__(self, agent: RobotAgent, settle_activations: int):
        self.agent = agent
        self.settler = Settler(settle_activations)
        self.mailbox = Mailbox(agent.lockstep)    # frames not yet acted on
        self.pacer = Pacer(agent.period_s)

    @property
    def settled(self) -> bool:
        return self.settler.settled

    def keep(self, k: int, rnd: int, it: int, frame: bytes) -> str | None:
        if rnd > max(self.agent.machine.round, self.agent.iteration) + MAX_ROUNDS_AHEAD:
            return "messages_invalid"
        return None if self.mailbox.put(k, rnd, frame) else "messages_stale"

    def arrived(self, copies: int) -> None:
        self.pacer.arrived(copies)

    def forget(self, k: int) -> None:
        self.mailbox.forget(k)
        self.settler.reset()

    def revive(self, k: int) -> None:
        self.mailbox.forget(k)
        self.settler.forget(k)

    def _broadcast(self) -> None:
        a = self.agent
        m = a.machine
        r = m.round
        frame = a.bid_frame(a.iteration)
        if not a.lockstep:
            a._send(r, frame)
            return
        # A synchronised algorithm also resends last round's frame to laggards.
        a._keep_sent(r, frame)
        for _, f in sorted(a.sent_frames.items()):
            a._put(f, resent=f is not frame)

    def _lockstep_join_point(self) -> int | None:
        """The round a restarted lockstep robot can join at (as ``SyncRun._join_point``):
        the lowest of its live neighbours' newest rounds, once it holds every live
        neighbour's message of that round (they resend it while they wait for this robot)."""
        boxes = [self.mailbox.arrived.get(k) for k in self.agent.live_neighbours()]
        if not all(boxes):
            return None
        r = min((max(box) for box in boxes), default=0)
        return r if all(r in box for box in boxes) else None

    def _join_lockstep(self) -> None:
        """A restarted robot whose algorithm needs lined-up rounds (GCAA): starting at
        round 0 would wait for round-0 messages that nobody sends any more, while its
        neighbours wait for its current round (a deadlock)."""
        a = self.agent
        a._wait(lambda: self._lockstep_join_point() is not None)
        r = self._lockstep_join_point()
        a.machine.rejoin(r)
        self.mailbox.drop_below(r)
        log(a.robot, f"restarted: joining at round {r}")

    def run(self) -> None:
        a = self.agent
        m = a.machine
        settler, period = self.settler, a.period_s
        if a.restarted and a.lockstep:
            self._join_lockstep()
        m.select()
        self._broadcast()
        a.publish_state()
        settler.key = settle_keys(m.algorithm, m.state)[0]
        next_act = time.monotonic() + period
        while True:
            a._wait(lambda: time.monotonic() >= next_act, deadline=next_act)
            now = time.monotonic()
            live = a.live_neighbours()
            period = self.pacer.next_period(now, len(live))
            a.counters["period_ms_max"] = max(a.counters["period_ms_max"], round(1000 * period))
            next_act = max(next_act + period, now + 0.2 * period)
            a.counters["activations"] += 1
            if a.stages and a.take_up_arrivals():     # announced: older frames describe fewer tasks
                self.mailbox = Mailbox(a.lockstep)
                m.select()
                settler.reset()
                settler.key = settle_keys(m.algorithm, m.state)[0]
            take = self.mailbox.take(live, m.round)
            if take is not None:
                for k in take:
                    settler.heard(k)
                m.consensus_bids(a.stack({k: frame for k, (_, frame) in take.items()}))
                m.select()
            a.iteration += 1
            self._broadcast()
            if take is not None:
                settler.observe(settle_keys(m.algorithm, m.state)[0], live)
            a.publish_state()


def _thread_cpu() -> str:
    out = []
    try:
        for tid in sorted(os.listdir("/proc/self/task")):
            with open(f"/proc/self/task/{tid}/stat") as fh:
                rest = fh.read().rsplit(")", 1)
                name = rest[0].split("(", 1)[1]
                f = rest[1].split()
            out.append(f"{name}:{(int(f[11]) + int(f[12])) / os.sysconf('SC_CLK_TCK'):.2f}")
    except OSError:
        pass
    return " ".join(out)


def serve(conf, run: str, robot: int, *, view_timeout_s: float = 60.0,
          parent_pid: int | None = None) -> int:
    prof_dir = os.environ.get("ROBOT_AGENT_PROFILE")
    if prof_dir:      # developer aid: profile the main thread, log CPU per thread
        import cProfile
        prof = cProfile.Profile(time.thread_time)   # CPU of the main thread, not wall
        prof.enable()
        try:
            return _serve(conf, run, robot, view_timeout_s=view_timeout_s, parent_pid=parent_pid)
        finally:
            prof.disable()
            prof.dump_stats(os.path.join(prof_dir, f"robot-{robot}.prof"))
    return _serve(conf, run, robot, view_timeout_s=view_timeout_s, parent_pid=parent_pid)


def _serve(conf, run: str, robot: int, *, view_timeout_s: float = 60.0,
           parent_pid: int | None = None) -> int:
    with zenoh.open(conf) as session:
        agent = RobotAgent(session, run, robot, view_timeout_s=view_timeout_s, parent_pid=parent_pid)

        def on_signal(signum, _frame):
            agent.notify((SIGNAL, signum, None))

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        try:
            return agent.main()
        finally:
            agent.close()
