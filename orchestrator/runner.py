"""The emulator's run logic: world -> robot processes -> convergence -> results.

``Emulation(world, spec).execute()`` does one run:

1. open the Zenoh router (``orchestrator.router``), answer ``ctl/view/<i>`` queries with
   each robot's ``View`` (built by ``swarm.views``, exactly as the engine builds them),
   subscribe to ``robot/*/state`` and to the liveliness tokens ``alive/*``, and declare
   its own token ``alive/orchestrator`` (robots leave when it goes);
2. spawn one ``robot-agent`` process per robot (``subprocess.Popen``, its own session and
   process group, all at once: start-up runs in parallel), or print the command for
   robots started by hand (``spawn``);
3. wait until every robot's token is up (then every subscription is in place), with a
   timeout that names the robots that never came;
4. send ``ctl/start`` with the first *horizon* and watch the states. States of iteration
   t from all robots make iteration t complete; complete iterations are checked in order
   with the engine's rule (``swarm.engine``): converged at t when every robot's
   ``convergence_key`` (the assignment, or more state for CBBA; robots send a 128-bit
   digest of it) equals iteration t-1's and ``world.check_paths`` is empty;
   ``iterations = t - 1``. The cap
   ``max_iterations`` gives a timeout with ``iterations = cap``. The count comes from the
   states, never from when stop arrived. After each complete iteration the horizon moves
   to ``t + window`` (``ctl/horizon``), so robots never run more than ``window``
   iterations past the check nor past the cap, and no round has a central barrier;
5. declare convergence, timeout (``max_iterations`` or ``timeout_s`` of wall time) or
   failure (a robot's process exited or its token vanished: named), send ``ctl/stop``,
   collect final states (counters, peak RSS), and reap every process: SIGTERM to its
   process group, SIGKILL after a grace period;
6. write the run folder: ``results.json`` (always, also for failed or interrupted runs),
   ``scenario.toml`` (resolved, when there is a scenario), ``world.json``, ``logs/``, and
   the recording through ``orchestrator.recording.Recorder``.

Faults (``RunSpec.links``, ``RunSpec.faults``): robots apply the ``[links]`` models to
what they receive; ``orchestrator.nemesis`` plays the ``[[faults]]`` schedule from the
watch loop (signals to robot process groups, ``ctl/links``), and a robot the nemesis
killed is no failure (any other death still is). In sync mode an iteration needs the
states of the live robots only (a restarted robot from the iteration it joined at) and
convergence waits for the end of the schedule. In async mode (``swarm.async_engine``'s
semantics in every robot) there are no common iterations: converged when the schedule
is over and every live robot's newest state, sent at least ``settle_margin`` after the
last fault action and token change, says *settled*, and the live robots' paths are
conflict-free and complete. results.json adds the checker fields ``live_robots``,
``conflict_free``, ``all_tasks_owned_by_live``, ``percent_optimality_live`` (against the
optimum over the live robots), ``time_to_converge_after_last_fault_s``, ``faults`` (what
the nemesis did, when) and per-robot ``messages_lost`` (link drops; ``messages_dropped``
= lost + invalid + stale).

Recording: iteration t of the recording is complete iteration t as observed (t = 1 ...),
so a converged run has ``iterations + 1`` recorded iterations (the last is the confirming
one) and a capped run has ``max_iterations``.
"""

from __future__ import annotations

import json
import math
import os
import queue
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh
from zenoh.handlers import Callback

from swarm import wire
from robot_agent.net import Keys, read_proc_status, undeclare_all
from swarm.convergence import SyncConvergence
from swarm.jsonable import json_default
from swarm.views import params_for, robot_view
from swarm.world import World

from .router import Router, open_router

STATUS_CONVERGED, STATUS_TIMEOUT, STATUS_FAILED, STATUS_INTERRUPTED = (
    "converged", "timeout", "failed", "interrupted")


class Interrupted(Exception):
    """SIGINT/SIGTERM to the orchestrator."""


@dataclass
class RunSpec:
    """Everything a run needs besides the world (the CLI fills it from a scenario)."""

    name: str = "run"
    algorithm: str = "acalm"
    params: dict = field(default_factory=dict)
    mode: str = "sync"
    seed: int = 0
    max_iterations: int = 10_000
    timeout_s: float = 120.0
    ready_timeout_s: float | None = None       # None: 30 s + 0.5 s per robot
    window: int = 5
    spawn: str | list[int] = "all"             # "all", "none" or robot ids
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    out_dir: Path | None = None
    rrd: Path | None = None
    serve: bool = False
    record: bool = True
    scenario_toml: str | None = None
    links_ideal: bool = True
    progress: bool = True
    grace_s: float = 3.0
    robot_nice: int = 0                        # niceness for spawned robots (0: as is)
    links: dict | None = None                  # [links] config (LinkTable.from_config); None: ideal
    faults: list = field(default_factory=list)  # [[faults]] (FaultSpec or dicts)
    period_s: float = 0.05                     # async activation / retransmission period
    settle_activations: int = 3                # async: quiet activations before "settled"
    optimal_time_limit_s: float | None = 60.0  # the summary's MILP optimum (None: no limit)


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


