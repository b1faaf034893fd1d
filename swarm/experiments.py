"""Paired experiment sweeps: ``swarm sweep SWEEP.toml`` and ``swarm report RESULTS``.

A sweep runs every listed algorithm on the SAME random worlds (world ``k`` of size ``N``
is generated from a seed derived from ``(sweep seed, N, k)``), computes the exact optimum
once per world (cached on disk, keyed by a hash of the world itself, so that changing the
generator invalidates it), and appends one row per world and algorithm to a tidy CSV
table, world by world, so that an interrupted sweep resumes where it stopped.

Output folder (default ``runs/<sweep name>/``)::

    sweep.json              the validated sweep (what was run, and the resume fingerprint)
    results.csv             one row per (size, world, algorithm); columns: RESULT_COLUMNS
    optimum/<size>/<k>.json the cached optimum of world k of that size
    sample_world.json       one world (World JSON) for the report's route plots

The sweep file format is documented in ``scenarios/experiments/README.md``.
"""

from __future__ import annotations

import json
import os
import random
import time
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from . import config
from .config import show
from .engine import DEFAULT_MAX_ITERATIONS
from .errors import UserError
from .files import FolderBusy, folder_lock, write_json_atomic
from .metrics import percent_optimality
from .options import SEED_MAX, count
from .executors import add_executor_options, completed, executor_options, runs_here
from . import arrivals as arrivals_
from .results import (ARRIVALS_FILE, RESULT_COLUMNS, STATIC_SUFFIX, append_arrivals, format_rows,
                      optimum_path, read_results, world_hash)
from .world import VARIANTS

SECTIONS = ("sweep", "world", "network", "links", "faults", "arrivals")
SWEEP_KEYS = ("name", "variant", "sizes", "worlds", "seed", "algorithms", "reference",
              "max_iterations", "sample_size", "optimal_time_limit")
#: A sweep draws every world: its robot counts come from ``[sweep] sizes``.
WORLD_KEYS = tuple(k for k in config.WORLD_KEYS
                   if k not in ("robots", "robot_positions", "task_positions", "file"))


def _user_error(msg: str) -> Exception:
    return UserError(msg)


# ------------------------------------------------------------------------------------
# the sweep file
# ------------------------------------------------------------------------------------

@dataclass
class Sweep:
    """A validated sweep file; ``world.robots`` is None (each size gives it)."""

    name: str
    variant: str
    sizes: list[int]
    worlds: int
    algorithms: list[str]
    reference: str
    seed: int = 0
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    sample_size: int = 0
    optimal_time_limit: float | None = None
    world: config.WorldSpec = field(default_factory=config.WorldSpec)
    network: config.NetworkSpec = field(default_factory=config.NetworkSpec)
    links: config.LinksConfig = field(default_factory=config.LinksConfig)
    faults: list = field(default_factory=list)    # config.FaultSpec entries
    arrivals: list = field(default_factory=list)  # swarm.arrivals entries (iterations)
    source: str = ""

    def fingerprint(self) -> dict:
        """What every finished row depends on; a resume with a different one is refused.
        (sizes, worlds, algorithms and reference may change: rows are keyed.)"""
        out = {"variant": self.variant, "seed": self.seed, "world": _world_dict(self.world),
               "network": _network_dict(self.network), "links": {"drop": self.links.drop},
               "max_iterations": self.max_iterations,
               "optimal_time_limit": self.optimal_time_limit}
        if self.arrivals:
            out["arrivals"] = self.arrivals
        return out

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out.update(world=_world_dict(self.world), network=_network_dict(self.network),
                   links=self.links.config(), faults=[asdict(f) for f in self.faults])
        return out


