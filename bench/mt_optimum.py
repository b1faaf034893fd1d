"""Benchmark of the exact MT-SR-IA optimum (swarm.optimal_mt.solve_mt).

    .venv/bin/python bench/mt_optimum.py                       # 20 robots x 60 tasks, L_t 4, 5 worlds
    .venv/bin/python bench/mt_optimum.py --tasks 80 --worlds 3
    .venv/bin/python bench/mt_optimum.py --time-limit 30 --json
    .venv/bin/python bench/mt_optimum.py --tasks 80 --method both --time-limit 120   # side by side

``--method`` picks the solver: "routes" (set partitioning, the default), "arcs" (the layered
MILP, the solver before issue 15) or "both" (each world solved by both, then the speed-up
of the median time to a proven optimum; a world not proven counts at its time limit, so
the speed-up is then a lower bound). Solvers run with one thread. CPU time is reported next to
wall time because the machine may be shared.

World k is ``generate(robots, tasks, side=side, variant="mt", max_tasks=L_t, seed=(seed, k))``
(uniform in a side x side square). Prints one row per world (status, cost, heuristic cost,
LP bound, gap, arcs kept, solve time and its parts), then the median / min / max solve time,
the status counts and the largest gap.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm.optimal_mt import solve_mt  # noqa: E402
from swarm.world import generate  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--tasks", type=int, default=60)
    ap.add_argument("--side", type=float, default=40.0)
    ap.add_argument("--max-tasks", type=int, default=4, help="L_t")
    ap.add_argument("--worlds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=None, help="seconds per world (default: none)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--method", choices=("routes", "arcs", "both"), default="routes")
    ap.add_argument("--first", type=int, default=0, help="index of the first world")
    ap.add_argument("--check", action="store_true", help="also assert feasibility of every allocation")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = ap.parse_args(argv)

    methods = ("routes", "arcs") if args.method == "both" else (args.method,)
    rows = []
    for k in range(args.first, args.first + args.worlds):
        w = generate(args.robots, args.tasks, side=args.side, variant="mt",
                     max_tasks=args.max_tasks, seed=np.random.default_rng([args.seed, k]))
        for method in methods:
            r = solve_mt(w, time_limit=args.time_limit, threads=args.threads, method=method)
            problems = w.check_paths(r.paths)
            if args.check and problems:
                raise SystemExit(f"world {k}: infeasible allocation: {problems}")
            e = r.extra
            lb = e.get("lower_bound", float("nan"))
            rows.append({"world": k, "method": method, "status": r.status, "cost": r.cost, "gap": r.gap,
                         "lower_bound": lb, "solve_s": r.solve_s, "cpu_s": e.get("cpu_s"),
                         "heuristic_cost": e.get("heuristic_cost"), "lp_bound": e.get("lp_bound", e.get("lagrangian_bound")),
                         "lp_bound_nocuts": e.get("lp_bound_nocuts"), "cuts": e.get("cuts"),
                         "cg_columns": e.get("cg_columns"), "routes": e.get("routes"),
                         "arcs_full": e.get("arcs_full"), "arcs": e.get("arcs"),
                         "cg_s": e.get("cg_s", e.get("lp_s", 0.0)), "enumerate_s": e.get("enumerate_s", 0.0),
                         "mip_s": e.get("mip_s", 0.0), "solver": r.solver, "feasible": not problems})
            if not args.json:
                print(f"world {k} {method:<6}: {r.status:<10} cost {r.cost:9.3f}  heur {e.get('heuristic_cost', float('nan')):9.3f}"
                      f"  LP {rows[-1]['lp_bound'] or float('nan'):9.3f}  LB {lb:9.3f}  gap {r.gap:.2e}"
                      f"  {r.solve_s:6.2f} s, cpu {e.get('cpu_s', 0.0):6.2f} s"
                      f" (bound {rows[-1]['cg_s']:.2f}, enum {rows[-1]['enumerate_s']:.2f}, mip {rows[-1]['mip_s']:.2f};"
                      f" cols {e.get('routes', e.get('arcs'))})", flush=True)
    if len(methods) == 2:
        by = {m: [r for r in rows if r["method"] == m] for m in methods}
        if not args.json:
            for m in methods:
                t = [r["solve_s"] for r in by[m]]
                c = [r["cpu_s"] or 0.0 for r in by[m]]
                n = sum(r["status"] == "optimal" for r in by[m])
                print(f"  {m:<6}: proven {n}/{len(t)}  median {statistics.median(t):.2f} s"
                      f"  (cpu {statistics.median(c):.2f} s)  max {max(t):.2f} s")
            ratio = statistics.median(r["solve_s"] for r in by["arcs"]) / \
                statistics.median(r["solve_s"] for r in by["routes"])
            cr = statistics.median(r["cpu_s"] for r in by["arcs"]) / \
                statistics.median(r["cpu_s"] for r in by["routes"])
            print(f"  speed-up of the median time (arcs / routes): wall {ratio:.1f}x, cpu {cr:.1f}x"
                  + ("" if all(r["status"] == "optimal" for r in by["arcs"]) else
                     "  (a lower bound: arcs hit the time limit)"), flush=True)
    all_rows = rows
    rows = [r for r in rows if r["method"] == methods[0]]       # the summary: the first method
    times = [r["solve_s"] for r in rows]
    cpus = [r["cpu_s"] or 0.0 for r in rows]
    summary = {
        "method": methods[0], "robots": args.robots, "tasks": args.tasks, "side": args.side, "max_tasks": args.max_tasks,
        "worlds": args.worlds, "seed": args.seed, "time_limit": args.time_limit,
        "median_s": statistics.median(times), "min_s": min(times), "max_s": max(times),
        "cpu_median_s": statistics.median(cpus), "cpu_min_s": min(cpus), "cpu_max_s": max(cpus),
        "status": dict(collections.Counter(r["status"] for r in rows)),
        "max_gap": max(r["gap"] for r in rows),
        "all_feasible": all(r["feasible"] for r in rows),
    }
    if args.json:
        print(json.dumps({"summary": summary, "worlds": all_rows}, indent=1))
    else:
        print(f"\n{methods[0]}: {args.robots} robots x {args.tasks} tasks, L_t {args.max_tasks}, side {args.side:g}, "
              f"{args.worlds} worlds (seed {args.seed})")
        print(f"  solve time  median {summary['median_s']:.2f} s   min {summary['min_s']:.2f} s"
              f"   max {summary['max_s']:.2f} s")
        print(f"  CPU time    median {summary['cpu_median_s']:.2f} s   min {summary['cpu_min_s']:.2f} s"
              f"   max {summary['cpu_max_s']:.2f} s   (process time, all solver threads)")
        print(f"  status      {summary['status']}")
        print(f"  max gap     {summary['max_gap']:.2e}   all feasible: {summary['all_feasible']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
