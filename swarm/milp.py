"""What the ST and MT optima share: the result record and the MILP solver (PuLP, HiGHS).

HiGHS through PuLP when ``highspy`` is installed, CBC otherwise. ``swarm.optimal`` (ST and
the dispatch) and ``swarm.optimal_mt`` both build on this module.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field

import numpy as np
import pulp

#: the longest robot-task cost a world is solved at as given: the solvers' tolerances are
#: absolute, so a world of tiny (or huge) distances is solved in units of its longest cost
#: instead (``solver_unit``), and what it reports is given back in the world's units
SOLVER_SCALE = (1e-2, 1e7)


def solver_unit(cost: np.ndarray) -> float:
    """The unit a robot-task cost matrix is solved in: 1, or its longest finite cost
    when that lies outside ``SOLVER_SCALE``."""
    finite = cost[np.isfinite(cost)]
    longest = float(finite.max()) if finite.size else 0.0
    lo, hi = SOLVER_SCALE
    return longest if (0.0 < longest < lo or longest > hi) else 1.0


@dataclass
class OptimalResult:
    """An optimum: the API's fields (paths, cost) plus how it was obtained."""

    paths: list[tuple[int, ...]]
    cost: float
    status: str             # "optimal", or "time_limit" / "infeasible" / ... (never hidden)
    solver: str
    solve_s: float
    gap: float = 0.0
    objective: float = float("nan")
    extra: dict = field(default_factory=dict)

    @property
    def optimal(self) -> bool:
        return self.status == "optimal"

    def to_dict(self) -> dict:
        out = {"paths": [list(p) for p in self.paths], "cost": self.cost, "status": self.status,
               "solver": self.solver, "solve_s": self.solve_s, "gap": self.gap,
               "objective": self.objective}
        out.update(self.extra)
        return out


_banner_silenced = False


def _silence_highs_banner() -> None:
    """highspy prints a banner on stdout the first time a solver is built in a process;
    build that first one with stdout pointed at /dev/null so ``--json`` output stays JSON."""
    global _banner_silenced
    if _banner_silenced:
        return
    _banner_silenced = True
    try:
        import highspy
    except ImportError:
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def pulp_solver(time_limit: float | None = None, threads: int | None = None):
    """HiGHS through PuLP when available (fast), CBC otherwise."""
    _silence_highs_banner()
    try:
        solver = pulp.HiGHS(msg=False, timeLimit=time_limit, threads=threads)
        if solver.available():
            return solver
    except (AttributeError, pulp.PulpSolverError):
        pass
    return pulp.PULP_CBC_CMD(msg=False, timeLimit=time_limit, threads=threads)


def solver_name(solver) -> str:
    return "highs" if isinstance(solver, getattr(pulp, "HiGHS", ())) else "cbc"


def new_variable(prob: pulp.LpProblem, name: str, *, low=None, up=None, cat: str = "Continuous"):
    """A variable attached to ``prob`` (PuLP >= 3.3 API; the older constructor otherwise)."""
    add = getattr(prob, "add_variable", None)
    if add is not None:
        return add(name, low, up, cat=cat)
    return pulp.LpVariable(name, low, up, cat=cat)


def highs_outcome(h, out: dict) -> bool:
    """What a HiGHS MIP run ended with (``h``: a ``highspy.Highs`` after ``run``), into
    ``out``: ``highs_status``, ``nodes``, ``proven``, ``lb`` (its dual bound, when finite).
    Returns whether it holds a primal solution to read back."""
    import math

    import highspy
    ms = h.getModelStatus()
    info = h.getInfo()
    out["highs_status"] = h.modelStatusToString(ms)
    out["nodes"] = int(getattr(info, "mip_node_count", -1))
    out["proven"] = ms == highspy.HighsModelStatus.kOptimal
    db = getattr(info, "mip_dual_bound", None)
    if db is not None and math.isfinite(db):
        out["lb"] = float(db)
    return info.primal_solution_status >= 2 and ms != highspy.HighsModelStatus.kInfeasible
