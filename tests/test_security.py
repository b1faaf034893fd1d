"""Security of a run: authentication, TLS, least-privilege access control, bounded input.

Every attack runs as a real process with a real Zenoh session (``tests/attacker.py``),
started before any robot exists and going on through the run: an outsider without
credentials, an outsider holding a credential of another authority, an insider holding
robot 3's credential, and the observer. Each run must end as it would without them:
converged and equal to the in-process engine. The fuzz tests feed every ``ctl`` key and
the bid and state decoders bytes and JSON of every shape: nothing may raise but
``WireError`` (decoders) or nothing at all (control payloads).
"""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings, strategies as st

from orchestrator import credentials as C
from orchestrator.acl import policy
from orchestrator.runner import Emulation, EmulationSpec
from robot_agent.control import parse_control
from robot_agent.net import Keys
from swarm import algorithms, generate, generate_mt, wire
from swarm.engine import run_sync
from swarm.links import LinkTable

ROOT = Path(__file__).resolve().parents[1]
ATTACKER = [sys.executable, str(ROOT / "tests" / "attacker.py")]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


class _Attacked(Emulation):
    """A run with an attacker process started before the robots and left going while
    the robots wait for their start (1.5 s) and through the run."""

    attack = None          # emu -> extra attacker arguments
    duration = 6.0
    wait_for = None        # a line of the attacker's to wait for before the start

    def _spawn(self):
        ep = self.router.robot_endpoints[0]
        self.report = self.folder.parent / f"attack-{self.run_id}.json"
        cmd = ATTACKER + ["--connect", ep, "--run", self.run_id, "--robots", str(self.n),
                          "--tasks", str(self.world.n_tasks), "--alg", self.spec.algorithm,
                          "--duration", str(self.duration), "--report", str(self.report),
                          *type(self).attack(self)]
        self.attacker = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                         text=True, env=ENV)
        line = self.attacker.stdout.readline()
        assert line.strip() == "ready", line + self.attacker.stdout.read()
        super()._spawn()

    def _watch(self):
        time.sleep(1.5)
        if self.wait_for:            # e.g. until a flood is through
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and self.attacker.stdout.readline().strip() != self.wait_for:
                pass
        super()._watch()


def _attacked_run(tmp_path, attack, *, listen=(), robots=6, graph="ring", seed=3, alg="acalm",
                  mode="sync", duration=6.0, variant="st", wait_for=None):
    world = (generate(robots, robots, seed=seed, graph=graph) if variant == "st"
             else generate_mt(robots, seed=seed, graph=graph))
    cls = type("Attacked", (_Attacked,), {"attack": staticmethod(attack), "duration": duration,
                                          "wait_for": wait_for})
    spec = EmulationSpec(name="sec", algorithm=alg, out_dir=tmp_path / "run", record=False,
                         progress=False, timeout_s=90.0, listen=list(listen), mode=mode)
    emu = cls(world, spec)
    res = emu.execute()
    emu.attacker.wait(timeout=120)
    report = json.loads(emu.report.read_text())
    assert res["status"] == "converged", res["reason"]
    if mode == "sync":
        eng = run_sync(world, alg)
        assert res["paths"] == [list(p) for p in eng.paths] and res["iterations"] == eng.iterations
        assert res["matches_engine"] is True
    else:
        assert res["conflict_free"] and res["all_tasks_owned_by_live"]
    return emu, res, report


def _loopback_tls():
    from orchestrator.router import free_tcp_port
    return [f"tls/127.0.0.1:{free_tcp_port()}"]


@pytest.mark.multiprocess
@pytest.mark.slow
def test_an_outsider_without_credentials_cannot_connect_and_changes_nothing(tmp_path):
    _, res, report = _attacked_run(tmp_path, lambda emu: [])
    assert report["connected"] is False and not report["received"]
    assert res["invalid_states"] == 0
    assert all(r["messages_invalid"] == 0 for r in res["robots"])


@pytest.mark.heavy
@pytest.mark.multiprocess
def test_an_outsider_with_another_authoritys_credential_cannot_connect_over_tls(tmp_path):
    foreign = tmp_path / "foreign"

    def attack(emu):
        creds = C.issue(emu.n, "foreign", emu.spec.listen)      # same names, another authority
        C.write(creds, foreign, emu.router.robot_endpoints)
        return ["--config", str(foreign / "robot-3.json5")]
    _, res, report = _attacked_run(tmp_path, attack, listen=_loopback_tls())
    assert report["connected"] is False and not report["received"]
    assert res["invalid_states"] == 0
    assert all(r["messages_invalid"] == 0 for r in res["robots"])


