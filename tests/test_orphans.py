"""Children die with their parent: a sweep's pool workers end when the sweep is killed
with SIGKILL, its folder lock goes with them, and the sweep resumes at once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.multiprocess

SWEEP = """
[sweep]
name = "orphans"
variant = "st"
sizes = [60]
worlds = 40
seed = 7
algorithms = ["cbaa", "acalm"]
reference = "acalm"

[world]
side = 15.0

[network]
graph = "complete"
"""


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(entry.name))
    return out


def _descendants(pid: int) -> list[int]:
    """Children, grandchildren...: the robots of a run are children of its launcher."""
    out, todo = [], [pid]
    while todo:
        kids = _children(todo.pop())
        out += kids
        todo += kids
    return out


def _alive(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) != "Z"
    except OSError:
        return False


def test_die_with_parent_is_taken_on_linux():
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    code = "from swarm.processes import die_with_parent; import sys; sys.exit(0 if die_with_parent() else 1)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_sigkill_of_a_sweep_ends_its_workers_and_frees_the_folder(tmp_path):
    toml = tmp_path / "orphans.toml"
    toml.write_text(SWEEP)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "swarm.cli", "sweep", str(toml), "--out", str(out),
           "--workers", "2", "-q"]
    parent = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        workers = []
        while time.monotonic() < deadline and len(workers) < 2:
            time.sleep(0.2)
            workers = _children(parent.pid)
            assert parent.poll() is None, "the sweep ended before it could be killed"
        assert len(workers) >= 2, f"no pool workers seen: {workers}"
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.05)
        assert not [w for w in workers if _alive(w)], "pool workers outlived their parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
    resumed = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert resumed.returncode == 0, resumed.stderr


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


def _start_long_run(tmp_path, fault: str) -> subprocess.Popen:
    """`swarm run` (async, 5 robots, the recording on) into tmp_path/run, kept going by a
    60 s fault from 0.2 s on (``fault``: its what and targets lines)."""
    scenario = tmp_path / "long.toml"
    scenario.write_text(f"""
[run]
name = "long"
mode = "async"
timeout_s = 120.0

[world]
robots = 5
tasks = 5

[algorithm]
name = "acalm"

[[faults]]
at = 0.2
duration = 60.0
{fault}
""")
    return subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", str(scenario), "--out",
                             str(tmp_path / "run"), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def test_sigkill_of_swarm_run_ends_every_robot_even_a_stopped_one(tmp_path):
    """The nemesis holds robot 1 SIGSTOPped when `swarm run` is killed with SIGKILL: every
    robot process, the stopped one too, goes with it."""
    parent = _start_long_run(tmp_path, 'what = "pause"\ntargets = [1]')
    try:
        deadline = time.monotonic() + 90
        robots: list[int] = []
        while time.monotonic() < deadline:
            robots = _descendants(parent.pid)
            if len(robots) >= 6 and any(_state(r) == "T" for r in robots):
                break
            assert parent.poll() is None, "the run ended before it could be killed"
            time.sleep(0.1)
        assert any(_state(r) == "T" for r in robots), f"no stopped robot among {robots}"
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(_alive(r) for r in robots):
            time.sleep(0.05)
        left = {r: _state(r) for r in robots if _alive(r)}
        assert not left, f"robots outlived `swarm run`: {left}"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


@pytest.mark.heavy
def test_sigkill_of_the_robot_launcher_fails_the_run_clearly_and_leaves_no_robot(tmp_path):
    """The launcher forks every robot; killed, it takes them along (they die with it) and
    the run fails at once with a reason that names it, not a hang."""
    parent = _start_long_run(tmp_path, 'what = "pause"\ntargets = [1]')
    try:
        deadline = time.monotonic() + 90
        robots: list[int] = []
        while time.monotonic() < deadline and len(robots) < 5:
            launchers = [p for p in _children(parent.pid)
                         if "robot_agent.launcher" in Path(f"/proc/{p}/cmdline").read_text()]
            robots = _children(launchers[0]) if launchers else []
            time.sleep(0.1)
        assert len(robots) >= 5, "no robots seen under the launcher"
        os.kill(launchers[0], signal.SIGKILL)
        assert parent.wait(timeout=30) != 0
        assert not [r for r in robots if _alive(r)], "robots outlived their launcher"
        res = json.loads((tmp_path / "run" / "results.json").read_text())
        assert res["status"] == "failed" and "robot launcher" in res["reason"], res["reason"]
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def test_a_killed_run_leaves_its_history_and_a_readable_recording(tmp_path):
    """SIGKILL of `swarm run` mid-run: events.jsonl holds every event and iteration up to
    the kill, and the recording reads back up to its last flush."""
    from rerun.chunk import RrdReader

    from orchestrator.history import read_history
    out = tmp_path / "run"
    parent = _start_long_run(tmp_path, 'what = "partition"\ntargets = "halves"')
    try:
        deadline = time.monotonic() + 90
        seen = []
        while time.monotonic() < deadline:
            if (out / "events.jsonl").exists():
                seen = read_history(out / "events.jsonl")
                if sum(e["kind"] == "iteration" for e in seen) >= 12:     # 3 s of snapshots
                    break
            assert parent.poll() is None, "the run ended before it could be killed"
            time.sleep(0.2)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
    history = read_history(out / "events.jsonl")
    texts = [e["text"] for e in history if e["kind"] == "event"]
    assert "start" in " ".join(texts) and any("partition" in t for t in texts), texts
    assert sum(e["kind"] == "iteration" for e in history) >= 12
    chunks = list(RrdReader(str(out / "recording.rrd")).stream())
    entities = {c.entity_path for c in chunks}
    assert "/world/allocation" in entities and "/events" in entities, entities
    assert json.loads((out / "results.json").read_text())["status"] == "running"
