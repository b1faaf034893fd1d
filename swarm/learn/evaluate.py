"""``swarm evaluate``: CBBA against the learned bidders on the validation sets (thesis 5.6).

For every robot count N (default 5, 10, 15, 20) the validation set ``valid<N>`` of
``swarm.learn.data`` (2-4 tasks per robot, sides 25-55, L_t = 4, complete graph) is run by
every algorithm on the SAME worlds (paired). Reported per N and algorithm:

- worlds, timeouts and the timeout rate (a run that reaches ``--max-iterations``);
- percent optimality (100 x MILP cost / team cost) mean and median **excluding timeouts**
  (thesis 5.6.2), over the worlds whose optimum is cached and proven optimal;
- percent optimality **with timeouts**: a timed-out run counts with the allocation it
  stopped at when that is complete and conflict-free, else 0 %;
- iterations to convergence (mean, median) of the converged runs;
- Wilcoxon signed-rank test against CBBA (``scipy.stats.wilcoxon``, two-sided, paired
  differences algorithm - CBBA of percent optimality on the worlds where both converged
  and the optimum is known), and the same test on team cost over every world where both
  converged (it needs no optimum, so it covers the whole set).

Outputs in ``--out``: ``results.csv`` (one row per world and algorithm), ``summary.json``,
``summary.md`` and the two thesis plots ``percent_optimality.png`` and ``iterations.png``
(vs number of robots).
"""

from __future__ import annotations

import csv
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from . import data

SHIPPED = ("learned-nam", "learned-lstm", "learned-st", "learned-hybrid")


def default_algorithms() -> list[str]:
    from ..algorithms.learned import CHECKPOINT_DIR
    files = {"learned-nam": "nam.npz", "learned-lstm": "lstm.npz", "learned-st": "st.npz",
             "learned-hybrid": "hybrid.npz"}
    return ["cbba"] + [a for a in SHIPPED if (CHECKPOINT_DIR / files[a]).exists()]


def _run_chunk(job) -> list[dict]:
    n, ks, count, algs, ckpts, cap, optima = job
    from ..engine import run_sync
    ws = data.valid_set(n, count)
    rows = []
    for k in ks:
        w = ws.world(k)
        opt = optima.get(k)
        oc = float(opt["cost"]) if opt and opt["status"] == "optimal" else float("nan")
        for a in algs:
            params = {"checkpoint": ckpts[a]} if a in ckpts else None
            r = run_sync(w, a, max_iterations=cap, params=params)
            feasible = not w.check_paths(r.paths)
            pct = 100.0 * oc / r.cost if (feasible and r.cost > 0) else (0.0 if not feasible else 100.0)
            rows.append({"size": n, "world": k, "algorithm": a, "tasks": w.n_tasks, "cost": r.cost,
                         "iterations": r.iterations, "converged": bool(r.converged),
                         "feasible": feasible, "optimal_cost": oc,
                         "percent_optimality": pct if math.isfinite(oc) else float("nan"),
                         "wall_s": r.wall_s})
    return rows


def summarise(rows: list[dict], algs: list[str], reference: str = "cbba") -> list[dict]:
    from scipy.stats import wilcoxon
    out = []
    by = {}
    for r in rows:
        by.setdefault((r["size"], r["algorithm"]), {})[r["world"]] = r
    for n in sorted({r["size"] for r in rows}):
        ref = by.get((n, reference), {})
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
            s = {"size": n, "algorithm": a, "worlds": len(d), "timeouts": len(d) - len(conv),
                 "timeout_rate": (len(d) - len(conv)) / len(d), "worlds_with_optimum": len(all_opt),
                 "pct_mean": float(pct.mean()) if len(pct) else float("nan"),
                 "pct_median": float(np.median(pct)) if len(pct) else float("nan"),
                 "pct_mean_with_timeouts": float(pct_all.mean()) if len(pct_all) else float("nan"),
                 "pct_median_with_timeouts": float(np.median(pct_all)) if len(pct_all) else float("nan"),
                 "iterations_mean": float(its.mean()) if len(its) else float("nan"),
                 "iterations_median": float(np.median(its)) if len(its) else float("nan"),
                 "iterations_max": int(its.max()) if len(its) else 0}
            if a != reference and ref:
                pairs = [(d[k], ref[k]) for k in d if k in ref and d[k]["converged"] and ref[k]["converged"]]
                pp = [(x["percent_optimality"], y["percent_optimality"]) for x, y in pairs
                      if math.isfinite(x["percent_optimality"])]
                s["paired_pct"] = len(pp)
                diff = np.array([x - y for x, y in pp])
                s["pct_diff_mean"] = float(diff.mean()) if len(diff) else float("nan")
                s["wilcoxon_p_pct"] = _wilcoxon(wilcoxon, diff)
                cdiff = np.array([y["cost"] - x["cost"] for x, y in pairs])   # > 0: cheaper than CBBA
                s["paired_cost"] = len(cdiff)
                s["cost_better_rate"] = float((cdiff > 1e-9).mean()) if len(cdiff) else float("nan")
                s["wilcoxon_p_cost"] = _wilcoxon(wilcoxon, cdiff)
            out.append(s)
    return out


