"""The MRTA world of thesis chapter III: robots, tasks, the variant and the comm graph.

A ``World`` is immutable data plus the derived quantities every algorithm and the
optimum need: the robot-task distances d_ij (eq. 3.4), the task-task distances
d_{N_r+k, j} (eq. 3.5), open-path costs (eq. 3.26) and the team cost over the
allocation graph's edges (eq. 3.29). Validation happens once, at construction, so
that everything downstream can trust the shapes.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from . import graphs

VARIANTS = ("st", "mt")

#: The thesis' world generators (4.6.1 and 5.6.1).
ST_SIDE = 15.0
MT_SIDES = (25.0, 55.0)
MT_TASKS_PER_ROBOT = (2, 4)
MT_DEFAULT_MAX_TASKS = 4

Path_ = tuple[int, ...]

#: the largest coordinate (in absolute value) and the speed range a world may use: within
#: them every distance and travel time stays far below 2**53, where the reward constant
#: K = floor(longest) + 1 would no longer exceed the longest cost (and far below where
#: distances overflow float64)
MAX_COORDINATE = 1e9
SPEED_RANGE = (1e-6, 1e6)


def _as_points(name: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a list of [x, y] pairs ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (N, 2), got {arr.shape}")
    if len(arr) == 0:
        raise ValueError(f"{name}: needs at least one entry")
    if not np.isfinite(arr).all():
        bad = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise ValueError(f"{name}[{bad}]: coordinates must be finite, got {arr[bad].tolist()}")
    if (np.abs(arr) > MAX_COORDINATE).any():
        bad = int(np.argwhere(np.abs(arr) > MAX_COORDINATE)[0][0])
        raise ValueError(f"{name}[{bad}]: coordinates must lie within +-{MAX_COORDINATE:g}, "
                         f"got {arr[bad].tolist()}")
    arr = arr.copy()
    arr.setflags(write=False)
    return arr


def _as_speeds(value, n_robots: int) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("speeds: expected one positive number per robot") from None
    if v.shape != (n_robots,):
        raise ValueError(f"speeds: expected {n_robots} numbers (one per robot), got shape {v.shape}")
    bad = np.flatnonzero(~np.isfinite(v) | (v <= 0))
    if len(bad):
        raise ValueError(f"speeds[{int(bad[0])}]: must be a finite number > 0, got {v[bad[0]]}")
    lo, hi = SPEED_RANGE
    bad = np.flatnonzero((v < lo) | (v > hi))
    if len(bad):
        raise ValueError(f"speeds[{int(bad[0])}]: must lie within [{lo:g}, {hi:g}], got {v[bad[0]]}")
    v = v.copy()
    v.setflags(write=False)
    return v


def _as_capable(value, n_robots: int, n_tasks: int) -> np.ndarray:
    try:
        c = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"capable: expected an ({n_robots}, {n_tasks}) 0/1 matrix") from None
    if c.shape != (n_robots, n_tasks):
        raise ValueError(f"capable: expected shape ({n_robots}, {n_tasks}) (robots x tasks), "
                         f"got {c.shape}")
    if not np.isin(c, (0, 1)).all():
        bad = np.argwhere(~np.isin(c, (0, 1)))[0]
        raise ValueError(f"capable[{bad[0]}][{bad[1]}]: entries must be 0 or 1, got {c[tuple(bad)]}")
    c = c.astype(bool)
    c.setflags(write=False)
    return c


def capable_assignment(capable: np.ndarray, max_tasks: int) -> np.ndarray:
    """A robot for every task that respects ``capable`` and ``max_tasks`` (a maximum
    bipartite matching of tasks to robot slots); -1 for tasks left over."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import maximum_bipartite_matching

    slots = np.repeat(capable.T.astype(np.int8), max_tasks, axis=1)   # task x (robot, slot)
    match = maximum_bipartite_matching(csr_matrix(slots), perm_type="column")
    return np.where(match >= 0, match // max_tasks, -1)


def _check_coverable(capable: np.ndarray, max_tasks: int) -> None:
    """One clear error when no allocation can cover every task."""
    nobody = np.flatnonzero(~capable.any(axis=0))
    if len(nobody):
        raise ValueError(f"capable: no robot can do task {int(nobody[0])}"
                         + (f" (nor {len(nobody) - 1} more)" if len(nobody) > 1 else ""))
    if capable.all():
        return
    owner = capable_assignment(capable, max_tasks)
    left = np.flatnonzero(owner < 0)
    if len(left):
        covered = len(owner) - len(left)
        raise ValueError(
            f"capable: the robots able to do them can take at most {covered} of the "
            f"{len(owner)} tasks (max_tasks {max_tasks} each); task {int(left[0])} is left over")


@dataclass(frozen=True, eq=False)
class World:
    """Robots and tasks in the plane, the MRTA variant and the communication graph.

    ``comm=None`` means the complete graph; otherwise an (N_r, N_r) symmetric 0/1 array.
    ``max_tasks`` is L_t (eq. 3.23); it must be 1 for the ST-SR-IA variant.

    Heterogeneous robots: ``speeds`` (one positive number per robot) makes a robot's cost
    its travel time, distance / speed; ``capable`` (an N_r x N_t 0/1 matrix) says which
    tasks each robot can do. ``None`` for either means the thesis' identical robots.
    """

    robots: np.ndarray
    tasks: np.ndarray
    variant: str = "st"
    max_tasks: int = 1
    comm: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    speeds: np.ndarray | None = None
    capable: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "robots", _as_points("robots", self.robots))
        object.__setattr__(self, "tasks", _as_points("tasks", self.tasks))
        if self.variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {VARIANTS}, got {self.variant!r}")
        if isinstance(self.max_tasks, bool) or not isinstance(self.max_tasks, (int, np.integer)):
            raise ValueError(f"max_tasks: expected an integer, got {self.max_tasks!r}")
        object.__setattr__(self, "max_tasks", int(self.max_tasks))
        if self.max_tasks < 1:
            raise ValueError(f"max_tasks: must be >= 1, got {self.max_tasks}")
        if self.variant == "st" and self.max_tasks != 1:
            raise ValueError(f"max_tasks: the ST-SR-IA variant allows one task per robot, got {self.max_tasks}")
        if self.n_robots * self.max_tasks < self.n_tasks:
            raise ValueError(
                f"capacity: {self.n_robots} robots x max_tasks {self.max_tasks} cannot cover "
                f"{self.n_tasks} tasks")
        if self.comm is not None:
            try:
                comm = np.asarray(self.comm, dtype=float)
            except (TypeError, ValueError):
                raise ValueError("comm: expected an (N_r, N_r) 0/1 array or null") from None
            n = self.n_robots
            if comm.shape != (n, n):
                raise ValueError(f"comm: expected shape ({n}, {n}), got {comm.shape}")
            if not np.isin(comm, (0, 1)).all():
                raise ValueError("comm: entries must be 0 or 1")
            if not (comm == comm.T).all():
                bad = np.argwhere(comm != comm.T)[0]
                raise ValueError(f"comm: must be symmetric (g_ik = g_ki), differs at {bad.tolist()}")
            comm = comm.astype(np.int8)
            np.fill_diagonal(comm, 0)
            if not graphs.is_connected(comm):
                raise ValueError("comm: the communication graph must be connected")
            comm.setflags(write=False)
            object.__setattr__(self, "comm", comm)
        if self.speeds is not None:
            object.__setattr__(self, "speeds", _as_speeds(self.speeds, self.n_robots))
        if self.capable is not None:
            capable = _as_capable(self.capable, self.n_robots, self.n_tasks)
            object.__setattr__(self, "capable", capable)
            _check_coverable(capable, self.max_tasks)

    # -- sizes and graphs -------------------------------------------------------
    @property
    def n_robots(self) -> int:
        return len(self.robots)

    @property
    def n_tasks(self) -> int:
        return len(self.tasks)

    @cached_property
    def adjacency(self) -> np.ndarray:
        """The comm graph as a 0/1 array (complete when ``comm`` is None)."""
        return graphs.complete(self.n_robots) if self.comm is None else self.comm

    @property
    def is_complete_graph(self) -> bool:
        n = self.n_robots
        return self.comm is None or bool(self.adjacency[~np.eye(n, dtype=bool)].all())

    def neighbours(self, i: int) -> tuple[int, ...]:
        return graphs.neighbours(self.adjacency, i)

    @cached_property
    def diameter(self) -> int:
        return graphs.diameter(self.adjacency)

    # -- heterogeneous robots -----------------------------------------------------
    @cached_property
    def is_heterogeneous(self) -> bool:
        """Whether robots are other than the thesis' identical unit-speed robots (a speed
        other than 1, or a task some robot cannot do)."""
        return ((self.speeds is not None and bool((self.speeds != 1.0).any()))
                or (self.capable is not None and not bool(self.capable.all())))

    @cached_property
    def speed(self) -> np.ndarray:
        """Each robot's speed (all 1 for identical robots): shape (N_r,)."""
        v = np.ones(self.n_robots) if self.speeds is None else self.speeds.copy()
        v.setflags(write=False)
        return v

    @cached_property
    def can(self) -> np.ndarray:
        """Which tasks each robot can do (all for identical robots): (N_r, N_t) bool."""
        c = np.ones((self.n_robots, self.n_tasks), dtype=bool) if self.capable is None \
            else self.capable.astype(bool)
        c.setflags(write=False)
        return c

    @cached_property
    def robot_task_cost(self) -> np.ndarray:
        """Robot i's travel time to task j, d_ij / speed_i, +inf where it cannot do j."""
        c = self.robot_task / self.speed[:, None]
        c = np.where(self.can, c, np.inf)
        c.setflags(write=False)
        return c

    # -- distances and costs ------------------------------------------------------
    @cached_property
    def robot_task(self) -> np.ndarray:
        """d_ij, eq. 3.4: shape (N_r, N_t)."""
        d = np.linalg.norm(self.robots[:, None, :] - self.tasks[None, :, :], axis=-1)
        d.setflags(write=False)
        return d

    @cached_property
    def task_task(self) -> np.ndarray:
        """d_{N_r+k, j}, eq. 3.5: shape (N_t, N_t)."""
        d = np.linalg.norm(self.tasks[:, None, :] - self.tasks[None, :, :], axis=-1)
        d.setflags(write=False)
        return d

    def path_cost(self, robot: int, path: Sequence[int]) -> float:
        """D(p_i), eq. 3.26: an open path from the robot's start (no return), travelled at
        the robot's speed (its length when robots are identical)."""
        if len(path) == 0:
            return 0.0
        cost = float(self.robot_task[robot, path[0]])
        for a, b in zip(path[:-1], path[1:]):
            cost += float(self.task_task[a, b])
        return cost if self.speeds is None else cost / float(self.speeds[robot])

    def team_cost(self, paths: Sequence[Sequence[int]]) -> float:
        """C(E_a), eq. 3.29: the sum of all allocation-graph edge weights."""
        return float(sum(self.path_cost(i, p) for i, p in enumerate(paths)))

    def allocation_edges(self, paths: Sequence[Sequence[int]]) -> list[tuple[str, str, float]]:
        """E_a (eq. 3.20 / 3.27) as (from, to, weight) with nodes named 'r<i>' and 't<j>';
        a weight is the robot's travel time along the edge."""
        edges = []
        for i, p in enumerate(paths):
            prev = f"r{i}"
            for l, j in enumerate(p):
                w = self.robot_task[i, j] if l == 0 else self.task_task[p[l - 1], j]
                edges.append((prev, f"t{j}", float(w) / float(self.speed[i])))
                prev = f"t{j}"
        return edges

    def check_paths(self, paths: Sequence[Sequence[int]], *, complete: bool = True) -> list[str]:
        """Everything wrong with an allocation (empty list = feasible).

        Feasible means: one path per robot, at most L_t tasks each, only tasks the robot
        can do, every task in at most one path (conflict-free) and, with ``complete``, in
        exactly one.
        """
        problems = []
        if len(paths) != self.n_robots:
            return [f"expected {self.n_robots} paths, got {len(paths)}"]
        owner: dict[int, int] = {}
        for i, p in enumerate(paths):
            if len(p) > self.max_tasks:
                problems.append(f"robot {i} holds {len(p)} tasks > max_tasks {self.max_tasks}")
            for j in p:
                if not (0 <= j < self.n_tasks):
                    problems.append(f"robot {i} holds unknown task {j}")
                    continue
                if self.capable is not None and not self.capable[i, j]:
                    problems.append(f"robot {i} holds task {j}, which it cannot do")
                if j in owner:
                    problems.append(f"task {j} held by robots {owner[j]} and {i}")
                else:
                    owner[j] = i
        if complete:
            missing = sorted(set(range(self.n_tasks)) - set(owner))
            if missing:
                problems.append(f"tasks not assigned: {missing}")
        return problems

    def reward_constant(self) -> float:
        """K of eq. 4.1-4.2: K > max d_ij.

        22 is the constant of the authors' code for 15 x 15 worlds (diagonal 21.2); larger
        worlds take the next integer above twice their largest robot-task distance, so that
        path-based scores (CBBA) stay positive too. With speeds, costs are travel times and
        K exceeds the slowest robot's.
        """
        slowest = float(self.speed.min())
        longest = float(self.robot_task.max()) / slowest
        if self.variant == "mt" and self.n_tasks > 1:
            longest = max(longest, float(self.robot_task.max() + self.task_task.max()) / slowest)
        return 22.0 if longest < 22.0 else float(math.floor(longest) + 1.0)

    # -- (de)serialisation --------------------------------------------------------
    def to_dict(self) -> dict:
        out = {
            "robots": self.robots.tolist(),
            "tasks": self.tasks.tolist(),
            "variant": self.variant,
            "max_tasks": self.max_tasks,
            "comm": None if self.comm is None else self.comm.astype(int).tolist(),
        }
        if self.speeds is not None:
            out["speeds"] = self.speeds.tolist()
        if self.capable is not None:
            out["capable"] = self.capable.astype(int).tolist()
        if self.meta:
            out["meta"] = self.meta
        return out

    @classmethod
    def expect(cls, value, what: str = "world") -> "World":
        """``value`` when it is a World, else a TypeError naming ``what``: the public entry
        points (``run_sync``, ``optimal``) take worlds from users' code."""
        if not isinstance(value, cls):
            raise TypeError(f"{what}: expected a swarm.World, got {type(value).__name__}")
        return value

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "world") -> "World":
        if not isinstance(data, dict):
            raise ValueError(f"{source}: expected a JSON object, got {type(data).__name__}")
        known = {"robots", "tasks", "variant", "max_tasks", "comm", "meta", "speeds", "capable"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {unknown}; expected {sorted(known)}")
        for key in ("robots", "tasks"):
            if key not in data:
                raise ValueError(f"{source}: missing key {key!r}")
        variant = data.get("variant", "st")
        max_tasks = data.get("max_tasks", 1 if variant == "st" else MT_DEFAULT_MAX_TASKS)
        try:
            return cls(robots=data["robots"], tasks=data["tasks"], variant=variant,
                       max_tasks=max_tasks, comm=data.get("comm"), meta=data.get("meta") or {},
                       speeds=data.get("speeds"), capable=data.get("capable"))
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json() + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "World":
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ValueError(f"{path}: cannot read world file ({exc.strerror})") from None
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not a text file (byte {exc.start} is not UTF-8)") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
        except RecursionError:
            raise ValueError(f"{path}: invalid JSON (nested too deeply)") from None
        return cls.from_dict(data, source=str(path))

    def with_comm(self, comm: np.ndarray | None) -> "World":
        return World(self.robots, self.tasks, self.variant, self.max_tasks, comm, dict(self.meta),
                     self.speeds, self.capable)

    def subset(self, robots=None, tasks=None, *, comm=None, meta=None) -> "World":
        """The world of some of its robots and tasks (index arrays or masks; None = all),
        each keeping its speed and capabilities. ``comm`` is the new graph (None: complete)."""
        r = slice(None) if robots is None else np.asarray(robots)
        t = slice(None) if tasks is None else np.asarray(tasks)
        capable = None if self.capable is None else self.capable[r][:, t]
        return World(self.robots[r], self.tasks[t], self.variant, self.max_tasks, comm,
                     dict(self.meta) if meta is None else meta,
                     None if self.speeds is None else self.speeds[r], capable)


# -- generators ----------------------------------------------------------------------

def _rng(seed) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _pick(value, rng: np.random.Generator, integer: bool = False):
    """A number, or a (low, high) range to draw uniformly from (inclusive for integers)."""
    if isinstance(value, (tuple, list)):
        lo, hi = value
        return int(rng.integers(lo, hi + 1)) if integer else float(rng.uniform(lo, hi))
    return int(value) if integer else float(value)


def generate(n_robots: int, n_tasks: int | None = None, *, side=ST_SIDE, variant: str = "st",
             max_tasks: int | None = None, seed=0, graph: str = "complete",
             comm_range: float | None = None, p: float = 0.2,
             robot_positions=None, task_positions=None) -> World:
    """A world with robots and tasks drawn uniformly in a [0, side]^2 square.

    ``side`` may be a (low, high) range (drawn once per world). ``graph`` names a
    ``swarm.graphs`` builder; "disk" without ``comm_range`` uses the smallest range
    that keeps the robots connected, ``p`` is the "random" graph's edge probability.
    Explicit ``robot_positions`` / ``task_positions`` replace the draws they cover.
    """
    rng = _rng(seed)
    if n_tasks is None:
        n_tasks = n_robots
    side_v = _pick(side, rng)
    if max_tasks is None:
        max_tasks = 1 if variant == "st" else MT_DEFAULT_MAX_TASKS
    robots = (np.asarray(robot_positions, dtype=float) if robot_positions is not None
              else rng.uniform(0.0, side_v, size=(n_robots, 2)))
    tasks = (np.asarray(task_positions, dtype=float) if task_positions is not None
             else rng.uniform(0.0, side_v, size=(n_tasks, 2)))
    comm = None
    if graph != "complete":
        comm = graphs.build(graph, n_robots, positions=robots, comm_range=comm_range, p=p, rng=rng)
        if not graphs.is_connected(comm):
            raise ValueError(f"comm_range: {comm_range} leaves the robots disconnected (omit it to "
                             f"use the smallest connected range, {graphs.min_connected_range(robots):.3f})")
    meta = {"side": side_v, "graph": graph}
    if not isinstance(seed, np.random.Generator):
        meta["seed"] = seed
    return World(robots, tasks, variant, max_tasks, comm, meta)


def generate_st(n: int, seed=0, *, side=ST_SIDE, graph: str = "complete") -> World:
    """The thesis' ST-SR-IA worlds (4.6.1): N_r = N_t = n, uniform in a 15 x 15 square."""
    return generate(n, n, side=side, variant="st", seed=seed, graph=graph)


def generate_mt(n_robots: int, seed=0, *, tasks_per_robot=MT_TASKS_PER_ROBOT, side=MT_SIDES,
                max_tasks: int = MT_DEFAULT_MAX_TASKS, graph: str = "complete",
                comm_range: float | None = None, p: float = 0.2, robot_positions=None) -> World:
    """The thesis' MT-SR-IA worlds (5.6.1): 2 to 4 tasks per robot, sides 25 to 55."""
    rng = _rng(seed)
    per = _pick(tasks_per_robot, rng, integer=True)
    per = min(per, max_tasks)
    world = generate(n_robots, per * n_robots, side=side, variant="mt", max_tasks=max_tasks,
                     seed=rng, graph=graph, comm_range=comm_range, p=p,
                     robot_positions=robot_positions)
    meta = dict(world.meta, tasks_per_robot=per)
    if not isinstance(seed, np.random.Generator):
        meta["seed"] = seed
    return World(world.robots, world.tasks, "mt", max_tasks, world.comm, meta)


def with_types(world: World, robot_types: Sequence[dict], task_types: Sequence[str], seed=0) -> World:
    """``world`` with heterogeneous robots: robot i gets type i mod len(robot_types) (in
    turn), each task a type drawn uniformly from ``task_types``. A robot type is
    ``{"speed": s, "tasks": [task type, ...]}`` (the task types it can do).

    The types are recorded in ``meta`` (``robot_type``, ``task_type``: indices) for the
    recording's markers. A draw no robot can cover is the World's one clear error."""
    rng = _rng(seed)
    names = list(task_types)
    rtype = np.arange(world.n_robots) % len(robot_types)
    ttype = rng.integers(len(names), size=world.n_tasks)
    speeds = np.array([float(robot_types[k]["speed"]) for k in rtype])
    does = np.array([[name in robot_types[k]["tasks"] for name in names] for k in range(len(robot_types))])
    capable = does[rtype][:, ttype]
    meta = dict(world.meta, robot_type=rtype.tolist(), task_type=ttype.tolist())
    return dataclasses.replace(world, speeds=speeds,
                               capable=None if capable.all() else capable.astype(np.int8), meta=meta)


def worlds(count: int, make, seed: int = 0) -> Iterable[World]:
    """``count`` independent worlds: world k uses the child seed (seed, k)."""
    for k in range(count):
        yield make(np.random.default_rng([seed, k]))
