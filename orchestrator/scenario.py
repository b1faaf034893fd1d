"""Scenario files: TOML in, a validated ``Scenario`` out, and a resolved TOML back.

A scenario describes one emulator run: the run itself (``[run]``), the world
(``[world]``), the algorithm (``[algorithm]``), the communication graph
(``[network]``), default link faults (``[links]``), a fault schedule
(``[[faults]]``) and where the results go (``[record]``). The format is documented in
``scenarios/README.md``.

Validation is strict: an unknown section or key, a wrong type or an out-of-range value
raises ``ScenarioError`` whose message names the file, the key and what was expected,
e.g. ``scenarios/x.toml: [world] unknown key 'robot' (expected one of: variant, ...)``.
The sections a sweep file shares (``[world]``, ``[algorithm]``, ``[network]``,
``[links]``, ``[[faults]]``) are validated by ``swarm.config``; ``[run]`` and ``[record]``
are the scenario's own.

Only the standard library and ``swarm`` are imported here: no zenoh, no rerun.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm import config
from swarm.config import (AlgorithmSpec, Checker, ConfigError, FaultSpec, LinksConfig, NetworkSpec,
                          WorldSpec)
from swarm.engine import DEFAULT_MAX_ITERATIONS
from swarm.links import parse_link_key
from swarm.options import SEED_MAX
from swarm.world import World

MODES = ("sync", "async")
SECTIONS = ("run", "world", "algorithm", "network", "links", "faults", "record", "arrivals")


class ScenarioError(ConfigError):
    """A scenario that cannot be used; the message names the file and the key."""


# -- the specification --------------------------------------------------------------------

@dataclass(frozen=True)
class RunSpec:
    """The ``[run]`` table: how a scenario's run goes."""

    name: str
    seed: int = 0
    mode: str = "sync"
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    timeout_s: float = 120.0
    period_ms: float = 50.0       # async activation period (and sync retransmission period)
    optimal_time_limit_s: float = 60.0   # the MILP optimum of the summary (never reported as optimal unproven)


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
    links: LinksConfig
    faults: list = field(default_factory=list)
    record: RecordSpec = field(default_factory=RecordSpec)
    arrivals: list = field(default_factory=list)     # swarm.arrivals entries (iterations)

    @property
    def name(self) -> str:
        return self.run.name

    def run_folder(self, out: str | Path | None = None, *, run_id: str) -> Path:
        """The run folder: ``out`` (CLI --out), else ``[record] out``, else
        ``runs/<run id>`` (unique per run: two runs never share a folder)."""
        if out is not None:
            return Path(out)
        if self.record.out is not None:
            return Path(self.record.out)
        return Path("runs") / run_id

    def rrd_path(self, run_folder: str | Path) -> Path:
        """Where the recording goes for a given run folder."""
        if self.record.rrd is None:
            return Path(run_folder) / "recording.rrd"
        p = Path(self.record.rrd)
        return p if p.is_absolute() else Path(run_folder) / p


# -- parsing ----------------------------------------------------------------------------

def scenario_from_dict(data: dict, source: str = "<scenario>", *, base_dir: Path | None = None,
                       path: Path | None = None) -> Scenario:
    """Validate a parsed scenario (the dict ``tomllib`` returns) into a ``Scenario``.

    ``base_dir`` resolves a relative ``[world] file`` (default: the current directory).
    """
    c = Checker(source, ScenarioError)
    c.sections(data, SECTIONS, {"sweep": f"a sweep file: `swarm sweep {source}`, not `swarm run`"})
    run = _parse_run(c, data, path)
    world = config.parse_world(c, data, base_dir=base_dir)
    arrivals = config.parse_arrivals(c, data, timed=run.mode == "async")
    return Scenario(path=path, run=run, world=world,
                    algorithm=config.parse_algorithm(c, data, world.variant, world.heterogeneous),
                    network=config.parse_network(c, data),
                    links=config.parse_links(c, data, world.robots),
                    faults=config.parse_faults(c, data, world.robots),
                    record=_parse_record(c, data), arrivals=arrivals)


