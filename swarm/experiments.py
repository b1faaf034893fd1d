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

import csv
import fcntl
import hashlib
import io
import json
import math
import os
import random
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

RESULT_COLUMNS = (
    "sweep", "variant", "size", "n_tasks", "world", "seed", "algorithm", "cost",
    "optimal_cost", "percent_optimality", "iterations", "iterations_per_robot", "converged",
    "time_s", "optimal_s", "optimal_status",
)

_INT_COLS = ("size", "n_tasks", "world", "seed", "iterations")
_FLOAT_COLS = ("cost", "optimal_cost", "percent_optimality", "iterations_per_robot",
               "time_s", "optimal_s")

DEFAULT_MAX_ITERATIONS = 10_000

# Which keys each section accepts (strict validation).
_SECTIONS = {
    "sweep": {"name", "variant", "sizes", "worlds", "seed", "algorithms", "reference",
              "max_iterations", "sample_size", "optimal_time_limit"},
    "world": {"side", "tasks", "tasks_per_robot", "max_tasks"},
    "network": {"graph", "comm_range"},
    "links": {"drop"},
}


def _user_error(msg: str) -> Exception:
    from .cli import UserError
    return UserError(msg)


# ------------------------------------------------------------------------------------
# the sweep file
# ------------------------------------------------------------------------------------

