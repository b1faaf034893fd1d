"""results.json of one emulator run, built from what the orchestrator observed.

Each function here fills one group of fields: the assignment (paths, cost,
feasibility), the per-robot counters and their totals, the live robots and the checker
fields for runs with crashes (``conflict_free``, ``all_tasks_owned_by_live``), the fault
log and timings, process resources, the optimum with percent optimality
(``swarm.percent_optimality``; over the survivors too when robots died) and the
comparison with the in-process synchronous engine. ``summary`` prints a results dict.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

from robot_agent.net import read_proc_status
from swarm.files import write_json_atomic
from swarm.metrics import percent_optimality
from swarm.jsonable import json_default, strict
from swarm.world import World

from .monitor import SNAPSHOT_S

#: per-robot counters summed into ``total_<name>``
TOTALS = ("messages_sent", "messages_received", "messages_dropped", "messages_lost",
          "messages_link_in", "messages_resent")


def write_json(path: Path, obj) -> None:
    write_json_atomic(path, strict(obj), indent=2, default=json_default, allow_nan=False)


def final_paths(paths, latest: dict, n: int) -> list[list[int]]:
    """The declared paths, else each robot's newest (empty for robots never heard)."""
    if paths:
        return [list(p) for p in paths]
    if latest:
        return [list(latest[i].path()) if i in latest else [] for i in range(n)]
    return []


def assignment(world: World, paths: list) -> dict:
    complete = len(paths) == world.n_robots
    return {"paths": paths, "cost": world.team_cost(paths) if complete else float("nan"),
            "feasible": complete and not world.check_paths(paths)}


def robot_rows(n: int, final: dict, latest: dict, procs: dict, exit_codes: dict) -> list[dict]:
    """One row per robot: its counters from its final (else newest) state, its process."""
    rows = []
    for i in range(n):
        f = final.get(i) or latest.get(i)
        c = f.counters() if f is not None else {}
        p = procs.get(i)
        rows.append({
            "id": i, "pid": c.get("pid") or (p.pid if p else None),
            **{k: c.get(k, 0) for k in ("messages_sent", "messages_received", "messages_dropped",
                                        "messages_invalid", "messages_stale", "messages_lost",
                                        "messages_link_in", "messages_resent", "activations",
                                        "period_ms_max")},
            "peak_rss_kb": c.get("vmhwm_kb") or None,
            "cpu_ready_s": c.get("cpu_ready_ms", 0) / 1000.0, "cpu_s": c.get("cpu_ms", 0) / 1000.0,
            "final_state": i in final,
            "last_iteration": f.iteration if f is not None else None,
            "spawned": p is not None, "exit_code": exit_codes.get(i),
        })
    return rows


def totals(robots: list[dict]) -> dict:
    return {f"total_{k}": sum(r.get(k) or 0 for r in robots) for k in TOTALS}


def liveness(world: World, paths: list, live: list[int]) -> dict:
    """Which robots survived, and whether the survivors' paths are a valid assignment."""
    n = world.n_robots
    out = {"live_robots": live, "crashed_robots": sorted(set(range(n)) - set(live))}
    if len(paths) == n:
        owned = [j for i in live for j in paths[i]]
        out["conflict_free"] = (len(owned) == len(set(owned))
                                and not world.check_paths(paths, complete=False))
        out["all_tasks_owned_by_live"] = set(owned) == set(range(world.n_tasks)) and all(
            not paths[i] for i in range(n) if i not in live)
    else:
        out["conflict_free"] = out["all_tasks_owned_by_live"] = False
    return out


def stable_after_convergence(converged: bool, paths: list, final: dict, live: list[int], n: int):
    """An outside check of the robots' own convergence detection: the paths they held
    when they exited (final states) equal the declared ones."""
    if not (converged and len(paths) == n):
        return None
    return all(list(final[i].path()) == paths[i] for i in live if i in final)


def fault_fields(nemesis, spec, t_start, t_end, last_change_t, converged: bool) -> dict:
    """What the nemesis did and when, and how long the robots took after it."""
    scheduled = bool(nemesis.actions)
    t_fault = (t_start + nemesis.last_at) if (t_start and scheduled) else t_start
    return {
        "faults": nemesis.log,
        "scheduled_faults": [{"at": f.at, "what": f.what, "targets": f.targets,
                              "duration": f.duration, "link": dict(f.link) or None}
                             for f in nemesis.faults],
        "links": spec.links,
        "period_s": spec.period_s,
        "last_fault_s": nemesis.last_at if scheduled else None,
        "time_to_converge_after_last_fault_s":
            max(0.0, t_end - t_fault) if (converged and t_fault) else None,
        "last_change_after_last_fault_s":
            max(0.0, last_change_t - t_fault) if (last_change_t and t_fault) else None,
    }


