"""One meaning everywhere: a shared table reads the same in a scenario and in a sweep file."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from orchestrator.scenario import build_world, scenario_from_dict
from swarm import experiments
from swarm.cli import UserError
from swarm.config import FAULT_ENTRY_KINDS, LinksConfig
from swarm.faults import FAULT_KINDS

SWEEPS = sorted((Path(__file__).resolve().parents[1] / "scenarios" / "experiments").glob("*.toml"))
N = 6


def scenario(world: str, rest: str = "", alg: str = "cbba", seed: int = 0):
    text = f'[run]\nseed = {seed}\n[world]\nrobots = {N}\n{world}\n[algorithm]\nname = "{alg}"\n{rest}'
    return scenario_from_dict(tomllib.loads(text), "f.toml")


def sweep(world: str, rest: str = "", alg: str = "cbba"):
    text = (f'[sweep]\nname = "t"\nsizes = [{N}]\nworlds = 1\nalgorithms = ["{alg}"]\n'
            f'[world]\n{world}\n{rest}')
    return experiments.parse_sweep(tomllib.loads(text), "f.toml")


def both_errors(world: str, rest: str = "") -> tuple[str, str]:
    with pytest.raises(ValueError) as a:
        scenario(world, rest)
    with pytest.raises(UserError) as b:
        sweep(world, rest)
    return str(a.value), str(b.value)


@pytest.mark.parametrize("world, rest", [
    ('variant = "mt"\ntasks = 13\nmax_tasks = 3\nside = 30.0', ""),       # MT with a task count
    ('variant = "mt"\ntasks_per_robot = [2, 3]\nside = [20, 40]', ""),
    ('variant = "mt"', '[network]\ngraph = "disk"\n'),
    ('variant = "st"\ntasks = 4\nside = [10, 20]', '[network]\ngraph = "random"\np = 0.5\n'),
])
def test_same_world_through_a_scenario_and_a_sweep(world, rest):
    sw = sweep(world, rest)
    drawn, seed = experiments.make_world(sw, N, 0)
    sc = scenario(world, rest, seed=seed)
    assert replace(sw.world, robots=N) == sc.world and sw.network == sc.network
    mine = build_world(sc)
    assert np.array_equal(mine.robots, drawn.robots) and np.array_equal(mine.tasks, drawn.tasks)
    assert np.array_equal(mine.adjacency, drawn.adjacency) and mine.max_tasks == drawn.max_tasks
    if "tasks = 13" in world:
        assert mine.n_tasks == 13 and mine.variant == "mt"


@pytest.mark.parametrize("world, expected", [
    ('variant = "mt"\ntasks = 40\nmax_tasks = 3', "[world] tasks: 40 tasks cannot be covered by 6 robots"),
    ('variant = "st"\ntasks_per_robot = 2', "[world] tasks_per_robot: only for variant 'mt'"),
    ('variant = "mt"\ntasks = 8\ntasks_per_robot = 2', "[world] tasks_per_robot: cannot be combined"),
    ('variant = "mt"\ntasks_per_robot = [2, 5]', "[world] tasks_per_robot[1]: expected a value <= 4"),
    ('variant = "mt"\nside = -1', "[world] side: expected a value > 0"),
    ('variant = "st"\nmax_tasks = 2', "[world] max_tasks: expected 1"),
])
def test_same_world_error_through_a_scenario_and_a_sweep(world, expected):
    a, b = both_errors(world)
    assert a == b and a.startswith(f"f.toml: {expected}"), (a, b)


def test_unknown_world_key_names_each_files_keys():
    a, b = both_errors('variant = "mt"\ncolour = 1')
    assert "[world] unknown key 'colour'" in a and "[world] unknown key 'colour'" in b
    assert "robots" in a and "tasks_per_robot" in b and "robots" not in b.split("expected")[1]


LINKS = '[links]\ndrop = 0.2\njitter_ms = 3\n[links.overrides]\n"1->2" = { delay_ms = 5 }\n'
FAULTS = ('[[faults]]\nat = 2\nwhat = "heal"\n'
          '[[faults]]\nat = 1\nwhat = "crash"\ntargets = [2]\nduration = 1\n'
          '[[faults]]\nat = 1.5\nwhat = "partition"\ntargets = "halves"\n')


def test_same_links_and_faults_through_a_scenario_and_a_sweep():
    sc, sw = scenario('variant = "mt"', LINKS + FAULTS), sweep('variant = "mt"', LINKS + FAULTS)
    assert isinstance(sw.links, LinksConfig) and sw.links == sc.links
    assert sw.links.for_link(1, 2).delay_ms == 5.0 and sw.links.drop == 0.2
    assert sw.faults == sc.faults and [f.what for f in sw.faults] == ["crash", "partition", "heal"]
    assert sweep('variant = "mt"', "[links]\ndrop = 0\n").links == scenario('variant = "mt"').links


@pytest.mark.parametrize("rest, expected", [
    ("[links]\ndrop = 2\n", "[links] drop: expected a value <= 1.0"),
    ("[links]\nloss = 1\n", "[links] unknown key 'loss' (expected one of: drop"),
    ('[links.overrides]\n"1->9" = { drop = 0.5 }\n', "[links.overrides] ('1->9'): expected a robot id in 0..5"),
    ('[[faults]]\nat = 1\nwhat = "explode"\n', "[[faults]] #1 what: expected one of 'crash'"),
    ('[[faults]]\nat = 1\nwhat = "crash"\ntargets = [9]\n', "[[faults]] #1 targets[0]: expected a robot id in 0..5"),
    ('[[faults]]\nat = 1\nwhat = "crash"\ntargets = [1]\nwhen = 2\n', "[[faults]] #1 unknown key 'when'"),
    ('[network]\ngraph = "ring"\ncomm_range = 2.0\n', "[network] comm_range: only applies to graph = 'disk'"),
])
def test_same_links_faults_network_error_through_a_scenario_and_a_sweep(rest, expected):
    a, b = both_errors('variant = "mt"', rest)
    assert a == b and a.startswith(f"f.toml: {expected}"), (a, b)


@pytest.mark.parametrize("rest, key", [(LINKS, "[links] drop"), (FAULTS, "[[faults]]"),
                                       ('[links.overrides]\n"1->2" = { drop = 0.5 }\n', "[links.overrides]")])
def test_a_sweep_refuses_to_run_lossy_links_or_faults(tmp_path, rest, key):
    sw = sweep('variant = "mt"', rest)
    with pytest.raises(UserError, match=r"f\.toml: " + key.replace("[", r"\[") + r".*swarm faults"):
        experiments.run_sweep(sw, tmp_path / "out", progress=False, log=lambda *a: None)
    assert not (tmp_path / "out").exists()


def test_fault_entry_kinds_are_the_core_kinds_plus_heal():
    assert FAULT_ENTRY_KINDS == FAULT_KINDS + ("heal",)


def test_algorithm_parameters_are_checked():
    assert scenario('variant = "st"', "K = 22.0\nseed = 3\n", alg="cbaa").algorithm.params == {"K": 22.0, "seed": 3}
    with pytest.raises(ValueError, match=r"f\.toml: \[algorithm\] unknown key 'KK' \(expected one of: name, K, "):
        scenario('variant = "st"', "KK = 3\n", alg="cbaa")


def test_sweep_variant_from_world_and_disagreement():
    assert sweep('variant = "mt"').variant == "mt"
    text = '[sweep]\nname = "t"\nvariant = "st"\nsizes = [3]\nworlds = 1\nalgorithms = ["cbba"]\n[world]\nvariant = "mt"\n'
    with pytest.raises(UserError, match=r"\[world\] variant: is 'mt' but \[sweep\] variant is 'st'"):
        experiments.parse_sweep(tomllib.loads(text), "f.toml")


@pytest.mark.parametrize("path", SWEEPS, ids=[p.name for p in SWEEPS])
def test_every_shipped_sweep_file_loads(path):
    sw = experiments.load_sweep(path)
    world, _ = experiments.make_world(sw, sw.sizes[0], 0)
    assert world.n_robots == sw.sizes[0] and world.variant == sw.variant
