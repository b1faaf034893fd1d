"""swarm sweep / swarm report: paired sweeps, resume, report files, statistics, validation."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from swarm import cli, experiments, stats

TINY = """
[sweep]
name = "tiny"
variant = "st"
sizes = [3, 4]
worlds = 3
seed = 7
algorithms = ["cbaa", "acalm"]
reference = "acalm"
max_iterations = 500
sample_size = 4

[world]
side = 15.0

[network]
graph = "complete"

[links]
drop = 0
"""


def _write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(out: Path) -> list[dict]:
    with open(out / "results.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _sweep(toml: Path, out: Path, *extra: str) -> int:
    return cli.main(["sweep", str(toml), "--out", str(out), "--workers", "1", "-q", *extra])


def _key(r):
    return (int(r["size"]), int(r["world"]), r["algorithm"])


VOLATILE = ("time_s", "optimal_s")


def _stable(r):
    return {k: v for k, v in r.items() if k not in VOLATILE}


def test_sweep_end_to_end(tmp_path):
    out = tmp_path / "run"
    assert _sweep(_write(tmp_path, TINY), out) == 0
    with open(out / "results.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert tuple(header) == experiments.RESULT_COLUMNS
    rows = _rows(out)
    assert len(rows) == 2 * 3 * 2
    assert len({_key(r) for r in rows}) == len(rows)
    for r in rows:
        assert r["sweep"] == "tiny" and r["variant"] == "st"
        assert int(r["n_tasks"]) == int(r["size"])
        assert float(r["percent_optimality"]) <= 100.0 + 1e-9
        assert r["optimal_status"] == "optimal" and r["converged"] == "true"
        assert float(r["iterations_per_robot"]) == pytest.approx(int(r["iterations"]) / int(r["size"]))
    # paired: every algorithm saw the same world (same seed, same optimum)
    by_world = {}
    for r in rows:
        by_world.setdefault((r["size"], r["world"]), set()).add((r["seed"], r["optimal_cost"]))
    assert all(len(v) == 1 for v in by_world.values())
    # world seeds are reproducible from (sweep seed, N, k)
    r0 = next(r for r in rows if r["size"] == "4" and r["world"] == "2")
    assert int(r0["seed"]) == experiments.world_seed(7, 4, 2)
    for size in (3, 4):
        assert sorted(p.name for p in (out / "optimum" / str(size)).iterdir()) == ["0.json", "1.json", "2.json"]
    assert json.loads((out / "sample_world.json").read_text())["meta"]["size"] == 4


def test_resume_after_interruption(tmp_path, capsys):
    toml, out = _write(tmp_path, TINY), tmp_path / "run"
    assert _sweep(toml, out) == 0
    table = out / "results.csv"
    original = {_key(r): _stable(r) for r in _rows(out)}
    cache = sorted((out / "optimum").rglob("*.json"))
    assert len(cache) == 6                      # 2 sizes x 3 worlds
    mtimes = {p: p.stat().st_mtime_ns for p in cache}
    # interruption: the last three rows lost, then a write cut off in the middle of a line
    lines = table.read_text().splitlines(keepends=True)
    table.write_text("".join(lines[:-3]) + lines[-3][: len(lines[-3]) // 2])
    capsys.readouterr()
    assert _sweep(toml, out) == 0
    msg = capsys.readouterr().out
    after = _rows(out)
    keys = [_key(r) for r in after]
    assert len(keys) == len(set(keys)) == 12
    assert {k: _stable(r) for k, r in zip(keys, after)} == original
    # only the damaged worlds ran again, and their optimum came from the cache
    assert "0 optima solved" in msg and "from cache" in msg
    assert all(p.stat().st_mtime_ns == mtimes[p] for p in cache)
    assert table.read_text().endswith("\n")
    # a third start finds everything done
    assert _sweep(toml, out) == 0
    assert "0 worlds run" in capsys.readouterr().out
    assert len(_rows(out)) == 12


def test_a_graph_too_sparse_is_one_line_and_the_corrected_file_runs_in_its_folder(tmp_path, capsys):
    sparse = TINY.replace('graph = "complete"', 'graph = "disk"\ncomm_range = 0.5')
    out = tmp_path / "out"
    assert _sweep(_write(tmp_path, sparse), out) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "[network] comm_range: 0.5 leaves the robots disconnected" in err
    fixed = sparse.replace("comm_range = 0.5", "comm_range = 30.0")
    assert _sweep(_write(tmp_path, fixed), out) == 0      # nothing was written: not "a different sweep"
    assert len(_rows(out)) == 2 * 3 * 2


def test_more_worlds_extend_and_changed_generator_is_refused(tmp_path, capsys):
    toml, out = _write(tmp_path, TINY), tmp_path / "run"
    assert _sweep(toml, out, "--worlds", "2") == 0
    assert len(_rows(out)) == 8
    assert _sweep(toml, out) == 0          # 3 worlds: only world 2 of each size runs
    assert len(_rows(out)) == 12
    capsys.readouterr()
    changed = _write(tmp_path, TINY.replace("side = 15.0", "side = 20.0"), "changed.toml")
    assert _sweep(changed, out) == 2
    assert "different sweep" in capsys.readouterr().err


def test_one_sweep_per_folder(tmp_path, capsys):
    import fcntl
    out = tmp_path / "run"
    out.mkdir()
    with open(out / ".lock", "w") as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        held.write("4242\n")
        held.flush()
        assert _sweep(_write(tmp_path, TINY), out) == 2
    err = capsys.readouterr().err
    assert "another sweep" in err and "4242" in err
    assert _sweep(_write(tmp_path, TINY), out) == 0


def test_worker_processes(tmp_path):
    out = tmp_path / "run"
    text = TINY.replace("worlds = 3", "worlds = 4")
    assert cli.main(["sweep", str(_write(tmp_path, text)), "--out", str(out), "--workers", "2", "-q"]) == 0
    single = tmp_path / "single"
    assert _sweep(_write(tmp_path, text, "b.toml"), single) == 0
    a = {_key(r): _stable(r) for r in _rows(out)}
    b = {_key(r): _stable(r) for r in _rows(single)}
    assert a == b and len(a) == 16


@pytest.mark.slow
def test_report_files(tmp_path):
    out = tmp_path / "run"
    assert _sweep(_write(tmp_path, TINY), out) == 0
    assert cli.main(["report", str(out)]) == 0
    rep = out / "report"
    for stem in ("percent_optimality", "iterations", "route_optimal", "route_cbaa", "route_acalm"):
        png = (rep / f"{stem}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n", stem
        root = ET.parse(rep / f"{stem}.svg").getroot()
        assert root.tag.endswith("svg"), stem
    md = (rep / "report.md").read_text()
    assert "## Comparison with the thesis" in md and "Wilcoxon" in md
    assert "| 4 | ACALM |" in md
    # a CSV path works too, into another folder
    assert cli.main(["report", str(out / "results.csv"), "--out", str(tmp_path / "r2"), "--no-routes"]) == 0
    assert (tmp_path / "r2" / "report.md").exists()


def _table(rows_spec):
    rows = []
    for size, world, alg, pct, its in rows_spec:
        rows.append({"sweep": "known", "variant": "st", "size": size, "n_tasks": size, "world": world,
                     "seed": world, "algorithm": alg, "cost": 100.0 / pct, "optimal_cost": 1.0,
                     "percent_optimality": pct, "iterations": its, "iterations_per_robot": its / size,
                     "converged": True, "time_s": 0.001, "optimal_s": 0.01, "optimal_status": "optimal"})
    return rows


def test_statistics_agree_with_scipy(tmp_path):
    rng = np.random.default_rng(3)
    ref = 95 + 4 * rng.random(12)
    alg = ref - np.array([3.1, 0.4, 2.2, -0.7, 5.0, 1.3, 0.0, 2.8, 4.4, -1.9, 3.6, 0.9])
    its_ref = rng.integers(10, 30, 12)
    its_alg = its_ref - rng.integers(0, 9, 12)
    spec = [(10, k, "acalm", float(ref[k]), int(its_ref[k])) for k in range(12)]
    spec += [(10, k, "cbaa", float(alg[k]), int(its_alg[k])) for k in range(12)]
    # a timeout row: left out of the pairs
    spec += [(10, 12, "acalm", 99.0, 20), (10, 12, "cbaa", 50.0, 500)]
    rows = _table(spec)
    rows[-1]["converged"] = False
    path = tmp_path / "results.csv"
    path.write_text(",".join(experiments.RESULT_COLUMNS) + "\n" + experiments.format_rows(rows))
    parsed, dropped = experiments.read_results(path)
    assert dropped == 0 and len(parsed) == 26
    an = stats.analyse(parsed, "acalm")
    t = an["tests"][(10, "cbaa", "percent_optimality")]
    expected = sps.wilcoxon(alg - ref)
    assert t.n == 12 and t.n_nonzero == 11
    assert t.p == pytest.approx(expected.pvalue) and t.statistic == pytest.approx(expected.statistic)
    assert t.median_diff == pytest.approx(np.median(alg - ref))
    assert t.ci_low <= t.median_diff <= t.ci_high
    ti = an["tests"][(10, "cbaa", "iterations")]
    assert ti.p == pytest.approx(sps.wilcoxon(its_alg - its_ref).pvalue)
    s = an["summaries"][(10, "cbaa")]
    assert s.timeouts == 1 and s.valid == 12
    assert s.median_pct == pytest.approx(np.median(alg))
    assert s.iqr_pct == pytest.approx(np.percentile(alg, 75) - np.percentile(alg, 25))
    assert stats.stars(0.0005) == "***" and stats.stars(0.005) == "**" and stats.stars(0.02) == "*"
    assert stats.stars(0.2) == "ns"
    # all-equal pairs: nothing to test, no crash
    eq = stats.analyse(_table([(5, k, a, 100.0, 2) for k in range(4) for a in ("acalm", "cbaa")]), "acalm")
    assert np.isnan(eq["tests"][(5, "cbaa", "percent_optimality")].p)


@pytest.mark.parametrize("edit, key", [
    (lambda t: t.replace('name = "tiny"', 'name = "tiny"\ncolour = "red"'), "[sweep] unknown key 'colour'"),
    (lambda t: t + "\n[plots]\nx = 1\n", "unknown section 'plots'"),
    (lambda t: t.replace('variant = "st"', 'variant = "xx"'), "[sweep] variant"),
    (lambda t: t.replace("sizes = [3, 4]", "sizes = [3, 0]"), "[sweep] sizes"),
    (lambda t: t.replace("worlds = 3", 'worlds = "3"'), "[sweep] worlds"),
    (lambda t: t.replace('["cbaa", "acalm"]', '["cbaa", "nope"]'), "[sweep] algorithms"),
    (lambda t: t.replace('reference = "acalm"', 'reference = "gcaa"'), "[sweep] reference"),
    (lambda t: t.replace("side = 15.0", "side = -1"), "[world] side"),
    (lambda t: t.replace('graph = "complete"', 'graph = "star"'), "[network] graph"),
    (lambda t: t.replace("drop = 0", "drop = 0.1"), "[links] drop"),
    (lambda t: t.replace("[sweep]", "[sweep"), "invalid TOML"),
])
def test_bad_sweep_file(tmp_path, capsys, edit, key):
    bad = _write(tmp_path, edit(TINY), "bad.toml")
    assert _sweep(bad, tmp_path / "run") == 2
    err = capsys.readouterr().err
    assert err.startswith("swarm: error: ") and str(bad) in err and key in err
    if key == "[links] drop":
        assert "swarm faults" in err
    assert not (tmp_path / "run" / "results.csv").exists()


def test_mt_sweep_and_report(tmp_path):
    text = """
