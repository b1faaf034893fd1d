"""Max-consensus on winning bids, shared by CBAA, GCAA and ACALM.

Each robot keeps, per task, the best bid it knows (y) and who placed it (z). Consensus
takes the lexicographic maximum of (y, -z) over its own pair and its neighbours'
pairs: the higher bid wins, equal bids go to the lower robot index (thesis: ties to the
lower index). Carrying z, not only y, is what keeps the rule right on incomplete graphs:
a neighbour that merely relays the best bid is not mistaken for its owner. Optional
per-task release epochs (raised when a crashed robot's tasks are released) come first
in the order, so that a release can travel through a max-consensus.
"""

from __future__ import annotations

import numpy as np

from .protocol import NO_ROBOT, Inbox, copy_state


def bid_schema(n_tasks: int) -> dict:
    """Message fields of the max-consensus algorithms: bids, winners, release epochs."""
    return {"y": (np.float64, (n_tasks,)), "z": (np.int64, (n_tasks,)),
            "e": (np.int64, (n_tasks,))}


def _lexbest(e, y, z, axis: int):
    """Best (highest epoch e, then highest y, then lowest z) along ``axis``."""
    if not e.any():     # no task was ever released (the usual case): the epochs tie
        ybest = y.max(axis=axis)
        top = y == np.expand_dims(ybest, axis)
        return np.zeros(ybest.shape, e.dtype), ybest, np.where(top, z, NO_ROBOT).min(axis=axis)
    ebest = e.max(axis=axis)
    same_e = e == np.expand_dims(ebest, axis)
    ybest = np.where(same_e, y, -np.inf).max(axis=axis)
    top = same_e & (y == np.expand_dims(ybest, axis))
    zbest = np.where(top, z, NO_ROBOT).min(axis=axis)
    return ebest, ybest, zbest


def _better(e1, y1, z1, e2, y2, z2) -> np.ndarray:
    """Where (e1, y1, z1) beats (e2, y2, z2)."""
    return (e1 > e2) | ((e1 == e2) & ((y1 > y2) | ((y1 == y2) & (z1 < z2))))


def neighbourhood_best(y: np.ndarray, z: np.ndarray, inbox: Inbox, yname: str = "y",
                       zname: str = "z", dead: np.ndarray | None = None, empty: float = 0.0,
                       e: np.ndarray | None = None, ename: str = "e"):
    """Per robot and task, the best (y, z) among its own and every message it heard.

    y, z: (R, N_t) the batch's own values (``yname=None``: messages carry no y, only
    winners, compared as all-equal bids); returns new (y, z), or (y, z, e) when the
    release epochs ``e`` are given. ``dead`` (R, N_r) marks the robots each row knows to
    be dead: their bids in incoming messages count as no bid (``empty``, nobody).

    Epochs make releases possible in a max-consensus: when survivors drop a crashed
    robot's bids they raise the epoch of its tasks, and a higher epoch beats any bid of
    a lower one, so an older bid still held somewhere (or in flight) cannot come back
    and leave a task owned by a robot that no longer holds it.
    """
    Z = inbox.bids.fields[zname]
    Y = inbox.bids.fields[yname] if yname is not None else np.zeros(Z.shape)
    with_epochs = e is not None
    E = inbox.bids.fields[ename] if with_epochs else np.zeros(Y.shape, dtype=np.int64)
    e_own = e if with_epochs else np.zeros(y.shape, dtype=np.int64)
    anyone_dead = dead is not None and dead.any()
    if inbox.everyone and anyone_dead:
        inbox = Inbox(inbox.bids, ~np.eye(len(y), len(Y), dtype=bool))
    if inbox.everyone:
        if len(Y) == 0:
            out = (y.copy(), z.copy(), e_own.copy())
        else:
            eb, yb, zb = (np.broadcast_to(a, y.shape) for a in _lexbest(E, Y, Z, axis=0))
            take = _better(eb, yb, zb, e_own, y, z)
            out = (np.where(take, yb, y), np.where(take, zb, z), np.where(take, eb, e_own))
        return out if with_epochs else out[:2]
    heard = np.asarray(inbox.heard, dtype=bool)
    R, S = heard.shape
    if S and R == 1 and heard.all():
        # One robot that heard every message (a robot process): the best message, then
        # that against its own pair, without building the padded stack below.
        if anyone_dead:
            Y, Z = _drop_stale(Y, Z, dead[0], empty)
            y, z = _drop_stale(y, z, dead[0], empty)
        eb, yb, zb = (a[None, :] for a in _lexbest(E, Y, Z, axis=0))
        take = _better(eb, yb, zb, e_own, y, z)
        out = (np.where(take, yb, y), np.where(take, zb, z), np.where(take, eb, e_own))
        return out if with_epochs else out[:2]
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
    ext_e = np.concatenate([E, e_own], axis=0)[idx]
    if anyone_dead:
        named = ext_z != NO_ROBOT
        stale = named & dead[np.arange(R)[:, None, None], np.where(named, ext_z, 0)]
        ext_y = np.where(stale, empty, ext_y)
        ext_z = np.where(stale, NO_ROBOT, ext_z)
    eb, yb, zb = _lexbest(ext_e, ext_y, ext_z, axis=1)
    return (yb, zb, eb) if with_epochs else (yb, zb)


def _drop_stale(y: np.ndarray, z: np.ndarray, dead_row: np.ndarray, empty: float):
    """Bids attributed to robots in ``dead_row`` (N_r,) become no bid (empty, nobody)."""
    named = z != NO_ROBOT
    stale = named & dead_row[np.where(named, z, 0)]
    return np.where(stale, empty, y), np.where(stale, NO_ROBOT, z)


def forget_dead(y: np.ndarray, z: np.ndarray, dead: np.ndarray, empty: float = 0.0,
                e: np.ndarray | None = None):
    """Drop every bid a row attributes to a robot it knows dead: (empty, nobody), and
    raise those tasks' release epochs when the algorithm keeps epochs."""
    named = z != NO_ROBOT
    gone = named & dead[np.arange(len(z))[:, None], np.where(named, z, 0)]
    y, z = np.where(gone, empty, y), np.where(gone, NO_ROBOT, z)
    if e is None:
        return y, z
    return y, z, e + gone


class DeadBids:
    """The fault hooks of algorithms whose state keeps winning bids ``y``, winners ``z``,
    a ``dead`` (R, N_r) mask of the robots each row knows to have crashed and, where
    they have them, release epochs ``e``. Mixed in before ``Algorithm``."""

    def forget(self, state, dead_ids):
        """Every bid the dead robots held is dropped (their tasks auctioned again), then
        the algorithm's ``released`` reacts."""
        s = copy_state(state)
        s.dead[:, list(dead_ids)] = True
        if getattr(s, "e", None) is not None:
            s.y, s.z, s.e = forget_dead(s.y, s.z, s.dead, self.empty_bid, s.e)
        else:
            s.y, s.z = forget_dead(s.y, s.z, s.dead, self.empty_bid)
        return self.released(s)

    def winning_bids(self, state) -> np.ndarray:
        return state.y

    def revive(self, state, ids):
        s = copy_state(state)
        s.dead[:, list(ids)] = False
        return s