@dataclass
class Sweep:
    """A validated sweep file."""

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
    world: dict = field(default_factory=dict)      # normalised generator parameters
    network: dict = field(default_factory=dict)    # graph, comm_range
    links: dict = field(default_factory=dict)      # drop (0 only: ideal links)
    source: str = ""

    def fingerprint(self) -> dict:
        """What every finished row depends on; a resume with a different one is refused.
        (sizes, worlds, algorithms and reference may change: rows are keyed.)"""
        return {"variant": self.variant, "seed": self.seed, "world": self.world,
                "network": self.network, "links": self.links,
                "max_iterations": self.max_iterations,
                "optimal_time_limit": self.optimal_time_limit}

    def to_dict(self) -> dict:
        return asdict(self)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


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
    from . import algorithms
    from .graphs import GRAPH_KINDS

    def err(key: str, msg: str):
        return _user_error(f"{source}: {key}: {msg}")

    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise err(f"[{unknown[0]}]", f"unknown section; expected one of "
                  f"{', '.join('[' + s + ']' for s in _SECTIONS)}")
    for sec in _SECTIONS:
        if sec in data and not isinstance(data[sec], dict):
            raise err(f"[{sec}]", "expected a table")
        bad = sorted(set(data.get(sec, {})) - _SECTIONS[sec])
        if bad:
            raise err(f"[{sec}] {bad[0]}", f"unknown key; expected one of "
                      f"{', '.join(sorted(_SECTIONS[sec]))}")
    if "sweep" not in data:
        raise err("[sweep]", "missing section")
    s, w, n, l = (data.get(k, {}) for k in ("sweep", "world", "network", "links"))

    def need(key):
        if key not in s:
            raise err(f"[sweep] {key}", "missing (required)")
        return s[key]

    name = need("name")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\") or name in (".", ".."):
        raise err("[sweep] name", f"expected a non-empty name without slashes, got {name!r}")
    variant = need("variant")
    if variant not in ("st", "mt"):
        raise err("[sweep] variant", f"expected \"st\" or \"mt\", got {variant!r}")
    sizes = need("sizes")
    if (not isinstance(sizes, list) or not sizes or not all(_is_int(x) and x >= 1 for x in sizes)):
        raise err("[sweep] sizes", f"expected a non-empty list of robot counts >= 1, got {sizes!r}")
    if len(set(sizes)) != len(sizes):
        raise err("[sweep] sizes", f"duplicate sizes in {sizes}")
    worlds = need("worlds")
    if not _is_int(worlds) or worlds < 1:
        raise err("[sweep] worlds", f"expected an integer >= 1 (worlds per size), got {worlds!r}")
    seed = s.get("seed", 0)
    if not _is_int(seed) or seed < 0:
        raise err("[sweep] seed", f"expected an integer >= 0, got {seed!r}")
    algs = need("algorithms")
    if not isinstance(algs, list) or not algs or not all(isinstance(a, str) for a in algs):
        raise err("[sweep] algorithms", f"expected a non-empty list of names, got {algs!r}")
    if len(set(algs)) != len(algs):
        raise err("[sweep] algorithms", f"duplicate names in {algs}")
    known = algorithms.names()
    for a in algs:
        if a not in known:
            raise err("[sweep] algorithms", f"unknown algorithm {a!r}; expected one of {', '.join(known)}")
        try:
            alg_variants = algorithms.get(a).variants
        except (ImportError, OSError, RuntimeError) as exc:   # registered, not usable here
            raise err("[sweep] algorithms", f"algorithm {a!r} is not available ({exc})") from None
        if variant not in alg_variants:
            raise err("[sweep] algorithms", f"algorithm {a!r} solves {'/'.join(alg_variants)} "
                      f"worlds, not {variant!r}")
    reference = s.get("reference", algs[0])
    if reference not in algs:
        raise err("[sweep] reference", f"must be one of the sweep's algorithms {algs}, got {reference!r}")
    max_it = s.get("max_iterations", DEFAULT_MAX_ITERATIONS)
    if not _is_int(max_it) or max_it < 1:
        raise err("[sweep] max_iterations", f"expected an integer >= 1, got {max_it!r}")
    sample = s.get("sample_size", 15 if 15 in sizes else sizes[0])
    if not _is_int(sample) or sample not in sizes:
        raise err("[sweep] sample_size", f"expected one of the sizes {sizes}, got {sample!r}")
    tl = s.get("optimal_time_limit")
    if tl is not None and (not _is_num(tl) or tl <= 0):
        raise err("[sweep] optimal_time_limit", f"expected seconds > 0, got {tl!r}")

    # [world]
    from .world import MT_DEFAULT_MAX_TASKS, MT_SIDES, MT_TASKS_PER_ROBOT, ST_SIDE
    side = w.get("side", ST_SIDE if variant == "st" else list(MT_SIDES))
    if _is_num(side):
        if side <= 0:
            raise err("[world] side", f"must be > 0, got {side!r}")
        side = float(side)
    elif (isinstance(side, list) and len(side) == 2 and all(_is_num(x) for x in side)
          and 0 < side[0] <= side[1]):
        side = [float(side[0]), float(side[1])]
    else:
        raise err("[world] side", f"expected a number > 0 or [low, high] with 0 < low <= high, got {side!r}")
    world: dict = {"side": side}
    if variant == "st":
        for key in ("tasks_per_robot",):
            if key in w:
                raise err(f"[world] {key}", "only for variant \"mt\"")
        mt = w.get("max_tasks", 1)
        if mt != 1:
            raise err("[world] max_tasks", f"the ST-SR-IA variant has L_t = 1, got {mt!r}")
        tasks = w.get("tasks")
        if tasks is not None:
            if not _is_int(tasks) or tasks < 1:
                raise err("[world] tasks", f"expected an integer >= 1, got {tasks!r}")
            small = [x for x in sizes if x < tasks]
            if small:
                raise err("[world] tasks", f"{tasks} tasks need at least {tasks} robots "
                          f"(L_t = 1), but sizes include {small[0]}")
        world["tasks"] = tasks   # None: N_t = N_r
    else:
        if "tasks" in w:
            raise err("[world] tasks", "only for variant \"st\"; use tasks_per_robot for \"mt\"")
        mt = w.get("max_tasks", MT_DEFAULT_MAX_TASKS)
        if not _is_int(mt) or mt < 1:
            raise err("[world] max_tasks", f"expected an integer >= 1, got {mt!r}")
        tpr = w.get("tasks_per_robot", list(MT_TASKS_PER_ROBOT))
        if _is_int(tpr):
            ok = 1 <= tpr <= mt
        else:
            ok = (isinstance(tpr, list) and len(tpr) == 2 and all(_is_int(x) for x in tpr)
                  and 1 <= tpr[0] <= tpr[1] <= mt)
        if not ok:
            raise err("[world] tasks_per_robot", f"expected an integer or [low, high] within "
                      f"1..max_tasks ({mt}), got {tpr!r}")
        world["tasks_per_robot"] = tpr
        world["max_tasks"] = mt

    # [network]
    graph = n.get("graph", "complete")
    if graph not in GRAPH_KINDS:
        raise err("[network] graph", f"expected one of {', '.join(GRAPH_KINDS)}, got {graph!r}")
    cr = n.get("comm_range")
    if cr is not None:
        if graph != "disk":
            raise err("[network] comm_range", "only for graph = \"disk\"")
        if not _is_num(cr) or cr <= 0:
            raise err("[network] comm_range", f"expected a range > 0, got {cr!r}")
        cr = float(cr)
    network = {"graph": graph, "comm_range": cr}

    # [links]: sweeps run over ideal links; lossy links are `swarm faults`
    drop = l.get("drop", 0)
    if not _is_num(drop) or drop != 0:
        raise err("[links] drop", f"only drop = 0 (ideal links) is accepted; for lossy links "
                  f"run `swarm faults` (got {drop!r})")
    return Sweep(name=name, variant=variant, sizes=list(sizes), worlds=worlds,
                 algorithms=list(algs), reference=reference, seed=seed, max_iterations=max_it,
                 sample_size=sample, optimal_time_limit=None if tl is None else float(tl),
                 world=world, network=network, links={"drop": 0.0}, source=source)