[sweep]
name = "mt_tiny"
variant = "mt"
sizes = [2, 3]
worlds = 2
seed = 1
algorithms = ["cbba"]
max_iterations = 500
optimal_time_limit = 20.0
sample_size = 2
[world]
side = [25.0, 55.0]
tasks_per_robot = 2
max_tasks = 4
"""
    out = tmp_path / "mt"
    assert _sweep(_write(tmp_path, text), out) == 0
    rows = _rows(out)
    assert len(rows) == 4
    for r in rows:
        assert int(r["n_tasks"]) == 2 * int(r["size"])
        assert r["optimal_status"] == "optimal" and r["converged"] == "true"
        assert 0 < float(r["percent_optimality"]) <= 100.0 + 1e-6
    assert cli.main(["report", str(out)]) == 0
    assert (out / "report" / "route_cbba.png").read_bytes()[:4] == b"\x89PNG"

    # a world whose optimum the limit left unproven: counted, and its percent of bound given
    rec_path = out / "optimum" / "3" / "1.json"
    rec = json.loads(rec_path.read_text())
    rec.update(status="time_limit", gap=0.10)
    rec_path.write_text(json.dumps(rec))
    table = (out / "results.csv").read_text().splitlines()
    cols = table[0].split(",")
    fixed = [table[0]]
    for line in table[1:]:
        f = line.split(",")
        if f[cols.index("size")] == "3" and f[cols.index("world")] == "1":
            f[cols.index("optimal_status")] = "time_limit"
            cbba_cost = float(f[cols.index("cost")])
        fixed.append(",".join(f))
    (out / "results.csv").write_text("\n".join(fixed) + "\n")
    assert cli.main(["report", str(out), "--no-routes"]) == 0
    md = (out / "report" / "report.md").read_text()
    assert "1 rows have an optimum that was not proven optimal" in md
    line = next(x for x in md.splitlines() if x.startswith("| 3 | 1 | 2 |"))
    expect = 100 * 0.9 * rec["cost"] / cbba_cost
    assert line == f"| 3 | 1 | 2 | 10.00 | {expect:.2f} |"


def test_a_resume_never_mixes_rows_of_two_checkpoints(tmp_path, capsys):
    """sweep.json keeps each algorithm's identity (a learned bidder's checkpoint digest):
    rows written under another checkpoint refuse the resume in one line; once they are
    moved out, the resume runs them again and records the new digest."""
    mt = TINY.replace('variant = "st"', 'variant = "mt"').replace('sizes = [3, 4]', 'sizes = [3]') \
             .replace('algorithms = ["cbaa", "acalm"]', 'algorithms = ["cbba", "learned-nam"]') \
             .replace('reference = "acalm"', 'reference = "cbba"').replace("sample_size = 4", "sample_size = 3")
    toml, out = _write(tmp_path, mt), tmp_path / "run"
    assert _sweep(toml, out) == 0
    meta = json.loads((out / "sweep.json").read_text())
    shipped = meta["identities"]["learned-nam"]
    assert len(shipped) == 64 and meta["identities"]["cbba"] == ""
    meta["identities"]["learned-nam"] = "0" * 64           # as if written by another checkpoint
    (out / "sweep.json").write_text(json.dumps(meta))
    capsys.readouterr()
    assert _sweep(toml, out) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "learned-nam" in err and "000000000000" in err and "Traceback" not in err
    table = out / "results.csv"
    lines = table.read_text().splitlines(keepends=True)
    table.write_text("".join(line for line in lines if ",learned-nam," not in line))
    assert _sweep(toml, out) == 0
    assert json.loads((out / "sweep.json").read_text())["identities"]["learned-nam"] == shipped
    assert sorted(r["algorithm"] for r in _rows(out)) == ["cbba"] * 3 + ["learned-nam"] * 3
