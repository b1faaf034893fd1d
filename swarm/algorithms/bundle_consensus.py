"""CBBA's Phase 2: the consensus table of Choi, Brunet & How (IEEE T-RO 2009, Table I).

This unit knows nothing about scores: it moves winning bids ``y``, winners ``z`` and
information timestamps ``s`` between robots, and releases bundle tails. CBBA
(``cbba.py``) and the learned bidder of thesis 5.2.3 both use it unchanged.

Notation (batch of R receivers, N_t tasks, N_r robots):

- ``y[r, j]``  winning bid that receiver r believes in for task j (0 when nobody);
- ``z[r, j]``  the winner it believes in (``NO_ROBOT`` = nobody);
- ``s[r, m]``  the time of the latest information receiver r has from robot m
  (synchronous mode: the iteration number, 1-based; 0 = never heard).

One message from sender k carries (y_k, z_k, s_k), with s_k[k] = the message's time.
For each task j receiver i compares what k thinks (``z_kj``: k, i, a third robot m, or
nobody) with what i thinks (``z_ij``: i, k, m, a fourth robot n, or nobody) and takes
one of three actions: **update** (y_ij, z_ij) <- (y_kj, z_kj), **reset** (y_ij, z_ij)
<- (0, nobody), or **leave**. The table (s_km > s_im reads "k has newer news of m"):

=================  ============  ======================================================
sender k thinks    receiver i    action
=================  ============  ======================================================
k                  i             update if y_kj > y_ij
k                  k             update
k                  m             update if s_km > s_im or y_kj > y_ij
k                  nobody        update
i                  i             leave
i                  k             reset
i                  m             reset if s_km > s_im
i                  nobody        leave
m                  i             update if s_km > s_im and y_kj > y_ij
m                  k             update if s_km > s_im, else reset
m                  m             update if s_km > s_im
m                  n             update if s_km > s_im and (s_kn > s_in or y_kj > y_ij);
                                 reset if s_kn > s_in and s_im > s_km; else leave
m                  nobody        update if s_km > s_im
nobody             i             leave
nobody             k             update
nobody             m             update if s_km > s_im
nobody             nobody        leave
=================  ============  ======================================================

Ties: "y_kj > y_ij" is the lexicographic comparison of (bid, -winner), so equal bids go
to the lower robot index (the paper's footnote; the same rule as ``consensus.py``).

Order: a receiver processes its messages one sender at a time, in ascending sender id
(the engine's senders are in id order, ``RobotMachine`` sorts its inbox), and after each
message takes s_i <- max(s_i, s_k) elementwise, which also records s_ik = the message's
time (the paper's s_ik = tau_r for neighbours, max over neighbours otherwise). Each step
is vectorised over receivers and tasks; a receiver's row never reads another row, so a
batch of one and the whole team compute the same numbers bit for bit.

Bundle release (paper eq. 7-8): after consensus, a robot finds the first bundle position
n_bar whose task it no longer wins, drops b_n_bar and every later task (and the same
tasks from its path), and resets to (0, nobody) the y/z of the *later* tasks where it
still names itself as winner: those bids were conditioned on the lost task. A later task
whose z this round's consensus already set to another robot keeps that information (it
is someone else's bid, valid on its own).
"""

from __future__ import annotations

import numpy as np

from .protocol import NO_ROBOT, Inbox

LEAVE, UPDATE, RESET = 0, 1, 2


