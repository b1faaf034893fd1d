"""Run folders are unique per run and have one writer: two `swarm run` started at the
same moment write two folders whose results and recordings are whole; a run pointed at a
folder another run holds, or one that holds an earlier run, is refused with one line."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.recording import read_recording

pytestmark = pytest.mark.multiprocess

ROOT = Path(__file__).resolve().parents[1]
SWARM = [sys.executable, "-m", "swarm.cli", "run"]
SMALL = ["--set", "world.robots=5", "--set", "world.tasks=5", "--quiet"]


def _results_path(stdout: str) -> Path:
    line = [x for x in stdout.splitlines() if x.startswith("results: ")][-1]
    return Path(line.split("results: ", 1)[1])


def test_two_runs_started_together_write_two_whole_folders(tmp_path):
    cmd = SWARM + [str(ROOT / "scenarios" / "cbaa.toml")] + SMALL
    procs = [subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=180) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in outs]
    folders = [(tmp_path / _results_path(out)).parent for out, _ in outs]
    assert folders[0] != folders[1]
    for folder in folders:
        res = json.loads((folder / "results.json").read_text())
        assert res["status"] == "converged" and folder.name == res["run"]
        rec = read_recording(folder / "recording.rrd")
        assert rec["iterations"] and "converged" in " ".join(rec["events"])
    # a folder holds one run: another run into it would mix the two runs' files
    before = (folders[0] / "results.json").read_bytes()
    again = subprocess.run(cmd + ["--out", str(folders[0])], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2
    lines = again.stderr.strip().splitlines()
    run = json.loads(before)["run"]
    assert len(lines) == 1 and "holds an earlier run" in lines[0] and run in lines[0], again.stderr
    assert (folders[0] / "results.json").read_bytes() == before


def test_a_folder_in_use_is_refused(tmp_path):
    """The first run waits for robots started by hand (none come); meanwhile a second run
    on its folder is refused, and the first one's files are untouched by it."""
    import signal
    out = tmp_path / "shared"
    scenario = str(ROOT / "scenarios" / "cbaa.toml")
    first = subprocess.Popen(SWARM + [scenario, "--out", str(out), "--spawn", "none",
                                      "--ready-timeout", "60"] + SMALL,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "results.json").exists():
            assert time.monotonic() < deadline and first.poll() is None, "the first run never started"
            time.sleep(0.05)
        second = subprocess.run(SWARM + [scenario, "--out", str(out)] + SMALL,
                                capture_output=True, text=True, timeout=60)
        assert second.returncode == 2
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and "another run" in lines[0] and str(out) in lines[0], second.stderr
        assert json.loads((out / "results.json").read_text())["status"] == "running"
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=60)
    assert first.returncode == 143      # 128 + SIGTERM, as a shell reports it
    assert json.loads((out / "results.json").read_text())["status"] == "interrupted"

