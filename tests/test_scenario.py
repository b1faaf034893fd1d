"""Scenario files: every shipped file loads, every kind of mistake is a clear error."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from orchestrator.scenario import (
    FaultSpec, ScenarioError, build_world, dump_toml, load_scenario, parse_override,
    resolved_dict, scenario_from_dict,
)
from swarm.algorithms import names as algorithm_names
from swarm.world import World, generate, generate_mt

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
SCENARIO_FILES = sorted(SCENARIOS.glob("*.toml"))

MINIMAL = '[world]\nrobots = 4\n\n[algorithm]\nname = "acalm"\n'


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def error_of(tmp_path: Path, text: str) -> str:
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert str(p) in msg, msg
    return msg


# -- the shipped files ---------------------------------------------------------------------

def test_shipped_files_exist():
    names = {p.name for p in SCENARIO_FILES}
    expected = {"demo.toml", "mt_cbba.toml", "disk_acalm.toml"}
    expected |= {f"st_{n}.toml" for n in (5, 15, 30, 45, 60, 120)}
    expected |= {f"{a}.toml" for a in ("cbaa", "gcaa", "acalm", "cbba")}
    assert expected <= names


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=[p.name for p in SCENARIO_FILES])
def test_every_shipped_scenario_loads_and_builds(path):
    sc = load_scenario(path)
    assert sc.algorithm.name in algorithm_names()
    world = build_world(sc)
    assert world.n_robots >= 1 and world.variant == sc.world.variant
    # Resolved round trip: the same resolved dict and the same world.
    again = scenario_from_dict(tomllib.loads(dump_toml(resolved_dict(sc))), str(path), path=path)
    assert resolved_dict(again) == resolved_dict(sc)
    w2 = build_world(again)
    assert np.array_equal(w2.robots, world.robots) and np.array_equal(w2.tasks, world.tasks)


def test_thesis_sizes_and_kinds():
    for n in (5, 15, 30, 45, 60, 120):
        sc = load_scenario(SCENARIOS / f"st_{n}.toml")
        assert (sc.world.robots, sc.world.variant, sc.algorithm.name, sc.network.graph) == \
            (n, "st", "acalm", "complete")
        w = build_world(sc)
        assert w.n_tasks == n and float(w.robots.max()) <= 15.0
    mt = load_scenario(SCENARIOS / "mt_cbba.toml")
    w = build_world(mt)
    assert (w.variant, w.n_robots, w.max_tasks, mt.algorithm.name) == ("mt", 10, 4, "cbba")
    assert 20 <= w.n_tasks <= 40
    disk = build_world(load_scenario(SCENARIOS / "disk_acalm.toml"))
    assert not disk.is_complete_graph
    demo = load_scenario(SCENARIOS / "demo.toml")
    assert (demo.run.mode, demo.algorithm.name, demo.network.graph) == ("sync", "acalm", "complete")
    assert 10 <= demo.world.robots <= 20


def test_readme_example_loads():
    text = (SCENARIOS / "README.md").read_text()
    block = re.search(r"## A complete example\n\n```toml\n(.*?)```", text, re.S).group(1)
    sc = scenario_from_dict(tomllib.loads(block), "README example")
    assert build_world(sc).n_tasks == 12


# -- defaults and values ----------------------------------------------------------------

def test_defaults(tmp_path):
    sc = load_scenario(write(tmp_path, MINIMAL, "mini.toml"))
    assert sc.run.name == "mini" and sc.run.seed == 0 and sc.run.mode == "sync"
    assert sc.run.max_iterations == 10000 and sc.run.timeout_s == 120.0
    assert sc.run.optimal_time_limit_s == 60.0
    assert sc.network.graph == "complete" and sc.links.drop == 0 and sc.links.ideal
    assert sc.faults == [] and sc.record.rrd is None
    r = resolved_dict(sc)
    assert r["world"] == {"variant": "st", "robots": 4, "tasks": 4, "side": 15.0, "max_tasks": 1}
    assert r["links"] == {"drop": 0.0, "delay_ms": 0.0, "jitter_ms": 0.0, "duplicate": 0.0,
                          "reorder_window": 0, "delay_kind": "constant", "rate_per_s": 0.0}
    assert sc.rrd_path("runs/x") == Path("runs/x/recording.rrd")
    assert sc.run_folder("o", run_id="mini-1") == Path("o")
    assert sc.run_folder(run_id="mini-20261216-101010-a1b2c3") == Path("runs/mini-20261216-101010-a1b2c3")


def test_links_faults_and_overrides(tmp_path):
    sc = load_scenario(SCENARIOS / "lossy_async.toml")
    assert sc.run.mode == "async" and sc.links.drop == 0.1
    assert sc.links.for_link(3, 5).drop == 0.5
    assert sc.links.for_link(2, 7).delay_ms == 80.0 and sc.links.for_link(2, 7).drop == 0.1
    kinds = [f.what for f in sc.faults]
    assert kinds == ["crash", "partition", "link"]
    assert sc.faults[0].targets == (4,) and sc.faults[0].duration == 1.5
    assert sc.faults[1].groups(12) == [list(range(6)), list(range(6, 12))]
    assert sc.faults[2].targets == ("0->1", "1->0") and sc.faults[2].link == {"drop": 1.0}
    assert FaultSpec(0.0, "partition", "isolate:3").groups(5) == [[3], [0, 1, 2, 4]]
    assert FaultSpec(0.0, "partition", ((0, 1),)).groups(4) == [[0, 1], [2, 3]]
    cut = set(FaultSpec(0.0, "partition", "halves").cut_links(4))
    assert cut == {(a, b) for a in range(4) for b in range(4) if (a < 2) != (b < 2)}
    bridge = set(FaultSpec(0.0, "partition", "bridge").cut_links(4))
    assert bridge == cut - {(1, 2), (2, 1)}
    group = {0: 0, 1: 1, 2: 1, 3: 2}          # (0,), (1, 2) and the rest, (3,)
    assert set(FaultSpec(0.0, "partition", ((0,), (1, 2))).cut_links(4)) == \
        {(a, b) for a in range(4) for b in range(4) if group[a] != group[b]}
    assert not sc.links.ideal and load_scenario(SCENARIOS / "demo.toml").links.ideal
    # The same lookup as the link models the robots run.
    table = sc.links.link_table(seed=sc.run.seed)
    for a in range(12):
        for b in range(12):
            if a != b:
                mine, theirs = sc.links.for_link(a, b), table.spec(a, b)
                assert all(getattr(mine, k) == getattr(theirs, k) for k in
                           ("drop", "delay_ms", "jitter_ms", "duplicate", "reorder_window",
                            "delay_kind", "rate_per_s")), (a, b)
    # CLI-style overrides, dotted or nested.
    sc = load_scenario(SCENARIOS / "demo.toml",
                       overrides={"run.seed": 9, "world": {"robots": 6, "tasks": 6}, "links.drop": 0.2})
    assert (sc.run.seed, sc.world.robots, sc.links.drop) == (9, 6, 0.2)
    assert parse_override("world.robots=10") == ("world.robots", 10)
    assert parse_override("algorithm.name=cbaa") == ("algorithm.name", "cbaa")
    assert parse_override("world.side=[10, 20]") == ("world.side", [10, 20])


# -- errors -----------------------------------------------------------------------------

@pytest.mark.parametrize("text, key, expected", [
    # unknown key / section
    ('[world]\nrobot = 4\n[algorithm]\nname = "acalm"\n', "[world] unknown key 'robot'", "expected one of: variant"),
    (MINIMAL + "[engine]\nx = 1\n", "unknown section 'engine'", "[run]"),
    (MINIMAL + "[links]\nloss = 0.1\n", "[links] unknown key 'loss'", "drop"),
    (MINIMAL + '[[faults]]\nat = 1\nwhat = "crash"\ntargets = [1]\nwhen = 2\n',
     "[[faults]] #1 unknown key 'when'", "expected one of"),
    # wrong type
    ('[world]\nrobots = "ten"\n[algorithm]\nname = "acalm"\n', "[world] robots", "expected an integer, got 'ten'"),
    ('[world]\nrobots = 4.5\n[algorithm]\nname = "acalm"\n', "[world] robots", "expected an integer"),
    ("[run]\nseed = true\n" + MINIMAL, "[run] seed", "expected an integer, got true"),
    ("[run]\ntimeout_s = \"long\"\n" + MINIMAL, "[run] timeout_s", "expected a number"),
    ("[run]\noptimal_time_limit_s = 0\n" + MINIMAL, "[run] optimal_time_limit_s", "expected a value > 0"),
    (MINIMAL + "[links]\ndelay_ms = [1]\n", "[links] delay_ms", "expected a number"),
    (MINIMAL + "[record]\nrrd = 3\n", "[record] rrd", "expected a string"),
    ('[world]\nrobots = 2\nrobot_positions = [[0, 0], [1]]\n[algorithm]\nname = "acalm"\n',
     "[world] robot_positions[1]", "[x, y]"),
    # out of range / bad choice
    ('[run]\nmode = "fast"\n' + MINIMAL, "[run] mode", "expected 'sync' or 'async', got 'fast'"),
    ('[world]\nrobots = 0\n[algorithm]\nname = "acalm"\n', "[world] robots", ">= 1"),
    (MINIMAL + "[links]\ndrop = 1.5\n", "[links] drop", "<= 1.0"),
    (MINIMAL + "[links]\njitter_ms = -1\n", "[links] jitter_ms", ">= 0"),
    ('[world]\nvariant = "xx"\nrobots = 3\n[algorithm]\nname = "acalm"\n', "[world] variant", "'st' or 'mt'"),
    ('[world]\nrobots = 3\nmax_tasks = 2\n[algorithm]\nname = "acalm"\n', "[world] max_tasks", "expected 1"),
    ('[world]\nrobots = 3\ntasks = 5\n[algorithm]\nname = "acalm"\n', "[world] tasks", "cannot be covered"),
    ('[world]\nrobots = 3\nside = -2\n[algorithm]\nname = "acalm"\n', "[world] side", "> 0"),
    ('[world]\nrobots = 3\nside = 1e300\n[algorithm]\nname = "acalm"\n', "[world] side", "at most 1e+09"),
    ("[run]\nseed = 99999999999999999999\n" + MINIMAL, "[run] seed", "<= 4294967295"),
    (MINIMAL + "[run]\nmax_iterations = 0\n", "[run] max_iterations", ">= 1"),
    (MINIMAL + '[network]\ngraph = "ring"\ncomm_range = 3.0\n', "[network] comm_range", "only applies"),
    (MINIMAL + '[links.overrides]\n"3-5" = { drop = 0.5 }\n', "[links.overrides]", "'A->B'"),
    (MINIMAL + '[links.overrides]\n"1->9" = { drop = 0.5 }\n', "[links.overrides]", "0..3"),
    (MINIMAL + '[links.overrides]\n"*->*" = { drop = 0.5 }\n', "[links.overrides]", "put those values in [links]"),
    (MINIMAL + '[links]\ndelay_kind = "gaussian"\n', "[links] delay_kind", "'exponential'"),
    (MINIMAL + '[links]\nrate_per_s = -3\n', "[links] rate_per_s", ">= 0"),
    (MINIMAL + '[links.overrides]\n"1->2" = { loss = 0.5 }\n', "[links.overrides] '1->2' unknown key 'loss'", "drop"),
    (MINIMAL + '[[faults]]\nat = -1\nwhat = "crash"\ntargets = [1]\n', "[[faults]] #1 at", ">= 0"),
    (MINIMAL + '[[faults]]\nat = 1\nwhat = "explode"\n', "[[faults]] #1 what", "'crash'"),
    (MINIMAL + '[[faults]]\nat = 1\nwhat = "crash"\ntargets = [7]\n', "[[faults]] #1 targets[0]", "0..3"),
    (MINIMAL + '[[faults]]\nat = 1\nwhat = "crash"\n', "[[faults]] #1 targets", "missing"),
    (MINIMAL + '[[faults]]\nat = 1\nwhat = "partition"\ntargets = "thirds"\n', "[[faults]] #1 targets", "halves"),
    (MINIMAL + '[[faults]]\nat = 1\nwhat = "partition"\ntargets = [[0, 1], [1, 2]]\n',
     "[[faults]] #1 targets", "disjoint"),
    (MINIMAL + '[[faults]]\nat = 1\nwhat = "link"\ntargets = ["0->1"]\n', "[[faults]] #1 link", "missing"),
    (MINIMAL + '[[faults]]\nat = 1\nwhat = "heal"\nduration = 2\n', "[[faults]] #1 duration", "does not apply"),
    # unknown algorithm / graph, missing keys
    ('[world]\nrobots = 3\n[algorithm]\nname = "auction"\n', "[algorithm] name", "'acalm'"),
    (MINIMAL + '[network]\ngraph = "star"\n', "[network] graph", "'disk'"),
    ('[world]\nvariant = "mt"\nrobots = 3\n[algorithm]\nname = "acalm"\n', "[algorithm] name",
     "solves st worlds, not 'mt'"),
    ("[world]\nrobots = 3\n", "[algorithm] name", "missing"),
    ('[algorithm]\nname = "acalm"\n', "[world] robots", "missing"),
    ('[world]\nrobots = 3\nfile = "nope.json"\n[algorithm]\nname = "acalm"\n', "[world] file", "no such world file"),
])
def test_errors_name_file_key_and_expectation(tmp_path, text, key, expected):
    msg = error_of(tmp_path, text)
    assert key in msg and expected in msg, msg


def test_bad_toml_reports_line_and_column(tmp_path):
    msg = error_of(tmp_path, '[world]\nrobots = 4\nmode fast\n')
    assert "invalid TOML" in msg and "line 3" in msg and "column" in msg, msg


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match=r"nope\.toml: no such scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_scenario_error_is_a_value_error():
    with pytest.raises(ValueError, match=r"<mine>: \[run\] mode"):
        scenario_from_dict({"run": {"mode": 3}, "world": {"robots": 2}, "algorithm": {"name": "acalm"}}, "<mine>")


def test_a_world_too_big_for_memory_is_refused_before_it_is_drawn(tmp_path):
    p = write(tmp_path, '[world]\nrobots = 1000000000\ntasks = 3\n[algorithm]\nname = "acalm"\n')
    with pytest.raises(ScenarioError, match=r"\[world\] robots: 1000000000 robots x 3 tasks needs about"):
        build_world(load_scenario(p))


def test_a_world_file_must_hold_the_robots_faults_and_links_name(tmp_path):
    World(robots=[[0, 0], [1, 1], [2, 0]], tasks=[[0, 1], [2, 2], [3, 3]]).save(tmp_path / "w.json")
    for extra, key in (('[[faults]]\nat = 1\nwhat = "crash"\ntargets = [3]\n', "[[faults]] crash at 1 s"),
                       ('[[faults]]\nat = 1\nwhat = "partition"\ntargets = "isolate:3"\n', "[[faults]] partition"),
                       ('[links.overrides]\n"0->3" = { drop = 0.5 }\n', "[links.overrides] '0->3'")):
        sc = load_scenario(write(tmp_path, MINIMAL + extra))
        with pytest.raises(ScenarioError, match=r"robot 3 is not in the world of --world \(robots 0\.\.2\)") as info:
            build_world(sc, str(tmp_path / "w.json"))
        assert key in str(info.value)
    assert build_world(load_scenario(write(tmp_path, MINIMAL + '[[faults]]\nat = 1\nwhat = "crash"\n'
                                                            'targets = [2]\n')), str(tmp_path / "w.json")).n_robots == 3


def test_disconnected_disk_range_is_an_error(tmp_path):
    p = write(tmp_path, MINIMAL + '[network]\ngraph = "disk"\ncomm_range = 0.001\n')
    with pytest.raises(ScenarioError, match=r"\[network\] comm_range.*disconnected"):
        build_world(load_scenario(p))


# -- worlds -----------------------------------------------------------------------------

def test_build_world_is_deterministic_and_matches_the_generators(tmp_path):
    sc = load_scenario(SCENARIOS / "demo.toml")
    a, b = build_world(sc), build_world(sc)
    assert np.array_equal(a.robots, b.robots) and np.array_equal(a.tasks, b.tasks)
    ref = generate(sc.world.robots, sc.world.tasks, side=15.0, seed=sc.run.seed)
    assert np.array_equal(a.robots, ref.robots) and np.array_equal(a.tasks, ref.tasks)
    other = build_world(load_scenario(SCENARIOS / "demo.toml", overrides={"run.seed": sc.run.seed + 1}))
    assert not np.array_equal(a.robots, other.robots)
    # Disk graphs and the thesis' MT generator agree too.
    d = load_scenario(write(tmp_path, '[run]\nseed = 4\n[world]\nrobots = 9\n[algorithm]\nname = "acalm"\n'
                                      '[network]\ngraph = "disk"\n', "d.toml"))
    ref = generate(9, seed=4, graph="disk")
    assert np.array_equal(build_world(d).adjacency, ref.adjacency)
    m = load_scenario(SCENARIOS / "mt_cbba.toml")
    ref = generate_mt(10, seed=m.run.seed, side=40.0, max_tasks=4)
    assert np.array_equal(build_world(m).tasks, ref.tasks)


def test_world_file_override_and_world_file_key(tmp_path):
    w = World(robots=[[0, 0], [1, 1], [2, 0]], tasks=[[0, 1], [2, 2], [3, 3]])
    w.save(tmp_path / "w.json")
    sc = load_scenario(SCENARIOS / "demo.toml")
    got = build_world(sc, str(tmp_path / "w.json"))
    assert got.n_robots == 3 and np.array_equal(got.robots, w.robots) and got.comm is None
    with pytest.raises(ScenarioError, match=r"--world.*cannot read"):
        build_world(sc, str(tmp_path / "missing.json"))
    # [world] file, relative to the scenario file.
    p = write(tmp_path, '[world]\nfile = "w.json"\n[algorithm]\nname = "acalm"\n')
    sc = load_scenario(p)
    assert Path(sc.world.file) == (tmp_path / "w.json").resolve()
    assert np.array_equal(build_world(sc).tasks, w.tasks)
    r = resolved_dict(sc)
    assert r["world"]["robots"] == 3 and r["world"]["tasks"] == 3
    assert resolved_dict(scenario_from_dict(tomllib.loads(dump_toml(r)), "again")) == r
    p = write(tmp_path, '[world]\nfile = "w.json"\nrobots = 5\n[algorithm]\nname = "acalm"\n', "bad.toml")
    with pytest.raises(ScenarioError, match=r"\[world\] robots: is 5 but the world file"):
        build_world(load_scenario(p))


def test_explicit_positions(tmp_path):
    p = write(tmp_path, '[world]\nrobot_positions = [[0, 0], [5, 5]]\ntask_positions = [[1, 1], [4, 4]]\n'
                        '[algorithm]\nname = "cbaa"\n')
    sc = load_scenario(p)
    assert sc.world.robots == 2 and sc.world.tasks == 2
    w = build_world(sc)
    assert w.robots.tolist() == [[0, 0], [5, 5]] and w.tasks.tolist() == [[1, 1], [4, 4]]
    r = resolved_dict(sc)
    w2 = build_world(scenario_from_dict(tomllib.loads(dump_toml(r)), "again"))
    assert np.array_equal(w2.tasks, w.tasks)


# -- the TOML writer --------------------------------------------------------------------

def test_dump_toml_round_trips_awkward_values():
    d = {
        "run": {"name": 'we"ird\\name\n', "seed": 3, "timeout_s": 1e-7, "flag": True},
        "links": {"drop": 0.25, "overrides": {"3->5": {"drop": 0.5}, "*->7": {"delay_ms": 1.0}}},
        "faults": [{"at": 0.0, "what": "partition", "targets": [[0, 1], [2]], "link": {"drop": 1.0}}],
        "world": {"side": [25.0, 55.0], "none": None, "big": float("inf")},
    }
    back = tomllib.loads(dump_toml(d))
    del d["world"]["none"]
    assert back == d


def test_resolved_dict_round_trip_with_everything():
    sc = load_scenario(SCENARIOS / "lossy_async.toml")
    text = dump_toml(resolved_dict(sc))
    again = scenario_from_dict(tomllib.loads(text), "resolved")
    assert again.links == sc.links and again.faults == sc.faults and again.run == sc.run
    assert resolved_dict(again) == resolved_dict(sc)
