"""Rerun recordings of an emulator run, written from what the orchestrator observes.

One ``Recorder`` per run writes one ``.rrd`` file (application id ``swarm-emulator``,
a fresh recording id per run, the run name as the recording name). Entity paths:

  world/robots                 Points2D, static: robot start positions, labels r0, r1, ...
                               (robots that differ: "r0 A v0.5", type letter and speed,
                               the marker's size growing with the speed)
  world/tasks                  Points2D, static: task positions, labels t0, t1, ...
                               (with task types: "t0 b"); with arrivals, the tasks known
                               at the start
  world/arrivals/<j>           Points2D at the arrival's iteration: tasks j, j+1, ... that
                               arrived then (orange), with an event "tasks ... arrive"
  world/comm                   LineStrips2D, static: the communication graph's edges
  world/links_up               LineStrips2D (optional, ``log_comm``): links usable now,
                               e.g. during a partition; cleared when healed
  world/allocation             Arrows2D per iteration: the allocation graph (robot -> first
                               task, task -> next task), coloured per robot, labelled
                               "r0->t3", "t3->t5", ...
  bids/task/<j>                Scalars per iteration: the winning bid y_j on task j
  counters/robot/<i>/<name>    Scalars: per-robot counters (messages_sent, ...)
  counters/total/<name>        Scalars: the same counters summed over the robots
  stats/team_cost              Scalars: team cost of the allocation (eq. 3.29)
  stats/assigned_tasks         Scalars: how many tasks the allocation covers
  events                       TextLog: ready, start, converged, timeout, faults, ...

Timelines: ``iteration`` (sequence) and ``wall_time`` (duration, seconds since the
start signal). A default blueprint opens on the world (2D), the bids, the counters and
cost (time series) and the event log.

``rerun`` is imported here only (about 0.6 s), never by ``swarm`` or the robots.
"""

from __future__ import annotations

import colorsys
import math
import socket
import sys
import threading
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from swarm.world import World

APPLICATION_ID = "swarm-emulator"
#: how often a recording that only goes to a file is flushed (Rerun's default: 0.2 s)
FILE_FLUSH_TICK_S = 1.0
LEVELS = {"TRACE": "TRACE", "DEBUG": "DEBUG", "INFO": "INFO", "WARN": "WARN", "WARNING": "WARN",
          "ERROR": "ERROR", "CRITICAL": "CRITICAL"}


def _type_labels(world) -> tuple[list[str], list[str], np.ndarray]:
    """Labels of robots and tasks, with their types and speeds when robots differ, and
    each robot's marker scale (1 for identical robots)."""
    letters = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"
    rtype, ttype = world.meta.get("robot_type"), world.meta.get("task_type")
    robots = [f"r{i}" for i in range(world.n_robots)]
    tasks = [f"t{j}" for j in range(world.n_tasks)]
    scale = np.ones(world.n_robots)
    if world.is_heterogeneous:
        speed = world.speed
        robots = [f"r{i}" + (f" {letters[rtype[i] % 26]}" if rtype else "") + f" v{speed[i]:g}"
                  for i in range(world.n_robots)]
        scale = np.clip(np.sqrt(speed / float(np.median(speed))), 0.5, 2.0)
    if ttype:
        tasks = [f"t{j} {chr(ord('a') + ttype[j] % 26)}" if j < len(ttype) else f"t{j}"
                 for j in range(world.n_tasks)]
    return robots, tasks, scale


def robot_colors(n: int) -> np.ndarray:
    """n well-separated RGB colours (golden-ratio hues), uint8 (n, 3)."""
    out = np.empty((n, 3), dtype=np.uint8)
    for i in range(n):
        h = (i * 0.618033988749895) % 1.0
        r, g, b = colorsys.hsv_to_rgb(h, 0.75, 0.95)
        out[i] = (int(r * 255), int(g * 255), int(b * 255))
    return out


def _free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def shows_comm_graph(world: "World") -> bool:
    """Rerun's graph view reads well for sparse graphs; a complete graph is a hairball."""
    return not world.is_complete_graph and world.n_robots <= 200


