"""Dynamic runs: tasks that arrive one at a time, against two references (swarm.arrivals).

ST: N_r = 30 robots, 20 tasks at the start and 10 more (the same uniform 15 x 15 draw)
arriving one at a time, ``--gap`` iterations apart (long enough for the team to settle
in between, so each arrival is measured on its own). MT: 10 robots on a thesis MT world,
its last 10 tasks arriving the same way. Per algorithm:

* percent optimality against the offline optimum (the MILP of the final task set, known
  from the start: the clairvoyant bound), and the same algorithm's static run given every
  task at the start (its median against the same bound, and the paired gap);
* iterations to re-converge after each arrival, and their ratio to the iterations of a
  static run of the same size (the world as it stands after that arrival);
* churn: earlier tasks whose owner changed because of an arrival.

    .venv/bin/python bench/dynamic.py --runs 500
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tqdm import tqdm  # noqa: E402

from swarm import generate_mt, generate_st, optimal, percent_optimality, solve  # noqa: E402

CASES = {"st": ("acalm", "cbaa", "gcaa"), "mt": ("cbba",)}


def case_world(variant: str, seed):
    if variant == "st":
        return generate_st(30, seed=seed), 10
    return generate_mt(10, seed=seed), 10


def one_run(variant: str, alg: str, world, arriving: int, gap: int) -> dict:
    first = world.n_tasks - arriving
    start = world.subset(tasks=range(first))
    schedule = [{"at": 1 + gap * (k + 1), "tasks": [world.tasks[first + k].tolist()]}
                for k in range(arriving)]
    best = optimal(world).cost
    dyn = solve(start, alg, arrivals=schedule, max_iterations=gap * (arriving + 2))
    static = solve(world, alg)
    ratios = []
    for k, entry in enumerate(dyn.extra["arrivals"]):
        same_size = solve(world.subset(tasks=range(first + k + 1)), alg)
        if "reconverge_iterations" in entry:
            ratios.append(entry["reconverge_iterations"] / max(1, same_size.iterations))
    ok = dyn.converged and not world.check_paths(dyn.paths)
    return {"ok": ok, "dyn": percent_optimality(dyn.cost, best) if ok else None,
            "static": percent_optimality(static.cost, best) if static.converged else None,
            "reconv": [e.get("reconverge_iterations") for e in dyn.extra["arrivals"]],
            "ratios": ratios, "churn": [e.get("churn", 0) for e in dyn.extra["arrivals"]]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=500)
    ap.add_argument("--gap", type=int, default=200, help="iterations between arrivals")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", nargs="+", default=["st", "mt"], choices=sorted(CASES))
    args = ap.parse_args()
    print(f"dynamic runs: {args.runs} per algorithm, 10 tasks arriving one at a time, "
          f"{args.gap} iterations apart (seed {args.seed})")
    print(f"{'variant':7} {'algorithm':10} {'dyn median %':>12} {'static median %':>15} "
          f"{'paired gap':>10} {'incomplete':>10} {'reconv it':>9} {'x static':>8} "
          f"{'<= 2x':>6} {'churn':>6}")
    for variant in args.variants:
        worlds = [case_world(variant, [args.seed, k]) for k in range(args.runs)]
        for alg in CASES[variant]:
            runs = [one_run(variant, alg, w, n, args.gap)
                    for w, n in tqdm(worlds, desc=f"{variant} {alg}", file=sys.stderr, leave=False)]
            dyn = [r["dyn"] for r in runs if r["dyn"] is not None]
            static = [r["static"] for r in runs if r["static"] is not None]
            gaps = [r["static"] - r["dyn"] for r in runs if r["dyn"] is not None and r["static"] is not None]
            reconv = [x for r in runs for x in r["reconv"] if x is not None]
            ratios = [x for r in runs for x in r["ratios"]]
            churn = [x for r in runs for x in r["churn"]]
            print(f"{variant:7} {alg:10} {statistics.median(dyn):12.2f} {statistics.median(static):15.2f} "
                  f"{statistics.median(gaps):10.2f} {sum(not r['ok'] for r in runs):10d} "
                  f"{statistics.mean(reconv):9.1f} {statistics.mean(ratios):8.2f} "
                  f"{100 * sum(x <= 2 for x in ratios) / len(ratios):5.1f}% {statistics.mean(churn):6.2f}")


if __name__ == "__main__":
    main()
