"""ACALM: the Auction-Consensus Algorithm with Loss Mechanism (thesis chapter IV).

Single-task robots bid the *loss* they would suffer if denied a task, not its reward:

- reward c_ij = K - d_ij (4.1); preference o_i = argsort(-c_i) (4.5, ties: lower task index);
- loss l_ij = c_ij - (next lower reward) (4.4); the last task of o_i has loss +inf;
- s_i: position of the current selection m_i = o_i[s_i]; u_i counts loss propagations;
- Phase 1 walks o_i until a task is winnable, propagating a lost task's loss to the
  earlier tasks and restarting from the top (4.2.4, Figure 4.1);
- Phase 1.5 propagates preemptively while that cannot change the current choice (4.2);
- Phase 2 is max-consensus on the winning bids; a robot that lost m_i moves on (4.3).

Where the printed pseudocode and the authors' code (``ACALM_Algorithm_v2.ipynb`` in
MARSLab-UTRGV/ACALM-Auction-Consensus) disagree, this module follows the code, so that on
a complete graph it gives the code's assignment and iteration count:

1. Phase 1 wins with ``l_im >= y_im`` (pseudocode: ``>``).
2. A lost task's loss is added to *every* task before the current position, o_i[:s_i]
   (pseudocode: to the first u_i tasks). u_i is a counter, incremented by one per
   propagation, and propagation happens while ``u_i < s_i`` (0-based positions).
3. The last task in o_i has loss +inf (the pseudocode's max over an empty set).
4. Phase 1.5 reviews r_i = o_i[u_i + 1] with a strict ``l_ir < y_ir`` (pseudocode ``<=``),
   adds l_ir to o_i[:u_i + 1], and accepts the step only if no task before the current
   selection becomes winnable (``l >= y``). The second stopping test (pseudocode line 10)
   is commented out in the code (its authors: +3% optimality for 10x the iterations),
   so it is absent here. y_im is refreshed after each accepted step, inside the loop.
   The code indexes past the end of o_i when u_i reaches N_t - 1; we stop there.
5. Phase 2 in the code skips a robot whose neighbours (itself included) all report the
   same bid for its task, names as winner the lowest-index neighbour reporting the
   highest bid, and updates y in place robot after robot (a Gauss-Seidel sweep). We carry
   winner ids z beside y (``consensus.neighbourhood_best``) and update from the messages
   of this round only. On a complete graph this is the same decision except on an exact
   tie of two bids, where the code's skip leaves two robots on one task until the
   iteration cap and here the lower index wins. On incomplete graphs information moves
   one hop per iteration, as real messages do, and a relayed bid is never mistaken for
   its owner's.
6. Iterations are counted as in the code: the iterations before the one that confirms
   an unchanged, complete, conflict-free assignment (``swarm.engine``).
7. K = 22 in the code (15 x 15 worlds); ``World.reward_constant`` keeps that.

Extensions beyond the thesis:

- N_r > N_t (the code never terminates there): each robot has an "idle" alternative of
  reward 0 after its last task, so the last task's loss is finite (c_i,last) and a
  robot that loses it without a propagation left goes idle.
- Heterogeneous robots: rewards are K - travel time; a robot's preference vector holds
  only the tasks it can do (``options``, the rest sort last with reward -inf and are never
  walked). A robot that cannot do every task, out of options while a task has no bidder,
  walks again with a fresh propagation budget (see ``select``).
- Crashes: survivors drop the dead robot's bids (``Algorithm.forget``) and ignore them in
  late messages; robots without a task restart their walk from the top of o_i, then and
  whenever they are out of options while a task has no bidder they know of (a robot
  that lost its task after the release would otherwise stay idle beside a freed task).
- Asynchronous links: the consensus is a max over (y, z) pairs, and bids on a task only
  ever grow, so a late, duplicated or reordered message cannot undo newer information;
  a lost one only delays it (the asynchronous engine rebroadcasts every activation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .consensus import DeadBids, bid_schema, neighbourhood_best
from .protocol import NO_ROBOT, Algorithm, Bids, Inbox, TeamView, copy_state
from .cbaa import reward_matrix


@dataclass
class ACALMState:
    ids: np.ndarray       # (R,)
    order: np.ndarray     # (R, N_t) preference vector o_i
    options: np.ndarray   # (R,) how many tasks of o_i the robot can do (its walk's end)
    loss: np.ndarray      # (R, N_t) l_ij, indexed by task
    s: np.ndarray         # (R,) position of the current selection (N_t: idle)
    u: np.ndarray         # (R,) propagations done
    holding: np.ndarray   # (R,) bool: x_i,m_i = 1
    y: np.ndarray         # (R, N_t) winning bids
    z: np.ndarray         # (R, N_t) winners
    round: np.ndarray     # (R,)
    dead: np.ndarray      # (R, N_r) robots each row knows to have crashed
    e: np.ndarray         # (R, N_t) release epochs (raised when a crashed robot's task is freed)


def initial_losses(c: np.ndarray, n_robots: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Preference order (4.5), initial losses (4.4) and the number of tasks each robot can
    do (rewards -inf: those sort last and keep loss -inf) for each row of rewards.

    A robot has the idle alternative (reward 0 after its last task) when there are more
    robots than tasks; otherwise every robot is needed and its last task's loss is +inf."""
    order = np.argsort(-c, axis=1, kind="stable")
    sorted_c = np.take_along_axis(c, order, axis=1)
    options = np.isfinite(sorted_c).sum(axis=1)
    idle = n_robots > c.shape[1]
    rows = np.arange(len(c))
    nxt = np.concatenate([sorted_c[:, 1:], np.zeros((len(c), 1))], axis=1)
    nxt[rows, np.maximum(options - 1, 0)] = 0.0 if idle else -np.inf
    with np.errstate(invalid="ignore"):
        sorted_loss = sorted_c - nxt
    sorted_loss[np.arange(c.shape[1])[None, :] >= options[:, None]] = -np.inf
    loss = np.empty_like(c)
    np.put_along_axis(loss, order, sorted_loss, axis=1)
    return order, loss, options


