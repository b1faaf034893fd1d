"""--executor ray on a real local Ray cluster (``ray start --head``, started and stopped
here): a sweep, its resume and an evaluation with its optimum precompute give the local
pool's results in every column but timings; bad executor options are one line, exit 2."""

from __future__ import annotations

import csv
import fcntl
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from swarm import cli

ROOT = Path(__file__).resolve().parent.parent
MT_QUICK = ROOT / "scenarios" / "experiments" / "mt_quick.toml"
RAY = Path(sys.executable).parent / "ray"
#: columns that hold timings (they differ run to run)
TIMINGS = {"time_s", "optimal_s", "wall_s", "solve_s"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Cluster:
    """A one-node Ray cluster of 2 CPUs, as a user starts one (``ray start --head``)."""

    def __init__(self, tmp_path: Path):
        # As the README says: the head needs the cluster's token first (Ray >= 2.61 refuses
        # to start without one); a client on this host reads the same ~/.ray/auth_token.
        # Locked: two test workers making it at once could leave each a different token.
        with open(Path(tempfile.gettempdir()) / "swarm-tests-ray-token.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            subprocess.run([str(RAY), "get-auth-token", "--generate"], check=True, capture_output=True)
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.log_path = tmp_path / "ray_start.log"
        self._log = open(self.log_path, "w")
        self.head = subprocess.Popen(
            [str(RAY), "start", "--head", "--block", f"--port={self.port}", "--num-cpus=2",
             "--node-ip-address=127.0.0.1", "--include-dashboard=false", "--disable-usage-stats",
             "--object-store-memory=200000000"],
            stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + 90
        while subprocess.run([str(RAY), "status", f"--address={self.address}"], capture_output=True).returncode:
            assert self.head.poll() is None, self.log_path.read_text()[-2000:]
            assert time.monotonic() < deadline, "the Ray head did not come up in 90 s"
            time.sleep(1)

    def stop(self) -> None:
        """Kill every process of the cluster (its own process group: other Ray instances stay)."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.head.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.head.wait(20)
            except subprocess.TimeoutExpired:
                pass
        self._log.close()


@pytest.fixture
def ray_cluster(tmp_path):
    pytest.importorskip("ray", reason="the ray extra is not installed")
    cluster = _Cluster(tmp_path)
    try:
        yield cluster
    finally:
        cluster.stop()


def _table(path: Path, drop=TIMINGS) -> dict:
    with open(path, newline="") as fh:
        rows = [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(fh)]
    return {(r["size"], r["world"], r["algorithm"]): r for r in rows}


def _optima(folder: Path) -> dict:
    return {str(p.relative_to(folder)): {k: v for k, v in json.loads(p.read_text()).items() if k not in TIMINGS}
            for p in sorted(folder.glob("optimum/*/*.json"))}


def _cache(path: Path) -> dict:
    recs = [json.loads(line) for line in path.read_text().splitlines()]
    return {r["k"]: {k: v for k, v in r.items() if k not in TIMINGS} for r in recs}


@pytest.mark.slow
def test_sweep_and_evaluate_on_ray_equal_the_local_pool_then_run_beside_the_dead_cluster(
        ray_cluster, tmp_path, capsys):
    address = ray_cluster.address
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    common = [str(MT_QUICK), "--worlds", "4", "-q"]
    assert cli.main(["sweep", *common, "-o", str(local), "-j", "2"]) == 0
    assert cli.main(["sweep", *common, "-o", str(on_ray), "--executor", "ray", "--address", address]) == 0
    a, b = _table(local / "results.csv"), _table(on_ray / "results.csv")
    assert len(a) == 12 and a == b
    assert all(r["optimal_status"] == "optimal" for r in b.values())
    assert _optima(local) == _optima(on_ray) and len(_optima(on_ray)) == 12
    # a resume on the cluster finds everything done and writes nothing
    before = (on_ray / "results.csv").read_bytes()
    capsys.readouterr()
    assert cli.main(["sweep", *common, "-o", str(on_ray), "--executor", "ray", "--address", address]) == 0
    assert "12 worlds already done; 0 to run" in capsys.readouterr().out
    assert (on_ray / "results.csv").read_bytes() == before

    # the evaluation solves its missing optima on the cluster, then runs the bidders there
    ev = ["evaluate", "--sizes", "5", "--worlds", "6", "--solve-missing", "--algorithms", "cbba",
          "--baselines", "cbba", "-q"]
    assert cli.main([*ev, "--cache", str(tmp_path / "c_local"), "-o", str(tmp_path / "e_local")]) == 0
    assert cli.main([*ev, "--cache", str(tmp_path / "c_ray"), "-o", str(tmp_path / "e_ray"),
                     "--executor", "ray", "--address", address]) == 0
    assert _cache(tmp_path / "c_local" / "valid5.jsonl") == _cache(tmp_path / "c_ray" / "valid5.jsonl")
    ea, eb = _table(tmp_path / "e_local" / "results.csv"), _table(tmp_path / "e_ray" / "results.csv")
    assert len(ea) == 6 and ea == eb

    # Ray's own default joins the last `ray start` of the machine and waits minutes when that
    # cluster is gone; without --address (and RAY_ADDRESS) the run starts its own instance
    ray_cluster.stop()
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    p = subprocess.run([sys.executable, "-m", "swarm", "sweep", str(MT_QUICK), "--worlds", "2", "-q",
                        "-o", str(tmp_path / "private"), "--executor", "ray"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert len(_table(tmp_path / "private" / "results.csv")) == 6


def _swarm(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.mark.parametrize("options, says", [
    (["--address", "127.0.0.1:6379"], "--address: only with --executor ray"),
    (["--executor", "dask"], "--executor: unknown executor 'dask'"),
    (["--executor", "ray", "--address", "nowhere"], "--address: 'nowhere' is not HOST:PORT"),
    (["--executor", "ray", "--address", f"127.0.0.1:{_free_port()}"], "--address: no Ray cluster at"),
])
def test_bad_executor_options_are_one_line(tmp_path, options, says):
    if "ray" in options:
        pytest.importorskip("ray", reason="the ray extra is not installed")
    p = _swarm("sweep", str(MT_QUICK), "-o", str(tmp_path / "out"), "-q", *options)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines() == [p.stderr.strip()] and says in p.stderr
    assert not (tmp_path / "out" / "results.csv").exists()
