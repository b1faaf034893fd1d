"""Across machines: robots on separate hosts, emulated with network namespaces.

Two namespaces ("hosts"), each joined to the root namespace by a veth pair with its
own /30 subnet. The orchestrator runs in the root namespace and listens over TLS on the
two root-side addresses; robots 0-1 are spawned locally, robots 2-3 run inside host A and
4-5 inside host B, started by hand with the command `swarm run` prints, `robot-agent
--config <run>/credentials/robot-<i>.json5` (their own credential: certificate, key,
password), plus `--connect tls/<root side>:PORT` for the address their host reaches,
exactly as a user would on other machines. The run must converge and equal the
in-process engine; a robot of host A without a credential is refused. Skipped cleanly
where namespaces cannot be made (not root, no iproute2, no permission).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.multiprocess

TAG = f"sw{os.getpid() % 100000}"
HOSTS = {"a": ("10.231.71.1", "10.231.71.2"), "b": ("10.231.72.1", "10.231.72.2")}


def _ip(*args, ns: str | None = None, check: bool = True):
    cmd = (["ip", "netns", "exec", ns] if ns else []) + ["ip", *args]
    return subprocess.run(cmd, check=check, capture_output=True, text=True, timeout=20)


@pytest.fixture
def hosts():
    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("network namespaces need root and iproute2")
    made = []
    try:
        for name, (root_addr, host_addr) in HOSTS.items():
            ns, veth = f"{TAG}{name}", f"{TAG}{name}r"
            probe = subprocess.run(["ip", "netns", "add", ns], capture_output=True, text=True)
            if probe.returncode != 0:
                pytest.skip(f"cannot create a network namespace: {probe.stderr.strip()}")
            made.append(ns)
            _ip("link", "add", veth, "type", "veth", "peer", "name", f"{TAG}{name}h")
            _ip("link", "set", f"{TAG}{name}h", "netns", ns)
            _ip("addr", "add", f"{root_addr}/30", "dev", veth)
            _ip("link", "set", veth, "up")
            _ip("addr", "add", f"{host_addr}/30", "dev", f"{TAG}{name}h", ns=ns)
            _ip("link", "set", f"{TAG}{name}h", "up", ns=ns)
            _ip("link", "set", "lo", "up", ns=ns)
        yield {name: f"{TAG}{name}" for name in HOSTS}
    finally:
        for name in HOSTS:
            subprocess.run(["ip", "link", "del", f"{TAG}{name}r"], capture_output=True)
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _free_port(addr: str) -> int:
    with socket.socket() as s:
        s.bind((addr, 0))
        return s.getsockname()[1]


def test_robots_on_other_hosts_join_the_same_run(hosts, tmp_path):
    scenario = tmp_path / "hosts.toml"
    scenario.write_text('[run]\nname = "hosts"\nseed = 4\nmode = "sync"\n'
                        '[world]\nvariant = "st"\nrobots = 6\n[algorithm]\nname = "acalm"\n'
                        '[network]\ngraph = "ring"\n')
    out = tmp_path / "out"
    ports = {name: _free_port(root) for name, (root, _) in HOSTS.items()}
    listen = [a for name, (root, _) in HOSTS.items() for a in ("--listen", f"tls/{root}:{ports[name]}")]
    orch = subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", str(scenario), "--out", str(out),
                             "--spawn", "0-1", "--no-record", *listen],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    hand = []
    try:
        deadline = time.monotonic() + 60
        configs, run_id = {}, None
        while time.monotonic() < deadline and len(configs) < 4:
            line = orch.stderr.readline()
            if not line:
                break
            m = re.search(r"robot-agent --config (\S+) --run (\S+) --robot (\d+)", line)
            if m:
                configs[int(m.group(3))], run_id = m.group(1), m.group(2)
        assert sorted(configs) == [2, 3, 4, 5], "the orchestrator did not print the hand-start commands"
        root_a = HOSTS["a"][0]
        stranger = subprocess.run(
            ["ip", "netns", "exec", hosts["a"], sys.executable, "-m", "robot_agent", "--connect",
             f"tls/{root_a}:{ports['a']}", "--run", run_id, "--robot", "2", "--view-timeout", "3"],
            capture_output=True, text=True, timeout=60)
        assert stranger.returncode == 5, stranger.stderr      # no credential: no session
        for name, robots in (("a", (2, 3)), ("b", (4, 5))):
            root_addr = HOSTS[name][0]
            for i in robots:
                hand.append(subprocess.Popen(
                    ["ip", "netns", "exec", hosts[name], sys.executable, "-m", "robot_agent",
                     "--config", configs[i], "--connect", f"tls/{root_addr}:{ports[name]}",
                     "--run", run_id, "--robot", str(i)],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        stdout, stderr = orch.communicate(timeout=120)
        assert orch.returncode == 0, stdout + stderr
        for p in hand:
            assert p.wait(timeout=30) == 0
    finally:
        for p in [orch, *hand]:
            if p.poll() is None:
                p.kill()
                p.wait()
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "converged" and res["matches_engine"]
    assert [r["spawned"] for r in res["robots"]] == [True, True, False, False, False, False]
    assert all(r["messages_received"] > 0 for r in res["robots"])
