"""What security costs: credentials, run overhead against --insecure, a frame flood.

    .venv/bin/python bench/security.py                      # all three, 20 robots
    .venv/bin/python bench/security.py --robots 120 --tries 5   # the st_120 figure
    .venv/bin/python bench/security.py --only credentials

* credentials: time to issue and write a run's credentials for 120 robots (authority,
  one key and certificate per robot, the orchestrator, the observer, the router);
* overhead: ``swarm run scenarios/st_120.toml`` (robot and task counts set by
  ``--robots``) as a subprocess, secured the default way (loopback TCP, user-password
  authentication, access control), secured over TLS on loopback (mutual TLS too), and
  ``--insecure``, interleaved ``--tries`` times (each try starting with the next mode),
  with the recording on as users run it
  (``--no-record`` leaves it out); medians of time to ready, time to converge, wall per
  iteration and command to summary, and the secured runs' overhead on them;
* flood: a run in which a session holding robot 3's credential puts 100 000 well-formed
  bid frames for iterations far ahead on robot 3's own key before the start, against
  the same run without; the peak RSS (VmHWM) of robot 3's neighbours in both.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def bench_credentials(n: int = 120, tries: int = 5) -> list[float]:
    from orchestrator import credentials as C
    out = []
    for _ in range(tries):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            creds = C.issue(n, "bench", ["tls/0.0.0.0:7447"])
            C.write(creds, Path(d) / "credentials", ["tls/example:7447"])
            out.append(time.perf_counter() - t0)
    return out


def _run(scenario: str, robots: int, extra: list[str], folder: Path) -> dict:
    cmd = [sys.executable, "-m", "swarm.cli", "run", scenario, "--out", str(folder),
           "--quiet", "--set", f"world.robots={robots}", "--set", f"world.tasks={robots}", *extra]
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT,
                       env={"PYTHONPATH": str(ROOT), **__import__("os").environ})
    command_s = time.monotonic() - t0
    res = json.loads((folder / "results.json").read_text())
    res["command_s"] = command_s
    if p.returncode != 0 or res["status"] != "converged":
        logs = "".join(f"--- {f.name}\n" + "".join(f.read_text().splitlines(True)[-15:])
                       for f in sorted((folder / "logs").glob("robot-*.log"))
                       if "Traceback" in f.read_text() or "error" in f.read_text())
        raise SystemExit(f"run failed ({p.returncode}): {res.get('reason')}\n{p.stderr[-2000:]}\n{logs[-6000:]}")
    return res


def bench_overhead(scenario: str, robots: int, tries: int, record: bool = True) -> dict:
    from orchestrator.results import cpu_seconds
    from orchestrator.router import free_tcp_port
    modes = {"insecure": lambda: ["--insecure"], "secured (tcp loopback)": lambda: [],
             "secured (tls loopback)": lambda: ["--listen", f"tls/127.0.0.1:{free_tcp_port()}"]}
    got: dict[str, list[dict]] = {m: [] for m in modes}
    with tempfile.TemporaryDirectory() as d:
        order = list(enumerate(modes.items()))
        for t in range(tries):
            # each try starts with another mode, so that no mode always runs first or
            # right after the same other one (the host warms, caches fill)
            for i, (m, extra) in order[t % len(order):] + order[:t % len(order)]:
                res = _run(scenario, robots, extra() + ([] if record else ["--no-record"]),
                           Path(d) / f"try{t}-mode{i}")
                res["cpu_total_s"] = sum(cpu_seconds(res).values())
                got[m].append(res)
                print(f"  try {t + 1} {m:24s} ready {res['ready_s']:.2f} s, converge {res['converge_s']:.3f} s, "
                      f"{res['iterations']} iterations, command {res['command_s']:.1f} s, "
                      f"CPU {res['cpu_total_s']:.1f} s", flush=True)
    table = {}
    for m, runs in got.items():
        table[m] = {k: statistics.median(r[k] for r in runs)
                    for k in ("ready_s", "converge_s", "wall_per_iteration_s", "command_s", "cpu_total_s")}
        # this machine's speed drifts between tries: each try's ratio to the insecure run
        # beside it is steadier than a ratio of medians
        table[m]["command_ratio"] = statistics.median(
            r["command_s"] / b["command_s"] for r, b in zip(runs, got["insecure"]))
    return table


def bench_flood(frames: int = 100_000, robots: int = 8) -> dict:
    import zenoh
    import numpy as np
    from orchestrator.runner import Emulation, EmulationSpec
    from robot_agent.net import make_config
    from swarm import algorithms, generate, wire

    class Flooded(Emulation):
        def _watch(self):
            schema = algorithms.get(self.spec.algorithm).message_schema(self.world.n_tasks, self.n, self.world.max_tasks)
            fields = {n: np.zeros(shape, dtype=dtype) for n, (dtype, shape) in schema.items()}
            conf = make_config("client", self.router.robot_endpoints, (),
                               str(self.security.robot_config(3)), True)
            t0 = time.monotonic()
            with zenoh.open(conf) as s:
                pub = s.declare_publisher(self.keys.bids(3), congestion_control=zenoh.CongestionControl.BLOCK)
                msg = {"alg": self.spec.algorithm, "run": self.run_id, "sender": 3, "round": 0, "fields": fields}
                for it in range(frames):
                    pub.put(wire.encode_bids(msg, 1000 + it))
                time.sleep(2.0)
            self.flood_s = time.monotonic() - t0
            super()._watch()

    out = {}
    world = generate(robots, robots, seed=1, graph="ring")
    with tempfile.TemporaryDirectory() as d:
        for name, cls in (("no flood", Emulation), ("flood", Flooded)):
            spec = EmulationSpec(name="flood", algorithm="acalm", out_dir=Path(d) / name, record=False,
                                 progress=False, timeout_s=120.0)
            emu = cls(world, spec)
            res = emu.execute()
            assert res["status"] == "converged", res["reason"]
            nbrs = emu._neighbours[3]
            out[name] = {"neighbours": nbrs,
                         "peak_rss_mb": [res["robots"][k]["peak_rss_kb"] / 1024 for k in nbrs],
                         "invalid": [res["robots"][k]["messages_invalid"] for k in nbrs],
                         "matches_engine": res["matches_engine"],
                         "flood_s": getattr(emu, "flood_s", None)}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=20)
    p.add_argument("--tries", type=int, default=3)
    p.add_argument("--scenario", default=str(ROOT / "scenarios" / "st_120.toml"))
    p.add_argument("--frames", type=int, default=100_000)
    p.add_argument("--only", choices=("credentials", "overhead", "flood"), default=None)
    p.add_argument("--no-record", action="store_true", help="overhead runs without the recording")
    a = p.parse_args(argv)
    if a.only in (None, "credentials"):
        ts = bench_credentials()
        print(f"credentials for 120 robots: median {statistics.median(ts):.3f} s, max {max(ts):.3f} s "
              f"({len(ts)} tries)")
    if a.only in (None, "overhead"):
        print(f"overhead: {a.scenario} with {a.robots} robots, {a.tries} tries each, interleaved, "
              f"recording {'off' if a.no_record else 'on'}")
        t = bench_overhead(a.scenario, a.robots, a.tries, record=not a.no_record)
        base = t["insecure"]
        print(f"  {'mode':24s} {'ready s':>8s} {'converge s':>11s} {'s/iter':>8s} {'command s':>10s} {'CPU s':>7s}"
              f"  overhead (converge, command, CPU; median of per-try command ratios)")
        for m, row in t.items():
            over = (f"{100 * (row['converge_s'] / base['converge_s'] - 1):+.1f} %, "
                    f"{100 * (row['command_s'] / base['command_s'] - 1):+.1f} %, "
                    f"{100 * (row['cpu_total_s'] / base['cpu_total_s'] - 1):+.1f} %; "
                    f"{100 * (row['command_ratio'] - 1):+.1f} %") if m != "insecure" else ""
            print(f"  {m:24s} {row['ready_s']:8.2f} {row['converge_s']:11.3f} "
                  f"{row['wall_per_iteration_s']:8.4f} {row['command_s']:10.2f} {row['cpu_total_s']:7.1f}  {over}")
    if a.only in (None, "flood"):
        f = bench_flood(a.frames)
        for name, row in f.items():
            print(f"  {name:9s}: robot 3's neighbours {row['neighbours']} peak RSS "
                  f"{', '.join(f'{x:.1f}' for x in row['peak_rss_mb'])} MB, invalid {row['invalid']}, "
                  f"matches engine {row['matches_engine']}"
                  + (f", flood of {a.frames} frames took {row['flood_s']:.1f} s" if row["flood_s"] else ""))
        base = max(f["no flood"]["peak_rss_mb"])
        worst = max(f["flood"]["peak_rss_mb"])
        print(f"  flood: worst neighbour {worst:.1f} MB vs {base:.1f} MB without ({100 * (worst / base - 1):+.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