def resources(robots: list[dict]) -> dict:
    """CPU and memory of the robots (from their states) and of this process."""
    rss = [r["peak_rss_kb"] for r in robots if r["peak_rss_kb"]]
    tm = os.times()
    return {
        "robot_cpu_ready_s_mean": sum(r["cpu_ready_s"] for r in robots) / max(1, len(robots)),
        "robot_peak_rss_kb": {"max": max(rss), "mean": sum(rss) / len(rss)} if rss else None,
        "orchestrator": {"pid": os.getpid(), **read_proc_status()},
        "cpu_s": {"orchestrator_user": tm.user, "orchestrator_system": tm.system,
                  "robots_user": tm.children_user, "robots_system": tm.children_system},
    }


def cpu_seconds(res: dict) -> dict[str, float]:
    """The robots' and the orchestrator's CPU seconds (user + system) of a results.json."""
    cpu = res.get("cpu_s") or {}
    return {who: cpu.get(f"{who}_user", 0.0) + cpu.get(f"{who}_system", 0.0)
            for who in ("robots", "orchestrator")}


def optimum(world: World, res: dict, time_limit_s: float | None) -> dict:
    """The MILP optimum and percent optimality of ``res`` (which has the assignment and
    liveness fields). Percent optimality only against a proven optimum; otherwise
    ``percent_of_bound`` against a certified lower bound (``optimal_cost`` is then the
    best incumbent). With crashed robots also the optimum over the survivors."""
    from swarm import optimal
    cost, feasible, live = res["cost"], res["feasible"], res["live_robots"]
    out: dict = {}
    try:
        t_opt = time.monotonic()
        limit = {} if time_limit_s is None else {"time_limit": time_limit_s}
        opt = optimal(world, **limit)
        out["optimal_s"] = time.monotonic() - t_opt
        out["optimal_cost"] = opt.cost
        out["optimal_status"] = opt.status
        lb = opt.cost if opt.status == "optimal" else opt.extra.get("lower_bound")
        out["optimal_lower_bound"] = lb
        if feasible and opt.status == "optimal":
            out["percent_optimality"] = percent_optimality(cost, opt.cost)
        out["percent_of_bound"] = (percent_optimality(cost, lb)
                                   if feasible and lb is not None and lb > 0 else None)
        if len(live) == world.n_robots or not live:
            out["optimal_cost_live"] = opt.cost
        else:
            try:
                sub = world.subset(robots=live)
            except ValueError:     # the survivors cannot do every task (capabilities)
                sub = None
            out["optimal_cost_live"] = None if sub is None else optimal(sub, **limit).cost
        out["percent_optimality_live"] = (
            percent_optimality(cost, out["optimal_cost_live"])
            if res["all_tasks_owned_by_live"] and res["conflict_free"] else None)
    except Exception as exc:
        out["optimal_error"] = str(exc)
    return out


def engine_comparison(world: World, spec, res: dict, arrivals=None) -> dict:
    """The in-process synchronous engine on the same world (and the same arrivals), and
    whether this run matches it (paths, iterations, convergence)."""
    try:
        from swarm.engine import run_sync
        eng = run_sync(world, spec.algorithm, max_iterations=spec.max_iterations, params=spec.params,
                       arrivals=arrivals or None)
        engine = {"paths": [list(p) for p in eng.paths], "iterations": eng.iterations,
                  "converged": eng.converged, "cost": eng.cost, "wall_s": eng.wall_s}
        return {"engine": engine,
                "matches_engine": (engine["paths"] == res["paths"]
                                   and eng.iterations == res["iterations"]
                                   and eng.converged == res["converged"])}
    except Exception as exc:
        return {"engine_error": str(exc)}


