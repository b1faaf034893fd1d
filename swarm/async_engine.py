"""The in-process asynchronous engine: simulated time, lossy links, node faults.

Time advances in ticks of ``period_s``. At each tick every live, unpaused robot acts
with probability ``activation`` (1.0: every tick; lower values emulate unsynchronised
clocks). Acting means: run ``consensus`` on the newest message from each neighbour
that has *arrived* since it last acted, then ``select``, then broadcast ``outgoing``;
each copy goes through its directed link (``swarm.links``: loss, delay and jitter,
duplication, reordering, rate limits, partitions), so it arrives later, twice, out of
order or never. Robots never wait for anybody: they act on what has arrived and keep
rebroadcasting their latest state, which is idempotent, so a loss only delays.

The robots that act in a tick form one batch of the algorithm's state machine (rows
that do not act are left untouched), so this engine runs the same code as the
synchronous engine and the robot processes, and thousands of fault experiments run in
seconds. Algorithms whose rounds must line up (``Algorithm.synchronous_rounds``, GCAA)
run on a local synchroniser: a robot resends its round-r message every tick and only
moves on once it holds round r from every live neighbour.

Decentralised convergence detection: a robot is *settled* once its assignment and its
knowledge of the bids (its ``convergence_key`` and y) have stayed the same over
``settle_activations`` consecutive activations, each of which brought a message from
every live neighbour. It keeps broadcasting (so a healed partition or a late robot
still hears it) but counts itself done; the run ends when every live robot is settled
after the last scheduled fault, or at ``max_time_s`` (a timeout, reported as such).
The engine also records, as an outside observer, whether any robot's assignment changed
after that robot had settled (a false detection), which the tests and sweeps check.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field, fields

import numpy as np

from . import algorithms
from .algorithms.protocol import Bids, Inbox
from .faults import schedule
from .links import LinkTable, cut_links
from .views import params_for, team_view
from .world import World


@dataclass
class AsyncConfig:
    period_s: float = 0.05
    """Simulated seconds between activation opportunities."""
    activation: float = 1.0
    """Probability that a robot acts at a tick (1.0: lockstep clocks)."""
    settle_activations: int = 3
    """Quiet activations, each hearing every live neighbour, before a robot counts itself settled."""
    max_time_s: float = 120.0
    """Simulated time cap: a run still unsettled then is a timeout."""
    detect_s: float = 0.1
    """Delay between a crash and the survivors learning it (liveliness lease)."""


@dataclass
class AsyncResult:
    paths: list[tuple[int, ...]]
    cost: float
    converged: bool                 # settled, conflict-free and every task held by a live robot
    settled: bool                   # every live robot detected convergence by itself
    iterations: int                 # ticks until the last assignment change
    time_s: float                   # simulated time until every live robot settled
    time_to_converge_s: float       # last assignment change, after the last fault
    false_settles: int              # assignment changes after a robot had settled
    messages_sent: int
    messages_delivered: int
    messages_dropped: int
    live: list[int]
    problems: list[str]
    algorithm: str = ""
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "extra"}
        out["paths"] = [list(p) for p in self.paths]
        out.update(self.extra)
        return out


def _merge_rows(old, new, rows: np.ndarray):
    """``new`` for the batch rows in ``rows`` (bool mask), ``old`` elsewhere."""
    if rows.all():
        return new
    R = len(rows)
    out = {}
    for f in fields(old):
        a, b = getattr(old, f.name), getattr(new, f.name)
        if isinstance(a, np.ndarray) and a.ndim >= 1 and a.shape[0] == R:
            mask = rows.reshape((R,) + (1,) * (a.ndim - 1))
            out[f.name] = np.where(mask, b, a)
        else:
            out[f.name] = b
    return type(old)(**out)


def _row_key(alg, state, y_field: bool = True):
    keys = alg.convergence_key(state)
    if y_field and hasattr(state, "y"):
        return [(k, state.y[r].tobytes()) for r, k in enumerate(keys)]
    return keys


def run_async(world: World, algorithm: str = "acalm", *, links: LinkTable | dict | None = None,
              faults=(), seed: int = 0, config: AsyncConfig | None = None,
              params: dict | None = None) -> AsyncResult:
    """One asynchronous run with link faults and a fault schedule (see the module doc)."""
    cfg = config or AsyncConfig()
    alg = algorithms.get(algorithm, world.variant)
    if not isinstance(links, LinkTable):
        links = LinkTable.from_config(links or {}, seed=seed)
    rng = np.random.default_rng([seed, 0xA51C])
    start = time.perf_counter()
    n = world.n_robots
    team = team_view(world, params_for(world, params))
    state = alg.init(team)
    schema = alg.message_schema(world.n_tasks, n)
    nbrs = [world.neighbours(i) for i in range(n)]
    out_links = [[(k, links.link(i, k)) for k in nbrs[i]] for i in range(n)]
    lockstep = bool(getattr(alg, "synchronous_rounds", False))

    alive = np.ones(n, dtype=bool)
    paused = np.zeros(n, dtype=bool)
    actions = schedule(faults)
    last_fault = actions[-1].at if actions else 0.0
    pending_forget: list[tuple[float, list[int]]] = []

    # Messages: snapshots of outgoing Bids, referenced by the copies in flight.
    snapshots: list[Bids] = []
    inflight: list[tuple[float, int, int, int, int]] = []   # (time, seq, receiver, sender, snap)
    arrived: dict[tuple[int, int], dict[int, int]] = {}      # (receiver, sender) -> round -> snap
    used_round = np.full((n, n), -1, dtype=np.int64)          # newest round used per link
    heard_since = np.zeros((n, n), dtype=bool)
    mine: list[dict[int, int]] = [dict() for _ in range(n)]   # robot -> round -> its snapshot
    seq = 0
    sent = delivered = dropped = 0

    def snapshot():
        out = alg.outgoing(state)
        snapshots.append(Bids(sender=out.sender.copy(), round=out.round.copy(),
                              fields={k: v.copy() for k, v in out.fields.items()}))
        return len(snapshots) - 1

    def broadcast(robots, t):
        nonlocal seq, sent, dropped
        snap = snapshot()
        rounds = alg.round_of(state)
        for i in robots:
            mine[i][int(rounds[i])] = snap
            for old in [r for r in mine[i] if r < rounds[i] - 1]:
                del mine[i][old]
            # A synchronised robot also resends last round's message to laggards.
            resend = sorted(mine[i].values()) if lockstep else [snap]
            soonest = t + 1e-9
            for k, link in out_links[i]:
                for sp in resend:
                    sent += 1
                    times = link.transmit(t)
                    if not times:
                        dropped += 1
                    for d in times:
                        seq += 1
                        heapq.heappush(inflight, (d if d > soonest else soonest, seq, k, int(i), sp))

    state = alg.select(state)                       # round 0's Phase 1, then its messages
    broadcast(range(n), 0.0)
    key_prev = _row_key(alg, state)
    quiet = np.zeros(n, dtype=int)
    settled = np.zeros(n, dtype=bool)
    false_settles = 0
    last_change_t, last_change_tick = 0.0, 0
    assignment = alg.assignment(state)
    act_i = 0
    tick = 1
    t = cfg.period_s
    timeout = True
    while t <= cfg.max_time_s:
        # 1. the nemesis: faults and heals due by now
        while act_i < len(actions) and actions[act_i].at <= t:
            a = actions[act_i]
            act_i += 1
            f = a.fault
            if a.kind in ("crash", "restart"):
                who = f.robots()
                alive[who] = False
                settled[who] = False
                pending_forget.append((t + cfg.detect_s, who))
            elif a.kind == "restart-end":
                who = f.robots()
                fresh, rounds = alg.init(team), alg.round_of(state)
                for r in who:
                    begin = fresh
                    if lockstep:
                        # as a restarted robot process does (robot_agent's _join_lockstep):
                        # continue at the lowest round of its live neighbours, whose
                        # messages of that round they keep resending while they wait for it
                        begin = alg.rejoin(fresh, min((int(rounds[k]) for k in nbrs[r] if alive[k]), default=0))
                    row = np.zeros(n, dtype=bool)
                    row[r] = True
                    state = _merge_rows(state, alg.select(begin), row)
                alive[who] = True
                state = _merge_rows(state, alg.revive(state, who), alive)
                for r in who:
                    used_round[r, :] = -1
                    used_round[:, r] = -1
                    mine[r].clear()
                    for k in range(n):
                        arrived.pop((r, k), None)
                        arrived.pop((k, r), None)
                if lockstep:       # its joining round's message goes out before it steps
                    broadcast(who, t)
            elif a.kind == "pause":
                paused[f.robots()] = True
            elif a.kind == "pause-end":
                paused[f.robots()] = False
            elif a.kind == "partition":
                links.set_down(cut_links(f.partition(), n), True)
            elif a.kind == "partition-end":
                links.set_down(cut_links(f.partition(), n), False)
            elif a.kind == "link":
                for key in f.targets:
                    links.retune(key, f.link, n)
            elif a.kind == "link-end":
                for key in f.targets:
                    links.restore(key, n)
            elif a.kind == "heal-all":
                paused[:] = False
                links.set_down([(i, k) for i in range(n) for k in nbrs[i]], False)
        due = [p for p in pending_forget if p[0] <= t]
        if due:
            pending_forget = [p for p in pending_forget if p[0] > t]
            dead = sorted({r for _, who in due for r in who if not alive[r]})
            if dead:
                state = _merge_rows(state, alg.forget(state, dead), alive)
                quiet[:] = 0
                settled[:] = False

        # 2. copies that have arrived by now
        while inflight and inflight[0][0] <= t:
            _, _, rcv, snd, snap = heapq.heappop(inflight)
            if not alive[rcv]:
                continue
            delivered += 1
            rnd = int(snapshots[snap].round[snd])
            if rnd > used_round[rcv, snd] or lockstep:
                arrived.setdefault((rcv, snd), {})[rnd] = snap

        # 3. who acts, on which messages
        acting = alive & ~paused
        if cfg.activation < 1.0:
            acting &= rng.random(n) < cfg.activation
        rounds = alg.round_of(state)
        take = []                                    # (sender, receiver, snap, round)
        stepping = acting.copy()
        for i in np.flatnonzero(acting):
            if lockstep:
                r = int(rounds[i])
                got = [(k, arrived.get((i, k), {}).get(r)) for k in nbrs[i] if alive[k]]
                if any(sp is None for _, sp in got):
                    stepping[i] = False
                    continue
                for k, sp in got:
                    take.append((k, int(i), sp, r))
            else:
                for k in nbrs[i]:
                    box = arrived.get((i, k))
                    if box:
                        r = max(box)
                        if r > used_round[i, k]:
                            take.append((k, int(i), box[r], r))
        take.sort()
        for k, i, sp, r in take:
            used_round[i, k] = r
            heard_since[i, k] = True
            box = arrived.get((i, k), {})
            for old in [x for x in box if x <= r]:
                del box[old]
        if stepping.any():
            if take:
                bids = Bids(sender=np.array([k for k, *_ in take], dtype=np.int64),
                            round=np.array([r for *_, r in take], dtype=np.int64),
                            fields={name: np.stack([snapshots[sp].fields[name][k]
                                                    for k, _, sp, _ in take]) for name in schema})
                heard = np.zeros((n, len(take)), dtype=bool)
                heard[[i for _, i, _, _ in take], np.arange(len(take))] = True
            else:
                bids = Bids(sender=np.zeros(0, np.int64), round=np.zeros(0, np.int64),
                            fields={nm: np.zeros((0,) + shp, dtype=dt) for nm, (dt, shp) in schema.items()})
                heard = np.zeros((n, 0), dtype=bool)
            state = _merge_rows(state, alg.consensus(state, Inbox(bids, heard)), stepping)
            state = _merge_rows(state, alg.select(state), stepping)
        if acting.any():
            broadcast(np.flatnonzero(acting), t)

        # 4. observe: changes, settling
        if stepping.any():
            keys = _row_key(alg, state)
            new_assignment = alg.assignment(state)
            for i in np.flatnonzero(stepping):
                if keys[i] != key_prev[i]:
                    quiet[i] = 0
                    if new_assignment[i] != assignment[i]:
                        if settled[i]:
                            false_settles += 1
                        last_change_t, last_change_tick = t, tick
                    settled[i] = False
                elif all(heard_since[i, k] or not alive[k] for k in nbrs[i]):
                    quiet[i] += 1
                    heard_since[i, :] = False
                    if quiet[i] >= cfg.settle_activations:
                        settled[i] = True
            key_prev = keys
            assignment = new_assignment
        if t >= last_fault and act_i >= len(actions) and not pending_forget \
                and settled[alive].all():
            timeout = False
            break
        tick += 1
        t = tick * cfg.period_s

    live = [int(i) for i in np.flatnonzero(alive)]
    paths = [assignment[i] if alive[i] else () for i in range(n)]
    problems = world.check_paths(paths)       # complete over the live robots' paths only
    converged = not timeout and not problems
    return AsyncResult(paths=paths, cost=world.team_cost(paths), converged=converged,
                       settled=not timeout, iterations=last_change_tick + 1, time_s=t,
                       time_to_converge_s=max(0.0, last_change_t - last_fault),
                       false_settles=false_settles, messages_sent=sent,
                       messages_delivered=delivered, messages_dropped=dropped, live=live,
                       problems=problems, algorithm=algorithm,
                       wall_s=time.perf_counter() - start)
