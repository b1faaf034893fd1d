"""The emulator's run: world -> robot processes -> convergence -> results.

``Emulation(world, spec).execute()`` does one run, coordinating the adapters, each of
which does one thing:

* ``orchestrator.router``: the Zenoh router; here the session answers ``ctl/view/<i>``
  with each robot's ``View`` (built by ``swarm.views``, exactly as the engine builds
  them), subscribes to ``robot/*/state`` and to the liveliness tokens ``alive/*`` (the
  callbacks only enqueue), declares ``alive/orchestrator`` (robots leave when it goes)
  and publishes ``ctl/start``, ``ctl/horizon``, ``ctl/stop``, ``ctl/links``, ``ctl/final``;
* ``orchestrator.supervisor``: the robot processes (spawn, respawn, signal, reap);
* ``orchestrator.monitor``: decoded states, tokens and deaths in, verdicts out
  (converged, timeout, failure, the next horizon), with no I/O of its own;
* ``orchestrator.nemesis``: the ``[[faults]]`` schedule, played from the watch loop;
* ``orchestrator.results`` and ``orchestrator.feed``: results.json and the recording.

Phases:

1. open the router and the session; spawn one ``robot-agent`` per robot (all at once:
   start-up runs in parallel), or print the command for robots started by hand
   (``spawn``);
2. wait until every robot's token is up (then every subscription is in place), with a
   timeout that names the robots that never came;
3. send ``ctl/start`` with the first horizon; then, on one thread, drain the queued
   events into the monitor, step the nemesis, publish each new horizon and record each
   checked iteration, until the monitor (or ``timeout_s`` of wall time, or a failure)
   ends the run;
4. send ``ctl/stop``, collect final states (counters, peak RSS) and reap every process;
5. write the run folder: ``results.json`` (always, also for failed or interrupted runs),
   ``scenario.toml`` (resolved, when there is a scenario), ``world.json``, ``logs/``, and
   the recording.

Faults (``EmulationSpec.links``, ``EmulationSpec.faults``): robots apply the ``[links]`` models to
what they receive; the nemesis signals robot process groups and publishes ``ctl/links``;
a robot the nemesis killed is no failure (any other death still is). results.json adds
the checker fields ``live_robots``, ``conflict_free``, ``all_tasks_owned_by_live``,
``percent_optimality_live`` (against the optimum over the live robots),
``time_to_converge_after_last_fault_s``, ``faults`` (what the nemesis did, when) and
per-robot ``messages_lost`` (link drops; ``messages_dropped`` = lost + invalid + stale).

Recording: iteration t of the recording is complete iteration t as observed (t = 1 ...),
so a converged run has ``iterations + 1`` recorded iterations (the last is the confirming
one) and a capped run has ``max_iterations``.
"""

from __future__ import annotations

import json
import queue
import secrets
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from robot_agent.net import Keys, priority, undeclare_all, zenoh_callback
from swarm import arrivals as arrivals_
from swarm import wire
from swarm.engine import DEFAULT_MAX_ITERATIONS
from swarm.errors import UserError
from swarm.files import FolderBusy, folder_lock
from swarm.jsonable import json_default
from swarm.views import params_for, robot_view
from swarm.waiting import wait_bar
from swarm.world import World

from .feed import RecordingFeed
from .history import History
from .monitor import (STATUS_CONVERGED, STATUS_FAILED, STATUS_INTERRUPTED, STATUS_TIMEOUT,
                      Monitor, Note, Verdict)
from .nemesis import Nemesis
from .results import (allocation_figure, assignment, engine_comparison, fault_fields, final_paths,
                      liveness, optimum, resources, robot_rows, stable_after_convergence, summary,
                      totals, write_json)
from . import security
from .router import Router, open_router
from .security import INSECURE_WARNING
from .supervisor import Supervisor, robot_agent_command

__all__ = ["Emulation", "EmulationSpec", "Interrupted", "parse_spawn", "robot_agent_command",
           "summary", "write_json", "STATUS_CONVERGED", "STATUS_FAILED", "STATUS_INTERRUPTED",
           "STATUS_TIMEOUT"]


