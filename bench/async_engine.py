"""Throughput of the in-process asynchronous engine: fault runs per minute (15 robots).

Each run is one seeded ST world with lossy, delayed links (and activation < 1). The
table gives, per algorithm and drop rate, the median wall and CPU milliseconds per run,
and the run rate they imply on this machine's cores; the last line runs a mixed batch
on every core through a process pool and reports the wall-clock rate measured.

    .venv/bin/python bench/async_engine.py --runs 100
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm import generate  # noqa: E402
from swarm.async_engine import AsyncConfig, run_async  # noqa: E402


def one(job):
    algorithm, drop, k, robots = job
    w = generate(robots, robots, seed=[11, k])
    t, c = time.perf_counter(), time.process_time()
    r = run_async(w, algorithm, seed=k, links={"drop": drop, "delay_ms": 20, "jitter_ms": 10},
                  config=AsyncConfig(activation=0.9))
    return algorithm, drop, time.perf_counter() - t, time.process_time() - c, r.converged


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--robots", type=int, default=15)
    ap.add_argument("--drops", type=float, nargs="+", default=[0.0, 0.3, 0.5])
    ap.add_argument("--algorithms", nargs="+", default=["cbaa", "gcaa", "acalm"])
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    jobs = [(a, d, k, args.robots) for a in args.algorithms for d in args.drops for k in range(args.runs)]
    rows = {}
    for job in jobs:
        a, d, wall, cpu, ok = one(job)
        rows.setdefault((a, d), []).append((wall, cpu, ok))
    print(f"in-process asynchronous engine, {args.robots} robots, {args.runs} runs per cell, "
          f"{cores} cores, load {os.getloadavg()[0]:.1f}")
    print(f"{'algorithm':<9} {'drop':>5} {'conv %':>7} {'wall ms':>8} {'CPU ms':>7} {'runs/min (cores x CPU)':>23}")
    for (a, d), rs in rows.items():
        cpu = statistics.median(r[1] for r in rs)
        print(f"{a:<9} {d:>5.2f} {100 * sum(r[2] for r in rs) / len(rs):>7.1f} "
              f"{1e3 * statistics.median(r[0] for r in rs):>8.1f} {1e3 * cpu:>7.1f} {cores * 60 / cpu:>23.0f}")
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=cores) as pool:
        done = list(pool.map(one, jobs, chunksize=16))
    elapsed = time.perf_counter() - start
    print(f"pool of {cores}: {len(done)} mixed runs in {elapsed:.1f} s = {60 * len(done) / elapsed:.0f} runs/min "
          f"(load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
