"""The multi-process emulator: real robot processes over Zenoh on loopback.

In-process engine vs emulator equality (paths and iteration count), the results
contract, the recording, bad scenarios, malformed traffic, a crashed robot, a robot
started by hand, and Ctrl-C. Worlds are small (5-8 robots) to keep this quick; the tests
marked heavy repeat the equality over more and larger worlds (up to 30 robot processes).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from orchestrator.runner import Emulation, EmulationSpec
from swarm import wire
from robot_agent.net import make_config
from swarm import generate, generate_mt
from swarm.engine import run_sync

pytestmark = pytest.mark.multiprocess

SWARM = [sys.executable, "-m", "swarm.cli"]


def _procs_with(text: str) -> list[int]:
    """Live (non-zombie) processes whose command line contains ``text``."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmd and state != "Z":
            found.append(int(d.name))
    return found


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def emulate(world, algorithm, tmp_path, cls=Emulation, **kw):
    spec = EmulationSpec(name="t", algorithm=algorithm, out_dir=tmp_path / f"run-{algorithm}",
                   record=False, progress=False, max_iterations=kw.pop("max_iterations", 500),
                   timeout_s=kw.pop("timeout_s", 60.0), **kw)
    emu = cls(world, spec)
    res = emu.execute()
    for r in res["robots"]:
        assert r["pid"] is None or _gone(r["pid"]), f"robot {r['id']} left running"
    assert not _procs_with(emu.run_id)
    return emu, res


CASES = [(alg, seed, graph) for alg in ("cbaa", "gcaa", "acalm")
         for seed, graph in ((0, "complete"), (1, "complete"), (2, "ring"), (3, "random"))]


def _check_matches_engine(world, alg, tmp_path, **kw):
    eng = run_sync(world, alg, max_iterations=kw.get("max_iterations", 500))
    assert eng.converged
    _, res = emulate(world, alg, tmp_path, **kw)
    assert res["status"] == "converged", res["reason"]
    assert res["paths"] == [list(p) for p in eng.paths]
    assert res["iterations"] == eng.iterations
    assert res["matches_engine"] is True
    assert res["recorded_iterations"] == res["iterations"] + 1


@pytest.mark.parametrize("alg,seed,graph", CASES)
def test_matches_in_process_engine(alg, seed, graph, tmp_path):
    _check_matches_engine(generate(6, 6, seed=seed, graph=graph), alg, tmp_path)


MORE_CASES = [(alg, seed, graph) for alg in ("cbaa", "gcaa", "acalm")
              for seed, graph in ((10, "complete"), (11, "ring"), (12, "line"), (13, "disk"), (14, "random"),
                                  (15, "ring"))]


@pytest.mark.heavy
@pytest.mark.parametrize("alg,seed,graph", MORE_CASES)
def test_matches_in_process_engine_over_more_worlds(alg, seed, graph, tmp_path):
    _check_matches_engine(generate(9, 8, seed=seed, graph=graph), alg, tmp_path)


@pytest.mark.heavy
@pytest.mark.parametrize("alg,graph", [("cbaa", "disk"), ("gcaa", "ring"), ("acalm", "disk"),
                                       ("acalm", "complete"), ("cbba", "ring")])
def test_a_large_world_matches_in_process_engine(alg, graph, tmp_path):
    """30 robot processes (12 for CBBA, 24-48 tasks) against the in-process engine."""
    world = generate_mt(12, seed=7, graph=graph) if alg == "cbba" else generate(30, 30, seed=7, graph=graph)
    _check_matches_engine(world, alg, tmp_path, max_iterations=2000, timeout_s=240.0)


@pytest.mark.parametrize("algorithm,seed,graph", [("cbba", 0, "complete"), ("cbba", 1, "ring"),
                                                   ("learned-lstm", 2, "complete"),
                                                   ("learned-nam", 3, "ring"),
                                                   ("learned-reference", 4, "ring"),
                                                   ("learned-owners", 5, "disk")])
def test_mt_algorithms_match_in_process_engine(algorithm, seed, graph, tmp_path):
    """CBBA, the shipped learned bidders (NumPy inference in each robot process; the owner
    predictor on a sparse graph, over the starts each robot has heard) and their reference bidder."""
    _check_mt_matches(generate_mt(5, seed=seed, graph=graph), algorithm, tmp_path)


