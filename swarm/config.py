"""The TOML sections a scenario and a sweep share: ``[world]``, ``[algorithm]``,
``[network]``, ``[links]`` and ``[[faults]]``.

One validator, so that a table means the same thing in ``orchestrator.scenario`` and in
``swarm.experiments``. Validation is strict: an unknown key, a wrong type or an
out-of-range value raises the caller's error class (``ConfigError`` by default) with a
message naming the file, the ``[section] key`` and what was expected, e.g.
``x.toml: [world] unknown key 'robot' (expected one of: variant, ...)``.

The values are typed (``WorldSpec``, ``AlgorithmSpec``, ``NetworkSpec``, ``LinksConfig``,
``FaultSpec``) and ``draw_world`` turns a world and a network into a ``World`` with the
generators of ``swarm.world``, so both file kinds draw the same world from the same seed.

Only the standard library, numpy and ``swarm`` are imported here: no zenoh, no rerun.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from . import graphs, limits
from .faults import FAULT_KINDS
from .links import DELAY_KINDS, LinkSpec
from .world import (MAX_COORDINATE, MT_DEFAULT_MAX_TASKS, MT_SIDES, MT_TASKS_PER_ROBOT, ST_SIDE, VARIANTS, World,
                    generate, generate_mt, with_types)

#: ``[links]`` keys: the fields of the core link model a file may set ("down" is the
#: partition machinery's, not a setting).
LINK_KEYS = tuple(f.name for f in fields(LinkSpec) if f.name != "down")

#: ``[[faults]] what``: the core's fault kinds plus "heal", which ends every partition in
#: force (``swarm.faults.from_specs`` translates it).
FAULT_ENTRY_KINDS = FAULT_KINDS + ("heal",)

WORLD_KEYS = ("variant", "robots", "tasks", "tasks_per_robot", "side", "max_tasks",
              "robot_positions", "task_positions", "file", "robot_types", "task_types")
NETWORK_KEYS = ("graph", "comm_range", "p")
FAULT_KEYS = ("at", "what", "targets", "duration", "link")


class ConfigError(ValueError):
    """A configuration table that cannot be used; the message names the file and the key."""


# -- the checker ---------------------------------------------------------------------------

class Checker:
    """Typed reads of TOML values; every failure names ``source`` and the key."""

    def __init__(self, source: str, error: type[Exception] = ConfigError):
        self.source = source
        self.error = error

    def fail(self, where: str, msg: str):
        raise self.error(f"{self.source}: {where}: {msg}" if where else f"{self.source}: {msg}")

    def unknown(self, label: str, key: str, allowed) -> None:
        raise self.error(f"{self.source}: {label} unknown key {key!r} "
                         f"(expected one of: {', '.join(allowed)})")

    def table(self, data: dict, section: str, allowed: tuple[str, ...] | None, label: str | None = None):
        label = label or f"[{section}]"
        value = data.get(section, {})
        if not isinstance(value, dict):
            self.fail(label, f"expected a table, got {show(value)}")
        if allowed is not None:
            self.keys(label, value, allowed)
        return value

    def sections(self, data: dict, allowed: tuple[str, ...], other_kinds: dict | None = None) -> None:
        """The file's top level holds only the ``allowed`` sections. ``other_kinds`` maps
        a section that marks another kind of file to what to do with it instead."""
        if not isinstance(data, dict):
            self.fail("", f"expected a table at top level, got {show(data)}")
        bad = [k for k in data if k not in allowed]
        if bad:
            for section, hint in (other_kinds or {}).items():
                if section in bad:
                    raise self.error(f"{self.source}: has a [{section}] section, so it is {hint}")
            kind = "section" if isinstance(data[bad[0]], (dict, list)) else "top-level key"
            raise self.error(f"{self.source}: unknown {kind} {bad[0]!r} "
                             f"(expected sections: {', '.join(f'[{s}]' for s in allowed)})")

    def keys(self, label: str, table: dict, allowed) -> None:
        bad = [k for k in table if k not in allowed]
        if bad:
            self.unknown(label, bad[0], allowed)

    def integer(self, where, v, *, lo=None, hi=None):
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(where, f"expected an integer, got {show(v)}")
        self._range(where, v, lo, hi)
        return int(v)

    def number(self, where, v, *, lo=None, hi=None):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(where, f"expected a number, got {show(v)}")
        v = float(v)
        if not math.isfinite(v):
            self.fail(where, f"expected a finite number, got {v}")
        self._range(where, v, lo, hi)
        return v

    def positive(self, where, v) -> float:
        v = self.number(where, v)
        if v <= 0:
            self.fail(where, f"expected a value > 0, got {v}")
        return v

    def string(self, where, v):
        if not isinstance(v, str):
            self.fail(where, f"expected a string, got {show(v)}")
        return v

    def boolean(self, where, v):
        if not isinstance(v, bool):
            self.fail(where, f"expected true or false, got {show(v)}")
        return v

    def choice(self, where, v, choices):
        if not isinstance(v, str) or v not in choices:
            opts = " or ".join(repr(c) for c in choices) if len(choices) <= 2 else \
                "one of " + ", ".join(repr(c) for c in choices)
            self.fail(where, f"expected {opts}, got {show(v)}")
        return v

    def _range(self, where, v, lo, hi):
        if lo is not None and v < lo:
            self.fail(where, f"expected a value >= {lo}, got {v}")
        if hi is not None and v > hi:
            self.fail(where, f"expected a value <= {hi}, got {v}")

    def points(self, where, v):
        if not isinstance(v, list) or not v:
            self.fail(where, f"expected a non-empty list of [x, y] pairs, got {show(v)}")
        out = []
        for k, p in enumerate(v):
            if (not isinstance(p, list) or len(p) != 2
                    or any(isinstance(c, bool) or not isinstance(c, (int, float)) for c in p)):
                self.fail(f"{where}[{k}]", f"expected an [x, y] pair of numbers, got {show(p)}")
            if not all(math.isfinite(float(c)) for c in p):
                self.fail(f"{where}[{k}]", f"expected finite coordinates, got {p}")
            out.append((float(p[0]), float(p[1])))
        return tuple(out)


def show(v) -> str:
    """A TOML value as an error message quotes it."""
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return f"a list {v!r}" if len(repr(v)) < 60 else "a list"
    return repr(v)


# -- [world] -------------------------------------------------------------------------------

@dataclass(frozen=True)
class WorldSpec:
    """How to obtain the world.

    ``tasks=None`` means N_t = N_r for "st" and ``tasks_per_robot`` per robot (the
    thesis' 2-4, drawn from the seed) for "mt". ``side=None`` means 15 for "st" and a
    side drawn in [25, 55] for "mt". ``max_tasks=None`` means 1 for "st" and 4 for "mt".
    ``robots=None`` (a sweep) is given per world by the sweep's sizes. ``file`` is an
    absolute path (resolved against the file's folder at load time). ``robot_types``
    ((speed, task types) pairs, assigned to the robots in turn) and ``task_types`` (names,
    drawn uniformly per task) make the robots differ (``swarm.world.with_types``).
    """

    variant: str = "st"
    robots: int | None = None
    tasks: int | None = None
    tasks_per_robot: int | tuple[int, int] | None = None
    side: float | tuple[float, float] | None = None
    max_tasks: int | None = None
    robot_positions: tuple[tuple[float, float], ...] | None = None
    task_positions: tuple[tuple[float, float], ...] | None = None
    file: str | None = None
    robot_types: tuple[tuple[float, tuple[str, ...]], ...] | None = None
    task_types: tuple[str, ...] | None = None

    @property
    def heterogeneous(self) -> bool:
        return self.robot_types is not None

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

    @property
    def effective_tasks_per_robot(self) -> int | tuple[int, int]:
        return self.tasks_per_robot if self.tasks_per_robot is not None else tuple(MT_TASKS_PER_ROBOT)


def _count(c: Checker, t: dict, key: str, positions) -> int | None:
    """``[world] robots`` / ``tasks``: the number given (which must match the explicit
    positions, if any), else the number of positions, else None."""
    n = t.get(key)
    if n is None:
        return None if positions is None else len(positions)
    n = c.integer(f"[world] {key}", n, lo=1)
    if positions is not None and len(positions) != n:
        c.fail(f"[world] {key}", f"is {n} but {key[:-1]}_positions lists {len(positions)}")
    return n


def parse_world(c: Checker, data: dict, *, base_dir: Path | None = None,
                keys: tuple[str, ...] = WORLD_KEYS, variant: str = "st") -> WorldSpec:
    """``[world]`` as a ``WorldSpec``. ``keys``: the keys this kind of file allows (a
    sweep takes its robot counts from ``[sweep] sizes``); ``variant``: the default
    variant; ``base_dir`` resolves a relative ``file``. Where ``robots`` is known, the
    tasks are checked to fit (``check_capacity``)."""
    t = c.table(data, "world", keys)
    variant = c.choice("[world] variant", t.get("variant", variant), VARIANTS)
    file = _world_file(c, t, base_dir)

    robot_positions = t.get("robot_positions")
    if robot_positions is not None:
        robot_positions = c.points("[world] robot_positions", robot_positions)
    task_positions = t.get("task_positions")
    if task_positions is not None:
        task_positions = c.points("[world] task_positions", task_positions)

    robots = _count(c, t, "robots", robot_positions)
    if robots is None and robot_positions is None and file is None and "robots" in keys:
        c.fail("[world] robots", "missing (expected a positive integer, or robot_positions, or file)")
    tasks = _count(c, t, "tasks", task_positions)

    max_tasks = t.get("max_tasks")
    if max_tasks is not None:
        max_tasks = c.integer("[world] max_tasks", max_tasks, lo=1)
        if variant == "st" and max_tasks != 1:
            c.fail("[world] max_tasks", f"expected 1 for variant 'st' (one task per robot), got {max_tasks}")

    robot_types, task_types = _types(c, t)
    if file is not None and robot_types is not None:
        c.fail("[world] robot_types", "cannot be combined with [world] file (a world file "
               "gives speeds and capable itself)")
    spec = WorldSpec(variant=variant, robots=robots, tasks=tasks, side=_side(c, t.get("side")),
                     max_tasks=max_tasks, robot_positions=robot_positions,
                     task_positions=task_positions, file=file, robot_types=robot_types,
                     task_types=task_types)
    if "tasks_per_robot" in t:
        spec = _with_tasks_per_robot(c, spec, t["tasks_per_robot"])
    if file is None and robots is not None:
        check_capacity(c, spec, robots)
    return spec


def _types(c: Checker, t: dict):
    """``[world] robot_types = [{speed = 0.5, tasks = ["a", "b"]}, ...]`` and
    ``task_types = ["a", "b", ...]``: both or neither."""
    if ("robot_types" in t) != ("task_types" in t):
        have, need = ("robot_types", "task_types") if "robot_types" in t else ("task_types", "robot_types")
        c.fail(f"[world] {need}", f"missing (needed with [world] {have})")
    if "robot_types" not in t:
        return None, None
    names = t["task_types"]
    if not isinstance(names, list) or not names:
        c.fail("[world] task_types", f"expected a non-empty list of names, got {show(names)}")
    names = tuple(c.string(f"[world] task_types[{k}]", x) for k, x in enumerate(names))
    if len(set(names)) != len(names):
        c.fail("[world] task_types", f"duplicate names in {list(names)}")
    kinds = t["robot_types"]
    if not isinstance(kinds, list) or not kinds:
        c.fail("[world] robot_types", "expected a non-empty list of tables {speed = ..., tasks = [...]}")
    out = []
    for k, kind in enumerate(kinds):
        where = f"[world] robot_types[{k}]"
        if not isinstance(kind, dict):
            c.fail(where, f"expected a table {{speed = ..., tasks = [...]}}, got {show(kind)}")
        c.keys(where, kind, ("speed", "tasks"))
        speed = c.positive(f"{where} speed", kind.get("speed", 1.0))
        can = kind.get("tasks", list(names))
        if not isinstance(can, list):
            c.fail(f"{where} tasks", f"expected a list of task types, got {show(can)}")
        for x in can:
            if x not in names:
                c.fail(f"{where} tasks", f"unknown task type {show(x)}; [world] task_types is {list(names)}")
        out.append((speed, tuple(can)))
    orphans = [x for x in names if not any(x in can for _, can in out)]
    if orphans:
        c.fail("[world] robot_types", f"no robot type can do task type {orphans[0]!r}")
    return tuple(out), names


def _world_file(c: Checker, t: dict, base_dir: Path | None) -> str | None:
    file = t.get("file")
    if file is None:
        return None
    file = c.string("[world] file", file)
    clash = [k for k in ("side", "tasks_per_robot", "robot_positions", "task_positions") if k in t]
    if clash:
        c.fail(f"[world] {clash[0]}", "cannot be combined with [world] file (the file holds the world)")
    fp = Path(file).expanduser()
    if not fp.is_absolute():
        fp = (base_dir or Path.cwd()) / fp
    if not fp.is_file():
        c.fail("[world] file", f"no such world file {str(fp)!r}")
    return str(fp.resolve())


def _side(c: Checker, side):
    if side is None:
        return None
    if not isinstance(side, list):
        side = c.positive("[world] side", side)
        if side > MAX_COORDINATE:
            c.fail("[world] side", f"expected at most {MAX_COORDINATE:g}, got {side:g}")
        return side
    if len(side) != 2:
        c.fail("[world] side", f"expected a number or a [low, high] pair, got {show(side)}")
    lo = c.number("[world] side[0]", side[0])
    hi = c.number("[world] side[1]", side[1])
    if not 0 < lo <= hi <= MAX_COORDINATE:
        c.fail("[world] side", f"expected 0 < low <= high <= {MAX_COORDINATE:g}, got {side}")
    return (lo, hi)


def _with_tasks_per_robot(c: Checker, spec: WorldSpec, v) -> WorldSpec:
    where = "[world] tasks_per_robot"
    if spec.variant != "mt":
        c.fail(where, "only for variant 'mt' (an 'st' world has one task per robot)")
    if spec.tasks is not None:
        c.fail(where, "cannot be combined with [world] tasks or task_positions (they fix the task count)")
    cap = spec.effective_max_tasks
    expected = f"an integer or a [low, high] pair within 1..max_tasks ({cap})"
    if isinstance(v, list):
        if len(v) != 2:
            c.fail(where, f"expected {expected}, got {show(v)}")
        lo, hi = (c.integer(f"{where}[{k}]", x, lo=1, hi=cap) for k, x in enumerate(v))
        if lo > hi:
            c.fail(where, f"expected low <= high, got {v}")
        per: int | tuple[int, int] = (lo, hi)
    else:
        per = c.integer(where, v, lo=1, hi=cap)
    return replace(spec, tasks_per_robot=per)


def check_capacity(c: Checker, spec: WorldSpec, robots: int) -> None:
    """``robots`` robots with ``max_tasks`` each can hold every task of the world."""
    n_t = spec.tasks if spec.tasks is not None else (robots if spec.variant == "st" else None)
    if n_t is not None and robots * spec.effective_max_tasks < n_t:
        c.fail("[world] tasks", f"{n_t} tasks cannot be covered by {robots} robots x "
                                f"max_tasks {spec.effective_max_tasks}")


# -- [algorithm] ---------------------------------------------------------------------------

@dataclass(frozen=True)
class AlgorithmSpec:
    name: str
    params: dict = field(default_factory=dict)


def parse_algorithm(c: Checker, data: dict, variant: str, heterogeneous: bool = False) -> AlgorithmSpec:
    """``[algorithm]``: ``name`` and the algorithm's parameters (its ``parameters``)."""
    from . import algorithms

    t = c.table(data, "algorithm", None)
    if "name" not in t:
        c.fail("[algorithm] name", "missing (expected one of: " + ", ".join(algorithms.names()) + ")")
    name = algorithm_name(c, "[algorithm] name", t["name"], variant, heterogeneous=heterogeneous)
    params = {k: v for k, v in t.items() if k != "name"}
    for k, v in params.items():
        if isinstance(v, dict):
            c.fail(f"[algorithm] {k}", "expected a value (number, string, boolean or list), got a table")
    alg = _algorithm(name)
    if not isinstance(alg, Exception):
        c.keys("[algorithm]", params, ("name",) + tuple(alg.parameters))
        wrong = alg.wrong_type(params)
        if wrong:
            c.fail(f"[algorithm] {wrong[0]}", wrong[1])
    return AlgorithmSpec(name=name, params=params)


def algorithm_name(c: Checker, where: str, v, variant: str, *, require_import: bool = False,
                   heterogeneous: bool = False) -> str:
    """A registered algorithm that solves ``variant``. One that cannot be imported here
    (a learned bidder without its extra) passes unless ``require_import``: the run will
    say what is missing."""
    from . import algorithms

    name = c.choice(where, v, tuple(algorithms.names()))
    alg = _algorithm(name)
    if isinstance(alg, Exception):
        if require_import:
            c.fail(where, f"algorithm {name!r} is not available ({alg})")
        return name
    try:
        algorithms.get(name, variant, heterogeneous)
    except algorithms.VariantError as exc:
        c.fail(where, str(exc))
    return name


def _algorithm(name: str):
    from . import algorithms

    try:
        return algorithms.get(name)
    except Exception as exc:   # registered, not importable here
        return exc


# -- [network] -----------------------------------------------------------------------------

@dataclass(frozen=True)
class NetworkSpec:
    graph: str = "complete"
    comm_range: float | None = None   # "disk": None = the smallest range that stays connected
    p: float = 0.2                    # "random": extra-edge probability


def parse_network(c: Checker, data: dict) -> NetworkSpec:
    t = c.table(data, "network", NETWORK_KEYS)
    graph = c.choice("[network] graph", t.get("graph", "complete"), tuple(graphs.GRAPH_KINDS))
    comm_range = t.get("comm_range")
    if comm_range is not None:
        comm_range = c.positive("[network] comm_range", comm_range)
        if graph != "disk":
            c.fail("[network] comm_range", f"only applies to graph = 'disk', not {graph!r}")
    p = c.number("[network] p", t.get("p", 0.2), lo=0.0, hi=1.0)
    if "p" in t and graph != "random":
        c.fail("[network] p", f"only applies to graph = 'random', not {graph!r}")
    return NetworkSpec(graph=graph, comm_range=comm_range, p=p)


# -- the world drawn -----------------------------------------------------------------------

#: Generator parameters -> the key a message names.
_GENERATOR_KEYS = {"comm_range": "[network] comm_range", "graph": "[network] graph"}


def draw_world(world: WorldSpec, network: NetworkSpec, seed) -> World:
    """The world ``swarm.world.generate`` (or ``generate_mt``, for an "mt" world without a
    task count) draws from ``seed``. ``world.robots`` must be set. A ValueError names the
    key at fault, e.g. ``[network] comm_range: ...``."""
    tasks = world.tasks if world.tasks is not None else world.robots * (
        max(MT_TASKS_PER_ROBOT) if world.variant == "mt" else 1)
    problem = limits.world_problem(world.robots, tasks)
    if problem:         # before drawing: a billion robots would fill memory first
        raise ValueError(f"[world] robots: {problem}")
    common = dict(side=world.effective_side, max_tasks=world.effective_max_tasks, seed=seed,
                  graph=network.graph, comm_range=network.comm_range, p=network.p,
                  robot_positions=world.robot_positions)
    try:
        if world.variant == "mt" and world.tasks is None:
            drawn = generate_mt(world.robots, tasks_per_robot=world.effective_tasks_per_robot, **common)
        else:
            drawn = generate(world.robots, world.tasks, variant=world.variant,
                             task_positions=world.task_positions, **common)
        if world.robot_types is None:
            return drawn
        kinds = [{"speed": s, "tasks": list(can)} for s, can in world.robot_types]
        return with_types(drawn, kinds, world.task_types, seed=[int(seed), 7])
    except ValueError as exc:
        name, _, rest = str(exc).partition(": ")
        if name in _GENERATOR_KEYS:
            raise ValueError(f"{_GENERATOR_KEYS[name]}: {rest}") from None
        raise ValueError(f"[world]: {exc}") from None


# -- [links] -------------------------------------------------------------------------------

_LINK_KEY = re.compile(r"^\s*(\*|\d+)\s*->\s*(\*|\d+)\s*$")


@dataclass(frozen=True)
class LinksConfig(LinkSpec):
    """The ``[links]`` table: the link model of every directed link (its ``LinkSpec``
    fields) plus per-link overrides.

    ``overrides`` maps "A->B" (A, B robot ids or "*") to a dict of the link keys it
    changes, e.g. ``{"3->5": {"drop": 0.5}, "*->7": {"delay_ms": 40.0}}``.
    """

    overrides: dict = field(default_factory=dict)

    @property
    def default(self) -> LinkSpec:
        return LinkSpec(**{k: getattr(self, k) for k in LINK_KEYS})

    def for_link(self, src: int, dst: int) -> LinkSpec:
        """The spec of the directed link src -> dst, as ``swarm.links.LinkTable`` resolves
        it: the most specific override wins ("A->B", then "*->B", then "A->*"), its keys
        laid over the ``[links]`` defaults."""
        values = {k: getattr(self, k) for k in LINK_KEYS}
        for key in (f"{src}->{dst}", f"*->{dst}", f"{src}->*"):
            if key in self.overrides:
                values.update(self.overrides[key])
                break
        return LinkSpec(**values)

    @property
    def ideal(self) -> bool:
        """No fault on any link (the default and every override are ideal)."""
        return self.default.ideal and all(
            LinkSpec(**{**{k: getattr(self, k) for k in LINK_KEYS}, **ov}).ideal
            for ov in self.overrides.values())

    def config(self) -> dict:
        """The ``[links]`` table as ``swarm.links.LinkTable.from_config`` takes it."""
        out: dict[str, Any] = {k: getattr(self, k) for k in LINK_KEYS}
        if self.overrides:
            out["overrides"] = {k: dict(v) for k, v in self.overrides.items()}
        return out

    def link_table(self, seed: int = 0):
        """A ``swarm.links.LinkTable`` for these links, seeded (per link) by ``seed``."""
        from .links import LinkTable

        return LinkTable.from_config(self.config(), seed=seed)


def parse_links(c: Checker, data: dict, n_robots: int | None) -> LinksConfig:
    """``[links]``; robot ids in override keys are checked against ``n_robots`` if known."""
    t = c.table(data, "links", LINK_KEYS + ("overrides",))
    values = _link_values(c, "[links]", t, defaults=True)
    raw = t.get("overrides", {})
    if not isinstance(raw, dict):
        c.fail("[links] overrides", f"expected a table of 'A->B' = {{ ... }} entries, got {show(raw)}")
    overrides = {}
    for key, ov in raw.items():
        norm = _link_key(c, "[links.overrides]", key, n_robots, allow_all=False)
        label = f"[links.overrides] {key!r}"
        if not isinstance(ov, dict):
            c.fail(label, f"expected a table of link keys ({', '.join(LINK_KEYS)}), got {show(ov)}")
        c.keys(label, ov, LINK_KEYS)
        if norm in overrides:
            c.fail(label, f"duplicates link {norm!r}")
        overrides[norm] = _link_values(c, label, ov, defaults=False)
    return LinksConfig(**values, overrides=overrides)


def _link_values(c: Checker, label: str, t: dict, *, defaults: bool) -> dict:
    out = {}
    for k in LINK_KEYS:
        if k not in t:
            if defaults:
                out[k] = getattr(LinkSpec, k)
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


def _robot_id(c: Checker, where: str, v, n_robots: int | None) -> int:
    i = c.integer(where, v, lo=0)
    if n_robots is not None and i >= n_robots:
        c.fail(where, f"expected a robot id in 0..{n_robots - 1}, got {i}")
    return i


def _link_key(c: Checker, where: str, key, n_robots: int | None, allow_all: bool = True) -> str:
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


# -- [[faults]] ----------------------------------------------------------------------------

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
    ``swarm.faults.from_specs`` gives these entries their meaning as core faults.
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
        from .links import cut_links

        if self.what != "partition":
            raise ValueError("cut_links() is for partition faults")
        targets = self.targets if isinstance(self.targets, str) else [list(g) for g in self.targets]
        return cut_links(targets, n_robots)


ARRIVAL_ENTRY_KEYS = ("at_iteration", "at", "tasks", "count")


def parse_arrivals(c: Checker, data: dict, *, timed: bool | None = None) -> list[dict]:
    """``[[arrivals]]`` as ``swarm.arrivals`` entries: ``at_iteration = K`` (synchronous
    runs) or ``at = SECONDS``, with ``tasks = [[x, y], ...]`` or ``count = N`` (drawn from
    the world's square with the world's seed). ``timed``: the run counts seconds (True:
    ``at`` only) or iterations (False: ``at_iteration``, or ``at`` read as the iteration,
    as ``swarm.solve`` reads it); None takes either. Checked again against each world."""
    raw = data.get("arrivals", [])
    if not isinstance(raw, list):
        c.fail("[[arrivals]]", f"expected an array of tables ([[arrivals]] entries), got {show(raw)}")
    out = []
    for k, a in enumerate(raw):
        label = f"[[arrivals]] #{k + 1}"
        if not isinstance(a, dict):
            c.fail(label, f"expected a table, got {show(a)}")
        c.keys(label, a, ARRIVAL_ENTRY_KEYS)
        if ("at_iteration" in a) == ("at" in a):
            c.fail(label, "give exactly one of at_iteration (an iteration) or at (seconds)")
        if ("tasks" in a) == ("count" in a):
            c.fail(label, "give exactly one of tasks (positions) or count")
        if timed and "at_iteration" in a:
            c.fail(f"{label} at_iteration", "this run counts seconds: use at")
        entry: dict = {}
        if "at_iteration" in a:
            entry["at"] = c.integer(f"{label} at_iteration", a["at_iteration"], lo=1)
        elif timed is False:
            v = a["at"]
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                c.fail(f"{label} at", f"this run counts iterations, as swarm.solve does: expected an "
                       f"integer >= 1 (or at_iteration), got {show(v)}; seconds are for asynchronous runs")
            entry["at"] = v
        else:
            entry["at"] = c.number(f"{label} at", a["at"], lo=0.0)
        if "count" in a:
            entry["count"] = c.integer(f"{label} count", a["count"], lo=1)
        else:
            entry["tasks"] = [list(p) for p in c.points(f"{label} tasks", a["tasks"])]
        out.append(entry)
    return out


def parse_faults(c: Checker, data: dict, n_robots: int | None) -> list[FaultSpec]:
    """``[[faults]]``, sorted by ``at``; robot ids are checked against ``n_robots`` if known."""
    raw = data.get("faults", [])
    if not isinstance(raw, list):
        c.fail("[[faults]]", f"expected an array of tables ([[faults]] entries), got {show(raw)}")
    out = [_fault(c, f"[[faults]] #{k + 1}", f, n_robots) for k, f in enumerate(raw)]
    return sorted(out, key=lambda fs: fs.at)


def _fault(c: Checker, label: str, f, n_robots: int | None) -> FaultSpec:
    if not isinstance(f, dict):
        c.fail(label, f"expected a table, got {show(f)}")
    c.keys(label, f, FAULT_KEYS)
    for key in ("at", "what"):
        if key not in f:
            c.fail(f"{label} {key}", "missing")
    at = c.number(f"{label} at", f["at"], lo=0.0)
    what = c.choice(f"{label} what", f["what"], FAULT_ENTRY_KINDS)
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
            c.fail(f"{label} link", f"expected a table of link keys ({', '.join(LINK_KEYS)}), got {show(lt)}")
        c.keys(f"{label} link:", lt, LINK_KEYS)
        link = _link_values(c, f"{label} link", lt, defaults=False)
    elif what == "link":
        c.fail(f"{label} link", "missing (expected a table such as { drop = 0.5 })")
    targets = _targets(c, f"{label} targets", what, f.get("targets"), n_robots)
    return FaultSpec(at=at, what=what, targets=targets, duration=duration, link=link)


def _targets(c: Checker, where: str, what: str, v, n_robots: int | None):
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
            c.fail(where, f"expected nothing (heal heals every partition), got {show(v)}")
        return ()
    if what == "link":
        if v is None:
            return ("*->*",)
        keys = v if isinstance(v, list) else [v]
        if not keys:
            c.fail(where, "expected at least one link key 'A->B'")
        return tuple(_link_key(c, f"{where}[{k}]", key, n_robots) for k, key in enumerate(keys))
    return _partition(c, where, v, n_robots)


def _partition(c: Checker, where: str, v, n_robots: int | None):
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
        c.fail(where, f"expected {expected}, got {show(v)}")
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


__all__ = [
    "AlgorithmSpec", "Checker", "ConfigError", "FAULT_ENTRY_KINDS", "FaultSpec", "LINK_KEYS",
    "LinksConfig", "NetworkSpec", "WORLD_KEYS", "WorldSpec", "algorithm_name", "check_capacity",
    "draw_world", "parse_algorithm", "parse_faults", "parse_links", "parse_network", "parse_world",
    "show",
]
