"""Every shell command in the README runs as written, so the README cannot drift.

The commands are read from the README's ```bash blocks. Each must match one entry of
``HOW``: quick ones run in the default test run, long ones under the ``heavy`` marker,
the ones that take many minutes to hours are *started* as written under ``heavy`` (run for
``STARTED_S`` seconds, then stopped with their whole process group: options, files and the
first stretch of work are checked without the hours, and nothing they started may outlive
them), and the few that need another host say why they are not run here. A README command that
matches no entry fails the inventory test: whoever adds one decides here how it is
checked. Commands run in a scratch folder that links the checkout's ``.venv``,
``scenarios`` and ``bench``, so what they write stays out of the checkout.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: how long a started command runs before it is stopped
STARTED_S = 15.0

#: (pattern on the command, how): "quick", "heavy", or why it is not run here
HOW = [
    (r"^make (demo|test)\b", "make demo and make test are what runs this suite"),
    (r"^\.venv/bin/swarm generate ", "quick"),
    (r"^\.venv/bin/swarm solve ", "quick"),
    (r"^\.venv/bin/swarm optimal ", "quick"),
    (r"^\.venv/bin/swarm demo ", "quick"),
    (r"^\.venv/bin/swarm run scenarios/acalm\.toml ", "quick"),
    (r"^swarm credentials ", "quick"),
    (r"^swarm run .*--spawn none", "tests/test_netns.py and test_security.py run the printed commands on "
                                   "robots in other network namespaces"),
    (r"^robot-agent ", "runs on another host (tests/test_netns.py runs it in another namespace)"),
    (r"^scp ", "copies to another host"),
    (r"^\.venv/bin/swarm sweep scenarios/experiments/st_quick\.toml", "heavy"),
    (r"^\.venv/bin/swarm report runs/st_quick", "heavy"),
    (r"^\.venv/bin/swarm faults ", "heavy"),
    (r"^\.venv/bin/swarm train ", "started"),
    (r"^\.venv/bin/swarm train-owners\b", "started"),
    (r"^\.venv/bin/swarm evaluate ", "heavy"),
    # the benchmarks that take a minute or two run as written; the others take many minutes
    # to hours (their figures are quoted with these commands) and are started
    (r"^\.venv/bin/python bench/(async_engine|async_vs_sync|mt_optimum|router_acl)\.py", "heavy"),
    (r"^\.venv/bin/python bench/(?!(async_engine|async_vs_sync|mt_optimum|router_acl)\.py)", "started"),
    (r"^\.venv/bin/swarm sweep scenarios/experiments/(st|mt)_thesis\.toml(?!.* --executor)", "started"),
    (r"^\.venv/bin/ray (start|stop|get-auth-token)\b", "starts or stops a Ray cluster across machines; "
                                        "tests/test_executors.py starts and stops a local one"),
    (r"^\.venv/bin/swarm sweep .* --executor ray", "tests/test_executors.py runs sweeps on a Ray cluster it starts"),
]


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            cmd = re.sub(r"\s+#.*$", "", line).strip()
            if cmd and not cmd.startswith("#"):
                out.append(cmd)
    return out


def how(cmd: str) -> str | None:
    found = [h for pattern, h in HOW if re.search(pattern, cmd)]
    return found[0] if len(found) == 1 else None


COMMANDS = readme_commands()


def test_every_readme_command_is_checked_one_way():
    assert len(COMMANDS) > 20
    unplaced = [c for c in COMMANDS if how(c) is None]
    assert not unplaced, f"README commands with no (or several) entries in HOW: {unplaced}"


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    d = tmp_path_factory.mktemp("readme")
    for name in (".venv", "scenarios", "bench", "swarm", "robot_agent", "orchestrator"):
        (d / name).symlink_to(ROOT / name)
    (d.parent / "base").symlink_to(ROOT)      # the second checkout of bench/side_by_side.py
    return d


def _env() -> dict:
    path = f"{ROOT / '.venv' / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}"   # `swarm`, `robot-agent`
    return {**os.environ, "PATH": path}


def _run(cmd: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, shell=True, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env=_env())


def _processes_in(folder: Path) -> list[int]:
    """Processes whose working folder is ``folder`` or below (what a command left running)."""
    out = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and Path(os.readlink(proc / "cwd")).is_relative_to(folder.resolve()):
                out.append(int(proc.name))
        except OSError:
            pass
    return out


def _start(cmd: str, cwd: Path, seconds: float) -> tuple[int | None, str]:
    """Runs ``cmd`` for at most ``seconds`` in a process group of its own, then stops the group
    with SIGTERM (SIGKILL 30 s later); gives the exit status if it ended by itself, and stderr."""
    proc = subprocess.Popen(cmd, shell=True, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, env=_env(), start_new_session=True)
    try:
        _, err = proc.communicate(timeout=seconds)
        return proc.returncode, err
    except subprocess.TimeoutExpired:
        pass
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
    return None, err


def _check(kind: str, scratch: Path, timeout: float) -> None:
    ran = 0
    for cmd in COMMANDS:       # in the README's order: later commands use what earlier ones wrote
        if how(cmd) != kind:
            continue
        proc = _run(cmd, scratch, timeout)
        assert proc.returncode == 0, f"{cmd}\n--- stderr\n{proc.stderr[-3000:]}"
        assert "Traceback" not in proc.stderr, f"{cmd}\n{proc.stderr[-3000:]}"
        ran += 1
    assert ran > 0


@pytest.mark.multiprocess
def test_quick_readme_commands_run_as_written(scratch):
    _check("quick", scratch, timeout=300)
    assert (scratch / "world.json").exists() and (scratch / "creds" / "robot-29.json5").exists()


@pytest.mark.heavy
@pytest.mark.timeout(900)
def test_the_longest_readme_commands_start_as_written(scratch):
    """Each runs STARTED_S seconds without failing (or ends by itself with exit 0), prints no
    traceback, and leaves no process behind once its group is stopped."""
    started = [c for c in COMMANDS if how(c) == "started"]
    assert len(started) >= 10
    for cmd in started:
        rc, err = _start(cmd, scratch, STARTED_S)
        assert rc in (None, 0), f"{cmd}: exit {rc} within {STARTED_S:.0f} s\n{err[-3000:]}"
        assert "Traceback" not in err, f"{cmd}\n{err[-3000:]}"
        deadline = time.monotonic() + 15
        while _processes_in(scratch) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert not _processes_in(scratch), f"{cmd}: processes left after its group was stopped"


@pytest.mark.heavy
@pytest.mark.timeout(1800)      # a sweep, a report, 350 fault runs, an evaluation, four benchmarks
def test_long_readme_commands_run_as_written(scratch):
    _run(".venv/bin/swarm generate --robots 15 -o world.json", scratch, 60)
    _check("heavy", scratch, timeout=1500)
    assert (scratch / "runs" / "st_quick" / "report" / "report.md").exists()
