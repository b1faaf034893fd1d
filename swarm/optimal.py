"""The exact optimum that percent optimality is measured against, solved with PuLP.

ST-SR-IA: the assignment MILP of eq. 3.17-3.19 (min sum d_ij x_ij, each robot at most one
task, each task exactly one robot; with heterogeneous robots d_ij is the travel time and
x_ij exists only where robot i can do task j). Solved with HiGHS through PuLP when ``highspy`` is
installed, CBC otherwise, and cross-checked against SciPy's Hungarian method
(``linear_sum_assignment``), which must agree to rounding.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pulp
from scipy.optimize import linear_sum_assignment

from .milp import OptimalResult, new_variable, pulp_solver, solver_name, solver_unit
from .optimal_mt import solve_mt
from .world import World


def hungarian(world: World) -> tuple[list[tuple[int, ...]], float]:
    """The ST optimum by the Hungarian method (robots may stay idle when N_r > N_t)."""
    rows, cols = linear_sum_assignment(world.robot_task_cost)
    paths: list[tuple[int, ...]] = [() for _ in range(world.n_robots)]
    for i, j in zip(rows, cols):
        paths[int(i)] = (int(j),)
    return paths, world.team_cost(paths)


def solve_st(world: World, *, time_limit: float | None = None, cross_check: bool = True) -> OptimalResult:
    """Eq. 3.17-3.19 as a MILP in PuLP.

    The constraint matrix is totally unimodular (a bipartite assignment), so the LP
    relaxation has an integral optimal vertex: with HiGHS we solve the relaxation by
    simplex first (several times faster than its branch-and-bound set-up) and accept it
    only if every x_ij is integral to 1e-9; otherwise the binary MILP is solved.
    """
    if world.variant != "st":
        raise ValueError("solve_st needs an ST-SR-IA world")
    d = world.robot_task_cost
    R, T = d.shape
    start = time.perf_counter()
    prob = pulp.LpProblem("st_sr_ia", pulp.LpMinimize)
    can = np.isfinite(d)
    x = [[new_variable(prob, f"x_{i}_{j}", low=0, up=1, cat="Binary") if can[i, j] else None
          for j in range(T)] for i in range(R)]
    unit = solver_unit(d)
    prob += pulp.LpAffineExpression([(x[i][j], float(d[i, j]) / unit) for i in range(R) for j in range(T)
                                     if can[i, j]])
    for i in range(R):                                                     # eq. 3.18
        prob += pulp.LpConstraint(pulp.LpAffineExpression([(v, 1.0) for v in x[i] if v is not None]),
                                  pulp.LpConstraintLE, f"robot_{i}", 1.0)
    for j in range(T):                                                     # eq. 3.19
        prob += pulp.LpConstraint(pulp.LpAffineExpression([(x[i][j], 1.0) for i in range(R)
                                                           if can[i, j]]),
                                  pulp.LpConstraintEQ, f"task_{j}", 1.0)
    solver = pulp_solver(time_limit)
    relaxed = isinstance(solver, getattr(pulp, "HiGHS", ()))
    if relaxed:
        solver.mip = False

    def read():
        return np.array([[(x[i][j].value() or 0.0) if can[i, j] else 0.0 for j in range(T)]
                         for i in range(R)])

    prob.solve(solver)
    values = read()
    if relaxed and (pulp.LpStatus[prob.status] != "Optimal"
                    or np.abs(values - np.round(values)).max() > 1e-9):
        solver.mip = True
        prob.solve(solver)
        values = read()
    status = pulp.LpStatus[prob.status].lower()
    paths: list[tuple[int, ...]] = [() for _ in range(R)]
    if status == "optimal":
        for i, j in zip(*np.nonzero(values > 0.5)):
            paths[int(i)] = (int(j),)
    cost = world.team_cost(paths) if status == "optimal" else float("nan")
    result = OptimalResult(paths=paths, cost=cost, status=status, solver=solver_name(solver),
                           solve_s=time.perf_counter() - start,
                           objective=float(pulp.value(prob.objective) or float("nan")) * unit)
    if cross_check and status == "optimal":
        _, h_cost = hungarian(world)
        result.extra["hungarian_cost"] = h_cost
        if abs(h_cost - cost) > 1e-6 * max(abs(cost), abs(h_cost)):
            raise RuntimeError(f"MILP optimum {cost} disagrees with the Hungarian method {h_cost}")
    return result


def optimal(world: World, **kwargs) -> OptimalResult:
    """The exact optimum of a world (ST or MT), with ``.paths`` and ``.cost``."""
    World.expect(world)
    if world.variant == "st":
        return solve_st(world, **kwargs)
    return solve_mt(world, **kwargs)


class _CallableModule(type(sys)):
    """``swarm.optimal`` is both this module and the public function ``optimal(world)``:
    importing the submodule rebinds the package attribute to the module, so the module
    itself answers calls."""

    def __call__(self, world: World, **kwargs) -> OptimalResult:
        return optimal(world, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
