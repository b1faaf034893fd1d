"""Scenario files: TOML in, a validated ``Scenario`` out, and a resolved TOML back.

A scenario describes one emulator run: the run itself (``[run]``), the world
(``[world]``), the algorithm (``[algorithm]``), the communication graph
(``[network]``), default link faults (``[links]``), a fault schedule
(``[[faults]]``) and where the results go (``[record]``). The format is documented in
``scenarios/README.md``.

Validation is strict: an unknown section or key, a wrong type or an out-of-range value
raises ``ScenarioError`` whose message names the file, the key and what was expected,
e.g. ``scenarios/x.toml: [world] unknown key 'robot' (expected one of: variant, ...)``.

Only the standard library and ``swarm`` are imported here: no zenoh, no rerun.
"""

from __future__ import annotations

import math
import re
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm import graphs, links
from swarm.engine import DEFAULT_MAX_ITERATIONS
from swarm.world import MT_DEFAULT_MAX_TASKS, MT_SIDES, MT_TASKS_PER_ROBOT, ST_SIDE, World

MODES = ("sync", "async")
VARIANTS = ("st", "mt")
FAULT_KINDS = ("crash", "pause", "restart", "partition", "heal", "link")
LINK_KEYS = ("drop", "delay_ms", "jitter_ms", "duplicate", "reorder_window", "delay_kind", "rate_per_s")
DELAY_KINDS = ("constant", "uniform", "exponential")   # as swarm.links
SECTIONS = ("run", "world", "algorithm", "network", "links", "faults", "record")


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the file and the key."""


# -- the specification --------------------------------------------------------------------

@dataclass(frozen=True)
class RunSpec:
    name: str
    seed: int = 0
    mode: str = "sync"
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    timeout_s: float = 120.0
    period_ms: float = 50.0       # async activation period (and sync retransmission period)
    optimal_time_limit_s: float = 60.0   # the MILP optimum of the summary (never reported as optimal unproven)


@dataclass(frozen=True)
class WorldSpec:
    """How to obtain the world.

    ``tasks=None`` means N_t = N_r for "st" and the thesis' 2-4 tasks per robot (drawn from
    the seed) for "mt". ``side=None`` means 15 for "st" and a side drawn in [25, 55] for
    "mt". ``max_tasks=None`` means 1 for "st" and 4 for "mt". ``file`` is an absolute path
    (resolved against the scenario file's folder at load time).
    """

    variant: str = "st"
    robots: int | None = None
    tasks: int | None = None
    side: float | tuple[float, float] | None = None
    max_tasks: int | None = None
    robot_positions: tuple[tuple[float, float], ...] | None = None
    task_positions: tuple[tuple[float, float], ...] | None = None
    file: str | None = None

    @property
    def effective_max_tasks(self) -> int:
        if self.max_tasks is not None:
            return self.max_tasks
        return 1 if self.variant == "st" else MT_DEFAULT_MAX_TASKS

    @property
    def effective_side(self) -> float | tuple[float, float]:
        if self.side is not None:
            return self.side
        return ST_SIDE if self.variant == "st" else tuple(MT_SIDES)


@dataclass(frozen=True)
class AlgorithmSpec:
    name: str
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class NetworkSpec:
    graph: str = "complete"
    comm_range: float | None = None   # "disk": None = the smallest range that stays connected
    p: float = 0.2                    # "random": extra-edge probability


#: One link's parameters: the core's link model itself (``swarm.links.LinkSpec``), so the
#: scenario and the robots' link emulation cannot drift apart.
LinkParams = links.LinkSpec


@dataclass(frozen=True)
class LinkSpec(LinkParams):
    """Default link faults for every directed link, plus per-link overrides.

    ``overrides`` maps "A->B" (A, B robot ids or "*") to a dict of the link keys it
    changes, e.g. ``{"3->5": {"drop": 0.5}, "*->7": {"delay_ms": 40.0}}``.
    """

    overrides: dict = field(default_factory=dict)

    @property
    def default(self) -> LinkParams:
        return LinkParams(**{k: getattr(self, k) for k in LINK_KEYS})

    def for_link(self, src: int, dst: int) -> LinkParams:
        """The parameters of the directed link src -> dst, as ``swarm.links.LinkTable``
        resolves them: the most specific override wins ("A->B", then "*->B", then
        "A->*"), its keys laid over the ``[links]`` defaults."""
        values = {k: getattr(self, k) for k in LINK_KEYS}
        for key in (f"{src}->{dst}", f"*->{dst}", f"{src}->*"):
            if key in self.overrides:
                values.update(self.overrides[key])
                break
        return LinkParams(**values)

    @property
    def ideal(self) -> bool:
        """No fault on any link (the default and every override are ideal)."""
        return self.default.ideal and all(
            LinkParams(**{**{k: getattr(self, k) for k in LINK_KEYS}, **ov}).ideal
            for ov in self.overrides.values())

    def config(self) -> dict:
        """The ``[links]`` table as ``swarm.links.LinkTable.from_config`` takes it."""
        out: dict[str, Any] = {k: getattr(self, k) for k in LINK_KEYS}
        if self.overrides:
            out["overrides"] = {k: dict(v) for k, v in self.overrides.items()}
        return out

    def link_table(self, seed: int = 0):
        """A ``swarm.links.LinkTable`` for these links, seeded (per link) by ``seed``."""
        from swarm.links import LinkTable

        return LinkTable.from_config(self.config(), seed=seed)


@dataclass(frozen=True)
class FaultSpec:
    """One entry of the ``[[faults]]`` schedule.

    ``at`` is in seconds of wall time after the start signal (not iterations: in
    asynchronous mode robots have no common iteration). ``targets``:
      crash / pause / restart: a tuple of robot ids;
      partition: a tuple of groups (tuples of robot ids), or a named shape: "halves",
        "bridge" (halves joined by one link, n/2-1 <-> n/2) or "isolate:<id>" (kept as a
        string; see ``groups()`` and ``cut_links()``);
      heal: empty (heal every partition);
      link: a tuple of link keys "A->B" (default ("*->*",)), changed to ``link`` params.
    ``duration`` (seconds, optional): crash -> restart, pause -> resume, partition ->
    heal, link -> restore after that long; None = until the end (or a later fault).
    """

    at: float
    what: str
    targets: Any = ()
    duration: float | None = None
    link: dict | None = None

    def groups(self, n_robots: int) -> list[list[int]]:
        """A partition's groups, every robot in exactly one (the rest form a last group)."""
        if self.what != "partition":
            raise ValueError("groups() is for partition faults")
        if self.targets in ("halves", "bridge"):
            half = n_robots // 2
            groups = [list(range(half)), list(range(half, n_robots))]
        elif isinstance(self.targets, str) and self.targets.startswith("isolate:"):
            i = int(self.targets.split(":", 1)[1])
            groups = [[i], [k for k in range(n_robots) if k != i]]
        else:
            groups = [list(g) for g in self.targets]
            seen = {i for g in groups for i in g}
            rest = [k for k in range(n_robots) if k not in seen]
            if rest:
                groups.append(rest)
        return [g for g in groups if g]

    def cut_links(self, n_robots: int) -> list[tuple[int, int]]:
        """The directed (sender, receiver) links this partition cuts, by
        ``swarm.links.cut_links`` (so "bridge" keeps its one link between the halves)."""
        from swarm.links import cut_links

        if self.what != "partition":
            raise ValueError("cut_links() is for partition faults")
        targets = self.targets if isinstance(self.targets, str) else [list(g) for g in self.targets]
        return cut_links(targets, n_robots)


@dataclass(frozen=True)
class RecordSpec:
    """``rrd``: the recording's path (relative: inside the run folder; default
    ``<run folder>/recording.rrd``). ``out``: the run folder (relative: to the current
    directory; default ``runs/<run name>-<timestamp>``). ``serve``: also serve the
    recording to a web viewer while the run goes."""

    rrd: str | None = None
    out: str | None = None
    serve: bool = False


@dataclass(frozen=True)
class Scenario:
    path: Path | None
    run: RunSpec
    world: WorldSpec
    algorithm: AlgorithmSpec
    network: NetworkSpec
    links: LinkSpec
    faults: list = field(default_factory=list)
    record: RecordSpec = field(default_factory=RecordSpec)

    @property
    def name(self) -> str:
        return self.run.name

    def run_folder(self, out: str | Path | None = None, *, now: float | None = None) -> Path:
        """The run folder: ``out`` (CLI --out), else ``[record] out``, else
        ``runs/<name>-<YYYYmmdd-HHMMSS>``."""
        if out is not None:
            return Path(out)
        if self.record.out is not None:
            return Path(self.record.out)
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
        return Path("runs") / f"{self.run.name}-{stamp}"

    def rrd_path(self, run_folder: str | Path) -> Path:
        """Where the recording goes for a given run folder."""
        if self.record.rrd is None:
            return Path(run_folder) / "recording.rrd"
        p = Path(self.record.rrd)
        return p if p.is_absolute() else Path(run_folder) / p


# -- validation helpers -----------------------------------------------------------------

class _Checker:
    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, msg: str):
        raise ScenarioError(f"{self.source}: {where}: {msg}" if where else f"{self.source}: {msg}")

    def table(self, data: dict, section: str, allowed: tuple[str, ...] | None, label: str | None = None):
        label = label or f"[{section}]"
        value = data.get(section, {})
        if not isinstance(value, dict):
            self.fail(label, f"expected a table, got {_show(value)}")
        if allowed is not None:
            unknown = [k for k in value if k not in allowed]
            if unknown:
                raise ScenarioError(
                    f"{self.source}: {label} unknown key {unknown[0]!r} "
                    f"(expected one of: {', '.join(allowed)})")
        return value

    def integer(self, where, v, *, lo=None, hi=None):
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(where, f"expected an integer, got {_show(v)}")
        self._range(where, v, lo, hi)
        return int(v)

    def number(self, where, v, *, lo=None, hi=None):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(where, f"expected a number, got {_show(v)}")
        v = float(v)
        if not math.isfinite(v):
            self.fail(where, f"expected a finite number, got {v}")
        self._range(where, v, lo, hi)
        return v

    def string(self, where, v):
        if not isinstance(v, str):
            self.fail(where, f"expected a string, got {_show(v)}")
        return v

    def boolean(self, where, v):
        if not isinstance(v, bool):
            self.fail(where, f"expected true or false, got {_show(v)}")
        return v

    def choice(self, where, v, choices):
        if not isinstance(v, str) or v not in choices:
            opts = " or ".join(repr(c) for c in choices) if len(choices) <= 2 else \
                "one of " + ", ".join(repr(c) for c in choices)
            self.fail(where, f"expected {opts}, got {_show(v)}")
        return v

    def _range(self, where, v, lo, hi):
        if lo is not None and v < lo:
            self.fail(where, f"expected a value >= {lo}, got {v}")
        if hi is not None and v > hi:
            self.fail(where, f"expected a value <= {hi}, got {v}")

    def points(self, where, v):
        if not isinstance(v, list) or not v:
            self.fail(where, f"expected a non-empty list of [x, y] pairs, got {_show(v)}")
        out = []
        for k, p in enumerate(v):
            if (not isinstance(p, list) or len(p) != 2
                    or any(isinstance(c, bool) or not isinstance(c, (int, float)) for c in p)):
                self.fail(f"{where}[{k}]", f"expected an [x, y] pair of numbers, got {_show(p)}")
            if not all(math.isfinite(float(c)) for c in p):
                self.fail(f"{where}[{k}]", f"expected finite coordinates, got {p}")
            out.append((float(p[0]), float(p[1])))
        return tuple(out)