def robot_agent_command() -> list[str]:
    exe = Path(sys.executable).with_name("robot-agent")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "robot_agent"]


def write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=json_default, allow_nan=True) + "\n")
    os.replace(tmp, path)


def _proc_state(pid: int) -> str:
    """The state letter of /proc/<pid>/stat (R, S, T = stopped, Z = zombie...)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return "?"


class Emulation:
    def __init__(self, world: World, spec: RunSpec, out=None):
        self.world = world
        self.spec = spec
        self.out = out or sys.stderr
        self.n = world.n_robots
        stamp = time.strftime("%Y%m%d-%H%M%S")
        safe = "".join(c if c.isalnum() or c in "_.-" else "_" for c in spec.name) or "run"
        self.run_id = f"{safe}-{stamp}-{secrets.token_hex(3)}"
        self.keys = Keys(self.run_id)
        self.folder = Path(spec.out_dir) if spec.out_dir else Path("runs") / f"{safe}-{stamp}"
        self.events_q: queue.SimpleQueue = queue.SimpleQueue()
        self.procs: dict[int, subprocess.Popen] = {}
        self.exit_codes: dict[int, int | None] = {}
        self.alive: set[int] = set()
        self.ever_alive: set[int] = set()
        self.latest: dict[int, wire.Frame] = {}
        self.final: dict[int, wire.Frame] = {}
        self.rounds: dict[int, dict[int, tuple]] = {}
        self.history: list[list[tuple]] = []
        self.rule = SyncConvergence(world.check_paths)
        self._prev_paths = None
        self.log: list[dict] = []
        self.status = None
        self.reason = ""
        self.iterations = 0
        self.paths: list[tuple] = []
        self.invalid_states = 0
        self.recorder = None
        self.router: Router | None = None
        self.t0 = time.monotonic()
        self.t_ready = self.t_start = self.t_end = None
        self.horizon = 0
        self._keep = []
        self.latest_t: dict[int, float] = {}       # when each robot's latest state arrived
        self.killed: set[int] = set()              # robots the nemesis killed (expected deaths)
        self.rejoining: set[int] = set()           # respawned, no state from them yet
        self.joined_at: dict[int, int] = {}        # restarted robot -> first iteration it sent
        self.old_procs: list[tuple[int, subprocess.Popen]] = []
        self.last_change_t: float | None = None
        self.t_liveliness = 0.0                    # last robot token change seen after start
        self.settle_margin = max(0.2, 3.0 * spec.period_s)
        self._last_record = 0.0
        self._record_seq = 0
        from .nemesis import Nemesis
        self.nemesis = Nemesis(self, spec.faults)
        self.faulty = bool(self.nemesis.actions) or spec.links is not None

    # -- output -----------------------------------------------------------------------
    def say(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def event(self, text: str, level: str = "info", iteration: int | None = None) -> None:
        wall = time.monotonic() - self.t0
        self.log.append({"t": round(wall, 4), "level": level, "text": text, "iteration": iteration})
        if self.recorder is not None:
            try:
                self.recorder.log_event(text, level=level, iteration=iteration, wall_time_s=wall)
            except Exception as exc:      # the recording must never break a run
                self.say(f"[run] recording: {exc}")
                self.recorder = None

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
        dyn = {"started": self.t_start is not None, "horizon": self.horizon,
               "dead": sorted(self.killed - self.alive - self.rejoining),
               "link_state": self.nemesis.state}
        query.reply(query.key_expr, (static[:-1] + ", " + json.dumps(dyn)[1:]).encode())

    # -- set-up -----------------------------------------------------------------------
    def _prepare(self) -> None:
        spec = self.spec
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / "logs").mkdir(exist_ok=True)
        self.world.save(self.folder / "world.json")
        if spec.scenario_toml is not None:
            (self.folder / "scenario.toml").write_text(spec.scenario_toml)
        params = params_for(self.world, spec.params)
        self.params = params
        links = spec.links if spec.links is not None else ({} if self.faulty else None)
        self._views = [json.dumps({"run": self.run_id, "algorithm": spec.algorithm, "mode": spec.mode,
                                   "seed": spec.seed, "period_s": spec.period_s,
                                   "settle_activations": spec.settle_activations, "links": links,
                                   "view": robot_view(self.world, i, params).to_dict()},
                                  default=json_default) for i in range(self.n)]

    def _open_recorder(self) -> None:
        """Opened while the robots start (importing rerun costs ~0.6 s); events logged
        before are replayed into it."""
        spec = self.spec
        path = Path(spec.rrd) if spec.rrd else self.folder / "recording.rrd"
        self.rrd_path = path
        try:
            from .recording import Recorder
        except ImportError as exc:
            self.say(f"[run] no recording ({exc})")
            return
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.recorder = Recorder(str(path), self.world, self.run_id, algorithm=spec.algorithm,
                                     serve=spec.serve)
            for e in self.log:
                self.recorder.log_event(e["text"], level=e["level"], wall_time_s=e["t"])
        except Exception as exc:
            self.say(f"[run] recording disabled: {exc}")
            self.recorder = None

    def _open_session(self) -> None:
        self.router = open_router(self.spec.connect, self.spec.listen)
        s = self.router.session
        k = self.keys
        self._keep.append(s.declare_subscriber(f"{k.prefix}/robot/*/state",
                                               Callback(self._on_state, indirect=False)))
        self._keep.append(s.liveliness().declare_subscriber(
            f"{k.prefix}/alive/*", Callback(self._on_alive, indirect=False), history=True))
        self._keep.append(s.declare_queryable(f"{k.prefix}/ctl/view/*",
                                              Callback(self._on_view, indirect=False)))
        self.ctl = {w: s.declare_publisher(k.ctl(w), congestion_control=zenoh.CongestionControl.BLOCK)
                    for w in ("start", "horizon", "stop", "links", "final")}
        self._keep += list(self.ctl.values())
        self._keep.append(s.liveliness().declare_token(k.orchestrator_alive))

    def _spawn(self) -> None:
        spec = self.spec
        ids = list(range(self.n)) if spec.spawn == "all" else ([] if spec.spawn == "none" else list(spec.spawn))
        base = robot_agent_command()
        eps = self.router.robot_endpoints
        env = dict(os.environ)
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = "1"      # 120 processes must not each start a BLAS thread pool
        conn = [a for ep in eps for a in ("--connect", ep)]
        self._spawn_args = (base, conn, env)
        for i in ids:
            self._spawn_one(i)
        by_hand = [i for i in range(self.n) if i not in self.procs]
        if by_hand:
            ep = " ".join(f"--connect {e}" for e in self.router.listen)
            self.say(f"[run] start these robots by hand ({len(by_hand)}):")
            for i in by_hand:
                self.say(f"  robot-agent {ep} --run {self.run_id} --robot {i}")

    def _spawn_one(self, i: int, mode: str = "wb") -> None:
        base, conn, env = self._spawn_args
        cmd = base + conn + ["--run", self.run_id, "--robot", str(i), "--parent-pid", str(os.getpid())]
        logf = open(self.folder / "logs" / f"robot-{i}.log", mode)
        try:
            self.procs[i] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=logf,
                                             stderr=subprocess.STDOUT, start_new_session=True,
                                             env=env, close_fds=True)
        finally:
            logf.close()
        if self.spec.robot_nice:
            try:      # the router lives in this process: it must not starve behind robots
                os.setpriority(os.PRIO_PROCESS, self.procs[i].pid, self.spec.robot_nice)
            except OSError:
                pass

    # -- the nemesis' hands (orchestrator.nemesis) ----------------------------------------
    def kill_robot(self, i: int) -> None:
        """A scheduled crash: SIGKILL, and its death is expected."""
        self.killed.add(i)
        p = self.procs.get(i)
        if p is None:
            self.event(f"robot {i} was not started here: cannot crash it", level="warning")
            return
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass

    def respawn_robot(self, i: int) -> None:
        """A scheduled restart: the same robot id again, fresh state."""
        old = self.procs.get(i)
        if old is None:
            self.event(f"robot {i} was not started here: cannot restart it", level="warning")
            return
        try:
            rc = old.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            rc = None
        self.old_procs.append((i, old))
        self.exit_codes.pop(i, None)
        self.latest.pop(i, None)
        self.latest_t.pop(i, None)
        self.final.pop(i, None)
        self.rejoining.add(i)
        self.joined_at.pop(i, None)
        with open(self.folder / "logs" / f"robot-{i}.log", "ab") as fh:
            fh.write(f"\n--- restarted by the nemesis (previous exit {rc}) ---\n".encode())
        self._spawn_one(i, mode="ab")

    def signal_robot(self, i: int, sig) -> None:
        p = self.procs.get(i)
        if p is not None and p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass

    def publish_links(self, state: dict) -> None:
        self._publish("links", state)
        if self.recorder is not None:
            try:      # the usable links on the 2D view; None once every link is up
                if state["down"]:
                    adj = np.array(self.world.adjacency, dtype=np.int8)
                    for a, b in state["down"]:
                        adj[a, b] = 0
                    self.recorder.log_comm(adj & adj.T, wall_time_s=time.monotonic() - self.t0)
                else:
                    self.recorder.log_comm(None, wall_time_s=time.monotonic() - self.t0)
            except Exception as exc:
                self.say(f"[run] recording: {exc}")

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
            prev = self.latest.get(i)
            if prev is not None and not frame.final and prev.path() != frame.path():
                self.last_change_t = time.monotonic()
            if i in self.rejoining and not frame.final:
                self.rejoining.discard(i)
                self.joined_at[i] = frame.iteration
                self.last_change_t = time.monotonic()
            self.latest[i] = frame
            self.latest_t[i] = time.monotonic()
            if frame.final:
                self.final[i] = frame
                self._publish("final", {"robots": sorted(self.final)})   # robots may now close
            elif frame.iteration >= 1:
                self.rounds.setdefault(frame.iteration, {})[i] = (frame.path(), frame.arrays.get("y"),
                                                                  frame.ckey())
        elif kind == "alive":
            tail = key.rsplit("/", 1)[-1]
            if tail == "orchestrator":
                return
            if self.t_start is not None:
                self.t_liveliness = time.monotonic()
            i = self._robot_of(key, -1)
            if i is None:
                return
            if payload:
                if i not in self.ever_alive and self.t_ready is None:
                    self.event(f"robot {i} ready")
                elif i in self.killed and i not in self.alive:
                    self.event(f"robot {i} back (liveliness token)")
                    self.killed.discard(i)
                self.alive.add(i)
                self.ever_alive.add(i)
            else:
                was = i in self.alive
                self.alive.discard(i)
                if i in self.killed:
                    if was:
                        self.event(f"robot {i} crashed (scheduled): liveliness token gone")
                elif self.status is None and self.t_ready is not None:
                    self._fail(f"robot {i} lost: its liveliness token vanished")

    def _fail(self, reason: str) -> None:
        if self.status is None:
            self.status, self.reason = STATUS_FAILED, reason
            self.event(reason, level="error")

    def _check_procs(self) -> None:
        for i, p in self.procs.items():
            if i in self.exit_codes:
                continue
            rc = p.poll()
            if rc is not None:
                self.exit_codes[i] = rc
                if self.status is None and i not in self.killed:
                    how = f"killed by signal {-rc}" if rc < 0 else f"exited with status {rc}"
                    self._fail(f"robot {i} (pid {p.pid}) {how}")

    # -- phases -------------------------------------------------------------------------
    def _wait_ready(self) -> None:
        spec = self.spec
        limit = spec.ready_timeout_s if spec.ready_timeout_s is not None else 30.0 + 0.5 * self.n
        deadline = time.monotonic() + limit
        last = 0.0
        while len(self.alive) < self.n:
            self._drain(0.05)
            self._check_procs()
            if self.status is not None:
                return
            now = time.monotonic()
            if now > deadline:
                missing = sorted(set(range(self.n)) - self.alive)
                shown = ", ".join(map(str, missing[:20])) + (" ..." if len(missing) > 20 else "")
                self._fail(f"robots never came up within {limit:.0f} s: {shown}")
                return
            if spec.progress and now - last > 1.0:
                last = now
                self._progress(f"ready {len(self.alive)}/{self.n}")
        self.t_ready = time.monotonic()
        self.event(f"all {self.n} robots ready in {self.t_ready - self.t0:.2f} s")

    def _progress(self, text: str) -> None:
        wall = time.monotonic() - self.t0
        line = f"[run] {self.run_id}: {text}  ({wall:.1f} s)"
        if getattr(self.out, "isatty", lambda: False)():
            print("\r" + line + "\x1b[K", end="", file=self.out, flush=True)
        else:
            print(line, file=self.out, flush=True)

    def _publish(self, what: str, body: dict) -> None:
        self.ctl[what].put(json.dumps(body).encode())

    def _required(self, t: int) -> list[int]:
        """The robots whose state iteration t needs: all, less crashed ones and restarted
        ones that joined later (or not yet)."""
        if not self.killed and not self.joined_at and not self.rejoining:
            return list(range(self.n))
        return [i for i in range(self.n) if i in self.alive and i not in self.rejoining
                and self.joined_at.get(i, 0) <= t]

    def _evaluate(self) -> None:
        """Check complete iterations in order (the engine's rule)."""
        if self.spec.mode == "async":
            self._evaluate_async()
            return
        cap = self.spec.max_iterations
        while self.status is None:
            t = len(self.history) + 1
            got = self.rounds.get(t)
            if got is None:
                return
            req = self._required(t)
            if len(req) == self.n:
                if len(got) < self.n:
                    return
            elif not req or any(i not in got for i in req):
                return
            paths = [got[i][0] if i in req else () for i in range(self.n)]
            # What the engine compares: Algorithm.convergence_key (digests of it).
            key = [(got[i][2] if got[i][2] is not None else got[i][0]) if i in req else None
                   for i in range(self.n)]
            del self.rounds[t]
            self.history.append(paths)
            self.paths = paths
            if self._prev_paths != paths:
                self.last_change_t = time.monotonic()
            self._prev_paths = paths
            quiet = self.nemesis.done and not self.rejoining
            if self.rule.confirms(key, paths, ready=quiet):
                self.status, self.iterations = STATUS_CONVERGED, SyncConvergence.iterations(t)
                self.t_end = time.monotonic()
                self._record_iteration(t, paths, got)
                self.event(f"converged: {t - 1} iterations (confirmed at iteration {t})", iteration=t)
                return
            if t >= cap:
                self.status, self.iterations = STATUS_TIMEOUT, cap
                self.reason = f"max_iterations ({cap}) reached"
                self.t_end = time.monotonic()
                self._record_iteration(t, paths, got)
                self.event(f"timeout: {self.reason}", level="warning", iteration=t)
                return
            h = min(t + self.spec.window, cap)
            if h > self.horizon:        # first let the robots go on, then record
                self.horizon = h
                self._publish("horizon", {"horizon": h})
            self._record_iteration(t, paths, got)

    def _evaluate_async(self) -> None:
        """Asynchronous mode: converged when the schedule is over and every live robot's
        newest state (sent after the last fault action) says it settled, and the union of
        their paths is conflict-free and complete. Robots keep bidding meanwhile."""
        now = time.monotonic()
        live = sorted(self.alive)
        paths = [self.latest[i].path() if (i in live and i in self.latest) else () for i in range(self.n)]
        self.paths = paths
        if now - self._last_record >= 0.25:
            self._last_record = now
            self._record_seq += 1
            got = {i: (paths[i], self.latest[i].arrays.get("y") if i in self.latest else None, None)
                   for i in range(self.n)}
            self.history.append(paths)
            self._record_iteration(self._record_seq, paths, got)
        if self.status is not None or not self.nemesis.done or self.rejoining or not live:
            return
        # States must postdate the last fault action and the last liveliness change by a
        # margin: robots learn of both (ctl/links, tokens) a little after the orchestrator.
        t_last = max(self.t_start + self.nemesis.last_at, self.t_liveliness) + self.settle_margin
        for i in live:
            f = self.latest.get(i)
            if f is None or not f.settled or f.final or self.latest_t[i] <= t_last:
                return
        if self.world.check_paths(paths):
            return
        self.status = STATUS_CONVERGED
        self.iterations = max(self.latest[i].iteration for i in live)
        self.t_end = now
        self.event(f"converged: every live robot ({len(live)}) settled, the assignment is "
                   f"conflict-free and complete ({now - self.t_start:.2f} s after start)")

    def _record_iteration(self, t: int, paths, got) -> None:
        if self.recorder is None:
            return
        wb = np.full(self.world.n_tasks, np.nan)
        for i, p in enumerate(paths):
            y = got[i][1] if i in got else None      # a crashed robot sent no state
            if y is not None and len(y) == self.world.n_tasks:
                for j in p:
                    wb[j] = y[j]
        names = ("messages_sent", "messages_received", "messages_dropped", "messages_lost")
        counters = {}
        for i, f in self.latest.items():
            c = f.counters()
            counters[i] = {k: c.get(k, 0) for k in names}
        try:
            self.recorder.log_iteration(t, time.monotonic() - self.t0, paths, winning_bids=wb,
                                        counters=counters)
        except Exception as exc:
            self.say(f"[run] recording: {exc}")
            self.recorder = None

    def _watch(self) -> None:
        spec = self.spec
        self.horizon = min(spec.window, spec.max_iterations)
        self.t_start = time.monotonic()
        self.event("start")
        self._publish("start", {"horizon": self.horizon})
        deadline = self.t_start + spec.timeout_s
        last = 0.0
        nem = self.nemesis
        while self.status is None:
            self._drain(0.02 if nem.actions and not nem.done else 0.05)
            if not nem.done:
                nem.step(time.monotonic() - self.t_start)
            self._evaluate()
            if self.status is not None:
                break
            self._check_procs()
            now = time.monotonic()
            if self.status is None and now > deadline:
                self.status = STATUS_TIMEOUT
                self.iterations = len(self.history)
                t = len(self.history) + 1
                behind = sorted(set(range(self.n)) - set(self.rounds.get(t, {})))
                self.reason = (f"timeout_s ({spec.timeout_s:g} s) reached; iteration {t} never "
                               f"completed: no state from robots {', '.join(map(str, behind[:20]))}"
                               + (" ..." if len(behind) > 20 else ""))
                if spec.mode == "async":
                    live = sorted(self.alive)
                    behind = [i for i in live if not (i in self.latest and self.latest[i].settled)]
                    self.iterations = max((self.latest[i].iteration for i in live if i in self.latest), default=0)
                    problems = self.world.check_paths(self.paths) if self.paths else ["no states"]
                    self.reason = (f"timeout_s ({spec.timeout_s:g} s) reached; "
                                   + (f"not settled: robots {', '.join(map(str, behind[:20]))}" if behind
                                      else "every live robot settled")
                                   + (f"; assignment: {problems[0]}" if problems else "")
                                   + ("" if self.nemesis.done else "; fault schedule not over"))
                stopped = [i for i in behind if i in self.procs and _proc_state(self.procs[i].pid) == "T"]
                if stopped:
                    self.reason += f" (stopped processes: robots {', '.join(map(str, stopped))})"
                self.t_end = now
                self.event(f"timeout: {self.reason}", level="warning", iteration=len(self.history))
            if spec.progress and now - last > 1.0:
                last = now
                self._progress(f"iteration {len(self.history)}  robots {len(self.alive)}/{self.n}")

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
        grace = self.spec.grace_s + 0.02 * self.n
        deadline = time.monotonic() + grace
        exited_at = None
        while time.monotonic() < deadline:
            running = [i for i, p in self.procs.items() if p.poll() is None]
            if not running:
                # final states may still be on their way through the router (each robot
                # re-publishes its final state until ctl/final confirms it)
                if (self.ever_alive - self.killed) <= set(self.final) or self.router is None:
                    break
                exited_at = exited_at or time.monotonic()
                if time.monotonic() - exited_at > 1.0 and not (self.ever_alive - set(self.procs)):
                    break
            if self.router is not None:
                self._drain(0.05)
            else:
                time.sleep(0.05)
        if self.router is not None:
            self._drain(0.0)
            self._endpoints = self.router.robot_endpoints
        self._kill_all(signal.SIGTERM)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and any(p.poll() is None for p in self.procs.values()):
            time.sleep(0.05)
        self._kill_all(signal.SIGKILL)
        for i, p in self.procs.items():
            try:
                rc = p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                rc = None
            self.exit_codes.setdefault(i, rc)
        for _, p in self.old_procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass

    def _kill_all(self, sig) -> None:
        for p in list(self.procs.values()) + [p for _, p in self.old_procs]:
            if p.returncode is not None:
                continue
            try:      # the whole group: the robot and anything it may have started
                os.killpg(p.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass

    def _close(self) -> None:
        undeclare_all(self._keep)
        if self.router is not None:
            self.router.close()
            self.router = None

    # -- results ------------------------------------------------------------------------
    def results(self, compare: bool = True) -> dict:
        from swarm import percent_optimality
        spec, w = self.spec, self.world
        paths = [list(p) for p in self.paths] if self.paths else []
        if not paths and self.latest:
            paths = [list(self.latest[i].path()) if i in self.latest else [] for i in range(self.n)]
        feasible = len(paths) == self.n and not w.check_paths(paths)
        cost = w.team_cost(paths) if len(paths) == self.n else float("nan")
        res = {
            "run": self.run_id, "name": spec.name, "status": self.status, "reason": self.reason,
            "algorithm": spec.algorithm, "mode": spec.mode, "seed": spec.seed,
            "variant": w.variant, "n_robots": self.n, "n_tasks": w.n_tasks,
            "complete_graph": bool(w.is_complete_graph),
            "paths": paths, "cost": cost, "feasible": feasible,
            "iterations": self.iterations, "converged": self.status == STATUS_CONVERGED,
            "max_iterations": spec.max_iterations,
            "recorded_iterations": len(self.history),
            "wall_s": time.monotonic() - self.t0,
            "ready_s": None if self.t_ready is None else self.t_ready - self.t0,
            "converge_s": (self.t_end - self.t_start) if (self.t_end and self.t_start) else None,
            "wall_per_iteration_s": ((self.t_end - self.t_start) / len(self.history))
                                    if (self.t_end and self.t_start and self.history) else None,
            "window": spec.window,
            "router": self.router.robot_endpoints if self.router else getattr(self, "_endpoints", None),
            "invalid_states": self.invalid_states,
        }
        robots = []
        for i in range(self.n):
            f = self.final.get(i) or self.latest.get(i)
            c = f.counters() if f is not None else {}
            p = self.procs.get(i)
            robots.append({
                "id": i, "pid": c.get("pid") or (p.pid if p else None),
                "messages_sent": c.get("messages_sent", 0),
                "messages_received": c.get("messages_received", 0),
                "messages_dropped": c.get("messages_dropped", 0),
                "messages_invalid": c.get("messages_invalid", 0),
                "messages_stale": c.get("messages_stale", 0),
                "messages_lost": c.get("messages_lost", 0),
                "messages_link_in": c.get("messages_link_in", 0),
                "messages_resent": c.get("messages_resent", 0),
                "activations": c.get("activations", 0),
                "peak_rss_kb": c.get("vmhwm_kb") or None,
                "cpu_ready_s": c.get("cpu_ready_ms", 0) / 1000.0, "cpu_s": c.get("cpu_ms", 0) / 1000.0,
                "final_state": i in self.final,
                "last_iteration": f.iteration if f is not None else None,
                "spawned": p is not None, "exit_code": self.exit_codes.get(i),
            })
        res["robots"] = robots
        for k in ("messages_sent", "messages_received", "messages_dropped", "messages_lost",
                  "messages_link_in", "messages_resent"):
            res[f"total_{k}"] = sum(r.get(k) or 0 for r in robots)
        live = [i for i in range(self.n) if i not in self.killed]
        res["live_robots"] = live
        res["crashed_robots"] = sorted(set(range(self.n)) - set(live))
        if len(paths) == self.n:
            owned = [j for i in live for j in paths[i]]
            res["conflict_free"] = (len(owned) == len(set(owned))
                                    and not [p for p in w.check_paths(paths, complete=False)])
            res["all_tasks_owned_by_live"] = set(owned) == set(range(w.n_tasks)) and all(
                not paths[i] for i in range(self.n) if i not in live)
        else:
            res["conflict_free"] = res["all_tasks_owned_by_live"] = False
        # An outside check of the robots' own convergence detection: the paths they held
        # when they exited (final states) equal the declared ones.
        res["stable_after_convergence"] = (
            all(list(self.final[i].path()) == paths[i] for i in live if i in self.final)
            if self.status == STATUS_CONVERGED and len(paths) == self.n else None)
        nem = self.nemesis
        res["faults"] = nem.log
        res["scheduled_faults"] = [{"at": f.at, "what": f.what, "targets": f.targets,
                                    "duration": f.duration, "link": dict(f.link) or None}
                                   for f in nem.faults]
        res["links"] = spec.links
        res["period_s"] = spec.period_s
        t_fault = (self.t_start + nem.last_at) if (self.t_start and nem.actions) else self.t_start
        res["last_fault_s"] = nem.last_at if nem.actions else None
        res["time_to_converge_after_last_fault_s"] = (
            max(0.0, self.t_end - t_fault) if (self.status == STATUS_CONVERGED and t_fault) else None)
        res["last_change_after_last_fault_s"] = (
            max(0.0, self.last_change_t - t_fault) if (self.last_change_t and t_fault) else None)
        res["robot_cpu_ready_s_mean"] = sum(r["cpu_ready_s"] for r in robots) / max(1, len(robots))
        rss = [r["peak_rss_kb"] for r in robots if r["peak_rss_kb"]]
        res["robot_peak_rss_kb"] = {"max": max(rss), "mean": sum(rss) / len(rss)} if rss else None
        tm = os.times()
        res["orchestrator"] = {"pid": os.getpid(), **read_proc_status()}
        res["cpu_s"] = {"orchestrator_user": tm.user, "orchestrator_system": tm.system,
                        "robots_user": tm.children_user, "robots_system": tm.children_system}
        res["optimal_cost"] = None
        res["percent_optimality"] = None
        res["engine"] = None
        res["matches_engine"] = None
        if compare:
            try:
                from swarm import optimal
                t_opt = time.monotonic()
                limit = {} if spec.optimal_time_limit_s is None else {"time_limit": spec.optimal_time_limit_s}
                opt = optimal(w, **limit)
                res["optimal_s"] = time.monotonic() - t_opt
                res["optimal_cost"] = opt.cost
                res["optimal_status"] = opt.status
                # percent optimality only against a proven optimum; else a certified lower
                # bound on it from the MILP's bound (optimal_cost is then the best incumbent)
                lb = opt.cost if opt.status == "optimal" else opt.extra.get("lower_bound")
                res["optimal_lower_bound"] = lb
                if feasible and opt.status == "optimal":
                    res["percent_optimality"] = percent_optimality(cost, opt.cost)
                res["percent_of_bound"] = (percent_optimality(cost, lb)
                                           if feasible and lb is not None and lb > 0 else None)
                live = res["live_robots"]
                if len(live) == self.n or not live:
                    res["optimal_cost_live"] = opt.cost
                else:      # the optimum over the survivors
                    sub = World(robots=w.robots[live], tasks=w.tasks, variant=w.variant,
                                max_tasks=w.max_tasks, comm=None)
                    res["optimal_cost_live"] = optimal(sub, **limit).cost
                res["percent_optimality_live"] = (
                    percent_optimality(cost, res["optimal_cost_live"])
                    if res["all_tasks_owned_by_live"] and res["conflict_free"] else None)
            except Exception as exc:
                res["optimal_error"] = str(exc)
            if spec.mode == "async" or nem.node_faults:
                compare = False      # the synchronous engine is no reference for these
                res["matches_engine"] = None
        if compare:
            try:
                from swarm.engine import run_sync
                eng = run_sync(w, spec.algorithm, max_iterations=spec.max_iterations, params=spec.params)
                res["engine"] = {"paths": [list(p) for p in eng.paths], "iterations": eng.iterations,
                                 "converged": eng.converged, "cost": eng.cost, "wall_s": eng.wall_s}
                res["matches_engine"] = (res["engine"]["paths"] == paths
                                         and eng.iterations == self.iterations
                                         and eng.converged == res["converged"])
            except Exception as exc:
                res["engine_error"] = str(exc)
        res["events"] = self.log
        res["recording"] = str(self.rrd_path) if getattr(self, "rrd_path", None) else None
        return res

    # -- the run ------------------------------------------------------------------------
    def execute(self) -> dict:
        spec = self.spec
        if spec.mode not in ("sync", "async"):
            raise ValueError(f"mode {spec.mode!r}: expected 'sync' or 'async'")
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
                self._kill_all(signal.SIGKILL)
                for p in self.procs.values():
                    try:
                        p.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        pass
            finally:
                self._close()
            if spec.progress and getattr(self.out, "isatty", lambda: False)():
                print(file=self.out)
        res = self.results(compare=not interrupted and error is None)
        if self.recorder is not None:
            try:
                self.recorder.close()
            except Exception as exc:
                self.say(f"[run] recording: {exc}")
        write_json(self.folder / "results.json", res)
        if error is not None:
            raise error
        return res


def summary(res: dict) -> str:
    lines = []
    eng = res.get("engine") or {}
    fmt = lambda v, f="{:.3f}": "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f.format(v)
    lines.append(f"run {res['run']}: {res['status'].upper()}"
                 + (f" ({res['reason']})" if res.get("reason") else ""))
    lines.append(f"  {res['algorithm']}, {res['n_robots']} robot processes, {res['n_tasks']} tasks, "
                 f"{'complete' if res['complete_graph'] else 'non-complete'} graph, mode {res['mode']}")
    rows = [("iterations", str(res["iterations"]), str(eng.get("iterations", "-"))),
            ("cost", fmt(res["cost"]), fmt(eng.get("cost"))),
            ("optimal cost", fmt(res["optimal_cost"]), ""),
            ("% optimal", fmt(res["percent_optimality"], "{:.2f}"), ""),
            *([("% of bound", fmt(res.get("percent_of_bound"), "{:.2f}"),
                f"({res['optimal_status']})")] if res.get("optimal_status") not in (None, "optimal") else []),
            ("ready (s)", fmt(res["ready_s"], "{:.2f}"), ""),
            ("converge (s)", fmt(res["converge_s"], "{:.2f}"), fmt(eng.get("wall_s"), "{:.3f}")),
            ("wall (s)", fmt(res["wall_s"], "{:.2f}"), "")]
    lines.append(f"  {'':<14} {'emulator':>12} {'in-process':>12}")
    lines += [f"  {a:<14} {b:>12} {c:>12}" for a, b, c in rows]
    lines.append(f"  matches in-process engine: {res['matches_engine']}")
    robots = res["robots"]
    tot = lambda k: sum(r[k] or 0 for r in robots)
    rss = res.get("robot_peak_rss_kb")
    lines.append(f"  messages: sent {tot('messages_sent')}, received {tot('messages_received')}, "
                 f"dropped {tot('messages_dropped')} (invalid {tot('messages_invalid')})"
                 + (f"; robot peak RSS max {rss['max'] / 1024:.1f} MB, mean {rss['mean'] / 1024:.1f} MB" if rss else ""))
    if len(robots) <= 20:
        lines.append(f"  {'robot':>5} {'pid':>8} {'sent':>6} {'recv':>7} {'drop':>5} {'RSS MB':>7}  path")
        for r, p in zip(robots, res["paths"] or [[]] * len(robots)):
            rs = f"{r['peak_rss_kb'] / 1024:.1f}" if r["peak_rss_kb"] else "-"
            lines.append(f"  {r['id']:>5} {r['pid'] or '-':>8} {r['messages_sent']:>6} "
                         f"{r['messages_received']:>7} {r['messages_dropped']:>5} {rs:>7}  "
                         f"{' -> '.join(f't{j}' for j in p) or '(idle)'}")
    return "\n".join(lines)
