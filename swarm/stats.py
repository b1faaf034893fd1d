"""Summary statistics and paired tests over a results table (``swarm.experiments``).

Conventions (also stated in every report.md):

* A row is *valid* when its run converged and its world's optimum was proven optimal.
  Timeouts are counted and reported, never mixed into the distributions (the thesis,
  5.6.2, excludes timeout cases the same way).
* Paired comparisons use the worlds on which both the algorithm and the reference have
  valid rows. The test is ``scipy.stats.wilcoxon`` on the paired differences
  (algorithm - reference), two-sided, ``zero_method="wilcox"`` (zero differences are
  dropped, SciPy's default); when every difference is zero there is nothing to test and
  p is reported as NaN ("all pairs equal").
* The confidence interval is a 95 % percentile bootstrap (``scipy.stats.bootstrap``,
  10,000 resamples, fixed seed) of the MEDIAN of the paired differences; the point
  estimate is that median.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

CI_LEVEL = 0.95
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 20240531


def stars(p: float) -> str:
    """The thesis' significance marks."""
    if p is None or not math.isfinite(p):
        return "n/a"
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else "ns"


def valid(row: dict) -> bool:
    return bool(row["converged"]) and row["optimal_status"] == "optimal" \
        and math.isfinite(row["percent_optimality"])


def group(rows: list[dict]) -> dict[tuple[int, str], dict[int, dict]]:
    """(size, algorithm) -> {world index: row}."""
    out: dict[tuple[int, str], dict[int, dict]] = {}
    for r in rows:
        out.setdefault((r["size"], r["algorithm"]), {})[r["world"]] = r
    return out


@dataclass
class Summary:
    size: int
    algorithm: str
    worlds: int
    valid: int
    timeouts: int
    not_optimal: int       # worlds whose optimum was not proven (time limit, ...)
    median_pct: float
    mean_pct: float
    q1_pct: float
    q3_pct: float
    mean_iterations: float
    median_iterations: float
    mean_iterations_per_robot: float
    mean_time_s: float

    @property
    def iqr_pct(self) -> float:
        return self.q3_pct - self.q1_pct


def summarise(rows_by_world: dict[int, dict], size: int, algorithm: str) -> Summary:
    rows = list(rows_by_world.values())
    ok = [r for r in rows if valid(r)]
    pct = np.array([r["percent_optimality"] for r in ok], dtype=float)
    its = np.array([r["iterations"] for r in ok], dtype=float)
    ipr = np.array([r["iterations_per_robot"] for r in ok], dtype=float)
    nan = float("nan")

    def f(fn, a):
        return float(fn(a)) if len(a) else nan

    return Summary(
        size=size, algorithm=algorithm, worlds=len(rows), valid=len(ok),
        timeouts=sum(1 for r in rows if not r["converged"]),
        not_optimal=sum(1 for r in rows if r["optimal_status"] != "optimal"),
        median_pct=f(np.median, pct), mean_pct=f(np.mean, pct),
        q1_pct=f(lambda a: np.percentile(a, 25), pct), q3_pct=f(lambda a: np.percentile(a, 75), pct),
        mean_iterations=f(np.mean, its), median_iterations=f(np.median, its),
        mean_iterations_per_robot=f(np.mean, ipr),
        mean_time_s=f(np.mean, np.array([r["time_s"] for r in rows], dtype=float)))


@dataclass
class Paired:
    size: int
    metric: str
    algorithm: str
    reference: str
    n: int                 # paired worlds
    n_nonzero: int         # pairs with a non-zero difference (what the test ranks)
    statistic: float
    p: float
    median_diff: float     # median of (algorithm - reference)
    ci_low: float
    ci_high: float

    @property
    def stars(self) -> str:
        return stars(self.p)


def paired_arrays(a_rows: dict[int, dict], r_rows: dict[int, dict], metric: str):
    worlds = sorted(k for k in a_rows.keys() & r_rows.keys() if valid(a_rows[k]) and valid(r_rows[k]))
    x = np.array([float(a_rows[k][metric]) for k in worlds])
    y = np.array([float(r_rows[k][metric]) for k in worlds])
    return x, y


def median_ci(d: np.ndarray) -> tuple[float, float]:
    """95 % percentile-bootstrap CI of the median of ``d`` (scipy.stats.bootstrap)."""
    if len(d) == 0:
        return float("nan"), float("nan")
    if np.ptp(d) == 0:
        return float(d[0]), float(d[0])
    res = sps.bootstrap((d,), np.median, confidence_level=CI_LEVEL, n_resamples=BOOTSTRAP_RESAMPLES,
                        method="percentile", vectorized=True, batch=500,
                        rng=np.random.default_rng(BOOTSTRAP_SEED))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def wilcoxon_paired(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(statistic, p) of scipy.stats.wilcoxon(x - y); NaN when every pair is equal."""
    d = np.asarray(x, dtype=float) - np.asarray(y, dtype=float)
    if len(d) == 0 or not np.any(d != 0):
        return float("nan"), float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=UserWarning)   # "Sample size too small..."
        res = sps.wilcoxon(d, zero_method="wilcox", alternative="two-sided")
    return float(res.statistic), float(res.pvalue)


def compare(a_rows: dict[int, dict], r_rows: dict[int, dict], *, size: int, metric: str,
            algorithm: str, reference: str) -> Paired:
    x, y = paired_arrays(a_rows, r_rows, metric)
    d = x - y
    stat, p = wilcoxon_paired(x, y)
    lo, hi = median_ci(d)
    return Paired(size=size, metric=metric, algorithm=algorithm, reference=reference, n=len(d),
                  n_nonzero=int(np.count_nonzero(d)), statistic=stat, p=p,
                  median_diff=float(np.median(d)) if len(d) else float("nan"), ci_low=lo, ci_high=hi)


def analyse(rows: list[dict], reference: str | None = None):
    """Everything a report needs: sizes, algorithms, summaries, paired tests."""
    g = group(rows)
    sizes = sorted({s for s, _ in g})
    algs: list[str] = []
    for r in rows:
        if r["algorithm"] not in algs:
            algs.append(r["algorithm"])
    if reference is None or reference not in algs:
        reference = algs[0] if algs else None
    summaries = {(s, a): summarise(g[(s, a)], s, a) for (s, a) in g}
    tests: dict[tuple[int, str, str], Paired] = {}
    for s in sizes:
        if (s, reference) not in g:
            continue
        for a in algs:
            if a == reference or (s, a) not in g:
                continue
            for metric in ("percent_optimality", "iterations"):
                tests[(s, a, metric)] = compare(g[(s, a)], g[(s, reference)], size=s, metric=metric,
                                                algorithm=a, reference=reference)
    return {"sizes": sizes, "algorithms": algs, "reference": reference, "groups": g,
            "summaries": summaries, "tests": tests}
