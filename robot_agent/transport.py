"""A robot's Zenoh side: subscriptions, publishers, liveliness, the view query.

Received samples only get enqueued on ``pending`` (raw bytes; a synchronous bid copy of an
iteration past ``ceiling`` is counted and dropped instead); decoding, validation and
the algorithm run on the robot's main thread (``robot_agent.agent``), which sleeps on
``wake``. Callbacks run on Zenoh's own threads (``net.zenoh_callback``: no Python thread
per subscriber): one per neighbour, or, for a robot that hears every other robot, one on
``robot/*/bids``. An asynchronous robot that hears everyone instead drains a ring on
``robot/*/bids`` from a thread, in batches (``_pump``). Bid copies wake the main thread
only once ``wake_at`` items are queued (the bids it still misses); control events always
wake it.

Order of declaration (``listen_control``, then ``declare_robot``): ``ctl/**`` and the
orchestrator's token first, so a stop during start-up is seen; then the bid
subscriptions (``Keys.bid_subscriptions``), the bid and state publishers
(``CongestionControl.BLOCK``; asynchronous bids ``DROP``), every robot's token
``alive/*``, and last this robot's own token: once the orchestrator has seen every
token, every subscription is in place.
"""

from __future__ import annotations

import collections
import json
import threading
import time

import zenoh

from swarm import wire

from .net import Keys, priority, undeclare_all, zenoh_callback

#: the rounds of copies per neighbour an asynchronous robot's ring keeps (older ones go)
RING_ROUNDS = 4

#: a ceiling no iteration field reaches (u32): nothing is dropped on arrival
NO_CEILING = 1 << 32

#: kinds of queued events: (kind, key, payload); BID is one copy (sender, (frame, arrival
#: time)), BIDS a batch the pump took at once (senders, (frames, arrival time))
BID, CTL, ORCH, SIGNAL, LIVE, BIDS = 0, 1, 2, 3, 4, 5