def _show(v) -> str:
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return f"a list {v!r}" if len(repr(v)) < 60 else "a list"
    return repr(v)


_LINK_KEY = re.compile(r"^\s*(\*|\d+)\s*->\s*(\*|\d+)\s*$")


# -- parsing ----------------------------------------------------------------------------

def scenario_from_dict(data: dict, source: str = "<scenario>", *, base_dir: Path | None = None,
                       path: Path | None = None) -> Scenario:
    """Validate a parsed scenario (the dict ``tomllib`` returns) into a ``Scenario``.

    ``base_dir`` resolves a relative ``[world] file`` (default: the current directory).
    """
    c = _Checker(source)
    if not isinstance(data, dict):
        c.fail("", f"expected a table at top level, got {_show(data)}")
    unknown = [k for k in data if k not in SECTIONS]
    if unknown:
        k = unknown[0]
        kind = "section" if isinstance(data[k], (dict, list)) else "top-level key"
        raise ScenarioError(f"{source}: unknown {kind} {k!r} "
                            f"(expected sections: {', '.join(f'[{s}]' for s in SECTIONS)})")

    # [run]
    t = c.table(data, "run", ("name", "seed", "mode", "max_iterations", "timeout_s", "period_ms",
                              "optimal_time_limit_s"))
    default_name = path.stem if path is not None else "scenario"
    name = c.string("[run] name", t.get("name", default_name))
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        c.fail("[run] name", f"expected letters, digits, '_', '-' or '.' (used in key expressions "
                             f"and folder names), got {name!r}")
    run = RunSpec(
        name=name,
        seed=c.integer("[run] seed", t.get("seed", 0), lo=0),
        mode=c.choice("[run] mode", t.get("mode", "sync"), MODES),
        max_iterations=c.integer("[run] max_iterations", t.get("max_iterations", DEFAULT_MAX_ITERATIONS), lo=1),
        timeout_s=c.number("[run] timeout_s", t.get("timeout_s", 120.0), lo=0.0),
        period_ms=c.number("[run] period_ms", t.get("period_ms", 50.0), lo=1.0, hi=60_000.0),
        optimal_time_limit_s=c.number("[run] optimal_time_limit_s", t.get("optimal_time_limit_s", 60.0),
                                      lo=0.0),
    )
    for key in ("timeout_s", "optimal_time_limit_s"):
        if getattr(run, key) <= 0:
            c.fail(f"[run] {key}", f"expected a value > 0, got {getattr(run, key)}")

    world = _parse_world(c, data, base_dir)
    n_robots = _known_robot_count(world)

    # [algorithm]
    t = c.table(data, "algorithm", None)
    if "name" not in t:
        c.fail("[algorithm] name", "missing (expected one of: " + ", ".join(_algorithm_names()) + ")")
    alg_name = c.choice("[algorithm] name", t["name"], tuple(_algorithm_names()))
    params = {k: v for k, v in t.items() if k != "name"}
    for k, v in params.items():
        if isinstance(v, dict):
            c.fail(f"[algorithm] {k}", "expected a value (number, string, boolean or list), got a table")
    algorithm = AlgorithmSpec(name=alg_name, params=params)
    mismatch = _variant_mismatch(alg_name, world.variant)
    if mismatch:
        c.fail("[algorithm] name", mismatch)

    # [network]
    t = c.table(data, "network", ("graph", "comm_range", "p"))
    graph = c.choice("[network] graph", t.get("graph", "complete"), tuple(graphs.GRAPH_KINDS))
    comm_range = t.get("comm_range")
    if comm_range is not None:
        comm_range = c.number("[network] comm_range", comm_range)
        if comm_range <= 0:
            c.fail("[network] comm_range", f"expected a value > 0, got {comm_range}")
        if graph != "disk":
            c.fail("[network] comm_range", f"only applies to graph = 'disk', not {graph!r}")
    p = c.number("[network] p", t.get("p", 0.2), lo=0.0, hi=1.0)
    if "p" in t and graph != "random":
        c.fail("[network] p", f"only applies to graph = 'random', not {graph!r}")
    network = NetworkSpec(graph=graph, comm_range=comm_range, p=p)

    links = _parse_links(c, data, n_robots)
    faults = _parse_faults(c, data, n_robots)

    # [record]
    t = c.table(data, "record", ("rrd", "out", "serve"))
    rrd = t.get("rrd")
    if rrd is not None:
        rrd = c.string("[record] rrd", rrd)
        if not rrd.strip():
            c.fail("[record] rrd", "expected a file path, got an empty string")
    out = t.get("out")
    if out is not None:
        out = c.string("[record] out", out)
        if not out.strip():
            c.fail("[record] out", "expected a folder path, got an empty string")
    record = RecordSpec(rrd=rrd, out=out, serve=c.boolean("[record] serve", t.get("serve", False)))

    return Scenario(path=path, run=run, world=world, algorithm=algorithm, network=network,
                    links=links, faults=faults, record=record)