def new_run_id(name: str) -> str:
    """``<name>-<YYYYmmdd-HHMMSS>-<6 hex>``: unique per run, one key-expression chunk."""
    safe = "".join(c if c.isalnum() or c in "_.-" else "_" for c in name) or "run"
    return f"{safe}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"


def plausible_state(frame, mode: str, horizon: int) -> bool:
    """A synchronous robot never completes an iteration past the horizon it was given:
    a state beyond it is dropped (kept, it would hold memory for an iteration that never
    completes)."""
    return mode != "sync" or frame.final or frame.iteration <= horizon + 1


class Interrupted(Exception):
    """SIGINT/SIGTERM to the orchestrator."""


#: Spawned robots run this much nicer than the orchestrator. Every copy of every bid
#: passes through the router in this process; with robots at its own priority, dozens of
#: busy robot processes share the CPU with it equally and starve it (a starved router
#: stops forwarding, robots stop hearing each other, and links it cannot write to are
#: closed as dead). Nicer robots still get most of a busy machine.
ROBOT_NICE = 5
#: The embedded router's transmit threads run this much nicer than the orchestrator (so
#: nicer than the robots) once the robots are connected: they then write fuller batches,
#: which wake the robots less often (``Router.yield_transmit``).
TRANSMIT_NICE = ROBOT_NICE + 5


@dataclass
class EmulationSpec:
    """Everything an emulation needs besides the world (the CLI fills it from a scenario's
    ``RunSpec`` and the rest of the scenario)."""

    name: str = "run"
    algorithm: str = "acalm"
    params: dict = field(default_factory=dict)
    mode: str = "sync"
    seed: int = 0
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    timeout_s: float = 120.0
    ready_timeout_s: float | None = None       # None: 30 s + 0.5 s per robot
    window: int = 5
    spawn: str | list[int] = "all"             # "all", "none" or robot ids
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    out_dir: Path | None = None
    run_id: str | None = None                  # None: a new one (new_run_id)
    rrd: Path | None = None
    serve: bool = False
    record: bool = True
    scenario_toml: str | None = None
    links_ideal: bool = True
    progress: bool = True
    grace_s: float = 3.0
    robot_nice: int = ROBOT_NICE               # niceness added to spawned robots
    links: dict | None = None                  # [links] config (LinkTable.from_config); None: ideal
    faults: list = field(default_factory=list)  # [[faults]] (FaultSpec or dicts)
    period_s: float = 0.05                     # async activation / retransmission period
    settle_activations: int = 3                # async: quiet activations before "settled"
    optimal_time_limit_s: float | None = 60.0  # the summary's MILP optimum (None: no limit)
    insecure: bool = False                     # no authentication, TLS or access control
    credentials: Path | None = None            # a folder made by `swarm credentials` (None: new ones)
    arrivals: list = field(default_factory=list)  # swarm.arrivals entries (sync: iterations)


def parse_spawn(text: str, n_robots: int) -> str | list[int]:
    """'all', 'none', or a list such as '0,3,5-7'."""
    text = text.strip()
    if text in ("all", "none"):
        return text
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                ids.update(range(a, b + 1))
            else:
                ids.add(int(part))
        except ValueError:
            raise ValueError(f"--spawn: expected all, none or robot ids like 0,2,5-7; got {text!r}") from None
    bad = sorted(i for i in ids if not 0 <= i < n_robots)
    if bad:
        raise ValueError(f"--spawn: robot ids {bad} out of range 0..{n_robots - 1}")
    return sorted(ids)


