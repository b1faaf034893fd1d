"""The emulator under faults: lossy links, asynchronous mode, partitions, crashes, pauses.

Real robot processes over Zenoh on loopback, as in test_emulator.py; small worlds
(6-8 robots) and short fault schedules keep the default run of the file to about a minute
on 2 cores; the tests marked heavy repeat the lossy-link and restart runs over more worlds.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator import fault_matrix
from orchestrator.runner import Emulation, EmulationSpec
from swarm import algorithms, generate, generate_mt
from swarm.engine import run_sync

pytestmark = pytest.mark.multiprocess

SWARM = [sys.executable, "-m", "swarm.cli"]


def _gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def emulate(world, algorithm, tmp_path, tag="", **kw):
    spec = EmulationSpec(name="f", algorithm=algorithm, out_dir=tmp_path / f"run-{algorithm}{tag}",
                   record=kw.pop("record", True), progress=False,
                   max_iterations=kw.pop("max_iterations", 2000),
                   timeout_s=kw.pop("timeout_s", 40.0), **kw)
    emu = Emulation(world, spec)
    res = emu.execute()
    for r in res["robots"]:
        assert r["pid"] is None or _gone(r["pid"]), f"robot {r['id']} left running"
    return emu, res


def _world(alg: str, n: int, seed: int):
    if "mt" in algorithms.get(alg).variants:
        return generate_mt(n, seed=seed, tasks_per_robot=2, max_tasks=4)
    return generate(n, n, seed=seed)


LOSSY = {"drop": 0.3, "delay_ms": 5.0, "jitter_ms": 10.0, "duplicate": 0.1, "reorder_window": 1}


def _check_sync_lossy(world, alg, tmp_path, links=LOSSY):
    eng = run_sync(world, alg, max_iterations=500)
    _, res = emulate(world, alg, tmp_path, links=links, period_s=0.02)
    assert res["status"] == "converged", res["reason"]
    assert res["paths"] == [list(p) for p in eng.paths]
    assert res["iterations"] == eng.iterations
    assert res["matches_engine"] is True
    assert res["total_messages_lost"] > 0 and res["total_messages_resent"] > 0


@pytest.mark.parametrize("alg,graph", [("cbaa", "complete"), ("gcaa", "ring"), ("acalm", "complete")])
def test_sync_over_lossy_links_equals_the_engine(alg, graph, tmp_path):
    """Retransmission turns loss into delay: the synchroniser's result is the engine's."""
    _check_sync_lossy(generate(6, 6, seed=4, graph=graph), alg, tmp_path)


@pytest.mark.heavy
@pytest.mark.parametrize("drop", [0.3, 0.5])
@pytest.mark.parametrize("seed,graph", [(5, "complete"), (6, "ring"), (7, "disk")])
@pytest.mark.parametrize("alg", ["cbaa", "gcaa", "acalm", "cbba"])
def test_sync_over_lossy_links_equals_the_engine_over_more_worlds(alg, seed, graph, drop, tmp_path):
    world = (generate_mt(6, seed=seed, graph=graph, tasks_per_robot=2, max_tasks=4) if alg == "cbba"
             else generate(7, 7, seed=seed, graph=graph))
    _check_sync_lossy(world, alg, tmp_path, links=dict(LOSSY, drop=drop))


def _check_async_drop(alg, tmp_path, seed, drop):
    world = _world(alg, 6, seed=seed)
    _, res = emulate(world, alg, tmp_path, mode="async", links={"drop": drop})
    assert res["status"] == "converged", res["reason"]
    assert res["conflict_free"] and res["all_tasks_owned_by_live"]
    assert not world.check_paths(res["paths"])
    assert res["stable_after_convergence"] is True
    assert res["live_robots"] == list(range(6))
    assert 0 < res["percent_optimality_live"] <= 100 + 1e-9
    assert all(r["activations"] > 0 for r in res["robots"])
    # loss counters: binomial around the drop rate (loose: 5 sigma + 0.03)
    n, lost = res["total_messages_link_in"], res["total_messages_lost"]
    assert n > 100
    assert abs(lost / n - drop) < 5 * math.sqrt(drop * (1 - drop) / n) + 0.03
    assert res["total_messages_dropped"] >= lost


@pytest.mark.parametrize("alg", ["cbaa", "gcaa", "acalm", "cbba"])
def test_async_with_30_percent_drop_converges(alg, tmp_path):
    _check_async_drop(alg, tmp_path, seed=2, drop=0.3)


@pytest.mark.heavy
@pytest.mark.parametrize("seed,drop", [(3, 0.3), (4, 0.3), (5, 0.5), (6, 0.5)])
@pytest.mark.parametrize("alg", ["cbaa", "gcaa", "acalm", "cbba"])
def test_async_with_lossy_links_converges_over_more_worlds(alg, seed, drop, tmp_path):
    _check_async_drop(alg, tmp_path, seed=seed, drop=drop)


@pytest.mark.slow
def test_partition_into_halves_then_healed(tmp_path):
    world = generate(8, 8, seed=3)
    faults = [{"at": 0.2, "what": "partition", "targets": "halves", "duration": 2.0}]
    emu, res = emulate(world, "acalm", tmp_path, mode="async", links={"drop": 0.1}, faults=faults,
                       record=True)
    assert res["status"] == "converged", res["reason"]
    assert res["conflict_free"] and res["all_tasks_owned_by_live"]
    kinds = [f["action"] for f in res["faults"]]
    assert kinds == ["partition", "partition-end", "heal-all"]
    assert res["stable_after_convergence"] is True
    # converged only after the heal, and the checker timed it from there
    assert res["converge_s"] >= 2.2
    assert res["time_to_converge_after_last_fault_s"] is not None
    assert 2.2 <= res["last_fault_s"] < 2.2 + 0.5       # the heal moves with a late start
    from orchestrator.recording import read_recording
    rec = read_recording(emu.rrd_path)
    assert any("partition 'halves'" in e and "down" in e for e in rec["events"])
    assert any("healed" in e for e in rec["events"])
    assert any(name == "messages_lost" for _, name in rec["counters"])


def test_scheduled_crash_leaves_every_task_with_a_live_robot(tmp_path):
    world = generate_mt(8, seed=5, tasks_per_robot=2, max_tasks=4)
    faults = [{"at": 0.3, "what": "crash", "targets": [3]}]
    emu, res = emulate(world, "cbba", tmp_path, mode="async", links={"drop": 0.1}, faults=faults)
    assert res["status"] == "converged", res["reason"]        # a scheduled crash is no failure
    assert res["live_robots"] == [0, 1, 2, 4, 5, 6, 7] and res["crashed_robots"] == [3]
    assert res["paths"][3] == []
    assert res["all_tasks_owned_by_live"] and res["conflict_free"]
    assert res["robots"][3]["exit_code"] == -signal.SIGKILL
    assert res["optimal_cost_live"] >= res["optimal_cost"] - 1e-9
    assert 0 < res["percent_optimality_live"] <= 100 + 1e-9
    assert [f["action"] for f in res["faults"]] == ["crash", "heal-all"]
    assert res["allocation"] and Path(res["allocation"]).stat().st_size > 10_000    # MT routes, 3 crossed out
    from orchestrator.recording import read_recording
    assert "world/robot_status" in read_recording(emu.rrd_path)["entities"]     # the map marks robot 3


def test_sync_crash_and_restart(tmp_path):
    """Synchronous mode: a dead neighbour leaves the synchroniser's wait set; a restarted
    robot joins at its neighbours' iteration."""
    world = generate_mt(6, seed=1, tasks_per_robot=2, max_tasks=4)
    faults = [{"at": 0.1, "what": "crash", "targets": [1]},
              {"at": 0.2, "what": "restart", "targets": [4], "duration": 0.4}]
    _, res = emulate(world, "cbba", tmp_path, faults=faults)
    assert res["status"] == "converged", res["reason"]
    assert res["live_robots"] == [0, 2, 3, 4, 5]
    assert res["all_tasks_owned_by_live"] and res["conflict_free"]
    assert res["matches_engine"] is None          # node faults: no engine reference


