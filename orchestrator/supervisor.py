"""The robot processes of one run: spawn, respawn, signal, reap.

Each robot is one ``robot-agent`` process (``subprocess.Popen``) in its own session and
process group, so a signal reaches the robot and anything it started; its stdout and
stderr go to ``logs/robot-<i>.log`` in the run folder (a restart appends). Robots get
``--parent-pid`` and leave when this process goes. Stopping is SIGTERM to every process
group, then SIGKILL after a grace period, then a wait for each exit status. Robots
started by hand have no process here; what the run decides about deaths is the
monitor's (``orchestrator.monitor``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def robot_agent_command() -> list[str]:
    exe = Path(sys.executable).with_name("robot-agent")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "robot_agent"]


def proc_state(pid: int) -> str:
    """The state letter of /proc/<pid>/stat (R, S, T = stopped, Z = zombie...)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return "?"


def _killpg(p: subprocess.Popen, sig) -> None:
    try:      # the whole group: the robot and anything it may have started
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


class Supervisor:
    def __init__(self, run_id: str, logs: Path, *, nice: int = 0):
        self.run_id = run_id
        self.logs = Path(logs)
        self.nice = nice
        self.procs: dict[int, subprocess.Popen] = {}
        self.exit_codes: dict[int, int | None] = {}
        self.old_procs: list[tuple[int, subprocess.Popen]] = []   # replaced by a restart
        self._args = None
        self._config_for = None

    def log_path(self, i: int) -> Path:
        return self.logs / f"robot-{i}.log"

    def spawn_all(self, ids, endpoints: list[str], config_for=None) -> None:
        """Start robots ``ids`` at once (start-up runs in parallel), connected to
        ``endpoints``; ``config_for(i)``: robot i's Zenoh configuration file (its
        credential), if any."""
        self._config_for = config_for
        env = dict(os.environ)
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = "1"      # 120 processes must not each start a BLAS thread pool
        conn = [a for ep in endpoints for a in ("--connect", ep)]
        self._args = (robot_agent_command(), conn, env)
        for i in ids:
            self.spawn(i)

    def spawn(self, i: int, mode: str = "wb") -> None:
        base, conn, env = self._args
        cfg = ["--config", str(self._config_for(i))] if self._config_for else []
        cmd = base + cfg + conn + ["--run", self.run_id, "--robot", str(i), "--parent-pid", str(os.getpid())]
        logf = open(self.log_path(i), mode)
        try:
            self.procs[i] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=logf,
                                             stderr=subprocess.STDOUT, start_new_session=True,
                                             env=env, close_fds=True)
        finally:
            logf.close()
        if self.nice:
            try:      # the router lives in this process: it must not starve behind robots
                os.setpriority(os.PRIO_PROCESS, self.procs[i].pid, self.nice)
            except OSError:
                pass

    def kill(self, i: int) -> bool:
        """SIGKILL to robot i's group; False when it was not started here."""
        p = self.procs.get(i)
        if p is None:
            return False
        _killpg(p, signal.SIGKILL)
        return True

    def respawn(self, i: int, why: str) -> bool:
        """Robot i again as a fresh process (after its old one exits); False when it was
        not started here."""
        old = self.procs.get(i)
        if old is None:
            return False
        try:
            rc = old.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            rc = None
        self.old_procs.append((i, old))
        self.exit_codes.pop(i, None)
        with open(self.log_path(i), "ab") as fh:
            fh.write(f"\n--- {why} (previous exit {rc}) ---\n".encode())
        self.spawn(i, mode="ab")
        return True

    def signal(self, i: int, sig) -> None:
        p = self.procs.get(i)
        if p is not None and p.poll() is None:
            _killpg(p, sig)

    def poll(self) -> list[tuple[int, int, int]]:
        """Robots whose process exited since the last poll: (robot, pid, exit status)."""
        out = []
        for i, p in self.procs.items():
            if i in self.exit_codes:
                continue
            rc = p.poll()
            if rc is not None:
                self.exit_codes[i] = rc
                out.append((i, p.pid, rc))
        return out

    def running(self) -> list[int]:
        return [i for i in self.procs if self.is_running(i)]

    def is_running(self, i: int) -> bool:
        p = self.procs.get(i)
        return p is not None and p.poll() is None

    def stopped(self, ids) -> list[int]:
        """Those of ``ids`` whose process is stopped (SIGSTOP)."""
        return [i for i in ids if i in self.procs and proc_state(self.procs[i].pid) == "T"]

    def kill_all(self, sig) -> None:
        for p in list(self.procs.values()) + [p for _, p in self.old_procs]:
            if p.returncode is None:
                _killpg(p, sig)

    def terminate(self, grace_s: float = 2.0) -> None:
        """SIGTERM to every group, SIGKILL to what is left after ``grace_s``, then reap."""
        self.kill_all(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(p.poll() is None for p in self.procs.values()):
            time.sleep(0.05)
        self.kill_all(signal.SIGKILL)
        self.reap()

    def reap(self, wait_s: float = 5.0) -> None:
        for i, p in self.procs.items():
            try:
                rc = p.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                rc = None
            self.exit_codes.setdefault(i, rc)
        for _, p in self.old_procs:
            try:
                p.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                pass
