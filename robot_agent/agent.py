"""One robot as one OS process: a Zenoh session around the core's ``RobotMachine``.

Life of a robot (keys in ``robot_agent.net.Keys``):

1. open a session (client of the orchestrator's router by default);
2. subscribe to ``ctl/**`` (start, horizon, stop) and to the orchestrator's liveliness
   token; query ``ctl/view/<i>`` until the orchestrator answers with the robot's
   ``View``, the algorithm and the mode;
3. declare one subscriber per neighbour on ``robot/<k>/bids``, the bid and state
   publishers (``CongestionControl.BLOCK``), and only then its liveliness token
   ``alive/<i>``: once the orchestrator has seen every token, every subscription is in
   place and no round-0 message can be lost;
4. wait for ``ctl/start``, then run the synchroniser (below) until ``ctl/stop``,
   SIGTERM/SIGINT, or the orchestrator's token going away (or, when started by the
   orchestrator, its parent process dying);
5. publish a final state (counters, peak RSS) and close the session.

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

Asynchronous mode is a later issue: ``run_async`` is the place for it and refuses.

Callbacks run on Zenoh's own threads (``indirect=False``: no Python thread per
subscriber) and only enqueue raw bytes; decoding, validation and the algorithm run on
the main thread.
"""

from __future__ import annotations

import json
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

from . import wire
from .net import Keys, read_proc_status

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_NO_VIEW = 3
EXIT_ORCHESTRATOR_LOST = 4

_BID, _CTL, _ORCH, _SIGNAL = 0, 1, 2, 3
#: Frames further ahead than this are not buffered (no honest neighbour can be there).
MAX_AHEAD = 100_000
#: Seconds without any router before a client robot gives up.
ROUTER_LOSS_S = 5.0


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
        self._wake_at = 1
        self.counters = {k: 0 for k in wire.STATE_COUNTERS}
        self.counters["pid"] = os.getpid()
        self.started = False
        self.horizon = 0
        self.stop_reason: str | None = None
        self.exit_code = EXIT_OK
        self.iteration = 0
        self.buffer: dict[int, dict[int, dict]] = {}
        self._keep = []            # declared entities, kept alive until close
        self._last_check = time.monotonic()
        self._router_seen = False
        self._router_lost_at = None

    # -- set-up ---------------------------------------------------------------------
    def _on_ctl(self, sample) -> None:
        self.notify((_CTL, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_orchestrator(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self.notify((_ORCH, None, None))

    def _bid_callback(self, k: int):
        pending, wake = self.pending, self._wake

        def cb(sample, _k=k, _append=pending.append):
            _append((_BID, _k, sample.payload.to_bytes()))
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
        self.schema = self.machine.algorithm.message_schema(len(self.view.tasks), self.view.n_robots)
        self.max_frame = int(info.get("max_frame_bytes", wire.MAX_FRAME_BYTES))
        self.neighbours = tuple(self.view.neighbours)
        self._neigh_set = frozenset(self.neighbours)
        self._decoders = {k: wire.BidDecoder(run=self.run, alg=self.alg_name, sender=k, schema=self.schema,
                                             max_bytes=self.max_frame) for k in self.neighbours}
        for k in self.neighbours:
            self._keep.append(s.declare_subscriber(self.keys.bids(k), Callback(self._bid_callback(k), indirect=False)))
        self.bid_pub = s.declare_publisher(self.keys.bids(self.robot),
                                           congestion_control=zenoh.CongestionControl.BLOCK)
        self.state_pub = s.declare_publisher(self.keys.state(self.robot),
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        self._keep += [self.bid_pub, self.state_pub]
        # Last: the token says "all my subscriptions are in place".
        self.token = s.liveliness().declare_token(self.keys.alive(self.robot))
        self.counters["cpu_ready_ms"] = int(_cpu_ms())

    # -- events ---------------------------------------------------------------------
    def _handle(self, ev) -> None:
        kind, key, payload = ev
        if kind == _BID:
            self._on_bid(key, payload)
        elif kind == _CTL:
            self._on_control(key, payload)
        elif kind == _ORCH:
            self.stop_reason = "orchestrator gone"
            self.exit_code = EXIT_ORCHESTRATOR_LOST
        elif kind == _SIGNAL:
            self.stop_reason = f"signal {key}"

    def _on_bid(self, k: int, payload: bytes) -> None:
        try:
            frame = self._decoders[k](payload)
        except wire.WireError:
            self.counters["messages_invalid"] += 1
            self.counters["messages_dropped"] += 1
            return
        it = frame.iteration
        if it > self.iteration + MAX_AHEAD:
            self.counters["messages_invalid"] += 1
            self.counters["messages_dropped"] += 1
            return
        slot = self.buffer.setdefault(it, {}) if it >= self.iteration else None
        if slot is None or k in slot:       # a past iteration, or a duplicate
            self.counters["messages_stale"] += 1
            self.counters["messages_dropped"] += 1
            return
        slot[k] = frame.message()
        self.counters["messages_received"] += 1

    def _on_control(self, key: str, payload: bytes) -> None:
        what = key.rsplit("/", 1)[-1]
        try:
            body = json.loads(payload) if payload else {}
            if not isinstance(body, dict):
                raise ValueError
        except ValueError:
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

    def _wait(self, done, missing=None, timeout: float = 0.5) -> None:
        """Handle events until ``done()``; raises Stop. ``missing()``: how many more
        items are needed at least (wake-up threshold), default 1."""
        while True:
            self._handle_pending()
            if self.stop_reason:
                raise Stop
            if done():
                return
            self._wake_at = max(1, missing()) if missing is not None else 1
            self._wake.clear()
            if not self.pending:
                self._wake.wait(timeout)
            self._check_alive()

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
            round=m.round, path=path, counters=c, y=y, ckey=repr(key).encode(), final=final))

    def run_sync(self) -> None:
        m = self.machine
        need = len(self.neighbours)
        while True:
            self._wait(lambda: self.iteration < self.horizon)
            t = self.iteration
            m.select()
            self.bid_pub.put(wire.encode_bids(m.outgoing(self.run), t))
            self.counters["messages_sent"] += 1
            self.buffer.setdefault(t, {})
            slot = self.buffer[t]
            self._wait(lambda: len(slot) >= need, lambda: need - len(slot))
            inbox = self.buffer.pop(t)
            m.consensus(inbox)
            self.iteration = t + 1
            self.publish_state()

    def run_async(self) -> None:
        raise NotImplementedError("asynchronous mode is not implemented yet")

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
        except NotImplementedError as exc:
            log(self.robot, str(exc))
            self.exit_code = EXIT_ERROR
        try:
            self.publish_state(final=True)
        except Exception as exc:     # the session may already be gone
            log(self.robot, f"final state not sent: {exc}")
        c = self.counters
        log(self.robot, f"done after {self.iteration} iterations ({self.stop_reason or 'end'}); "
                        f"sent {c['messages_sent']}, received {c['messages_received']}, dropped "
                        f"{c['messages_dropped']}; cpu s per thread: {_thread_cpu()}")
        return self.exit_code

    def close(self) -> None:
        tok = getattr(self, "token", None)
        if tok is not None:
            try:
                tok.undeclare()
            except Exception:
                pass
        for ent in reversed(self._keep):
            try:
                ent.undeclare()
            except Exception:
                pass
        self._keep.clear()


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
