"""Link fault models on a directed link (sender -> receiver), composable like toxics.

A ``Link`` turns one transmission at time t into the list of times at which copies of
it are delivered (empty: lost). It is built from named *toxics* applied in order,
each a small, seeded, stateful filter:

    down        everything is lost while the link is down (partitions set this)
    drop        each message is lost with probability p
    rate        at most r messages per second (token bucket); the excess is lost
    delay       constant, uniform or exponential delay, plus uniform jitter
    duplicate   with probability p a second copy follows (after its own delay)
    reorder     a message may be overtaken by up to ``window`` later ones

Every link draws from its own stream, ``numpy.random.default_rng([seed, sender,
receiver])``, so a run with a seed replays exactly, whatever the order in which links
are used. The same objects run inside the in-process asynchronous engine (simulated
time) and inside each robot process (wall-clock time, applied to every message it
receives): one implementation, two clocks.

``LinkTable`` holds a default ``LinkSpec`` for every link plus per-link overrides keyed
"3->5" (one link), "*->7" (every link into 7) or "2->*" (every link out of 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Mapping

import numpy as np

DELAY_KINDS = ("constant", "uniform", "exponential")


@dataclass(frozen=True)
class LinkSpec:
    """The faults of one directed link; the defaults are an ideal link."""

    drop: float = 0.0            # probability a message is lost
    delay_ms: float = 0.0        # mean delay (constant / uniform on [0, 2 mean] / exponential)
    jitter_ms: float = 0.0       # extra uniform delay on [0, jitter]
    delay_kind: str = "constant"
    duplicate: float = 0.0       # probability of a second copy
    reorder_window: int = 0      # a message may be overtaken by up to this many later ones
    rate_per_s: float = 0.0      # 0: unlimited
    down: bool = False

    def __post_init__(self):
        for name in ("drop", "duplicate"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"{name}: expected a probability in [0, 1], got {v}")
        for name in ("delay_ms", "jitter_ms", "rate_per_s"):
            v = getattr(self, name)
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name}: expected a finite number >= 0, got {v}")
        if self.delay_kind not in DELAY_KINDS:
            raise ValueError(f"delay_kind: expected one of {DELAY_KINDS}, got {self.delay_kind!r}")
        if int(self.reorder_window) != self.reorder_window or self.reorder_window < 0:
            raise ValueError(f"reorder_window: expected an integer >= 0, got {self.reorder_window}")

    @property
    def ideal(self) -> bool:
        return self == LinkSpec()

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "links") -> "LinkSpec":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(names)}")
        try:
            return cls(**dict(d))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Link:
    """One directed link's toxics and their state."""

    def __init__(self, spec: LinkSpec, seed: int, sender: int, receiver: int):
        self.spec = spec
        self.sender, self.receiver = sender, receiver
        self.rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, sender, receiver])
        self.down = spec.down
        self._tokens = max(1.0, spec.rate_per_s)
        self._last_t: float | None = None
        self._gap = 0.0            # running mean of the time between sends (for reorder)
        self._u = self.rng.random(256)
        self._k = 0
        self.sent = self.lost = self.duplicated = 0

    def _uniform(self) -> float:
        """The link's next U[0, 1) draw (drawn in blocks: the stream is the same, faster)."""
        if self._k == len(self._u):
            self._u = self.rng.random(256)
            self._k = 0
        self._k += 1
        return float(self._u[self._k - 1])

    def _delay(self) -> float:
        s = self.spec
        d = 0.0
        if s.delay_ms > 0:
            if s.delay_kind == "constant":
                d = s.delay_ms
            elif s.delay_kind == "uniform":
                d = 2.0 * s.delay_ms * self._uniform()
            else:
                d = -s.delay_ms * math.log1p(-self._uniform())
        if s.jitter_ms > 0:
            d += s.jitter_ms * self._uniform()
        return d / 1e3

    def transmit(self, t: float) -> list[float]:
        """Delivery times (seconds) of the copies of a message sent at time t."""
        s = self.spec
        self.sent += 1
        if self._last_t is not None and (s.reorder_window or s.rate_per_s):
            gap = max(0.0, t - self._last_t)
            self._gap = gap if self._gap == 0.0 else 0.8 * self._gap + 0.2 * gap
            if s.rate_per_s > 0:
                self._tokens = min(max(1.0, s.rate_per_s), self._tokens + gap * s.rate_per_s)
        self._last_t = t
        if self.down or (s.drop > 0 and self._uniform() < s.drop):
            self.lost += 1
            return []
        if s.rate_per_s > 0:
            if self._tokens < 1.0:
                self.lost += 1
                return []
            self._tokens -= 1.0
        copies = 1
        if s.duplicate > 0 and self._uniform() < s.duplicate:
            copies = 2
            self.duplicated += 1
        out = []
        for _ in range(copies):
            d = self._delay() if (s.delay_ms or s.jitter_ms) else 0.0
            if s.reorder_window > 0:
                d += int(self._uniform() * (s.reorder_window + 1)) * self._gap
            out.append(t + d)
        return out


