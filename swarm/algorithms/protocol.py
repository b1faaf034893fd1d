"""The per-robot algorithm protocol, and the batched form that runs it fast.

Every algorithm is a state machine with no I/O, no clock and no global RNG (docs/architecture.md):

    init(view) -> state          what one robot may know: id, position, tasks, neighbours
    select(state) -> state       Phase 1 (and ACALM's Phase 1.5)
    outgoing(state) -> message   the bid information it broadcasts
    consensus(state, inbox)      Phase 2, inbox = {neighbour id: latest message}
    assignment(state) -> path    its tasks in execution order

Why batched: the in-process engine runs thousands of worlds, so each algorithm is
written once over a *batch* of robots (arrays with a leading robot axis). A robot
process is a batch of one (``RobotMachine``), the engine is a batch of the whole
team. Robots in a batch never read each other's rows: the only way information moves
between robots is a message in an ``Inbox``. That is what makes a one-robot process
and the whole-team engine compute the same thing, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping, Sequence

import numpy as np

#: Protocol version carried by every message; receivers drop other versions.
MESSAGE_VERSION = 1
#: Winner id meaning "nobody": larger than any robot id, so real robots win ties with it.
NO_ROBOT = np.iinfo(np.int64).max


@dataclass(frozen=True)
class View:
    """What robot ``robot`` may know before the auction starts: besides the world's tasks,
    its own speed and which tasks it can do (``capable``: (N_t,) bool; None = all)."""

    robot: int
    position: np.ndarray
    tasks: np.ndarray
    neighbours: tuple[int, ...]
    n_robots: int
    variant: str = "st"
    max_tasks: int = 1
    params: Mapping[str, Any] = field(default_factory=dict)
    speed: float = 1.0
    capable: np.ndarray | None = None

    def to_dict(self) -> dict:
        out = {"robot": self.robot, "position": np.asarray(self.position).tolist(),
               "tasks": np.asarray(self.tasks).tolist(), "neighbours": list(self.neighbours),
               "n_robots": self.n_robots, "variant": self.variant,
               "max_tasks": self.max_tasks, "params": dict(self.params), "speed": self.speed}
        if self.capable is not None:
            out["capable"] = np.asarray(self.capable, dtype=int).tolist()
        return out

    @classmethod
    def from_dict(cls, d: Mapping) -> "View":
        capable = d.get("capable")
        return cls(robot=int(d["robot"]), position=np.asarray(d["position"], dtype=float),
                   tasks=np.asarray(d["tasks"], dtype=float),
                   neighbours=tuple(int(k) for k in d["neighbours"]),
                   n_robots=int(d["n_robots"]), variant=str(d["variant"]),
                   max_tasks=int(d["max_tasks"]), params=dict(d.get("params") or {}),
                   speed=float(d.get("speed", 1.0)),
                   capable=None if capable is None else np.asarray(capable, dtype=bool))


@dataclass(frozen=True)
class TeamView:
    """A batch of views that share the task set and parameters (row r = robot ids[r])."""

    ids: np.ndarray            # (R,) robot ids
    positions: np.ndarray      # (R, 2)
    tasks: np.ndarray          # (N_t, 2)
    n_robots: int
    variant: str
    max_tasks: int
    params: Mapping[str, Any]
    speeds: np.ndarray | None = None     # (R,) each robot's speed; None: all 1
    capable: np.ndarray | None = None    # (R, N_t) bool; None: every robot can do every task

    @property
    def n_tasks(self) -> int:
        return len(self.tasks)

    @property
    def size(self) -> int:
        return len(self.ids)

    def robot_task_distances(self) -> np.ndarray:
        """d_ij for the batch's robots, eq. 3.4."""
        return np.linalg.norm(self.positions[:, None, :] - self.tasks[None, :, :], axis=-1)

    def task_task_distances(self) -> np.ndarray:
        return np.linalg.norm(self.tasks[:, None, :] - self.tasks[None, :, :], axis=-1)

    def speed(self) -> np.ndarray:
        """(R,) the batch's speeds (1 for identical robots)."""
        return np.ones(self.size) if self.speeds is None else np.asarray(self.speeds, dtype=float)

    def can(self) -> np.ndarray:
        """(R, N_t) which tasks each robot of the batch can do."""
        if self.capable is None:
            return np.ones((self.size, self.n_tasks), dtype=bool)
        return np.asarray(self.capable, dtype=bool)

    def robot_task_costs(self) -> np.ndarray:
        """Travel times d_ij / speed_i (the distances for identical robots)."""
        d = self.robot_task_distances()
        return d if self.speeds is None else d / self.speed()[:, None]

    @classmethod
    def of(cls, views: Sequence[View]) -> "TeamView":
        first = views[0]
        speeds = (None if all(v.speed == 1.0 for v in views)
                  else np.array([v.speed for v in views], dtype=float))
        capable = (None if all(v.capable is None for v in views) else np.array(
            [np.ones(len(first.tasks), bool) if v.capable is None else v.capable for v in views],
            dtype=bool))
        return cls(ids=np.array([v.robot for v in views], dtype=np.int64),
                   positions=np.array([v.position for v in views], dtype=float).reshape(-1, 2),
                   tasks=np.asarray(first.tasks, dtype=float), n_robots=first.n_robots,
                   variant=first.variant, max_tasks=first.max_tasks, params=dict(first.params),
                   speeds=speeds, capable=capable)


