"""One robot as one OS process: a Zenoh session around the core's ``RobotMachine``.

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
them to its own receive links (``set_down``). Over a non-ideal link the synchroniser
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
vanishes is a crash: ``RobotMachine.forget([k])`` (its bids are dropped, its tasks
auctioned again) and, in sync mode, k leaves the set the synchroniser waits for; a token
that comes back (a restart) is ``revive([k])`` (buffered frames of its old incarnation are
dropped). A restarted robot starts fresh; in sync mode it joins at the lowest iteration
its live neighbours are retransmitting, once it holds every live neighbour's frame of
that iteration (the first frames heard may be a neighbour's previous iteration).

Callbacks run on Zenoh's own threads (``indirect=False``: no Python thread per
subscriber) and only enqueue raw bytes; decoding, validation and the algorithm run on
the main thread.
"""

from __future__ import annotations

import heapq
import json
import math
import os
import collections
import threading
import signal
import sys
import time

import numpy as np
import zenoh
from zenoh.handlers import Callback

from swarm import algorithms
from swarm.algorithms.protocol import RobotMachine, View
from swarm.convergence import Mailbox, Settler, settle_keys
from swarm.links import LinkTable

from swarm import wire
from .net import Keys, read_proc_status, undeclare_all

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_NO_VIEW = 3
EXIT_ORCHESTRATOR_LOST = 4

_BID, _CTL, _ORCH, _SIGNAL, _LIVE = 0, 1, 2, 3, 4
#: Frames further ahead than this are not buffered (no honest neighbour can be there).
MAX_AHEAD = 100_000
#: Seconds without any router before a client robot gives up.
ROUTER_LOSS_S = 5.0
#: the final state is re-published every FINAL_RESEND_S until the orchestrator confirms it
#: (``ctl/final``), for at most FINAL_ACK_S: a put still queued in the session when it
#: closes can be lost on a loaded host
FINAL_RESEND_S = 0.2
FINAL_ACK_S = 2.0


def _cpu_ms() -> float:
    t = os.times()
    return 1000.0 * (t.user + t.system)


def log(robot, text: str) -> None:
    print(f"robot {robot}: {text}", file=sys.stderr, flush=True)


class Stop(Exception):
    """Leave the run loop (stop command, signal, orchestrator lost)."""


