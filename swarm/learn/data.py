"""World sets for training and validation, with the MILP optimum cached on disk.

A *set* is a name, a robot count and a seed: world k of set (n_robots, seed) is
``generate_mt(n_robots, np.random.default_rng([seed, n_robots, k]))`` (thesis 5.6.1: 2-4
tasks per robot, sides 25-55, L_t = 4, complete graph). Training and validation sets use
different seeds, so they never share a world.

The optimum (``swarm.optimal``, the MT MILP) of world k is stored as one JSON line in
``<cache>/<set>.jsonl``: ``{"k", "sha256", "cost", "status", "paths", "solve_s", "lower_bound", "gap"}`` (the
solver's proven lower bound: equal to ``cost`` when the status is "optimal", below it when
a time limit stopped the search; older records may lack it). A line
is used only when its hash matches the world (``sha256`` of the world JSON), so a
changed generator never reuses a stale optimum. The file is appended to as worlds are
solved, so an interrupted precompute resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..files import write_atomic

#: Seeds of the shipped sets (train and validation never overlap).
TRAIN_SEED = 1000
VALID_SEED = 2000
DEV_SEED = 3000
DEFAULT_CACHE = Path("runs") / "learn_cache"


@dataclass(frozen=True)
class WorldSet:
    name: str
    n_robots: int
    seed: int
    count: int

    def world(self, k: int):
        from ..world import generate_mt
        return generate_mt(self.n_robots, np.random.default_rng([self.seed, self.n_robots, k]))

    def worlds(self, count: int | None = None):
        return [self.world(k) for k in range(self.count if count is None else count)]


def train_set(count: int = 1000, n_robots: int = 5) -> WorldSet:
    return WorldSet(f"train{n_robots}", n_robots, TRAIN_SEED, count)


def dev_set(count: int = 100, n_robots: int = 5) -> WorldSet:
    """Worlds for periodic evaluation and checkpoint choice during training (not validation)."""
    return WorldSet(f"dev{n_robots}", n_robots, DEV_SEED, count)


def valid_set(n_robots: int, count: int = 500) -> WorldSet:
    return WorldSet(f"valid{n_robots}", n_robots, VALID_SEED, count)


def world_sha(world) -> str:
    return hashlib.sha256(world.to_json().encode()).hexdigest()


def load_optima(ws: WorldSet, cache: str | Path = DEFAULT_CACHE) -> dict[int, dict]:
    """k -> cached optimum record, for the records whose hash matches world k."""
    path = Path(cache) / f"{ws.name}.jsonl"
    out: dict[int, dict] = {}
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue    # a torn last line of an interrupted run
        k = int(rec["k"])
        if k < ws.count and rec["sha256"] == world_sha(ws.world(k)):
            out[k] = rec
    return out


def _lower_bound(res) -> float:
    """The proven lower bound on the optimal cost (the cost itself once proven optimal)."""
    if res.status == "optimal":
        return float(res.cost)
    lb = res.extra.get("lower_bound")
    return float(lb) if lb is not None and math.isfinite(float(lb)) else float("nan")


def _record(k: int, sha: str, res, solve_s: float, time_limit: float | None) -> dict:
    """The cache line of world k's optimum (the module doc lists the fields)."""
    return {"k": k, "sha256": sha, "cost": float(res.cost), "status": res.status,
            "paths": [list(map(int, p)) for p in res.paths], "solve_s": round(solve_s, 3),
            "time_limit": time_limit, "lower_bound": _lower_bound(res), "gap": float(res.gap)}


def _solve(ws: WorldSet, k: int, time_limit: float | None) -> dict:
    """World k's cache line, solved here (the unit of work of ``precompute``)."""
    from .. import optimal
    w = ws.world(k)
    t = time.perf_counter()
    res = optimal(w, **({} if time_limit is None else {"time_limit": time_limit}))
    return _record(k, world_sha(w), res, time.perf_counter() - t, time_limit)