@dataclass(frozen=True)
class Bids:
    """A stack of S messages: ``sender[s]`` sent ``fields[name][s]`` in round ``round[s]``."""

    sender: np.ndarray                 # (S,) int
    round: np.ndarray                  # (S,) int
    fields: Mapping[str, np.ndarray]   # name -> (S, ...)

    def __len__(self) -> int:
        return len(self.sender)

    def message(self, k: int, algorithm: str, run: str = "") -> dict:
        """Message k as a plain, versioned, serialisable value."""
        return {"v": MESSAGE_VERSION, "alg": algorithm, "run": run,
                "sender": int(self.sender[k]), "round": int(self.round[k]),
                "fields": {name: arr[k].tolist() for name, arr in self.fields.items()}}

    @classmethod
    def stack(cls, messages: Sequence[Mapping], schema: Mapping[str, tuple[Any, tuple]]) -> "Bids":
        """Stack plain messages (sorted by sender by the caller) into arrays."""
        fields = {name: np.array([m["fields"][name] for m in messages], dtype=dtype).reshape(
                      (len(messages),) + shape) for name, (dtype, shape) in schema.items()}
        return cls(sender=np.array([m["sender"] for m in messages], dtype=np.int64),
                   round=np.array([m["round"] for m in messages], dtype=np.int64), fields=fields)


@dataclass(frozen=True)
class Inbox:
    """The messages each robot of a batch received this round.

    ``heard[r, s]`` says whether batch row r received message s. ``heard=None`` is the
    engine's complete-graph case: the senders are exactly the batch's robots, in row
    order, and every robot heard every other one.
    """

    bids: Bids
    heard: np.ndarray | None

    @property
    def everyone(self) -> bool:
        return self.heard is None


