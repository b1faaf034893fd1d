"""Every shell command in the README runs as written, so the README cannot drift.

The commands are read from the README's ```bash blocks. Each must match one entry of
``HOW``: quick ones run in the default test run, long ones under the ``heavy`` marker,
and the few that need another host say why they are not run here. A README command that
matches no entry fails the inventory test: whoever adds one decides here how it is
checked. Commands run in a scratch folder that links the checkout's ``.venv``,
``scenarios`` and ``bench``, so what they write stays out of the checkout.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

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
    (r"^\.venv/bin/swarm train ", "a training run (minutes); tests/test_learned.py trains small ones"),
    (r"^\.venv/bin/swarm evaluate ", "heavy"),
    # the benchmarks that take a minute or two run as written; the others take many minutes
    # to hours (their figures are quoted with these commands) and are run by hand
    (r"^\.venv/bin/python bench/(async_engine|async_vs_sync|mt_optimum|router_acl)\.py", "heavy"),
    (r"^\.venv/bin/python bench/(?!(async_engine|async_vs_sync|mt_optimum|router_acl)\.py)",
     "a benchmark of many minutes to hours, run by hand"),
    (r"^\.venv/bin/swarm sweep scenarios/experiments/(st|mt)_thesis\.toml(?!.* --executor)",
     "a thesis-size sweep (hours)"),
    (r"^\.venv/bin/ray (start|stop)\b", "starts or stops a Ray cluster across machines; "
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
    for name in (".venv", "scenarios", "bench"):
        (d / name).symlink_to(ROOT / name)
    return d


def _run(cmd: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    path = f"{ROOT / '.venv' / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}"   # `swarm`, `robot-agent`
    return subprocess.run(cmd, shell=True, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PATH": path})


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
@pytest.mark.timeout(1800)      # a sweep, a report, 350 fault runs, an evaluation, four benchmarks
def test_long_readme_commands_run_as_written(scratch):
    _run(".venv/bin/swarm generate --robots 15 -o world.json", scratch, 60)
    _check("heavy", scratch, timeout=1500)
    assert (scratch / "runs" / "st_quick" / "report" / "report.md").exists()