def test_pause_and_resume(tmp_path):
    world = generate(6, 6, seed=1)
    faults = [{"at": 0.2, "what": "pause", "targets": [2], "duration": 1.0}]
    _, res = emulate(world, "cbaa", tmp_path, mode="async", faults=faults)
    assert res["status"] == "converged", res["reason"]
    assert res["live_robots"] == list(range(6))
    assert res["all_tasks_owned_by_live"]
    assert [f["action"] for f in res["faults"]] == ["pause", "pause-end", "heal-all"]
    assert res["converge_s"] >= 1.2
    assert all(r["final_state"] for r in res["robots"])


def _check_sync_restart_lossy(tmp_path, seed, target):
    world = generate_mt(6, seed=seed, tasks_per_robot=2, max_tasks=4)
    faults = [{"at": 0.1, "what": "restart", "targets": [target], "duration": 0.3}]
    _, res = emulate(world, "cbba", tmp_path, faults=faults, links={"drop": 0.5})
    assert res["status"] == "converged", res["reason"]
    assert res["live_robots"] == list(range(6))
    assert res["all_tasks_owned_by_live"] and res["conflict_free"]
    assert res["total_messages_lost"] > 0
    assert [f["action"] for f in res["faults"]] == ["restart", "restart-end", "heal-all"]


