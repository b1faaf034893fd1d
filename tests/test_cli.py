"""The `swarm` command: JSON contract of solve/optimal/generate, and one-line errors."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarm import World, generate


def swarm(*args, check=False):
    proc = subprocess.run([sys.executable, "-m", "swarm", *args], capture_output=True, text=True,
                          timeout=120)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture
def world_file(tmp_path):
    path = tmp_path / "w.json"
    generate(6, 6, seed=2).save(path)
    return path


def test_solve_and_optimal_json(world_file):
    world = World.load(world_file)
    for algorithm in ("cbaa", "gcaa", "acalm"):
        out = json.loads(swarm("solve", "--world", str(world_file), "--algorithm", algorithm,
                               "--json", check=True).stdout)
        assert {"paths", "cost", "iterations", "converged"} <= set(out)
        assert out["converged"] is True
        assert out["cost"] == pytest.approx(world.team_cost([tuple(p) for p in out["paths"]]))
    opt = json.loads(swarm("optimal", "--world", str(world_file), "--json", check=True).stdout)
    assert {"paths", "cost"} <= set(opt) and opt["status"] == "optimal"
    assert opt["cost"] <= out["cost"] + 1e-9


def test_generate_writes_a_loadable_world(tmp_path):
    path = tmp_path / "g.json"
    swarm("generate", "--robots", "4", "--tasks", "9", "--variant", "mt", "--max-tasks", "3",
          "--side", "25", "55", "--graph", "ring", "-o", str(path), check=True)
    w = World.load(path)
    assert (w.n_robots, w.n_tasks, w.variant, w.max_tasks) == (4, 9, "mt", 3)
    assert not w.is_complete_graph
    data = json.loads(swarm("generate", "--robots", "3", check=True).stdout)
    assert data["variant"] == "st" and len(data["robots"]) == 3 and data["comm"] is None


@pytest.mark.parametrize("content, fragment", [
    (None, "cannot read world file"),
    ("{oops", "invalid JSON"),
    (json.dumps({"robots": [[0, 0, 1]], "tasks": [[1, 1]]}), "robots: expected shape"),
    (json.dumps({"robots": [[0, 0]], "tasks": [[1, 1], [2, 2]]}), "capacity"),
    (json.dumps({"robots": [[1e300, 0]], "tasks": [[1, 1]]}), "robots[0]: coordinates must lie within"),
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    (b"\xff\xfe{}", "not a text file"),
])
def test_bad_world_files_give_one_clear_line(tmp_path, content, fragment):
    path = tmp_path / "bad.json"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    proc = swarm("solve", "--world", str(path), "--json")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarm: error:") and fragment in lines[0]
    assert "bad.json" in lines[0]
    assert proc.stdout == ""


def test_unknown_algorithm(world_file):
    proc = swarm("solve", "--world", str(world_file), "--algorithm", "magic")
    assert proc.returncode == 2 and "unknown algorithm 'magic'" in proc.stderr


def test_demo_prints_a_table():
    out = swarm("demo", "--robots", "8", check=True).stdout
    for name in ("cbaa", "gcaa", "acalm", "% optimal", "iterations"):
        assert name in out


def _on_a_terminal(argv: list[str], timeout: float = 120) -> str:
    """Run a command with its stdout and stderr on a pseudo-terminal of 120 columns; return
    what the terminal received."""
    import fcntl
    import os
    import pty
    import struct
    import termios
    import time
    pid, fd = pty.fork()
    if pid == 0:
        fcntl.ioctl(1, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
        os.execv(argv[0], argv)
    out, deadline = b"", time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            chunk = os.read(fd, 4096)
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    os.waitpid(pid, 0)
    return out.decode(errors="replace")


@pytest.mark.slow
def test_a_long_optimum_shows_its_time_against_the_limit_on_a_terminal(tmp_path):
    """A 20-robot MT optimum takes seconds: the terminal shows the seconds spent of the
    limit while it solves; --quiet shows neither the notice nor the bar."""
    w = tmp_path / "w.json"
    w.write_text(json.dumps(generate(20, 80, variant="mt", max_tasks=4, side=40.0, seed=4).to_dict()))
    swarm = str(Path(sys.executable).parent / "swarm")
    seen = _on_a_terminal([swarm, "optimal", "--world", str(w), "--time-limit", "60"])
    assert "solving the exact optimum" in seen and "optimum: " in seen and "/60 s" in seen, seen[:2000]
    assert "optimum (highs, optimal)" in seen
    quiet = _on_a_terminal([swarm, "optimal", "--world", str(w), "--time-limit", "60", "--quiet"])
    assert "solving" not in quiet and "/60 s" not in quiet and "optimum (highs, optimal)" in quiet


def test_json_output_is_strict_json():
    """NaN and infinities (an optimum not found, a cost of an incomplete allocation) are
    written as null: other programs' JSON parsers refuse ``NaN``."""
    import numpy as np
    from swarm.jsonable import strict
    obj = {"cost": float("nan"), "bounds": (np.float64("inf"), 1.0), "bids": np.array([np.nan, 2.0]), "n": 3}
    assert json.loads(json.dumps(strict(obj), allow_nan=False)) == {"cost": None, "bounds": [None, 1.0],
                                                                     "bids": [None, 2.0], "n": 3}
