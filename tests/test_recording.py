"""Rerun recordings: written by the Recorder, read back from the .rrd file."""

from __future__ import annotations

import urllib.request

import numpy as np
import pytest

pytest.importorskip("rerun")

from orchestrator.recording import APPLICATION_ID, Recorder, read_recording  # noqa: E402
from swarm.engine import run_sync  # noqa: E402
from swarm.world import World, generate  # noqa: E402


def edges(world: World, paths) -> set[tuple[str, str]]:
    return {(a, b) for a, b, _ in world.allocation_edges(paths)}


def test_recording_round_trip(tmp_path):
    world = generate(5, seed=2, graph="ring")
    steps = [
        [(), (), (), (), ()],
        [(0,), (1,), (), (2,), ()],
        [(0,), (1,), (3,), (2,), (4,)],
    ]
    counters = lambda it: {i: {"messages_sent": 4 * it, "messages_received": 2 * it + i,
                               "messages_dropped": i % 2} for i in range(5)}
    path = tmp_path / "sub" / "run.rrd"
    with Recorder(path, world, "round-trip", algorithm="acalm") as rec:
        rec.log_event("robot 0 ready")
        rec.log_event("start", iteration=0, wall_time_s=0.0)
        for it, paths in enumerate(steps):
            bids = np.where(np.arange(5) < it * 2, np.arange(5.0) + it, np.nan)
            rec.log_iteration(it, 0.1 * it, paths, bids, counters(it))
        rec.log_event("robot 3 lost", level="warning", iteration=2, wall_time_s=0.25)
        rec.log_event("converged", iteration=2, wall_time_s=9.755077722)   # not whole microseconds
    rec.close()                      # idempotent
    rec.log_event("after close")     # ignored, no error

    s = read_recording(path)
    assert s["application_id"] == APPLICATION_ID
    expected = {"world/robots", "world/tasks", "world/comm", "world/allocation", "events",
                "bids/task/0", "bids/task/3", "stats/team_cost"}
    expected |= {f"counters/robot/{i}/{n}" for i in range(5)
                 for n in ("messages_sent", "messages_received", "messages_dropped")}
    expected |= {f"counters/total/{n}" for n in ("messages_sent", "messages_received")}
    assert expected <= set(s["entities"]), sorted(expected - set(s["entities"]))
    assert s["iterations"] == [0, 1, 2]
    assert s["wall_times"][0] == 0.0 and s["wall_times"][-1] == pytest.approx(9.755077722, abs=1e-9)
    assert s["final_edges"] == edges(world, steps[-1])
    assert s["events"] == ["robot 0 ready", "start", "robot 3 lost", "converged"]
    assert s["event_levels"][2] == "WARN"
    assert s["bids"][0] == [(1, 1.0), (2, 2.0)]     # NaN at iteration 0 left out
    assert 4 not in s["bids"]
    assert s["counters"][(3, "messages_received")] == 7.0


def test_recording_of_an_engine_run(tmp_path):
    """A real ACALM run, iteration by iteration; the last allocation graph is the result's."""
    world = generate(8, seed=5, graph="disk")
    result = run_sync(world, "acalm", record_history=True)
    assert result.converged
    path = tmp_path / "engine.rrd"
    with Recorder(path, world, "engine", algorithm="acalm") as rec:
        rec.log_event("start", iteration=0, wall_time_s=0.0)
        for it, paths in enumerate(result.history, start=1):
            rec.log_iteration(it, 0.01 * it, paths)
        rec.log_event("converged", iteration=len(result.history))
    s = read_recording(path)
    assert s["iterations"] == list(range(0, len(result.history) + 1))
    assert s["final_edges"] == edges(world, result.paths)
    assert len(s["final_edges"]) == world.n_tasks
    assert s["events"] == ["start", "converged"]


def test_mt_paths_give_task_to_task_edges(tmp_path):
    world = generate(2, 5, side=20.0, variant="mt", max_tasks=3, seed=1)
    paths = [(0, 3, 1), (4, 2)]
    with Recorder(tmp_path / "mt.rrd", world, "mt") as rec:
        rec.log_iteration(0, 0.0, [(0,), ()])
        rec.log_iteration(1, 0.5, paths, winning_bids=np.ones((2, 5)))
    s = read_recording(tmp_path / "mt.rrd")
    assert s["final_edges"] == {("r0", "t0"), ("t0", "t3"), ("t3", "t1"), ("r1", "t4"), ("t4", "t2")}
    assert set(s["bids"]) == set(range(5))


