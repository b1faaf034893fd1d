"""How fast a real crash is seen: SIGKILL of one robot process from outside the run.

    .venv/bin/python bench/crash_detection.py [--robots 30] [--tries 5] [--load 4]

Each try runs `swarm run` (asynchronous ACALM, the recording on, a long partition that
keeps the run going), kills one robot with SIGKILL from outside once the auction runs,
and reads when the orchestrator (its `events.jsonl`: the robot's process exit, a run
failure) and every neighbour (its log: "robot k token gone (liveliness)"; it forgets k
LOSS_GRACE_S later unless the run stops, as an unplanned crash makes it) noticed. Both carry
wall-clock stamps, compared with the moment of the kill. ``--load K`` runs K
busy-looping processes beside the swarm. Prints the median and the maximum delay per
try, and over all tries.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.emulator import cpu_hogs, stop  # noqa: E402

SCENARIO = """
[run]
name = "crash-detection"
mode = "async"
timeout_s = 120.0

[world]
robots = {n}
tasks = {n}

[algorithm]
name = "acalm"

[[faults]]
at = 0.0
what = "partition"
targets = "isolate:0"
duration = 60.0
"""

#: how long after the orchestrator saw the crash the neighbours' logs are read for it
LOGS_WAIT_S = 20.0
LOST = re.compile(r"^robot (\d+) \[([0-9.]+)\]: robot (\d+) token gone \(liveliness\)")


def _ppid_and_cmd(entry: Path):
    stat = (entry / "stat").read_text().rsplit(")", 1)[1].split()
    # a forked robot's title (setproctitle) is one string: split on spaces too
    return int(stat[1]), (entry / "cmdline").read_bytes().replace(b"\0", b" ").split()


def children(pid: int) -> list[int]:
    """The robot processes of ``swarm run`` ``pid``: children of its launcher."""
    parents, robots = {pid}, []
    table = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                table[int(entry.name)] = _ppid_and_cmd(entry)
            except OSError:
                continue
    parents |= {p for p, (pp, _) in table.items() if pp == pid}       # the launcher
    for p, (pp, cmd) in table.items():
        if pp in parents and b"robot-agent" in cmd:
            robots.append(p)
    return robots


def robot_id(pid: int) -> int | None:
    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").split()
    return int(cmd[cmd.index(b"--robot") + 1]) if b"--robot" in cmd else None


def events(folder: Path) -> list[dict]:
    path = folder / "events.jsonl"
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            pass
    return out


def neighbours_heard(folder: Path, victim: int, killed_at: float) -> dict[int, float]:
    """Robot -> seconds from the kill to its log line saying it lost ``victim``."""
    seen = {}
    for log in (folder / "logs").glob("robot-*.log"):
        for line in log.read_text(errors="replace").splitlines():
            m = LOST.match(line)
            if m and int(m.group(3)) == victim:
                seen[int(m.group(1))] = float(m.group(2)) - killed_at
    return seen


def one_try(n: int, victim: int, tmp: Path) -> dict:
    scenario = tmp / "scenario.toml"
    scenario.write_text(SCENARIO.format(n=n))
    folder = tmp / "run"
    proc = subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", str(scenario), "--out",
                             str(folder), "--quiet"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not any(e.get("text") == "start" for e in events(folder)):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise SystemExit("the run never started")
            time.sleep(0.1)
        time.sleep(2.0)
        pid = next(p for p in children(proc.pid) if robot_id(p) == victim)
        killed_at = time.time()
        os.kill(pid, signal.SIGKILL)
        seen_orch = None
        while time.monotonic() < deadline and seen_orch is None:
            for e in events(folder):
                if e["kind"] == "event" and f"robot {victim} " in e["text"] and "signal 9" in e["text"]:
                    seen_orch = e["wall"] - killed_at
            time.sleep(0.05)
        seen = {}
        until = time.monotonic() + LOGS_WAIT_S     # a starved robot logs late, not never
        while len(seen) < n - 1 and time.monotonic() < until:
            time.sleep(0.5)
            seen = neighbours_heard(folder, victim, killed_at)
        return {"orchestrator_s": seen_orch, "neighbours_s": sorted(seen.values()),
                "neighbours": len(seen), "expected": n - 1}
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=30)
    ap.add_argument("--tries", type=int, default=5)
    ap.add_argument("--load", type=int, default=0, help="CPU-hog processes beside the swarm")
    args = ap.parse_args(argv)
    hogs = cpu_hogs(args.load)
    worst_all, orch_all, med_all = [], [], []
    try:
        print(f"{'try':>3} {'orch s':>7} {'nbr median s':>12} {'nbr max s':>9} {'heard':>7}", flush=True)
        for k in range(args.tries):
            with tempfile.TemporaryDirectory(prefix="bench-crash-") as tmp:
                r = one_try(args.robots, victim=1 + k % (args.robots - 1), tmp=Path(tmp))
            nb = r["neighbours_s"]
            med = statistics.median(nb) if nb else float("nan")
            worst = max(nb) if nb else float("nan")
            orch_all.append(r["orchestrator_s"] if r["orchestrator_s"] is not None else float("nan"))
            med_all.append(med)
            worst_all.append(worst)
            print(f"{k:>3} {orch_all[-1]:>7.3f} {med:>12.3f} {worst:>9.3f} "
                  f"{r['neighbours']:>3}/{r['expected']:<3}", flush=True)
    finally:
        stop(hogs)
    print(f"all tries ({args.robots} robots, {args.load} CPU hogs, {os.cpu_count()} cores): "
          f"orchestrator median {statistics.median(orch_all):.3f} s, max {max(orch_all):.3f} s; "
          f"neighbours median {statistics.median(med_all):.3f} s, max {max(worst_all):.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
