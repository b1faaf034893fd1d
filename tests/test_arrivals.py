"""Tasks that arrive during a run (swarm.arrivals): the synchronous engine (``solve``),
the asynchronous engine (``run_async``), the measures, and one clear error per bad entry."""

import numpy as np
import pytest

from swarm import World, generate_mt, generate_st, solve
from swarm.arrivals import grown, parse
from swarm.async_engine import run_async

ST = ("cbaa", "gcaa", "acalm", "cbba")


def _split(world, arriving):
    first = world.n_tasks - arriving
    start = world.subset(tasks=range(first))
    return start, [{"at": 3 + 40 * k, "tasks": [world.tasks[first + k].tolist()]} for k in range(arriving)]


def _owners(paths):
    return sorted(j for p in paths for j in p)


@pytest.mark.parametrize("alg", ST)
def test_every_task_is_assigned_once_at_the_end_st(alg):
    world = generate_st(12, seed=4)
    start, schedule = _split(world, 4)
    r = solve(start, alg, arrivals=schedule)
    assert r.converged and _owners(r.paths) == list(range(12))
    assert not world.check_paths(r.paths)
    assert r.cost == pytest.approx(world.team_cost(r.paths))
    log = r.extra["arrivals"]
    assert [e["tasks"] for e in log] == [[8], [9], [10], [11]]
    assert [e["at"] for e in log] == [3, 43, 83, 123]
    assert all(e["reconverge_iterations"] >= 0 and e["churn"] >= 0 for e in log)


@pytest.mark.parametrize("alg", ["cbba", "learned-reference"])
def test_every_task_is_assigned_once_at_the_end_mt(alg):
    world = generate_mt(6, seed=2)
    start, schedule = _split(world, 3)
    r = solve(start, alg, arrivals=schedule)
    assert r.converged and _owners(r.paths) == list(range(world.n_tasks))
    assert not world.check_paths(r.paths)


@pytest.mark.parametrize("alg", ST)
def test_arrival_at_the_first_iteration_is_the_static_run(alg):
    world = generate_st(10, seed=7)
    start = world.subset(tasks=range(6))
    r = solve(start, alg, arrivals=[{"at": 1, "tasks": world.tasks[6:].tolist()}])
    static = solve(world, alg)
    assert r.paths == static.paths and r.iterations == static.iterations


def test_a_converged_team_waits_for_the_arrival():
    world = generate_st(8, seed=1)
    start = world.subset(tasks=range(7))
    r = solve(start, "cbaa", arrivals=[{"at": 500, "tasks": [world.tasks[7].tolist()]}])
    assert r.converged and r.iterations >= 500
    assert r.extra["arrivals"][0]["at"] == 500


def test_cbaa_keeps_its_tasks_acalm_reauctions():
    world = generate_st(12, seed=3)
    start, schedule = _split(world, 2)
    schedule = [dict(a, at=50 * (k + 1)) for k, a in enumerate(schedule)]   # after it settled
    kept = solve(start, "cbaa", arrivals=schedule)
    assert all(e["churn"] == 0 for e in kept.extra["arrivals"])
    assert solve(start, "acalm", arrivals=schedule).paths == solve(world, "acalm").paths


def test_count_draws_inside_the_square_and_is_seeded():
    start = generate_st(10, seed=0).subset(tasks=range(7))
    a = parse([{"at": 2, "count": 3}], start, seed=5)
    b = parse([{"at": 2, "count": 3}], start, seed=5)
    assert np.array_equal(a[0].tasks, b[0].tasks)
    assert ((a[0].tasks >= 0) & (a[0].tasks <= 15)).all()
    r = solve(start, "acalm", arrivals=[{"at": 2, "count": 3}])
    assert r.converged and _owners(r.paths) == list(range(10))


def test_arrivals_in_heterogeneous_worlds_carry_capabilities():
    start = World([[0, 0], [5, 5], [9, 9]], [[1, 1]], speeds=[1, 2, 1], capable=[[1], [1], [1]])
    schedule = [{"at": 3, "tasks": [[8, 8]], "capable": [[1], [0], [1]]},
                {"at": 9, "tasks": [[5, 4]], "capable": [[0], [1], [0]]}]
    for alg in ("cbaa", "acalm", "cbba"):
        r = solve(start, alg, arrivals=schedule)
        final = grown(start, parse(schedule, start))
        assert r.converged and not final.check_paths(r.paths), alg
        assert r.paths[1] in ((2,), ())


