"""The owner-predicting bidder's two checkpoint settings, measured on dev worlds.

    .venv/bin/python bench/owner_settings.py                                  # dev10, 200 worlds
    .venv/bin/python bench/owner_settings.py --set dev5 --worlds 300 --weights 2 3 4 --anneals 4 5

``learned-owners`` takes the live task of highest ``owner_weight`` x log p(owner = me) -
Delta D / S until its settling iteration ``anneal``; both are stored in its checkpoint's
config (``swarm train-owners --owner-weight --anneal``), and neither changes the trained
network. This study runs the shipped network (or ``--checkpoint``) with each pair on the
same worlds of a dev set (never a validation set, which judges the choice) and prints mean
percent optimality over the worlds with a proven optimum, its paired difference to
``learned-reference`` (Wilcoxon), mean iterations beside CBBA's, and timeouts.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from learned_reference import world_set  # noqa: E402
from swarm.algorithms.learned import CHECKPOINT_DIR  # noqa: E402
from swarm.algorithms.learned_nets import load_npz, save_npz  # noqa: E402


def run(worlds, optima, algorithm, params=None):
    from swarm.engine import run_sync
    from swarm.metrics import percent_optimality
    pct, its, timeouts = [], [], 0
    for k, w in enumerate(worlds):
        r = run_sync(w, algorithm, params=params, max_iterations=100)
        pct.append(percent_optimality(r.cost, optima[k]["cost"]) if r.converged else np.nan)
        its.append(r.iterations)
        timeouts += not r.converged
    return np.array(pct), float(np.mean(its)), timeouts


def main(argv=None) -> int:
    from scipy.stats import wilcoxon
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", default="dev10")
    ap.add_argument("--worlds", type=int, default=200)
    ap.add_argument("--checkpoint", default=str(CHECKPOINT_DIR / "owners.npz"))
    ap.add_argument("--weights", type=float, nargs="+", default=[2.0, 3.0, 4.0, 6.0])
    ap.add_argument("--anneals", type=int, nargs="+", default=[4, 5])
    a = ap.parse_args(argv)
    worlds, optima = world_set(a.set, a.worlds)
    arch, params, config = load_npz(a.checkpoint)
    ref, _, _ = run(worlds, optima, "learned-reference")
    _, cbba_its, _ = run(worlds, optima, "cbba")
    print(f"{len(worlds)} worlds of {a.set} with a proven optimum; learned-reference {np.nanmean(ref):.2f}, "
          f"CBBA {cbba_its:.2f} iterations")
    print("| owner_weight | anneal | % opt | vs learned-reference (p) | iterations (x CBBA) | timeouts |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for anneal in a.anneals:
            for weight in a.weights:
                path = Path(tmp) / f"owners_{weight:g}_{anneal}.npz"
                save_npz(path, arch, params, dict(config, owner_weight=weight, anneal=anneal))
                pct, its, timeouts = run(worlds, optima, "learned-owners", {"checkpoint": str(path)})
                both = ~np.isnan(pct) & ~np.isnan(ref)
                diff = pct[both] - ref[both]
                p = wilcoxon(diff).pvalue if diff.any() else 1.0
                print(f"| {weight:g} | {anneal} | {np.nanmean(pct):.2f} | {diff.mean():+.2f} ({p:.1e}) | "
                      f"{its:.2f} ({its / cbba_its:.2f}) | {timeouts} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