def _check_mt_matches(world, algorithm, tmp_path):
    eng = run_sync(world, algorithm, max_iterations=500)
    _, res = emulate(world, algorithm, tmp_path)
    assert res["status"] == ("converged" if eng.converged else "timeout")
    assert res["paths"] == [list(p) for p in eng.paths]
    assert res["iterations"] == eng.iterations


MT_ALGORITHMS = ("cbba", "learned-lstm", "learned-nam", "learned-st", "learned-hybrid", "learned-reference",
                 "learned-owners")


@pytest.mark.heavy
@pytest.mark.parametrize("graph,seed", [("complete", 10), ("ring", 11), ("disk", 12)])
@pytest.mark.parametrize("algorithm", MT_ALGORITHMS)
def test_mt_algorithms_match_in_process_engine_over_more_worlds(algorithm, graph, seed, tmp_path):
    _check_mt_matches(generate_mt(6, seed=seed, graph=graph), algorithm, tmp_path)


def test_max_iterations_is_a_timeout_with_the_engines_paths(tmp_path):
    world = generate(8, 8, seed=2, graph="ring")
    eng = run_sync(world, "cbaa", max_iterations=2)
    assert not eng.converged
    _, res = emulate(world, "cbaa", tmp_path, max_iterations=2)
    assert res["status"] == "timeout" and res["converged"] is False
    assert res["iterations"] == 2 and res["paths"] == [list(p) for p in eng.paths]
    # robots never ran past the cap
    assert all(r["last_iteration"] <= 2 for r in res["robots"])


