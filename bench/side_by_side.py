"""Two (or more) checkouts on the same scenario, taken in turn, in one run.

    git worktree add /tmp/base ee6c5ba
    .venv/bin/python bench/side_by_side.py --tree base=/tmp/base --tree main=. --tries 3 \\
        scenarios/st_120.toml
    .venv/bin/python bench/side_by_side.py --tree insecure=.,--insecure --tree secured=. \\
        scenarios/st_120.toml           # the same tree, its own arguments after commas

Why: this machine is shared and noisy, so a figure "x times less CPU" only means
something when both sides ran on it at the same time, interleaved. Each try runs
``swarm run SCENARIO --quiet [ARGS...]`` once per tree (the tree's own code on
``PYTHONPATH``, this checkout's virtual environment; each try starts with the next
tree) and reads its results.json; it
prints every run, then the medians of command-to-summary time, time to ready, time to
converge, the robots' CPU (every robot process and the launcher, from the kernel) and
the orchestrator's, and each tree's ratio to the first tree, of the medians and try by try.
``--threads`` also samples every thread of the run (``bench/proc_threads.py``) and prints,
per tree, the medians of CPU seconds and wake-ups (voluntary context switches) per thread
name, robots' threads summed over the robots: the figures that say where a CPU total goes.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orchestrator.results import cpu_seconds  # noqa: E402
from proc_threads import ThreadSampler  # noqa: E402  (beside this script)

MEASURES = ("command_s", "ready_s", "converge_s", "robot_cpu_s", "orchestrator_cpu_s")


def run_once(tree: Path, scenario: str, extra: list[str], out: Path, threads: bool = False) -> dict:
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", scenario, "--out", str(out), "--quiet",
                             *extra], cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    sampler = ThreadSampler(proc.pid) if threads else None
    _, stderr = proc.communicate()
    command_s = time.monotonic() - t0
    per_thread = sampler.stop() if sampler else {}
    try:
        res = json.loads((out / "results.json").read_text())
    except (OSError, ValueError):
        raise SystemExit(f"{tree}: no results ({proc.returncode}): {stderr[-2000:]}")
    cpu = cpu_seconds(res)
    return {"status": res["status"], "iterations": res.get("iterations"), "command_s": command_s,
            "ready_s": res.get("ready_s"), "converge_s": res.get("converge_s"),
            "robot_cpu_s": cpu["robots"], "orchestrator_cpu_s": cpu["orchestrator"],
            "threads": per_thread}


def print_threads(got: dict[str, list[dict]]) -> None:
    """Per tree, the median over tries of each thread name's CPU and wake-ups (those with
    at least 0.5 s or 10,000 wake-ups in some tree)."""
    names = sorted({k for rows in got.values() for r in rows for k in r["threads"]})
    med = {tree: {k: (statistics.median(r["threads"].get(k, (0.0, 0))[0] for r in rows),
                      statistics.median(r["threads"].get(k, (0.0, 0))[1] for r in rows))
                  for k in names} for tree, rows in got.items()}
    shown = [k for k in names if any(m[k][0] >= 0.5 or m[k][1] >= 10_000 for m in med.values())]
    print("per thread (medians over tries; robots' threads summed over the robots): CPU s / wake-ups")
    print(f"  {'process':>12s} {'thread':>16s} " + " ".join(f"{t:>22s}" for t in med))
    for kind, name in shown:
        print(f"  {kind:>12s} {name:>16s} " + " ".join(
            f"{m[(kind, name)][0]:>10.2f} / {m[(kind, name)][1]:>9.0f}" for m in med.values()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("scenario", help="scenario file, relative to each tree (e.g. scenarios/st_120.toml)")
    ap.add_argument("args", nargs=argparse.REMAINDER, help="more `swarm run` arguments, after --")
    ap.add_argument("--tree", action="append", required=True, metavar="NAME=PATH[,ARG...]",
                    help="a checkout to run, with `swarm run` arguments of its own after commas "
                         "(e.g. insecure=.,--insecure); repeat; the first is the reference for ratios")
    ap.add_argument("--tries", type=int, default=3)
    ap.add_argument("--threads", action="store_true",
                    help="also CPU and wake-ups per thread, sampled from /proc once a second")
    a = ap.parse_args(argv)
    trees = []
    for spec in a.tree:
        name, _, rest = spec.partition("=")
        path, *own = rest.split(",")
        if not name or not path or not (Path(path) / "swarm").is_dir():
            ap.error(f"--tree {spec}: expected NAME=PATH[,ARG...] with PATH a checkout")
        trees.append((name, Path(path).resolve(), own))
    extra = [x for x in a.args if x != "--"]
    got: dict[str, list[dict]] = {name: [] for name, _, _ in trees}
    with tempfile.TemporaryDirectory() as d:
        for t in range(a.tries):
            # each try starts with the next tree: no tree always runs first (host warm-up)
            for i in [(t + j) % len(trees) for j in range(len(trees))]:
                name, tree, own = trees[i]
                row = run_once(tree, a.scenario, extra + own, Path(d) / f"tree{i}-{t}", a.threads)
                got[name].append(row)
                print(f"try {t + 1} {name:>10s}: {row['status']}, {row['iterations']} iterations, "
                      + ", ".join(f"{k} {row[k]:.2f}" for k in MEASURES if row[k] is not None), flush=True)
    ref = trees[0][0]
    med = {name: {k: statistics.median(r[k] for r in rows if r[k] is not None) for k in MEASURES}
           for name, rows in got.items()}
    print(f"medians of {a.tries} tries ({'; '.join(MEASURES)}), ratio = {ref} / tree:")
    for name, m in med.items():
        print(f"  {name:>10s}: " + ", ".join(f"{k} {m[k]:.2f} ({med[ref][k] / m[k]:.2f}x)" for k in MEASURES))
    print(f"per-try ratios {ref} / tree (the host's speed drifts between tries; these pair runs "
          f"taken one after the other):")
    for name, rows in got.items():
        parts = []
        for k in MEASURES:
            ratios = [r0[k] / r[k] for r0, r in zip(got[ref], rows) if r[k] and r0[k] is not None]
            if ratios:
                parts.append(f"{k} " + "/".join(f"{x:.2f}" for x in ratios)
                             + f" (median {statistics.median(ratios):.2f}x)")
        print(f"  {name:>10s}: " + "; ".join(parts))
    if a.threads:
        print_threads(got)
    return 0


if __name__ == "__main__":
    sys.exit(main())
