"""phi: the partial observation o_i(t) of thesis 5.2.1, batched over robots.

o_i(t) = phi(y_i, z_i, b_i, p_i, Q) has one row of ``N_FEATURES`` numbers per task. Everything
in it is what robot i knows locally: its own position, all task positions, its own bundle and
path, and the winning bids/winners it currently believes in (after consensus). Lengths are
divided by the scale S = the largest task-task distance (every robot can compute it from Q, so
bids stay comparable between robots); positions are taken relative to the robot and to the
task centroid.

====  ====================================================================================
col   feature
====  ====================================================================================
0     d_ij / S, distance from the robot's start to task j
1     Delta D_ij / S, least added open-path length of inserting j into p_i (eq. 5.1); 0 in b_i
2     (Delta D_ij - min_k Delta D_ik) / S over tasks k not in b_i: how far from the best insertion
3     y_ij, the current winning bid (policy units, clipped to [-10, 10])
4     1(z_ij = i): this robot is the believed winner
5     1(z_ij = another robot)
6     1(z_ij = nobody)
7     1(j in b_i): task already in the bundle (its bid is masked to -inf before selection)
8-9   (q_j - x_i) / S, task position relative to the robot
10-11 (q_j - centroid(Q)) / S, normalised task coordinates
12    |b_i| / L_t, bundle fill
13    fraction of tasks believed unassigned (z = nobody)
14    N_t / (N_r L_t), load of the team
15    distance from task j to its nearest other task / S (local task density)
16    min(t, 20) / 20, the auction iteration (t = completed consensus rounds)
17    the bid of the last task of b_i (``K_REF`` when b_i is empty): CBBA's DMG cap level
18    1(K_REF - Delta D_ij / S > y_ij): the reference marginal bid would beat the winner
19    1(j is the cheapest insertion among the tasks of col 18): the reference greedy choice
20    the same as 19 with the reference bid capped at col 17 (the DMG-capped greedy choice)
21    1(min(K_REF - Delta D_ij / S, col 17) > y_ij)
22    min(M_ij, 2 S) / S: M_ij = the least added path length of j over the teammates this
      robot has heard from (their start and bundle come in their bid messages; a teammate
      whose bundle is full, or that already holds j, cannot take it); 2 when none can
23    clip((M_ij - Delta D_ij) / S, -1, 1): what the team saves if this robot takes j rather
      than its best teammate (the regret of a sequential auction); 1 when no teammate can
24    1(Delta D_ij < M_ij): this robot is the cheapest known inserter of j
====  ====================================================================================

Columns 22-24 are the *team context* (``TEAM_FEATURES``): they need the sender's start
position and bundle in every bid message, the learned bidders' addition to CBBA's message
(``swarm.algorithms.learned``). Checkpoints trained on the first ``LOCAL_FEATURES`` columns
(own state and consensus only, the thesis' information model) read only those.

Columns 17-21 use a fixed reference bid scale ``K_REF - Delta D / S`` (K_REF = 3, above any
Delta D / S in practice). They are features, not bids: the policy is free to bid on any
scale, but they let a small network express "bid on my cheapest winnable insertion", the
greedy rule that CBBA's sequential bundle construction follows and that
``reference_bids`` (the behaviour-cloning teacher of ``swarm.learn.ppo``) is written in.
"""

from __future__ import annotations

import numpy as np

from .cbba import insert_tasks, insertion_costs
from .learned_nets import K_REF, TEAM_COLUMN, reference_bid
from .protocol import NO_ROBOT

N_FEATURES = 25
#: the columns of the thesis' information model (own state, winning bids and winners)
LOCAL_FEATURES = TEAM_COLUMN
TEAM_FEATURES = ("team_insert", "team_saving", "team_cheapest")
#: The reference bidder stops raising bids above its DMG cap after this many iterations
#: (the default of ``swarm.learn.ppo.Args.anneal``; a checkpoint stores its own).
REF_ANNEAL = 10
FEATURE_NAMES = ("dist", "insert", "insert_rel", "y", "z_me", "z_other", "z_none", "in_bundle",
                 "rel_x", "rel_y", "q_x", "q_y", "fill", "unassigned", "load", "nearest", "round", "last_bid", "win_ref", "best_ref",
                 "best_cap", "win_cap") + TEAM_FEATURES