def _add_to_prefix(loss, order, rows, upto, amount):
    """l_ij += amount for j in o_i[:upto] (loss propagation), for each robot in rows."""
    if len(rows) == 0:
        return
    mask = np.arange(order.shape[1])[None, :] < upto[:, None]
    cols = order[rows]
    loss[rows[:, None], cols] = loss[rows[:, None], cols] + np.where(mask, amount[:, None], 0.0)


def _any_winnable_before(loss, y, order, rows, upto):
    """Whether any task in o_i[:upto] has l_ij >= y_ij."""
    cols = order[rows]
    win = np.take_along_axis(loss[rows], cols, axis=1) >= np.take_along_axis(y[rows], cols, axis=1)
    mask = np.arange(order.shape[1])[None, :] < upto[:, None]
    return (win & mask).any(axis=1)


def _lose_current(s: ACALMState, rows: np.ndarray) -> None:
    """Robots in rows lost m_i = o_i[s_i]: propagate if its loss is unused, move on."""
    if len(rows) == 0:
        return
    m = s.order[rows, s.s[rows]]
    prop = s.u[rows] < s.s[rows]
    pr = rows[prop]
    _add_to_prefix(s.loss, s.order, pr, s.s[pr], s.loss[pr, m[prop]])
    s.u[pr] += 1
    s.s[pr] = 0
    s.s[rows[~prop]] += 1