@pytest.mark.heavy
@pytest.mark.multiprocess
def test_an_outsider_with_another_authoritys_credential_cannot_connect_on_loopback(tmp_path):
    """On the default loopback TCP router the password is what authenticates."""
    foreign = tmp_path / "foreign"

    def attack(emu):
        creds = C.issue(emu.n, "foreign", ())
        C.write(creds, foreign, emu.router.robot_endpoints)
        return ["--config", str(foreign / "robot-3.json5")]
    _, res, report = _attacked_run(tmp_path, attack)
    assert report["connected"] is False and not report["received"]


def _allowed_for_robot(i: int, neighbours) -> set[str]:
    return {f"robot/{k}/bids" for k in neighbours} | {"ctl/start", "ctl/horizon", "ctl/stop",
                                                       "ctl/links", "ctl/final"}


@pytest.mark.multiprocess
@pytest.mark.slow
def test_an_insider_with_robot_3s_credential_gets_nothing_else_and_changes_nothing(tmp_path):
    emu, res, report = _attacked_run(
        tmp_path, lambda emu: ["--config", str(emu.security.robot_config(3)), "--as-robot", "3"],
        listen=_loopback_tls())
    assert report["connected"] is True and report["rounds"] > 3
    nbrs = emu._neighbours[3]
    assert set(report["received"]) <= _allowed_for_robot(3, nbrs), report["received"]
    assert report["views"] == [3]                     # only its own view, never a forged one
    seen = {k for k, _ in report["liveliness"]}
    assert seen <= {f"alive/{j}" for j in range(emu.n)} | {"alive/orchestrator"}
    # its malformed and out-of-bounds frames on its own keys were dropped and counted
    assert all(res["robots"][k]["messages_invalid"] > 0 for k in nbrs)
    assert res["invalid_states"] > 0
    # and nothing it forged as another robot arrived anywhere
    assert all(res["robots"][k]["messages_invalid"] == 0 for k in range(emu.n)
               if k not in nbrs)


def _insider(emu):
    return ["--config", str(emu.security.robot_config(3)), "--as-robot", "3"]


@pytest.mark.heavy
@pytest.mark.multiprocess
@pytest.mark.parametrize("alg,graph,variant", [("cbaa", "random", "st"), ("gcaa", "complete", "st"),
                                               ("acalm", "disk", "st"), ("cbba", "ring", "mt")])
def test_an_insider_changes_nothing_over_more_worlds(alg, graph, variant, tmp_path):
    emu, res, report = _attacked_run(tmp_path, _insider, listen=_loopback_tls(), robots=12,
                                     graph=graph, seed=5, alg=alg, variant=variant, duration=10.0)
    assert set(report["received"]) <= _allowed_for_robot(3, emu._neighbours[3])
    assert report["views"] == [3]


@pytest.mark.heavy
@pytest.mark.multiprocess
@pytest.mark.parametrize("alg", ["acalm", "cbba"])
def test_an_insider_changes_nothing_in_async_mode(alg, tmp_path):
    emu, res, report = _attacked_run(tmp_path, _insider, robots=8, graph="ring", seed=2, alg=alg,
                                     mode="async", variant="st" if alg != "cbba" else "mt")
    assert set(report["received"]) <= _allowed_for_robot(3, emu._neighbours[3])


@pytest.mark.heavy
@pytest.mark.multiprocess
def test_outsiders_on_a_wildcard_tls_listener_cannot_connect(tmp_path):
    from orchestrator.router import free_tcp_port
    foreign = tmp_path / "foreign"

    def attack(emu):
        C.write(C.issue(emu.n, "foreign", ()), foreign, emu.router.robot_endpoints)
        return ["--config", str(foreign / "observer.json5")]
    _, res, report = _attacked_run(tmp_path, attack, listen=[f"tls/0.0.0.0:{free_tcp_port('0.0.0.0')}"],
                                   robots=10, graph="random")
    assert report["connected"] is False