# ------------------------------------------------------------------------------------
# worlds, the optimum cache and one world's work
# ------------------------------------------------------------------------------------

def world_seed(sweep_seed: int, size: int, k: int) -> int:
    """The seed of world k of size N: one integer derived from (sweep seed, N, k), so
    ``swarm generate --seed <it>`` (or ``generate(..., seed=<it>)``) rebuilds the world."""
    return int(np.random.SeedSequence([sweep_seed, size, k]).generate_state(1, np.uint32)[0])


def make_world(sweep: Sweep, size: int, k: int):
    from . import graphs
    from .world import generate, generate_mt
    seed = world_seed(sweep.seed, size, k)
    w, net = sweep.world, sweep.network
    side = tuple(w["side"]) if isinstance(w["side"], list) else w["side"]
    if sweep.variant == "st":
        world = generate(size, w.get("tasks") or size, side=side, variant="st", seed=seed,
                         graph=net["graph"], comm_range=net["comm_range"])
    else:
        tpr = tuple(w["tasks_per_robot"]) if isinstance(w["tasks_per_robot"], list) else w["tasks_per_robot"]
        world = generate_mt(size, seed=seed, tasks_per_robot=tpr, side=side,
                            max_tasks=w["max_tasks"], graph=net["graph"])
        if net["graph"] == "disk" and net["comm_range"] is not None:
            world = world.with_comm(graphs.build("disk", size, positions=world.robots,
                                                 comm_range=net["comm_range"]))
    return world, seed


def world_hash(world) -> str:
    return hashlib.sha256(world.to_json().encode()).hexdigest()


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def cached_optimum(out: Path, sweep: Sweep, size: int, k: int, world) -> tuple[dict, bool]:
    """The optimum of a world, from ``optimum/<size>/<k>.json`` when its world hash matches,
    else solved (``swarm.optimal``) and stored. Returns (record, from_cache)."""
    path = out / "optimum" / str(size) / f"{k}.json"
    key = world_hash(world)
    try:
        rec = json.loads(path.read_text())
        if rec.get("world_sha256") == key and rec.get("time_limit") == sweep.optimal_time_limit:
            return rec, True
    except (OSError, ValueError):
        pass
    from . import optimal
    kwargs = {} if sweep.optimal_time_limit is None else {"time_limit": sweep.optimal_time_limit}
    res = optimal(world, **kwargs)
    rec = {"world_sha256": key, "time_limit": sweep.optimal_time_limit, "cost": res.cost,
           "status": res.status, "solver": res.solver, "solve_s": res.solve_s, "gap": res.gap,
           "paths": [list(p) for p in res.paths]}
    _atomic_write(path, json.dumps(rec) + "\n")
    return rec, False