def _with_nobody(s: np.ndarray, who: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s with an extra all-zero column for "nobody", and ``who`` mapped onto it."""
    n = s.shape[-1]
    pad = np.zeros(s.shape[:-1] + (1,), dtype=s.dtype)
    return np.concatenate([s, pad], axis=-1), np.where(who == NO_ROBOT, n, who)


def table_actions(ids: np.ndarray, y: np.ndarray, z: np.ndarray, s: np.ndarray,
                  k: int, yk: np.ndarray, zk: np.ndarray, sk: np.ndarray) -> np.ndarray:
    """The action of Table I for every receiver row and task: LEAVE, UPDATE or RESET.

    ids (R,) receiver ids; y, z (R, N_t) and s (R, N_r) the receivers' own values;
    k the sender id; yk, zk (N_t,) and sk (N_r,) the sender's message. Returns (R, N_t)
    int8. Pure: nothing is modified.
    """
    i = np.asarray(ids, dtype=np.int64)[:, None]
    zk = np.asarray(zk, dtype=np.int64)[None, :]
    yk = np.asarray(yk, dtype=float)[None, :]
    sk = np.asarray(sk)
    # What the sender thinks.
    k_k = zk == k
    k_i = zk == i
    k_none = zk == NO_ROBOT
    k_m = ~(k_k | k_i | k_none)
    # What the receiver thinks.
    r_i = z == i
    r_k = z == k
    r_none = z == NO_ROBOT
    r_same = z == zk                  # receiver names the sender's winner
    r_other = ~(r_i | r_k | r_none)   # a third robot (m, or n when k thinks m)
    # Timestamps of the sender's winner a = z_kj and of the receiver's winner b = z_ij.
    rows = np.arange(z.shape[0])[:, None]
    s_ext, a_idx = _with_nobody(s, zk)
    sk_ext, b_idx = _with_nobody(sk, z)
    sk_a, si_a = sk_ext[a_idx], s_ext[rows, a_idx]
    sk_b, si_b = sk_ext[b_idx], s_ext[rows, b_idx]
    newer_a = sk_a > si_a             # s_k,zkj > s_i,zkj
    older_a = si_a > sk_a
    newer_b = sk_b > si_b             # s_k,zij > s_i,zij
    better = (yk > y) | ((yk == y) & (zk < z))   # y_kj > y_ij, ties to the lower index

    upd = np.zeros(z.shape, dtype=bool)
    rst = np.zeros(z.shape, dtype=bool)
    # Sender thinks k.
    upd |= k_k & ((r_i & better) | r_k | r_none | (r_other & (newer_b | better)))
    # Sender thinks i.
    rst |= k_i & (r_k | (r_other & newer_b))
    # Sender thinks m (a third robot).
    m_same = k_m & r_same
    m_n = k_m & r_other & ~r_same
    upd |= k_m & r_i & newer_a & better
    upd |= k_m & r_k & newer_a
    rst |= k_m & r_k & ~newer_a
    upd |= m_same & newer_a
    upd |= k_m & r_none & newer_a
    upd_mn = m_n & newer_a & (newer_b | better)
    upd |= upd_mn
    rst |= m_n & ~upd_mn & newer_b & older_a
    # Sender thinks nobody.
    upd |= k_none & (r_k | (r_other & newer_b))

    out = np.zeros(z.shape, dtype=np.int8)
    out[upd] = UPDATE
    out[rst & ~upd] = RESET
    return out


def apply_message(ids: np.ndarray, y: np.ndarray, z: np.ndarray, s: np.ndarray, rows: np.ndarray | None,
                  k: int, yk: np.ndarray, zk: np.ndarray, sk: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Receivers ``rows`` (bool (R,), None = all) process one message from sender k.

    Returns new (y, z, s); the inputs are not modified.
    """
    act = table_actions(ids, y, z, s, k, yk, zk, sk)
    if rows is not None:
        act = np.where(rows[:, None], act, LEAVE)
    upd = act == UPDATE
    rst = act == RESET
    y = np.where(upd, yk[None, :], np.where(rst, 0.0, y))
    z = np.where(upd, zk[None, :], np.where(rst, NO_ROBOT, z))
    merged = np.maximum(s, sk[None, :])
    s = merged if rows is None else np.where(rows[:, None], merged, s)
    return y, z, s


def bundle_consensus(ids: np.ndarray, y: np.ndarray, z: np.ndarray, s: np.ndarray, inbox: Inbox,
                     yname: str = "y", zname: str = "z", sname: str = "s",
                     dead: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every receiver processes every message it heard, one sender at a time in ascending id.

    ``inbox.heard is None`` is the engine's complete graph: message t comes from batch
    row t and every other row heard it. ``dead`` (R, N_r) marks robots each receiver
    knows to have crashed: a message's bids naming them read as "nobody" (0), so a dead
    robot's tasks are released. Returns new (y, z, s).
    """
    if dead is not None and dead.any():
        return _bundle_consensus_scrubbed(ids, y, z, s, inbox, yname, zname, sname, dead)
    bids = inbox.bids
    Y, Z, S = bids.fields[yname], bids.fields[zname], bids.fields[sname]
    senders = np.asarray(bids.sender, dtype=np.int64)
    order = np.argsort(senders, kind="stable")
    R = len(ids)
    for t in order:
        if inbox.heard is None:
            rows = np.ones(R, dtype=bool)
            rows[t] = False          # a robot does not hear itself
        else:
            rows = np.asarray(inbox.heard[:, t], dtype=bool)
            if not rows.any():
                continue
            if rows.all():
                rows = None
        y, z, s = apply_message(ids, y, z, s, rows, int(senders[t]), Y[t], Z[t], S[t])
    return y, z, s


def _bundle_consensus_scrubbed(ids, y, z, s, inbox, yname, zname, sname, dead):
    """bundle_consensus where receivers know of crashed robots: each message is read with
    the dead robots' bids removed, once per group of receivers that share that knowledge."""
    bids = inbox.bids
    Y, Z, S = bids.fields[yname], bids.fields[zname], bids.fields[sname]
    senders = np.asarray(bids.sender, dtype=np.int64)
    R = len(ids)
    heard = ~np.eye(R, len(senders), dtype=bool) if inbox.heard is None else np.asarray(inbox.heard, bool)
    for t in np.argsort(senders, kind="stable"):
        rows = np.flatnonzero(heard[:, t])
        if len(rows) == 0:
            continue
        masks, group = np.unique(dead[rows], axis=0, return_inverse=True)
        for g, mask in enumerate(masks):
            named = Z[t] != NO_ROBOT
            gone = named & mask[np.where(named, Z[t], 0)]
            yk, zk = np.where(gone, 0.0, Y[t]), np.where(gone, NO_ROBOT, Z[t])
            sel = np.zeros(R, dtype=bool)
            sel[rows[np.ravel(group) == g]] = True
            y, z, s = apply_message(ids, y, z, s, sel, int(senders[t]), yk, zk, S[t])
    return y, z, s


def first_lost(ids: np.ndarray, bundle: np.ndarray, length: np.ndarray, z: np.ndarray) -> np.ndarray:
    """n_bar per robot: the first bundle position whose task it no longer wins (= length if none).

    bundle (R, L) task ids in the order they were added, padded with -1; length (R,).
    """
    R, L = bundle.shape
    pos = np.arange(L)[None, :]
    valid = pos < length[:, None]
    won = np.take_along_axis(z, np.where(valid, bundle, 0), axis=1) == ids[:, None]
    lost = valid & ~won
    return np.where(lost.any(axis=1), np.argmax(lost, axis=1), length)


def release(ids: np.ndarray, bundle: np.ndarray, length: np.ndarray, path: np.ndarray,
            y: np.ndarray, z: np.ndarray):
    """Bundle release (paper eq. 7-8), batched over robots.

    Drops b_n_bar and everything after it from the bundle and the path (the path keeps
    its order) and resets y/z of the dropped tasks after n_bar that still name the robot.
    Returns new (bundle, length, path, y, z, n_bar).
    """
    R, L = bundle.shape
    nbar = first_lost(ids, bundle, length, z)
    pos = np.arange(L)[None, :]
    valid = pos < length[:, None]
    later = valid & (pos > nbar[:, None])
    y, z = y.copy(), z.copy()
    rr, cc = np.nonzero(later)
    tasks = bundle[rr, cc]
    mine = z[rr, tasks] == ids[rr]
    y[rr[mine], tasks[mine]] = 0.0
    z[rr[mine], tasks[mine]] = NO_ROBOT
    keep_b = valid & (pos < nbar[:, None])
    new_bundle = np.where(keep_b, bundle, -1)
    # Path entries to keep: the tasks still in the bundle, compacted in path order.
    T = z.shape[1]
    kept_task = np.zeros((R, T + 1), dtype=bool)
    kr, kc = np.nonzero(keep_b)
    kept_task[kr, bundle[kr, kc]] = True
    keep_p = kept_task[np.arange(R)[:, None], np.where(path >= 0, path, T)]
    order = np.argsort(~keep_p, axis=1, kind="stable")
    compact = np.take_along_axis(np.where(keep_p, path, -1), order, axis=1)
    return new_bundle, nbar.astype(length.dtype), compact, y, z, nbar