def test_sync_restart_over_lossy_links(tmp_path):
    """Synchronous mode over links that drop half the messages: the restarted robot still
    joins (its neighbours resend the frames of the join iteration) and the run converges."""
    _check_sync_restart_lossy(tmp_path, seed=3, target=3)


@pytest.mark.heavy
@pytest.mark.parametrize("seed", range(4, 12))
def test_sync_restart_over_lossy_links_over_more_worlds(seed, tmp_path):
    _check_sync_restart_lossy(tmp_path, seed=seed, target=seed % 6)


def test_unscheduled_death_still_fails(tmp_path):
    class Killing(Emulation):
        killed = False

        def _evaluate(self):
            super()._evaluate()
            # once: its exit is reported a moment later, by which time the pid is gone
            if self.status is None and 3 in self.procs and self.latest and not self.killed:
                import os
                os.kill(self.procs[3].pid, signal.SIGKILL)
                self.killed = True

    world = generate(6, 6, seed=1)
    spec = EmulationSpec(name="f", algorithm="acalm", out_dir=tmp_path / "kill", record=False,
                   progress=False, mode="async", links={"drop": 0.2}, timeout_s=30.0,
                   faults=[{"at": 5.0, "what": "crash", "targets": [1]}])
    res = Killing(world, spec).execute()
    assert res["status"] == "failed" and "robot 3" in res["reason"]


SCENARIO = """\
[run]
name = "faulty"
seed = 7
mode = "async"
timeout_s = 40.0
period_ms = 40

[world]
variant = "st"
robots = 6
tasks = 6
side = 15.0

[algorithm]
name = "cbaa"

[network]
graph = "complete"

[links]
drop = 0.2
delay_ms = 5.0
jitter_ms = 5.0

[links.overrides]
"0->1" = { drop = 0.6 }

[[faults]]
at = 0.2
what = "link"
targets = ["2->3", "3->2"]
link = { drop = 1.0 }
duration = 0.5

[[faults]]
at = 0.3
what = "crash"
targets = [5]
duration = 0.5
"""


@pytest.mark.slow
def test_cli_runs_async_faulty_scenarios(tmp_path):
    p = tmp_path / "faulty.toml"
    p.write_text(SCENARIO)
    out = tmp_path / "o"
    proc = subprocess.run(SWARM + ["run", str(p), "--out", str(out), "-q"],
                          capture_output=True, text=True, timeout=120)
    res = json.loads((out / "results.json").read_text())
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert res["status"] == "converged" and res["mode"] == "async"
    assert res["period_s"] == pytest.approx(0.04)
    # crash with a duration = a restart: robot 5 is back and owns a task again
    assert [f["action"] for f in res["faults"]] == ["link", "restart", "link-end", "restart-end", "heal-all"]
    assert res["live_robots"] == list(range(6)) and res["all_tasks_owned_by_live"]
    for r in res["robots"]:
        assert {"messages_sent", "messages_received", "messages_dropped", "messages_lost"} <= set(r)