def run_world(sweep: Sweep, out: Path, size: int, k: int, algs: list[str]) -> tuple[list[dict], bool]:
    """The unit of work: one world's optimum and every algorithm in ``algs``."""
    from . import percent_optimality, solve
    world, seed = make_world(sweep, size, k)
    opt, cached = cached_optimum(out, sweep, size, k, world)
    opt_cost = float(opt["cost"]) if opt["cost"] is not None else float("nan")
    rows = []
    for a in algs:
        r = solve(world, a, seed=seed, max_iterations=sweep.max_iterations)
        pct = percent_optimality(r.cost, opt_cost) if math.isfinite(opt_cost) else float("nan")
        rows.append({
            "sweep": sweep.name, "variant": sweep.variant, "size": size,
            "n_tasks": world.n_tasks, "world": k, "seed": seed, "algorithm": a,
            "cost": float(r.cost), "optimal_cost": opt_cost, "percent_optimality": float(pct),
            "iterations": int(r.iterations), "iterations_per_robot": r.iterations / size,
            "converged": bool(r.converged), "time_s": float(r.wall_s),
            "optimal_s": float(opt["solve_s"]), "optimal_status": opt["status"],
        })
    return rows, cached


def _run_chunk(sweep: Sweep, out: str, items: list[tuple[int, int, list[str]]]):
    return [(size, k, *run_world(sweep, Path(out), size, k, algs)) for size, k, algs in items]


# ------------------------------------------------------------------------------------
# the results table
# ------------------------------------------------------------------------------------

def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def format_rows(rows: list[dict]) -> str:
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    for r in rows:
        wr.writerow([_fmt(r[c]) for c in RESULT_COLUMNS])
    return buf.getvalue()


def parse_row(fields: list[str]) -> dict:
    """One CSV record as typed values; ValueError if it is malformed."""
    if len(fields) != len(RESULT_COLUMNS):
        raise ValueError(f"expected {len(RESULT_COLUMNS)} fields, got {len(fields)}")
    row: dict = dict(zip(RESULT_COLUMNS, fields))
    for c in _INT_COLS:
        row[c] = int(row[c])
    for c in _FLOAT_COLS:
        row[c] = float(row[c])
    if row["converged"] not in ("true", "false"):
        raise ValueError(f"converged: {row['converged']!r}")
    row["converged"] = row["converged"] == "true"
    if not row["algorithm"] or not row["optimal_status"]:
        raise ValueError("empty algorithm or optimal_status")
    return row


def read_results(path: str | Path, *, repair: bool = False) -> tuple[list[dict], int]:
    """Read a results table. Returns (rows, dropped): rows are typed and unique by
    (size, world, algorithm) (the first one wins); a malformed or truncated line (an
    interrupted write leaves the last line without its newline) is dropped. With
    ``repair``, the file is rewritten atomically when anything was dropped, so that the
    next append starts on a clean line."""
    path = Path(path)
    text = path.read_text()
    if not text:
        return [], 0
    lines = text.split("\n")
    complete, tail = lines[:-1], lines[-1]    # tail is "" when the file ends with "\n"
    dropped = 1 if tail else 0
    if not complete:
        header = None
    else:
        header = next(csv.reader([complete[0]]))
    if header is None or tuple(header) != RESULT_COLUMNS:
        if header is None and repair:
            path.write_text("")
            return [], dropped
        raise _user_error(f"{path}: not a results table of this version (header "
                          f"{header!r}; expected {','.join(RESULT_COLUMNS)})")
    rows, seen = [], set()
    for line in complete[1:]:
        if not line:
            dropped += 1
            continue
        try:
            row = parse_row(next(csv.reader([line])))
        except (ValueError, StopIteration, csv.Error):
            dropped += 1
            continue
        key = (row["size"], row["world"], row["algorithm"])
        if key in seen:
            dropped += 1
            continue
        seen.add(key)
        rows.append(row)
    if repair and dropped:
        _atomic_write(path, ",".join(RESULT_COLUMNS) + "\n" + format_rows(rows))
    return rows, dropped


# ------------------------------------------------------------------------------------
# the sweep runner
# ------------------------------------------------------------------------------------