def _algorithm_names() -> list[str]:
    from swarm.algorithms import names
    return names()


def _variant_mismatch(name: str, variant: str) -> str | None:
    """Why the algorithm cannot solve this world variant; None when it can, or where it
    cannot be imported here: the run itself will then say what is missing."""
    from swarm import algorithms

    try:
        algorithms.get(name, variant)
    except algorithms.VariantError as exc:
        return str(exc)
    except Exception:
        pass
    return None


def _parse_world(c: _Checker, data: dict, base_dir: Path | None) -> WorldSpec:
    keys = ("variant", "robots", "tasks", "side", "max_tasks", "robot_positions", "task_positions", "file")
    t = c.table(data, "world", keys)
    variant = c.choice("[world] variant", t.get("variant", "st"), VARIANTS)

    file = t.get("file")
    if file is not None:
        file = c.string("[world] file", file)
        clash = [k for k in ("side", "robot_positions", "task_positions") if k in t]
        if clash:
            c.fail(f"[world] {clash[0]}", "cannot be combined with [world] file (the file holds the world)")
        fp = Path(file).expanduser()
        if not fp.is_absolute():
            fp = (base_dir or Path.cwd()) / fp
        if not fp.is_file():
            c.fail("[world] file", f"no such world file {str(fp)!r}")
        file = str(fp.resolve())

    robot_positions = t.get("robot_positions")
    if robot_positions is not None:
        robot_positions = c.points("[world] robot_positions", robot_positions)
    task_positions = t.get("task_positions")
    if task_positions is not None:
        task_positions = c.points("[world] task_positions", task_positions)

    robots = t.get("robots")
    if robots is not None:
        robots = c.integer("[world] robots", robots, lo=1)
        if robot_positions is not None and len(robot_positions) != robots:
            c.fail("[world] robots", f"is {robots} but robot_positions lists {len(robot_positions)}")
    elif robot_positions is not None:
        robots = len(robot_positions)
    elif file is None:
        c.fail("[world] robots", "missing (expected a positive integer, or robot_positions, or file)")

    tasks = t.get("tasks")
    if tasks is not None:
        tasks = c.integer("[world] tasks", tasks, lo=1)
        if task_positions is not None and len(task_positions) != tasks:
            c.fail("[world] tasks", f"is {tasks} but task_positions lists {len(task_positions)}")
    elif task_positions is not None:
        tasks = len(task_positions)

    max_tasks = t.get("max_tasks")
    if max_tasks is not None:
        max_tasks = c.integer("[world] max_tasks", max_tasks, lo=1)
        if variant == "st" and max_tasks != 1:
            c.fail("[world] max_tasks", f"expected 1 for variant 'st' (one task per robot), got {max_tasks}")

    side = t.get("side")
    if side is not None:
        if isinstance(side, list):
            if len(side) != 2:
                c.fail("[world] side", f"expected a number or a [low, high] pair, got {_show(side)}")
            lo = c.number("[world] side[0]", side[0])
            hi = c.number("[world] side[1]", side[1])
            if not 0 < lo <= hi:
                c.fail("[world] side", f"expected 0 < low <= high, got {side}")
            side = (lo, hi)
        else:
            side = c.number("[world] side", side)
            if side <= 0:
                c.fail("[world] side", f"expected a value > 0, got {side}")

    spec = WorldSpec(variant=variant, robots=robots, tasks=tasks, side=side, max_tasks=max_tasks,
                     robot_positions=robot_positions, task_positions=task_positions, file=file)
    if file is None:
        n_t = tasks if tasks is not None else (robots if variant == "st" else None)
        if n_t is not None and robots * spec.effective_max_tasks < n_t:
            c.fail("[world] tasks", f"{n_t} tasks cannot be covered by {robots} robots x "
                                    f"max_tasks {spec.effective_max_tasks}")
    return spec