def default_blueprint(world: "World | None" = None):
    """The layout a recording opens on: the world (2D) on the left; winning bids, message
    counters / team cost (tabs) and the event log on the right. With ``world`` the 2D
    view opens framed on its robots and tasks."""
    import rerun.blueprint as rrb

    bounds = None
    if world is not None:
        pts = np.vstack([world.robots, world.tasks])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.05 * float(max((hi - lo).max(), 1.0))
        bounds = rrb.VisualBounds2D(x_range=[float(lo[0] - pad), float(hi[0] + pad)],
                                    y_range=[float(lo[1] - pad), float(hi[1] + pad)])
    world_view = rrb.Spatial2DView(name="World", origin="world", visual_bounds=bounds)
    if world is not None and shows_comm_graph(world):      # the links as a graph, beside the map
        world_view = rrb.Tabs(world_view, rrb.GraphView(name="Comm graph", origin="comm_graph"))
    return rrb.Blueprint(
        rrb.Horizontal(
            world_view,
            rrb.Vertical(
                rrb.TimeSeriesView(name="Winning bids", origin="bids"),
                rrb.Tabs(
                    rrb.TimeSeriesView(name="Messages (total)", origin="counters/total"),
                    rrb.TimeSeriesView(name="Messages per robot", origin="counters/robot"),
                    rrb.TimeSeriesView(name="Team cost", origin="stats"),
                ),
                rrb.TextLogView(name="Events", origin="events"),
                row_shares=[3, 3, 2],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _locked(method):
    """Serialise a Recorder method (the runner may log from several threads)."""
    import functools

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)
    return wrapper


class Recorder:
    """Writes one run's recording; see the module docstring for what goes where.

    ``serve=True`` also hosts the recording on a local gRPC server and a web viewer
    connected to it (``self.url``, printed to stderr), for users without a display;
    the file is written all the same (the stream has two sinks). ``spawn_viewer=True``
    starts the native viewer and streams to it as well. Neither ever blocks; if one of
    them fails the file is still written and the failure is kept in ``self.warnings``.
    """

    def __init__(self, path: str | Path, world: "World", run_name: str, *, algorithm: str = "",
                 serve: bool = False, spawn_viewer: bool = False, web_port: int | None = None,
                 grpc_port: int | None = None, bind_ip: str = "127.0.0.1",
                 open_browser: bool = False, known_tasks: int | None = None):
        import rerun as rr

        self.known_tasks = world.n_tasks if known_tasks is None else int(known_tasks)

        self._rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.world = world
        self.run_name = run_name
        self.algorithm = algorithm
        self.url: str | None = None
        self.grpc_url: str | None = None
        self.warnings: list[str] = []
        self._closed = False
        self._colors = robot_colors(world.n_robots)
        self._counter_names: set[str] = set()
        self._iteration: int | None = None
        self._wall: float | None = None
        self._lock = threading.RLock()

        # Rerun's batcher flushes every 200 ms by default: at 120 robots, with an iteration
        # every ~0.3 s, that is one chunk per counter series per iteration (about 40 000
        # chunks, 54 MB and the writer's CPU for a 25 s run). A file alone is written in
        # chunks of FILE_FLUSH_TICK_S (a third of the size), read back up to the last of them
        # after a kill; a viewer watching live keeps the default latency.
        batcher = None
        if not (serve or spawn_viewer):
            batcher = rr.ChunkBatcherConfig.DEFAULT()
            batcher.flush_tick = FILE_FLUSH_TICK_S
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()),
                                      batcher_config=batcher)
        sinks: list[Any] = [rr.FileSink(str(self.path))]
        grpc_sink = None
        if serve:
            try:
                port = grpc_port if grpc_port is not None else _free_port()
                grpc_sink = rr.GrpcServerSink(bind_ip=bind_ip, port=port)
                sinks.append(grpc_sink)
            except Exception as exc:  # never let the viewer stop the run
                self.warnings.append(f"cannot serve the recording over gRPC: {exc}")
                grpc_sink = None
        if spawn_viewer:
            viewer = self._spawn_viewer()
            if viewer is not None:
                sinks.append(rr.GrpcSink(viewer))
        blueprint = default_blueprint(world)
        # The default blueprint travels with every sink (the file included); a viewer
        # uses it unless the user has already arranged this application's views.
        self.rec.set_sinks(*sinks, default_blueprint=blueprint)
        if grpc_sink is not None:
            self.grpc_url = grpc_sink.uri
            try:
                wport = web_port if web_port is not None else _free_port()
                rr.serve_web_viewer(web_port=wport, open_browser=open_browser, connect_to=self.grpc_url)
                host = "localhost" if bind_ip in ("127.0.0.1", "0.0.0.0") else bind_ip
                from urllib.parse import quote
                self.url = f"http://{host}:{wport}/?url={quote(self.grpc_url, safe='')}"
            except Exception as exc:
                self.warnings.append(f"cannot serve the web viewer: {exc}")
                self.url = None
            print(f"rerun: web viewer at {self.url or '(none)'}; native viewer: rerun {self.grpc_url}",
                  file=sys.stderr, flush=True)
        for w in self.warnings:
            print(f"rerun: warning: {w}", file=sys.stderr, flush=True)

        name = f"{run_name} ({algorithm})" if algorithm else run_name
        self.rec.send_recording_name(name)
        self._log_static()

    def _spawn_viewer(self) -> str | None:
        """Start the native viewer; its gRPC URL, or None (with a warning) where it cannot
        run, e.g. on a headless machine: a sink whose viewer is gone would stall flushes."""
        import os

        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            self.warnings.append("no display (DISPLAY/WAYLAND_DISPLAY unset): not spawning the "
                                 "native viewer; use serve=True for a web viewer")
            return None
        try:
            port = _free_port()
            self._rr.spawn(port=port, connect=False, hide_welcome_screen=True)
            with socket.create_connection(("127.0.0.1", port), timeout=2.0):
                pass
            return f"rerun+http://127.0.0.1:{port}/proxy"
        except Exception as exc:  # never let the viewer stop the run
            self.warnings.append(f"cannot spawn the Rerun viewer: {exc}")
            return None

    # -- static world ----------------------------------------------------------------
    def _log_static(self) -> None:
        rr, rec, w = self._rr, self.rec, self.world
        span = float(max(np.ptp(np.vstack([w.robots, w.tasks]), axis=0).max(), 1.0))
        self._radius = span / 120.0
        robot_labels, task_labels, radii = _type_labels(w)
        rec.log("world/robots", rr.Points2D(w.robots, labels=robot_labels,
                                            colors=self._colors, radii=2.0 * self._radius * radii,
                                            show_labels=w.n_robots <= 40), static=True)
        known = self.known_tasks
        rec.log("world/tasks", rr.Points2D(w.tasks[:known], labels=task_labels[:known],
                                           colors=[[200, 200, 200]], radii=1.5 * self._radius,
                                           show_labels=w.n_tasks <= 60), static=True)
        adj = w.adjacency
        iu, ku = np.nonzero(np.triu(adj, 1))
        strips = np.stack([w.robots[iu], w.robots[ku]], axis=1) if len(iu) else np.zeros((0, 2, 2))
        rec.log("world/comm", rr.LineStrips2D(strips, colors=[[110, 110, 130, 90]],
                                              radii=0.25 * self._radius), static=True)
        if shows_comm_graph(w):
            ids = [f"r{i}" for i in range(w.n_robots)]
            rec.log("comm_graph", rr.GraphNodes(ids, positions=w.robots * np.array([1.0, -1.0]), labels=ids,
                                                colors=self._colors), static=True)
            rec.log("comm_graph", rr.GraphEdges([(ids[a], ids[b]) for a, b in zip(iu, ku)],
                                                graph_type="undirected"), static=True)
        desc = (f"{self.run_name}: {w.n_robots} robots, {w.n_tasks} tasks, variant {w.variant}, "
                f"L_t {w.max_tasks}, {'complete' if w.is_complete_graph else 'partial'} comm graph "
                f"({len(iu)} edges)" + (f", algorithm {self.algorithm}" if self.algorithm else ""))
        rec.log("world/description", rr.TextDocument(desc), static=True)
        for name in ("team_cost", "assigned_tasks"):
            rec.log(f"stats/{name}", rr.SeriesLines(names=name), static=True)
        for j in range(w.n_tasks):   # legend names
            rec.log(f"bids/task/{j}", rr.SeriesLines(names=f"t{j}"), static=True)

    # -- per iteration -----------------------------------------------------------------
    def _set_time(self, iteration: int | None, wall_time_s: float | None) -> None:
        # Rerun's time cursor is per thread; keep ours on the recorder so that a call from
        # another thread (a Zenoh callback) carries the same "last times".
        if iteration is not None:
            self._iteration = int(iteration)
        if wall_time_s is not None:
            self._wall = float(wall_time_s)
        if self._iteration is not None:
            self.rec.set_time("iteration", sequence=self._iteration)
        if self._wall is not None:
            self.rec.set_time("wall_time", duration=self._wall)

    @_locked
    def log_arrival(self, iteration: int, first: int, count: int, *, wall_time_s: float | None = None) -> None:
        """Tasks ``first`` .. ``first + count - 1`` arrived at ``iteration``."""
        rr = self._rr
        self._set_time(iteration, wall_time_s)
        _, labels, _ = _type_labels(self.world)
        self.rec.log(f"world/arrivals/{first}", rr.Points2D(
            self.world.tasks[first:first + count], labels=labels[first:first + count],
            colors=[[255, 150, 30]], radii=1.8 * self._radius, show_labels=self.world.n_tasks <= 60))

    @_locked
    def log_iteration(self, iteration: int, wall_time_s: float, paths, winning_bids=None,
                      counters: dict | None = None) -> None:
        """One observed iteration.

        ``paths``: one tuple of task ids per robot (execution order). ``winning_bids``:
        the winning bid per task, shape (N_t,); a (N_r, N_t) array (each robot's view) is
        reduced to the best bid any robot holds; non-finite entries are not logged.
        ``counters``: {robot id: {"messages_sent": n, "messages_received": n, ...}}.
        """
        if self._closed:
            return
        rr, rec, w = self._rr, self.rec, self.world
        self._set_time(iteration, wall_time_s)

        origins, vectors, labels, colors = [], [], [], []
        for i, path in enumerate(paths):
            prev_pos, prev_name = (w.robots[i] if i < w.n_robots else None), f"r{i}"
            for j in path:
                j = int(j)
                if prev_pos is None or not (0 <= j < w.n_tasks):
                    break
                origins.append(prev_pos)
                vectors.append(w.tasks[j] - prev_pos)
                labels.append(f"{prev_name}->t{j}")
                colors.append(self._colors[i % len(self._colors)])
                prev_pos, prev_name = w.tasks[j], f"t{j}"
        rec.log("world/allocation", rr.Arrows2D(
            origins=np.asarray(origins, dtype=float).reshape(-1, 2),
            vectors=np.asarray(vectors, dtype=float).reshape(-1, 2),
            labels=labels, colors=np.asarray(colors, dtype=np.uint8).reshape(-1, 3),
            radii=0.6 * self._radius, show_labels=False))

        clean = [tuple(int(j) for j in p if 0 <= int(j) < w.n_tasks) for p in paths[: w.n_robots]]
        clean += [()] * (w.n_robots - len(clean))
        rec.log("stats/team_cost", rr.Scalars(w.team_cost(clean)))
        rec.log("stats/assigned_tasks", rr.Scalars(float(len({j for p in clean for j in p}))))

        if winning_bids is not None:
            y = np.asarray(winning_bids, dtype=float)
            if y.ndim == 2:
                with np.errstate(all="ignore"):
                    y = np.where(np.isfinite(y), y, -np.inf).max(axis=0)
            for j, v in enumerate(np.ravel(y)):
                if math.isfinite(v):
                    rec.log(f"bids/task/{j}", rr.Scalars(float(v)))

        if counters:
            totals: dict[str, float] = {}
            for i, values in counters.items():
                for name, v in (values or {}).items():
                    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                        continue
                    rec.log(f"counters/robot/{int(i)}/{name}", rr.Scalars(float(v)))
                    totals[name] = totals.get(name, 0.0) + float(v)
            for name, v in totals.items():
                if name not in self._counter_names:
                    self._counter_names.add(name)
                    rec.log(f"counters/total/{name}", rr.SeriesLines(names=name), static=True)
                rec.log(f"counters/total/{name}", rr.Scalars(v))

    @_locked
    def log_comm(self, adjacency, *, iteration: int | None = None,
                 wall_time_s: float | None = None) -> None:
        """The links usable from now on (e.g. during a partition), drawn on
        ``world/links_up`` over the static ``world/comm``; None clears it (healed)."""
        if self._closed:
            return
        rr, w = self._rr, self.world
        self._set_time(iteration, wall_time_s)
        if adjacency is None:
            self.rec.log("world/links_up", rr.Clear(recursive=False))
            return
        adj = np.asarray(adjacency)
        iu, ku = np.nonzero(np.triu(adj | adj.T, 1))
        strips = np.stack([w.robots[iu], w.robots[ku]], axis=1) if len(iu) else np.zeros((0, 2, 2))
        self.rec.log("world/links_up", rr.LineStrips2D(strips, colors=[[90, 200, 255, 160]],
                                                       radii=0.5 * self._radius))

    @_locked
    def log_robot_status(self, crashed, paused, *, iteration: int | None = None,
                         wall_time_s: float | None = None) -> None:
        """Crashed and paused robots marked on the map from now on (``world/robot_status``:
        a black cross for crashed, an orange ring for paused, labelled); both empty clears it."""
        if self._closed:
            return
        rr, w = self._rr, self.world
        self._set_time(iteration, wall_time_s)
        crashed, paused = sorted(crashed), sorted(set(paused) - set(crashed))
        if not crashed and not paused:
            self.rec.log("world/robot_status", rr.Clear(recursive=False))
            return
        ids = crashed + paused
        self.rec.log("world/robot_status", rr.Points2D(
            w.robots[ids], radii=3.5 * self._radius,
            colors=[[20, 20, 20]] * len(crashed) + [[255, 150, 0]] * len(paused),
            labels=[f"r{i} crashed" for i in crashed] + [f"r{i} paused" for i in paused],
            show_labels=True))

    @_locked
    def log_event(self, text: str, *, level: str = "INFO", iteration: int | None = None,
                  wall_time_s: float | None = None) -> None:
        """A line of the event log (robot ready, start, converged, timeout, faults...).

        Without ``iteration``/``wall_time_s`` the event takes the last times logged."""
        if self._closed:
            return
        self._set_time(iteration, wall_time_s)
        lvl = LEVELS.get(str(level).upper(), str(level).upper())
        self.rec.log("events", self._rr.TextLog(str(text), level=lvl))

    # -- closing -------------------------------------------------------------------
    @_locked
    def close(self) -> None:
        """Flush and finish the file (idempotent). A served recording stays served until
        ``stop_serving()`` or the end of the process, so a viewer can still look."""
        if self._closed:
            return
        self._closed = True
        try:
            self.rec.flush(timeout_sec=30.0)
        except Exception as exc:  # a viewer sink that went away; the file is finished below
            self.warnings.append(f"flush: {exc}")
        finally:
            import rerun_bindings

            rerun_bindings.finalize_deferred_sinks(recording=self.rec.to_native())
            if self.grpc_url is None:
                self.rec.disconnect()

    @_locked
    def stop_serving(self) -> None:
        """Shut the gRPC server down (the web viewer keeps what it received)."""
        self.close()
        self.rec.disconnect()
        self.grpc_url = None

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- reading back ----------------------------------------------------------------------