@pytest.mark.heavy
@pytest.mark.multiprocess
def test_a_future_iteration_flood_leaves_robot_memory_as_it_was(tmp_path):
    """100 000 well-formed bid frames for iterations far ahead, on the insider's own key,
    before the start: its neighbours drop and count them, and their peak RSS stays within
    10 % of the same run without the flood."""
    world = generate(6, 6, seed=3, graph="ring")
    spec = EmulationSpec(name="calm", algorithm="acalm", out_dir=tmp_path / "calm", record=False,
                         progress=False, timeout_s=60.0)
    calm = Emulation(world, spec).execute()
    emu, res, report = _attacked_run(tmp_path, lambda emu: _insider(emu) + ["--flood", "100000"],
                                     duration=60.0, wait_for="flooded")
    assert report.get("flooded") == 100_000
    nbrs = emu._neighbours[3]
    for k in nbrs:
        assert res["robots"][k]["messages_invalid"] >= 100_000
        assert res["robots"][k]["peak_rss_kb"] <= 1.10 * calm["robots"][k]["peak_rss_kb"]


@pytest.mark.multiprocess
@pytest.mark.slow
def test_the_observer_watches_live_and_cannot_put(tmp_path):
    emu, res, report = _attacked_run(
        tmp_path, lambda emu: ["--config", str(emu.security.client_config("observer"))],
        listen=_loopback_tls())
    assert report["connected"] is True
    got = report["received"]
    assert any(k.endswith("/state") for k in got) and any(k.endswith("/bids") for k in got)
    assert "ctl/start" in got
    assert report["views"] == []
    assert res["invalid_states"] == 0
    assert all(r["messages_invalid"] == 0 for r in res["robots"])


# -- the command line -------------------------------------------------------------------

SCENARIO = ('[run]\nname = "sec"\nseed = 1\n[world]\nrobots = 4\ntasks = 4\n'
            '[algorithm]\nname = "acalm"\n')