class RobotAgent:
    def __init__(self, session: zenoh.Session, run: str, robot: int, *,
                 view_timeout_s: float = 60.0, parent_pid: int | None = None):
        self.session = session
        self.keys = Keys(run)
        self.run = run
        self.robot = robot
        self.view_timeout_s = view_timeout_s
        self.parent_pid = parent_pid
        # Zenoh threads append here; the main thread is woken only when enough has
        # arrived (``_wake_at`` items: the bids it still misses) or on any control event.
        self.pending: collections.deque = collections.deque()
        self._wake = threading.Event()
        self.final_acked = False
        self.orchestrator_gone = False
        self._wake_at = 1
        self.counters = {k: 0 for k in wire.STATE_COUNTERS}
        self.counters["pid"] = os.getpid()
        self.started = False
        self.restarted = False
        self.horizon = 0
        self.stop_reason: str | None = None
        self.exit_code = EXIT_OK
        self.iteration = 0
        self.buffer: dict[int, dict[int, dict]] = {}
        self._keep = []            # declared entities, kept alive until close
        self._last_check = time.monotonic()
        self._router_seen = False
        self._router_lost_at = None
        # faults (see the module doc)
        self.mode = "sync"
        self.links: LinkTable | None = None       # None: ideal links, no link model at all
        self.t_origin = time.monotonic()
        self.timers: list = []                    # (delivery time, seq, sender, payload)
        self._tseq = 0
        self.dead: set[int] = set()
        self.seen_iter: dict[int, int] = {}       # newest iteration heard from each neighbour
        self.sent_frames: dict[int, bytes] = {}   # iteration (sync) / round (async) -> frame
        self.next_resend = math.inf
        self.period_s = 0.05
        self.settler = Settler()
        self.mailbox = Mailbox()                  # async mode: frames not yet acted on
        self.lockstep = False

    # -- set-up ---------------------------------------------------------------------
    def _on_ctl(self, sample) -> None:
        self.notify((_CTL, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_orchestrator(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self.notify((_ORCH, None, None))

    def _on_alive(self, sample) -> None:
        tail = str(sample.key_expr).rsplit("/", 1)[-1]
        if tail.isdigit():
            self.notify((_LIVE, int(tail), sample.kind == zenoh.SampleKind.PUT))

    def _bid_callback(self, k: int):
        pending, wake = self.pending, self._wake
        mono = time.monotonic

        def cb(sample, _k=k, _append=pending.append):
            _append((_BID, _k, (sample.payload.to_bytes(), mono())))
            if len(pending) >= self._wake_at:
                wake.set()
        return cb

    def notify(self, ev) -> None:
        """Enqueue an event that always wakes the main thread (control, signals)."""
        self.pending.append(ev)
        self._wake.set()

    def fetch_view(self) -> dict:
        deadline = time.monotonic() + self.view_timeout_s
        key = self.keys.view(self.robot)
        last = None
        while True:
            self._poll_control()
            for reply in self.session.get(key, timeout=5.0):
                ok = reply.ok
                if ok is None:      # e.g. a timeout while the host is busy starting robots
                    last = reply.err.payload.to_string()
                    continue
                try:
                    return json.loads(ok.payload.to_bytes())
                except ValueError:
                    raise RuntimeError("orchestrator sent a malformed view") from None
            if time.monotonic() > deadline:
                raise TimeoutError(f"no answer on {key} within {self.view_timeout_s:.0f} s"
                                   + (f" (last error: {last})" if last else ""))
            time.sleep(0.2)

    def setup(self) -> None:
        s = self.session
        self._keep.append(s.declare_subscriber(self.keys.ctl("**"), Callback(self._on_ctl, indirect=False)))
        self._keep.append(s.liveliness().declare_subscriber(
            self.keys.orchestrator_alive, Callback(self._on_orchestrator, indirect=False), history=True))
        info = self.fetch_view()
        self.view = View.from_dict(info["view"])
        if self.view.robot != self.robot:
            raise RuntimeError(f"orchestrator sent the view of robot {self.view.robot}")
        self.mode = info.get("mode", "sync")
        self.alg_name = info["algorithm"]
        self.machine = RobotMachine(algorithms.get(self.alg_name), self.view)
        self.lockstep = self.machine.algorithm.synchronous_rounds
        self.schema = self.machine.algorithm.message_schema(len(self.view.tasks), self.view.n_robots)
        self.max_frame = int(info.get("max_frame_bytes", wire.MAX_FRAME_BYTES))
        self.period_s = float(info.get("period_s", self.period_s))
        self.settler = Settler(int(info.get("settle_activations", self.settler.activations)))
        self.mailbox = Mailbox(self.lockstep)
        self.neighbours = tuple(self.view.neighbours)
        self._neigh_set = frozenset(self.neighbours)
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
        self._decoders = {k: wire.BidDecoder(run=self.run, alg=self.alg_name, sender=k, schema=self.schema,
                                             max_bytes=self.max_frame) for k in self.neighbours}
        for k in self.neighbours:
            self._keep.append(s.declare_subscriber(self.keys.bids(k), Callback(self._bid_callback(k), indirect=False)))
        self.bid_pub = s.declare_publisher(self.keys.bids(self.robot),
                                           congestion_control=zenoh.CongestionControl.BLOCK)
        self.state_pub = s.declare_publisher(self.keys.state(self.robot),
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        self._keep += [self.bid_pub, self.state_pub]
        # Every robot's token, not only the neighbours': a crash anywhere frees tasks.
        self._keep.append(s.liveliness().declare_subscriber(
            f"{self.keys.prefix}/alive/*", Callback(self._on_alive, indirect=False), history=True))
        # Last: the token says "all my subscriptions are in place".
        self.token = s.liveliness().declare_token(self.keys.alive(self.robot))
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
        if self.links is None:
            self._on_bid(k, payload)
            return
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
        if kind == _BID:
            self._on_copy(key, payload[0], payload[1])
        elif kind == _CTL:
            self._on_control(key, payload)
        elif kind == _LIVE:
            self._on_liveliness(key, payload)
        elif kind == _ORCH:
            self.orchestrator_gone = True
            if not self.stop_reason:       # after a stop it is the orchestrator's normal exit
                self.stop_reason = "orchestrator gone"
                self.exit_code = EXIT_ORCHESTRATOR_LOST
        elif kind == _SIGNAL:
            self.stop_reason = f"signal {key}"

    def _on_liveliness(self, k: int, up: bool) -> None:
        if k == self.robot or not 0 <= k < self.view.n_robots:
            return
        if not up and k not in self.dead:
            self.dead.add(k)
            self.machine.forget([k])
            self.mailbox.forget(k)
            self.settler.reset()
            log(self.robot, f"robot {k} lost (liveliness): forgotten")
        elif up and k in self.dead:
            self.dead.discard(k)
            self.machine.revive([k])
            self.mailbox.forget(k)
            for slot in self.buffer.values():     # frames of its previous incarnation
                slot.pop(k, None)
            self.seen_iter.pop(k, None)
            self.settler.forget(k)
            log(self.robot, f"robot {k} back (liveliness): revived")

    def _on_bid(self, k: int, payload: bytes) -> None:
        try:
            frame = self._decoders[k](payload)
        except wire.WireError:
            self.counters["messages_invalid"] += 1
            self.counters["messages_dropped"] += 1
            return
        if k in self.dead:          # late copies from a robot known to have crashed
            self.counters["messages_stale"] += 1
            self.counters["messages_dropped"] += 1
            return
        if self.mode == "async":
            self._on_bid_async(k, frame)
            return
        it = frame.iteration
        if it > self.iteration + MAX_AHEAD:
            self.counters["messages_invalid"] += 1
            self.counters["messages_dropped"] += 1
            return
        if it > self.seen_iter.get(k, -1):
            self.seen_iter[k] = it
        slot = self.buffer.setdefault(it, {}) if it >= self.iteration else None
        if slot is None or k in slot:       # a past iteration, or a duplicate
            self.counters["messages_stale"] += 1
            self.counters["messages_dropped"] += 1
            return
        slot[k] = frame.message()
        self.counters["messages_received"] += 1

    def _on_bid_async(self, k: int, frame) -> None:
        if self.mailbox.put(k, frame.round, frame):
            self.counters["messages_received"] += 1
            return
        self.counters["messages_stale"] += 1
        self.counters["messages_dropped"] += 1

    def _on_control(self, key: str, payload: bytes) -> None:
        what = key.rsplit("/", 1)[-1]
        try:
            body = json.loads(payload) if payload else {}
            if not isinstance(body, dict):
                raise ValueError
        except ValueError:
            return
        if what == "links":
            self._apply_links(body)
            return
        if what == "final":
            robots = body.get("robots", ())
            self.final_acked = isinstance(robots, list) and self.robot in robots
            return
        try:
            horizon = int(body.get("horizon", 0))
        except (TypeError, ValueError):
            return
        if what == "start":
            self.started = True
            self.horizon = max(self.horizon, horizon)
        elif what == "horizon":
            self.horizon = max(self.horizon, horizon)
        elif what == "stop":
            self.stop_reason = f"stop ({body.get('reason', 'orchestrator')})"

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
        # A client whose router went away (the orchestrator's embedded router died with
        # it) for ROUTER_LOSS_S: nobody can tell it to stop any more.
        try:
            has_router = bool(self.session.info.routers_zid())
        except Exception:
            has_router = False
        if has_router:
            self._router_seen, self._router_lost_at = True, None
        elif self._router_seen:
            if self._router_lost_at is None:
                self._router_lost_at = now
            elif now - self._router_lost_at > ROUTER_LOSS_S:
                self.stop_reason = "router gone"
                self.exit_code = EXIT_ORCHESTRATOR_LOST

    def _handle_pending(self) -> None:
        pending, handle = self.pending, self._handle
        while pending:
            handle(pending.popleft())
        if self.timers:
            self._fire_timers()

    def _wait(self, done, missing=None, timeout: float = 0.5, deadline: float | None = None) -> None:
        """Handle events until ``done()``; raises Stop. ``missing()``: how many more
        items are needed at least (wake-up threshold), default 1. Meanwhile delayed
        copies are delivered on time and, over lossy links, frames retransmitted."""
        lossy = self.links is not None
        while True:
            self._handle_pending()
            if self.stop_reason:
                raise Stop
            if done():
                return
            if lossy:
                self._maybe_resend()
            self._wake_at = max(1, missing()) if (missing is not None and not lossy) else 1
            self._wake.clear()
            if not self.pending:
                wait = timeout
                now = time.monotonic()
                if deadline is not None:
                    wait = min(wait, deadline - now)
                if lossy:
                    wait = min(wait, self.next_resend - now)
                if self.timers:
                    wait = min(wait, self.timers[0][0] - (now - self.t_origin))
                if wait > 0:
                    self._wake.wait(wait)
            self._check_alive()

    # -- sending ----------------------------------------------------------------------
    def _send(self, key: int, frame: bytes) -> None:
        """Publish a new frame and keep it (and the previous one) for retransmission."""
        self.bid_pub.put(frame)
        self.counters["messages_sent"] += 1
        if self.links is not None or self.lockstep:
            self.sent_frames[key] = frame
            for old in [r for r in self.sent_frames if r < key - 1]:
                del self.sent_frames[old]
            self.next_resend = time.monotonic() + self.period_s

    def _maybe_resend(self) -> None:
        """Sync mode: republish the current and previous iteration's frames, each only
        while some live neighbour has not been heard at a later iteration (it may still
        be waiting for it)."""
        if self.mode != "sync" or not self.sent_frames:
            return
        now = time.monotonic()
        if now < self.next_resend:
            return
        self.next_resend = now + self.period_s
        live = [k for k in self.neighbours if k not in self.dead]
        for r, frame in sorted(self.sent_frames.items()):
            if any(self.seen_iter.get(k, -1) <= r for k in live):
                self.bid_pub.put(frame)
                self.counters["messages_sent"] += 1
                self.counters["messages_resent"] += 1

    # -- the run ----------------------------------------------------------------------
    def publish_state(self, final: bool = False) -> None:
        c = self.counters
        c.update(read_proc_status())      # ~20 us: every state carries the peak RSS
        c["cpu_ms"] = int(_cpu_ms())
        try:
            bids = self.machine.algorithm.outgoing(self.machine.state)
            y = bids.fields.get("y")
            y = None if y is None else np.asarray(y[0], dtype=np.float64).ravel()
        except Exception:       # winning bids are informative only
            y = None
        m = self.machine
        path = m.assignment()
        key = m.convergence_key() if hasattr(m, "convergence_key") else path
        self.state_pub.put(wire.encode_state(
            run=self.run, alg=self.alg_name, sender=self.robot, iteration=self.iteration,
            round=m.round, path=path, counters=c, y=y, ckey=repr(key).encode(), final=final,
            settled=self.settler.settled))

    def _live_neighbours(self) -> list[int]:
        return [k for k in self.neighbours if k not in self.dead]

    def _join_point(self) -> int | None:
        """The iteration a restarted robot can join at, or None while it cannot yet tell:
        the lowest of its live neighbours' newest iterations, and only once it holds
        *every* live neighbour's frame of that iteration."""
        live = self._live_neighbours()
        if any(self.seen_iter.get(k, -1) < 0 for k in live):
            return None
        t = min((self.seen_iter[k] for k in live), default=0)
        slot = self.buffer.get(t, {})
        return t if all(k in slot for k in live) else None

    def _join(self) -> None:
        """A restarted robot (sync mode): join at the lowest iteration that its live
        neighbours are (re)transmitting; they resend while it has not caught up.

        The first frames to arrive can understate a neighbour's iteration: one at s
        resends s-1 before s, so "heard at s-1" may be all that is known of it while a
        neighbour already at s+1 resends only s and s+1. Joining at s-1 then waits for a
        frame nobody sends any more while the others wait for this robot (a deadlock),
        so the join waits until every live neighbour's frame of the join iteration is
        held (the neighbours keep resending it: this robot is in their wait set)."""
        self._wait(lambda: self._join_point() is not None)
        self.iteration = self._join_point()
        for it in [x for x in self.buffer if x < self.iteration]:
            del self.buffer[it]
        log(self.robot, f"restarted: joining at iteration {self.iteration}")

    def run_sync(self) -> None:
        m = self.machine
        need = len(self.neighbours)
        if self.restarted:
            self._join()
        while True:
            self._wait(lambda: self.iteration < self.horizon)
            t = self.iteration
            m.select()
            self._send(t, wire.encode_bids(m.outgoing(self.run), t))
            slot = self.buffer.setdefault(t, {})
            if self.dead or self.links is not None:
                live = self._live_neighbours
                self._wait(lambda: all(k in slot for k in live()))
                inbox = {k: v for k, v in self.buffer.pop(t).items() if k not in self.dead}
            else:
                self._wait(lambda: len(slot) >= need, lambda: need - len(slot))
                inbox = self.buffer.pop(t)
            m.consensus(inbox)
            self.iteration = t + 1
            self.publish_state()

    def _broadcast_async(self) -> None:
        m = self.machine
        r = m.round
        frame = wire.encode_bids(m.outgoing(self.run), self.iteration)
        if not self.lockstep:
            self._send(r, frame)
            return
        # A synchronised algorithm also resends last round's frame to laggards.
        self.sent_frames[r] = frame
        for old in [x for x in self.sent_frames if x < r - 1]:
            del self.sent_frames[old]
        for _, f in sorted(self.sent_frames.items()):
            self.bid_pub.put(f)
            self.counters["messages_sent"] += 1
            if f is not frame:
                self.counters["messages_resent"] += 1

    def _lockstep_join_point(self) -> int | None:
        """The round a restarted lockstep robot can join at (as ``_join_point`` in sync
        mode): the lowest of its live neighbours' newest rounds, once it holds every live
        neighbour's message of that round (they resend it while they wait for this robot)."""
        live = self._live_neighbours()
        boxes = [self.mailbox.arrived.get(k) for k in live]
        if not all(boxes):
            return None
        r = min((max(box) for box in boxes), default=0)
        return r if all(r in box for box in boxes) else None

    def _join_lockstep(self) -> None:
        """A restarted robot whose algorithm needs lined-up rounds (GCAA in async mode):
        starting at round 0 would wait for round-0 messages that nobody sends any more,
        while its neighbours wait for its current round (a deadlock)."""
        self._wait(lambda: self._lockstep_join_point() is not None)
        r = self._lockstep_join_point()
        self.machine.rejoin(r)
        self.mailbox.drop_below(r)
        log(self.robot, f"restarted: joining at round {r}")

    def run_async(self) -> None:
        """``swarm.async_engine`` on a wall clock: act every period on what has arrived."""
        m = self.machine
        if self.restarted and self.lockstep:
            self._join_lockstep()
        m.select()
        self._broadcast_async()
        self.publish_state()
        self.settler.key = settle_keys(m.algorithm, m.state)[0]
        next_act = time.monotonic() + self.period_s
        while True:
            self._wait(lambda: time.monotonic() >= next_act, deadline=next_act)
            now = time.monotonic()
            next_act = max(next_act + self.period_s, now + 0.2 * self.period_s)
            self.counters["activations"] += 1
            live = self._live_neighbours()
            take = self.mailbox.take(live, m.round)
            if take is not None:
                for k in take:
                    self.settler.heard(k)
                m.consensus({k: frame.message() for k, (_, frame) in take.items()})
                m.select()
            self.iteration += 1
            self._broadcast_async()
            if take is not None:
                self.settler.observe(settle_keys(m.algorithm, m.state)[0], live)
            self.publish_state()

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
            if self.mode == "sync":
                self.run_sync()
            else:
                self.run_async()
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
        tok = getattr(self, "token", None)
        if tok is not None:
            try:
                tok.undeclare()
            except Exception:
                pass
        undeclare_all(self._keep)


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
        prof = cProfile.Profile()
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
            agent.notify((_SIGNAL, signum, None))

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        try:
            return agent.main()
        finally:
            agent.close()
