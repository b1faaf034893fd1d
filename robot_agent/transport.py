"""A robot's Zenoh side: subscriptions, publishers, liveliness, the view query.

Callbacks run on Zenoh's own threads (``indirect=False``: no Python thread per
subscriber) and only enqueue raw bytes on ``pending``; decoding, validation and the
algorithm run on the robot's main thread (``robot_agent.agent``), which sleeps on
``wake``. Bid copies wake it only once ``wake_at`` items are queued (the bids it still
misses); control events always wake it.

Order of declaration (``listen_control``, then ``declare_robot``): ``ctl/**`` and the
orchestrator's token first, so a stop during start-up is seen; then one subscriber per
neighbour on ``robot/<k>/bids``, the bid and state publishers
(``CongestionControl.BLOCK``), every robot's token ``alive/*``, and last this robot's
own token: once the orchestrator has seen every token, every subscription is in place.
"""

from __future__ import annotations

import collections
import json
import threading
import time

import zenoh
from zenoh.handlers import Callback

from .net import Keys, undeclare_all

#: kinds of queued events: (kind, key, payload)
BID, CTL, ORCH, SIGNAL, LIVE = 0, 1, 2, 3, 4


class Transport:
    def __init__(self, session: zenoh.Session, run: str, robot: int):
        self.session = session
        self.keys = Keys(run)
        self.robot = robot
        self.pending: collections.deque = collections.deque()
        self.wake = threading.Event()
        self.wake_at = 1
        self.bid_pub = self.state_pub = self.token = None
        self._keep = []            # declared entities, kept alive until close

    # -- callbacks (zenoh threads: enqueue only) -------------------------------------
    def notify(self, ev) -> None:
        """Enqueue an event that always wakes the main thread (control, signals)."""
        self.pending.append(ev)
        self.wake.set()

    def _on_ctl(self, sample) -> None:
        self.notify((CTL, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_orchestrator(self, sample) -> None:
        self.notify((ORCH, None, sample.kind == zenoh.SampleKind.PUT))

    def _on_alive(self, sample) -> None:
        tail = str(sample.key_expr).rsplit("/", 1)[-1]
        if tail.isdigit():
            self.notify((LIVE, int(tail), sample.kind == zenoh.SampleKind.PUT))

    def _bid_callback(self, k: int):
        pending, wake = self.pending, self.wake
        mono = time.monotonic

        def cb(sample, _k=k, _append=pending.append):
            _append((BID, _k, (sample.payload.to_bytes(), mono())))
            if len(pending) >= self.wake_at:
                wake.set()
        return cb

    # -- declarations -----------------------------------------------------------------
    def listen_control(self) -> None:
        s = self.session
        self._keep.append(s.declare_subscriber(self.keys.ctl("**"), Callback(self._on_ctl, indirect=False)))
        self._keep.append(s.liveliness().declare_subscriber(
            self.keys.orchestrator_alive, Callback(self._on_orchestrator, indirect=False), history=True))

    def fetch_view(self, timeout_s: float, poll) -> dict:
        """Query ``ctl/view/<robot>`` until the orchestrator answers (``poll()`` between
        tries handles control events and may raise to give up)."""
        deadline = time.monotonic() + timeout_s
        key = self.keys.view(self.robot)
        last = None
        while True:
            poll()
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
                raise TimeoutError(f"no answer on {key} within {timeout_s:.0f} s"
                                   + (f" (last error: {last})" if last else ""))
            time.sleep(0.2)

    def declare_robot(self, neighbours) -> None:
        s, keys = self.session, self.keys
        for k in neighbours:
            self._keep.append(s.declare_subscriber(keys.bids(k), Callback(self._bid_callback(k), indirect=False)))
        self.bid_pub = s.declare_publisher(keys.bids(self.robot),
                                           congestion_control=zenoh.CongestionControl.BLOCK)
        self.state_pub = s.declare_publisher(keys.state(self.robot),
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        self._keep += [self.bid_pub, self.state_pub]
        # Every robot's token, not only the neighbours': a crash anywhere frees tasks.
        self._keep.append(s.liveliness().declare_subscriber(
            f"{keys.prefix}/alive/*", Callback(self._on_alive, indirect=False), history=True))
        # Last: the token says "all my subscriptions are in place".
        self.token = s.liveliness().declare_token(keys.alive(self.robot))

    def has_router(self) -> bool:
        try:
            return bool(self.session.info.routers_zid())
        except Exception:
            return False

    def close(self) -> None:
        if self.token is not None:
            try:
                self.token.undeclare()
            except Exception:
                pass
        undeclare_all(self._keep)
