"""CBBA: the Consensus-Based Bundle Algorithm (Choi, Brunet, How, IEEE T-RO 2009) for MT-SR-IA.

Each robot i keeps a bundle b_i (tasks in the order it added them), a path p_i (the same
tasks in execution order), winning bids y_i, winners z_i and timestamps s_i (thesis 5.2).

Phase 1 (``select``, bundle construction). While |b_i| < L_t:

- for every task j not in b_i, the least added open-path length over all insertion
  positions, Delta D_ij = min_n D(p_i (+)_n j) - D(p_i) (thesis eq. 5.1, D of eq. 3.26,
  no return to the start), and the raw marginal score K - Delta D_ij;
- **cap** (choice): the bid is c_ij = min(K - Delta D_ij, y_i,b_last), where b_last is the
  last task of the bundle (no cap on the first task). With an open path K - Delta D is
  *not* diminishing: a task placed near the far end of the path can make a later task
  cheaper to add than it would have been first. The paper's convergence argument needs
  diminishing marginal gain (DMG) of the bids that are sent. Capping each new bid at
  the previous bid of the bundle makes the bids along every bundle non-increasing
  (y_i,b_1 >= y_i,b_2 >= ...), the property of DMG that argument uses: a bid placed
  later in a bundle never outbids one placed before it, so the tail that a lost task
  invalidates never holds a higher bid than the lost task (the "bid warping" proposed
  for non-DMG scores by Johnson, Ponda, Choi & How, 2010). The path and its
  length still use the true Delta D; only the published bid is capped;
- h_ij = 1(c_ij > y_ij) (strict, as in the paper and CBAA: a robot never bids on a
  tie); J_i = argmax_j c_ij h_ij, ties to the lower task index; J_i is inserted at
  its least-added-distance position (ties to the earlier position), appended to b_i,
  and y_iJ = c_iJ, z_iJ = i. Stop when no h_ij is 1.

Reward constant K: ``team.params["K"]`` (``World.reward_constant``: above max d_ij +
max task-task distance on MT worlds). Any Delta D is at most max(max d_ij, max task-task
distance) (insertion at the end costs one edge), so every score, capped or not, is
positive and beats the initial y = 0.

Phase 2 (``consensus``): Table I of the paper (``bundle_consensus``; bid ties to the lower
robot index), senders in ascending id, timestamps = iteration numbers (a message sent in
iteration t carries s_k[k] = t = round + 1; 0 = never heard), then bundle
release: the first lost bundle task and every later one leave b_i and p_i, and the
later ones' y/z are reset where i still named itself.

Heterogeneous robots: Delta D_ij is divided by the robot's speed (the added travel time,
K exceeding the slowest robot's), and h_ij is 0 on a task the robot cannot do.

``assignment`` returns each robot's path p_i; ``convergence_key`` adds y_i and z_i, so that
the engine declares convergence only when no robot's internal state (path, bids, winners)
changed during an iteration (thesis 3.5). ST worlds (L_t = 1) use the same code; on
a complete graph it then gives CBAA's assignment (tests/test_cbba.py checks this).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bundle_consensus import bundle_consensus, release
from .consensus import DeadBids
from .protocol import NO_ROBOT, Algorithm, Bids, Inbox, TeamView, copy_state


@dataclass
class CBBAState:
    ids: np.ndarray        # (R,) robot ids
    speed: np.ndarray      # (R,) speeds: a path's cost is its length / speed
    can: np.ndarray        # (R, N_t) bool: the tasks each robot can do
    d_robot: np.ndarray    # (R, N_t) d_ij
    d_task: np.ndarray     # (N_t, N_t) task-task distances
    K: float
    max_tasks: int
    bundle: np.ndarray     # (R, L_t) task ids in the order added, -1 padded
    path: np.ndarray       # (R, L_t) the same tasks in execution order, -1 padded
    length: np.ndarray     # (R,) |b_i|
    bids: np.ndarray       # (R, L_t) the bid placed for each bundle position
    y: np.ndarray          # (R, N_t) winning bids
    z: np.ndarray          # (R, N_t) winners (NO_ROBOT: nobody)
    s: np.ndarray          # (R, N_r) timestamps of the latest information from each robot
    round: np.ndarray      # (R,) completed consensus rounds
    dead: np.ndarray       # (R, N_r) robots each row knows to have crashed


def insertion_costs(d_robot: np.ndarray, d_task: np.ndarray, path: np.ndarray,
                    length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least added open-path length of every task, and where (eq. 5.1), per robot.

    Returns (delta (R, N_t), position (R, N_t)); position n means "insert before p_n"
    (n = |p| appends). Ties go to the earliest position.
    """
    R, L = path.shape
    T = d_robot.shape[1]
    pos = np.arange(L + 1)
    safe = np.where(path >= 0, path, 0)
    # prev[r, n, :] distance from the node before position n to every task.
    prev = np.empty((R, L + 1, T))
    prev[:, 0] = d_robot
    prev[:, 1:] = d_task[safe]
    # next node at position n (the current p_n), when n < |p|.
    has_next = pos[None, :L] < length[:, None]                       # (R, L)
    nxt = np.where(has_next[:, :, None], d_task[safe], 0.0)          # (R, L, T) d(j, p_n)
    # d(prev_n, p_n): the edge that an insertion at n replaces.
    first = np.take_along_axis(d_robot, safe[:, :1], axis=1)[:, 0]   # d(i, p_0)
    inner = d_task[safe[:, :-1], safe[:, 1:]] if L > 1 else np.zeros((R, 0))
    edge = np.where(has_next, np.concatenate([first[:, None], inner], axis=1), 0.0)
    delta = prev.copy()
    delta[:, :L] += nxt - edge[:, :, None]
    delta[pos[None, :] > length[:, None]] = np.inf
    best = np.argmin(delta, axis=1)
    return np.take_along_axis(delta, best[:, None, :], axis=1)[:, 0], best


