"""Zenoh session configuration shared by robots and the orchestrator (like zenoh's examples).

Key expressions of one run (listed in the ``robot_agent`` package doc) are built here too, so
both sides agree.
"""

from __future__ import annotations

import argparse
import json
import re
import threading

_RUN_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


def valid_run_id(run: str) -> bool:
    """A run id is one key-expression chunk: no '/', wildcards or '$'."""
    return bool(_RUN_RE.match(run or ""))


class Keys:
    """The key expressions of run ``run``."""

    def __init__(self, run: str):
        if not valid_run_id(run):
            raise ValueError(f"invalid run id {run!r}: use letters, digits, '_', '.', '-'")
        self.run = run
        self.prefix = f"swarm/{run}"

    def bids(self, i) -> str:
        return f"{self.prefix}/robot/{i}/bids"

    def state(self, i) -> str:
        return f"{self.prefix}/robot/{i}/state"

    def alive(self, i) -> str:
        return f"{self.prefix}/alive/{i}"

    def bid_subscriptions(self, robot: int, neighbours, n_robots: int) -> list[str]:
        """The key expressions robot ``robot`` subscribes to for its neighbours' bids:
        ``robot/*/bids`` when it hears every other robot (one subscriber, drained in
        batches), else one key per neighbour (a wildcard would bring every robot's bids).
        The router's access policy allows exactly these."""
        others = set(neighbours) - {robot}
        if n_robots > 1 and len(others) == n_robots - 1:
            return [self.bids("*")]
        return [self.bids(k) for k in neighbours]

    def ctl(self, what: str) -> str:
        return f"{self.prefix}/ctl/{what}"

    def view(self, i) -> str:
        return f"{self.prefix}/ctl/view/{i}"

    @property
    def orchestrator_alive(self) -> str:
        return self.alive("orchestrator")


def add_connection_args(parser: argparse.ArgumentParser, default_mode: str = "client") -> None:
    parser.add_argument("--mode", "-m", choices=("peer", "client", "router"), default=None,
                        help=f"zenoh session mode (default: {default_mode})")
    parser.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--listen", "-l", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to listen on (repeatable)")
    parser.add_argument("--config", "-c", default=None, metavar="FILE",
                        help="a zenoh JSON5 configuration file (applied first)")
    parser.add_argument("--no-multicast-scouting", action="store_true",
                        help="disable multicast scouting")


#: Zenoh priorities of a run's traffic (names of ``zenoh.Priority``): control above states
#: above bids, so that on a host flooded with bid copies a stop, a horizon or a link
#: change still goes out at once and the orchestrator still hears every state.
PRIORITY = {"control": "DATA_HIGH", "state": "DATA", "bids": "DATA_LOW"}


def priority(kind: str):
    import zenoh
    return getattr(zenoh.Priority, PRIORITY[kind])


#: per thread: set once the thread's Python state is kept (``zenoh_callback``)
_KEPT = threading.local()


def zenoh_callback(fn):
    """``fn(sample)`` as a callback that runs on Zenoh's own threads (``indirect=False``).

    Why: zenoh-python takes the GIL for each call with ``PyGILState_Ensure``. On a thread
    Python did not start, that makes a new Python thread state and the release at the end
    of the call destroys it again: about 15 us of CPU per sample. So the first call on each
    Zenoh thread takes one more hold of its thread state and never releases it; the state
    is kept, and later calls only take the GIL (a 2 KB sample: 7.5 instead of 19 to 23 us
    of CPU). The states live as long as their threads do. The mark "kept" lives in the
    thread state itself (a ``threading.local``), so a new thread that reuses an ended
    one's thread id is not taken for it."""
    import ctypes

    from zenoh.handlers import Callback

    ensure = ctypes.pythonapi.PyGILState_Ensure

    def call(sample):
        if not hasattr(_KEPT, "state"):
            _KEPT.state = ensure()
        fn(sample)
    return Callback(call, indirect=False)


#: How long a link may stay silent before the other end drops it (Zenoh's lease; its
#: default is 10 s). A process that is starved of CPU, or whose router is, stays connected
#: this long; a crashed one is seen at once all the same, because the kernel closes its
#: connection. The cost: a process hung (or SIGSTOPped) without its connection closing
#: keeps its liveliness token this long.
LINK_LEASE_MS = 30_000


def make_config(mode: str | None = None, connect=(), listen=(), config_file: str | None = None,
                no_multicast_scouting: bool = False, default_mode: str = "client"):
    import zenoh
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if mode is not None or not config_file:
        conf.insert_json5("mode", json.dumps(mode or default_mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if no_multicast_scouting:
        conf.insert_json5("scouting/multicast/enabled", "false")
    if not config_file:
        for path, value in session_tuning().items():
            conf.insert_json5(path, json.dumps(value))
    return conf


#: connections the router keeps pending at once, and how long a connection may take
CONNECT_BACKLOG = 2000
CONNECT_WAIT_MS = 60_000


def session_tuning() -> dict:
    """The emulator's session settings (also written into credential files)."""
    return {
        # Bid frames are ~2 KB: shared memory buys nothing and maps ~17 MB per process.
        "transport/shared_memory/enabled": False,
        "transport/link/tx/lease": LINK_LEASE_MS,
        # A put blocked on a full queue closes the session after this long (Zenoh's
        # default is 5 s): under overload that dropped and re-made sessions, and every
        # robot saw tokens vanish and come back. A full queue is slowness too.
        "transport/link/tx/queue/congestion_control/block/wait_before_close": LINK_LEASE_MS * 1000,
        # Hundreds of robots connect within a second or two (the launcher forks them at
        # once), each with an authenticated, maybe TLS, handshake: the router keeps them
        # all pending (Zenoh's default refuses beyond 100) and a handshake may take a
        # while on a busy host (a spawned robot also retries: ``retry_connecting``).
        "transport/unicast/accept_pending": CONNECT_BACKLOG,
        "transport/unicast/accept_timeout": CONNECT_WAIT_MS,
        "transport/unicast/open_timeout": CONNECT_WAIT_MS,
    }


def retry_connecting(conf) -> None:
    """A robot the orchestrator spawned retries its connection for CONNECT_WAIT_MS (the
    router is busy accepting hundreds); one started by hand fails at once, with a clear
    line, rather than waiting silently."""
    conf.insert_json5("connect/timeout_ms", str(CONNECT_WAIT_MS))


def read_proc_status(pid: int | str = "self") -> dict[str, int]:
    """VmHWM and VmRSS of a process in kB (0 where /proc has no answer)."""
    out = {"vmhwm_kb": 0, "vmrss_kb": 0}
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    out["vmhwm_kb"] = int(line.split()[1])
                elif line.startswith("VmRSS:"):
                    out["vmrss_kb"] = int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return out


def undeclare_all(entities: list) -> None:
    """Undeclare Zenoh entities (subscribers, publishers, queryables, tokens) newest
    first, ignoring ones the session already dropped, and empty the list."""
    for ent in reversed(entities):
        try:
            ent.undeclare()
        except Exception:
            pass
    entities.clear()