def precompute(ws: WorldSet, cache: str | Path = DEFAULT_CACHE, count: int | None = None,
               time_limit: float | None = None, progress: bool = True, *,
               executor: str = "local", address: str | None = None,
               workers: int | None = None) -> dict[int, dict]:
    """Solve and cache the optimum of worlds 0..count-1 of ``ws`` (those not cached yet),
    on ``executor`` (``swarm.executors``; the local pool by default). Only this process
    writes the cache, one line per world as it is solved."""
    from ..executors import completed
    count = ws.count if count is None else min(count, ws.count)
    have = load_optima(ws, cache)
    todo = [k for k in range(count) if k not in have]
    path = Path(cache) / f"{ws.name}.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    if not todo:
        return have
    from tqdm import tqdm
    bar = tqdm(total=len(todo), desc=f"optimum {ws.name}", file=sys.stderr, disable=not progress)
    with open(path, "a") as fh:
        def keep(rec: dict) -> None:
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            have[rec["k"]] = rec
            bar.update(1)
        try:
            for rec in completed(_solve, [(ws, k, time_limit) for k in todo], executor=executor,
                                 workers=workers, address=address):
                keep(rec)
        finally:
            bar.close()
    return have


def recheck(ws: WorldSet, cache: str | Path = DEFAULT_CACHE, count: int | None = None,
            time_limit: float | None = None, progress: bool = True) -> list[dict]:
    """Re-solve the cached optima of worlds 0..count-1 with the current solver, warm-started
    from the cached paths, and rewrite the cache with every record that improved (a lower
    cost, or a proof where there was none). Returns the changes. It repairs records that claim
    "optimal" for a worse allocation (HiGHS's start solution handed back; see optimal_mt)."""
    from .. import optimal
    have = load_optima(ws, cache)
    keys = sorted(k for k in have if count is None or k < count)
    changes = []
    bar = None
    if progress and keys:
        from tqdm import tqdm
        bar = tqdm(total=len(keys), desc=f"recheck {ws.name}", file=sys.stderr)
    for k in keys:
        old = have[k]
        w = ws.world(k)
        t = time.perf_counter()
        res = optimal(w, warm_start=[tuple(p) for p in old["paths"]],
                      **({} if time_limit is None else {"time_limit": time_limit}))
        better = res.cost < old["cost"] - 1e-9 * max(1.0, abs(old["cost"]))
        if better or (res.status == "optimal" and old["status"] != "optimal"):
            rec = _record(k, old["sha256"], res, time.perf_counter() - t, time_limit)
            changes.append({"k": k, "old_cost": old["cost"], "old_status": old["status"],
                            "cost": rec["cost"], "status": rec["status"]})
            have[k] = rec
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    if changes:
        write_atomic(Path(cache) / f"{ws.name}.jsonl",
                     "".join(json.dumps(have[k]) + "\n" for k in sorted(have)))
    return changes


def main(argv=None) -> int:
    """python -m swarm.learn.data: precompute the shipped train/validation optima."""
    import argparse
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--cache", default=str(DEFAULT_CACHE))
    ap.add_argument("--train", type=int, default=1000)
    ap.add_argument("--valid", nargs="*", default=["5:500", "10:300", "15:150:30", "20:80:30"],
                    help="N:count[:time_limit_s] per validation size")
    ap.add_argument("--recheck", nargs="*", default=None, metavar="SET[:count[:time_limit_s]]",
                    help="re-solve cached optima (e.g. valid15:500:60, train5) and keep improvements; "
                         "nothing else is computed")
    a = ap.parse_args(argv)
    if a.recheck is not None:
        sets = {"train": lambda n, c: train_set(c or 1000, n), "dev": lambda n, c: dev_set(c or 100, n),
                "valid": lambda n, c: valid_set(n, max(c or 500, 500))}
        for spec in a.recheck:
            parts = spec.split(":")
            kind = parts[0].rstrip("0123456789")
            if kind not in sets or kind == parts[0]:
                ap.error(f"--recheck {spec}: expected train<N>, dev<N> or valid<N>")
            n = int(parts[0][len(kind):])
            c = int(parts[1]) if len(parts) > 1 else None
            tl = float(parts[2]) if len(parts) > 2 else None
            for ch in recheck(sets[kind](n, c), a.cache, count=c, time_limit=tl):
                print(f"{spec}: world {ch['k']}: {ch['old_cost']:.6f} ({ch['old_status']}) -> "
                      f"{ch['cost']:.6f} ({ch['status']})")
        return 0
    precompute(train_set(a.train), a.cache)
    for spec in a.valid:
        parts = spec.split(":")
        n, c = int(parts[0]), int(parts[1])
        tl = float(parts[2]) if len(parts) > 2 else None
        precompute(valid_set(n, max(c, 500)), a.cache, count=c, time_limit=tl)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