def _known_robot_count(world: WorldSpec) -> int | None:
    if world.robots is not None:
        return world.robots
    return None


def _robot_id(c: _Checker, where: str, v, n_robots: int | None) -> int:
    i = c.integer(where, v, lo=0)
    if n_robots is not None and i >= n_robots:
        c.fail(where, f"expected a robot id in 0..{n_robots - 1}, got {i}")
    return i


def _link_key(c: _Checker, where: str, key, n_robots: int | None, allow_all: bool = True) -> str:
    m = _LINK_KEY.match(key) if isinstance(key, str) else None
    if m is None:
        c.fail(where, f"expected a link key 'A->B' (A, B robot ids or '*'), got {key!r}")
    ends = []
    for part in m.groups():
        if part != "*":
            _robot_id(c, f"{where} ({key!r})", int(part), n_robots)
        ends.append(part if part == "*" else str(int(part)))
    if ends[0] == ends[1] != "*":
        c.fail(where, f"a link joins two different robots, got {key!r}")
    if ends == ["*", "*"] and allow_all is False:
        c.fail(where, "'*->*' is every link: put those values in [links] itself")
    return f"{ends[0]}->{ends[1]}"


def _link_values(c: _Checker, label: str, t: dict, *, defaults: bool) -> dict:
    out = {}
    for k in LINK_KEYS:
        if k not in t:
            if defaults:
                out[k] = getattr(LinkParams, k)
            continue
        where = f"{label} {k}"
        if k in ("drop", "duplicate"):
            out[k] = c.number(where, t[k], lo=0.0, hi=1.0)
        elif k == "reorder_window":
            out[k] = c.integer(where, t[k], lo=0)
        elif k == "delay_kind":
            out[k] = c.choice(where, t[k], DELAY_KINDS)
        else:
            out[k] = c.number(where, t[k], lo=0.0)
    return out