def run_sweep(sweep: Sweep, out: Path, *, workers: int | None = None, progress: bool = True,
              log=print) -> dict:
    """Run (or resume) a sweep into ``out``; returns counters. One sweep at a time may
    write to a folder (an exclusive lock on ``out/.lock``)."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "a+") as lock:
        try:
            fcntl.flock(lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.seek(0)
            holder = lock.read().strip() or "?"
            raise _user_error(f"{out}: another sweep (pid {holder}) is writing to this folder; "
                              f"wait for it or choose another --out") from None
        lock.seek(0)
        lock.truncate()
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        return _run_sweep_locked(sweep, out, workers=workers, progress=progress, log=log)


def _run_sweep_locked(sweep: Sweep, out: Path, *, workers, progress, log) -> dict:
    meta_path = out / "sweep.json"
    if meta_path.exists():
        try:
            old = json.loads(meta_path.read_text())
        except ValueError:
            old = None
        if old is not None and old.get("fingerprint") != sweep.fingerprint():
            raise _user_error(
                f"{out}: holds results of a different sweep (generator, network, seed or "
                f"limits differ from {sweep.source}); choose another --out or remove the folder")
    _atomic_write(meta_path, json.dumps({"sweep": sweep.to_dict(), "fingerprint": sweep.fingerprint()},
                                        indent=1) + "\n")
    # the sample world for the report's route plots
    sample, sample_seed = make_world(sweep, sweep.sample_size, 0)
    sample_data = sample.to_dict()
    sample_data["meta"] = dict(sample_data.get("meta", {}), sweep=sweep.name,
                               size=sweep.sample_size, world=0, seed=sample_seed)
    _atomic_write(out / "sample_world.json", json.dumps(sample_data) + "\n")

    table = out / "results.csv"
    done: dict[tuple[int, int], set[str]] = {}
    dropped = 0
    if table.exists():
        rows, dropped = read_results(table, repair=True)
        for r in rows:
            done.setdefault((r["size"], r["world"]), set()).add(r["algorithm"])
    if not table.exists() or table.stat().st_size == 0:
        table.write_text(",".join(RESULT_COLUMNS) + "\n")
    todo = []
    for size in sweep.sizes:
        for k in range(sweep.worlds):
            missing = [a for a in sweep.algorithms if a not in done.get((size, k), set())]
            if missing:
                todo.append((size, k, missing))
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
        for size, k, rows, cached in results:
            fh.write(format_rows(rows))
            fh.flush()
            counters["worlds_run"] += 1
            counters["rows_written"] += len(rows)
            counters["optimum_cached" if cached else "optimum_solved"] += 1
            bar.update(1)

    with open(table, "a", newline="") as fh:
        try:
            if workers == 1 or len(todo) <= 1:
                for item in todo:
                    record(_run_chunk(sweep, str(out), [item]), fh)
            else:
                chunks = _chunks(todo)
                with ProcessPoolExecutor(max_workers=workers) as pool:
                    futures = [pool.submit(_run_chunk, sweep, str(out), c) for c in chunks]
                    try:
                        for fut in as_completed(futures):
                            record(fut.result(), fh)
                    except BaseException:
                        for f in futures:
                            f.cancel()
                        raise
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
        if args.worlds < 1:
            raise _user_error(f"--worlds: expected an integer >= 1, got {args.worlds}")
        sweep.worlds = args.worlds
    if args.workers is not None and args.workers < 1:
        raise _user_error(f"--workers: expected an integer >= 1, got {args.workers}")
    out = Path(args.out) if args.out else Path("runs") / sweep.name
    c = run_sweep(sweep, out, workers=args.workers, progress=not args.quiet)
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
    p.add_argument("sweep", metavar="SWEEP.toml")
    p.add_argument("--out", "-o", default=None, help="output folder (default runs/<sweep name>/)")
    p.add_argument("--workers", "-j", type=int, default=None, help="processes (default: CPU count)")
    p.add_argument("--worlds", type=int, default=None, help="worlds per size (overrides the file)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)

    p = subparsers.add_parser("report", help="figures, statistics and report.md from a results table")
    p.add_argument("results", metavar="RESULTS_DIR_OR_CSV")
    p.add_argument("--out", "-o", default=None, help="output folder (default <results dir>/report/)")
    p.add_argument("--reference", default=None,
                   help="algorithm the others are tested against (default: the sweep's reference)")
    p.add_argument("--no-routes", action="store_true", help="skip the sample world's route plots")
    p.set_defaults(func=cmd_report)
