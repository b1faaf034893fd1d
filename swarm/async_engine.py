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

Decentralised convergence detection is ``swarm.convergence``'s: which arrived messages a
robot acts on (``Mailbox``) and when it counts itself settled (``Settler``: its
convergence key and winning bids unchanged over ``settle_activations`` activations, each
hearing every live neighbour), the same rules a robot process applies. A settled robot
keeps broadcasting (so a healed partition or a late robot still hears it); the run ends
when every live robot is settled after the last scheduled fault, or at ``max_time_s``
(a timeout, reported as such). Faults are ``swarm.faults.FaultState``'s, as in the
emulator's nemesis.
The engine also records, as an outside observer, whether any robot's assignment changed
after that robot had settled (a false detection), which the tests and sweeps check.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field, fields

import numpy as np

from . import algorithms
from . import arrivals as arrivals_
from .algorithms.protocol import Bids, Inbox, merge_rows
from .convergence import Mailbox, Settler, settle_keys
from .faults import FaultState, schedule
from .links import LinkTable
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
    link_timeline: list = field(default_factory=list, repr=False)
    """(time, ``FaultState.link_state()``) at every change of the link picture."""

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if f.name not in ("extra", "link_timeline")}
        out["paths"] = [list(p) for p in self.paths]
        out.update(self.extra)
        return out


