"""MT-SR-IA benchmark: CBBA against the exact MILP optimum (thesis 5.6.1 worlds).

For each N_r it runs ``--worlds`` seeded worlds ``generate_mt(N_r, seed=[seed, N_r, k])``
(2-4 tasks per robot, square side drawn in 25-55, L_t = 4, ``--graph`` comm graph), solves
each with CBBA and with ``swarm.optimal`` (the MT MILP, warm-started with CBBA's own
allocation, which keeps it exact and only makes it faster), and prints per N_r:
percent optimality (100 x optimal cost / CBBA cost; median, mean, min), iterations (mean,
median, max), CBBA timeouts, how many optima were not proved (time limit: those worlds
are left out of the percent optimality and counted), the optimum's median solve time and
CBBA's milliseconds per world (median, mean). Single process on purpose, so that the
per-world times are comparable.

    .venv/bin/python bench/mt_sweep.py                                # 5 10 15 20, 200 worlds
    .venv/bin/python bench/mt_sweep.py --robots 5 10 --worlds 50 --graph ring
    .venv/bin/python bench/mt_sweep.py --csv out.csv                  # also one row per world
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tqdm import tqdm  # noqa: E402

from swarm import generate_mt, optimal, percent_optimality, solve  # noqa: E402


def _fmt(values, fn, spec=".2f"):
    return format(fn(values), spec) if values else "-"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[5, 10, 15, 20], help="N_r values")
    ap.add_argument("--worlds", type=int, default=200, help="worlds per N_r")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--graph", default="complete", help="complete, ring, line, disk, random")
    ap.add_argument("--max-tasks", type=int, default=4, help="L_t")
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per optimum")
    ap.add_argument("--max-iterations", type=int, default=None, help="CBBA iteration cap")
    ap.add_argument("--budget-s", type=float, default=None,
                    help="stop starting new worlds of an N_r after this many seconds (the table says how many ran)")
    ap.add_argument("--csv", default=None, help="write one row per world here")
    args = ap.parse_args(argv)

    per_world = []
    rows = []
    for n in args.robots:
        pct, its, ms, opt_s, lo_all, hi_all = [], [], [], [], [], []
        timeouts = unproved = 0
        bar = tqdm(range(args.worlds), desc=f"N_r={n}", file=sys.stderr, leave=False)
        started = time.perf_counter()
        done = 0
        for k in bar:
            if args.budget_s is not None and time.perf_counter() - started > args.budget_s:
                break
            done += 1
            world = generate_mt(n, seed=[args.seed, n, k], max_tasks=args.max_tasks, graph=args.graph)
            t = time.perf_counter()
            r = solve(world, "cbba", max_iterations=args.max_iterations)
            ms.append(1e3 * (time.perf_counter() - t))
            its.append(r.iterations)
            timeouts += not r.converged
            warm = r.paths if r.converged and not world.check_paths(r.paths) else None
            o = optimal(world, time_limit=args.time_limit, warm_start=warm)
            opt_s.append(o.solve_s)
            p = percent_optimality(r.cost, o.cost)
            if o.optimal and r.converged:
                pct.append(p)
            # Brackets over every world: a proved optimum counts as itself; otherwise the
            # solver's lower bound (percent too low) and its incumbent (percent too high).
            lb = o.cost if o.optimal else float(o.extra.get("lower_bound", 0.0))
            lo_all.append(percent_optimality(r.cost, lb))
            hi_all.append(p)
            unproved += not o.optimal
            per_world.append({"n_robots": n, "world": k, "n_tasks": world.n_tasks,
                              "side": world.meta.get("side"), "cbba_cost": r.cost,
                              "optimal_cost": o.cost, "optimal_status": o.status,
                              "optimal_lower_bound": lb,
                              "percent_optimality": p, "iterations": r.iterations,
                              "converged": r.converged, "cbba_ms": ms[-1], "optimal_s": o.solve_s})
            if pct:
                bar.set_postfix(opt=f"{statistics.mean(pct):.1f}%", it=f"{statistics.mean(its):.1f}")
        bar.close()
        rows.append((n, done, _fmt(pct, statistics.median), _fmt(pct, statistics.mean),
                     _fmt(pct, min), _fmt(lo_all, statistics.mean), _fmt(hi_all, statistics.mean),
                     _fmt(its, statistics.mean), _fmt(its, statistics.median, ".1f"),
                     max(its), timeouts, unproved, _fmt(opt_s, statistics.median, ".3f"),
                     _fmt(ms, statistics.median, ".1f"), _fmt(ms, statistics.mean, ".1f")))
        print(f"N_r={n} done", file=sys.stderr)

    print(f"\nMT-SR-IA, CBBA vs optimum: generate_mt (2-4 tasks/robot, side 25-55), "
          f"L_t {args.max_tasks}, graph {args.graph}, seed {args.seed}")
    head = ("N_r", "worlds", "%opt med", "%opt mean", "%opt min", "all mean>=", "all mean<=", "it mean", "it med", "it max",
            "timeouts", "opt unproved", "opt s med", "cbba ms med", "cbba ms mean")
    widths = [max(len(h), 6) for h in head]
    print("  ".join(h.rjust(w) for h, w in zip(head, widths)))
    for row in rows:
        print("  ".join(str(v).rjust(w) for v, w in zip(row, widths)))
    print("%opt med/mean/min: over worlds with a converged CBBA run and a proved optimum;\n"
          "all mean>= / <=: over every world, unproved optima replaced by the solver's lower\n"
          "bound / its incumbent (so the true mean lies between them)")
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(per_world[0]))
            w.writeheader()
            w.writerows(per_world)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
