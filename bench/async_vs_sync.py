"""Asynchronous vs synchronous at 0 % drop, and partitions healed, in the in-process engine.

For each algorithm (15 robots; ST worlds, MT worlds for CBBA) and each timing regime it
counts the worlds where the asynchronous run ends with exactly the synchronous team
cost, and the runs that converge after a partition into halves for 2 s (10 % drop).

    .venv/bin/python bench/async_vs_sync.py --worlds 50
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm import generate, generate_mt, solve  # noqa: E402
from swarm.async_engine import AsyncConfig, run_async  # noqa: E402

REGIMES = (("ideal timing", {}, 1.0), ("links 20 +- 10 ms", {"delay_ms": 20, "jitter_ms": 10}, 1.0),
           ("clocks: 10 % activations skipped", {}, 0.9))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=50)
    ap.add_argument("--robots", type=int, default=15)
    ap.add_argument("--algorithms", nargs="+", default=["cbaa", "gcaa", "acalm", "cbba"])
    args = ap.parse_args()
    print(f"{'algorithm':<9} {'regime':<34} {'same cost':>10} {'mean cost change %':>19}")
    for a in args.algorithms:
        make = (lambda k: generate_mt(args.robots, seed=[5, k])) if a == "cbba" else \
               (lambda k: generate(args.robots, args.robots, seed=[5, k]))
        worlds = [make(k) for k in range(args.worlds)]
        sync = [solve(w, a) for w in worlds]
        for label, links, activation in REGIMES:
            same, change = 0, []
            for k, (w, s) in enumerate(zip(worlds, sync)):
                r = run_async(w, a, seed=k, links=links, config=AsyncConfig(activation=activation))
                same += r.converged and abs(r.cost - s.cost) < 1e-9
                change.append(100 * (r.cost - s.cost) / s.cost)
            print(f"{a:<9} {label:<34} {same:>5}/{args.worlds:<4} {statistics.mean(change):>19.2f}")
        healed = sum(run_async(w, a, seed=k, links={"drop": 0.1},
                               faults=[{"at": 0.2, "what": "partition", "targets": "halves",
                                        "duration": 2.0}]).converged
                     for k, w in enumerate(worlds))
        print(f"{a:<9} {'halves partition 2 s, then healed':<34} {healed:>5}/{args.worlds:<4} "
              f"{'(converged)':>19}")


if __name__ == "__main__":
    main()
