"""Max-consensus on winning bids, shared by CBAA, GCAA and ACALM.

Each robot keeps, per task, the best bid it knows (y) and who placed it (z). Consensus
takes the lexicographic maximum of (y, -z) over its own pair and its neighbours'
pairs: the higher bid wins, equal bids go to the lower robot index (thesis: ties to the
lower index). Carrying z, not only y, is what keeps the rule right on incomplete graphs:
a neighbour that merely relays the best bid is not mistaken for its owner.
"""

from __future__ import annotations

import numpy as np

from .protocol import NO_ROBOT, Inbox


def _lexbest(y: np.ndarray, z: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Best (highest y, then lowest z) along ``axis``."""
    ybest = y.max(axis=axis)
    zbest = np.where(y == np.expand_dims(ybest, axis), z, NO_ROBOT).min(axis=axis)
    return ybest, zbest


def _better(y1, z1, y2, z2) -> np.ndarray:
    """Where (y1, z1) beats (y2, z2)."""
    return (y1 > y2) | ((y1 == y2) & (z1 < z2))


def neighbourhood_best(y: np.ndarray, z: np.ndarray, inbox: Inbox, yname: str = "y",
                       zname: str = "z", dead: np.ndarray | None = None,
                       empty: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Per robot and task, the best (y, z) among its own and every message it heard.

    y, z: (R, N_t) the batch's own values. ``dead`` (R, N_r) marks the robots each row
    knows to be dead: their bids in incoming messages count as no bid (``empty``,
    nobody), so a crashed robot's tasks are released and cannot be revived by a stale
    message still in flight. Returns new (R, N_t) arrays.
    """
    Y = inbox.bids.fields[yname]
    Z = inbox.bids.fields[zname]
    anyone_dead = dead is not None and dead.any()
    if inbox.everyone and anyone_dead:
        inbox = Inbox(inbox.bids, ~np.eye(len(y), len(Y), dtype=bool))
    if inbox.everyone:
        if len(Y) == 0:
            return y.copy(), z.copy()
        yb, zb = _lexbest(Y, Z, axis=0)
        yb = np.broadcast_to(yb, y.shape)
        zb = np.broadcast_to(zb, z.shape)
        take = _better(yb, zb, y, z)
        return np.where(take, yb, y), np.where(take, zb, z)
    heard = np.asarray(inbox.heard, dtype=bool)
    R, S = heard.shape
    counts = heard.sum(axis=1)
    width = int(counts.max()) if R else 0
    # Column 0 is the robot itself (index S + r in the extended stack); the others are
    # the senders it heard, padded with itself (a duplicate cannot change a maximum).
    idx = np.repeat((S + np.arange(R))[:, None], width + 1, axis=1)
    rows, cols = np.nonzero(heard)
    pos = np.arange(len(rows)) - np.repeat(np.cumsum(counts) - counts, counts)
    idx[rows, pos + 1] = cols
    ext_y = np.concatenate([Y, y], axis=0)[idx]
    ext_z = np.concatenate([Z, z], axis=0)[idx]
    if anyone_dead:
        named = ext_z != NO_ROBOT
        stale = named & dead[np.arange(R)[:, None, None], np.where(named, ext_z, 0)]
        ext_y = np.where(stale, empty, ext_y)
        ext_z = np.where(stale, NO_ROBOT, ext_z)
    return _lexbest(ext_y, ext_z, axis=1)


def forget_dead(y: np.ndarray, z: np.ndarray, dead: np.ndarray, empty: float = 0.0):
    """Drop every bid a row attributes to a robot it knows dead: (empty, nobody)."""
    named = z != NO_ROBOT
    gone = named & dead[np.arange(len(z))[:, None], np.where(named, z, 0)]
    return np.where(gone, empty, y), np.where(gone, NO_ROBOT, z)
