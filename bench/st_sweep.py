"""ST-SR-IA benchmark: CBAA, GCAA and ACALM against the MILP optimum (thesis 4.6).

For each N (N_r = N_t = N, 15 x 15 square, complete graph) it runs ``--worlds`` seeded
worlds and prints, per algorithm: percent optimality (median, mean), iterations per
robot (mean), timeouts, and milliseconds per world (median wall and median CPU time,
the latter steadier on a shared machine), plus the optimum's solve time. Single
process on purpose, so the per-world times are comparable.

    .venv/bin/python bench/st_sweep.py --worlds 100
    .venv/bin/python bench/st_sweep.py --sizes 120 --worlds 20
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

ALGORITHMS = ("cbaa", "gcaa", "acalm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 15, 30, 45, 60, 120])
    ap.add_argument("--worlds", type=int, default=100, help="worlds per size")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rows = []
    for n in args.sizes:
        stats = {a: {"pct": [], "ipr": [], "ms": [], "cpu": [], "timeouts": 0} for a in ALGORITHMS}
        opt_ms = []
        for k in tqdm(range(args.worlds), desc=f"N={n}", file=sys.stderr, leave=False):
            world = generate_st(n, seed=[args.seed, n, k])
            t = time.perf_counter()
            best = optimal(world).cost
            opt_ms.append(1e3 * (time.perf_counter() - t))
            for a in ALGORITHMS:
                t, c = time.perf_counter(), time.process_time()
                r = solve(world, a)
                stats[a]["ms"].append(1e3 * (time.perf_counter() - t))
                stats[a]["cpu"].append(1e3 * (time.process_time() - c))
                stats[a]["pct"].append(percent_optimality(r.cost, best))
                stats[a]["ipr"].append(r.iterations / n)
                stats[a]["timeouts"] += not r.converged
        for a in ALGORITHMS:
            s = stats[a]
            rows.append((n, a, statistics.median(s["pct"]), statistics.mean(s["pct"]),
                         statistics.mean(s["ipr"]), s["timeouts"], statistics.median(s["ms"]),
                         statistics.median(s["cpu"]), statistics.median(opt_ms)))
        print(f"N={n} done", file=sys.stderr)

    print(f"\nST-SR-IA, 15x15, complete graph, {args.worlds} worlds per size, seed {args.seed}")
    print(f"{'N':>4} {'algorithm':<9} {'%opt median':>12} {'%opt mean':>10} {'iter/robot':>11} "
          f"{'timeouts':>9} {'ms/world':>9} {'CPU ms':>8} {'optimum ms':>11}")
    for n, a, med, mean, ipr, to, ms, cpu, oms in rows:
        print(f"{n:>4} {a:<9} {med:>12.2f} {mean:>10.2f} {ipr:>11.3f} {to:>9d} {ms:>9.2f} "
              f"{cpu:>8.2f} {oms:>11.1f}")


if __name__ == "__main__":
    main()
