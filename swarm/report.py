"""``swarm report``: the thesis' figures, statistics and a report.md from a results table.

Figures (PNG and SVG, matplotlib's Agg backend):

* ``percent_optimality.*`` and ``iterations.*``: notched box plots against the number of
  robots, one box per algorithm per size (thesis figures 4.7, 4.8, 5.9, 5.10); the marks
  above each box are the Wilcoxon signed-rank test against the reference algorithm on the
  same worlds (*** p < 0.001, ** p < 0.01, * p < 0.05, ns otherwise). The notch is
  matplotlib's 95 % interval of the median (1.57 IQR / sqrt(n)).
* ``iterations_per_robot.*``: the same for iterations / N_r.
* ``route_<solution>.*``: the sample world's routes (thesis figures 4.4-4.6): robots as
  triangles, tasks as circles, labelled r_i / t_j, arrows along each robot's path. They
  are recomputed from ``sample_world.json`` in the sweep folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import statistics
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from . import stats  # noqa: E402
from .errors import UserError  # noqa: E402
from .metrics import percent_optimality  # noqa: E402
from .plots import legend_above, route_figure, save as _save  # noqa: E402
from .results import (ARRIVALS_FILE, STATIC_SUFFIX, optimum_path, read_arrivals, read_results,  # noqa: E402
                      world_hash)

COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")
LABELS = {"cbaa": "CBAA", "gcaa": "GCAA", "acalm": "ACALM", "cbba": "CBBA",
          "learned-nam": "NAM", "learned-lstm": "LSTM", "optimal": "Optimal (MILP)"}
METRIC_LABELS = {"percent_optimality": "Percent optimality (%)",
                 "iterations": "Iterations to convergence",
                 "iterations_per_robot": "Iterations per robot"}


def label(name: str) -> str:
    return LABELS.get(name, name)


def box_figure(an: dict, metric: str, out: Path, title: str) -> list[Path]:
    sizes, algs, g, ref = an["sizes"], an["algorithms"], an["groups"], an["reference"]
    width = 0.8 / max(1, len(algs))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(sizes) * max(1, len(algs)) / 2 + 3), 4.8))
    test_metric = "iterations" if metric == "iterations_per_robot" else metric
    tops, lows = [], []
    for ai, a in enumerate(algs):
        data, pos = [], []
        for si, s in enumerate(sizes):
            rows = g.get((s, a), {})
            vals = [float(r[metric]) for r in rows.values() if stats.valid(r)]
            if not vals:
                continue
            data.append(vals)
            pos.append(si + (ai - (len(algs) - 1) / 2) * width)
        if not data:
            continue
        bp = ax.boxplot(data, positions=pos, widths=width * 0.85, notch=True, patch_artist=True,
                        manage_ticks=False, flierprops={"marker": ".", "markersize": 2, "alpha": 0.4},
                        medianprops={"color": "black"})
        for patch in bp["boxes"]:
            patch.set_facecolor(COLOURS[ai % len(COLOURS)])
            patch.set_alpha(0.75)
        for x, v in zip(pos, data):         # how many runs each box holds
            ax.annotate(str(len(v)), (x, 0), xycoords=("data", "axes fraction"), xytext=(0, 2),
                        textcoords="offset points", ha="center", fontsize=6, color="#555555")
        ax.plot([], [], "s", color=COLOURS[ai % len(COLOURS)], label=label(a))
        tops.extend(max(v) for v in data)
        lows.extend(min(v) for v in data)
    if "iterations" in metric and lows and min(lows) > 0 and max(tops) / min(lows) > 30:
        ax.set_yscale("log")        # else the fast algorithms flatten against zero
    lo, hi = ax.get_ylim()
    span = hi - lo
    for ai, a in enumerate(algs):
        if a == ref:
            continue
        for si, s in enumerate(sizes):
            t = an["tests"].get((s, a, test_metric))
            rows = g.get((s, a), {})
            vals = [float(r[metric]) for r in rows.values() if stats.valid(r)]
            if t is None or not vals:
                continue
            x = si + (ai - (len(algs) - 1) / 2) * width
            y = max(vals) * 1.05 if ax.get_yscale() == "log" else max(vals) + 0.02 * span
            ax.text(x, y, t.stars, ha="center", va="bottom", fontsize=8)
    ax.set_ylim(lo, hi * 1.5 if ax.get_yscale() == "log" else hi + 0.08 * span)
    ax.set_xlim(-0.6, len(sizes) - 0.4)     # every box inside the axes, one algorithm or many
    ax.set_xticks(range(len(sizes)), [str(s) for s in sizes])
    ax.set_xlabel("Number of robots")
    ax.set_ylabel(METRIC_LABELS.get(metric, metric))
    ax.set_title(title, fontsize=10, pad=20)
    ax.grid(axis="y", alpha=0.3)
    legend_above(ax, len(algs))
    paired = (f"marks: Wilcoxon signed-rank vs {label(ref)} on the same worlds "
              f"(*** p<0.001, ** p<0.01, * p<0.05, ns); " if len(algs) > 1 else "")
    fig.text(0.01, -0.02, f"{paired}notches: 95% CI of the median; under each box: runs",
             fontsize=7, ha="left", va="top")
    return _save(fig, out, metric)


# ------------------------------------------------------------------------------------
# formatting helpers
# ------------------------------------------------------------------------------------

def _f(v, nd=2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{nd}f}"


def _p(p) -> str:
    if p is None or not math.isfinite(p):
        return "n/a (all pairs equal)"
    return f"{p:.2e}" if p < 1e-3 else f"{p:.4f}"


# ------------------------------------------------------------------------------------
# the thesis' claims, checked against the table
# ------------------------------------------------------------------------------------

def _near(measured: float, thesis: float, abs_tol: float, rel_tol: float) -> bool:
    return math.isfinite(measured) and abs(measured - thesis) <= max(abs_tol, rel_tol * abs(thesis))


RATIO_TOL = (0.05, 0.10)   # iterations per robot: within 0.05 or 10 %, whichever is larger
PCT_TOL = (2.0, 0.0)       # percent optimality: within 2 percentage points


def thesis_checks(an: dict, variant: str) -> list[tuple[str, str, str, str]]:
    """(claim, thesis value, measured, verdict) rows, computed from the table."""
    S, T, sizes = an["summaries"], an["tests"], an["sizes"]
    rows: list[tuple[str, str, str, str]] = []

    def have(size, alg):
        return (size, alg) in S and S[(size, alg)].valid > 0

    def verdict(ok):
        return "agrees" if ok else "DISAGREES"

    def absent(claim, thesis, what):
        rows.append((claim, thesis, f"not measured ({what} not in this table)", "not checked"))

    if variant == "st":
        if any(have(s, "acalm") for s in sizes):
            meas = {s: S[(s, "acalm")].median_pct for s in sizes if have(s, "acalm")}
            ok = all(v > 95.0 for v in meas.values())
            rows.append(("Fig. 4.8: ACALM median percent optimality > 95 % at every size",
                         "> 95 % (5 ... 120 robots)",
                         ", ".join(f"{s}: {_f(v)}" for s, v in meas.items()), verdict(ok)))
        else:
            absent("Fig. 4.8: ACALM median > 95 %", "> 95 %", "acalm")
        for alg, points in (("acalm", {5: 0.98, 60: 1.03, 120: 0.78}), ("cbaa", {5: 0.54, 120: 0.09})):
            for s, t in points.items():
                claim = f"Fig. 4.7: {label(alg)} mean iterations per robot at {s} robots"
                if have(s, alg):
                    m = S[(s, alg)].mean_iterations_per_robot
                    rows.append((claim, f"~{t:.2f}", _f(m, 3), verdict(_near(m, t, *RATIO_TOL))))
                else:
                    absent(claim, f"~{t:.2f}", f"{alg} at {s} robots")
        for alg in ("cbaa", "gcaa"):
            meas = [(s, S[(s, alg)].median_pct) for s in sizes if have(s, alg)]
            claim = f"Fig. 4.8: {label(alg)} median percent optimality declines as N grows"
            if len(meas) >= 2:
                ok = meas[-1][1] < meas[0][1] and all(b <= a + 0.5 for (_, a), (_, b) in zip(meas, meas[1:]))
                rows.append((claim, "gradual decline", " > ".join(f"{s}: {_f(v)}" for s, v in meas),
                             verdict(ok)))
            else:
                absent(claim, "gradual decline", f"{alg} at two sizes or more")
        for alg in ("cbaa", "gcaa"):
            meas = [(s, S[(s, alg)].mean_iterations_per_robot) for s in sizes if have(s, alg)]
            claim = f"Fig. 4.7: {label(alg)} iterations per robot fall as N grows, below ACALM's"
            if len(meas) >= 2 and all(have(s, "acalm") for s, _ in meas):
                ok = meas[-1][1] < meas[0][1] and all(v < S[(s, "acalm")].mean_iterations_per_robot
                                                      for s, v in meas)
                rows.append((claim, "much lower than ACALM, decreasing",
                             ", ".join(f"{s}: {_f(v, 3)}" for s, v in meas), verdict(ok)))
            else:
                absent(claim, "decreasing", f"{alg} and acalm at two sizes or more")
        meas = [(s, S[(s, "acalm")].median_iterations) for s in sizes if have(s, "acalm")]
        if len(meas) >= 2:
            ok = all(b >= a for (_, a), (_, b) in zip(meas, meas[1:])) and meas[-1][1] > meas[0][1]
            rows.append(("Fig. 4.7: ACALM iterations increase with swarm size", "increasing",
                         " < ".join(f"{s}: {_f(v, 1)}" for s, v in meas), verdict(ok)))
        for alg in ("cbaa", "gcaa"):
            for metric, fig in (("percent_optimality", "4.8"), ("iterations", "4.7")):
                claim = (f"Fig. {fig}: ACALM vs {label(alg)} {metric.replace('_', ' ')}, "
                         f"Wilcoxon p < 0.001 at every size above 5")
                big = [s for s in sizes if s > 5 and (s, alg, metric) in T and an["reference"] == "acalm"]
                if not big:
                    absent(claim, "p < 0.001", f"{alg} vs reference acalm above 5 robots")
                    continue
                ps = {s: T[(s, alg, metric)].p for s in big}
                ok = all(math.isfinite(p) and p < 0.001 for p in ps.values())
                rows.append((claim, "p < 0.001", ", ".join(f"{s}: {_p(p)}" for s, p in ps.items()),
                             verdict(ok)))
    else:
        nam, lstm, cbba = "learned-nam", "learned-lstm", "cbba"
        for s, t in ((5, 90.0), (20, 87.0)):
            claim = f"Fig. 5.9: NAM mean percent optimality (timeouts excluded) at {s} robots"
            if have(s, nam):
                m = S[(s, nam)].mean_pct
                rows.append((claim, f"~{t:.0f} %", _f(m), verdict(_near(m, t, *PCT_TOL))))
            else:
                absent(claim, f"~{t:.0f} %", f"{nam} at {s} robots")
        claim = "Fig. 5.9: NAM has the highest mean percent optimality at every size"
        meas = [s for s in sizes if have(s, nam)]
        if meas:
            ok = all(S[(s, nam)].mean_pct >= max(S[(s, a)].mean_pct for a in an["algorithms"] if have(s, a))
                     for s in meas)
            rows.append((claim, "highest", ", ".join(
                f"{s}: " + " / ".join(f"{label(a)} {_f(S[(s, a)].mean_pct)}" for a in an["algorithms"]
                                      if have(s, a)) for s in meas), verdict(ok)))
        else:
            absent(claim, "highest", nam)
        claim = "Sec. 5.6.2: LSTM has no timeouts at any size"
        meas = [s for s in sizes if (s, lstm) in S]
        if meas:
            tos = {s: S[(s, lstm)].timeouts for s in meas}
            rows.append((claim, "0", ", ".join(f"{s}: {v}" for s, v in tos.items()),
                         verdict(all(v == 0 for v in tos.values()))))
        else:
            absent(claim, "0 timeouts", lstm)
        claim = "Fig. 5.9: LSTM beats CBBA (mean) at the smaller sizes, comparable at 20"
        meas = [s for s in sizes if have(s, lstm) and have(s, cbba)]
        if meas:
            small = [s for s in meas if s < 20]
            ok = all(S[(s, lstm)].mean_pct > S[(s, cbba)].mean_pct for s in small)
            if 20 in meas:
                ok = ok and abs(S[(20, lstm)].mean_pct - S[(20, cbba)].mean_pct) <= PCT_TOL[0]
            rows.append((claim, "LSTM > CBBA below 20; ~= at 20", ", ".join(
                f"{s}: LSTM {_f(S[(s, lstm)].mean_pct)} / CBBA {_f(S[(s, cbba)].mean_pct)}"
                for s in meas), verdict(ok)))
        else:
            absent(claim, "LSTM > CBBA", f"{lstm} and {cbba}")
        if any(have(s, cbba) for s in sizes):
            rows.append(("Fig. 5.9/5.10: CBBA (the reference)", "no number given in the text",
                         ", ".join(f"{s}: mean {_f(S[(s, cbba)].mean_pct)} %, "
                                   f"{_f(S[(s, cbba)].mean_iterations, 1)} it."
                                   for s in sizes if have(s, cbba)), "for the record"))
    return rows


# ------------------------------------------------------------------------------------
# report.md
# ------------------------------------------------------------------------------------

def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def write_report(table: Path, out: Path, *, sweep_dir: Path | None = None, reference: str | None = None,
                 routes: bool = True) -> list[Path]:
    rows, dropped = read_results(table)
    if not rows:
        raise UserError(f"{table}: the results table has no rows")
    out.mkdir(parents=True, exist_ok=True)
    meta = {}
    if sweep_dir is not None and (sweep_dir / "sweep.json").exists():
        try:
            meta = json.loads((sweep_dir / "sweep.json").read_text()).get("sweep", {})
        except ValueError:
            meta = {}
    variant = rows[0]["variant"]
    name = rows[0]["sweep"]
    present = sorted({r["algorithm"] for r in rows})
    if reference is not None and reference not in present:
        raise UserError(f"--reference: {reference!r} is not in {table} (it holds {', '.join(present)})")
    if reference is None:
        reference = meta.get("reference")
    if reference is None:
        reference = next((a for a in ("acalm", "cbba") if a in present), None)
    an = stats.analyse(rows, reference)
    ref = an["reference"]
    files: list[Path] = []
    vt = "ST-SR-IA" if variant == "st" else "MT-SR-IA"
    figs = {"percent_optimality": "Percent optimality vs number of robots"
            + (" (cf. thesis Fig. 4.8)" if variant == "st" else " (cf. thesis Fig. 5.9)"),
            "iterations": "Iterations vs number of robots"
            + (" (cf. thesis Fig. 4.7)" if variant == "st" else " (cf. thesis Fig. 5.10)"),
            "iterations_per_robot": "Iterations per robot vs number of robots"}
    for metric, title in figs.items():
        files += box_figure(an, metric, out, f"{vt}: {title}")

    route_notes = []
    if routes and sweep_dir is not None and (sweep_dir / "sample_world.json").exists():
        files += _routes(sweep_dir / "sample_world.json", an["algorithms"], meta, out, route_notes)
    elif routes:
        route_notes.append("no sample_world.json beside the table: route plots skipped")

    S, T = an["summaries"], an["tests"]
    md = [f"# Report: sweep `{name}` ({vt})", ""]
    md.append(f"Source: `{table}` - {len(rows)} rows, {len(an['sizes'])} sizes, algorithms "
              f"{', '.join(label(a) for a in an['algorithms'])}; reference for the paired tests: "
              f"**{label(ref)}**." + (f" {dropped} damaged line(s) ignored." if dropped else ""))
    if meta:
        md.append(f"Sweep: seed {meta.get('seed')}, world {json.dumps(meta.get('world'))}, network "
                  f"{json.dumps(meta.get('network'))}, max_iterations {meta.get('max_iterations')}.")
    md += ["", "## Method", "",
           "* Percent optimality = 100 x optimal team cost / algorithm team cost (<= 100); the optimum "
           "is the MILP of `swarm.optimal`, computed once per world.",
           "* Distributions and statistics use *valid* rows only: the run converged and the optimum was "
           "proven optimal. Timeouts are counted in the tables, not mixed in.",
           f"* Paired test: `scipy.stats.wilcoxon` on (algorithm - {label(ref)}) over the worlds where "
           "both are valid, two-sided, zero differences dropped (`zero_method='wilcox'`). Marks: "
           "*** p < 0.001, ** p < 0.01, * p < 0.05, ns otherwise.",
           f"* CI: {int(stats.CI_LEVEL * 100)} % percentile bootstrap (`scipy.stats.bootstrap`, "
           f"{stats.BOOTSTRAP_RESAMPLES} resamples, fixed seed) of the median paired difference "
           "(algorithm - reference); positive = the algorithm is higher.",
           "* Box plots: matplotlib `boxplot(notch=True)`; the notch is the 95 % interval of the median.",
           ""]
    md += ["## Results per size and algorithm", ""]
    hdr = ["N_r", "algorithm", "worlds", "valid", "timeouts", "median %opt", "mean %opt", "IQR %opt",
           "mean it.", "mean it./robot", "mean wall time (ms)"]
    trs = []
    for s in an["sizes"]:
        for a in an["algorithms"]:
            if (s, a) not in S:
                continue
            x = S[(s, a)]
            trs.append([str(s), label(a), str(x.worlds), str(x.valid), str(x.timeouts),
                        _f(x.median_pct), _f(x.mean_pct), f"{_f(x.q1_pct)}-{_f(x.q3_pct)} ({_f(x.iqr_pct)})",
                        _f(x.mean_iterations, 2), _f(x.mean_iterations_per_robot, 3),
                        _f(1e3 * x.mean_time_s, 2)])
    md += _md_table(hdr, trs)
    nopt = sum(1 for r in rows if r["optimal_status"] != "optimal")
    if nopt:
        md += ["", f"{nopt} rows have an optimum that was not proven optimal (status other than "
               "`optimal`); they are left out of the distributions."]
        md += _unproven(rows, sweep_dir, an["algorithms"])
    md += ["", f"## Paired Wilcoxon signed-rank tests against {label(ref)}", ""]
    hdr = ["N_r", "algorithm", "metric", "pairs", "non-zero", "W", "p", "", "median diff", "95 % CI"]
    trs = []
    for (s, a, metric), t in sorted(T.items(), key=lambda kv: (kv[0][0], an["algorithms"].index(kv[0][1]), kv[0][2])):
        trs.append([str(s), label(a), metric.replace("_", " "), str(t.n), str(t.n_nonzero),
                    _f(t.statistic, 1), _p(t.p), t.stars, _f(t.median_diff, 3),
                    f"[{_f(t.ci_low, 3)}, {_f(t.ci_high, 3)}]"])
    md += _md_table(hdr, trs) if trs else ["(no algorithm besides the reference)"]
    arrivals_table = (sweep_dir / ARRIVALS_FILE) if sweep_dir is not None else None
    if arrivals_table is not None and arrivals_table.exists():
        md += _arrivals_section(rows, read_arrivals(arrivals_table))
    md += ["", "## Comparison with the thesis", ""]
    if meta.get("arrivals"):
        md.append("Not compared: the thesis' runs have every task at the start, and this sweep's "
                  "tasks arrive (`[[arrivals]]`).")
    elif "robot_types" in (meta.get("world") or {}):
        md.append("Not compared: the thesis' figures are for identical robots, and this sweep's differ "
                  "(`[world] robot_types`); costs here are travel times.")
    else:
        md += [f"Computed from this table; \"agrees\" means: iterations per robot within "
               f"{RATIO_TOL[0]} or {int(RATIO_TOL[1] * 100)} % of the thesis' value, percent optimality "
               f"within {PCT_TOL[0]:.0f} points, inequalities and trends as stated.", ""]
        md += _md_table(["thesis claim", "thesis", "measured", "verdict"],
                        [list(r) for r in thesis_checks(an, variant)])
    md += ["", "## Figures", ""]
    for metric in figs:
        md.append(f"![{metric}]({metric}.png)")
    for p in files:
        if p.name.startswith("route_") and p.suffix == ".png":
            md.append(f"![{p.stem}]({p.name})")
    md += [f"* {n}" for n in route_notes]
    md.append("")
    rep = out / "report.md"
    rep.write_text("\n".join(md))
    files.append(rep)
    return files


def _routes(sample_path: Path, algs: list[str], meta: dict, out: Path, notes: list[str]) -> list[Path]:
    from . import algorithms as registry
    from . import optimal, solve
    from .world import World
    world = World.load(sample_path)
    wm = world.meta
    seed = int(wm.get("seed", 0)) if isinstance(wm.get("seed", 0), int) else 0
    where = f"sample world: {world.n_robots} robots, {world.n_tasks} tasks, seed {wm.get('seed')}"
    files = []
    opt_paths, opt_cost = _cached_sample_optimum(sample_path.parent, world)
    if opt_paths is None:
        opt = optimal(world)
        opt_paths, opt_cost = opt.paths, opt.cost
    files += route_figure(world, opt_paths, f"Optimal (MILP) routes, cost {opt_cost:.2f} - {where}",
                          out, "route_optimal")
    for a in algs:
        if a not in registry.names():
            notes.append(f"{a}: not registered here, its routes are not drawn")
            continue
        r = solve(world, a, seed=seed, max_iterations=meta.get("max_iterations"))
        pct = percent_optimality(r.cost, opt_cost)
        status = "" if r.converged else ", TIMEOUT"
        files += route_figure(world, r.paths, f"{label(a)} routes, cost {r.cost:.2f} ({pct:.1f} % "
                              f"optimal, {r.iterations} it.{status}) - {where}", out, f"route_{a}")
    return files


def _arrivals_section(rows: list[dict], arrivals: list[dict]) -> list[str]:
    """report.md lines on a dynamic sweep: per size and algorithm, the paired gap to the
    same algorithm given every task at the start, and per arrival the iterations to
    re-converge (and their ratio to that static run's iterations) and the churn."""
    by = {(r["size"], r["world"], r["algorithm"]): r for r in rows}
    groups: dict[tuple[int, str], list[dict]] = {}
    for a in arrivals:
        groups.setdefault((a["size"], a["algorithm"]), []).append(a)
    out = ["", "## Arrivals", "",
           "Each algorithm's dynamic run against the same algorithm with every task at the start "
           f"(`<name>{STATIC_SUFFIX}`), both measured against the offline optimum (the final task "
           "set known from the start). Re-convergence: iterations from an arrival until the team "
           "settled again; x static: that over the static run's iterations on the same world; "
           "churn: earlier tasks whose owner changed because of the arrival.", ""]
    trs = []
    for (size, alg), items in sorted(groups.items()):
        gaps, ratios = [], []
        worlds = {a["world"] for a in items}
        for k in worlds:
            d, s = by.get((size, k, alg)), by.get((size, k, alg + STATIC_SUFFIX))
            if d and s and d["converged"] and s["converged"] and d["optimal_status"] == "optimal":
                gaps.append(s["percent_optimality"] - d["percent_optimality"])
        for a in items:
            s = by.get((size, a["world"], alg + STATIC_SUFFIX))
            if a["reconverge_iterations"] is not None and s and s["iterations"] > 0:
                ratios.append(a["reconverge_iterations"] / s["iterations"])
        settled = [a["reconverge_iterations"] for a in items if a["reconverge_iterations"] is not None]
        churn = [a["churn"] for a in items if a["churn"] is not None]
        trs.append([str(size), label(alg), str(len(worlds)), str(len(items)),
                    _f(statistics.median(gaps)) if gaps else "n/a",
                    _f(statistics.mean(settled), 1) if settled else "n/a",
                    _f(statistics.mean(ratios), 2) if ratios else "n/a",
                    str(len(items) - len(settled)), _f(statistics.mean(churn), 2) if churn else "n/a"])
    out += _md_table(["N_r", "algorithm", "worlds", "arrivals", "median gap to static (points)",
                      "mean re-convergence (it.)", "x static", "never re-settled", "mean churn"], trs)
    return out


def _unproven(rows: list[dict], sweep_dir: Path | None, algs: list[str]) -> list[str]:
    """report.md lines on the worlds whose optimum the time limit left unproven: how many per
    size, and each algorithm's percent of the certified lower bound there (100 x bound / cost,
    a lower bound on its percent optimality), the bound read from the sweep's optimum cache."""
    worlds = sorted({(r["size"], r["world"]) for r in rows if r["optimal_status"] != "optimal"})
    bound, gap = {}, {}
    for size, k in worlds:
        try:
            rec = json.loads(optimum_path(sweep_dir, size, k).read_text()) if sweep_dir else None
        except (OSError, ValueError):
            rec = None
        if rec and rec.get("cost") is not None and rec.get("gap") is not None and math.isfinite(rec["gap"]):
            bound[(size, k)] = float(rec["cost"]) * (1.0 - float(rec["gap"]))
            gap[(size, k)] = 100.0 * float(rec["gap"])
    hdr = ["N_r", "worlds unproven", "of", "median gap of the optimum (%)"] + \
          [f"{label(a)}: median % of bound" for a in algs]
    trs = []
    for size in sorted({s for s, _ in worlds}):
        ks = [k for s, k in worlds if s == size]
        total = len({r["world"] for r in rows if r["size"] == size})
        gaps = [gap[(size, k)] for k in ks if (size, k) in gap]
        row = [str(size), str(len(ks)), str(total), _f(statistics.median(gaps)) if gaps else "n/a"]
        for a in algs:
            pct = [100 * bound[(size, r["world"])] / float(r["cost"]) for r in rows
                   if r["size"] == size and r["algorithm"] == a and r["world"] in ks
                   and (size, r["world"]) in bound and float(r["cost"]) > 0]
            row.append(_f(statistics.median(pct)) if pct else "n/a")
        trs.append(row)
    return ["", "Worlds whose optimum was not proven within the time limit, and the algorithms' "
            "percent of the certified lower bound on them (a lower bound on their percent optimality):",
            ""] + _md_table(hdr, trs)


def _cached_sample_optimum(sweep_dir: Path, world):
    """The sample world's optimum from the sweep's cache, when it is that same world."""
    m = world.meta
    path = optimum_path(sweep_dir, m.get("size"), m.get("world"))
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None, None
    plain = dataclasses.replace(world, meta={k: v for k, v in m.items()
                                             if k not in ("sweep", "size", "world")})
    if rec.get("world_sha256") != world_hash(plain) or rec.get("status") != "optimal":
        return None, None
    return [tuple(p) for p in rec["paths"]], float(rec["cost"])