def test_async_gcaa_restart_rejoins_its_neighbours_round(tmp_path):
    """Robot processes: a restarted GCAA robot in async mode (lockstep rounds) joins at its
    neighbours' round instead of waiting at round 0 for messages nobody sends."""
    world = generate(8, 8, seed=1, graph="ring")
    faults = [{"at": 0.15, "what": "restart", "targets": [1], "duration": 0.3}]
    _, res = emulate(world, "gcaa", tmp_path, mode="async", faults=faults)
    assert res["status"] == "converged", res["reason"]
    assert res["conflict_free"] and res["all_tasks_owned_by_live"]
    log = (tmp_path / "run-gcaa" / "logs" / "robot-1.log").read_text()
    assert "restarted: joining at round" in log


def _applied_link_states(log_path: Path) -> list[dict]:
    """The link pictures a robot process applied, in order (its 'links applied' lines)."""
    out = []
    for line in log_path.read_text().splitlines():
        _, sep, body = line.partition("links applied ")
        if sep:
            out.append(json.loads(body))
    return out


@pytest.mark.heavy
def test_overlapping_partitions_mean_the_same_in_the_engine_and_in_robot_processes(tmp_path):
    """halves from 0 to 5 s and isolate:0 from 2 to 8 s: every robot process applies the
    same sequence of link states to its receive links as the in-process engine's links at
    every change point (reference-counted: robot 0 stays cut off from the other half at 5 s)."""
    from swarm.async_engine import run_async
    from swarm.links import LinkTable
    n = 6
    world = generate(n, n, seed=5)
    faults = [{"at": 0.0, "what": "partition", "targets": "halves", "duration": 5.0},
              {"at": 2.0, "what": "partition", "targets": "isolate:0", "duration": 6.0}]
    eng = run_async(world, "acalm", seed=1, faults=faults)
    assert [round(t, 6) for t, _ in eng.link_timeline] == [0.05, 2.0, 5.0, 8.0]
    emu, res = emulate(world, "acalm", tmp_path, mode="async", faults=faults, record=True,
                       links={}, period_s=0.05)
    assert res["status"] == "converged", res["reason"]
    for i in range(n):
        pairs = [(k, i) for k in world.neighbours(i)]
        table = LinkTable.from_config({})
        expected = [table.describe(pairs)]
        for _, state in eng.link_timeline:
            table.apply_state(state, pairs)
            if table.describe(pairs) != expected[-1]:
                expected.append(table.describe(pairs))
        seen = _applied_link_states(emu.folder / "logs" / f"robot-{i}.log")
        distinct = [s for j, s in enumerate(seen) if j == 0 or s != seen[j - 1]]
        assert distinct == expected, f"robot {i}: applied {distinct}, engine {expected}"
    at5 = next(state["down"] for t, state in eng.link_timeline if abs(t - 5.0) < 1e-6)
    assert sorted(at5) == sorted([[0, k] for k in range(1, n)] + [[k, 0] for k in range(1, n)])


#: The default run's share of the fault matrix: every kind once, both modes, every algorithm.
QUICK = [("crash", "sync", "acalm"), ("restart", "sync", "cbba"), ("pause", "async", "cbaa"),
         ("link", "async", "acalm"), ("partition", "sync", "cbaa")]


def _check_fault_run(kind, mode, alg, tmp_path):
    emu, res, wrong = fault_matrix.run_case(kind, mode, alg, seed=7, out_dir=tmp_path / "run")
    for r in res["robots"]:
        assert r["pid"] is None or _gone(r["pid"]), f"robot {r['id']} left running"
    assert wrong is None, f"{kind} in {mode} mode with {alg}: {wrong}"


@pytest.mark.parametrize("kind,mode,alg", QUICK)
def test_every_fault_kind_with_the_recording_on(kind, mode, alg, tmp_path):
    _check_fault_run(kind, mode, alg, tmp_path)


@pytest.mark.heavy
@pytest.mark.parametrize("kind,mode,alg", [c for c in fault_matrix.MATRIX if c not in QUICK])
def test_fault_matrix_with_the_recording_on(kind, mode, alg, tmp_path):
    _check_fault_run(kind, mode, alg, tmp_path)
