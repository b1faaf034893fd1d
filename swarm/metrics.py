"""Percent optimality, the one score every engine, sweep and report gives a solution.

    percent_optimality(cost, optimal_cost) = 100 x optimal_cost / cost

The zero-cost rule: a solution of cost 0 scores 100 when the optimum is 0 too (nothing to
improve), and NaN otherwise (no finite score exists). An unknown optimum (None, NaN or
infinite) gives NaN. Against a lower bound on the optimum instead of the optimum itself,
the same function gives a percent of the bound (a floor on the true score).
"""

from __future__ import annotations

import math


def percent_optimality(cost: float, optimal_cost: float | None) -> float:
    """100 x optimal team cost / team cost (<= 100; see the module doc for 0 and NaN)."""
    if optimal_cost is None or not math.isfinite(optimal_cost):
        return float("nan")
    if cost == 0.0:
        return 100.0 if optimal_cost == 0.0 else float("nan")
    return 100.0 * optimal_cost / cost
