"""What the router's access control costs per copy it forwards, apart from everything else.

    .venv/bin/python bench/router_acl.py [--subscribers 30] [--frames 20000] [--tries 2]

One embedded router (as `swarm run` opens it, secured with a run's credentials), one
publisher holding robot 0's credential and ``--subscribers`` robot sessions on
``robot/*/bids`` (each declaring robot 0's key, as robots do), each its own process.
Robot 0 puts ``--frames`` 2 KB frames as fast as the router takes them; the router's
CPU time (its process's, from ``/proc``) is divided by the copies delivered. Modes,
interleaved: access control off with authentication on (``no-acl``); the run's policy
with subscribers on ``robot/*/bids`` only (``acl``: the router checks each copy against
the policy, as on a secured run); the policy with each subscriber also holding an exact
subscription to robot 0's key (``acl, exact``: the router's cached decision; robots hold
none, they cost the robots more than they save the router, docs/architecture.md).
Why: at 120 robots on a complete graph a run forwards about a million copies, so a
microsecond per copy in the router is a second on the run's critical path.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RUN = "st_120-20261218-000000-bench0"      # a run id as long as real ones


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def subscriber(conf_file: str, exact: bool) -> None:
    import zenoh
    from robot_agent.net import Keys, make_config
    keys, got = Keys(RUN), [0]
    with zenoh.open(make_config("client", (), (), conf_file)) as s:
        ke = s.declare_keyexpr(keys.bids(0))
        s.declare_subscriber(keys.bids("*"), lambda _: got.__setitem__(0, got[0] + 1))
        if exact:       # the router's cached decision (robots hold none: see the module doc)
            s.declare_subscriber(ke, zenoh.handlers.RingChannel(1))
        print("ready", flush=True)
        sys.stdin.readline()
        print(got[0], flush=True)


def publisher(conf_file: str, frames: int) -> None:
    import zenoh
    from robot_agent.net import Keys, make_config
    keys = Keys(RUN)
    with zenoh.open(make_config("client", (), (), conf_file)) as s:
        pub = s.declare_publisher(s.declare_keyexpr(keys.bids(0)), congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(1.0)
        payload = b"x" * 2000
        for _ in range(frames):
            pub.put(payload)
        time.sleep(1.0)


def one(mode: str, subscribers: int, frames: int) -> float:
    """Router CPU microseconds per delivered copy."""
    from orchestrator import security
    from orchestrator.router import open_router
    from robot_agent.net import Keys
    n = subscribers + 1
    with tempfile.TemporaryDirectory() as d:
        sec = security.prepare(Keys(RUN), [[j for j in range(n) if j != i] for i in range(n)],
                               Path(d) / "credentials", listen=[], connect=[])
        if mode == "no-acl":
            sec.policy = {"enabled": False}
        router = open_router(security=sec)
        try:
            sec.write_clients(router.robot_endpoints)
            me = [sys.executable, __file__]
            exact = ["--exact"] if mode == "acl, exact" else []
            subs = [subprocess.Popen(me + ["--role", "sub", "--conf", str(sec.robot_config(i)), *exact],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
                    for i in range(1, n)]
            for p in subs:
                assert p.stdout.readline().strip() == "ready"
            c0 = _cpu_s(os.getpid())
            subprocess.run(me + ["--role", "pub", "--conf", str(sec.robot_config(0)), "--frames", str(frames)],
                           check=True)
            c1 = _cpu_s(os.getpid())
            delivered = 0
            for p in subs:
                p.stdin.write("\n")
                p.stdin.flush()
                delivered += int(p.stdout.readline())
                p.wait()
        finally:
            router.close()
    return 1e6 * (c1 - c0) / max(1, delivered)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subscribers", type=int, default=30)
    ap.add_argument("--frames", type=int, default=20_000)
    ap.add_argument("--tries", type=int, default=2)
    ap.add_argument("--role", choices=("sub", "pub"), default=None, help=argparse.SUPPRESS)
    ap.add_argument("--conf", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--exact", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.role == "sub":
        subscriber(a.conf, a.exact)
        return 0
    if a.role == "pub":
        publisher(a.conf, a.frames)
        return 0
    got: dict[str, list[float]] = {"no-acl": [], "acl": [], "acl, exact": []}
    for t in range(a.tries):
        for mode in got:
            got[mode].append(one(mode, a.subscribers, a.frames))
            print(f"  try {t + 1} {mode:10s} {got[mode][-1]:.2f} us of router CPU per delivered copy", flush=True)
    base = statistics.median(got["no-acl"])
    for mode, us in got.items():
        m = statistics.median(us)
        print(f"{mode:10s} median {m:.2f} us per copy ({100 * (m / base - 1):+.0f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
