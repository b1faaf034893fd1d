"""``swarm evaluate``: CBBA against the learned bidders on the validation sets (thesis 5.6).

For every robot count N (default 5, 10, 15, 20) the validation set ``valid<N>`` of
``swarm.learn.data`` (2-4 tasks per robot, sides 25-55, L_t = 4, complete graph; ``--graph``
puts the same robots on another graph, ``on_graph``) is run by every algorithm on the SAME
worlds (paired). Reported per N and algorithm:

- worlds, timeouts and the timeout rate (a run that reaches ``--max-iterations``);
- percent optimality (100 x MILP cost / team cost) mean and median **excluding timeouts**
  (thesis 5.6.2), over the worlds whose optimum is cached and proven optimal;
- percent optimality **with timeouts**: a timed-out run counts with the allocation it
  stopped at when that is complete and conflict-free, else 0 %;
- percent **of the bound** (100 x the MILP's proven lower bound / team cost) over every
  world whose cache record has a bound: equal to percent optimality where the optimum is
  proven, and a certified *lower* bound on it where a time limit stopped the MILP. It covers
  the hard worlds that percent optimality has to leave out (no selection towards easy ones);
- iterations to convergence (mean, median) of the converged runs;
- Wilcoxon signed-rank test against each baseline (``--baselines``, default CBBA;
  ``scipy.stats.wilcoxon``, two-sided, paired differences algorithm - baseline of percent
  optimality on the worlds where both converged and the optimum is known), the same test
  on percent of the bound, and on team cost over every world where both converged (it
  needs no optimum, so it covers the whole set). The first baseline's figures are the
  top-level keys of ``summary.json``; every baseline's are under ``vs[<baseline>]``.

Outputs in ``--out``: ``results.csv`` (one row per world and algorithm), ``summary.json``,
``summary.md`` and the two thesis plots ``percent_optimality.png`` and ``iterations.png``
(vs number of robots).
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..metrics import percent_optimality
from ..executors import executor_options, open_executor
from . import data

SHIPPED = ("learned-nam", "learned-lstm", "learned-st", "learned-hybrid", "learned-owners")


def default_algorithms() -> list[str]:
    from ..algorithms.learned import CHECKPOINT_DIR
    files = {"learned-nam": "nam.npz", "learned-lstm": "lstm.npz", "learned-st": "st.npz",
             "learned-hybrid": "hybrid.npz", "learned-owners": "owners.npz"}
    return ["cbba"] + [a for a in SHIPPED if (CHECKPOINT_DIR / files[a]).exists()]


def on_graph(ws: data.WorldSet, k: int, graph: str):
    """World k of ``ws`` with its robots on ``graph`` (``swarm.graphs.build`` over their
    starts; "disk": the smallest range that keeps them connected). The optimum does not
    depend on the graph, so the set's cached optima hold on every graph."""
    w = ws.world(k)
    if graph == "complete":
        return w
    from .. import graphs
    return w.with_comm(graphs.build(graph, w.n_robots, positions=w.robots,
                                    rng=np.random.default_rng([ws.seed, ws.n_robots, k, 1])))


def _run_chunk(job) -> list[dict]:
    n, ks, count, algs, ckpts, cap, optima, graph = job
    from ..engine import run_sync
    ws = data.valid_set(n, count)
    rows = []
    for k in ks:
        w = on_graph(ws, k, graph)
        opt = optima.get(k)
        oc = float(opt["cost"]) if opt and opt["status"] == "optimal" else float("nan")
        lb = oc if math.isfinite(oc) else float(opt.get("lower_bound", float("nan")) if opt else float("nan"))
        for a in algs:
            params = {"checkpoint": ckpts[a]} if a in ckpts else None
            r = run_sync(w, a, max_iterations=cap, params=params)
            feasible = not w.check_paths(r.paths)
            pct = percent_optimality(r.cost, oc) if feasible else 0.0
            rows.append({"size": n, "world": k, "graph": graph, "algorithm": a, "tasks": w.n_tasks, "cost": r.cost,
                         "iterations": r.iterations, "converged": bool(r.converged),
                         "feasible": feasible, "optimal_cost": oc,
                         "percent_optimality": pct if math.isfinite(oc) else float("nan"),
                         "lower_bound": lb,
                         "percent_of_bound": (percent_optimality(r.cost, lb) if feasible else 0.0)
                         if math.isfinite(lb) and lb > 0 else float("nan"),
                         "wall_s": r.wall_s})
    return rows


