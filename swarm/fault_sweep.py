"""``swarm faults``: fault-injection experiments on the asynchronous engine.

For every algorithm and every drop rate (and optionally a link delay and one crash), it
runs ``--runs`` seeded worlds and reports the convergence rate (converged = settled,
conflict-free, every task held by a live robot), simulated time to converge, messages
sent per robot, false convergence detections and percent optimality against the
optimum of the live robots. Prints a table, writes ``faults.csv`` and a plot.

    swarm faults --robots 15 --runs 50 --drops 0 0.1 0.2 0.3 0.4 0.5 0.6
    swarm faults --crash --variant mt --algorithms cbba
"""

from __future__ import annotations

import csv
import os
import statistics
import sys
import time
from pathlib import Path

from . import algorithms, limits
from .metrics import percent_optimality
from .options import count, number, one_of, probability, seconds, seed
from .processes import worker_pool

FIELDS = ("algorithm", "drop", "delay_ms", "crash", "run", "seed", "converged", "time_s",
          "iterations", "messages_per_robot", "false_settles", "cost", "optimal_cost",
          "percent_optimality", "wall_s")


def _world(variant: str, robots: int, seed, crash: bool = False):
    from .world import generate, generate_mt
    if variant == "mt":
        # With a crash the survivors must still cover every task: 2-3 tasks per robot
        # (at most 3 N_r <= L_t (N_r - 1) for N_r >= 4 and L_t = 4).
        return generate_mt(robots, seed=seed, tasks_per_robot=(2, 3) if crash else (2, 4))
    # ST with a crash needs spare capacity: one more robot than tasks.
    return generate(robots, robots, seed=seed)


def one_run(job: dict) -> dict:
    """One fault experiment (a unit of work for the worker pool)."""
    from . import optimal
    from .async_engine import AsyncConfig, run_async
    world = _world(job["variant"], job["robots"], [job["seed"], job["run"]], job["crash"])
    faults = []
    if job["crash"]:
        if world.variant == "st":
            world = world.subset(tasks=range(world.n_tasks - 1), comm=world.comm)
        faults = [{"at": 0.2, "what": "crash", "targets": [job["run"] % world.n_robots]}]
    links = {"drop": job["drop"], "delay_ms": job["delay_ms"], "jitter_ms": job["delay_ms"] / 2}
    r = run_async(world, job["algorithm"], seed=job["seed"] * 1000 + job["run"], links=links,
                  faults=faults, config=AsyncConfig(activation=job["activation"],
                                                    max_time_s=job["max_time_s"]))
    live = world.subset(robots=r.live, meta={})
    best = optimal(live).cost if r.converged else float("nan")
    return {"algorithm": job["algorithm"], "drop": job["drop"], "delay_ms": job["delay_ms"],
            "crash": job["crash"], "run": job["run"], "seed": job["seed"],
            "converged": r.converged, "time_s": r.time_to_converge_s if faults else r.time_s,
            "iterations": r.iterations, "messages_per_robot": r.messages_sent / world.n_robots,
            "false_settles": r.false_settles, "cost": r.cost, "optimal_cost": best,
            "percent_optimality": percent_optimality(r.cost, best) if r.converged else float("nan"),
            "wall_s": r.wall_s}


def summarise(rows: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["algorithm"], row["drop"], row["delay_ms"], row["crash"]), []).append(row)
    out = []
    for (alg, drop, delay, crash), g in sorted(groups.items()):
        ok = [r for r in g if r["converged"]]
        med = lambda xs: statistics.median(xs) if xs else float("nan")  # noqa: E731
        out.append({"algorithm": alg, "drop": drop, "delay_ms": delay, "crash": crash,
                    "runs": len(g), "converged_pct": 100.0 * len(ok) / len(g),
                    "time_s_median": med([r["time_s"] for r in ok]),
                    "messages_per_robot": med([r["messages_per_robot"] for r in g]),
                    "false_settles": sum(r["false_settles"] for r in g),
                    "pct_opt_median": med([r["percent_optimality"] for r in ok]),
                    "wall_ms_median": 1e3 * med([r["wall_s"] for r in g])})
    return out


