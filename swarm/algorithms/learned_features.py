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
====  ====================================================================================

Columns 17-21 use a fixed reference bid scale ``K_REF - Delta D / S`` (K_REF = 3, above any
Delta D / S in practice). They are features, not bids: the policy is free to bid on any
scale, but they let a small network express "bid on my cheapest winnable insertion", the
greedy rule that CBBA's sequential bundle construction follows and that
``reference_bids`` (the behaviour-cloning teacher of ``swarm.learn.ppo``) is written in.
"""

from __future__ import annotations

import numpy as np

from .cbba import insertion_costs
from .learned_nets import K_REF
from .protocol import NO_ROBOT

N_FEATURES = 22
#: The reference bidder stops raising bids above its DMG cap after this many iterations
#: (the default of ``swarm.learn.ppo.Args.anneal``; a checkpoint stores its own).
REF_ANNEAL = 10
FEATURE_NAMES = ("dist", "insert", "insert_rel", "y", "z_me", "z_other", "z_none", "in_bundle",
                 "rel_x", "rel_y", "q_x", "q_y", "fill", "unassigned", "load", "nearest", "round", "last_bid", "win_ref", "best_ref",
                 "best_cap", "win_cap")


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


def phi(ids, positions, tasks, d_robot, d_task, y, z, bundle, path, length, round_,
        n_robots: int, max_tasks: int, bids_last=None) -> tuple[np.ndarray, np.ndarray]:
    """Observations (R, N_t, N_FEATURES) float64 and the in-bundle mask (R, N_t) bool."""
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
    ref = K_REF - delta / S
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