@pytest.mark.parametrize("alg", ["acalm", "cbaa", "cbba"])
def test_async_arrivals_on_lossy_links(alg):
    world = generate_st(10, seed=5)
    start = world.subset(tasks=range(7))
    schedule = [{"at": 0.2 * (k + 1), "tasks": [world.tasks[7 + k].tolist()]} for k in range(3)]
    r = run_async(start, alg, arrivals=schedule, links={"drop": 0.2, "delay_ms": 20, "jitter_ms": 10},
                  seed=3)
    assert r.converged and _owners(r.paths) == list(range(10))
    assert [e["tasks"] for e in r.extra["arrivals"]] == [[7], [8], [9]]
    assert all(e["reconverge_s"] >= 0 for e in r.extra["arrivals"])


def test_async_arrivals_refuse_lockstep_algorithms():
    with pytest.raises(ValueError, match="lockstep"):
        run_async(generate_st(5, seed=0).subset(tasks=range(4)), "gcaa",
                  arrivals=[{"at": 0.1, "count": 1}])


@pytest.mark.parametrize("arrivals, message", [
    ("soon", "arrivals: expected a list"),
    ([{"tasks": [[1, 1]]}], "arrivals[0].at: missing"),
    ([{"at": 0, "tasks": [[1, 1]]}], "arrivals[0].at: expected an iteration"),
    ([{"at": 1.5, "tasks": [[1, 1]]}], "arrivals[0].at: expected an iteration"),
    ([{"at": 2}], "arrivals[0]: give exactly one of 'tasks'"),
    ([{"at": 2, "tasks": [[1, 1]], "count": 1}], "arrivals[0]: give exactly one of 'tasks'"),
    ([{"at": 2, "tasks": [[1, float("inf")]]}], "arrivals[0].tasks: coordinates must be finite"),
    ([{"at": 2, "tasks": [1, 2]}], "arrivals[0].tasks: expected a non-empty list"),
    ([{"at": 2, "count": 0}], "arrivals[0].count"),
    ([{"at": 2, "when": 3, "count": 1}], "arrivals[0]: unknown key(s) ['when']"),
    ([{"at": 2, "count": 5}], "arrivals: the final world is not valid: capacity"),
    ([{"at": 2, "count": 1, "capable": [[1]]}], "arrivals[0].capable: expected a 5 x 1"),
    ([{"at": 20000, "count": 1}], "past max_iterations"),
])
def test_bad_arrivals_are_one_clear_error(arrivals, message):
    start = generate_st(5, seed=0).subset(tasks=range(3))
    with pytest.raises(ValueError) as exc:
        solve(start, "acalm", arrivals=arrivals)
    assert message in str(exc.value)


SWEEP = """
[sweep]
name = "dyn"
variant = "st"
sizes = [8]
worlds = 3
algorithms = ["acalm", "cbaa"]

[world]
tasks = 6
{types}
[[arrivals]]
at_iteration = 30
count = 1

[[arrivals]]
at_iteration = 60
tasks = [[1.0, 2.0]]
"""


def _swarm(*args):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "swarm", *args], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("types", ["", 'robot_types = [{speed = 0.5}, {speed = 2.0, tasks = ["a"]}]\n'
                                       'task_types = ["a", "b"]'])
