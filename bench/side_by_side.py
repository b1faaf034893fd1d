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

MEASURES = ("command_s", "ready_s", "converge_s", "robot_cpu_s", "orchestrator_cpu_s")


def run_once(tree: Path, scenario: str, extra: list[str], out: Path) -> dict:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "swarm.cli", "run", scenario, "--out", str(out), "--quiet",
                           *extra], cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)},
                          capture_output=True, text=True)
    command_s = time.monotonic() - t0
    try:
        res = json.loads((out / "results.json").read_text())
    except (OSError, ValueError):
        raise SystemExit(f"{tree}: no results ({proc.returncode}): {proc.stderr[-2000:]}")
    cpu = cpu_seconds(res)
    return {"status": res["status"], "iterations": res.get("iterations"), "command_s": command_s,
            "ready_s": res.get("ready_s"), "converge_s": res.get("converge_s"),
            "robot_cpu_s": cpu["robots"], "orchestrator_cpu_s": cpu["orchestrator"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("scenario", help="scenario file, relative to each tree (e.g. scenarios/st_120.toml)")
    ap.add_argument("args", nargs=argparse.REMAINDER, help="more `swarm run` arguments, after --")
    ap.add_argument("--tree", action="append", required=True, metavar="NAME=PATH[,ARG...]",
                    help="a checkout to run, with `swarm run` arguments of its own after commas "
                         "(e.g. insecure=.,--insecure); repeat; the first is the reference for ratios")
    ap.add_argument("--tries", type=int, default=3)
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
                row = run_once(tree, a.scenario, extra + own, Path(d) / f"tree{i}-{t}")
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
