"""swarm: decentralized multi-robot task allocation by auction-consensus.

The pure core: worlds, communication graphs, the algorithms behind one per-robot
protocol, the in-process engine and the exact optimum. No Zenoh, no Rerun here.

    from swarm import World, solve, optimal

Names are imported lazily, so that a robot process that needs only the algorithms
does not pay for PuLP and SciPy at start-up.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "World": "swarm.world", "generate": "swarm.world", "generate_st": "swarm.world",
    "generate_mt": "swarm.world", "Result": "swarm.engine", "run_sync": "swarm.engine",
    "OptimalResult": "swarm.milp", "percent_optimality": "swarm.metrics",
}


def __getattr__(name):
    if name == "optimal":   # the module is callable: optimal(world)
        return importlib.import_module("swarm.optimal")
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'swarm' has no attribute {name!r}")


def solve(world, algorithm: str = "acalm", seed: int = 0, max_iterations: int | None = None,
          **kwargs):
    """Run ``algorithm`` on ``world`` in the in-process engine (ideal synchronous links).

    ``seed`` feeds algorithms that draw random numbers (none of the classical ones do);
    results are deterministic for a given world, algorithm and seed.
    """
    from .engine import run_sync
    params = dict(kwargs.pop("params", None) or {})
    params.setdefault("seed", int(seed))
    return run_sync(world, algorithm, max_iterations=max_iterations, params=params, **kwargs)


__all__ = ["World", "Result", "OptimalResult", "solve", "optimal", "generate", "generate_st",
           "generate_mt", "percent_optimality", "run_sync"]