def _world_dict(ws: config.WorldSpec) -> dict:
    """The generator's parameters as plain JSON (the fingerprint's and sweep.json's)."""
    side = ws.effective_side
    out: dict = {"side": list(side) if isinstance(side, tuple) else side}
    if ws.variant == "st" or ws.tasks is not None:
        out["tasks"] = ws.tasks     # None: N_t = N_r
    else:
        per = ws.effective_tasks_per_robot
        out["tasks_per_robot"] = list(per) if isinstance(per, tuple) else per
    if ws.variant == "mt":
        out["max_tasks"] = ws.effective_max_tasks
    if ws.robot_types is not None:
        out["robot_types"] = [{"speed": s, "tasks": list(can)} for s, can in ws.robot_types]
        out["task_types"] = list(ws.task_types)
    return out


def _network_dict(net: config.NetworkSpec) -> dict:
    """``p`` only where set: a file that does not set it keeps the fingerprint it had."""
    out = {"graph": net.graph, "comm_range": net.comm_range}
    if net.p != config.NetworkSpec.p:
        out["p"] = net.p
    return out


def load_sweep(path: str | Path) -> Sweep:
    """Read and strictly validate a sweep file; a UserError names the file and the key."""
    path = Path(path)
    src = str(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise _user_error(f"{src}: cannot read sweep file ({exc.strerror})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise _user_error(f"{src}: invalid TOML: {exc}") from None
    return parse_sweep(data, source=src)


def parse_sweep(data: dict, source: str = "sweep") -> Sweep:
    """Validate a parsed sweep file: ``[sweep]`` here, the shared sections by ``swarm.config``."""
    from .cli import UserError

    c = config.Checker(source, UserError)
    c.sections(data, SECTIONS, {"run": f"a run scenario: `swarm run {source}`, not `swarm sweep`"})
    if "sweep" not in data:
        c.fail("[sweep]", "missing section")
    s = c.table(data, "sweep", SWEEP_KEYS)
    variant = _variant(c, data)
    sizes = _sizes(c, s)
    world = config.parse_world(c, data, keys=WORLD_KEYS, variant=variant)
    for n in sizes:
        config.check_capacity(c, world, n)
    algs = _algorithms(c, s, variant, world.heterogeneous)
    reference = s.get("reference", algs[0])
    if reference not in algs:
        c.fail("[sweep] reference", f"must be one of the sweep's algorithms {algs}, got {show(reference)}")
    sample = s.get("sample_size", 15 if 15 in sizes else sizes[0])
    if isinstance(sample, bool) or sample not in sizes:
        c.fail("[sweep] sample_size", f"expected one of the sizes {sizes}, got {show(sample)}")
    tl = s.get("optimal_time_limit")
    return Sweep(name=_name(c, s), variant=variant, sizes=sizes,
                 worlds=c.integer("[sweep] worlds", _need(c, s, "worlds"), lo=1),
                 algorithms=algs, reference=reference,
                 seed=c.integer("[sweep] seed", s.get("seed", 0), lo=0, hi=SEED_MAX),
                 max_iterations=c.integer("[sweep] max_iterations",
                                          s.get("max_iterations", DEFAULT_MAX_ITERATIONS), lo=1),
                 sample_size=sample,
                 optimal_time_limit=None if tl is None else c.positive("[sweep] optimal_time_limit", tl),
                 world=world, network=config.parse_network(c, data),
                 links=config.parse_links(c, data, min(sizes)),
                 faults=config.parse_faults(c, data, min(sizes)),
                 arrivals=config.parse_arrivals(c, data, timed=False), source=source)


def _need(c: config.Checker, s: dict, key: str):
    if key not in s:
        c.fail(f"[sweep] {key}", "missing (required)")
    return s[key]


def _name(c: config.Checker, s: dict) -> str:
    name = _need(c, s, "name")
    if not isinstance(name, str) or not name or any(ch in name for ch in "/\\") or name in (".", ".."):
        c.fail("[sweep] name", f"expected a non-empty name without slashes, got {show(name)}")
    return name


def _variant(c: config.Checker, data: dict) -> str:
    """``[sweep] variant``, or ``[world] variant`` (both: they must agree)."""
    s, w = data["sweep"], data.get("world", {})
    w = w if isinstance(w, dict) else {}
    if "variant" not in s:
        if "variant" not in w:
            c.fail("[sweep] variant", "missing (required, here or as [world] variant)")
        return c.choice("[world] variant", w["variant"], VARIANTS)
    variant = c.choice("[sweep] variant", s["variant"], VARIANTS)
    if "variant" in w and w["variant"] != variant:
        c.fail("[world] variant", f"is {show(w['variant'])} but [sweep] variant is {variant!r}")
    return variant


def _sizes(c: config.Checker, s: dict) -> list[int]:
    sizes = _need(c, s, "sizes")
    if not isinstance(sizes, list) or not sizes:
        c.fail("[sweep] sizes", f"expected a non-empty list of robot counts >= 1, got {show(sizes)}")
    sizes = [c.integer(f"[sweep] sizes[{k}]", x, lo=1) for k, x in enumerate(sizes)]
    if len(set(sizes)) != len(sizes):
        c.fail("[sweep] sizes", f"duplicate sizes in {sizes}")
    return sizes


def _algorithms(c: config.Checker, s: dict, variant: str, heterogeneous: bool) -> list[str]:
    algs = _need(c, s, "algorithms")
    if not isinstance(algs, list) or not algs:
        c.fail("[sweep] algorithms", f"expected a non-empty list of names, got {show(algs)}")
    algs = [config.algorithm_name(c, "[sweep] algorithms", a, variant, require_import=True,
                                  heterogeneous=heterogeneous) for a in algs]
    if len(set(algs)) != len(algs):
        c.fail("[sweep] algorithms", f"duplicate names in {algs}")
    return algs


def _check_runnable(sweep: Sweep) -> None:
    """A sweep runs the synchronous engine: ideal links and no faults."""
    hint = ("a sweep runs the synchronous engine over ideal links; lossy links and faults are "
            "the fault-injection experiments of `swarm faults`")
    ideal = config.LinksConfig()
    bad = [k for k in config.LINK_KEYS if getattr(sweep.links, k) != getattr(ideal, k)]
    if bad:
        raise _user_error(f"{sweep.source}: [links] {bad[0]}: {hint} "
                          f"(got {getattr(sweep.links, bad[0])!r})")
    if not sweep.links.ideal:
        raise _user_error(f"{sweep.source}: [links.overrides]: {hint}")
    if sweep.faults:
        raise _user_error(f"{sweep.source}: [[faults]]: {hint}")


# ------------------------------------------------------------------------------------
# worlds, the optimum cache and one world's work
# ------------------------------------------------------------------------------------

def world_seed(sweep_seed: int, size: int, k: int) -> int:
    """The seed of world k of size N: one integer derived from (sweep seed, N, k), so
    ``swarm generate --seed <it>`` (or ``generate(..., seed=<it>)``) rebuilds the world."""
    return int(np.random.SeedSequence([sweep_seed, size, k]).generate_state(1, np.uint32)[0])


def make_world(sweep: Sweep, size: int, k: int):
    """World k of size N, drawn by ``swarm.config.draw_world`` as a scenario draws its own."""
    seed = world_seed(sweep.seed, size, k)
    return config.draw_world(replace(sweep.world, robots=size), sweep.network, seed), seed


def final_world(sweep: Sweep, world, seed):
    """The world with the sweep's arrivals added (the world itself without any)."""
    if not sweep.arrivals:
        return world
    return arrivals_.grown(world, arrivals_.parse(sweep.arrivals, world, seed=seed))


def read_cached_optimum(out: Path, size: int, k: int) -> dict | None:
    """World k's stored optimum record (``optimum/<size>/<k>.json``), unchecked; None if absent."""
    try:
        return json.loads(optimum_path(out, size, k).read_text())
    except (OSError, ValueError):
        return None


def optimum_for(sweep: Sweep, world, cached: dict | None) -> tuple[dict, bool]:
    """The optimum record of ``world``: ``cached`` when it is this world's (same hash) under
    the sweep's time limit, else solved (``swarm.optimal``). Returns (record, from_cache)."""
    key = world_hash(world)
    if cached and cached.get("world_sha256") == key and cached.get("time_limit") == sweep.optimal_time_limit:
        return cached, True
    from . import optimal
    kwargs = {} if sweep.optimal_time_limit is None else {"time_limit": sweep.optimal_time_limit}
    res = optimal(world, **kwargs)
    return {"world_sha256": key, "time_limit": sweep.optimal_time_limit, "cost": res.cost,
            "status": res.status, "solver": res.solver, "solve_s": res.solve_s, "gap": res.gap,
            "paths": [list(p) for p in res.paths]}, False


def run_world(sweep: Sweep, size: int, k: int, algs: list[str],
              cached: dict | None = None) -> tuple[list[dict], dict, bool]:
    """The unit of work: one world's optimum and every algorithm in ``algs``. Writes
    nothing (it may run on another machine); returns (rows, optimum record, from_cache)."""
    from . import solve
    world, seed = make_world(sweep, size, k)
    final = final_world(sweep, world, seed)
    opt, from_cache = optimum_for(sweep, final, cached)    # with arrivals: the offline optimum
    opt_cost = float(opt["cost"]) if opt["cost"] is not None else float("nan")
    rows = []

    def row(a, r):
        return {
            "sweep": sweep.name, "variant": sweep.variant, "size": size,
            "n_tasks": final.n_tasks, "world": k, "seed": seed, "algorithm": a,
            "cost": float(r.cost), "optimal_cost": opt_cost,
            "percent_optimality": float(percent_optimality(r.cost, opt_cost)),
            "iterations": int(r.iterations), "iterations_per_robot": r.iterations / size,
            "converged": bool(r.converged), "time_s": float(r.wall_s),
            "optimal_s": float(opt["solve_s"]), "optimal_status": opt["status"],
        }

    for a in algs:
        if not sweep.arrivals:
            rows.append(row(a, solve(world, a, seed=seed, max_iterations=sweep.max_iterations)))
            continue
        r = solve(world, a, seed=seed, max_iterations=sweep.max_iterations, arrivals=sweep.arrivals)
        rows.append(dict(row(a, r), arrivals=r.extra["arrivals"]))
        rows.append(row(a + STATIC_SUFFIX, solve(final, a, seed=seed, max_iterations=sweep.max_iterations)))
    return rows, opt, from_cache


def _run_chunk(sweep: Sweep, items: list[tuple[int, int, list[str], dict | None]]):
    return [(size, k, *run_world(sweep, size, k, algs, cached)) for size, k, algs, cached in items]


# ------------------------------------------------------------------------------------
# the sweep runner
# ------------------------------------------------------------------------------------

def run_sweep(sweep: Sweep, out: Path, *, workers: int | None = None, progress: bool = True,
              log=print, executor: str = "local", address: str | None = None) -> dict:
    """Run (or resume) a sweep into ``out``; returns counters. One sweep at a time may
    write to a folder (an exclusive lock on ``out/.lock``), and only this process writes
    to it, whichever ``executor`` (``swarm.executors``) runs the worlds."""
    _check_runnable(sweep)
    out.mkdir(parents=True, exist_ok=True)
    try:
        with folder_lock(out):
            return _run_sweep_locked(sweep, out, workers=workers, progress=progress, log=log,
                                     executor=executor, address=address)
    except FolderBusy as exc:
        raise _user_error(f"{out}: another sweep (pid {exc.holder}) is writing to this folder; "
                          f"wait for it or choose another --out") from None


def _has_rows(table: Path) -> bool:
    if not table.exists():
        return False
    with open(table) as fh:
        return sum(1 for _ in zip(range(2), fh)) > 1       # a header and at least one row


def _check_worlds(sweep: Sweep) -> None:
    """Draw the first world of every size before anything is written, so that a
    generator the file gets wrong (a disk graph too sparse to connect) is one clear line."""
    for size in sweep.sizes:
        try:
            world, seed = make_world(sweep, size, 0)
            arrivals_.parse(sweep.arrivals, world, seed=seed)
        except ValueError as exc:
            raise _user_error(f"{sweep.source}: {exc} (size {size})") from None


def _identities(sweep: Sweep, out: Path, old: dict | None, with_rows: set[str]) -> dict[str, str]:
    """Each algorithm's ``identity`` (a learned bidder's checkpoint digest), kept in
    sweep.json; a resume whose algorithm has rows (``with_rows``) written under another
    identity is refused, since its rows would mix two versions (an algorithm without rows
    takes the new one)."""
    from . import algorithms
    now = {a: algorithms.get(a).identity() for a in sweep.algorithms}
    before = dict((old or {}).get("identities") or {})
    for a, digest in now.items():
        if a in with_rows and before.get(a, digest) != digest:
            raise _user_error(
                f"{out}: the rows of {a} were written with another checkpoint (sha256 "
                f"{before[a][:12]}, now {digest[:12]}); move its rows out of results.csv or "
                f"choose another --out")
    return {**before, **now}


def _run_sweep_locked(sweep: Sweep, out: Path, *, workers, progress, log, executor, address) -> dict:
    meta_path = out / "sweep.json"
    _check_worlds(sweep)
    # a folder whose earlier sweep wrote no row yet (it failed at once) takes the new file
    if meta_path.exists() and _has_rows(out / "results.csv"):
        try:
            old = json.loads(meta_path.read_text())
        except ValueError:
            old = None
        if old is not None and old.get("fingerprint") != sweep.fingerprint():
            raise _user_error(
                f"{out}: holds results of a different sweep (generator, network, seed or "
                f"limits differ from {sweep.source}); choose another --out or remove the folder")
    else:
        old = None
    table = out / "results.csv"
    done: dict[tuple[int, int], set[str]] = {}
    dropped = 0
    if table.exists():
        rows, dropped = read_results(table, repair=True)
        for r in rows:
            done.setdefault((r["size"], r["world"]), set()).add(r["algorithm"])
    identities = _identities(sweep, out, old, set().union(*done.values()))
    write_json_atomic(meta_path, {"sweep": sweep.to_dict(), "fingerprint": sweep.fingerprint(),
                                  "identities": identities}, indent=1)
    # the sample world for the report's route plots
    sample, sample_seed = make_world(sweep, sweep.sample_size, 0)
    sample_data = final_world(sweep, sample, sample_seed).to_dict()
    sample_data["meta"] = dict(sample_data.get("meta", {}), sweep=sweep.name,
                               size=sweep.sample_size, world=0, seed=sample_seed)
    write_json_atomic(out / "sample_world.json", sample_data)

    if not table.exists() or table.stat().st_size == 0:
        table.write_text(",".join(RESULT_COLUMNS) + "\n")
    todo = []
    for size in sweep.sizes:
        for k in range(sweep.worlds):
            missing = [a for a in sweep.algorithms if a not in done.get((size, k), set())]
            if missing:
                todo.append((size, k, missing, read_cached_optimum(out, size, k)))
    total = len(sweep.sizes) * sweep.worlds
    skipped = total - len(todo)
    log(f"sweep {sweep.name}: {len(sweep.sizes)} sizes x {sweep.worlds} worlds x "
        f"{len(sweep.algorithms)} algorithms; {skipped} worlds already done"
        + (f", {dropped} damaged/duplicate line(s) dropped" if dropped else "")
        + f"; {len(todo)} to run -> {table}")
    # random order: an honest time-left estimate, and the large worlds spread over workers
    random.Random(sweep.seed).shuffle(todo)
    workers = max(1, int(workers or os.cpu_count() or 1))
    counters = {"worlds_total": total, "worlds_skipped": skipped, "worlds_run": 0,
                "optimum_cached": 0, "optimum_solved": 0, "rows_written": 0,
                "lines_dropped": dropped}
    start = time.perf_counter()
    from tqdm import tqdm
    bar = tqdm(total=len(todo), unit="world", disable=not progress, dynamic_ncols=True,
               smoothing=0.05, desc=sweep.name)

    def record(results, fh):
        for size, k, rows, opt, cached in results:
            if not cached:
                write_json_atomic(optimum_path(out, size, k), opt)
            if sweep.arrivals:
                append_arrivals(out / ARRIVALS_FILE, rows)
            fh.write(format_rows(rows))
            fh.flush()
            counters["worlds_run"] += 1
            counters["rows_written"] += len(rows)
            counters["optimum_cached" if cached else "optimum_solved"] += 1
            bar.update(1)

    with open(table, "a", newline="") as fh:
        try:
            # in this process a world is written as soon as it is done; a pool gets chunks
            chunks = [[item] for item in todo] if runs_here(executor, workers, len(todo)) else _chunks(todo)
            for results in completed(_run_chunk, [(sweep, c) for c in chunks], executor=executor,
                                     workers=workers, address=address):
                record(results, fh)
        except ValueError as exc:       # a later world of the generator (e.g. a disconnected disk graph)
            raise _user_error(f"{sweep.source}: {exc}; the rows written so far are kept") from None
        finally:
            bar.close()
    counters["wall_s"] = time.perf_counter() - start
    return counters


def _chunks(todo: list) -> list[list]:
    """Small worlds travel in chunks (a few ms each); a chunk is about 30 robots' work."""
    chunks, cur, weight = [], [], 0
    for item in todo:
        cur.append(item)
        weight += item[0]
        if weight >= 30:
            chunks.append(cur)
            cur, weight = [], 0
    if cur:
        chunks.append(cur)
    return chunks


# ------------------------------------------------------------------------------------
# the commands
# ------------------------------------------------------------------------------------

def cmd_sweep(args) -> int:
    sweep = load_sweep(args.sweep)
    if args.worlds is not None:
        sweep.worlds = args.worlds
    out = Path(args.out) if args.out else Path("runs") / sweep.name
    where = executor_options(args)
    c = run_sweep(sweep, out, workers=args.workers, progress=not args.quiet, **where)
    print(f"sweep {sweep.name}: {c['worlds_run']} worlds run ({c['optimum_solved']} optima solved, "
          f"{c['optimum_cached']} from cache), {c['worlds_skipped']} already done, "
          f"{c['rows_written']} rows written in {c['wall_s']:.1f} s -> {out / 'results.csv'}")
    return 0


def cmd_report(args) -> int:
    from .report import write_report
    src = Path(args.results)
    if src.is_dir():
        table, folder = src / "results.csv", src
    else:
        table, folder = src, src.parent
    if not table.exists():
        raise _user_error(f"{table}: no results table (run `swarm sweep` first)")
    out = Path(args.out) if args.out else folder / "report"
    files = write_report(table, out, sweep_dir=folder, reference=args.reference,
                         routes=not args.no_routes)
    print(f"report: {len(files)} files -> {out} (see {out / 'report.md'})")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("sweep", help="run a paired experiment sweep (TOML) into a results table")
    p.add_argument("sweep", metavar="SWEEP.toml", help="sweep file (see scenarios/experiments/)")
    p.add_argument("--out", "-o", default=None, help="output folder (default runs/<sweep name>/)")
    p.add_argument("--workers", "-j", type=count(1), default=None, help="processes (default: CPU count)")
    p.add_argument("--worlds", type=count(1), default=None, help="worlds per size (overrides the file)")
    add_executor_options(p)
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)

    p = subparsers.add_parser("report", help="figures, statistics and report.md from a results table")
    p.add_argument("results", metavar="RESULTS_DIR_OR_CSV", help="a sweep folder, or its results.csv")
    p.add_argument("--out", "-o", default=None, help="output folder (default <results dir>/report/)")
    p.add_argument("--reference", default=None,
                   help="algorithm the others are tested against (default: the sweep's reference)")
    p.add_argument("--no-routes", action="store_true", help="skip the sample world's route plots")
    p.set_defaults(func=cmd_report)