def _col(rb, name: str):
    idx = rb.schema.get_field_index(name)
    return None if idx < 0 else rb.column(idx).to_pylist()


def _seconds(rb, name: str):
    """A duration/timestamp index column as float seconds (read as integer nanoseconds:
    pyarrow cannot turn every nanosecond value into a Python timedelta)."""
    import pyarrow as pa

    idx = rb.schema.get_field_index(name)
    if idx < 0:
        return None
    ns = rb.column(idx).cast(pa.int64()).to_pylist()
    return [None if v is None else v / 1e9 for v in ns]


def read_recording(path: str | Path) -> dict:
    """A summary of a recording written by ``Recorder`` (for tests and reports).

    Keys: ``entities`` (sorted entity paths, without the leading "/" and rerun's own
    "__properties"), ``iterations`` (sorted iteration values seen), ``wall_times``
    (sorted), ``final_edges`` (the set of ("r0", "t3") / ("t3", "t5") edges of the last
    logged allocation graph), ``events`` (texts in logging order), ``event_levels``,
    ``bids`` ({task: [(iteration, value), ...]}), ``counters`` ({(robot, name): last
    value}), ``application_id`` and ``recording_id``.
    """
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    recs = reader.recordings()
    entities: set[str] = set()
    iterations: set[int] = set()
    wall_times: set[float] = set()
    alloc: list[tuple[int, Any, int, list]] = []   # (iteration, row id, order, labels)
    # row ids (16 bytes, big-endian time first) order the rows as they were logged
    events: list[tuple[Any, int, str, str]] = []
    bids: dict[int, list[tuple[int, float]]] = {}
    counters: dict[tuple[int, str], tuple[int, Any, float]] = {}
    order = 0
    for chunk in reader.stream():
        ent = chunk.entity_path.lstrip("/")
        if ent.startswith("__"):
            continue
        entities.add(ent)
        rb = chunk.to_record_batch()
        n = rb.num_rows
        its = _col(rb, "iteration") or [None] * n
        walls = _seconds(rb, "wall_time") or [None] * n
        rowids = _col(rb, "rerun.controls.RowId") or [None] * n
        iterations.update(int(v) for v in its if v is not None)
        wall_times.update(v for v in walls if v is not None)
        if ent == "world/allocation":
            labels = _col(rb, "Arrows2D:labels") or [None] * n
            for k in range(n):
                order += 1
                alloc.append((its[k] if its[k] is not None else -1, rowids[k], order, labels[k] or []))
        elif ent == "events":
            texts = _col(rb, "TextLog:text") or [None] * n
            levels = _col(rb, "TextLog:level") or [None] * n
            for k in range(n):
                order += 1
                for t in texts[k] or []:
                    events.append((rowids[k], order, t, (levels[k] or ["INFO"])[0]))
        elif ent.startswith("bids/task/"):
            j = int(ent.rsplit("/", 1)[1])
            vals = _col(rb, "Scalars:scalars") or [None] * n
            for k in range(n):
                if vals[k] and its[k] is not None:
                    bids.setdefault(j, []).append((int(its[k]), float(vals[k][0])))
        elif ent.startswith("counters/robot/"):
            _, _, i, name = ent.split("/", 3)
            vals = _col(rb, "Scalars:scalars") or [None] * n
            for k in range(n):
                if vals[k]:
                    order += 1
                    key = (int(i), name)
                    cand = (its[k] if its[k] is not None else -1, order, float(vals[k][0]))
                    if key not in counters or cand[:2] > counters[key][:2]:
                        counters[key] = cand

    final_edges: set[tuple[str, str]] = set()
    if alloc:
        last = max(alloc, key=lambda a: (a[0], a[1] or b"", a[2]))
        for label in last[3]:
            a, _, b = label.partition("->")
            final_edges.add((a, b))
    events.sort(key=lambda e: (e[0] or b"", e[1]))   # row ids are time-ordered
    return {
        "entities": sorted(entities),
        "iterations": sorted(iterations),
        "wall_times": sorted(wall_times),
        "final_edges": final_edges,
        "events": [e[2] for e in events],
        "event_levels": [e[3] for e in events],
        "bids": {j: sorted(v) for j, v in sorted(bids.items())},
        "counters": {k: v[2] for k, v in sorted(counters.items())},
        "application_id": recs[0].application_id if recs else None,
        "recording_id": recs[0].recording_id if recs else None,
    }


__all__ = ["APPLICATION_ID", "Recorder", "default_blueprint", "read_recording", "robot_colors"]