def insert_tasks(path: np.ndarray, at: np.ndarray, tasks: np.ndarray) -> np.ndarray:
    """Paths (K, L) with ``tasks[k]`` inserted before position ``at[k]`` of row k (the tail
    shifts right by one; ``at`` = the path's length appends), as eq. 5.1 places a task."""
    cols = np.arange(path.shape[1])[None, :]
    at = np.asarray(at)[:, None]
    shifted = np.concatenate([path[:, :1], path[:, :-1]], axis=1)
    return np.where(cols < at, path, np.where(cols == at, np.asarray(tasks)[:, None], shifted))


class CBBA(DeadBids, Algorithm):
    name = "cbba"
    variants = ("mt", "st")
    #: on an arrival robots keep their bundles and the bids they know, and add new tasks
    #: where they still have room
    kept_on_arrival = (("y", "z"), ("bundle", "path", "length", "bids", "s"))

    def message_schema(self, n_tasks: int, n_robots: int, max_tasks: int):
        return {"y": (np.float64, (n_tasks,)), "z": (np.int64, (n_tasks,)),
                "s": (np.int64, (n_robots,))}

    def init(self, team: TeamView) -> CBBAState:
        R, T, L = team.size, team.n_tasks, int(team.max_tasks)
        return CBBAState(ids=team.ids.copy(), speed=team.speed(), can=team.can(),
                         d_robot=team.robot_task_distances(),
                         d_task=team.task_task_distances(), K=float(team.params["K"]),
                         max_tasks=L, bundle=np.full((R, L), -1, dtype=np.int64),
                         path=np.full((R, L), -1, dtype=np.int64),
                         length=np.zeros(R, dtype=np.int64), bids=np.zeros((R, L)),
                         y=np.zeros((R, T)), z=np.full((R, T), NO_ROBOT, dtype=np.int64),
                         s=np.zeros((R, team.n_robots), dtype=np.int64),
                         round=np.zeros(R, dtype=np.int64),
                         dead=np.zeros((R, team.n_robots), dtype=bool))

    def select(self, state: CBBAState) -> CBBAState:
        s = copy_state(state)
        R, T = s.y.shape
        L = s.max_tasks
        rows_all = np.arange(R)
        in_bundle = np.zeros((R, T + 1), dtype=bool)
        br, bc = np.nonzero(s.bundle >= 0)
        in_bundle[br, s.bundle[br, bc]] = True
        in_bundle = in_bundle[:, :T]
        active = s.length < L
        while active.any():
            rows = rows_all[active]
            delta, where = insertion_costs(s.d_robot[rows], s.d_task, s.path[rows], s.length[rows])
            score = s.K - delta / s.speed[rows, None]
            n = s.length[rows]
            last = s.bids[rows, np.maximum(n - 1, 0)]
            score = np.where((n > 0)[:, None], np.minimum(score, last[:, None]), score)
            h = (score > s.y[rows]) & ~in_bundle[rows] & s.can[rows]
            can = h.any(axis=1)
            active[rows[~can]] = False
            rows, score, where, h, n = rows[can], score[can], where[can], h[can], n[can]
            if len(rows) == 0:
                break
            J = np.argmax(np.where(h, score, -np.inf), axis=1)
            k = np.arange(len(rows))
            bid = score[k, J]
            at = where[k, J]
            s.path[rows] = insert_tasks(s.path[rows], at, J)
            s.bundle[rows, n] = J
            s.bids[rows, n] = bid
            s.length[rows] = n + 1
            s.y[rows, J] = bid
            s.z[rows, J] = s.ids[rows]
            in_bundle[rows, J] = True
            active[rows[s.length[rows] >= L]] = False
        return s

    def _stamped(self, state: CBBAState) -> np.ndarray:
        """s with each robot's own entry set to the current time (iteration number)."""
        s = state.s.copy()
        s[np.arange(len(state.ids)), state.ids] = state.round + 1
        return s

    def outgoing(self, state: CBBAState) -> Bids:
        return Bids(sender=state.ids, round=state.round,
                    fields={"y": state.y, "z": state.z, "s": self._stamped(state)})

    def consensus(self, state: CBBAState, inbox: Inbox) -> CBBAState:
        st = copy_state(state)
        y, z, s = bundle_consensus(st.ids, st.y, st.z, self._stamped(st), inbox, dead=st.dead)
        bundle, length, path, y, z, nbar = release(st.ids, st.bundle, st.length, st.path, y, z)
        pos = np.arange(st.max_tasks)[None, :]
        st.bids = np.where(pos < nbar[:, None], st.bids, 0.0)
        st.bundle, st.length, st.path, st.y, st.z, st.s = bundle, length, path, y, z, s
        st.round = st.round + 1
        return st

    def assignment(self, state: CBBAState) -> list[tuple[int, ...]]:
        return [tuple(int(t) for t in p[:n]) for p, n in zip(state.path, state.length)]

    def convergence_key(self, state: CBBAState) -> list:
        """Per robot: its path, winning bids and winners (not the timestamps, which tick).

        On an incomplete graph every path can stay put for an iteration while a reset or
        a higher bid is still travelling; comparing paths alone would stop too early.
        """
        return [(path, state.y[r].tobytes(), state.z[r].tobytes())
                for r, path in enumerate(self.assignment(state))]
