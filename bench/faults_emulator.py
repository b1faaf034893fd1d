"""The emulator under faults: real robot processes, asynchronous mode, lossy links.

    .venv/bin/python bench/faults_emulator.py [--runs 10] [--drops 0.3 0.5] [--robots 15]
        [--algorithms cbaa gcaa acalm cbba] [--period-ms 50] [--json OUT.json]

Three parts (each can be skipped):

1. drop sweep: for every algorithm and drop rate, ``--runs`` runs (world seed = run
   index; ST worlds N_r = N_t for cbaa/gcaa/acalm, the thesis' MT worlds for cbba) in
   asynchronous mode with that drop probability on every directed link;
2. partition: the same robots split in halves at 0.3 s for 2 s, then healed (drop
   ``--partition-drop``), one run per algorithm and seed in ``--partition-runs``;
3. crash: an MT world of ``--crash-robots`` robots (2 tasks each, L_t = 4 so the
   survivors have room), CBBA, one robot SIGKILLed at 0.5 s.

A run counts as converged when the orchestrator saw every live robot settled and the
union of their paths conflict-free and complete (every task held by a live robot), and
the paths the robots held when they exited are the declared ones. The
table gives: runs, converged, median time to converge (start signal -> declared),
median time after the last fault, messages sent per robot (median), the measured loss
fraction, and percent optimality (against the optimum over the live robots) with
``--optimal``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orchestrator.runner import Emulation, EmulationSpec  # noqa: E402
from swarm import algorithms, generate, generate_mt  # noqa: E402


class _Emu(Emulation):
    want_optimal = False

    def results(self, compare: bool = True) -> dict:
        return super().results(compare=compare and self.want_optimal)


def world_for(alg: str, n: int, seed: int, *, mt_tasks=None):
    if "mt" in algorithms.get(alg).variants:
        if mt_tasks:
            return generate_mt(n, seed=seed, tasks_per_robot=mt_tasks, max_tasks=4)
        return generate_mt(n, seed=seed)
    return generate(n, n, seed=seed)


def one_run(world, alg, folder: Path, *, drop: float, faults=(), period_ms: float, timeout: float,
            optimal: bool, seed: int) -> dict:
    spec = EmulationSpec(name=f"bench-{alg}", algorithm=alg, mode="async", seed=seed, out_dir=folder,
                   record=False, progress=False, timeout_s=timeout, max_iterations=10**9,
                   links={"drop": drop} if drop > 0 else {}, faults=list(faults),
                   period_s=period_ms / 1000.0)
    emu = _Emu(world, spec)
    emu.want_optimal = optimal
    t = time.monotonic()
    res = emu.execute()
    res["bench_wall_s"] = time.monotonic() - t
    return res


def ok(res: dict) -> bool:
    return bool(res["converged"] and res["conflict_free"] and res["all_tasks_owned_by_live"]
                and res.get("stable_after_convergence") is not False)


def row(label: str, alg: str, drop, runs: list[dict]) -> dict:
    conv = [r for r in runs if ok(r)]
    med = lambda xs: statistics.median(xs) if xs else float("nan")
    lost = [r["total_messages_lost"] / r["total_messages_link_in"] for r in runs if r["total_messages_link_in"]]
    pct = [r["percent_optimality_live"] for r in conv if r.get("percent_optimality_live") is not None]
    return {"case": label, "algorithm": alg, "drop": drop, "runs": len(runs), "converged": len(conv),
            "median_converge_s": med([r["converge_s"] for r in conv]),
            "median_after_last_fault_s": med([r["time_to_converge_after_last_fault_s"] for r in conv
                                              if r["time_to_converge_after_last_fault_s"] is not None]),
            "messages_per_robot": med([r["total_messages_sent"] / r["n_robots"] for r in runs]),
            "loss_fraction": med(lost),
            "median_percent_optimality_live": med(pct) if pct else None,
            "n_robots": runs[0]["n_robots"] if runs else None,
            "n_tasks_median": med([r["n_tasks"] for r in runs]),
            "failures": [f"{r['run']}: {r['status']} {r['reason']}" for r in runs if not ok(r)]}


def print_table(rows: list[dict]) -> None:
    head = (f"{'case':<10} {'algorithm':<9} {'drop':>5} {'N_r':>4} {'runs':>5} {'conv':>5} "
            f"{'med conv s':>10} {'after fault s':>13} {'msgs/robot':>10} {'loss':>6} {'% opt':>7}")
    print(head)
    print("-" * len(head))
    for r in rows:
        pct = r["median_percent_optimality_live"]
        print(f"{r['case']:<10} {r['algorithm']:<9} {r['drop']:>5.2f} {r['n_robots'] or 0:>4} {r['runs']:>5} "
              f"{r['converged']:>5} {r['median_converge_s']:>10.2f} {r['median_after_last_fault_s']:>13.2f} "
              f"{r['messages_per_robot']:>10.0f} {r['loss_fraction']:>6.3f} "
              f"{'-' if pct is None else f'{pct:.1f}':>7}")
        for f in r["failures"]:
            print(f"    not converged: {f}")
    sys.stdout.flush()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--drops", type=float, nargs="+", default=[0.3, 0.5])
    p.add_argument("--robots", type=int, default=15)
    p.add_argument("--algorithms", nargs="+", default=["cbaa", "gcaa", "acalm", "cbba"])
    p.add_argument("--period-ms", type=float, default=50.0)
    p.add_argument("--timeout", type=float, default=60.0, help="per-run timeout_s")
    p.add_argument("--optimal", action="store_true", help="also compute percent optimality")
    p.add_argument("--partition-runs", type=int, default=2, help="0 skips the partition case")
    p.add_argument("--partition-drop", type=float, default=0.1)
    p.add_argument("--crash-runs", type=int, default=3, help="0 skips the crash case")
    p.add_argument("--crash-robots", type=int, default=10)
    p.add_argument("--skip-sweep", action="store_true")
    p.add_argument("--json", default=None, help="write every row (and run summaries) here")
    args = p.parse_args(argv)

    rows: list[dict] = []
    tmp = Path(tempfile.mkdtemp(prefix="faults-bench-"))
    t0 = time.monotonic()
    if not args.skip_sweep:
        for alg in args.algorithms:
            for drop in args.drops:
                runs = []
                for seed in range(args.runs):
                    w = world_for(alg, args.robots, seed)
                    runs.append(one_run(w, alg, tmp / f"{alg}-{drop}-{seed}", drop=drop,
                                        period_ms=args.period_ms, timeout=args.timeout,
                                        optimal=args.optimal, seed=seed))
                rows.append(row("drop", alg, drop, runs))
                print_table(rows[-1:]) if len(rows) > 1 else print_table(rows)
    if args.partition_runs:
        faults = [{"at": 0.3, "what": "partition", "targets": "halves", "duration": 2.0}]
        for alg in args.algorithms:
            runs = [one_run(world_for(alg, args.robots, 100 + s), alg, tmp / f"part-{alg}-{s}",
                            drop=args.partition_drop, faults=faults, period_ms=args.period_ms,
                            timeout=args.timeout, optimal=args.optimal, seed=100 + s)
                    for s in range(args.partition_runs)]
            rows.append(row("partition", alg, args.partition_drop, runs))
            print_table(rows[-1:])
    if args.crash_runs:
        runs = []
        for s in range(args.crash_runs):
            w = world_for("cbba", args.crash_robots, 200 + s, mt_tasks=2)
            faults = [{"at": 0.5, "what": "crash", "targets": [s % args.crash_robots]}]
            runs.append(one_run(w, "cbba", tmp / f"crash-{s}", drop=args.partition_drop, faults=faults,
                                period_ms=args.period_ms, timeout=args.timeout, optimal=True,
                                seed=200 + s))
        rows.append(row("crash", "cbba", args.partition_drop, runs))
        print_table(rows[-1:])
    print()
    print(f"all cases ({time.monotonic() - t0:.0f} s wall, run folders under {tmp}):")
    print_table(rows)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=float) + "\n")
    return 0 if all(r["converged"] == r["runs"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
