"""Heterogeneous ST worlds: CBAA, GCAA and ACALM against the MILP optimum of the same world.

N_r = N_t = N uniform in the thesis' 15 x 15 square, three robot types assigned in turn
(speeds 0.5 / 1 / 2), three task types drawn uniformly, each task type doable by two of
the three robot types (``TYPES``); a robot's cost is its travel time. Per algorithm:
percent optimality (median, mean) over the runs that ended with every task assigned,
how many did not (a greedy auction can strand a task that only busy robots can do),
mean iterations, and the median CPU ms per world (a stranded run counts to the cap,
``--max-iterations``).

    .venv/bin/python bench/heterogeneous.py --worlds 500
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tqdm import tqdm  # noqa: E402

from swarm import generate_st, optimal, percent_optimality, solve  # noqa: E402
from swarm.world import with_types  # noqa: E402

ALGORITHMS = ("cbaa", "gcaa", "acalm")
TYPES = [{"speed": 0.5, "tasks": ["a", "b"]}, {"speed": 1.0, "tasks": ["b", "c"]},
         {"speed": 2.0, "tasks": ["a", "c"]}]
TASK_TYPES = ["a", "b", "c"]


def typed_world(n: int, seed) -> object:
    return with_types(generate_st(n, seed=seed), TYPES, TASK_TYPES, seed=seed + [1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=30)
    ap.add_argument("--worlds", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-iterations", type=int, default=500,
                    help="a stranded run never completes; converged runs take < 100")
    args = ap.parse_args()
    n = args.size
    stats = {a: {"pct": [], "it": [], "cpu": [], "stranded": 0} for a in ALGORITHMS}
    for k in tqdm(range(args.worlds), desc=f"N={n}", file=sys.stderr, leave=False):
        world = typed_world(n, [args.seed, n, k])
        best = optimal(world).cost
        for a in ALGORITHMS:
            c = time.process_time()
            r = solve(world, a, max_iterations=args.max_iterations)
            stats[a]["cpu"].append(1e3 * (time.process_time() - c))
            if r.converged and not world.check_paths(r.paths):
                stats[a]["pct"].append(percent_optimality(r.cost, best))
                stats[a]["it"].append(r.iterations)
            else:
                stats[a]["stranded"] += 1
    print(f"heterogeneous ST, N_r = N_t = {n}, {args.worlds} worlds (seed {args.seed})")
    print(f"{'algorithm':10} {'median %':>9} {'mean %':>8} {'incomplete':>10} {'iterations':>10} {'cpu ms':>8}")
    for a in ALGORITHMS:
        s = stats[a]
        med = statistics.median(s["pct"]) if s["pct"] else float("nan")
        mean = statistics.mean(s["pct"]) if s["pct"] else float("nan")
        it = statistics.mean(s["it"]) if s["it"] else float("nan")
        print(f"{a:10} {med:9.2f} {mean:8.2f} {s['stranded']:10d} {it:10.1f} {statistics.median(s['cpu']):8.2f}")


if __name__ == "__main__":
    main()