def _wilcoxon(fn, diff) -> float:
    diff = np.asarray(diff, dtype=float)
    if len(diff) == 0 or np.all(np.abs(diff) < 1e-12):
        return float("nan")
    return float(fn(diff).pvalue)


def plot(rows: list[dict], algs: list[str], out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    sizes = sorted({r["size"] for r in rows})
    for key, fname, ylabel in (("percent_optimality", "percent_optimality.png", "percent optimality (%)"),
                               ("iterations", "iterations.png", "iterations to convergence")):
        fig, ax = plt.subplots(figsize=(6.5, 4))
        width = 0.8 / len(algs)
        for q, a in enumerate(algs):
            vals = []
            for n in sizes:
                v = [r[key] for r in rows if r["size"] == n and r["algorithm"] == a and r["converged"]
                     and math.isfinite(r[key])]
                vals.append(v if v else [float("nan")])
            pos = np.arange(len(sizes)) + (q - (len(algs) - 1) / 2) * width
            bp = ax.boxplot(vals, positions=pos, widths=width * 0.9, notch=True, patch_artist=True,
                            showfliers=False, manage_ticks=False)
            for b in bp["boxes"]:
                b.set_facecolor(f"C{q}")
                b.set_alpha(0.6)
            ax.plot(pos, [np.nanmean(v) for v in vals], "o", c=f"C{q}", ms=4, label=a)
        ax.set_xticks(np.arange(len(sizes)), [str(n) for n in sizes])
        ax.set_xlabel("number of robots")
        ax.set_ylabel(ylabel + " (converged runs)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=120)
        plt.close(fig)


def _fmt(v, p=2):
    if isinstance(v, float):
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.3g}" if abs(v) < 1e-2 and v != 0 else f"{v:.{p}f}"
    return str(v)


def markdown(summary: list[dict]) -> str:
    cols = ["size", "algorithm", "worlds", "worlds_with_optimum", "timeouts", "timeout_rate", "pct_mean",
            "pct_median", "pct_mean_with_timeouts", "iterations_mean", "iterations_median",
            "pct_diff_mean", "wilcoxon_p_pct", "wilcoxon_p_cost", "cost_better_rate"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for s in summary:
        lines.append("| " + " | ".join(_fmt(s.get(c, "")) if s.get(c, "") != "" else "" for c in cols) + " |")
    return "\n".join(lines) + "\n"


def run_evaluation(args) -> list[dict]:
    algs = args.algorithms or default_algorithms()
    ckpts = dict(c.split("=", 1) for c in args.checkpoint)
    cache = args.cache or str(data.DEFAULT_CACHE)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    counts = list(args.worlds) if len(args.worlds) > 1 else list(args.worlds) * len(args.sizes)
    if len(counts) != len(args.sizes):
        raise ValueError(f"--worlds: expected 1 or {len(args.sizes)} numbers, got {len(counts)}")
    for n, count in zip(args.sizes, counts):
        ws = data.valid_set(n, count)
        if args.solve_missing:
            optima = data.precompute(ws, cache, time_limit=args.time_limit, progress=not args.quiet)
        else:
            optima = data.load_optima(ws, cache)
        for ks in np.array_split(np.arange(count), max(1, count // 25)):
            jobs.append((n, [int(k) for k in ks], count, algs, ckpts, args.max_iterations,
                         {int(k): optima[int(k)] for k in ks if int(k) in optima}))
    rows = []
    from tqdm import tqdm
    workers = int(getattr(args, "workers", 2) or 2)
    with ProcessPoolExecutor(max_workers=workers) as ex:
        for res in tqdm(ex.map(_run_chunk, jobs), total=len(jobs), desc="evaluate", disable=args.quiet,
                        file=sys.stderr):
            rows.extend(res)
    rows.sort(key=lambda r: (r["size"], r["world"], algs.index(r["algorithm"])))
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary = summarise(rows, algs)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    md = markdown(summary)
    (out / "summary.md").write_text(md)
    plot(rows, algs, out)
    print(md)
    return summary
