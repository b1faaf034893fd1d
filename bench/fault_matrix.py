"""Every fault kind x mode with the recording on, over many worlds: how many runs pass.

    .venv/bin/python bench/fault_matrix.py [--runs 10] [--kinds crash pause ...]
        [--modes sync async] [--algorithms acalm cbaa cbba] [--load 0] [--json OUT.json]

Each (kind, mode) pair runs ``--runs`` times on 12 real robot processes, world seeds
0, 1, ..., the algorithm taking turns over ``--algorithms``; a run passes when
``orchestrator.fault_matrix.check`` finds nothing wrong (converged, conflict-free, every
task held by a live robot, the crashed robot holding nothing, the fault in the
recording read back). ``--load K`` runs K CPU hogs beside every run. Prints one row
per pair (passed / runs, median seconds to converge) and every failure with its reason.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orchestrator import fault_matrix  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--kinds", nargs="+", default=list(fault_matrix.FAULT_OF_KIND),
                    choices=list(fault_matrix.FAULT_OF_KIND))
    ap.add_argument("--modes", nargs="+", default=list(fault_matrix.MODES), choices=fault_matrix.MODES)
    ap.add_argument("--algorithms", nargs="+", default=list(fault_matrix.ALGORITHMS),
                    choices=fault_matrix.ALGORITHMS)
    ap.add_argument("--load", type=int, default=0, help="CPU-hog processes beside each run")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows, failures = [], []
    for kind in args.kinds:
        for mode in args.modes:
            passed, times = 0, []
            for seed in range(args.runs):
                alg = args.algorithms[seed % len(args.algorithms)]
                hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                        for _ in range(args.load)]
                try:
                    with tempfile.TemporaryDirectory() as tmp:
                        _, res, wrong = fault_matrix.run_case(kind, mode, alg, seed, Path(tmp) / "run")
                finally:
                    for h in hogs:
                        h.kill()
                        h.wait()
                if wrong is None:
                    passed += 1
                    times.append(res["converge_s"])
                else:
                    failures.append({"kind": kind, "mode": mode, "algorithm": alg, "seed": seed,
                                     "why": wrong})
                    print(f"  FAIL {kind} {mode} {alg} seed {seed}: {wrong}", flush=True)
            med = statistics.median(times) if times else float("nan")
            rows.append({"kind": kind, "mode": mode, "passed": passed, "runs": args.runs,
                         "median_converge_s": med})
            print(f"{kind:>9} {mode:>5}: {passed}/{args.runs} passed, median converge {med:.2f} s",
                  flush=True)
    total = sum(r["passed"] for r in rows)
    print(f"all pairs: {total}/{args.runs * len(rows)} passed; CPU hogs {args.load}")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "failures": failures}, indent=1))
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
