"""The orchestrator's Zenoh session: an embedded router, or a client of an existing one.

No ``zenohd`` binary is available here, so the default is a Python session opened with
``mode: "router"`` listening on a free loopback TCP port, multicast scouting off and
``scouting/delay: 0`` (the router is up in milliseconds). Robots are clients that
connect to it. ``connect=[...]`` instead joins an existing router (the orchestrator is
then a client too, and robots connect to the same router). ``listen=[...]`` chooses
where the embedded router listens, e.g. ``tls/0.0.0.0:7447`` for robots on other hosts.
``security`` (``orchestrator.security.RunSecurity``) adds the run's authentication, TLS
and access control to the embedded router, or this session's own credential as a client.
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass, field

import zenoh

from robot_agent.net import make_config
from swarm.errors import UserError


def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _local_endpoint(ep: str) -> str:
    """An endpoint a robot on this host can connect to (0.0.0.0 / [::] -> loopback)."""
    proto, _, addr = ep.partition("/")
    host, _, port = addr.rpartition(":")
    if host in ("0.0.0.0", "[::]", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


def _reachable_endpoint(ep: str) -> str:
    """An endpoint other hosts can use (0.0.0.0 / [::] -> this host's name)."""
    proto, _, addr = ep.partition("/")
    host, _, port = addr.rpartition(":")
    if host in ("0.0.0.0", "[::]", ""):
        host = socket.gethostname()
    return f"{proto}/{host}:{port}"


@dataclass
class Router:
    session: zenoh.Session
    #: Endpoints robots started on this host connect to.
    robot_endpoints: list[str]
    #: What `swarm run` prints for robots started by hand.
    listen: list[str] = field(default_factory=list)
    embedded: bool = True

    def yield_transmit(self, nice: int) -> list[str]:
        """Run the embedded router's transmit threads ``nice`` steps nicer than this
        process; returns the names of the threads changed (none for a client of a user's
        router, or where threads have no niceness of their own, off Linux).

        Why: the router writes a link's queue whenever its transmit thread runs. At the
        orchestrator's priority that thread preempts the robots as soon as a copy is queued,
        so each write carries one or a few copies, and every write wakes a robot's Zenoh
        thread: at 120 robots a wake-up costs the robot more CPU than the copies it brings.
        Nicer than the robots, the thread runs after them, the queues fill meanwhile and
        each write carries more copies (``bench/side_by_side.py``, docs/architecture.md).
        Zenoh starts these threads (``tx-0``, ...) with the first link, so this is called
        once the robots are connected."""
        if not self.embedded:
            return []
        try:
            tids = os.listdir("/proc/self/task")
        except OSError:
            return []
        target = min(19, os.getpriority(os.PRIO_PROCESS, 0) + nice)
        changed = []
        for tid in tids:
            try:
                with open(f"/proc/self/task/{tid}/comm") as fh:
                    name = fh.read().strip()
                if name.startswith("tx-"):
                    os.setpriority(os.PRIO_PROCESS, int(tid), target)
                    changed.append(name)
            except (OSError, ValueError):       # the thread ended meanwhile
                continue
        return sorted(changed)

    def close(self) -> None:
        try:
            self.session.close()
        except Exception:
            pass


def _open_retrying(conf, wait_s: float) -> zenoh.Session:
    """A client session to the user's router, retried for ``wait_s`` (the router may be
    (re)starting with the configuration this run wrote for it)."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                msg = str(exc).splitlines()[0].split("  at /")[0]
                raise UserError(f"--connect: cannot open a session with your router: {msg} (a secured "
                                "run's router must load its router.json5, see the warning above)") from None
            time.sleep(1.0)


def open_router(connect=(), listen=(), config_file: str | None = None,
                attempts: int = 5, security=None, connect_wait_s: float = 0.0) -> Router:
    connect, listen = list(connect or ()), list(listen or ())
    if connect:
        if security is not None and config_file is None:
            config_file = str(security.client_config("orchestrator"))
        conf = make_config("client", connect, (), config_file, True)
        return Router(_open_retrying(conf, connect_wait_s), robot_endpoints=connect, listen=connect,
                      embedded=False)
    last = None
    for _ in range(attempts):
        eps = listen or [f"tcp/127.0.0.1:{free_tcp_port()}"]
        conf = make_config("router", (), eps, config_file, True)
        conf.insert_json5("scouting/delay", "0")
        conf.insert_json5("scouting/gossip/enabled", "false")
        if security is not None:
            for path, value in security.router_settings().items():
                conf.insert_json5(path, json.dumps(value))
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:     # the port was taken in between: try another
            last = exc
            if listen:
                break
            continue
        return Router(session, robot_endpoints=[_local_endpoint(e) for e in eps],
                      listen=[_reachable_endpoint(e) for e in eps])
    raise RuntimeError(f"cannot open the zenoh router on {listen or 'loopback'}: {last}")