def _swarm(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "swarm.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=ENV)


def test_plain_tcp_beyond_loopback_is_refused_in_one_line(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO)
    for flag, ep in (("--listen", "tcp/0.0.0.0:7447"), ("--connect", "tcp/192.0.2.1:7447"),
                     ("--listen", "udp/10.0.0.1:7447")):
        p = _swarm("run", str(sc), "--out", str(tmp_path / "o"), flag, ep)
        assert p.returncode == 2
        assert p.stderr.count("\n") == 1 and "must be TLS" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.multiprocess
def test_insecure_warns_and_runs_without_credentials(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO)
    from orchestrator.router import free_tcp_port
    p = _swarm("run", str(sc), "--out", str(tmp_path / "o"), "--no-record", "--quiet",
               "--listen", f"tcp/0.0.0.0:{free_tcp_port('0.0.0.0')}", "--insecure")
    assert p.returncode == 0, p.stderr
    assert "--insecure: no authentication" in p.stderr
    assert not (tmp_path / "o" / "credentials").exists()


@pytest.mark.multiprocess
def test_a_run_writes_its_credentials_private_and_complete(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO)
    p = _swarm("run", str(sc), "--out", str(tmp_path / "o"), "--no-record", "--quiet")
    assert p.returncode == 0, p.stderr
    folder = tmp_path / "o" / "credentials"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    names = [f"robot-{i}" for i in range(4)] + ["orchestrator", "observer"]
    for f in folder.iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    ca = (folder / "ca.pem").read_text()
    assert ca.count("BEGIN CERTIFICATE") == 1 and "PRIVATE" not in ca
    assert not (folder / "ca.key.pem").exists()        # a run's own authority signs no more
    keys = set()
    for n in names:
        zenoh.Config.from_file(str(folder / f"{n}.json5"))     # a complete client configuration
        ident = C.read_client_config(folder / f"{n}.json5")
        assert ident.name == n
        keys.add(ident.key_pem)
    assert len(keys) == len(names)                     # one key per identity


@pytest.mark.heavy
@pytest.mark.multiprocess
def test_provisioned_credentials_serve_a_run_and_robots_started_by_hand(tmp_path):
    """`swarm credentials DIR` ahead of the run; a hand-started robot uses its file."""
    from orchestrator.router import free_tcp_port
    port = free_tcp_port()
    d = tmp_path / "creds"
    p = _swarm("credentials", str(d), "--robots", "4", "--connect", f"tls/127.0.0.1:{port}")
    assert p.returncode == 0, p.stderr
    assert (d / "ca.key.pem").exists() and (d / "robot-3.json5").exists()
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO)
    orch = subprocess.Popen([sys.executable, "-m", "swarm.cli", "run", str(sc), "--out", str(tmp_path / "o"),
                             "--no-record", "--spawn", "0-2", "--listen", f"tls/127.0.0.1:{port}",
                             "--credentials", str(d)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV)
    hand = None
    try:
        deadline = time.monotonic() + 60
        m = None
        while m is None and time.monotonic() < deadline:
            line = orch.stderr.readline()
            if not line:
                break
            m = re.search(r"robot-agent --config (\S+) --run (\S+) --robot 3", line)
        assert m, "no hand-start command"
        # the provisioned file, made before the run, is all robot 3 needs
        hand = subprocess.Popen([sys.executable, "-m", "robot_agent", "--config", str(d / "robot-3.json5"),
                                 "--run", m.group(2), "--robot", "3"], env=ENV)
        out, err = orch.communicate(timeout=90)
        assert orch.returncode == 0, out + err
        assert hand.wait(timeout=20) == 0
    finally:
        for q in (orch, hand):
            if q is not None and q.poll() is None:
                q.kill()
                q.wait()
    res = json.loads((tmp_path / "o" / "results.json").read_text())
    assert res["status"] == "converged" and res["matches_engine"]


def test_the_router_configuration_for_connect_is_loadable_and_denies_strangers(tmp_path):
    """What `swarm run --connect` writes for the user's router is a working router
    configuration: a session without credentials is refused by it."""
    from orchestrator import security
    from orchestrator.router import free_tcp_port
    port = free_tcp_port()
    keys = Keys("sec-1")
    sec = security.prepare(keys, [[1], [0]], tmp_path / "credentials", listen=[],
                           connect=[f"tls/127.0.0.1:{port}"])
    path = tmp_path / "credentials" / "router.json5"
    assert any("depends on your router loading" in n for n in sec.notes)
    conf = zenoh.Config.from_file(str(path))
    conf.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    with zenoh.open(conf):
        stranger = zenoh.Config()
        stranger.insert_json5("mode", '"client"')
        stranger.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
        with pytest.raises(zenoh.ZError):
            zenoh.open(stranger)
        with zenoh.open(zenoh.Config.from_file(str(sec.client_config("orchestrator")))) as s:
            assert s.info.routers_zid()


def test_credentials_for_120_robots_take_under_two_seconds(tmp_path):
    t0 = time.perf_counter()
    creds = C.issue(120, "big", ["tls/0.0.0.0:7447"])
    C.write(creds, tmp_path / "c", ["tls/example:7447"])
    assert time.perf_counter() - t0 < 2.0
    assert len(list((tmp_path / "c").glob("robot-*.json5"))) == 120


def test_the_policy_names_every_identity_once_and_denies_by_default():
    keys = Keys("r-1")
    pol = policy(keys, [[1], [0, 2], [1]])
    assert pol["default_permission"] == "deny"
    users = [u for s in pol["subjects"] for u in s["usernames"]]
    assert users == ["robot-0", "robot-1", "robot-2", "observer"]
    ids = [r["id"] for r in pol["rules"]]
    assert len(ids) == len(set(ids))
    put_keys = {k for r in pol["rules"] if "put" in r["messages"] and r["flows"] == ["ingress"]
                for k in r["key_exprs"]}
    assert put_keys == {keys.bids(i) for i in range(3)} | {keys.state(i) for i in range(3)}


# -- fuzz: control payloads and frames never raise ---------------------------------------

CTL = ("start", "horizon", "stop", "links", "final", "arrivals", "view/0", "other")
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8)
    | st.sampled_from([1e400, -1e400, 2**64, -1, "3->5", "*->*", "x->y"]),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(
        st.sampled_from(["horizon", "down", "retune", "robots", "reason", "drop", "delay_ms",
                         "reorder_window", "down", "delay_kind", "stage", "x"]), children, max_size=4),
    max_leaves=12)