class ACALM(DeadBids, Algorithm):
    name = "acalm"
    variants = ("st",)
    #: (nothing kept on an arrival: losses are gaps between rewards along the preference
    #: vector, which the new tasks change, so robots hold a fresh auction)

    def message_schema(self, n_tasks, n_robots, max_tasks):
        return bid_schema(n_tasks)

    def init(self, team: TeamView) -> ACALMState:
        R, T = team.size, team.n_tasks
        order, loss, options = initial_losses(reward_matrix(team), team.n_robots)
        zeros = np.zeros(R, dtype=np.int64)
        return ACALMState(ids=team.ids.copy(), order=order, options=options, loss=loss, s=zeros.copy(),
                          u=zeros.copy(), holding=np.zeros(R, dtype=bool), y=np.zeros((R, T)),
                          z=np.full((R, T), NO_ROBOT, dtype=np.int64), round=zeros.copy(),
                          dead=np.zeros((R, team.n_robots), dtype=bool),
                         e=np.zeros((R, T), dtype=np.int64))

    def select(self, state: ACALMState) -> ACALMState:
        s = copy_state(state)
        T = s.options
        # A robot out of options while some task has no bidder it knows of walks again from
        # the top. A walk passes only tasks someone bids on, and bids return to nobody only
        # when a crashed robot's task is freed: after this robot's walk, so ``released``
        # did not restart it. One that cannot do every task also gets a fresh propagation
        # budget: its rising losses push a holder onto the open task that only others can do.
        again = ~s.holding & (s.s >= T) & (s.z == NO_ROBOT).any(axis=1)
        s.s[again] = 0
        s.u[again & (T < s.order.shape[1])] = 0
        # Phase 1 (Figure 4.1): walk the preference vector until a task is winnable.
        active = np.flatnonzero(~s.holding & (s.s < T))
        while len(active):
            m = s.order[active, s.s[active]]
            win = s.loss[active, m] >= s.y[active, m]
            w, mw = active[win], m[win]
            s.holding[w] = True
            s.y[w, mw] = s.loss[w, mw]
            s.z[w, mw] = s.ids[w]
            _lose_current(s, active[~win])
            active = active[~win]
            active = active[s.s[active] < T[active]]
        # Phase 1.5 (Figure 4.2): preemptive loss propagation.
        active = np.flatnonzero(s.holding)
        while len(active):
            r = s.u[active] + 1
            inside = r < T[active]
            active, r = active[inside], r[inside]
            if len(active) == 0:
                break
            t = s.order[active, r]
            doomed = s.loss[active, t] < s.y[active, t]
            active, r, t = active[doomed], r[doomed], t[doomed]
            if len(active) == 0:
                break
            trial = s.loss.copy()
            _add_to_prefix(trial, s.order, active, r, s.loss[active, t])
            ok = ~_any_winnable_before(trial, s.y, s.order, active, s.s[active])
            active, r = active[ok], r[ok]
            s.loss[active] = trial[active]
            m = s.order[active, s.s[active]]
            s.y[active, m] = s.loss[active, m]
            s.u[active] = r
        return s

    def outgoing(self, state: ACALMState) -> Bids:
        return Bids(sender=state.ids, round=state.round, fields={"y": state.y, "z": state.z, "e": state.e})

    def consensus(self, state: ACALMState, inbox: Inbox) -> ACALMState:
        # Phase 2 (Figure 4.3): who wins my task, then keep the best bids heard.
        s = copy_state(state)
        y, z, s.e = neighbourhood_best(state.y, state.z, inbox, dead=state.dead, e=state.e)
        held = np.flatnonzero(s.holding)
        m = s.order[held, s.s[held]]
        lost = held[z[held, m] != s.ids[held]]
        s.holding[lost] = False
        _lose_current(s, lost)
        s.y, s.z = y, z
        s.round = s.round + 1
        return s

    def released(self, state: ACALMState) -> ACALMState:
        """After a crash, robots without a task walk their preference vector again from the
        top (keeping their propagated losses), so the dead robot's task is re-auctioned."""
        s = copy_state(state)
        s.s[~s.holding] = 0
        return s

    def assignment(self, state: ACALMState) -> list[tuple[int, ...]]:
        out = []
        for r in range(len(state.ids)):
            out.append((int(state.order[r, state.s[r]]),) if state.holding[r] else ())
        return out
