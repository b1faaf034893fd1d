"""The robot processes of one run: spawn, respawn, signal, reap.

Each robot is one ``robot-agent`` process in its own session and process group, so a
signal reaches the robot and anything it started; its stdout and stderr go to
``logs/robot-<i>.log`` in the run folder (a restart appends). Robots are forked by a
``Launcher`` (``robot_agent.launcher``: Python, numpy, zenoh and the algorithms imported
once, not once per robot); they die with the launcher, which dies with this process.
Stopping is SIGTERM to every process group, then SIGKILL after a grace period, then a
wait for each exit status. Robots started by hand have no process here; what the run
decides about deaths is the monitor's (``orchestrator.monitor``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

#: Seconds to wait for the launcher's answer to one spawn request (it forks at once; a
#: host starting hundreds of robots can be slow).
SPAWN_TIMEOUT_S = 60.0


class LauncherGone(RuntimeError):
    """The launcher process exited (or never answered)."""


class RobotProcess:
    """A robot forked by the launcher, with the part of ``subprocess.Popen``'s interface
    the supervisor uses (``pid``, ``returncode``, ``poll``, ``wait``). It is not this
    process's child, so its exit status comes from the launcher."""

    def __init__(self, pid: int, launcher: "Launcher"):
        self.pid = pid
        self._launcher = launcher

    @property
    def returncode(self) -> int | None:
        return self._launcher.exit_status(self.pid)

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._launcher.changed:
            while self.returncode is None:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise subprocess.TimeoutExpired("robot-agent", timeout)
                self._launcher.changed.wait(left)
        return self.returncode


class Launcher:
    """The orchestrator's end of ``robot_agent.launcher``: spawn requests in, pids and
    exit statuses out (read by one thread). If the launcher dies its robots die with it
    (their exits are reported as SIGKILL) and the next spawn starts a new launcher."""

    def __init__(self, env: dict):
        self.env = env
        self.changed = threading.Condition()
        self._proc: subprocess.Popen | None = None
        self._replies: dict[int, dict] = {}
        self._exits: dict[int, int] = {}
        self._children: set[int] = set()
        self.orphaned: set[int] = set()      # robots that died because the launcher did
        self.exit_of_launcher: int | None = None
        self._tag = 0

    def _start(self) -> None:
        cmd = [sys.executable, "-m", "robot_agent.launcher", "--parent-pid", str(os.getpid())]
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      env=self.env, start_new_session=True, close_fds=True)
        threading.Thread(target=self._read, args=(self._proc,), name="launcher-reader",
                         daemon=True).start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            with self.changed:
                if "exited" in msg:
                    self._exits[int(msg["exited"])] = int(msg["rc"])
                elif "spawned" in msg and isinstance(msg["spawned"], int):
                    self._replies[msg["spawned"]] = msg
                    if "pid" in msg:
                        self._children.add(int(msg["pid"]))
                self.changed.notify_all()
        rc = proc.wait()
        with self.changed:      # its children died with it
            self.exit_of_launcher = rc
            for pid in self._children:
                if pid not in self._exits:
                    self._exits[pid] = -signal.SIGKILL
                    self.orphaned.add(pid)
            if self._proc is proc:
                self._proc = None
            self.changed.notify_all()

    def exit_status(self, pid: int) -> int | None:
        return self._exits.get(pid)

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def request(self, argv: list[str], log: Path, append: bool, nice: int) -> int:
        """Ask for one robot process; returns a tag for ``result``."""
        with self.changed:
            if self._proc is None:
                self._start()
            self._tag += 1
            tag = self._tag
            line = json.dumps({"spawn": tag, "argv": argv, "log": str(log), "append": append,
                               "nice": nice}) + "\n"
            try:
                self._proc.stdin.write(line.encode())
                self._proc.stdin.flush()
            except (BrokenPipeError, OSError) as exc:
                raise LauncherGone(f"the robot launcher is gone: {exc}") from None
        return tag

    def result(self, tag: int) -> RobotProcess:
        deadline = time.monotonic() + SPAWN_TIMEOUT_S
        with self.changed:
            while tag not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LauncherGone(f"the robot launcher did not answer in {SPAWN_TIMEOUT_S:.0f} s")
                if self._proc is None:
                    raise LauncherGone("the robot launcher exited")
                self.changed.wait(min(left, 0.5))
            reply = self._replies.pop(tag)
        if "pid" not in reply:
            raise LauncherGone(f"the robot launcher could not start a robot: {reply.get('error')}")
        return RobotProcess(int(reply["pid"]), self)

    def close(self) -> None:
        """End the launcher (its stdin closes; any robot still running dies with it)."""
        proc = self._proc
        if proc is None:
            return
        try:
            proc.stdin.close()
        except OSError:
            pass
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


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


def _killpg(p: RobotProcess, sig) -> None:
    try:      # the whole group: the robot and anything it may have started
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


class Supervisor:
    def __init__(self, run_id: str, logs: Path, *, nice: int = 0):
        self.run_id = run_id
        self.logs = Path(logs)
        self.nice = nice
        self.procs: dict[int, RobotProcess] = {}
        self.exit_codes: dict[int, int | None] = {}
        self.old_procs: list[tuple[int, RobotProcess]] = []   # replaced by a restart
        self._conn: list[str] = []
        self.launcher: Launcher | None = None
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
        self._conn = [a for ep in endpoints for a in ("--connect", ep)]
        self.launcher = Launcher(env)
        tags = {i: self._request(i, append=False) for i in ids}
        for i, tag in tags.items():
            self.procs[i] = self.launcher.result(tag)

    def _request(self, i: int, append: bool) -> int:
        # niceness: the router lives in this process and must not starve behind robots
        cfg = ["--config", str(self._config_for(i))] if self._config_for else []
        argv = cfg + self._conn + ["--run", self.run_id, "--robot", str(i)]
        return self.launcher.request(argv, self.log_path(i), append, self.nice)

    def spawn(self, i: int, append: bool = False) -> None:
        self.procs[i] = self.launcher.result(self._request(i, append))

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
        self.spawn(i, append=True)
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

    def exit_text(self, i: int, pid: int, rc: int) -> str:
        """How robot i's process ended, in words."""
        if self.launcher is not None and pid in self.launcher.orphaned:
            how = self.launcher.exit_of_launcher
            how = f"was killed by signal {-how}" if how is not None and how < 0 else f"exited with status {how}"
            return f"robot {i} (pid {pid}) ended with the robot launcher, which {how}"
        how = f"killed by signal {-rc}" if rc < 0 else f"exited with status {rc}"
        return f"robot {i} (pid {pid}) {how}"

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
        if self.launcher is not None:
            self.launcher.close()