def _check_control(what: str, payload: bytes) -> None:
    out = parse_control(f"swarm/r/ctl/{what}", payload, 1)
    if out is not None and out[0] == "links":
        # what the robot then does with it must not raise either
        LinkTable.from_config({}, seed=0).apply_state(out[1], [(0, 1), (2, 1)])
    if out is not None and out[0] in ("start", "horizon", "arrivals"):
        assert isinstance(out[1], int) and 0 <= out[1] < 2**32


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(CTL), json_values)
def test_fuzz_control_json(what, value):
    _check_control(what, json.dumps(value).encode())


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(CTL), st.binary(max_size=64))
def test_fuzz_control_bytes(what, payload):
    _check_control(what, payload)


def test_control_known_attacks():
    for what in CTL:
        for body in (b'{"horizon": 1e400}', b'{"horizon": -1}', b'{"horizon": true}', b"[" * 100000,
                     b'{"down": [[0, 1e400]]}', b'{"retune": [["0->1", {"reorder_window": 1e400}]]}',
                     b'{"retune": [["0->1", {"drop": 7}]]}', b"\xff\xfe", b"x" * (2 << 20)):
            _check_control(what, body)
    assert parse_control("a/ctl/horizon", b'{"horizon": 7}', 0) == ("horizon", 7)
    assert parse_control("a/ctl/arrivals", b'{"stage": 2}', 0) == ("arrivals", 2)
    for bad in (b'{"stage": -1}', b'{"stage": true}', b'{"stage": 1e400}', b'{"stage": "2"}', b"{}"):
        assert parse_control("a/ctl/arrivals", bad, 0) is None


def _valid_frames():
    alg = algorithms.get("acalm")
    schema = alg.message_schema(3, 3, 1)
    fields = {n: np.zeros(shape, dtype=dtype) for n, (dtype, shape) in schema.items()}
    bids = wire.encode_bids({"alg": "acalm", "run": "r", "sender": 1, "round": 2, "fields": fields}, 4)
    state = wire.encode_state(run="r", alg="acalm", sender=1, iteration=3, round=3, path=[0],
                              counters={}, ckey=b"k", y=[1.0, 2.0, 3.0])
    return schema, bids, state


@settings(max_examples=500, deadline=None)
@given(st.integers(0, 2000), st.integers(0, 255), st.integers(0, 3), st.binary(max_size=16))
def test_fuzz_frame_decoders(pos, byte, which, tail):
    schema, bids, state = _valid_frames()
    base = (bids, state)[which % 2]
    buf = bytearray(base)
    if which < 2:
        buf[pos % len(buf)] = byte                      # one byte changed
    else:
        buf = buf[: pos % len(buf)] + tail              # truncated, with garbage after
    for decode in (lambda b: wire.decode_bids(b, run="r", alg="acalm", sender=1, schema=schema),
                   lambda b: wire.decode_state(b, run="r", sender=1),
                   lambda b: wire.BidLayout(run="r", alg="acalm", schema=schema).check(b, 1)):
        try:
            decode(bytes(buf))
        except wire.WireError:
            pass


# -- every rule of the policy, on a real router -------------------------------------------

@pytest.fixture(params=["tcp", "tls"])
def secured_router(request, tmp_path):
    """The run's router (as `swarm run` opens it) for 3 robots on a line 0 - 1 - 2, and
    a session factory for the run's identities."""
    from orchestrator import security
    from orchestrator.router import free_tcp_port, open_router
    keys = Keys("acl-1")
    listen = [f"{request.param}/127.0.0.1:{free_tcp_port()}"]
    sec = security.prepare(keys, [[1], [0, 2], [1]], tmp_path / "credentials", listen=listen, connect=[])
    router = open_router((), listen, security=sec)
    sec.write_clients(router.robot_endpoints)
    opened = []

    def session(name):
        s = zenoh.open(zenoh.Config.from_file(str(sec.client_config(name))))
        opened.append(s)
        return s
    try:
        yield keys, router.session, session
    finally:
        for s in opened:
            s.close()
        router.close()