def test_empty_allocation_clears_the_edges(tmp_path):
    world = generate(3, seed=0)
    with Recorder(tmp_path / "e.rrd", world, "empty") as rec:
        rec.log_iteration(0, 0.0, [(0,), (1,), (2,)])
        rec.log_iteration(1, 0.1, [(), (), ()])
    assert read_recording(tmp_path / "e.rrd")["final_edges"] == set()


@pytest.mark.parametrize("graph", ["complete", "ring"])
def test_blueprint_is_in_the_file(tmp_path, graph):
    from rerun.chunk import RrdReader

    with Recorder(tmp_path / "b.rrd", generate(4, seed=0, graph=graph), "bp") as rec:
        rec.log_iteration(0, 0.0, [(0,), (1,), (2,), (3,)])
        rec.log_robot_status([2], [1], iteration=1, wall_time_s=0.5)
    reader = RrdReader(str(tmp_path / "b.rrd"))
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    views = {}
    for chunk in reader.stream(store=reader.blueprints()[0]):
        rb = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            name = rb.column("ViewBlueprint:display_name").to_pylist()[0]
            kind = rb.column("ViewBlueprint:class_identifier").to_pylist()[0]
            name, kind = (v[0] if isinstance(v, list) else v for v in (name, kind))
            views[name] = kind
    assert views["World"] == "2D" and views["Winning bids"] == "TimeSeries"
    assert views["Events"] == "TextLog" and views["Messages per robot"] == "TimeSeries"
    # a sparse graph also gets Rerun's graph view; a complete one (a hairball) does not
    assert (views.get("Comm graph") == "Graph") == (graph == "ring")
    entities = set(read_recording(tmp_path / "b.rrd")["entities"])
    assert ("comm_graph" in entities) == (graph == "ring") and "world/robot_status" in entities


def test_serve_writes_the_file_and_a_web_viewer_answers(tmp_path):
    world = generate(3, seed=0)
    rec = Recorder(tmp_path / "s.rrd", world, "served", serve=True)
    try:
        assert rec.grpc_url and rec.grpc_url.startswith("rerun+http://")
        assert rec.url and rec.url.startswith("http://")
        rec.log_iteration(0, 0.0, [(0,), (1,), (2,)])
        rec.log_event("converged", iteration=0)
        rec.close()
        port = int(rec.url.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as resp:
            assert resp.status == 200
        s = read_recording(tmp_path / "s.rrd")
        assert s["final_edges"] == edges(world, [(0,), (1,), (2,)]) and s["events"] == ["converged"]
    finally:
        rec.stop_serving()


def test_log_comm_marks_a_partition(tmp_path):
    world = generate(4, seed=0)
    with Recorder(tmp_path / "p.rrd", world, "partition") as rec:
        rec.log_iteration(0, 0.0, [(0,), (1,), (2,), (3,)])
        adj = np.zeros((4, 4), dtype=np.int8)
        adj[0, 1] = adj[1, 0] = adj[2, 3] = adj[3, 2] = 1
        rec.log_comm(adj, iteration=1, wall_time_s=0.5)
        rec.log_event("partition on", iteration=1)
        rec.log_comm(None, iteration=2, wall_time_s=1.0)
        rec.log_event("partition healed", iteration=2)
    s = read_recording(tmp_path / "p.rrd")
    assert "world/links_up" in s["entities"]
    assert s["events"] == ["partition on", "partition healed"]


def test_events_from_another_thread_carry_the_last_times(tmp_path):
    import threading

    world = generate(3, seed=0)
    with Recorder(tmp_path / "t.rrd", world, "threads") as rec:
        rec.log_iteration(4, 1.5, [(0,), (1,), (2,)])
        t = threading.Thread(target=rec.log_event, args=("robot 1 lost",), kwargs={"level": "error"})
        t.start()
        t.join()
    from rerun.chunk import RrdReader

    stamps = [chunk.to_record_batch().column("iteration").to_pylist()
              for chunk in RrdReader(str(tmp_path / "t.rrd")).stream() if chunk.entity_path == "/events"]
    assert stamps == [[4]]                  # one event chunk, at the last iteration logged
    assert read_recording(tmp_path / "t.rrd")["event_levels"] == ["ERROR"]