def test_a_dynamic_sweep_pairs_each_algorithm_with_its_static_run(types, tmp_path):
    from swarm.results import read_arrivals, read_results
    sweep = tmp_path / "dyn.toml"
    sweep.write_text(SWEEP.format(types=types))
    out = tmp_path / "out"
    proc = _swarm("sweep", str(sweep), "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    rows, _ = read_results(out / "results.csv")
    assert sorted({r["algorithm"] for r in rows}) == ["acalm", "acalm/static", "cbaa", "cbaa/static"]
    assert all(r["n_tasks"] == 8 and r["converged"] for r in rows)
    # the static run and the dynamic run share the world's offline optimum
    by = {(r["world"], r["algorithm"]): r for r in rows}
    for k in range(3):
        assert by[(k, "acalm")]["optimal_cost"] == by[(k, "acalm/static")]["optimal_cost"]
    arrivals = read_arrivals(out / "arrivals.csv")
    assert len(arrivals) == 3 * 2 * 2
    assert {a["at"] for a in arrivals} == {30, 60} and {a["known_tasks"] for a in arrivals} == {6, 7}
    proc = _swarm("report", str(out))
    assert proc.returncode == 0, proc.stderr
    md = (out / "report" / "report.md").read_text()
    assert "## Arrivals" in md and "acalm/static" in md.lower()
    assert "Not compared" in md


def test_a_sweep_counts_iterations_not_seconds(tmp_path):
    sweep = tmp_path / "dyn.toml"
    sweep.write_text(SWEEP.format(types="").replace("at_iteration = 30", "at = 0.5"))
    proc = _swarm("sweep", str(sweep), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "[[arrivals]] #1 at: this run counts iterations" in proc.stderr
    assert proc.stderr.strip().count("\n") == 0


def test_a_sweep_whose_arrivals_overflow_the_robots_is_one_line(tmp_path):
    sweep = tmp_path / "dyn.toml"
    sweep.write_text(SWEEP.format(types="").replace("count = 1", "count = 5"))
    proc = _swarm("sweep", str(sweep), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "capacity" in proc.stderr and "Traceback" not in proc.stderr


def _run_scenario(tmp_path, text: str):
    """``swarm run`` on a scenario (the defaults: recording and security on): its run
    folder and results."""
    import json
    sc = tmp_path / "arr.toml"
    sc.write_text(text)
    out = tmp_path / "run"
    proc = _swarm("run", str(sc), "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out, json.loads((out / "results.json").read_text())


@pytest.mark.parametrize("alg, graph, variant", [("acalm", "complete", "st"), ("cbaa", "ring", "st"),
                                                 ("gcaa", "disk", "st"), ("cbba", "complete", "mt")])
def test_emulator_takes_up_arrivals_as_the_engine_does(alg, graph, variant, tmp_path):
    """Real robot processes (recording and security on): each takes the arrivals up at
    the scheduled iteration; the run equals the in-process engine, every task once."""
    from orchestrator.recording import read_recording
    robots = 6 if variant == "st" else 4
    tasks = "tasks = 4" if variant == "st" else "tasks = 6"
    out, res = _run_scenario(tmp_path, (
        f'[run]\nname = "arr"\nseed = 2\n[world]\nvariant = "{variant}"\nrobots = {robots}\n'
        f'{tasks}\n[network]\ngraph = "{graph}"\n[algorithm]\nname = "{alg}"\n'
        '[[arrivals]]\nat_iteration = 3\ncount = 1\n'
        '[[arrivals]]\nat_iteration = 9\ntasks = [[3.0, 4.0]]\n'))
    world = World.load(out / "world.json")
    assert res["n_tasks"] == world.n_tasks == (6 if variant == "st" else 8)
    assert res["converged"] and res["matches_engine"] is True, res.get("engine")
    assert _owners(res["paths"]) == list(range(world.n_tasks))
    assert res["iterations"] >= 9            # nothing confirms before the last arrival
    rec = read_recording(out / "recording.rrd")
    first = 4 if variant == "st" else 6
    assert {f"world/arrivals/{first}", f"world/arrivals/{first + 1}"} <= set(rec["entities"])
    assert f"tasks t{first}..t{first} arrive" in rec["events"]


def test_async_emulator_announces_arrivals_on_a_control_key(tmp_path):
    """Asynchronous robot processes over lossy links take up the arrivals the orchestrator
    announces on ctl/arrivals; at the end every task of the final set is held once."""
    _, res = _run_scenario(tmp_path, (
        '[run]\nname = "arra"\nmode = "async"\nseed = 2\n[world]\nrobots = 6\ntasks = 4\n'
        '[algorithm]\nname = "cbaa"\n[links]\ndrop = 0.1\ndelay_ms = 5\n'
        '[[arrivals]]\nat = 0.3\ncount = 1\n[[arrivals]]\nat = 0.8\ntasks = [[3.0, 4.0]]\n'))
    assert res["status"] == "converged" and res["feasible"] and res["n_tasks"] == 6
    assert _owners(res["paths"]) == list(range(6))
    assert sum("arrive" in e["text"] for e in res["events"]) == 2


def test_async_scenarios_count_seconds_and_refuse_lockstep(tmp_path):
    sc = tmp_path / "arr.toml"
    body = ('[run]\nmode = "async"\n[world]\nrobots = 4\ntasks = 3\n[algorithm]\nname = "{alg}"\n'
            '[[arrivals]]\n{at}\ncount = 1\n')
    sc.write_text(body.format(alg="acalm", at="at_iteration = 3"))
    proc = _swarm("run", str(sc))
    assert proc.returncode == 2 and "this run counts seconds: use at" in proc.stderr
    sync = body.replace('mode = "async"', 'mode = "sync"')
    sc.write_text(sync.format(alg="acalm", at="at = 0.5"))
    proc = _swarm("run", str(sc))
    assert proc.returncode == 2 and "this run counts iterations, as swarm.solve does" in proc.stderr
    sc.write_text(body.format(alg="gcaa", at="at = 0.2"))
    proc = _swarm("run", str(sc))
    assert proc.returncode == 2 and "lockstep" in proc.stderr and proc.stderr.strip().count("\n") == 0


def test_a_synchronous_scenario_reads_at_as_the_iteration_as_solve_does():
    from orchestrator.scenario import scenario_from_dict
    sc = scenario_from_dict({"world": {"robots": 4, "tasks": 3}, "algorithm": {"name": "acalm"},
                             "arrivals": [{"at": 5, "count": 1}, {"at_iteration": 7, "tasks": [[1, 1]]}]})
    assert [a["at"] for a in sc.arrivals] == [5, 7]