class Transport:
    def __init__(self, session: zenoh.Session, run: str, robot: int):
        self.session = session
        self.keys = Keys(run)
        self.robot = robot
        self.pending: collections.deque = collections.deque()
        self.wake = threading.Event()
        self.wake_at = 1
        # copies the pump queued and the main thread took (each written by one thread)
        self.pumped = self.taken = 0
        # bid copies of a later iteration than ``ceiling`` (the agent's sync bound) are
        # dropped on arrival, before they are queued: a flood of future frames costs no memory
        self.ceiling = NO_CEILING
        self.dropped_ahead = 0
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

    def _sender_of(self) -> dict:
        """Key -> neighbour id, for copies on ``robot/*/bids``: its own key (its bids, looped
        back) maps to None, to be skipped; a key absent here is not a robot's (callers queue
        it as sender -1, which the agent counts as invalid)."""
        sender_of = {self.keys.bids(k): k for k in self._heard}
        sender_of[self.keys.bids(self.robot)] = None
        return sender_of

    def _bid_callback(self, k: int | None):
        """Queue bid copies from neighbour ``k``; with ``k`` None (one subscription on
        ``robot/*/bids``) from the neighbour whose key a copy came on."""
        pending, wake = self.pending, self.wake
        mono = time.monotonic
        sender_of = self._sender_of() if k is None else {}

        def cb(sample, _k=k, _append=pending.append, _iteration=wire.ITERATION_BYTES, _int=int.from_bytes):
            if _k is None:
                _k = sender_of.get(str(sample.key_expr), -1)
                if _k is None:
                    return
            frame = sample.payload.to_bytes()
            if _int(frame[_iteration], "little") > self.ceiling:
                self.dropped_ahead += 1
                return
            _append((BID, _k, (frame, mono())))
            if len(pending) >= self.wake_at:
                wake.set()
        return cb

    # -- declarations -----------------------------------------------------------------
    def listen_control(self) -> None:
        s = self.session
        self._keep.append(s.declare_subscriber(self.keys.ctl("**"), zenoh_callback(self._on_ctl)))
        self._keep.append(s.liveliness().declare_subscriber(
            self.keys.orchestrator_alive, zenoh_callback(self._on_orchestrator), history=True))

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

    def _pump(self, handler) -> None:
        """Move bid copies from a Zenoh ring channel to ``pending`` in batches (a thread).

        An asynchronous robot that falls behind should lose its oldest copies, as over a
        lossy link, so its copies wait in a ring, not in ``pending``. The pump takes what
        has arrived as soon as it arrives: a nap to let copies gather costs a sleep per
        batch and delays the round, while the copies still come in about as many batches
        (the router's)."""
        pending, wake, mono = self.pending, self.wake, time.monotonic
        sender_of = self._sender_of()
        try:
            while True:
                sample = handler.recv()
                t = mono()      # a batch is drained within microseconds: one arrival time
                senders, frames = [], []
                while sample is not None:
                    k = sender_of.get(str(sample.key_expr), -1)
                    if k is not None:
                        senders.append(k)
                        frames.append(sample.payload.to_bytes())
                    sample = handler.try_recv()
                if senders:         # one event per batch: the main thread takes it whole
                    self.pumped += len(senders)
                    pending.append((BIDS, senders, (frames, t)))
                if self.pumped - self.taken >= self.wake_at:
                    wake.set()
        except Exception:       # the subscriber was undeclared: the session is closing
            return

    def declare_robot(self, neighbours, n_robots: int, lossless: bool = True) -> None:
        """Subscriptions to the neighbours' bids, publishers, liveliness (module doc).
        A robot that hears every other robot subscribes once to ``robot/*/bids``;
        otherwise once per neighbour.

        ``lossless``: bids are published with ``CongestionControl.BLOCK`` (synchronous
        runs wait for every frame); otherwise with ``DROP``, so that on an overloaded
        host the router drops copies to a robot that cannot keep up, as a lossy link
        would, instead of waiting for it while every other robot's traffic queues behind
        (asynchronous robots rebroadcast every period: a lost copy only delays), and a
        robot that hears everyone keeps its copies in a ring that drops the oldest when it
        falls behind (``_pump``).

        On a secured run the router caches its access decision only for keys a client
        subscribed to exactly, so a copy through ``robot/*/bids`` costs it about a
        microsecond more (``bench/router_acl.py``). The robot holds no exact
        subscriptions beside the wildcard for that cache: each copy would also go into a
        ring, and the sample each ring keeps holds on to a received batch, so the session
        would allocate and zero fresh ones, which costs the robot more than the router
        saves (docs/architecture.md)."""
        s, keys = self.session, self.keys
        subscriptions = keys.bid_subscriptions(self.robot, neighbours, n_robots)
        # Each heard key declared: the router sends its numeric id and this session
        # routes the sample through the key's cached route, instead of both sides
        # parsing and matching the key string of every copy.
        self._heard = [k for k in neighbours if k != self.robot]
        self._keyexprs = [s.declare_keyexpr(keys.bids(k)) for k in self._heard]
        if subscriptions == [keys.bids("*")]:
            if lossless:
                self._keep.append(s.declare_subscriber(subscriptions[0], zenoh_callback(self._bid_callback(None))))
            else:
                sub = s.declare_subscriber(subscriptions[0],
                                           zenoh.handlers.RingChannel(RING_ROUNDS * max(1, len(self._heard))))
                self._keep.append(sub)
                threading.Thread(target=self._pump, args=(sub.handler,), name="bids", daemon=True).start()
        else:
            for k, key in zip(neighbours, subscriptions):
                self._keep.append(s.declare_subscriber(key, zenoh_callback(self._bid_callback(k))))
        congestion = zenoh.CongestionControl.BLOCK if lossless else zenoh.CongestionControl.DROP
        # Declared key expressions travel as small numeric ids, and the router caches each
        # one's routes and access decisions instead of parsing and matching every sample.
        self.bid_pub = s.declare_publisher(s.declare_keyexpr(keys.bids(self.robot)), congestion_control=congestion,
                                           priority=priority("bids"))
        self.state_pub = s.declare_publisher(s.declare_keyexpr(keys.state(self.robot)), priority=priority("state"),
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        self._keep += [self.bid_pub, self.state_pub]
        # Every robot's token, not only the neighbours': a crash anywhere frees tasks.
        self._keep.append(s.liveliness().declare_subscriber(
            f"{keys.prefix}/alive/*", zenoh_callback(self._on_alive), history=True))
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