class Emulation:
    """One run, coordinating the session, the supervisor, the monitor, the nemesis and
    the outputs (module doc)."""

    def __init__(self, world: World, spec: EmulationSpec, out=None):
        # robots start on ``world``; with arrivals the run is about the final task set
        self.schedule = arrivals_.parse(spec.arrivals, world, timed=spec.mode == "async", seed=spec.seed)
        self.announced = 0          # async: arrival stages announced on ctl/arrivals
        self.arrival_first = arrivals_.first_tasks(world, self.schedule)
        self.start_world = world
        world = arrivals_.grown(world, self.schedule)
        self.world = world
        self.spec = spec
        self.out = out or sys.stderr
        self.n = world.n_robots
        self.run_id = spec.run_id or new_run_id(spec.name)
        self.keys = Keys(self.run_id)
        self.folder = Path(spec.out_dir) if spec.out_dir else Path("runs") / self.run_id
        self.events_q: queue.SimpleQueue = queue.SimpleQueue()
        self.supervisor = Supervisor(self.run_id, self.folder / "logs", nice=spec.robot_nice)
        self.monitor = Monitor(self.n, world.check_paths, mode=spec.mode,
                               max_iterations=spec.max_iterations, window=spec.window,
                               settle_margin=max(0.2, 3.0 * spec.period_s),
                               last_arrival=int(self.schedule[-1].at) if self.schedule else 0)
        self.feed = RecordingFeed(self.say)
        self.history = History(self.folder / "events.jsonl")
        self.log: list[dict] = []
        self.status = None
        self.reason = ""
        self.iterations = 0
        self.invalid_states = 0
        self.router: Router | None = None
        self.security = None
        self.rrd_path: Path | None = None
        self._endpoints = None
        self.t0 = time.monotonic()
        self.t_ready = self.t_start = self.t_end = None
        self._keep = []
        self.nemesis = Nemesis(self, spec.faults)
        self.faulty = bool(self.nemesis.actions) or spec.links is not None

    @property
    def procs(self) -> dict:
        return self.supervisor.procs

    @property
    def latest(self) -> dict:
        return self.monitor.latest

    # -- output -----------------------------------------------------------------------
    def say(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def event(self, text: str, level: str = "info", iteration: int | None = None) -> None:
        wall = time.monotonic() - self.t0
        self.log.append({"t": round(wall, 4), "level": level, "text": text, "iteration": iteration})
        self.history.write("event", t=round(wall, 4), level=level, text=text, iteration=iteration)
        self.feed.event(text, level, iteration, wall)

    def _progress(self, text: str) -> None:
        wall = time.monotonic() - self.t0
        line = f"[run] {self.run_id}: {text}  ({wall:.1f} s)"
        if getattr(self.out, "isatty", lambda: False)():
            print("\r" + line + "\x1b[K", end="", file=self.out, flush=True)
        else:
            print(line, file=self.out, flush=True)

    def _record_iteration(self, t: int, paths, got) -> None:
        if self.spec.mode == "sync":
            for a, first in zip(self.schedule, self.arrival_first):
                if a.at == t:
                    self.event(f"tasks t{first}..t{first + len(a.tasks) - 1} arrive", iteration=t)
                    self.feed.arrival(t, first, len(a.tasks), time.monotonic() - self.t0)
        self.history.write("iteration", t=round(time.monotonic() - self.t0, 4), iteration=t,
                           paths=[list(p) for p in paths])
        self.feed.iteration(t, time.monotonic() - self.t0, self.world, paths, got, self.monitor.latest)

    # -- zenoh callbacks (zenoh threads: enqueue only) ----------------------------------
    def _on_state(self, sample) -> None:
        self.events_q.put(("state", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample) -> None:
        self.events_q.put(("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _on_view(self, query) -> None:
        try:
            i = int(str(query.key_expr).rsplit("/", 1)[-1])
            if not 0 <= i < self.n:
                raise IndexError(i)
            static = self._views[i]
        except (ValueError, IndexError):
            query.reply_err(b"no such robot")
            return
        # What changes during a run (a restarted robot needs it): link state, dead robots.
        dyn = {"started": self.t_start is not None, "horizon": self.monitor.horizon,
               "dead": self.monitor.dead(), "link_state": self.nemesis.state,
               "stage": self.announced}
        query.reply(query.key_expr, (static[:-1] + ", " + json.dumps(dyn)[1:]).encode())

    # -- set-up -----------------------------------------------------------------------
    def _prepare(self) -> None:
        spec = self.spec
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / "logs").mkdir(exist_ok=True)
        self.history.open(self.log)
        self.world.save(self.folder / "world.json")
        if spec.scenario_toml is not None:
            (self.folder / "scenario.toml").write_text(spec.scenario_toml)
        start = self.start_world
        params = params_for(start, spec.params)
        self.params = params
        links = spec.links if spec.links is not None else ({} if self.faulty else None)
        views = [robot_view(start, i, params) for i in range(self.n)]
        # tasks that arrive: each robot is told, with its view, which view it takes up at
        # which iteration (the schedule is fixed in advance, so every robot switches exactly
        # where the in-process engine does)
        stages = []
        for k, a in enumerate(self.schedule):
            w = arrivals_.grown(start, self.schedule, upto=k + 1)
            stages.append((int(a.at), w, params_for(w, spec.params)))
        self._neighbours = [list(v.neighbours) for v in views]
        self._views = [json.dumps({"run": self.run_id, "algorithm": spec.algorithm, "mode": spec.mode,
                                   "seed": spec.seed, "period_s": spec.period_s,
                                   "settle_activations": spec.settle_activations, "links": links,
                                   "view": v.to_dict(),
                                   "arrivals": [{"at": at, "view": robot_view(w, i, p).to_dict()}
                                                for at, w, p in stages]},
                                  default=json_default) for i, v in enumerate(views)]

    def _open_recorder(self) -> None:
        """Opened while the robots start (importing rerun costs ~0.6 s)."""
        spec = self.spec
        self.rrd_path = Path(spec.rrd) if spec.rrd else self.folder / "recording.rrd"
        self.feed.open(self.rrd_path, self.world, self.run_id, algorithm=spec.algorithm,
                       serve=spec.serve, events=self.log, known_tasks=self.start_world.n_tasks)

    def _open_session(self) -> None:
        spec = self.spec
        listen = spec.listen
        if spec.insecure:
            self.security = None
            self.say(INSECURE_WARNING)
        else:
            # nothing here depends on the default loopback port: the router picks it, and
            # the client configurations are written once it listens
            self.security = security.prepare(self.keys, self._neighbours, self.folder / "credentials",
                                             listen=listen, connect=spec.connect,
                                             provisioned=spec.credentials)
            for note in self.security.notes:
                self.say(f"swarm: warning: {note}")
                self.event(note, level="warning")
        self.router = open_router(spec.connect, listen, security=self.security,
                                  connect_wait_s=30.0 if self.security is not None else 0.0)
        if self.security is not None:
            self.security.write_clients(self.router.listen)
        s = self.router.session
        k = self.keys
        self._keep.append(s.declare_subscriber(f"{k.prefix}/robot/*/state",
                                               zenoh_callback(self._on_state)))
        self._keep.append(s.liveliness().declare_subscriber(
            f"{k.prefix}/alive/*", zenoh_callback(self._on_alive), history=True))
        self._keep.append(s.declare_queryable(f"{k.prefix}/ctl/view/*",
                                              zenoh_callback(self._on_view)))
        self.ctl = {w: s.declare_publisher(k.ctl(w), congestion_control=zenoh.CongestionControl.BLOCK,
                                           priority=priority("control"))
                    for w in ("start", "horizon", "stop", "links", "final", "arrivals")}
        self._keep += list(self.ctl.values())
        self._keep.append(s.liveliness().declare_token(k.orchestrator_alive))

    def _spawn(self) -> None:
        spec = self.spec
        ids = list(range(self.n)) if spec.spawn == "all" else ([] if spec.spawn == "none" else list(spec.spawn))
        sec = self.security
        self.supervisor.spawn_all(ids, self.router.robot_endpoints,
                                  config_for=sec.robot_config if sec is not None else None)
        by_hand = [i for i in range(self.n) if i not in self.procs]
        if by_hand:
            ep = " ".join(f"--connect {e}" for e in self.router.listen)
            self.say(f"[run] start these robots by hand ({len(by_hand)}):")
            if sec is not None:
                self.say(f"[run] (each with its own credential from {sec.folder.resolve()}/; "
                         "the file names the router, --connect overrides it)")
            for i in by_hand:
                how = f"--config {sec.robot_config(i).resolve()}" if sec is not None else ep
                self.say(f"  robot-agent {how} --run {self.run_id} --robot {i}")

    def _publish(self, what: str, body: dict) -> None:
        self.ctl[what].put(json.dumps(body).encode())

    # -- the nemesis' hands (orchestrator.nemesis) ----------------------------------------
    def kill_robot(self, i: int) -> None:
        """A scheduled crash: SIGKILL, and its death is expected."""
        self.monitor.crashed(i)
        if not self.supervisor.kill(i):
            self.event(f"robot {i} was not started here: cannot crash it", level="warning")

    def respawn_robot(self, i: int) -> None:
        """A scheduled restart: the same robot id again, fresh state."""
        if i not in self.procs:
            self.event(f"robot {i} was not started here: cannot restart it", level="warning")
            return
        self.monitor.restarted(i)
        self.supervisor.respawn(i, "restarted by the nemesis")

    def signal_robot(self, i: int, sig) -> None:
        self.supervisor.signal(i, sig)

    def show_robots(self, crashed, paused) -> None:
        self.feed.robot_status(crashed, paused, time.monotonic() - self.t0)

    def publish_links(self, state: dict) -> None:
        self._publish("links", state)
        self.feed.links(self.world, state, time.monotonic() - self.t0)

    # -- events -------------------------------------------------------------------------
    def _drain(self, timeout: float) -> None:
        try:
            ev = self.events_q.get(timeout=timeout)
        except queue.Empty:
            return
        while True:
            self._handle(ev)
            try:
                ev = self.events_q.get_nowait()
            except queue.Empty:
                return

    def _robot_of(self, key: str, suffix_index: int) -> int | None:
        parts = key.split("/")
        try:
            i = int(parts[suffix_index])
        except (ValueError, IndexError):
            return None
        return i if 0 <= i < self.n else None

    def _handle(self, ev) -> None:
        kind, key, payload = ev
        now = time.monotonic()
        if kind == "state":
            i = self._robot_of(key, -2)
            if i is None:
                self.invalid_states += 1
                return
            try:
                frame = wire.decode_state(payload, run=self.run_id, sender=i)
            except wire.WireError:
                self.invalid_states += 1
                return
            if not plausible_state(frame, self.spec.mode, self.monitor.horizon):
                self.invalid_states += 1
                return
            self.monitor.state(i, frame, now)
            if frame.final:
                self._publish("final", {"robots": sorted(self.monitor.final)})   # robots may now close
        elif kind == "alive":
            if key.rsplit("/", 1)[-1] == "orchestrator":
                return
            self.monitor.token_changed(now)
            i = self._robot_of(key, -1)
            if i is not None:
                answer = (self.monitor.robot_up(i) if payload else self.monitor.robot_down(
                    i, now, running=self.supervisor.is_running(i)))
                if self.status is None:       # after the verdict, robots leave as they should
                    self._take(answer)

    def _take(self, answer: Note | Verdict | None) -> None:
        """Act on the monitor's answer to an input."""
        if isinstance(answer, Verdict) and answer.status == STATUS_FAILED:
            self._fail(answer.reason)
        elif isinstance(answer, Note):
            self.event(answer.text, level=answer.level)

    def _fail(self, reason: str) -> None:
        if self.status is None:
            self.status, self.reason = STATUS_FAILED, reason
            self.event(reason, level="error")

    def _check_procs(self) -> None:
        for i, pid, rc in self.supervisor.poll():
            self._take(self.monitor.robot_exited(i, self.supervisor.exit_text(i, pid, rc)))
        self._take(self.monitor.lost(time.monotonic()))

    # -- phases -------------------------------------------------------------------------
    def _wait_ready(self) -> None:
        spec = self.spec
        limit = spec.ready_timeout_s if spec.ready_timeout_s is not None else 30.0 + 0.5 * self.n
        deadline = time.monotonic() + limit
        last = 0.0
        alive = self.monitor.alive
        while len(alive) < self.n:
            self._drain(0.05)
            self._check_procs()
            if self.status is not None:
                return
            now = time.monotonic()
            if now > deadline:
                missing = sorted(set(range(self.n)) - alive)
                shown = ", ".join(map(str, missing[:20])) + (" ..." if len(missing) > 20 else "")
                self._fail(f"robots never came up within {limit:.0f} s: {shown}")
                return
            if spec.progress and now - last > 1.0:
                last = now
                self._progress(f"ready {len(alive)}/{self.n}")
        self.t_ready = time.monotonic()
        self.monitor.ready = True
        self.event(f"all {self.n} robots ready in {self.t_ready - self.t0:.2f} s")
        threads = self.router.yield_transmit(TRANSMIT_NICE)
        if threads:
            self.event(f"router transmit threads ({', '.join(threads)}) at niceness +{TRANSMIT_NICE}")

    def _conclude(self, verdict: Verdict, now: float) -> None:
        self.status = verdict.status
        if verdict.iterations is not None:
            self.iterations = verdict.iterations
        if verdict.reason:
            self.reason = verdict.reason
        self.t_end = now

    def _evaluate(self) -> None:
        """Check complete iterations in order; publish each new horizon before recording."""
        if self.spec.mode == "async":
            self._evaluate_async()
            return
        while self.status is None:
            it = self.monitor.next_iteration(time.monotonic(), faults_over=self.nemesis.done)
            if it is None:
                return
            v = it.verdict
            if v is not None:
                self._conclude(v, time.monotonic())
                self._record_iteration(it.t, it.paths, it.got)
                if v.status == STATUS_CONVERGED:
                    self.event(f"converged: {v.iterations} iterations (confirmed at iteration {it.t})",
                               iteration=it.t)
                else:
                    self.event(f"timeout: {self.reason}", level="warning", iteration=it.t)
                return
            if it.horizon is not None:        # first let the robots go on, then record
                self._publish("horizon", {"horizon": it.horizon})
            self._record_iteration(it.t, it.paths, it.got)

    def _evaluate_async(self) -> None:
        """Robots keep bidding until stop; the monitor decides from their settled flags."""
        now = time.monotonic()
        due = self.schedule[:self.announced]
        last = max([self.nemesis.last_at] + [float(a.at) for a in due])
        snap, v = self.monitor.check_async(now, self.nemesis.done and self.announced == len(self.schedule),
                                           self.t_start + last)
        if snap is not None:
            self._record_iteration(snap.t, snap.paths, snap.got)
        if v is not None and self.status is None:
            self._conclude(v, now)
            self.event(f"converged: every live robot ({len(self.monitor.alive)}) settled, the "
                       f"assignment is conflict-free and complete ({now - self.t_start:.2f} s after start)")

    def _watch(self) -> None:
        spec = self.spec
        horizon = self.monitor.start()
        self.t_start = time.monotonic()
        self.event("start")
        self._publish("start", {"horizon": horizon})
        deadline = self.t_start + spec.timeout_s
        last = 0.0
        nem = self.nemesis
        while self.status is None:
            self._drain(0.02 if nem.actions and not nem.done else 0.05)
            if not nem.done:
                nem.step(time.monotonic() - self.t_start)
            if spec.mode == "async" and self.announced < len(self.schedule):
                self._announce_arrivals(time.monotonic() - self.t_start)
            self._evaluate()
            if self.status is not None:
                break
            self._check_procs()
            now = time.monotonic()
            if self.status is None and now > deadline:
                verdict = self.monitor.timeout(spec.timeout_s, nem.done)
                self._conclude(verdict, now)
                stopped = self.supervisor.stopped(verdict.behind)
                if stopped:
                    self.reason += f" (stopped processes: robots {', '.join(map(str, stopped))})"
                self.event(f"timeout: {self.reason}", level="warning", iteration=len(self.monitor.history))
            if spec.progress and now - last > 1.0:
                last = now
                self._progress(f"iteration {len(self.monitor.history)}  robots {len(self.monitor.alive)}/{self.n}")

    def _announce_arrivals(self, t: float) -> None:
        """Async mode: the arrivals due by ``t`` seconds after the start, on ctl/arrivals
        (each robot takes up the stages its view listed, up to the announced count)."""
        now_due = arrivals_.due(self.schedule, self.announced, t)
        for k in range(self.announced, now_due):
            a, first = self.schedule[k], self.arrival_first[k]
            self._publish("arrivals", {"stage": k + 1})
            self.event(f"tasks t{first}..t{first + len(a.tasks) - 1} arrive ({t:.2f} s)")
            self.feed.arrival(None, first, len(a.tasks), time.monotonic() - self.t0)
        self.announced = now_due

    def _stop_and_reap(self) -> None:
        try:
            self.nemesis.heal()       # no robot stays stopped (SIGTERM needs it running)
        except Exception:
            pass
        if self.router is not None:
            try:
                self._publish("stop", {"reason": self.status or "interrupted"})
            except Exception:
                pass
        m = self.monitor
        deadline = time.monotonic() + self.spec.grace_s + 0.02 * self.n
        exited_at = None
        while time.monotonic() < deadline:
            if not self.supervisor.running():
                # final states may still be on their way through the router (each robot
                # re-publishes its final state until ctl/final confirms it)
                if (m.ever_alive - m.killed) <= set(m.final) or self.router is None:
                    break
                exited_at = exited_at or time.monotonic()
                if time.monotonic() - exited_at > 1.0 and not (m.ever_alive - set(self.procs)):
                    break
            if self.router is not None:
                self._drain(0.05)
            else:
                time.sleep(0.05)
        if self.router is not None:
            self._drain(0.0)
            self._endpoints = self.router.robot_endpoints
        self.supervisor.terminate(grace_s=2.0)

    def _close(self) -> None:
        undeclare_all(self._keep)
        if self.router is not None:
            self.router.close()
            self.router = None

    # -- results ------------------------------------------------------------------------
    def results(self, compare: bool = True) -> dict:
        """results.json: the run's fields here, each group from ``orchestrator.results``."""
        spec, w, m, sup = self.spec, self.world, self.monitor, self.supervisor
        paths = final_paths(m.paths, m.latest, self.n)
        converged = self.status == STATUS_CONVERGED
        timed = bool(self.t_end and self.t_start)
        res = {
            "run": self.run_id, "name": spec.name, "status": self.status, "reason": self.reason,
            "algorithm": spec.algorithm, "mode": spec.mode, "seed": spec.seed,
            "variant": w.variant, "n_robots": self.n, "n_tasks": w.n_tasks,
            "complete_graph": bool(w.is_complete_graph),
            **assignment(w, paths),
            "iterations": self.iterations, "converged": converged,
            "max_iterations": spec.max_iterations,
            "recorded_iterations": len(m.history),
            "wall_s": time.monotonic() - self.t0,
            "ready_s": None if self.t_ready is None else self.t_ready - self.t0,
            "converge_s": (self.t_end - self.t_start) if timed else None,
            "wall_per_iteration_s": ((self.t_end - self.t_start) / len(m.history))
                                    if (timed and m.history) else None,
            "window": spec.window,
            "router": self.router.robot_endpoints if self.router else self._endpoints,
            "invalid_states": self.invalid_states,
        }
        res["robots"] = robots = robot_rows(self.n, m.final, m.latest, sup.procs, sup.exit_codes)
        res.update(totals(robots))
        live = m.live()
        res.update(liveness(w, paths, live))
        res["stable_after_convergence"] = stable_after_convergence(converged, paths, m.final, live, self.n)
        res.update(fault_fields(self.nemesis, spec, self.t_start, self.t_end, m.last_change_t, converged))
        res.update(resources(robots))
        res.update(optimal_cost=None, percent_optimality=None, engine=None, matches_engine=None)
        if compare:
            if spec.progress:       # an MT optimum can take its whole limit: say why we wait
                limit = f"up to {spec.optimal_time_limit_s:g} s" if spec.optimal_time_limit_s else "no time limit"
                self.say(f"[run] {self.run_id}: solving the exact optimum for the summary ({limit}, "
                         "[run] optimal_time_limit_s)")
            with wait_bar("optimum", spec.optimal_time_limit_s, quiet=not spec.progress):
                res.update(optimum(w, res, spec.optimal_time_limit_s))
            # the synchronous engine is no reference for asynchronous runs or crashes
            compare = spec.mode != "async" and not self.nemesis.node_faults
        if compare:
            drawn = [{"at": a.at, "tasks": a.tasks.tolist(), **({} if a.capable is None else
                      {"capable": a.capable.astype(int).tolist()})} for a in self.schedule]
            res.update(engine_comparison(self.start_world, spec, res, arrivals=drawn))
        if self.schedule:
            unit = "at" if spec.mode == "async" else "at_iteration"
            res["arrivals"] = [{unit: a.at, "tasks": a.tasks.tolist()} for a in self.schedule]
        res["events"] = self.log
        res["recording"] = str(self.rrd_path) if self.rrd_path else None
        return res

    # -- the run ------------------------------------------------------------------------
    def execute(self) -> dict:
        spec = self.spec
        if spec.mode not in ("sync", "async"):
            raise ValueError(f"mode {spec.mode!r}: expected 'sync' or 'async'")
        try:
            with folder_lock(self.folder):
                self._refuse_an_earlier_run()
                return self._execute_locked()
        except FolderBusy as exc:
            raise UserError(f"{self.folder}: another run (pid {exc.holder}) is using this folder; "
                            "wait for it or choose another --out") from None

    def _refuse_an_earlier_run(self) -> None:
        """A run folder holds one run: writing a second into it would mix their files."""
        earlier = self.folder / "results.json"
        if earlier.exists():
            try:
                run = json.loads(earlier.read_text()).get("run", "?")
            except (OSError, ValueError, AttributeError):
                run = "?"
            raise UserError(f"{self.folder}: holds an earlier run ({run}); choose another --out "
                            "or remove that folder")

    def _execute_locked(self) -> dict:
        spec = self.spec
        self._prepare()
        interrupted = False
        error: BaseException | None = None
        running = self.results(compare=False)
        running["status"] = "running"
        write_json(self.folder / "results.json", running)
        try:
            self._open_session()
            self.event(f"router {' '.join(self.router.robot_endpoints)}, run id {self.run_id}")
            self._spawn()
            if spec.record:
                self._open_recorder()
            self._wait_ready()
            if self.status is None:
                self._watch()
        except (KeyboardInterrupt, Interrupted):
            interrupted = True
            if self.status is None or self.status in (STATUS_CONVERGED, STATUS_TIMEOUT):
                self.status, self.reason = STATUS_INTERRUPTED, "interrupted"
            self.event("interrupted", level="error")
        except Exception as exc:          # a bug or an I/O error: still clean up and report
            error = exc
            self._fail(f"orchestrator error: {type(exc).__name__}: {exc}")
        finally:
            try:
                self._stop_and_reap()
            except (KeyboardInterrupt, Interrupted):     # a second Ctrl-C: no more grace
                interrupted = True
                self.status, self.reason = STATUS_INTERRUPTED, "interrupted"
                self.supervisor.kill_all(signal.SIGKILL)
                self.supervisor.reap()
            finally:
                self._close()
            if spec.progress and getattr(self.out, "isatty", lambda: False)():
                print(file=self.out)
        res = self.results(compare=not interrupted and error is None)
        try:        # a picture of the outcome must never cost the outcome itself
            png = allocation_figure(self.world, res, self.folder)
            res["allocation"] = str(png) if png else None
        except Exception as exc:
            res["allocation_error"] = f"{type(exc).__name__}: {exc}"
        self.feed.close()
        self.history.close()
        write_json(self.folder / "results.json", res)
        if error is not None:
            raise error
        return res