def _parse_links(c: _Checker, data: dict, n_robots: int | None) -> LinkSpec:
    t = c.table(data, "links", LINK_KEYS + ("overrides",))
    values = _link_values(c, "[links]", t, defaults=True)
    raw = t.get("overrides", {})
    if not isinstance(raw, dict):
        c.fail("[links] overrides", f"expected a table of 'A->B' = {{ ... }} entries, got {_show(raw)}")
    overrides = {}
    for key, ov in raw.items():
        norm = _link_key(c, "[links.overrides]", key, n_robots, allow_all=False)
        label = f"[links.overrides] {key!r}"
        if not isinstance(ov, dict):
            c.fail(label, f"expected a table of link keys ({', '.join(LINK_KEYS)}), got {_show(ov)}")
        bad = [k for k in ov if k not in LINK_KEYS]
        if bad:
            raise ScenarioError(f"{c.source}: {label} unknown key {bad[0]!r} "
                                f"(expected one of: {', '.join(LINK_KEYS)})")
        if norm in overrides:
            c.fail(label, f"duplicates link {norm!r}")
        overrides[norm] = _link_values(c, label, ov, defaults=False)
    return LinkSpec(**values, overrides=overrides)


def _parse_faults(c: _Checker, data: dict, n_robots: int | None) -> list[FaultSpec]:
    raw = data.get("faults", [])
    if not isinstance(raw, list):
        c.fail("[[faults]]", f"expected an array of tables ([[faults]] entries), got {_show(raw)}")
    allowed = ("at", "what", "targets", "duration", "link")
    out = []
    for k, f in enumerate(raw):
        label = f"[[faults]] #{k + 1}"
        if not isinstance(f, dict):
            c.fail(label, f"expected a table, got {_show(f)}")
        bad = [key for key in f if key not in allowed]
        if bad:
            raise ScenarioError(f"{c.source}: {label} unknown key {bad[0]!r} "
                                f"(expected one of: {', '.join(allowed)})")
        for key in ("at", "what"):
            if key not in f:
                c.fail(f"{label} {key}", "missing")
        at = c.number(f"{label} at", f["at"], lo=0.0)
        what = c.choice(f"{label} what", f["what"], FAULT_KINDS)
        duration = f.get("duration")
        if duration is not None:
            duration = c.number(f"{label} duration", duration)
            if duration <= 0:
                c.fail(f"{label} duration", f"expected a value > 0 (seconds), got {duration}")
            if what in ("restart", "heal"):
                c.fail(f"{label} duration", f"does not apply to {what!r}")
        link = None
        if "link" in f:
            if what != "link":
                c.fail(f"{label} link", f"only applies to what = 'link', not {what!r}")
            lt = f["link"]
            if not isinstance(lt, dict):
                c.fail(f"{label} link", f"expected a table of link keys ({', '.join(LINK_KEYS)}), got {_show(lt)}")
            bad = [key for key in lt if key not in LINK_KEYS]
            if bad:
                raise ScenarioError(f"{c.source}: {label} link: unknown key {bad[0]!r} "
                                    f"(expected one of: {', '.join(LINK_KEYS)})")
            link = _link_values(c, f"{label} link", lt, defaults=False)
        elif what == "link":
            c.fail(f"{label} link", "missing (expected a table such as { drop = 0.5 })")
        targets = _parse_targets(c, f"{label} targets", what, f.get("targets"), n_robots)
        out.append(FaultSpec(at=at, what=what, targets=targets, duration=duration, link=link))
    return sorted(out, key=lambda fs: fs.at)