def _parse_run(c: Checker, data: dict, path: Path | None) -> RunSpec:
    t = c.table(data, "run", ("name", "seed", "mode", "max_iterations", "timeout_s", "period_ms",
                              "optimal_time_limit_s"))
    default_name = path.stem if path is not None else "scenario"
    name = c.string("[run] name", t.get("name", default_name))
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        c.fail("[run] name", f"expected letters, digits, '_', '-' or '.' (used in key expressions "
                             f"and folder names), got {name!r}")
    run = RunSpec(
        name=name,
        seed=c.integer("[run] seed", t.get("seed", 0), lo=0, hi=SEED_MAX),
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
    return run


def _parse_record(c: Checker, data: dict) -> RecordSpec:
    t = c.table(data, "record", ("rrd", "out", "serve"))
    paths = {}
    for key, what in (("rrd", "a file path"), ("out", "a folder path")):
        v = t.get(key)
        if v is not None:
            v = c.string(f"[record] {key}", v)
            if not v.strip():
                c.fail(f"[record] {key}", f"expected {what}, got an empty string")
        paths[key] = v
    return RecordSpec(**paths, serve=c.boolean("[record] serve", t.get("serve", False)))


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
    so does ``[world] file``. Otherwise ``swarm.config.draw_world`` draws it from the
    seed, as a sweep draws its worlds.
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
        _check_robot_ids(sc, world.n_robots, source, where)
        return world
    try:
        world = config.draw_world(ws, sc.network, sc.run.seed)
    except ValueError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return dataclasses.replace(world, meta={**world.meta, "scenario": sc.run.name})


def _link_ids(keys) -> list[int]:
    """The robot ids link keys ("3->5", "*->7") name."""
    return [i for key in keys for i in parse_link_key(key) if i is not None]


def _robot_ids(fault: FaultSpec, n_robots: int) -> list[int]:
    """The robot ids a parsed fault names."""
    if fault.what in ("crash", "pause", "restart"):
        return list(fault.targets)
    if fault.what == "partition":
        return [i for group in fault.groups(n_robots) for i in group]
    if fault.what == "link":
        return _link_ids(fault.targets)
    return []


def _check_robot_ids(sc: Scenario, n_robots: int, source: str, where: str) -> None:
    """Fault targets and link overrides were checked against ``[world] robots``; a world
    file (``where``) may hold another number of robots."""
    def refuse(key: str, i: int) -> None:
        raise ScenarioError(f"{source}: {key}: robot {i} is not in the world of {where} "
                            f"(robots 0..{n_robots - 1})")
    for f in sc.faults:
        for i in _robot_ids(f, n_robots):
            if i >= n_robots:
                refuse(f"[[faults]] {f.what} at {f.at:g} s", i)
    for key in sc.links.overrides:
        for i in _link_ids([key]):
            if i >= n_robots:
                refuse(f"[links.overrides] {key!r}", i)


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
    if ws.tasks_per_robot is not None:
        per = ws.tasks_per_robot
        world["tasks_per_robot"] = list(per) if isinstance(per, tuple) else per
    if ws.file is None:
        side = ws.effective_side
        world["side"] = list(side) if isinstance(side, tuple) else side
    world["max_tasks"] = max_tasks
    if ws.robot_positions is not None:
        world["robot_positions"] = [list(p) for p in ws.robot_positions]
    if ws.task_positions is not None:
        world["task_positions"] = [list(p) for p in ws.task_positions]
    if ws.robot_types is not None:
        world["robot_types"] = [{"speed": s, "tasks": list(can)} for s, can in ws.robot_types]
        world["task_types"] = list(ws.task_types)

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
        "arrivals": [{("at" if sc.run.mode == "async" else "at_iteration"): a["at"],
                      **{k: v for k, v in a.items() if k != "at"}} for a in sc.arrivals] or None,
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
    "AlgorithmSpec", "FaultSpec", "LinksConfig", "NetworkSpec", "RecordSpec", "RunSpec",
    "Scenario", "ScenarioError", "WorldSpec", "build_world", "dump_toml", "load_scenario",
    "parse_override", "resolved_dict", "scenario_from_dict",
]