def allocation_figure(world: World, res: dict, folder: Path) -> Path | None:
    """``allocation.png`` beside results.json: the final routes, cost and percent
    optimality, so every run leaves a picture without opening Rerun."""
    if res.get("paths") is None or world.n_robots > 1000:
        return None
    from swarm.plots import route_figure
    title = f"{res['run']}: {res['algorithm']}, {res['status']}"
    cost, pct = res.get("cost"), res.get("percent_optimality")
    if cost is not None and math.isfinite(cost):
        how = f"{pct:.1f} % optimal" if pct is not None else "optimum not proven"
        title += f"\ncost {cost:.2f} ({how}), {res['iterations']} iterations"
    live = res.get("live_robots")
    lost = [] if live is None else sorted(set(range(world.n_robots)) - set(live))
    return route_figure(world, res["paths"], title, folder, "allocation", lost=lost, formats=("png",))[0]


def _engine_verdict(res: dict) -> str:
    """Whether the run matches the in-process engine, or why that is not asked."""
    if res["matches_engine"] is not None:
        return "yes" if res["matches_engine"] else "NO"
    if res["mode"] == "async":
        return "not compared (asynchronous: robots act on their own clocks, no synchronous reference)"
    if res.get("engine_error"):
        return f"not compared ({res['engine_error']})"
    if res["status"] != "converged":
        return "not compared (the run did not converge)"
    return "not compared (crashed or restarted robots: the synchronous engine has no such reference)"


def summary(res: dict) -> str:
    lines = []
    eng = res.get("engine") or {}
    fmt = lambda v, f="{:.3f}": "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f.format(v)
    lines.append(f"run {res['run']}: {res['status'].upper()}"
                 + (f" ({res['reason']})" if res.get("reason") else ""))
    lines.append(f"  {res['algorithm']}, {res['n_robots']} robot processes, {res['n_tasks']} tasks, "
                 f"{'complete' if res['complete_graph'] else 'non-complete'} graph, mode {res['mode']}")
    rows = [("iterations", str(res["iterations"]), str(eng.get("iterations", "-"))),
            ("cost", fmt(res["cost"]), fmt(eng.get("cost"))),
            ("optimal cost", fmt(res["optimal_cost"]), ""),
            ("% optimal", fmt(res["percent_optimality"], "{:.2f}"), ""),
            *([("% of bound", fmt(res.get("percent_of_bound"), "{:.2f}"),
                f"({res['optimal_status']})")] if res.get("optimal_status") not in (None, "optimal") else []),
            ("ready (s)", fmt(res["ready_s"], "{:.2f}"), ""),
            ("converge (s)", fmt(res["converge_s"], "{:.2f}"), fmt(eng.get("wall_s"), "{:.3f}")),
            ("wall (s)", fmt(res["wall_s"], "{:.2f}"), "")]
    lines.append(f"  {'':<14} {'emulator':>12} {'in-process':>12}")
    lines += [f"  {a:<14} {b:>12} {c:>12}" for a, b, c in rows]
    lines.append(f"  matches in-process engine: {_engine_verdict(res)}")
    if res["mode"] == "async" and res.get("recorded_iterations") is not None:
        lines.append(f"  asynchronous: iterations count robot activations; the recording's timeline "
                     f"holds {res['recorded_iterations']} snapshots of the team, taken every {SNAPSHOT_S:g} s at most")
    robots = res["robots"]
    tot = lambda k: sum(r[k] or 0 for r in robots)
    rss = res.get("robot_peak_rss_kb")
    lines.append(f"  messages: sent {tot('messages_sent')}, received {tot('messages_received')}, "
                 f"dropped {tot('messages_dropped')} (invalid {tot('messages_invalid')})"
                 + (f"; robot peak RSS max {rss['max'] / 1024:.1f} MB, mean {rss['mean'] / 1024:.1f} MB" if rss else ""))
    if len(robots) <= 20:
        lines.append(f"  {'robot':>5} {'pid':>8} {'sent':>6} {'recv':>7} {'drop':>5} {'RSS MB':>7}  path")
        for r, p in zip(robots, res["paths"] or [[]] * len(robots)):
            rs = f"{r['peak_rss_kb'] / 1024:.1f}" if r["peak_rss_kb"] else "-"
            lines.append(f"  {r['id']:>5} {r['pid'] or '-':>8} {r['messages_sent']:>6} "
                         f"{r['messages_received']:>7} {r['messages_dropped']:>5} {rs:>7}  "
                         f"{' -> '.join(f't{j}' for j in p) or '(idle)'}")
    return "\n".join(lines)