@dataclass
class LinkTable:
    """Every directed link's spec: a default plus overrides, and the live Link objects."""

    default: LinkSpec = field(default_factory=LinkSpec)
    overrides: Mapping[str, LinkSpec] = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self):
        for key in self.overrides:
            parse_link_key(key)
        self._links: dict[tuple[int, int], Link] = {}

    @classmethod
    def from_config(cls, config: Mapping | None, seed: int = 0, where: str = "links") -> "LinkTable":
        """From a scenario's ``[links]`` table: default keys plus ``overrides = {"3->5": {...}}``."""
        config = dict(config or {})
        raw = config.pop("overrides", {}) or {}
        default = LinkSpec.from_dict(config, where)
        overrides = {}
        for key, value in raw.items():
            parse_link_key(key, where)
            overrides[key] = _merge(default, value, f"{where}.overrides.{key!r}")
        return cls(default, overrides, seed)

    def spec(self, sender: int, receiver: int) -> LinkSpec:
        """The most specific match wins: "a->b", then "*->b", then "a->*", then the default."""
        for key in (f"{sender}->{receiver}", f"*->{receiver}", f"{sender}->*"):
            if key in self.overrides:
                return self.overrides[key]
        return self.default

    def link(self, sender: int, receiver: int) -> Link:
        key = (sender, receiver)
        if key not in self._links:
            self._links[key] = Link(self.spec(sender, receiver), self.seed, sender, receiver)
        return self._links[key]

    @property
    def ideal(self) -> bool:
        return self.default.ideal and all(s.ideal for s in self.overrides.values())

    def apply_state(self, state: Mapping, pairs) -> None:
        """Set the directed links ``pairs`` (sender, receiver) to a fault state's link
        picture (``swarm.faults.FaultState.link_state``): down where it lists the link,
        and the link's configured spec with every timed change in force that matches it,
        applied in the order given. The engine and every robot process call this, so a
        link means the same in both."""
        down = {(int(a), int(b)) for a, b in state.get("down", ())}
        changes = [(parse_link_key(str(key)), dict(values)) for key, values in state.get("retune", ())]
        for a, b in pairs:
            spec = self.spec(a, b)
            for (s, r), values in changes:
                if (s is None or s == a) and (r is None or r == b):
                    spec = replace(spec, **values)
            link = self.link(a, b)
            link.spec = spec
            link.down = spec.down or (a, b) in down

    def describe(self, pairs) -> dict:
        """The links among ``pairs`` that differ from their configured spec, as plain
        data: ``{"down": [[a, b], ...], "changed": {"a->b": {field: value}}}``."""
        down, changed = [], {}
        for a, b in pairs:
            link, base = self.link(a, b), self.spec(a, b)
            if link.down:
                down.append([a, b])
            diff = {k: v for k, v in link.spec.to_dict().items() if v != getattr(base, k)}
            if diff:
                changed[f"{a}->{b}"] = diff
        return {"down": sorted(down), "changed": changed}


def _merge(default: LinkSpec, values: Mapping, where: str) -> LinkSpec:
    names = {f.name for f in fields(LinkSpec)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(names)}")
    try:
        return replace(default, **dict(values))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def parse_link_key(key: str, where: str = "links.overrides") -> tuple[int | None, int | None]:
    """ "3->5" -> (3, 5); "*->7" -> (None, 7); a clear error otherwise."""
    parts = key.split("->")
    if len(parts) != 2:
        raise ValueError(f"{where}: link key {key!r} must look like '3->5', '*->7' or '2->*'")
    out = []
    for p in parts:
        p = p.strip()
        if p == "*":
            out.append(None)
        elif p.isdigit():
            out.append(int(p))
        else:
            raise ValueError(f"{where}: link key {key!r} must look like '3->5', '*->7' or '2->*'")
    return out[0], out[1]


def cut_links(partition, n_robots: int) -> list[tuple[int, int]]:
    """The directed links a partition cuts ("who cannot hear whom").

    ``partition`` is a list of groups (robots not listed form one more group), or a name:
    "halves" (robots [0, n/2) | [n/2, n)), "isolate:<id>" (one robot alone), or "bridge"
    (halves that still hear each other through one link, n/2 - 1 <-> n/2).
    """
    if isinstance(partition, str):
        half = n_robots // 2
        if partition in ("halves", "bridge"):
            groups = [list(range(half)), list(range(half, n_robots))]
        elif partition.startswith("isolate:"):
            who = partition.split(":", 1)[1]
            if not who.isdigit() or int(who) >= n_robots:
                raise ValueError(f"partition {partition!r}: no robot {who!r} among {n_robots}")
            groups = [[int(who)]]
        else:
            raise ValueError(f"unknown partition {partition!r}; expected 'halves', 'bridge', "
                             "'isolate:<id>' or a list of groups")
    else:
        groups = [list(g) for g in partition]
    member = {}
    for g, robots in enumerate(groups):
        for r in robots:
            if not (0 <= int(r) < n_robots):
                raise ValueError(f"partition: no robot {r} among {n_robots}")
            member[int(r)] = g
    side = [member.get(r, len(groups)) for r in range(n_robots)]
    cut = [(a, b) for a in range(n_robots) for b in range(n_robots) if a != b and side[a] != side[b]]
    if partition == "bridge" and n_robots >= 2:
        keep = {(half - 1, half), (half, half - 1)}
        cut = [pair for pair in cut if pair not in keep]
    return cut
