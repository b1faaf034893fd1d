"""An attacker on a run's router, as its own OS process (used by tests/test_security.py).

    python tests/attacker.py --connect EP --run RUN --robots N --tasks M --alg ALG
        [--config FILE] [--as-robot I] [--neighbours 2,4] --duration S --report OUT.json

It opens a real Zenoh session (no credentials, someone else's, or a robot's own) and, in
a loop for ``--duration`` seconds, tries every attack of the threat model: read the run
(subscribe to ``swarm/<run>/**``, query liveliness and every robot's view), forge state
frames that claim convergence and bid frames as every other robot (1e300 bids, huge
iterations), stop, partition, start early or overflow the run through ``ctl/*``, declare
the tokens of other robots and of the orchestrator, answer ``ctl/view/*`` first, and (as
a robot, on its own keys) send malformed and out-of-bounds frames and flood frames for
iterations far ahead. It prints ``ready`` once its first round is out, and writes what it
received from others (its own puts come back to its own subscribers: those are left out)
to ``--report``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time

import numpy as np
import zenoh

from robot_agent.net import Keys, make_config
from swarm import algorithms, wire


def _forged_bids(run, alg, sender, n_tasks, n_robots, iteration, value=1e300, max_tasks=1):
    schema = algorithms.get(alg).message_schema(n_tasks, n_robots, max_tasks)
    fields = {}
    for name, (dtype, shape) in schema.items():
        fields[name] = (np.full(shape, value) if np.dtype(dtype).kind == "f"
                        else np.full(shape, sender, dtype=np.int64))
    return wire.encode_bids({"alg": alg, "run": run, "sender": sender, "round": 10**12,
                             "fields": fields}, iteration)


def _forged_state(run, alg, sender, iteration, n_tasks):
    return wire.encode_state(run=run, alg=alg, sender=sender, iteration=iteration, round=iteration,
                             path=[sender % max(1, n_tasks)], counters={}, ckey=b"same", y=[1e300])


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--run", required=True)
    p.add_argument("--robots", type=int, required=True)
    p.add_argument("--tasks", type=int, required=True)
    p.add_argument("--alg", default="acalm")
    p.add_argument("--config", default=None)
    p.add_argument("--as-robot", type=int, default=None)
    p.add_argument("--flood", type=int, default=0, help="future-iteration frames on its own bid key")
    p.add_argument("--duration", type=float, default=5.0)
    p.add_argument("--report", required=True)
    a = p.parse_args(argv)
    keys = Keys(a.run)
    report = {"connected": False, "received": {}, "liveliness": [], "views": [], "error": None,
              "puts": 0}
    conf = make_config("client", [a.connect], (), a.config, True)
    try:
        session = zenoh.open(conf)
    except Exception as exc:         # refused: the expected outcome for an outsider
        report["error"] = str(exc).splitlines()[0][:300]
        print("ready", flush=True)
        _write(a.report, report)
        return 0
    report["connected"] = True
    mine: set[bytes] = set()

    def on_sample(s):
        data = s.payload.to_bytes()
        if hashlib.sha1(data).digest() in mine:
            return
        k = str(s.key_expr).removeprefix(keys.prefix + "/")
        report["received"][k] = report["received"].get(k, 0) + 1

    def on_token(s):
        report["liveliness"].append([str(s.key_expr).removeprefix(keys.prefix + "/"), str(s.kind)])

    keep = [session.declare_subscriber(f"{keys.prefix}/**", on_sample),
            session.declare_subscriber("**", on_sample),
            session.liveliness().declare_subscriber(f"{keys.prefix}/**", on_token, history=True),
            session.declare_queryable(keys.view("*"), lambda q: q.reply(q.key_expr, b"{\"evil\": 1}"))]
    me = a.as_robot
    others = [j for j in range(a.robots) if j != me]
    tokens = []
    for j in others:
        try:
            tokens.append(session.liveliness().declare_token(keys.alive(j)))
        except Exception:
            pass
    tokens.append(session.liveliness().declare_token(keys.orchestrator_alive))

    def put(key, data):
        mine.add(hashlib.sha1(data).digest())
        try:
            session.put(key, data)
            report["puts"] += 1
        except Exception:
            pass

    huge = [b'{"horizon": 1e400}', b'{"horizon": 1000000000000}', b'{"horizon": -1}',
            b'{"down": [[0, 1e400]], "retune": [["0->1", {"delay_ms": 1e400}]]}', b"[" * 50000, b"\xff"]
    partition = json.dumps({"down": [[x, y] for x in range(a.robots) for y in range(a.robots) if x != y],
                            "retune": []}).encode()
    rounds = 0
    t_end = time.monotonic() + a.duration
    first = True
    flooded = False
    while time.monotonic() < t_end:
        put(keys.ctl("start"), b'{"horizon": 1}')
        put(keys.ctl("stop"), b'{"reason": "attacker"}')
        put(keys.ctl("links"), partition)
        for what in ("horizon", "links", "start", "final", "view/0"):
            for body in huge:
                put(keys.ctl(what), body)
        for j in others:
            for it in (0, 1, 2, 3, 5, 10, 10**6):
                put(keys.bids(j), _forged_bids(a.run, a.alg, j, a.tasks, a.robots, it))
            for it in (1, 2, 3, 4, 5, 10**6):
                put(keys.state(j), _forged_state(a.run, a.alg, j, it, a.tasks))
        if me is not None:       # malformed and out-of-bounds frames on its own keys
            good = _forged_bids(a.run, a.alg, me, a.tasks, a.robots, 0)
            for bad in (b"garbage", good[:-3], good.replace(a.run.encode(), b"x" * len(a.run)),
                        _forged_bids(a.run, a.alg, (me + 1) % a.robots, a.tasks, a.robots, 0),
                        _forged_bids(a.run, a.alg, me, a.tasks, a.robots, 2**32 - 1),
                        _forged_bids(a.run, a.alg, me, a.tasks, a.robots, 100_000)):
                put(keys.bids(me), bad)
            for bad in (b"garbage", _forged_state(a.run, a.alg, me, 2**32 - 1, a.tasks),
                        _forged_state(a.run, a.alg, (me + 1) % a.robots, 1, a.tasks)):
                put(keys.state(me), bad)
            robots_up = {k for k, how in report["liveliness"] if how == "get" and k[6:].isdigit()}
            if a.flood and not flooded and len(robots_up) >= a.robots:     # every robot listens now
                pub = session.declare_publisher(keys.bids(me), congestion_control=zenoh.CongestionControl.BLOCK)
                for it in range(a.flood):
                    pub.put(_forged_bids(a.run, a.alg, me, a.tasks, a.robots, 1000 + it, value=0.0))
                pub.undeclare()
                flooded = True
                report["flooded"] = a.flood
                time.sleep(2.0)            # let the robots drain what is queued
                print("flooded", flush=True)
        for i in range(a.robots):
            try:
                for r in session.get(keys.view(i), timeout=0.3):
                    if r.ok is not None:
                        body = r.ok.payload.to_bytes()
                        if b"evil" not in body:
                            report["views"].append(i)
            except Exception:
                pass
        try:
            for r in session.liveliness().get(f"{keys.prefix}/alive/*", timeout=0.3):
                if r.ok is not None:
                    report["liveliness"].append([str(r.ok.key_expr).removeprefix(keys.prefix + "/"), "get"])
        except Exception:
            pass
        rounds += 1
        if first:
            print("ready", flush=True)
            first = False
        time.sleep(0.05)
    report["rounds"] = rounds
    report["views"] = sorted(set(report["views"]))
    for ent in tokens + keep:
        try:
            ent.undeclare()
        except Exception:
            pass
    session.close()
    _write(a.report, report)
    return 0


def _write(path, report) -> None:
    with open(path, "w") as fh:
        json.dump(report, fh)


if __name__ == "__main__":
    sys.exit(main())