def _parse_targets(c: _Checker, where: str, what: str, v, n_robots: int | None):
    if what in ("crash", "pause", "restart"):
        if v is None:
            c.fail(where, f"missing (expected a robot id or a list of robot ids to {what})")
        ids = v if isinstance(v, list) else [v]
        if not ids:
            c.fail(where, "expected at least one robot id")
        out = tuple(_robot_id(c, f"{where}[{k}]", i, n_robots) for k, i in enumerate(ids))
        if len(set(out)) != len(out):
            c.fail(where, f"lists a robot twice: {list(out)}")
        return out
    if what == "heal":
        if v not in (None, [], "all"):
            c.fail(where, f"expected nothing (heal heals every partition), got {_show(v)}")
        return ()
    if what == "link":
        if v is None:
            return ("*->*",)
        keys = v if isinstance(v, list) else [v]
        if not keys:
            c.fail(where, "expected at least one link key 'A->B'")
        return tuple(_link_key(c, f"{where}[{k}]", key, n_robots) for k, key in enumerate(keys))
    # partition
    expected = "a list of groups of robot ids, 'halves', 'bridge' or 'isolate:<id>'"
    if v is None:
        c.fail(where, f"missing (expected {expected})")
    if isinstance(v, str):
        if v in ("halves", "bridge"):
            return v
        m = re.fullmatch(r"isolate:(\d+)", v)
        if m is None:
            c.fail(where, f"expected {expected}, got {v!r}")
        i = _robot_id(c, where, int(m.group(1)), n_robots)
        return f"isolate:{i}"
    if not isinstance(v, list) or not v or not all(isinstance(g, list) for g in v):
        c.fail(where, f"expected {expected}, got {_show(v)}")
    groups, seen = [], set()
    for gk, g in enumerate(v):
        if not g:
            c.fail(f"{where}[{gk}]", "expected a non-empty group of robot ids")
        ids = tuple(_robot_id(c, f"{where}[{gk}][{k}]", i, n_robots) for k, i in enumerate(g))
        dup = seen.intersection(ids)
        if dup or len(set(ids)) != len(ids):
            c.fail(where, f"robot {sorted(dup or ids)[0]} appears in more than one place; groups must be disjoint")
        seen.update(ids)
        groups.append(ids)
    return tuple(groups)


# -- loading ---------------------------------------------------------------------------

def _apply_overrides(data: dict, overrides: dict, source: str) -> dict:
    """Merge overrides into parsed TOML: {"run.seed": 3} or {"run": {"seed": 3}}."""
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for key, value in overrides.items():
        if isinstance(value, dict) and "." not in key:
            section = data.setdefault(key, {})
            if not isinstance(section, dict):
                raise ScenarioError(f"{source}: override {key!r}: [{key}] is not a table")
            section.update(value)
            continue
        parts = key.split(".")
        if len(parts) != 2 or not all(parts):
            raise ScenarioError(f"{source}: override {key!r}: expected 'section.key'")
        section = data.setdefault(parts[0], {})
        if not isinstance(section, dict):
            raise ScenarioError(f"{source}: override {key!r}: [{parts[0]}] is not a table")
        section[parts[1]] = value
    return data