def plot(summary: list[dict], path: Path, title: str = "") -> None:
    """One panel per measure against the drop rate; each algorithm its own marker and
    dashes, so lines that coincide (e.g. two algorithms that both always converge) stay
    visible on top of each other."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 4, figsize=(16, 4.2))
    panels = (("converged_pct", "converged (%)"), ("time_s_median", "time to converge (s, median)"),
              ("messages_per_robot", "messages per robot (median)"),
              ("pct_opt_median", "percent optimality (median)"))
    styles = [("o", "-", 9), ("s", "--", 7), ("^", ":", 5), ("D", "-.", 4), ("v", "-", 3)]
    for n, alg in enumerate(sorted({s["algorithm"] for s in summary})):
        marker, dash, size = styles[n % len(styles)]
        rows = sorted((s for s in summary if s["algorithm"] == alg), key=lambda s: s["drop"])
        for ax, (key, label) in zip(axes, panels):
            ax.plot([s["drop"] for s in rows], [s[key] for s in rows], marker=marker, linestyle=dash,
                    markersize=size, label=alg.upper(), alpha=0.85)
            ax.set_xlabel("drop probability")
            ax.set_title(label, fontsize=10)
            ax.grid(alpha=0.3)
    axes[0].set_ylim(0, 105)        # a percentage: the whole scale, not 96 to 104
    axes[0].legend(title="lines may coincide", fontsize=8, title_fontsize=8)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cmd_faults(args) -> int:
    from tqdm import tqdm
    limits.check_team(args.robots, args.variant, "--robots")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [{"algorithm": a, "drop": d, "delay_ms": args.delay_ms, "crash": args.crash,
             "run": k, "seed": args.seed, "variant": args.variant, "robots": args.robots,
             "activation": args.activation, "max_time_s": args.max_time_s}
            for a in args.algorithms for d in args.drops for k in range(args.runs)]
    start = time.perf_counter()
    rows = []
    workers = args.workers or os.cpu_count() or 1
    with worker_pool(workers) as pool, \
            open(out / "faults.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=FIELDS)
        writer.writeheader()
        for row in tqdm(pool.map(one_run, jobs, chunksize=8), total=len(jobs), desc="fault runs",
                        file=sys.stderr):
            rows.append(row)
            writer.writerow(row)
            fh.flush()
    elapsed = time.perf_counter() - start
    summary = summarise(rows)
    plot(summary, out / "faults.png", f"Fault injection on the asynchronous engine: {args.variant.upper()} "
         f"worlds, {args.robots} robots, {args.runs} runs per point, link delay {args.delay_ms:g} ms"
         + (", one robot crashes at 0.2 s" if args.crash else ""))
    print(f"\n{len(rows)} fault runs in {elapsed:.1f} s ({60 * len(rows) / elapsed:.0f} runs/min, "
          f"{workers} workers); {args.variant.upper()} worlds, {args.robots} robots, "
          f"delay {args.delay_ms} ms, crash {'yes' if args.crash else 'no'}")
    print(f"{'algorithm':<8} {'drop':>5} {'runs':>5} {'conv %':>7} {'t conv s':>9} {'msgs/robot':>11} "
          f"{'false settles':>13} {'%opt med':>9}")
    for s in summary:
        print(f"{s['algorithm']:<8} {s['drop']:>5.2f} {s['runs']:>5d} {s['converged_pct']:>7.1f} "
              f"{s['time_s_median']:>9.2f} {s['messages_per_robot']:>11.1f} {s['false_settles']:>13d} "
              f"{s['pct_opt_median']:>9.2f}")
    print(f"\nwrote {out / 'faults.csv'} and {out / 'faults.png'}")
    return 0 if all(s["converged_pct"] == 100.0 for s in summary) else 1


def register(sub) -> None:
    p = sub.add_parser("faults", help="fault-injection experiments on the asynchronous engine")
    p.add_argument("--algorithms", nargs="+", default=["cbaa", "gcaa", "acalm"],
                   type=one_of(algorithms.names, "algorithm"), help="algorithms to compare (default cbaa gcaa acalm)")
    p.add_argument("--variant", choices=("st", "mt"), default="st", help="world kind (default st)")
    p.add_argument("--robots", type=count(2), default=15, help="robots (and tasks) per world (default 15)")
    p.add_argument("--runs", type=count(1), default=50, help="seeded worlds per algorithm and drop rate")
    p.add_argument("--drops", type=probability, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
                   help="message drop probabilities (default 0 to 0.6)")
    p.add_argument("--delay-ms", type=number(0.0), default=20.0, help="mean link delay (jitter = half)")
    p.add_argument("--crash", action="store_true", help="crash one robot at t = 0.2 s in every run")
    p.add_argument("--activation", type=number(0.0, 1.0, above=True), default=0.9,
                   help="per-tick activation probability (default 0.9)")
    p.add_argument("--max-time-s", type=seconds, default=120.0, help="emulated seconds before a run times out")
    p.add_argument("--seed", type=seed, default=0, help="first world seed (default 0)")
    p.add_argument("--workers", type=count(1), default=None, help="processes (default: CPU count)")
    p.add_argument("--out", default="runs/faults", help="output folder (default runs/faults)")
    p.set_defaults(func=cmd_faults)