class Algorithm:
    """Base class of a batched algorithm; subclasses implement the five protocol steps.

    ``schema`` describes the message fields as {name: (dtype, per-message shape)}, with
    the shape expressed in terms of ``n_tasks``/``n_robots``/``max_tasks`` (L_t) by
    ``message_schema``.
    """

    name: str = ""
    variants: tuple[str, ...] = ("st",)
    #: Whether it solves worlds whose robots differ (speeds, capabilities); if not, the
    #: one-line reason ``algorithms.get`` gives.
    heterogeneous: bool = True
    heterogeneous_refusal: str = ""
    #: The ``View.params`` keys it takes, which a scenario's ``[algorithm]`` may set (K and
    #: diameter default to ``swarm.views.params_for``'s, seed to the run's).
    parameters: tuple[str, ...] = ("K", "diameter", "seed")
    #: The type a parameter must have where it is not a number (a scenario file is checked
    #: against it before any robot starts).
    parameter_types: Mapping[str, type] = {}

    def wrong_type(self, params: Mapping) -> tuple[str, str] | None:
        """The first of ``params`` whose value is not of its ``parameter_types`` type, and
        what is wrong with it (the one rule for scenario files and the API)."""
        for k, kind in self.parameter_types.items():
            if k in params and not isinstance(params[k], kind):
                return k, f"expected a {kind.__name__}, got {params[k]!r}"
        return None

    def init(self, team: TeamView):
        raise NotImplementedError

    def select(self, state):
        raise NotImplementedError

    def outgoing(self, state) -> Bids:
        raise NotImplementedError

    def consensus(self, state, inbox: Inbox):
        raise NotImplementedError

    def assignment(self, state) -> list[tuple[int, ...]]:
        raise NotImplementedError

    def identity(self) -> str:
        """What besides the code decides its results with default parameters (a learned
        bidder's checkpoint file), as a digest; "" when nothing does. A sweep records it,
        so that a resume never mixes rows of two versions."""
        return ""

    def message_schema(self, n_tasks: int, n_robots: int, max_tasks: int) -> dict[str, tuple[Any, tuple]]:
        return {"y": (np.float64, (n_tasks,)), "z": (np.int64, (n_tasks,))}

    def round_of(self, state) -> np.ndarray:
        return state.round

    #: Rounds must line up across robots (GCAA's phases): the asynchronous runners then
    #: step a robot only once it holds its current round from every live neighbour.
    synchronous_rounds: bool = False

    # -- fault hooks: what a robot does when it learns of a crash or a restart; like
    # every step they return a new state and leave their input untouched.
    def forget(self, state, dead_ids):
        """Survivors learn that ``dead_ids`` crashed (liveliness lost), so that the tasks
        those robots held are auctioned again. ``swarm.algorithms.consensus.DeadBids``
        implements it for algorithms that keep winning bids and winners."""
        raise NotImplementedError(f"{self.name}: forget (what survivors do on a crash)")

    def revive(self, state, ids):
        """Robots ``ids`` are alive again (a restart): accept their bids from now on."""
        raise NotImplementedError(f"{self.name}: revive (what robots do on a restart)")

    def released(self, state):
        """A reaction to bids dropped by ``forget`` (e.g. idle robots bid again)."""
        return state

    def rejoin(self, state, round_: int):
        """A restarted robot whose rounds must line up with its neighbours'
        (``synchronous_rounds``) continues from their round ``round_`` with its fresh state."""
        s = copy_state(state)
        s.round = np.full_like(state.round, round_)
        return s

    #: Task-indexed fields (R, N_t) and plain fields an algorithm keeps when tasks arrive
    #: (``add_tasks``); with none, the robots hold a fresh auction over every task.
    kept_on_arrival: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())

    def add_tasks(self, state, team: TeamView):
        """New tasks arrived (appended after the known ones): ``team`` is the batch's view
        of the grown task set. The state continues from a fresh ``init(team)``, keeping the
        columns and fields in ``kept_on_arrival`` (always its round and the robots it
        knows to have crashed), so robots re-auction without a restart."""
        columns, fields_ = self.kept_on_arrival
        return grow_state(self.init(team), state, columns, tuple(fields_) + ("round", "dead"))

    #: The "no bid" value of y (0 for K - d rewards; -inf where bids may be negative).
    empty_bid: float = 0.0

    def winning_bids(self, state) -> np.ndarray | None:
        """(R, N_t) the winning bids each row knows, where the algorithm keeps them
        (asynchronous settling compares them); None otherwise."""
        return None

    def convergence_key(self, state) -> list:
        """Per robot, what the convergence test compares between iterations (thesis 3.5:
        no robot changes its internal assignment state). Defaults to the assignment;
        CBBA adds its winning bids and winners, which can still be travelling on an
        incomplete graph while every path stays put for an iteration."""
        return self.assignment(state)