def _collect(session, key):
    got = []
    sub = session.declare_subscriber(key, lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    return got, sub


def _tokens(session, key):
    got = []
    sub = session.liveliness().declare_subscriber(
        key, lambda s: got.append((str(s.key_expr).rsplit("/", 1)[1], s.kind == zenoh.SampleKind.PUT)),
        history=True)
    return got, sub


def test_every_rule_of_the_policy_holds_on_a_real_router(secured_router):
    keys, orch, session = secured_router
    r0, r1, r2, obs = session("robot-0"), session("robot-1"), session("robot-2"), session("observer")
    at_orch, _s1 = _collect(orch, f"{keys.prefix}/**")
    at_r0, _s2 = _collect(r0, keys.bids(1))
    at_r0_ctl, _s3 = _collect(r0, keys.ctl("**"))
    at_r2_all, _s4 = _collect(r2, f"{keys.prefix}/**")          # denied: not its keys
    at_r2_b0, _s5 = _collect(r2, keys.bids(0))                  # denied: not a neighbour
    at_r2_b1, _s7 = _collect(r2, keys.bids(1))                  # its neighbour: allowed
    at_obs, _s6 = _collect(obs, f"{keys.prefix}/**")
    views = orch.declare_queryable(keys.view("*"), lambda q: q.reply(q.key_expr, b"real"))
    orch_token = orch.liveliness().declare_token(keys.orchestrator_alive)
    tok_r0, _l1 = _tokens(r0, f"{keys.prefix}/alive/*")
    tok_obs, _l2 = _tokens(obs, f"{keys.prefix}/alive/*")
    tok_orch, _l3 = _tokens(orch, f"{keys.prefix}/alive/*")
    time.sleep(0.5)
    good = [r0.liveliness().declare_token(keys.alive(0)), r1.liveliness().declare_token(keys.alive(1))]
    bad = [r2.liveliness().declare_token(keys.alive(0)), r2.liveliness().declare_token(keys.orchestrator_alive),
           obs.liveliness().declare_token(keys.alive(2))]
    evil = r2.declare_queryable(keys.view("*"), lambda q: q.reply(q.key_expr, b"evil"))
    time.sleep(0.5)
    r1.put(keys.bids(1), b"r1-bids")
    r1.put(keys.state(1), b"r1-state")
    for s, who in ((r2, "r2"), (obs, "obs")):                   # none of these may arrive
        for k in (keys.bids(1), keys.state(1), keys.ctl("stop"), keys.ctl("start"), keys.ctl("links"),
                  keys.bids(0), keys.state(0)):
            s.put(k, f"{who}-forged".encode())
    orch.put(keys.ctl("start"), b"orch-start")
    time.sleep(1.0)

    def payloads(got):
        return {p for _, p in got}
    # the orchestrator (the router's own session) gets robot 1's puts, nothing forged
    assert payloads(at_orch) == {b"r1-bids", b"r1-state", b"orch-start"}
    # robot 0 gets its neighbour's bids and control, nothing forged
    assert payloads(at_r0) == {b"r1-bids"} and payloads(at_r0_ctl) == {b"orch-start"}
    # robot 2's subscriptions beyond its rights were refused: from others it got only
    # its neighbour's bids (its own puts come back to its own subscribers inside its
    # session, never through the router)
    assert payloads(at_r2_all) == {b"r2-forged", b"r1-bids"} and payloads(at_r2_b0) == {b"r2-forged"}
    assert payloads(at_r2_b1) - {b"r2-forged"} == {b"r1-bids"}
    # the observer sees the run and its own puts went nowhere else
    assert payloads(at_obs) - {b"obs-forged"} == {b"r1-bids", b"r1-state", b"orch-start"}
    # tokens: robot i declares only alive/i; nobody but the orchestrator holds its token
    seen0 = {k for k, up in tok_r0 if up}
    assert seen0 == {"orchestrator", "0", "1"}
    assert {k for k, up in tok_obs if up} == {"orchestrator", "0", "1", "2"}    # 2: its own, local
    assert {k for k, up in tok_orch if up} == {"orchestrator", "0", "1"}
    good[0].undeclare()              # robot 0 goes: no token of robot 2's keeps it alive
    time.sleep(0.5)
    assert ("0", False) in tok_orch and ("0", False) in tok_obs
    # views: robot i gets only its own, and only the orchestrator's answer
    def ask(s, i):      # every answer: both answer on one key, and consolidation would keep one
        return [r.ok.payload.to_bytes() for r in s.get(keys.view(i), timeout=2.0,
                                                       consolidation=zenoh.ConsolidationMode.NONE)
                if r.ok is not None]
    assert ask(r0, 0) == [b"real"] and ask(r1, 1) == [b"real"]     # robot 2's queryable refused
    assert b"real" in ask(r2, 2)
    assert b"real" not in ask(r2, 0) and ask(obs, 1) == []   # (robot 2 may ask its own queryable)
    for ent in good[1:] + bad + [evil, views, orch_token]:
        ent.undeclare()


@pytest.mark.heavy
@pytest.mark.multiprocess
def test_a_run_through_your_own_router_configured_ahead(tmp_path):
    """`swarm credentials DIR` writes DIR/router.json5; a router started with it serves
    `swarm run --connect ... --credentials DIR` and refuses a stranger."""
    from orchestrator.router import free_tcp_port
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    d = tmp_path / "creds"
    assert _swarm("credentials", str(d), "--robots", "4", "--connect", ep).returncode == 0
    router = subprocess.Popen([sys.executable, "-c", "import sys, time, zenoh\n"
                               "with zenoh.open(zenoh.Config.from_file(sys.argv[1])):\n"
                               "    print('up', flush=True); time.sleep(120)", str(d / "router.json5")],
                              stdout=subprocess.PIPE, text=True, env=ENV)
    try:
        assert router.stdout.readline().strip() == "up"
        stranger = zenoh.Config()
        stranger.insert_json5("mode", '"client"')
        stranger.insert_json5("connect/endpoints", json.dumps([ep]))
        with pytest.raises(zenoh.ZError):
            zenoh.open(stranger)
        sc = tmp_path / "s.toml"
        sc.write_text(SCENARIO)
        p = _swarm("run", str(sc), "--out", str(tmp_path / "o"), "--no-record", "--quiet",
                   "--connect", ep, "--credentials", str(d))
        assert p.returncode == 0, p.stderr
        assert "depends on your router loading" in p.stderr
        assert (tmp_path / "o" / "credentials" / "router.json5").exists()
        res = json.loads((tmp_path / "o" / "results.json").read_text())
        assert res["status"] == "converged" and res["matches_engine"]
    finally:
        router.kill()
        router.wait()


def test_the_orchestrator_keeps_only_states_of_the_robot_the_key_names_within_the_horizon():
    from orchestrator.runner import plausible_state
    frame = wire.encode_state(run="r", alg="acalm", sender=3, iteration=6, round=6, path=[0],
                              counters={}, ckey=b"k")
    with pytest.raises(wire.WireError):
        wire.decode_state(frame, run="r", sender=5)           # robot 3's frame on robot 5's key
    f = wire.decode_state(frame, run="r", sender=3)
    assert plausible_state(f, "sync", horizon=5)            # iteration t + 1 <= horizon + 1
    assert not plausible_state(f, "sync", horizon=4)
    assert plausible_state(f, "async", horizon=0)           # async states carry activations
    far = wire.decode_state(wire.encode_state(run="r", alg="acalm", sender=3, iteration=2**32 - 1,
                                              round=0, path=[], counters={}), run="r", sender=3)
    assert not plausible_state(far, "sync", horizon=10**6)


def test_a_robot_hearing_everyone_takes_each_copy_once_through_a_secured_router(tmp_path):
    """On a secured router a robot that hears everyone holds one bid subscription, the
    wildcard, and no exact ones (a ring per key would hold on to received batches); the
    policy lets a neighbour's copy through to it once."""
    from orchestrator import security
    from orchestrator.router import open_router
    from robot_agent.transport import BID, Transport
    keys = Keys("acl-wildcard")
    sec = security.prepare(keys, [[1, 2], [0, 2], [0, 1]], tmp_path / "credentials", listen=[], connect=[])
    router = open_router((), [], security=sec)
    sec.write_clients(router.robot_endpoints)
    try:
        with zenoh.open(zenoh.Config.from_file(str(sec.client_config("robot-0")))) as s0, \
                zenoh.open(zenoh.Config.from_file(str(sec.client_config("robot-1")))) as s1:
            net = Transport(s0, keys.run, 0)
            net.declare_robot([0, 1, 2], 3)
            bid_subscriptions = {str(x.key_expr) for x in net._keep
                                 if isinstance(x, zenoh.Subscriber) and str(x.key_expr).endswith("/bids")}
            assert bid_subscriptions == {keys.bids("*")}
            pub = s1.declare_publisher(keys.bids(1))
            time.sleep(0.5)
            pub.put(b"frame")
            deadline = time.monotonic() + 5
            while not any(ev[0] == BID for ev in net.pending) and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)
            assert [sender for kind, sender, _ in net.pending if kind == BID] == [1]
            net.close()
    finally:
        router.close()
