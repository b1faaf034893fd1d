"""CBAA: the Consensus-Based Auction Algorithm (Choi, Brunet, How, IEEE T-RO 2009).

Single-task robots. Reward c_ij = K - d_ij with K > max d_ij (thesis eq. 4.1-4.2);
``reward_matrix`` is shared by the ST algorithms.

Phase 1 (select): a robot without a task bids on the best task it can still win,
h_ij = 1(c_ij > y_ij), J_i = argmax_j h_ij c_ij (ties: lower task index); it sets
y_iJ = c_iJ and z_iJ = i.
Phase 2 (consensus): max-consensus of (y, z) over itself and its neighbours
(``consensus.neighbourhood_best``: higher bid wins, ties to the lower robot index);
if the winner of its task is no longer itself, it releases the task.

Differences from the authors' notebook (``CBAA_Algorithm.ipynb``): that code bids 1/d
rather than K - d and keeps only y, deciding the winner as the lowest-index neighbour
that reports the highest value; with a relayed value that can name a relay instead of
the bidder on an incomplete graph, so we carry the winner ids z as the paper's CBBA does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .consensus import DeadBids, bid_schema, neighbourhood_best
from .protocol import NO_ROBOT, Algorithm, Bids, Inbox, TeamView, copy_state


@dataclass
class CBAAState:
    ids: np.ndarray      # (R,) robot ids
    c: np.ndarray        # (R, N_t) rewards K - d_ij
    y: np.ndarray        # (R, N_t) winning bids
    z: np.ndarray        # (R, N_t) winners (NO_ROBOT: nobody)
    task: np.ndarray     # (R,) task held, -1 for none
    round: np.ndarray    # (R,) completed consensus rounds
    dead: np.ndarray     # (R, N_r) robots each row knows to have crashed
    e: np.ndarray        # (R, N_t) release epochs (raised when a crashed robot's task is freed)


def reward_matrix(team: TeamView) -> np.ndarray:
    """c_ij = K - d_ij (eq. 4.1); K comes from the view's parameters. With heterogeneous
    robots d_ij is the travel time, and a task the robot cannot do has reward -inf (it
    never bids there)."""
    c = float(team.params["K"]) - team.robot_task_costs()
    return c if team.capable is None else np.where(team.can(), c, -np.inf)


class CBAA(DeadBids, Algorithm):
    name = "cbaa"
    variants = ("st",)
    #: on an arrival a robot keeps its task and the bids it knows; free robots bid on the
    #: new tasks
    kept_on_arrival = (("y", "z", "e"), ("task",))

    def message_schema(self, n_tasks, n_robots, max_tasks):
        return bid_schema(n_tasks)

    def init(self, team: TeamView) -> CBAAState:
        R, T = team.size, team.n_tasks
        return CBAAState(ids=team.ids.copy(), c=reward_matrix(team), y=np.zeros((R, T)),
                         z=np.full((R, T), NO_ROBOT, dtype=np.int64),
                         task=np.full(R, -1, dtype=np.int64), round=np.zeros(R, dtype=np.int64),
                         dead=np.zeros((R, team.n_robots), dtype=bool),
                         e=np.zeros((R, T), dtype=np.int64))

    def select(self, state: CBAAState) -> CBAAState:
        s = copy_state(state)
        free = np.flatnonzero(s.task < 0)
        if len(free) == 0:
            return s
        c = s.c[free]
        h = c > s.y[free]
        can = h.any(axis=1)
        rows = free[can]
        best = np.argmax(np.where(h[can], c[can], -np.inf), axis=1)
        s.task[rows] = best
        s.y[rows, best] = s.c[rows, best]
        s.z[rows, best] = s.ids[rows]
        return s

    def outgoing(self, state: CBAAState) -> Bids:
        return Bids(sender=state.ids, round=state.round, fields={"y": state.y, "z": state.z, "e": state.e})

    def consensus(self, state: CBAAState, inbox: Inbox) -> CBAAState:
        s = copy_state(state)
        s.y, s.z, s.e = neighbourhood_best(state.y, state.z, inbox, dead=state.dead, e=state.e)
        held = np.flatnonzero(s.task >= 0)
        lost = held[s.z[held, s.task[held]] != s.ids[held]]
        s.task[lost] = -1
        s.round = s.round + 1
        return s

    def released(self, state: CBAAState) -> CBAAState:
        """A robot whose own bid was dropped (it cannot be dead itself) keeps nothing stale."""
        s = copy_state(state)
        held = np.flatnonzero(s.task >= 0)
        lost = held[s.z[held, s.task[held]] != s.ids[held]]
        s.task[lost] = -1
        return s

    def assignment(self, state: CBAAState) -> list[tuple[int, ...]]:
        return [(int(t),) if t >= 0 else () for t in state.task]