class RobotMachine:
    """One robot's state machine: the per-robot protocol as a batch of one.

    This is what a robot process runs. ``consensus`` takes the inbox of docs/architecture.md, a
    mapping neighbour id -> plain message; messages are processed in sender order.
    """

    def __init__(self, algorithm: Algorithm, view: View):
        self.algorithm = algorithm
        self.view = view
        self.state = algorithm.init(TeamView.of([view]))
        self._schema = algorithm.message_schema(len(view.tasks), view.n_robots, view.max_tasks)

    def select(self) -> None:
        self.state = self.algorithm.select(self.state)

    def outgoing(self, run: str = "") -> dict:
        return self.algorithm.outgoing(self.state).message(0, self.algorithm.name, run)

    def outgoing_bids(self) -> Bids:
        """This robot's outgoing message as a one-row ``Bids`` (no conversion to lists)."""
        return self.algorithm.outgoing(self.state)

    def consensus(self, inbox: Mapping[int, Mapping]) -> None:
        senders = sorted(inbox)
        if senders:
            bids = Bids.stack([inbox[k] for k in senders], self._schema)
        else:
            bids = Bids(sender=np.zeros(0, np.int64), round=np.zeros(0, np.int64),
                        fields={n: np.zeros((0,) + shp, dtype=dt) for n, (dt, shp) in self._schema.items()})
        self.consensus_bids(bids)

    def consensus_bids(self, bids: Bids) -> None:
        """``consensus`` on messages already stacked, sorted by sender (a robot process
        stacks its neighbours' frames straight from the wire, ``swarm.wire.BidLayout``)."""
        self.state = self.algorithm.consensus(self.state, Inbox(bids, np.ones((1, len(bids)), dtype=bool)))

    def assignment(self) -> tuple[int, ...]:
        return self.algorithm.assignment(self.state)[0]

    def add_tasks(self, view: View) -> None:
        """Tasks arrived: ``view`` is this robot's view of the grown task set."""
        self.view = view
        self.state = self.algorithm.add_tasks(self.state, TeamView.of([view]))
        self._schema = self.algorithm.message_schema(len(view.tasks), view.n_robots, view.max_tasks)

    def forget(self, ids) -> None:
        """Robots ``ids`` crashed (``Algorithm.forget``)."""
        self.state = self.algorithm.forget(self.state, list(ids))

    def revive(self, ids) -> None:
        """Robots ``ids`` are back after a restart (``Algorithm.revive``)."""
        self.state = self.algorithm.revive(self.state, list(ids))

    def rejoin(self, round_: int) -> None:
        """This robot was restarted: continue at its neighbours' round (``Algorithm.rejoin``)."""
        self.state = self.algorithm.rejoin(self.state, round_)

    def convergence_key(self):
        return self.algorithm.convergence_key(self.state)[0]

    @property
    def round(self) -> int:
        return int(self.algorithm.round_of(self.state)[0])


def copy_state(state):
    """A shallow copy whose arrays are fresh (algorithms never mutate their input)."""
    return replace(state, **{k: (v.copy() if isinstance(v, np.ndarray) else v)
                             for k, v in vars(state).items()})


def grow_state(fresh, old, columns: Sequence[str], same: Sequence[str]):
    """``fresh`` (a state over a grown task set) with ``old``'s values in the first columns
    of each task-indexed field in ``columns`` and ``old``'s value of each field in ``same``."""
    out = {}
    for name in columns:
        arr = getattr(fresh, name).copy()
        prev = getattr(old, name)
        arr[:, :prev.shape[1]] = prev
        out[name] = arr
    for name in same:
        v = getattr(old, name)
        out[name] = v.copy() if isinstance(v, np.ndarray) else v
    return replace(fresh, **out)


def merge_rows(old, new, rows: np.ndarray):
    """``new`` for the batch rows in ``rows`` (bool mask), ``old`` elsewhere: how a
    runner steps, or applies a hook to, only some robots of a batch."""
    if rows.all():
        return new
    R = len(rows)
    out = {}
    for f in fields(old):
        a, b = getattr(old, f.name), getattr(new, f.name)
        if isinstance(a, np.ndarray) and a.ndim >= 1 and a.shape[0] == R:
            mask = rows.reshape((R,) + (1,) * (a.ndim - 1))
            out[f.name] = np.where(mask, b, a)
        else:
            out[f.name] = b
    return type(old)(**out)