def paired(d: dict, ref: dict) -> dict:
    """Paired comparison of an algorithm's rows ``d`` with a baseline's ``ref`` (world -> row)."""
    from ..stats import wilcoxon_paired
    s = {}
    pairs = [(d[k], ref[k]) for k in d if k in ref and d[k]["converged"] and ref[k]["converged"]]
    for key, tag in (("percent_optimality", "pct"), ("percent_of_bound", "pct_lb")):
        xy = np.array([(x[key], y[key]) for x, y in pairs if math.isfinite(x[key])]).reshape(-1, 2)
        s[f"paired_{tag}"] = len(xy)
        s[f"{tag}_diff_mean"] = float((xy[:, 0] - xy[:, 1]).mean()) if len(xy) else float("nan")
        s[f"wilcoxon_p_{tag}"] = wilcoxon_paired(xy[:, 0], xy[:, 1])[1]
    cost = np.array([(y["cost"], x["cost"]) for x, y in pairs]).reshape(-1, 2)   # (baseline, algorithm)
    cdiff = cost[:, 0] - cost[:, 1]                                              # > 0: cheaper
    s["paired_cost"] = len(cdiff)
    s["cost_better_rate"] = float((cdiff > 1e-9).mean()) if len(cdiff) else float("nan")
    s["cost_worse_rate"] = float((cdiff < -1e-9).mean()) if len(cdiff) else float("nan")
    s["wilcoxon_p_cost"] = wilcoxon_paired(cost[:, 0], cost[:, 1])[1]
    return s


def summarise(rows: list[dict], algs: list[str], baselines=("cbba",)) -> list[dict]:
    out = []
    by = {}
    for r in rows:
        by.setdefault((r["size"], r["algorithm"]), {})[r["world"]] = r
    for n in sorted({r["size"] for r in rows}):
        for a in algs:
            d = by.get((n, a), {})
            if not d:
                continue
            conv = [r for r in d.values() if r["converged"]]
            with_opt = [r for r in conv if math.isfinite(r["percent_optimality"])]
            all_opt = [r for r in d.values() if math.isfinite(r["optimal_cost"])]
            pct = np.array([r["percent_optimality"] for r in with_opt])
            pct_all = np.array([r["percent_optimality"] if r["converged"] or r["feasible"] else 0.0
                                for r in all_opt])
            its = np.array([r["iterations"] for r in conv])
            lbp = np.array([r["percent_of_bound"] for r in conv if math.isfinite(r.get("percent_of_bound", math.nan))])
            s = {"size": n, "algorithm": a, "worlds": len(d), "timeouts": len(d) - len(conv),
                 "timeout_rate": (len(d) - len(conv)) / len(d), "worlds_with_optimum": len(all_opt),
                 "pct_mean": float(pct.mean()) if len(pct) else float("nan"),
                 "pct_median": float(np.median(pct)) if len(pct) else float("nan"),
                 "pct_mean_with_timeouts": float(pct_all.mean()) if len(pct_all) else float("nan"),
                 "pct_median_with_timeouts": float(np.median(pct_all)) if len(pct_all) else float("nan"),
                 "iterations_mean": float(its.mean()) if len(its) else float("nan"),
                 "iterations_median": float(np.median(its)) if len(its) else float("nan"),
                 "iterations_max": int(its.max()) if len(its) else 0,
                 "worlds_with_bound": len(lbp),
                 "pct_of_bound_mean": float(lbp.mean()) if len(lbp) else float("nan")}
            vs = {b: paired(d, by[(n, b)]) for b in baselines if b != a and by.get((n, b))}
            if vs:
                s["vs"] = vs
                if baselines[0] in vs:
                    s.update(vs[baselines[0]])
            out.append(s)
    return out


