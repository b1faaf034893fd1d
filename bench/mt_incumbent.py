"""Which incumbent should the exact MT optimum start from: its own heuristic, or PyVRP's?

    .venv/bin/python bench/mt_incumbent.py                         # 20 x 80, 10 worlds, PyVRP 1 s
    .venv/bin/python bench/mt_incumbent.py --pyvrp-s 0.2 1 --worlds 10

``swarm.optimal_mt.solve_mt`` starts from an incumbent: its in-house heuristic (regret
insertion and local search, 0.2 s by default), or a ``warm_start`` when that is cheaper.
PyVRP (hybrid genetic search, a well-kept routing solver) is the obvious alternative. This
benchmark decides between them by measurement, per world:

* the incumbent's excess over the proven optimum (in-house heuristic; PyVRP after each
  ``--pyvrp-s`` budget);
* the time to a proven optimum from the in-house incumbent (``solve_mt`` as shipped) and
  from each PyVRP solution passed as ``warm_start``, PyVRP's own seconds included.

The problem given to PyVRP is the thesis' MT-SR-IA: one vehicle per robot starting at the
robot (its own depot), arcs back to any depot free (open paths), capacity L_t tasks, every
task a client of demand 1; distances scaled to integers (x 1000), costs re-evaluated on
the world. World k is the one of ``bench/mt_optimum.py`` (same seeds). PyVRP comes with
the ``bench`` extra (``make`` installs it); nothing outside ``bench/`` uses it.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm.optimal_mt import heuristic_mt, solve_mt  # noqa: E402
from swarm.world import World, generate  # noqa: E402

SCALE = 1000


def pyvrp_paths(world: World, seconds: float, seed: int = 0) -> list[tuple[int, ...]]:
    """PyVRP's best allocation of ``world`` (open paths from each robot, <= L_t tasks)."""
    from pyvrp import Model
    from pyvrp.stop import MaxRuntime

    m = Model()
    R, T = world.n_robots, world.n_tasks
    robot_locs = [m.add_location(float(x), float(y)) for x, y in world.robots]
    task_locs = [m.add_location(float(x), float(y)) for x, y in world.tasks]
    depots = [m.add_depot(loc) for loc in robot_locs]
    for loc in task_locs:
        m.add_client(loc, delivery=[1])
    for i, depot in enumerate(depots):
        m.add_vehicle_type(1, capacity=[world.max_tasks], start_depot=depot, end_depot=depot)
    rt = np.rint(world.robot_task * SCALE).astype(int)
    tt = np.rint(world.task_task * SCALE).astype(int)
    for i, a in enumerate(robot_locs):
        for b in robot_locs:
            m.add_edge(a, b, 0)
        for j, b in enumerate(task_locs):
            m.add_edge(a, b, int(rt[i, j]))
            m.add_edge(b, a, 0)                       # open paths: the way home is free
    for j, a in enumerate(task_locs):
        for k, b in enumerate(task_locs):
            if j != k:
                m.add_edge(a, b, int(tt[j, k]))
    res = m.solve(stop=MaxRuntime(seconds), seed=seed, display=False)
    paths: list[tuple[int, ...]] = [() for _ in range(R)]
    for route in res.best.routes():
        paths[route.vehicle_type()] = tuple(int(a.idx) for a in route if a.is_client())
    assert sorted(j for p in paths for j in p) == list(range(T)), "PyVRP left tasks out"
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=20)
    ap.add_argument("--tasks", type=int, default=80)
    ap.add_argument("--side", type=float, default=40.0)
    ap.add_argument("--max-tasks", type=int, default=4, help="L_t")
    ap.add_argument("--worlds", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pyvrp-s", type=float, nargs="+", default=[1.0],
                    help="PyVRP time budgets, each one's solution a warm start of its own exact solve")
    ap.add_argument("--time-limit", type=float, default=600.0, help="seconds per exact solve")
    args = ap.parse_args(argv)

    rows = []
    for k in range(args.worlds):
        w = generate(args.robots, args.tasks, side=args.side, variant="mt",
                     max_tasks=args.max_tasks, seed=np.random.default_rng([args.seed, k]))
        t = time.perf_counter()
        _, h_cost = heuristic_mt(w, time_budget=0.2)
        h_s = time.perf_counter() - t
        shipped = solve_mt(w, time_limit=args.time_limit, threads=1)
        opt = shipped.cost if shipped.status == "optimal" else float("nan")
        row = {"world": k, "opt": opt, "heur": h_cost / opt - 1, "heur_s": h_s, "shipped_s": shipped.solve_s}
        for s in args.pyvrp_s:
            t = time.perf_counter()
            paths = pyvrp_paths(w, s)
            row[f"pyvrp_{s:g}_s"] = time.perf_counter() - t
            row[f"pyvrp_{s:g}"] = w.team_cost(paths) / opt - 1
            warm = solve_mt(w, time_limit=args.time_limit, threads=1, warm_start=paths)
            assert warm.status == shipped.status and abs(warm.cost - shipped.cost) < 1e-6 * shipped.cost
            row[f"warm_{s:g}_s"] = warm.solve_s + row[f"pyvrp_{s:g}_s"]
        rows.append(row)
        print(f"world {k}: optimum {opt:9.3f} ({shipped.status}); excess: heuristic {row['heur']:6.2%}"
              + "".join(f", PyVRP {s:g} s {row[f'pyvrp_{s:g}']:6.2%}" for s in args.pyvrp_s)
              + f"; to proof: shipped {row['shipped_s']:6.2f} s"
              + "".join(f", from PyVRP {s:g} s {row[f'warm_{s:g}_s']:6.2f} s" for s in args.pyvrp_s), flush=True)

    def med(key):
        return statistics.median(r[key] for r in rows)
    print(f"\nmedians over {len(rows)} worlds ({args.robots} x {args.tasks}, L_t {args.max_tasks}):")
    print(f"  incumbent excess: in-house heuristic {med('heur'):.2%} in {med('heur_s'):.2f} s"
          + "".join(f"; PyVRP {s:g} s {med(f'pyvrp_{s:g}'):.2%}" for s in args.pyvrp_s))
    print(f"  time to a proven optimum (PyVRP's seconds included): shipped {med('shipped_s'):.2f} s"
          + "".join(f"; from PyVRP {s:g} s {med(f'warm_{s:g}_s'):.2f} s "
                    f"(x{med(f'warm_{s:g}_s') / med('shipped_s'):.2f})" for s in args.pyvrp_s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
