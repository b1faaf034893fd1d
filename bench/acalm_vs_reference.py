"""ACALM against the authors' own notebook, world by world (assignment and iterations).

The reference is the authors' public code (repository MARSLab-UTRGV/ACALM-Auction-Consensus,
notebook ``ACALM_Algorithm_v2.ipynb``), which this project does not ship: pass the path of
your copy. For each generated 15 x 15 world the script writes the notebook's two data
files into a scratch folder, runs the notebook's first three code cells there unchanged
(their output silenced), and compares its final X and iteration counter with
``swarm.solve(world, "acalm")``.

    .venv/bin/python bench/acalm_vs_reference.py PATH/ACALM_Algorithm_v2.ipynb --sizes 5 15 30 --worlds 200
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm import generate_st, solve  # noqa: E402


def _display_only_pandas() -> None:
    """The notebook imports pandas only to print its distance table; without pandas
    installed, a stand-in that prints nothing keeps the notebook's logic untouched."""
    try:
        import pandas  # noqa: F401
    except ImportError:
        import types

        class _Table:
            def __init__(self, *args, **kwargs):
                pass

            def round(self, *args):
                return self

        sys.modules["pandas"] = types.SimpleNamespace(DataFrame=_Table)


def reference_run(cells: list[str], world) -> tuple[list[tuple[int, ...]], int]:
    with tempfile.TemporaryDirectory() as tmp:
        os.makedirs(f"{tmp}/data")
        json.dump({f"d{i}": list(p) for i, p in enumerate(world.robots.tolist())},
                  open(f"{tmp}/data/drone_starts.json", "w"))
        json.dump({f"t{j}": list(p) for j, p in enumerate(world.tasks.tolist())},
                  open(f"{tmp}/data/task_locations.json", "w"))
        here = os.getcwd()
        scope: dict = {}
        try:
            os.chdir(tmp)
            with contextlib.redirect_stdout(io.StringIO()):
                for cell in cells:
                    exec(compile(cell, "ACALM_Algorithm_v2.ipynb", "exec"), scope)
        finally:
            os.chdir(here)
    X = scope["X"]
    return [tuple(int(j) for j in np.flatnonzero(row)) for row in X], int(scope["counter"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("notebook", help="path of the authors' ACALM_Algorithm_v2.ipynb")
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 15, 30])
    ap.add_argument("--worlds", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    nb = json.loads(Path(args.notebook).read_text())
    code = ["".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code"]
    cells = code[:3]                     # setup, losses, the ACALM loop (the rest only plots)
    _display_only_pandas()
    print(f"{'N':>4} {'worlds':>7} {'identical':>10} {'reference s':>12} {'swarm s':>9}")
    for n in args.sizes:
        same, t_ref, t_us, bad = 0, [], [], []
        for k in range(args.worlds):
            w = generate_st(n, seed=args.seed + k)
            t = time.perf_counter()
            paths, iterations = reference_run(cells, w)
            t_ref.append(time.perf_counter() - t)
            r = solve(w, "acalm")
            t_us.append(r.wall_s)
            if paths == r.paths and iterations == r.iterations:
                same += 1
            else:
                bad.append(k)
        print(f"{n:>4} {args.worlds:>7} {same:>10} {np.median(t_ref):>12.3f} {np.median(t_us):>9.4f}"
              + (f"   differing worlds: {bad[:10]}" if bad else ""))


if __name__ == "__main__":
    main()
