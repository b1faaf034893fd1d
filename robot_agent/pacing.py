"""The period an asynchronous robot keeps on a host that cannot carry every robot's.

Why: an asynchronous robot acts and broadcasts every ``period_ms``. When the host, or
the router every copy passes through, cannot deliver every robot's traffic at that rate,
copies queue and are dropped, states to the orchestrator queue behind them, and the
swarm neither converges nor can be seen to. So a robot watches what arrives: if its live
neighbours acted at its own pace, each would send one frame per period; when far fewer
copies arrive (before the emulated link model, whose losses are the experiment's), the
robot doubles its period, and gives a quarter of the scenario's period back while most
do. Every robot does the same, so the swarm settles at a rate the host can carry, as
TCP's congestion control does. The stretch is bounded (``MAX_STRETCH``); liveliness,
not traffic, decides who is dead.
"""

from __future__ import annotations

#: the most a robot stretches its period, in multiples of the scenario's
MAX_STRETCH = 8.0
#: below this fraction of the copies expected, a robot slows down; above ``ARRIVED_OK``
#: it speeds up again
ARRIVED_LOW = 0.5
ARRIVED_OK = 0.8
#: copies expected before a window is judged
WINDOW = 16


class Pacer:
    """One asynchronous robot's period (module doc)."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self.stretch = 1.0
        self._arrived = 0
        self._since: float | None = None

    def arrived(self, copies: int = 1) -> None:
        """Neighbours' copies reached this robot."""
        self._arrived += copies

    @property
    def period(self) -> float:
        return self.period_s * self.stretch

    def next_period(self, now: float, live_neighbours: int) -> float:
        """The period until the next activation, judging the copies that arrived since
        the window began once enough were expected."""
        if self._since is None:
            self._since, self._arrived = now, 0
            return self.period
        expected = live_neighbours * (now - self._since) / self.period
        if expected >= max(WINDOW, live_neighbours):
            got = self._arrived / expected
            if got < ARRIVED_LOW:
                self.stretch = min(2.0 * self.stretch, MAX_STRETCH)
            elif got > ARRIVED_OK:
                self.stretch = max(1.0, self.stretch - 0.25)
            self._since, self._arrived = now, 0
        return self.period
