"""Benchmark the multi-process emulator: N robot processes over Zenoh, end to end.

    .venv/bin/python bench/emulator.py [--sizes 5 15 30 60 120] [--algorithm acalm]
    .venv/bin/python bench/emulator.py --sizes 250 --graph disk --comm-range 3.5
    .venv/bin/python bench/emulator.py --sizes 500 --graph disk --comm-range 2.5
    .venv/bin/python bench/emulator.py --sizes 120 --load 4      # four CPU hogs beside it

For each N it runs ``swarm run`` (as a subprocess, so start-up is included) on an
ST-SR-IA world with N robots and N tasks in the 15 x 15 square on the complete graph or
a unit-disk graph (``--scenario``, default scenarios/st_120.toml with the counts
overridden), reads the run's results.json and prints: time from ``swarm run`` to its
summary, time to ready, time to converge, wall per iteration, messages delivered per
second, the robots' total CPU time, peak RSS per robot (VmHWM, reported by each robot
in its final state) and of the orchestrator, the robots' proportional set size (PSS,
sampled every 2 s from ``/proc/<pid>/smaps_rollup`` while every robot runs), the in-process engine's time on the same
world, and whether both agree. ``--load K`` runs K busy-looping processes beside every
run (a busy machine: a slow robot must not be taken for a dead one). It also measures a
bare robot process (connected, waiting for its view) once.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def bare_robot_rss_kb() -> int:
    """VmHWM of a robot-agent that is connected and idle (nobody answers its view)."""
    sys.path.insert(0, str(ROOT))
    from orchestrator.router import open_router
    from orchestrator.runner import robot_agent_command
    from robot_agent.net import read_proc_status
    router = open_router()
    try:
        cmd = robot_agent_command() + ["--connect", router.robot_endpoints[0], "--run", "bare-rss",
                                       "--robot", "0", "--view-timeout", "30"]
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
        time.sleep(3.0)
        rss = read_proc_status(p.pid)["vmhwm_kb"]
        os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        return rss
    finally:
        router.close()


def robot_pss_mb(parent: int) -> list[float]:
    """Proportional set size (``/proc/<pid>/smaps_rollup``) of each robot process that
    ``parent`` started (through its launcher), in MB: what a robot really costs once
    shared pages are split."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if "robot-agent" not in (entry / "cmdline").read_text():
                continue
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if int((Path("/proc") / str(ppid) / "stat").read_text().rsplit(")", 1)[1].split()[1]) != parent:
                continue
            for line in (entry / "smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    out.append(int(line.split()[1]) / 1024)
        except (OSError, ValueError, IndexError):
            continue
    return out


def cpu_hogs(count: int) -> list[subprocess.Popen]:
    """``count`` processes that spin on a core each until killed."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
            for _ in range(count)]


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()
        p.wait()


def run_one(n: int, algorithm: str, scenario: str, seed: int, record: bool, out: Path,
            graph: str = "complete", comm_range: float | None = None, load: int = 0,
            overrides=()) -> dict:
    cmd = [sys.executable, "-m", "swarm.cli", "run", scenario, "--out", str(out), "--quiet",
           "--set", f"world.robots={n}", "--set", f"world.tasks={n}",
           "--set", f"algorithm.name=\"{algorithm}\"", "--set", f"run.seed={seed}",
           "--set", f"network.graph=\"{graph}\"",
           # the scenario's 300 s is too short for 500 robots on a sparse disk graph (about
           # 500 iterations of about 1.4 s here); the bound is 15 minutes
           "--set", f"run.timeout_s={max(300, 2 * n)}"]
    if comm_range is not None:
        cmd += ["--set", f"network.comm_range={comm_range}"]
    for o in overrides:
        cmd += ["--set", o]
    if not record:
        cmd.append("--no-record")
    hogs = cpu_hogs(load)
    pss: list[float] = []
    try:
        t = time.monotonic()
        with tempfile.TemporaryFile("w+") as log:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
            while proc.poll() is None:        # every 2 s, the robots' PSS once all are up
                time.sleep(2.0)
                sample = robot_pss_mb(proc.pid)
                if len(sample) >= n:
                    pss = sample
            e2e = time.monotonic() - t
            log.seek(0)
            output = log.read()
    finally:
        stop(hogs)
    try:
        res = json.loads((out / "results.json").read_text())
    except (OSError, ValueError):
        print(output, file=sys.stderr)
        raise SystemExit(f"N={n}: no results.json (exit {proc.returncode})")
    res["_e2e_s"] = e2e
    res["_pss_mb"] = pss
    res["_rc"] = proc.returncode
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 15, 30, 60, 120])
    ap.add_argument("--algorithm", default="acalm")
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "st_120.toml"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--graph", default="complete", choices=("complete", "disk"))
    ap.add_argument("--comm-range", type=float, default=None, help="disk graph radius")
    ap.add_argument("--load", type=int, default=0, help="CPU-hog processes beside each run")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="a scenario override, as `swarm run --set` (repeatable)")
    ap.add_argument("--tries", type=int, default=1, help="runs per size (each a new world seed)")
    ap.add_argument("--no-record", action="store_true", help="runs without the .rrd recording")
    ap.add_argument("--json", default=None, help="also write all rows to this JSON file")
    args = ap.parse_args(argv)

    bare = bare_robot_rss_kb()
    print(f"bare robot process (connected, idle): peak RSS {bare / 1024:.1f} MB")
    rows = []
    hdr = (f"{'N':>4} {'status':>9} {'its':>4} {'match':>5} {'e2e s':>7} {'ready s':>8} "
           f"{'conv s':>7} {'s/iter':>7} {'msg/s':>8} {'robot MB':>9} {'orch MB':>8} "
           f"{'engine s':>9} {'ready cpu':>9} {'robot cpu':>9} {'PSS MB':>7}")
    print(hdr, flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-emu-") as tmp:
        for n, k in [(n, k) for n in args.sizes for k in range(args.tries)]:
            res = run_one(n, args.algorithm, args.scenario, args.seed + k, not args.no_record,
                          Path(tmp) / f"n{n}-{k}", args.graph, args.comm_range, args.load, args.set)
            recv = sum(r["messages_received"] for r in res["robots"])
            conv = res.get("converge_s") or float("nan")
            rss = res.get("robot_peak_rss_kb") or {}
            row = {"n": n, "status": res["status"], "iterations": res["iterations"],
                   "matches_engine": res["matches_engine"], "e2e_s": res["_e2e_s"],
                   "ready_s": res["ready_s"], "converge_s": conv,
                   "wall_per_iteration_s": res.get("wall_per_iteration_s"),
                   "messages_per_s": recv / conv if conv == conv and conv > 0 else None,
                   "robot_peak_rss_mb_max": rss.get("max", 0) / 1024,
                   "robot_peak_rss_mb_mean": rss.get("mean", 0) / 1024,
                   "orchestrator_peak_rss_mb": res["orchestrator"]["vmhwm_kb"] / 1024,
                   "engine_s": (res.get("engine") or {}).get("wall_s"),
                   "robot_cpu_ready_s": res.get("robot_cpu_ready_s_mean"),
                   # the kernel's count for every reaped robot process and the launcher
                   "robot_cpu_total_s": res["cpu_s"]["robots_user"] + res["cpu_s"]["robots_system"],
                   "robot_pss_mb_median": statistics.median(res["_pss_mb"]) if res["_pss_mb"] else None,
                   "robot_pss_mb_max": max(res["_pss_mb"], default=None),
                   "wall_s": res["wall_s"],
                   "robots_declared_lost": sum("liveliness token vanished" in e["text"]
                                               for e in res.get("events", []))}
            rows.append(row)
            f = lambda v, s="{:.2f}": "-" if v is None else s.format(v)
            print(f"{n:>4} {row['status']:>9} {row['iterations']:>4} {str(row['matches_engine']):>5} "
                  f"{row['e2e_s']:>7.2f} {f(row['ready_s']):>8} {f(conv):>7} "
                  f"{f(row['wall_per_iteration_s'], '{:.3f}'):>7} {f(row['messages_per_s'], '{:.0f}'):>8} "
                  f"{row['robot_peak_rss_mb_max']:>9.1f} {row['orchestrator_peak_rss_mb']:>8.1f} "
                  f"{f(row['engine_s'], '{:.3f}'):>9} {f(row['robot_cpu_ready_s'], '{:.3f}'):>9} "
                  f"{row['robot_cpu_total_s']:>9.1f} {f(row['robot_pss_mb_max'], '{:.1f}'):>7}",
                  flush=True)
    print(f"cores: {os.cpu_count()}; graph {args.graph}; CPU hogs {args.load}; robot MB = max "
          f"peak RSS (VmHWM) over the robots; PSS MB = max proportional set size over the "
          f"robots, sampled while all ran; robot cpu = total CPU s of every robot process (and the launcher that forks them); "
          f"e2e = `swarm run` start to summary")
    if args.json:
        Path(args.json).write_text(json.dumps({"bare_robot_rss_kb": bare, "rows": rows}, indent=2))
    lost = sum(r["robots_declared_lost"] for r in rows)
    print(f"converged {sum(r['status'] == 'converged' for r in rows)} of {len(rows)} runs; "
          f"robots declared lost without being killed: {lost}")
    return 0 if all(r["status"] == "converged" and r["matches_engine"] is not False for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