def run_async(world: World, algorithm: str = "acalm", *, links: LinkTable | dict | None = None,
              faults=(), seed: int = 0, config: AsyncConfig | None = None,
              params: dict | None = None, arrivals=None) -> AsyncResult:
    """One asynchronous run with link faults, a fault schedule and ``arrivals`` (tasks
    that arrive at given seconds, ``swarm.arrivals``), see the module doc."""
    cfg = config or AsyncConfig()
    incoming = arrivals_.parse(arrivals, world, timed=True, seed=seed)
    final = arrivals_.grown(world, incoming)
    alg = algorithms.get(algorithm, world.variant, final.is_heterogeneous)
    if incoming and alg.synchronous_rounds:
        raise ValueError(f"arrivals: {algorithm!r} runs in lockstep rounds under asynchronous "
                         "links; tasks arriving mid-run are supported in its synchronous runs only")
    if not isinstance(links, LinkTable):
        links = LinkTable.from_config(links or {}, seed=seed)
    rng = np.random.default_rng([seed, 0xA51C])
    start = time.perf_counter()
    n = world.n_robots
    team = team_view(world, params_for(world, params))
    state = alg.init(team)
    schema = alg.message_schema(world.n_tasks, n, world.max_tasks)
    nbrs = [world.neighbours(i) for i in range(n)]
    out_links = [[(k, links.link(i, k)) for k in nbrs[i]] for i in range(n)]
    lockstep = alg.synchronous_rounds

    alive = np.ones(n, dtype=bool)
    paused = np.zeros(n, dtype=bool)
    actions = schedule(faults)
    fault_state = FaultState(n)
    link_pairs = [(i, k) for i in range(n) for k in nbrs[i]]
    link_timeline: list[tuple[float, dict]] = []
    last_fault = actions[-1].at if actions else 0.0
    pending_forget: list[tuple[float, list[int]]] = []

    # Messages: snapshots of outgoing Bids, referenced by the copies in flight; a message
    # sent before the latest arrival (its epoch) describes fewer tasks and is dropped.
    snapshots: list[Bids] = []
    snap_epoch: list[int] = []
    epoch = 0
    arr_i = 0
    arrival_log: list[dict] = []
    last_arrival = incoming[-1].at if incoming else 0.0
    inflight: list[tuple[float, int, int, int, int]] = []   # (time, seq, receiver, sender, snap)
    mailboxes = [Mailbox(lockstep) for _ in range(n)]        # receiver -> round -> snap
    mine: list[dict[int, int]] = [dict() for _ in range(n)]   # robot -> round -> its snapshot
    seq = 0
    sent = delivered = dropped = 0

    def snapshot():
        out = alg.outgoing(state)
        snapshots.append(Bids(sender=out.sender.copy(), round=out.round.copy(),
                              fields={k: v.copy() for k, v in out.fields.items()}))
        snap_epoch.append(epoch)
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
    settlers = [Settler(cfg.settle_activations) for _ in range(n)]
    for i, key in enumerate(settle_keys(alg, state)):
        settlers[i].key = key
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
            change = fault_state.apply(actions[act_i])
            act_i += 1
            if change.crashed:
                who = list(change.crashed)
                alive[who] = False
                for r in who:
                    settlers[r].reset()
                pending_forget.append((t + cfg.detect_s, who))
            if change.revived:
                who = list(change.revived)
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
                    state = merge_rows(state, alg.select(begin), row)
                alive[who] = True
                state = merge_rows(state, alg.revive(state, who), alive)
                for r in who:
                    mine[r].clear()
                    mailboxes[r] = Mailbox(lockstep)
                    settlers[r] = Settler(cfg.settle_activations)
                    settlers[r].key = settle_keys(alg, state)[r]
                    for k in range(n):
                        mailboxes[k].forget(r)
                if lockstep:       # its joining round's message goes out before it steps
                    broadcast(who, t)
            paused[:] = False
            paused[sorted(fault_state.paused)] = True
            if change.links:
                links.apply_state(fault_state.link_state(), link_pairs)
                link_timeline.append((round(t, 9), fault_state.link_state()))
        # 1b. tasks that arrive by now: every robot takes them up at once (the orchestrator's
        # announcement), older messages are dropped, everyone bids again
        now_due = arrivals_.due(incoming, arr_i, t)
        if now_due > arr_i:
            for a in incoming[arr_i:now_due]:
                known = world.n_tasks
                world = arrivals_.grown(world, [a])
                arrival_log.append({"at": a.at, "tasks": list(range(known, world.n_tasks)),
                                    "known": known, "before": list(assignment)})
            arr_i = now_due
            team = team_view(world, params_for(world, params))
            state = alg.add_tasks(state, team)
            schema = alg.message_schema(world.n_tasks, n, world.max_tasks)
            epoch += 1
            mailboxes = [Mailbox(lockstep) for _ in range(n)]
            for r in range(n):
                mine[r].clear()
                settlers[r] = Settler(cfg.settle_activations)
            for i, key in enumerate(settle_keys(alg, state)):
                settlers[i].key = key
            assignment = alg.assignment(state)
        due = [p for p in pending_forget if p[0] <= t]
        if due:
            pending_forget = [p for p in pending_forget if p[0] > t]
            dead = sorted({r for _, who in due for r in who if not alive[r]})
            if dead:
                state = merge_rows(state, alg.forget(state, dead), alive)
                for settler in settlers:
                    settler.reset()

        # 2. copies that have arrived by now
        while inflight and inflight[0][0] <= t:
            _, _, rcv, snd, snap = heapq.heappop(inflight)
            if not alive[rcv] or snap_epoch[snap] != epoch:
                continue
            delivered += 1
            mailboxes[rcv].put(snd, int(snapshots[snap].round[snd]), snap)

        # 3. who acts, on which messages
        acting = alive & ~paused
        if cfg.activation < 1.0:
            acting &= rng.random(n) < cfg.activation
        rounds = alg.round_of(state)
        take = []                                    # (sender, receiver, snap, round)
        stepping = acting.copy()
        for i in np.flatnonzero(acting):
            senders = [k for k in nbrs[i] if alive[k]] if lockstep else nbrs[i]
            got = mailboxes[i].take(senders, int(rounds[i]))
            if got is None:
                stepping[i] = False
                continue
            for k, (r, sp) in got.items():
                take.append((k, int(i), sp, r))
                settlers[i].heard(k)
        take.sort()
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
            state = merge_rows(state, alg.consensus(state, Inbox(bids, heard)), stepping)
            state = merge_rows(state, alg.select(state), stepping)
        if acting.any():
            broadcast(np.flatnonzero(acting), t)

        # 4. observe: changes, settling
        if stepping.any():
            keys = settle_keys(alg, state)
            new_assignment = alg.assignment(state)
            for i in np.flatnonzero(stepping):
                was_settled = settlers[i].settled
                if settlers[i].observe(keys[i], [k for k in nbrs[i] if alive[k]]) \
                        and new_assignment[i] != assignment[i]:
                    if was_settled:
                        false_settles += 1
                    last_change_t, last_change_tick = t, tick
                    if arrival_log:
                        arrival_log[-1]["last_change_s"] = t
            assignment = new_assignment
        if t >= max(last_fault, last_arrival) and act_i >= len(actions) and arr_i >= len(incoming) \
                and not pending_forget and all(settlers[i].settled for i in np.flatnonzero(alive)):
            timeout = False
            break
        tick += 1
        t = tick * cfg.period_s

    live = [int(i) for i in np.flatnonzero(alive)]
    paths = [assignment[i] if alive[i] else () for i in range(n)]
    problems = world.check_paths(paths)       # complete over the live robots' paths only
    converged = not timeout and not problems
    extra = {}
    if incoming:
        for k, entry in enumerate(arrival_log):
            after = arrival_log[k + 1]["before"] if k + 1 < len(arrival_log) else paths
            entry["reconverge_s"] = max(0.0, entry.pop("last_change_s", entry["at"]) - entry["at"])
            entry["churn"] = arrivals_.churn(entry["before"], after, entry["known"])
        for entry in arrival_log:
            entry.pop("before")
        extra["arrivals"] = arrival_log
    return AsyncResult(paths=paths, cost=world.team_cost(paths), converged=converged,
                       settled=not timeout, iterations=last_change_tick + 1, time_s=t,
                       time_to_converge_s=max(0.0, last_change_t - last_fault),
                       false_settles=false_settles, messages_sent=sent,
                       messages_delivered=delivered, messages_dropped=dropped, live=live,
                       problems=problems, algorithm=algorithm, extra=extra,
                       wall_s=time.perf_counter() - start, link_timeline=link_timeline)