def scale_of(d_task: np.ndarray) -> float:
    """S: the largest task-task distance (1 when there is a single task)."""
    s = float(d_task.max()) if d_task.size else 0.0
    return s if s > 0 else 1.0


def in_bundle_mask(bundle: np.ndarray, n_tasks: int) -> np.ndarray:
    """(R, N_t) bool: task j is in robot r's bundle."""
    R = len(bundle)
    m = np.zeros((R, n_tasks + 1), dtype=bool)
    rows, cols = np.nonzero(bundle >= 0)
    m[rows, bundle[rows, cols]] = True
    return m[:, :n_tasks]


def replay_paths(d_robot: np.ndarray, d_task: np.ndarray, bundle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Paths (K, L) and lengths (K,) of robots that inserted their ``bundle`` (K, L; task ids in
    the order they were added, -1 padded) one by one at the least-added-distance position,
    the rule of Algorithm 1 (``swarm.algorithms.learned.build_bundles``). An insertion never
    reorders the tasks before it, so a bundle prefix replays to the path its robot keeps
    after releasing the rest."""
    K, L = bundle.shape
    path = np.full((K, L), -1, dtype=np.int64)
    length = np.zeros(K, dtype=np.int64)
    for step in range(L):
        rows = np.flatnonzero(bundle[:, step] >= 0)
        if not len(rows):
            break
        J = bundle[rows, step]
        _, where = insertion_costs(d_robot[rows], d_task, path[rows], length[rows])
        path[rows] = insert_tasks(path[rows], where[np.arange(len(rows)), J], J)
        length[rows] += 1
    return path, length


def teammate_insertion(ids, tasks, d_task, team_pos, team_bundle, max_tasks: int, z=None) -> np.ndarray:
    """(R, N_t): M_ij, the least added open-path length of task j over robot i's teammates,
    from the start positions ``team_pos`` (R, N_r, 2; NaN = not heard from) and bundles
    ``team_bundle`` (R, N_r, L; -1 padded) that robot i last received; inf where no known
    teammate can take j (bundle full, or j already in it). With ``z`` (R, N_t), the winners
    robot i believes in after consensus, a teammate's bundle is cut at the first task robot
    i no longer believes it holds (CBBA's release; a bundle is sent before the consensus
    that may outbid it), and its path is replayed from what is left (``replay_paths``)."""
    R, N, L = team_bundle.shape
    T = d_task.shape[0]
    known = ~np.isnan(team_pos[..., 0])
    known[np.arange(R), np.asarray(ids)] = False
    if not known.any():
        return np.full((R, T), np.inf)
    rows, mates = np.nonzero(known)
    pos, bundle = team_pos[rows, mates], team_bundle[rows, mates]
    if z is not None:
        held = (bundle >= 0) & (np.asarray(z)[rows[:, None], np.maximum(bundle, 0)] == mates[:, None])
        bundle = np.where(np.cumprod(held, axis=1).astype(bool), bundle, -1)
    # receivers that heard the same teammate say the same thing (the whole batch, on a
    # complete graph): each distinct (start, bundle) is replayed once
    key = np.concatenate([pos, bundle.astype(float)], axis=1)
    key, inverse = np.unique(key, axis=0, return_inverse=True)
    pos, bundle = key[:, :2], key[:, 2:].astype(np.int64)
    d = np.hypot(*(np.asarray(tasks, dtype=float)[None, :, :] - pos[:, None, :]).transpose(2, 0, 1))
    path, length = replay_paths(d, d_task, bundle)
    delta, _ = insertion_costs(d, d_task, path, length)
    taken = in_bundle_mask(path, T) | (length >= max_tasks)[:, None]
    delta = np.where(taken, np.inf, delta)
    out = np.full((R, T), np.inf)
    np.minimum.at(out, rows, delta[np.ravel(inverse)])
    return out


def phi(ids, positions, tasks, d_robot, d_task, y, z, bundle, path, length, round_,
        n_robots: int, max_tasks: int, bids_last=None, team=None) -> tuple[np.ndarray, np.ndarray]:
    """Observations (R, N_t, N_FEATURES) float64 and the in-bundle mask (R, N_t) bool.

    ``team``: M (R, N_t) of ``teammate_insertion`` (None: no teammate heard from)."""
    R, T = d_robot.shape
    S = scale_of(d_task)
    inb = in_bundle_mask(bundle, T)
    delta, _ = insertion_costs(d_robot, d_task, path, length)
    delta = np.where(inb, 0.0, delta)
    free = np.where(inb, np.inf, delta)
    best = free.min(axis=1, keepdims=True)
    best = np.where(np.isfinite(best), best, 0.0)
    rel = np.where(inb, 0.0, delta - best)
    ids = np.asarray(ids)[:, None]
    me, none = z == ids, z == NO_ROBOT
    other = ~(me | none)
    tasks = np.asarray(tasks, dtype=float)
    relpos = (tasks[None, :, :] - np.asarray(positions, dtype=float)[:, None, :]) / S
    cen = (tasks - tasks.mean(axis=0)) / S
    if T > 1:
        dd = d_task + np.diag(np.full(T, np.inf))
        nearest = dd.min(axis=1) / S
    else:
        nearest = np.zeros(T)
    out = np.empty((R, T, N_FEATURES))
    out[..., 0] = d_robot / S
    out[..., 1] = delta / S
    out[..., 2] = rel / S
    out[..., 3] = np.clip(y, -10.0, 10.0)
    out[..., 4] = me
    out[..., 5] = other
    out[..., 6] = none
    out[..., 7] = inb
    out[..., 8:10] = relpos
    out[..., 10:12] = cen[None]
    out[..., 12] = (length / max_tasks)[:, None]
    out[..., 13] = none.mean(axis=1, keepdims=True)
    out[..., 14] = T / (n_robots * max_tasks)
    out[..., 15] = nearest[None, :]
    out[..., 16] = (np.minimum(round_, 20) / 20.0)[:, None]
    last = np.where(length > 0, bids_last, K_REF) if bids_last is not None else np.full(R, K_REF)
    last = np.clip(last, -10.0, 10.0)
    out[..., 17] = last[:, None]
    ref = reference_bid(delta / S)
    for col_win, col_best, value in ((18, 19, ref), (21, 20, np.minimum(ref, last[:, None]))):
        win = (value > y) & ~inb
        cost = np.where(win, delta, np.inf)
        best = win & (cost <= cost.min(axis=1, keepdims=True)) & np.isfinite(cost)
        # one choice per robot: the lowest task index among equal costs
        first = np.argmax(best, axis=1)
        one = np.zeros_like(best)
        one[np.arange(R), first] = best[np.arange(R), first]
        out[..., col_win] = win
        out[..., col_best] = one
    mates = np.full((R, T), np.inf) if team is None else team
    out[..., 22] = np.minimum(mates, 2 * S) / S
    out[..., 23] = np.where(inb, 0.0, np.clip((mates - delta) / S, -1.0, 1.0))
    out[..., 24] = (delta < mates) & ~inb
    return out, inb


def reference_bids(x: np.ndarray, anneal: int = REF_ANNEAL) -> np.ndarray:
    """The hand-built reference bidder, a function of phi only (bids (..., N_t)).

    Sequential greedy insertion: bid K_REF - Delta D / S on the cheapest insertion this
    robot can still win, -1 (no bid) elsewhere; for the first ``anneal`` iterations the
    bid is the true marginal (no DMG cap, better allocations), afterwards it is capped at
    the bundle's last bid (CBBA's DMG cap), which lets the auction settle. On the training
    worlds it gives about 88 % optimality without timeouts (CBBA: about 85.6 %).
    The math is ``swarm.algorithms.learned_nets.reference`` (one definition for NumPy and PyTorch).
    """
    from . import learned_nets as nets
    return nets.reference(np.asarray(x, dtype=float), nets.NP, anneal)
