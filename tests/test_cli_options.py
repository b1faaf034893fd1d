"""Every option of every subcommand refuses bad values the same way: one line
``swarm: error: <option>: ...``, exit 2, before anything runs (``swarm.options``)."""

import argparse
import subprocess
import sys

import pytest
from hypothesis import given, settings, strategies as st

from swarm import limits
from swarm.cli import build_parser, main


def _subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def _typed_options():
    """(subcommand, option string, action) for every option that validates its value."""
    out = []
    for name, p in _subcommands().items():
        for action in p._actions:
            if action.option_strings and getattr(action.type, "bad", None):
                out.append((name, action.option_strings[-1] if action.option_strings[-1].startswith("--")
                            else action.option_strings[0], action))
    return out


def _placeholders(p: argparse.ArgumentParser) -> list[str]:
    """Values for the positional arguments, so parsing reaches the option under test."""
    return ["placeholder" for a in p._actions if not a.option_strings and a.nargs != argparse.SUPPRESS
            and not isinstance(a, argparse._SubParsersAction)]


TYPED = _typed_options()


def test_every_number_option_goes_through_the_validation_layer():
    """No option parses a number with bare int/float (they take 'nan', '-3', '1e400')."""
    assert len(TYPED) > 40 and {c for c, _, _ in TYPED} >= {"solve", "generate", "run", "faults", "train"}
    raw = [(name, a.option_strings) for name, p in _subcommands().items() for a in p._actions
           if a.type in (int, float)]
    assert raw == []


@pytest.mark.parametrize("command,option,action", TYPED, ids=[f"{c} {o}" for c, o, _ in TYPED])
def test_bad_values_are_one_line_and_exit_2(command, option, action, capsys):
    p = _subcommands()[command]
    for bad in action.type.bad:
        with pytest.raises(SystemExit) as exc:
            main([command, *_placeholders(p), f"{option}={bad}"])
        assert exc.value.code == 2, (option, bad)
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("swarm: error: ") and option in lines[0], (bad, err)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_any_text_is_accepted_or_refused_plainly(data):
    """Whatever text reaches an option, its type returns a value or raises argparse's own
    error (which the parser turns into the one line), never anything else."""
    _, option, action = data.draw(st.sampled_from(TYPED))
    text = data.draw(st.one_of(st.text(max_size=30), st.from_regex(r"-?[0-9]{0,25}(\.[0-9]*)?(e-?[0-9]{1,4})?",
                                                                     fullmatch=True)))
    try:
        action.type(text)
    except argparse.ArgumentTypeError as exc:
        assert str(exc) and "\n" not in str(exc)


def test_absurd_sizes_are_refused_with_the_estimate(capsys):
    with pytest.raises(SystemExit) as exc:
        sys.exit(main(["generate", "--robots", "1000000"]))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("swarm: error: --robots: 1000000 robots x 1000000 tasks needs about") and "GiB" in err


def test_a_scenario_with_too_many_robot_processes_spawns_none(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "swarm", "run", "scenarios/cbaa.toml", "--out", str(tmp_path / "r"),
                           "--set", "world.robots=100000", "--set", "world.tasks=10"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "[world] robots: 100000 robot processes need" in proc.stderr
    assert not (tmp_path / "r").exists()


def test_the_emulator_sizes_stay_allowed():
    """The emulator issue's sizes (500 robot processes, 500 x 500 worlds) pass the guard
    wherever memory holds them (this machine: 24 GB)."""
    if limits.available_bytes() < 500 * limits.ROBOT_PROCESS_MB * 2**20:
        pytest.skip("this machine has less memory than 500 robot processes take")
    limits.check_robot_processes(500, "test")
    limits.check_world(500, 500, "test")


def test_version():
    proc = subprocess.run([sys.executable, "-m", "swarm", "--version"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.startswith("swarm ")