def plot(rows: list[dict], algs: list[str], out: Path) -> list[str]:
    """Box plots per size and algorithm (converged runs; a black median line, a dot for
    the mean, n under each box). A measure with no value at all (percent optimality
    without proven optima) gets no figure; the notes returned say so."""
    import matplotlib.pyplot as plt
    from ..plots import legend_above         # (sets the Agg backend)
    sizes = sorted({r["size"] for r in rows})
    notes = []
    for key, fname, ylabel in (("percent_optimality", "percent_optimality.png", "percent optimality (%)"),
                               ("iterations", "iterations.png", "iterations to convergence")):
        cells = {(n, a): [r[key] for r in rows if r["size"] == n and r["algorithm"] == a and r["converged"]
                          and math.isfinite(r[key])] for n in sizes for a in algs}
        if not any(cells.values()):
            notes.append(f"{fname} not drawn: no {ylabel} in any run"
                         + (" (no proven optima: add --solve-missing)" if key == "percent_optimality" else ""))
            (out / fname).unlink(missing_ok=True)
            continue
        fig, ax = plt.subplots(figsize=(7, 4.2))
        width = 0.8 / len(algs)
        for q, a in enumerate(algs):
            pos = np.arange(len(sizes)) + (q - (len(algs) - 1) / 2) * width
            for p, n in zip(pos, sizes):
                v = cells[(n, a)]
                if not v:
                    continue
                bp = ax.boxplot([v], positions=[p], widths=width * 0.9, patch_artist=True, showfliers=False,
                                manage_ticks=False, medianprops={"color": "black", "linewidth": 1.5})
                bp["boxes"][0].set_facecolor(f"C{q}")
                bp["boxes"][0].set_alpha(0.6)
                ax.plot([p], [float(np.mean(v))], "o", c=f"C{q}", ms=4, mec="black", mew=0.5)
                ax.annotate(f"{len(v)}", (p, 0), xycoords=("data", "axes fraction"), xytext=(0, 2),
                            textcoords="offset points", ha="center", fontsize=6, color="#555555")
            ax.plot([], [], "s", c=f"C{q}", alpha=0.6, label=a)
        ax.set_xticks(np.arange(len(sizes)), [str(n) for n in sizes])
        ax.set_xlabel("number of robots (n under each box: converged runs)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{ylabel.capitalize()} by team size, converged runs (line: median, dot: mean)",
                     fontsize=10, pad=20)
        ax.grid(alpha=0.3)
        legend_above(ax, len(algs))
        fig.tight_layout()
        fig.savefig(out / fname, dpi=120)
        plt.close(fig)
    return notes


def _fmt(v, p=2):
    if isinstance(v, float):
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.3g}" if abs(v) < 1e-2 and v != 0 else f"{v:.{p}f}"
    return str(v)


