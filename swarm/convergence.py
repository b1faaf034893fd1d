"""When an auction is over: the one synchronous rule, the one asynchronous settler, and
the one rule for which received messages an asynchronous robot acts on.

Synchronous rule (thesis 3.5): iteration t confirms convergence when no robot changed
its internal assignment state between iterations t-1 and t (every robot's
``Algorithm.convergence_key`` equals its previous one) and the assignment is
conflict-free and complete. ``iterations`` counts the iterations before the confirming
one (the authors' convention). The engine, the conformance suite, PPO episodes and the
emulator's monitor all use ``SyncConvergence``.

Asynchronous settling: with no common iterations a robot decides for itself. It is
*settled* once its ``settle_key`` (convergence key and winning bids) stayed the same
over ``activations`` consecutive activations, each of which brought a message from
every live neighbour. The in-process asynchronous engine keeps one ``Settler`` per
robot; a robot process keeps its own.

Which messages an asynchronous robot acts on (``Mailbox``): the newest round from each
neighbour that is newer than the last one it used; algorithms whose rounds must line
up (``Algorithm.synchronous_rounds``) step only once they hold their current round from
every live neighbour.
"""

from __future__ import annotations

from typing import Any, Callable, Hashable, Iterable, Sequence

import numpy as np


class SyncConvergence:
    """The synchronous convergence rule over a sequence of iterations."""

    def __init__(self, problems: Callable[[Sequence], list]):
        """``problems(paths)``: what makes an assignment infeasible (``World.check_paths``)."""
        self._problems = problems
        self.previous: list | None = None

    def confirms(self, keys: list, paths: Sequence, ready: bool = True) -> bool:
        """Feed iteration t's per-robot keys and paths; True when t confirms convergence.
        ``ready=False`` (faults still scheduled, a robot rejoining) never confirms."""
        previous, self.previous = self.previous, list(keys)
        return ready and previous == self.previous and not self._problems(paths)

    @staticmethod
    def iterations(confirmed_at: int) -> int:
        """Iterations to convergence, given the (1-based) iteration that confirmed it."""
        return confirmed_at - 1


def settle_keys(algorithm, state) -> list:
    """Per batch row, what must stay unchanged for a robot to settle: its convergence
    key and, where the algorithm has them, its winning bids."""
    keys = algorithm.convergence_key(state)
    y = algorithm.winning_bids(state)
    if y is None:
        return [(k, None) for k in keys]
    return [(k, np.asarray(y[r]).tobytes()) for r, k in enumerate(keys)]


class Settler:
    """One robot's decentralised convergence detector (module doc)."""

    def __init__(self, activations: int = 3):
        if activations < 1:
            raise ValueError(f"settle activations must be >= 1, got {activations}")
        self.activations = int(activations)
        self.key: Hashable | None = None
        self.quiet = 0
        self.settled = False
        self._heard: set[int] = set()

    def heard(self, neighbour: int) -> None:
        """A message from ``neighbour`` was used in this activation."""
        self._heard.add(neighbour)

    def forget(self, neighbour: int) -> None:
        """What was heard from ``neighbour`` no longer counts (it came back as a new
        incarnation); also a reset."""
        self._heard.discard(neighbour)
        self.reset()

    def reset(self) -> None:
        """Something outside the messages changed (a crash or a restart was learned)."""
        self.quiet, self.settled = 0, False

    def observe(self, key: Hashable, live_neighbours: Iterable[int]) -> bool:
        """After an activation that stepped: returns whether the key changed."""
        if key != self.key:
            self.key = key
            self.reset()
            return True
        if all(k in self._heard for k in live_neighbours):
            self.quiet += 1
            self._heard.clear()
            if self.quiet >= self.activations:
                self.settled = True
        return False


class Mailbox:
    """What one asynchronous robot has received and not yet used, per neighbour."""

    def __init__(self, lockstep: bool = False):
        self.lockstep = lockstep
        self.arrived: dict[int, dict[int, Any]] = {}     # sender -> round -> message
        self.used: dict[int, int] = {}                   # sender -> newest round used

    def put(self, sender: int, round_: int, message: Any) -> bool:
        """Keep a received message; False when it is stale or a duplicate."""
        if round_ <= self.used.get(sender, -1) and not self.lockstep:
            return False
        box = self.arrived.setdefault(sender, {})
        if round_ in box:
            return False
        box[round_] = message
        return True

    def take(self, live_neighbours: Iterable[int], round_: int) -> dict[int, tuple[int, Any]] | None:
        """The messages to act on now, {sender: (round, message)}, marked used (older
        ones of the same senders are discarded). None: a lockstep robot that cannot step
        yet because some live neighbour's message of its round is missing."""
        live = list(live_neighbours)
        if self.lockstep:
            got = {k: self.arrived.get(k, {}).get(round_) for k in live}
            if any(m is None for m in got.values()):
                return None
            take = {k: (round_, m) for k, m in got.items()}
        else:
            take = {}
            for k in live:
                box = self.arrived.get(k)
                if box:
                    r = max(box)
                    if r > self.used.get(k, -1):
                        take[k] = (r, box[r])
        for k, (r, _) in take.items():
            self.used[k] = r
            box = self.arrived[k]
            for old in [x for x in box if x <= r]:
                del box[old]
        return take

    def forget(self, sender: int) -> None:
        """Drop everything from ``sender`` (it crashed, or came back as a new incarnation)."""
        self.arrived.pop(sender, None)
        self.used.pop(sender, None)

    def drop_below(self, round_: int) -> None:
        """Discard messages of rounds before ``round_`` (a restarted robot joining late)."""
        for box in self.arrived.values():
            for old in [x for x in box if x < round_]:
                del box[old]
