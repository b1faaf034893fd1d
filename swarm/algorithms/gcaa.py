"""GCAA: greedy coalition auction (Braquet and Bakolas, 2021), for min-sum ST-SR-IA.

Adapted to the thesis' setting with the same reward c_ij = K - d_ij. The auction runs
in rounds. At the start of a round every robot that is not yet *fixed* bids its best
marginal utility, max_j c_ij over the tasks it does not know to be fixed. The bids
of the round are max-consensed (higher bid wins, ties to the lower robot index) for
``D`` exchanges, D = the ``diameter`` parameter of the view (1 on a complete graph),
which is enough for every robot to learn the best bid on every task. Then, for each
task that received a bid, its best bidder is fixed to it for good; the others lose
and bid again in the next round on what is left. At least one robot is fixed per
round, so GCAA ends within N_t rounds.

Unlike CBAA (which keeps the highest bid ever placed on a task and only lets a robot
bid where it beats it), GCAA starts every round afresh among the unfixed robots: a
parallel greedy. Messages carry this round's bids (y, z) and the fixed owner of each
task (f, NO_ROBOT where not fixed) with a release epoch (fe), merged by union; a
crashed robot's tasks are released with a new epoch, so a stale claim cannot return.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cbaa import reward_matrix
from .consensus import DeadBids, forget_dead, neighbourhood_best
from .protocol import NO_ROBOT, Algorithm, Bids, Inbox, TeamView, copy_state


@dataclass
class GCAAState:
    ids: np.ndarray      # (R,)
    c: np.ndarray        # (R, N_t)
    y: np.ndarray        # (R, N_t) this round's best bids (-inf: none)
    z: np.ndarray        # (R, N_t) this round's best bidders
    fixed: np.ndarray    # (R, N_t) owner of each task known fixed, NO_ROBOT if not
    fe: np.ndarray       # (R, N_t) release epochs of the fixed owners
    task: np.ndarray     # (R,) task bid on or fixed to, -1 for none
    phase: np.ndarray    # (R,) exchanges done in the current round
    round: np.ndarray    # (R,) exchanges done in total
    dead: np.ndarray     # (R, N_r) robots each row knows to have crashed
    exchanges: int       # D


class GCAA(DeadBids, Algorithm):
    name = "gcaa"
    variants = ("st",)
    #: Its auction rounds must line up: under asynchronous links it runs on the engine's
    #: local synchroniser (resend until every live neighbour's round-r message is in).
    synchronous_rounds = True
    #: on an arrival fixed robots stay fixed; the others bid again on what is open
    kept_on_arrival = (("y", "z", "fixed", "fe"), ("task", "phase"))

    def message_schema(self, n_tasks, n_robots, max_tasks):
        return {"y": (np.float64, (n_tasks,)), "z": (np.int64, (n_tasks,)),
                "f": (np.int64, (n_tasks,)), "fe": (np.int64, (n_tasks,))}

    def init(self, team: TeamView) -> GCAAState:
        R, T = team.size, team.n_tasks
        zeros = np.zeros(R, dtype=np.int64)
        return GCAAState(ids=team.ids.copy(), c=reward_matrix(team), y=np.full((R, T), -np.inf),
                         z=np.full((R, T), NO_ROBOT, dtype=np.int64),
                         fixed=np.full((R, T), NO_ROBOT, dtype=np.int64),
                         fe=np.zeros((R, T), dtype=np.int64),
                         task=np.full(R, -1, dtype=np.int64), phase=zeros.copy(),
                         round=zeros.copy(), dead=np.zeros((R, team.n_robots), dtype=bool),
                         exchanges=max(1, int(team.params.get("diameter", 1))))

    def _is_fixed(self, s: GCAAState) -> np.ndarray:
        rows = np.flatnonzero(s.task >= 0)
        out = np.zeros(len(s.ids), dtype=bool)
        out[rows] = s.fixed[rows, s.task[rows]] == s.ids[rows]
        return out

    def select(self, state: GCAAState) -> GCAAState:
        s = copy_state(state)
        opening = np.flatnonzero(s.phase == 0)
        s.y[opening] = -np.inf
        s.z[opening] = NO_ROBOT
        starting = opening[~self._is_fixed(s)[opening]]
        if len(starting) == 0:
            return s
        s.task[starting] = -1
        open_ = (s.fixed[starting] == NO_ROBOT) & (s.c[starting] > -np.inf)
        can = open_.any(axis=1)
        rows = starting[can]
        best = np.argmax(np.where(open_[can], s.c[rows], -np.inf), axis=1)
        s.task[rows] = best
        s.y[rows, best] = s.c[rows, best]
        s.z[rows, best] = s.ids[rows]
        return s

    def outgoing(self, state: GCAAState) -> Bids:
        return Bids(sender=state.ids, round=state.round,
                    fields={"y": state.y, "z": state.z, "f": state.fixed, "fe": state.fe})

    def consensus(self, state: GCAAState, inbox: Inbox) -> GCAAState:
        s = copy_state(state)
        s.y, s.z = neighbourhood_best(state.y, state.z, inbox, dead=state.dead, empty=-np.inf)
        # Fixed owners: a union (lowest owner at the highest release epoch). A robot that
        # finds itself named owner of a task it is not fixed to (a round cut short by a
        # crash can leave such a claim) releases it with a new epoch.
        _, s.fixed, s.fe = neighbourhood_best(np.zeros(state.fixed.shape), state.fixed, inbox,
                                              yname=None, zname="f", dead=state.dead,
                                              e=state.fe, ename="fe")
        cols = np.arange(s.fixed.shape[1])[None, :]
        wrong = (s.fixed == s.ids[:, None]) & (cols != s.task[:, None])
        s.fixed = np.where(wrong, NO_ROBOT, s.fixed)
        s.fe = s.fe + wrong
        s.phase = s.phase + 1
        s.round = s.round + 1
        closing = np.flatnonzero(s.phase >= s.exchanges)
        if len(closing):
            # Every task bid on this round goes to its best bidder, for good.
            f, z = s.fixed[closing], s.z[closing]
            s.fixed[closing] = np.where((z != NO_ROBOT) & (f == NO_ROBOT), z, f)
            held = closing[s.task[closing] >= 0]
            lost = held[s.fixed[held, s.task[held]] != s.ids[held]]
            s.task[lost] = -1
            s.phase[closing] = 0
        return s

    empty_bid = -np.inf

    def rejoin(self, state: GCAAState, round_: int) -> GCAAState:
        """Rounds and the exchange count within an auction round stay in step: every
        robot's phase is its round modulo D (both advance together and phase resets at D)."""
        s = super().rejoin(state, round_)
        s.phase = np.full_like(state.phase, round_ % s.exchanges)
        return s

    def released(self, state: GCAAState) -> GCAAState:
        """Tasks fixed to a dead robot are open again (new epoch) for the next round."""
        s = copy_state(state)
        _, s.fixed, s.fe = forget_dead(np.zeros(s.fixed.shape), s.fixed, s.dead, 0.0, s.fe)
        return s

    def assignment(self, state: GCAAState) -> list[tuple[int, ...]]:
        return [(int(t),) if t >= 0 else () for t in state.task]