def parse_override(text: str) -> tuple[str, Any]:
    """'world.robots=10' -> ("world.robots", 10); the value is read as a TOML value when
    it parses as one ('10', '0.5', 'true', '[1, 2]', '"x"'), else kept as a string."""
    if "=" not in text:
        raise ScenarioError(f"override {text!r}: expected section.key=value")
    key, raw = (s.strip() for s in text.split("=", 1))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def load_scenario(path: str | Path, overrides: dict | None = None) -> Scenario:
    """Read and validate a scenario file; ``overrides`` ({"run.seed": 3, ...}) win over it."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{source}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{source}: cannot read scenario file ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: invalid TOML: {exc}") from None
    if overrides:
        data = _apply_overrides(data, overrides, source)
    return scenario_from_dict(data, source, base_dir=path.parent, path=path)


# -- the world --------------------------------------------------------------------------

def build_world(sc: Scenario, world_file: str | Path | None = None) -> World:
    """The scenario's world, deterministic in ``[run] seed``.

    ``world_file`` (the CLI's ``--world``) replaces the scenario's world entirely, comm
    graph included (its ``comm: null`` is the complete graph, as for ``swarm solve``);
    so does ``[world] file``. Otherwise the world is drawn with
    ``numpy.random.default_rng(seed)`` exactly as ``swarm.world.generate`` (ST, or MT
    with ``tasks`` given) or ``generate_mt`` (MT with 2-4 tasks per robot) draw it, so a
    scenario and the in-process generators agree. Explicit positions replace the draws
    they cover; missing ones are drawn uniformly in the ``side`` square.
    """
    source = str(sc.path) if sc.path is not None else "<scenario>"
    ws = sc.world
    if world_file is not None or ws.file is not None:
        where = "--world" if world_file is not None else "[world] file"
        try:
            world = World.load(world_file if world_file is not None else ws.file)
        except ValueError as exc:
            raise ScenarioError(f"{source}: {where}: {exc}") from None
        if world_file is None:
            _check_counts(source, ws, world)
        return world

    rng = np.random.default_rng(sc.run.seed)
    max_tasks = ws.effective_max_tasks
    meta: dict = {"seed": sc.run.seed, "graph": sc.network.graph, "scenario": sc.run.name}
    explicit = ws.robot_positions is not None or ws.task_positions is not None
    n_r = ws.robots
    n_t = ws.tasks
    if n_t is None and ws.variant == "mt" and ws.task_positions is None:
        lo, hi = MT_TASKS_PER_ROBOT
        per = min(int(rng.integers(lo, hi + 1)), max_tasks)
        n_t = per * n_r
        meta["tasks_per_robot"] = per
    elif n_t is None:
        n_t = n_r
    side = ws.effective_side
    side_v = float(rng.uniform(*side)) if isinstance(side, tuple) else float(side)
    meta["side"] = side_v
    if explicit:
        robots = (np.asarray(ws.robot_positions, dtype=float) if ws.robot_positions is not None
                  else rng.uniform(0.0, side_v, size=(n_r, 2)))
        tasks = (np.asarray(ws.task_positions, dtype=float) if ws.task_positions is not None
                 else rng.uniform(0.0, side_v, size=(n_t, 2)))
    else:
        robots = rng.uniform(0.0, side_v, size=(n_r, 2))
        tasks = rng.uniform(0.0, side_v, size=(n_t, 2))
    comm = None
    net = sc.network
    if net.graph != "complete":
        try:
            comm = graphs.build(net.graph, n_r, positions=robots, comm_range=net.comm_range,
                                p=net.p, rng=rng)
        except ValueError as exc:
            raise ScenarioError(f"{source}: [network] graph: {exc}") from None
        if not graphs.is_connected(comm):
            raise ScenarioError(f"{source}: [network] comm_range: {net.comm_range} leaves the robots "
                                f"disconnected (omit it to use the smallest connected range, "
                                f"{graphs.min_connected_range(robots):.3f})")
    try:
        return World(robots, tasks, ws.variant, max_tasks, comm, meta)
    except ValueError as exc:
        raise ScenarioError(f"{source}: [world]: {exc}") from None


def _check_counts(source: str, ws: WorldSpec, world: World) -> None:
    for key, want, got in (("robots", ws.robots, world.n_robots), ("tasks", ws.tasks, world.n_tasks),
                           ("max_tasks", ws.max_tasks, world.max_tasks)):
        if want is not None and want != got:
            raise ScenarioError(f"{source}: [world] {key}: is {want} but the world file {ws.file!r} has {got}")
    if ws.variant != world.variant:
        raise ScenarioError(f"{source}: [world] variant: is {ws.variant!r} but the world file "
                            f"{ws.file!r} has {world.variant!r}")


# -- writing back ----------------------------------------------------------------------

def resolved_dict(sc: Scenario) -> dict:
    """The scenario with every default filled in (None values are left out, since TOML
    has no null; loading the result gives a scenario with the same resolved dict and the
    same world). With ``[world] file`` the
    counts are read from that file. Relative ``[world] file`` paths are absolute here."""
    ws = sc.world
    world: dict[str, Any] = {"variant": ws.variant}
    robots, tasks, max_tasks = ws.robots, ws.tasks, ws.effective_max_tasks
    if ws.file is not None:
        try:
            w = World.load(ws.file)
            robots, tasks, max_tasks = w.n_robots, w.n_tasks, w.max_tasks
        except ValueError:
            pass
        world["file"] = ws.file
    elif tasks is None and ws.variant == "st":
        tasks = robots
    world["robots"] = robots
    world["tasks"] = tasks
    if ws.file is None:
        side = ws.effective_side
        world["side"] = list(side) if isinstance(side, tuple) else side
    world["max_tasks"] = max_tasks
    if ws.robot_positions is not None:
        world["robot_positions"] = [list(p) for p in ws.robot_positions]
    if ws.task_positions is not None:
        world["task_positions"] = [list(p) for p in ws.task_positions]

    network: dict[str, Any] = {"graph": sc.network.graph}
    if sc.network.graph == "disk":
        network["comm_range"] = sc.network.comm_range
    if sc.network.graph == "random":
        network["p"] = sc.network.p

    links: dict[str, Any] = sc.links.config()

    faults = []
    for f in sc.faults:
        entry: dict[str, Any] = {"at": f.at, "what": f.what}
        if isinstance(f.targets, str):
            entry["targets"] = f.targets
        elif f.what == "partition":
            entry["targets"] = [list(g) for g in f.targets]
        elif f.what != "heal":
            entry["targets"] = list(f.targets)
        entry["duration"] = f.duration
        if f.link is not None:
            entry["link"] = dict(f.link)
        faults.append(entry)

    out = {
        "run": {"name": sc.run.name, "seed": sc.run.seed, "mode": sc.run.mode,
                "max_iterations": sc.run.max_iterations, "timeout_s": sc.run.timeout_s,
                "period_ms": sc.run.period_ms, "optimal_time_limit_s": sc.run.optimal_time_limit_s},
        "world": world,
        "algorithm": {"name": sc.algorithm.name, **sc.algorithm.params},
        "network": network,
        "links": links,
        "faults": faults or None,
        "record": {"rrd": sc.record.rrd, "out": sc.record.out, "serve": sc.record.serve},
    }
    return _drop_none(out)


def _drop_none(v):
    if isinstance(v, dict):
        return {k: _drop_none(x) for k, x in v.items() if x is not None}
    if isinstance(v, list):
        return [_drop_none(x) for x in v]
    return v


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.match(k) else _toml_string(k)


def _toml_string(s: str) -> str:
    out = []
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ch == "\r":
            out.append("\\r")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        if not v:
            return "{}"
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if v is None:
        raise ValueError("TOML has no null value")
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def dump_toml(d: dict) -> str:
    """A small TOML writer for scenario-shaped data: top-level tables become sections
    (nested tables become [a.b] sub-tables), lists of tables become [[arrays]], and
    ``None`` values are left out. ``tomllib.loads(dump_toml(d)) == d`` for such data."""
    lines: list[str] = []

    def scalars(table: dict) -> list[str]:
        return [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()
                if v is not None and not isinstance(v, dict) and not _is_table_array(v)]

    def emit(prefix: str, table: dict) -> None:
        body = scalars(table)
        subs = [(k, v) for k, v in table.items() if isinstance(v, dict)]
        arrays = [(k, v) for k, v in table.items() if _is_table_array(v)]
        if prefix and (body or not subs):
            lines.append(f"[{prefix}]")
            lines.extend(body)
            lines.append("")
        elif body:
            lines.extend(body)
            lines.append("")
        for k, v in subs:
            emit(f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k), v)
        for k, v in arrays:
            name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
            for item in v:
                lines.append(f"[[{name}]]")
                lines.extend(f"{_toml_key(ik)} = {_toml_value(iv)}" for ik, iv in item.items()
                             if iv is not None)
                lines.append("")

    emit("", d)
    return "\n".join(lines).rstrip("\n") + "\n"


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


__all__ = [
    "AlgorithmSpec", "FaultSpec", "LinkParams", "LinkSpec", "NetworkSpec", "RecordSpec", "RunSpec",
    "Scenario", "ScenarioError", "WorldSpec", "build_world", "dump_toml", "load_scenario",
    "parse_override", "resolved_dict", "scenario_from_dict",
]