def markdown(summary: list[dict]) -> str:
    cols = ["size", "algorithm", "worlds", "worlds_with_optimum", "timeouts", "timeout_rate", "pct_mean",
            "pct_median", "pct_mean_with_timeouts", "worlds_with_bound", "pct_of_bound_mean",
            "iterations_mean", "iterations_median"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for s in summary:
        lines.append("| " + " | ".join(_fmt(s.get(c, "")) if s.get(c, "") != "" else "" for c in cols) + " |")
    pcols = ["paired_pct", "pct_diff_mean", "wilcoxon_p_pct", "paired_pct_lb", "pct_lb_diff_mean",
             "wilcoxon_p_pct_lb", "paired_cost", "cost_better_rate", "cost_worse_rate", "wilcoxon_p_cost"]
    lines += ["", "Paired against the baselines (Wilcoxon signed-rank, two-sided):", "",
              "| size | algorithm | baseline | " + " | ".join(pcols) + " |", "|" + "---|" * (len(pcols) + 3)]
    for s in summary:
        for b, v in s.get("vs", {}).items():
            lines.append(f"| {s['size']} | {s['algorithm']} | {b} | " + " | ".join(_fmt(v.get(c, "")) for c in pcols) + " |")
    return "\n".join(lines) + "\n"


#: column types of results.csv (everything else is a string)
_CSV_TYPES = {"size": int, "world": int, "tasks": int, "iterations": int, "cost": float,
              "optimal_cost": float, "percent_optimality": float, "lower_bound": float,
              "percent_of_bound": float, "wall_s": float,
              "converged": lambda v: v == "True", "feasible": lambda v: v == "True"}


def read_results(path: Path) -> list[dict]:
    """The rows of an evaluation's results.csv, typed as ``_run_chunk`` made them."""
    with open(path, newline="") as fh:
        return [{k: _CSV_TYPES.get(k, str)(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _write(rows: list[dict], algs: list[str], baselines: list[str], out: Path) -> list[dict]:
    rows.sort(key=lambda r: (r["size"], r["world"], algs.index(r["algorithm"])))
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary = summarise(rows, algs, baselines)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    md = markdown(summary)
    (out / "summary.md").write_text(md)
    notes = plot(rows, algs, out)
    print(md)
    for note in notes:
        print(f"note: {note}")
    print(f"wrote {out}/: results.csv, summary.json, summary.md and the figures")
    return summary


def _check_baselines(baselines, algs, among: str) -> None:
    unknown = [b for b in baselines if b not in algs]
    if unknown:
        raise ValueError(f"--baselines: {', '.join(unknown)} not {among} ({', '.join(algs)})")


def merge_evaluations(dirs, out, baselines=("cbba",)) -> list[dict]:
    """One summary and one pair of plots from several evaluation folders (e.g. sizes run
    separately); a (size, world, algorithm) row present twice is an error."""
    rows, seen, algs = [], set(), []
    for d in dirs:
        path = Path(d) / "results.csv"
        if not path.exists():
            raise ValueError(f"--merge: {path} not found")
        for r in read_results(path):
            r.setdefault("graph", "complete")         # results without the column: complete
            if rows and r["graph"] != rows[0]["graph"]:
                raise ValueError(f"--merge: {path}: graph {r['graph']}, but {rows[0]['graph']} in another folder")
            key = (r["size"], r["world"], r["algorithm"])
            if key in seen:
                raise ValueError(f"--merge: {path}: size {key[0]}, world {key[1]}, {key[2]} is already in another folder")
            seen.add(key)
            rows.append(r)
            if r["algorithm"] not in algs:
                algs.append(r["algorithm"])
    _check_baselines(baselines, algs, "in the merged results")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return _write(rows, algs, list(baselines), out)


def run_evaluation(args) -> list[dict]:
    if getattr(args, "merge", None):
        return merge_evaluations(args.merge, args.out, list(args.baselines or ["cbba"]))
    baselines = list(getattr(args, "baselines", None) or ["cbba"])
    if args.algorithms:         # named algorithms: a baseline must be one of them
        algs = list(args.algorithms)
        _check_baselines(baselines, algs, "among --algorithms")
    else:                       # the default set, with every baseline run beside it
        algs = default_algorithms()
        algs += [b for b in baselines if b not in algs]
    from .. import algorithms
    for a in algs:
        algorithms.get(a)          # an unknown name fails here, before any world is run
    ckpts = dict(c.split("=", 1) for c in args.checkpoint)
    where = executor_options(args)
    workers = int(getattr(args, "workers", 2) or 2)
    cache = args.cache or str(data.DEFAULT_CACHE)
    graph = getattr(args, "graph", "complete")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    counts = list(args.worlds) if len(args.worlds) > 1 else list(args.worlds) * len(args.sizes)
    if len(counts) != len(args.sizes):
        raise ValueError(f"--worlds: expected 1 or {len(args.sizes)} numbers, got {len(counts)}")
    for n, count in zip(args.sizes, counts):
        ws = data.valid_set(n, count)
        if args.solve_missing:
            optima = data.precompute(ws, cache, time_limit=args.time_limit, progress=not args.quiet,
                                     workers=workers, **where)
        else:
            optima = data.load_optima(ws, cache)
        for ks in np.array_split(np.arange(count), max(1, count // 25)):
            jobs.append((n, [int(k) for k in ks], count, algs, ckpts, args.max_iterations,
                         {int(k): optima[int(k)] for k in ks if int(k) in optima}, graph))
    rows = []
    from tqdm import tqdm
    with open_executor(workers=workers, **where) as ex:
        for res in tqdm(ex.map(_run_chunk, jobs), total=len(jobs), desc="evaluate", disable=args.quiet,
                        file=sys.stderr):
            rows.extend(res)
    return _write(rows, algs, baselines, out)