class _Injecting(Emulation):
    """Publishes malformed frames on robot 0's bid key from a second session holding
    robot 0's credential (the router lets nobody else put there)."""

    injected = 0

    def _watch(self):
        good = wire.encode_bids({"v": 1, "alg": self.spec.algorithm, "run": self.run_id, "sender": 1,
                                 "round": 0, "fields": {"y": [0.0] * 5, "z": [0] * 5}}, 0)
        other = good.replace(self.run_id.encode(), b"x" * len(self.run_id))
        frames = [b"garbage", good[:-3], good,          # good: robot 1's frame on robot 0's key
                  other, b"SWRM" + bytes(200), good[:5] + b"\x09" + good[6:]]
        conf = make_config("client", self.router.robot_endpoints, (), str(self.security.robot_config(0)), True)
        with zenoh.open(conf) as s:
            for f in frames:
                s.put(self.keys.bids(0), f, congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(1.0)
        type(self).injected = len(frames)
        super()._watch()


def test_malformed_messages_are_dropped_and_counted(tmp_path):
    world = generate(5, 5, seed=4)
    eng = run_sync(world, "acalm")
    _, res = emulate(world, "acalm", tmp_path, cls=_Injecting)
    assert res["status"] == "converged"
    assert res["paths"] == [list(p) for p in eng.paths] and res["iterations"] == eng.iterations
    n = _Injecting.injected
    for r in res["robots"][1:]:                 # every neighbour of robot 0 got them
        assert r["messages_invalid"] >= n and r["messages_dropped"] >= n
    assert res["robots"][0]["messages_invalid"] == 0


class _Killing(Emulation):
    def _record_iteration(self, t, paths, got):
        if t == 1:
            os.kill(self.procs[3].pid, signal.SIGKILL)


def test_robot_killed_mid_run(tmp_path):
    world = generate(8, 8, seed=2, graph="ring")
    assert run_sync(world, "acalm").iterations > 3
    emu, res = emulate(world, "acalm", tmp_path, cls=_Killing, window=1)
    assert res["status"] == "failed" and res["converged"] is False
    assert "robot 3" in res["reason"]
    on_disk = json.loads((emu.folder / "results.json").read_text())
    assert on_disk["status"] == "failed" and "robot 3" in on_disk["reason"]
    assert on_disk["robots"][3]["exit_code"] == -signal.SIGKILL
    for r in on_disk["robots"]:
        assert _gone(r["pid"])


# -- through the command line ---------------------------------------------------------------

SCENARIO = """\
[run]
name = "emu_test"
seed = {seed}
mode = "sync"
max_iterations = 500
timeout_s = 60.0

[world]
variant = "st"
robots = {robots}
tasks = {robots}
side = 15.0

[algorithm]
name = "{alg}"

[network]
graph = "{graph}"
"""


def _scenario(tmp_path, robots=6, alg="acalm", graph="complete", seed=3) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(SCENARIO.format(robots=robots, alg=alg, graph=graph, seed=seed))
    return p


def test_cli_run_results_and_recording(tmp_path):
    from orchestrator.recording import read_recording
    from orchestrator.scenario import build_world, load_scenario
    sc_path = _scenario(tmp_path, graph="ring")
    out = tmp_path / "out"
    proc = subprocess.run(SWARM + ["run", str(sc_path), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "CONVERGED" in proc.stdout
    res = json.loads((out / "results.json").read_text())
    for key in ("paths", "cost", "optimal_cost", "iterations", "converged", "wall_s", "robots",
                "percent_optimality", "status", "algorithm", "engine", "matches_engine",
                "ready_s", "converge_s"):
        assert key in res, key
    for r in res["robots"]:
        assert set(r) >= {"id", "pid", "messages_sent", "messages_received", "messages_dropped"}
        assert r["messages_sent"] > 0 and r["messages_received"] > 0 and r["messages_dropped"] == 0
        assert r["final_state"] and 0 < r["peak_rss_kb"] < 200 * 1024
        assert _gone(r["pid"])
    world = build_world(load_scenario(sc_path))
    eng = run_sync(world, "acalm", params={"seed": 3})
    assert res["paths"] == [list(p) for p in eng.paths] and res["iterations"] == eng.iterations
    assert res["matches_engine"] and res["converged"] and res["status"] == "converged"
    assert res["cost"] == pytest.approx(world.team_cost(res["paths"]))
    assert res["optimal_cost"] <= res["cost"] + 1e-9 and 0 < res["percent_optimality"] <= 100
    assert (out / "scenario.toml").exists()
    import matplotlib.image
    png = matplotlib.image.imread(out / "allocation.png")      # the run's picture, read back
    assert res["allocation"] == str(out / "allocation.png") and png.shape[0] > 300 and png.shape[1] > 300
    assert png[..., :3].std() > 0.05        # not a blank canvas

    rec = read_recording(out / "recording.rrd")
    assert {"world/robots", "world/tasks", "world/allocation", "events"} <= set(rec["entities"])
    assert rec["iterations"] == list(range(1, res["iterations"] + 2))     # iterations + 1
    edges = {(a, b) for a, b, _ in world.allocation_edges(res["paths"])}
    assert set(rec["final_edges"]) == edges
    assert any("converged" in e for e in rec["events"])


def test_served_recording_outlives_the_run_for_serve_for(tmp_path):
    """--serve keeps the web viewer up after the summary (else the page dies with the
    process); --serve-for bounds it."""
    import urllib.request
    proc = subprocess.Popen(SWARM + ["run", str(_scenario(tmp_path)), "--out", str(tmp_path / "o"),
                                     "--quiet", "--serve-for", "4"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        m = _read_until(proc.stdout, r"serving the recording at (http://\S+) for 4 s", time.monotonic() + 90)
        t_served = time.monotonic()
        time.sleep(1.0)         # the run is over; the viewer must still answer
        with urllib.request.urlopen(m.group(1), timeout=10) as resp:
            assert resp.status == 200
        assert proc.wait(timeout=30) == 0
        assert 3.0 < time.monotonic() - t_served < 20
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_cli_bad_scenario_exits_2(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(SCENARIO.format(robots=4, alg="acalm", graph="complete", seed=0)
                 .replace("side = 15.0", "sidez = 15.0"))
    proc = subprocess.run(SWARM + ["run", str(p), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarm: error:")
    assert str(p) in lines[0] and "sidez" in lines[0]
    assert not (tmp_path / "o" / "results.json").exists()


def _read_until(stream, pattern: str, deadline: float) -> re.Match:
    seen = []
    while time.monotonic() < deadline:
        line = stream.readline()
        if not line:
            break
        seen.append(line)
        m = re.search(pattern, line)
        if m:
            return m
    raise AssertionError(f"no {pattern!r} in output:\n{''.join(seen)}")


def test_cli_robot_started_by_hand(tmp_path):
    sc_path = _scenario(tmp_path, robots=5)
    out = tmp_path / "out"
    orch = subprocess.Popen(SWARM + ["run", str(sc_path), "--out", str(out), "--spawn", "0-3",
                                     "--no-record"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    hand = None
    try:
        m = _read_until(orch.stderr, r"robot-agent (--config \S+) --run (\S+) --robot 4",
                        time.monotonic() + 30)
        hand = subprocess.Popen([sys.executable, "-m", "robot_agent", *m.group(1).split(),
                                 "--run", m.group(2), "--robot", "4"])
        stdout, _ = orch.communicate(timeout=90)
        assert orch.returncode == 0, stdout
        assert hand.wait(timeout=20) == 0
    finally:
        for p in (orch, hand):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "converged" and res["matches_engine"]
    assert res["robots"][4]["pid"] == hand.pid and res["robots"][4]["spawned"] is False


def test_cli_sigint_and_missing_robot_leave_nothing_behind(tmp_path):
    sc_path = _scenario(tmp_path, robots=5)
    out = tmp_path / "out"
    # SIGINT as a terminal delivers it, also when this suite runs in the background (where
    # the shell starts it with SIGINT ignored, and children inherit that)
    orch = subprocess.Popen(SWARM + ["run", str(sc_path), "--out", str(out), "--spawn", "0-3",
                                     "--no-record", "--ready-timeout", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        m = _read_until(orch.stderr, r"--run (\S+) --robot 4", time.monotonic() + 30)
        run_id = m.group(1)
        deadline = time.monotonic() + 30
        while len(_procs_with(f"--run {run_id} ")) < 4 and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)
        orch.send_signal(signal.SIGINT)
        orch.communicate(timeout=30)
    finally:
        if orch.poll() is None:
            orch.kill()
            orch.wait()
    assert orch.returncode == 130
    assert not _procs_with(run_id)
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "interrupted" and res["converged"] is False


@pytest.mark.heavy
def test_cli_ready_timeout_names_missing_robots(tmp_path):
    sc_path = _scenario(tmp_path, robots=4)
    out = tmp_path / "out"
    proc = subprocess.run(SWARM + ["run", str(sc_path), "--out", str(out), "--spawn", "0,1",
                                   "--no-record", "--ready-timeout", "4", "--quiet"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "failed" and "2, 3" in res["reason"]
    assert all(_gone(r["pid"]) for r in res["robots"] if r["pid"])


class _Pausing(Emulation):
    def _record_iteration(self, t, paths, got):
        if t == 1:
            os.kill(self.procs[2].pid, signal.SIGSTOP)


@pytest.mark.heavy
def test_hung_robot_is_a_timeout_that_names_it_and_leaves_nothing(tmp_path):
    world = generate(6, 6, seed=2, graph="ring")
    assert run_sync(world, "acalm").iterations > 3
    emu, res = emulate(world, "acalm", tmp_path, cls=_Pausing, window=1, timeout_s=4.0)
    assert res["status"] == "timeout" and res["converged"] is False
    assert "stopped processes: robots 2)" in res["reason"]
    assert res["robots"][2]["exit_code"] == -signal.SIGKILL


class _Vanishing(Emulation):
    def _watch(self):
        self._keep.pop().undeclare()        # the orchestrator's liveliness token goes away
        super()._watch()


def test_spawned_robots_carry_on_while_their_orchestrator_runs_without_its_token(tmp_path):
    """The orchestrator's token can vanish while it is only slow (a missed lease on a
    starved machine): robots it spawned keep going as long as it, their parent, runs."""
    world = generate(4, 4, seed=1)
    _, res = emulate(world, "acalm", tmp_path, cls=_Vanishing, timeout_s=20.0)
    assert res["status"] == "converged", res["reason"]
    assert res["paths"] == [list(p) for p in run_sync(world, "acalm").paths]
    assert all(r["exit_code"] == 0 for r in res["robots"])


@pytest.mark.heavy
def test_a_robot_started_by_hand_leaves_when_its_orchestrator_is_gone_for_good(tmp_path):
    """Without a parent to ask, a robot gives up ORCHESTRATOR_GRACE_S after its router
    (the killed orchestrator's embedded one) went away, with EXIT_ORCHESTRATOR_LOST."""
    from robot_agent.agent import EXIT_ORCHESTRATOR_LOST, ORCHESTRATOR_GRACE_S
    from orchestrator.supervisor import robot_agent_command
    scenario = tmp_path / "hand.toml"
    scenario.write_text('[run]\nname = "hand"\nmode = "async"\n[world]\nrobots = 2\ntasks = 2\n'
                        '[algorithm]\nname = "acalm"\n'          # the partition keeps the run going
                        '[[faults]]\nat = 0.0\nwhat = "partition"\ntargets = "halves"\nduration = 120.0\n')
    orch = subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", str(scenario), "--out",
                             str(tmp_path / "run"), "--spawn", "1", "--ready-timeout", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    command = None
    for line in orch.stdout:
        m = re.search(r"robot-agent --config (\S+) --run (\S+) --robot 0", line)
        if m:
            command = robot_agent_command() + ["--config", m.group(1), "--run", m.group(2), "--robot", "0"]
            break
    assert command, "swarm run printed no robot command"
    robot = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for line in orch.stdout:          # both robots in the run (a busy host may take a while)
        if "robots 2/2" in line:
            break
    time.sleep(1.0)
    os.kill(orch.pid, 9)
    orch.wait()
    t0 = time.monotonic()
    rc = robot.wait(timeout=ORCHESTRATOR_GRACE_S + 30)
    assert rc == EXIT_ORCHESTRATOR_LOST and time.monotonic() - t0 >= ORCHESTRATOR_GRACE_S - 5


@pytest.mark.slow
def test_robots_resend_their_final_state_until_confirmed(tmp_path):
    """A robot closes its session only once ctl/final lists it (a put still queued when a
    session closes can be lost on a loaded host); without that confirmation it re-publishes
    its final state and gives up after FINAL_ACK_S instead of hanging. Meanwhile it
    forgets no neighbour that exits: once stopped, its allocation is final."""
    class NoConfirmation(Emulation):
        def _publish(self, what, body):
            if what != "final":
                super()._publish(what, body)

    world = generate(5, 5, seed=4)
    for cls, confirmed in ((Emulation, True), (NoConfirmation, False)):
        emu, res = emulate(world, "cbaa", tmp_path / cls.__name__, cls=cls)
        assert res["status"] == "converged" and all(r["final_state"] for r in res["robots"])
        logs = [(tmp_path / cls.__name__ / "run-cbaa" / "logs" / f"robot-{i}.log").read_text()
                for i in range(5)]
        unconfirmed = ["final state not confirmed" in text for text in logs]
        assert unconfirmed == [not confirmed] * 5
        assert not any("lost (liveliness)" in text for text in logs)


def test_a_token_that_goes_just_before_the_stop_is_not_forgotten(tmp_path):
    """On a loaded link a neighbour's token can vanish ahead of the ``ctl/stop`` sent before
    it; a robot forgets a neighbour only once its token has been gone LOSS_GRACE_S, so here
    (robot 0 killed 0.1 s before the stop) no robot changes its final allocation."""
    class KillBeforeStop(Emulation):
        def _publish(self, what, body):
            if what == "stop" and self.supervisor.kill(0):
                time.sleep(0.1)
            super()._publish(what, body)

    world = generate(5, 5, seed=4)
    _, res = emulate(world, "cbaa", tmp_path, cls=KillBeforeStop)
    assert res["status"] == "converged" and res["stable_after_convergence"] is True
    logs = [(tmp_path / "run-cbaa" / "logs" / f"robot-{i}.log").read_text() for i in range(1, 5)]
    assert all(r["final_state"] for r in res["robots"][1:])
    assert not any("lost (liveliness)" in text for text in logs)


def test_an_unproven_optimum_gives_no_percent_optimality(tmp_path):
    """The summary's optimum has a time limit; when it stops the MILP, results.json says so
    (optimal_status) and percent optimality is left out rather than computed against an
    incumbent."""
    world = generate_mt(6, seed=5)
    _, res = emulate(world, "cbba", tmp_path, optimal_time_limit_s=0.01)
    assert res["status"] == "converged" and res["optimal_status"] == "time_limit"
    assert res["percent_optimality"] is None and res["optimal_cost"] is not None
    _, res = emulate(world, "cbba", tmp_path / "again")
    assert res["optimal_status"] == "optimal"
    assert res["percent_of_bound"] == pytest.approx(res["percent_optimality"])
    assert res["optimal_lower_bound"] == pytest.approx(res["optimal_cost"])


def test_a_zenoh_callback_keeps_the_python_thread_state_of_zenohs_thread():
    """``zenoh_callback``: samples from another session arrive on a thread Python did not
    start; its thread state (here: a ``threading.local`` value) lasts from one call to the
    next, instead of being made and destroyed for each sample."""
    import threading

    from orchestrator.router import free_tcp_port
    from robot_agent.net import zenoh_callback
    local, seen = threading.local(), []

    def on_sample(sample):
        # the kernel's thread id too: Zenoh ends and starts threads, and a new thread
        # may reuse an ended one's pthread id (with a thread state of its own, rightly)
        seen.append(((threading.get_ident(), threading.get_native_id()), getattr(local, "calls", 0)))
        local.calls = getattr(local, "calls", 0) + 1

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with zenoh.open(make_config("peer", listen=[endpoint], no_multicast_scouting=True)) as a, \
            zenoh.open(make_config("peer", connect=[endpoint], no_multicast_scouting=True)) as b:
        sub = b.declare_subscriber("zc/test", zenoh_callback(on_sample))
        deadline = time.monotonic() + 10        # until the subscription reaches a (busy host)
        while not seen and time.monotonic() < deadline:
            a.put("zc/test", b"x")
            time.sleep(0.05)
        first = len(seen)
        for _ in range(20):
            a.put("zc/test", b"x")
            time.sleep(0.01)
        deadline = time.monotonic() + 5
        while len(seen) < first + 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    assert first >= 1 and len(seen) >= first + 20
    assert all(ident != threading.get_ident() for (ident, _), _ in seen)      # Zenoh's threads
    per_thread = {}
    for ident, calls in seen:
        assert calls == per_thread.get(ident, 0), "the thread state was made anew"
        per_thread[ident] = calls + 1


def _thread_nice() -> dict[str, int]:
    """``name/tid`` -> niceness of this process's threads (one that ends meanwhile is left out)."""
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm") as fh:
                name = fh.read().strip()
            out[f"{name}/{tid}"] = os.getpriority(os.PRIO_PROCESS, int(tid))
        except OSError:
            continue
    return out


def test_the_embedded_routers_transmit_threads_run_nicer_once_a_link_is_up():
    """Zenoh names its transmit threads ``tx-N`` and starts them with the first link:
    ``yield_transmit`` finds them by that name (if Zenoh renamed them, this fails rather
    than the runs silently going back to waking every robot for a copy or two)."""
    from orchestrator.router import open_router
    router = open_router()
    before = _thread_nice()
    try:
        conf = make_config("client", connect=router.robot_endpoints, no_multicast_scouting=True)
        with zenoh.open(conf) as client:
            client.put("swarm/nice-test/x", b"up")
            changed = router.yield_transmit(10)
            assert changed and all(name.startswith("tx-") for name in changed)
            after = _thread_nice()
            own = os.getpriority(os.PRIO_PROCESS, 0)
            for thread, nice in after.items():
                if thread.split("/")[0].startswith("tx-"):
                    assert nice == min(19, own + 10), thread
                elif thread in before:
                    assert nice == before[thread], thread
    finally:
        for thread, nice in before.items():
            try:
                os.setpriority(os.PRIO_PROCESS, int(thread.rsplit("/", 1)[1]), nice)
            except OSError:
                pass
        router.close()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_a_copy_on_a_key_that_is_no_robots_is_queued_as_an_invalid_sender(mode):
    """A robot that hears everyone listens on ``robot/*/bids``: a copy on ``robot/x/bids``
    (no robot's key; reachable where the router enforces no policy) is queued as sender -1,
    which the agent counts as invalid, and its own looped-back bids are skipped, whether a
    callback (sync) or the pump (async) takes it."""
    from orchestrator.router import open_router
    from robot_agent.net import Keys
    from robot_agent.transport import BID, BIDS, Transport
    keys = Keys("foreign-key")
    router = open_router()
    try:
        conf = make_config("client", connect=router.robot_endpoints, no_multicast_scouting=True)
        with zenoh.open(conf) as s0, zenoh.open(conf) as s1:
            net = Transport(s0, keys.run, 0)
            net.declare_robot([0, 1, 2], 3, lossless=mode == "sync")
            time.sleep(0.5)
            s1.put(keys.bids("x"), b"forged")
            net.bid_pub.put(b"own")
            s1.put(keys.bids(1), b"frame")

            def senders():
                return [k for ev in list(net.pending) if ev[0] in (BID, BIDS)
                        for k in (ev[1] if ev[0] == BIDS else [ev[1]])]
            deadline = time.monotonic() + 5
            while len(senders()) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)
            assert senders() == [-1, 1]
            net.close()
    finally:
        router.close()
