"""The argument-validation layer of every ``swarm`` subcommand.

Why here: a bad value must be refused the same way whichever subcommand takes it, before
anything runs, as one line ``swarm: error: <option>: <what is wrong>`` and exit 2. Every
option that takes a number, a name or a path to write gets one of the types below, so
the commands themselves only see values they can use; ``Parser`` turns argparse's
usage-plus-message into that one line. Each type carries ``bad`` (values it refuses),
which the conformance test feeds to every option of every subcommand.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (subcommand parsers inherit it)."""

    def error(self, message: str):
        if message.startswith("argument "):
            message = message[len("argument "):]
        self.exit(2, f"{self.prog.split()[0]}: error: {message}\n")


def _typed(fn, name: str, bad: tuple):
    fn.__name__ = name       # argparse names the type in its own messages
    fn.bad = bad
    return fn


def _number(text: str, kind):
    try:
        value = kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def count(lo: int = 1, hi: int | None = None):
    """An integer in [lo, hi] (robot counts, worlds, workers, iterations)."""
    def parse(text: str) -> int:
        v = _number(text, int)
        if v < lo or (hi is not None and v > hi):
            span = f"at least {lo}" if hi is None else f"between {lo} and {hi}"
            raise argparse.ArgumentTypeError(f"{v} is out of range (must be {span})")
        return v
    bad = ("", "x", "1.5", str(lo - 1), "nan") + ((str(hi + 1),) if hi is not None else ())
    return _typed(parse, "count", bad)


#: numpy's seeds are unsigned 32-bit
SEED_MAX = 2**32 - 1
seed = count(0, SEED_MAX)


def number(lo: float | None = None, hi: float | None = None, *, above: bool = False):
    """A finite float >= lo (> lo with ``above``) and <= hi."""
    def parse(text: str) -> float:
        v = _number(text, float)
        low = lo is not None and (v <= lo if above else v < lo)
        if low or (hi is not None and v > hi):
            parts = []
            if lo is not None:
                parts.append(f"{'above' if above else 'at least'} {lo:g}")
            if hi is not None:
                parts.append(f"at most {hi:g}")
            raise argparse.ArgumentTypeError(f"{v:g} is out of range (must be {' and '.join(parts)})")
        return v
    bad = ["", "x", "nan", "inf", "1e400"]
    if lo is not None:
        bad.append(str(lo) if above else str(lo - 1))
    if hi is not None:
        bad.append(str(hi + 1))
    return _typed(parse, "number", tuple(bad))


seconds = number(0.0, above=True)
probability = number(0.0, 1.0)


def one_of(names_fn, what: str):
    """A name among ``names_fn()`` (looked up when parsing: plugins may add names)."""
    def parse(text: str) -> str:
        names = list(names_fn())
        if text not in names:
            raise argparse.ArgumentTypeError(f"unknown {what} {text!r} (one of {', '.join(names)})")
        return text
    return _typed(parse, what, ("", "no-such-name"))


def output_file(text: str) -> Path:
    """A file to write: its folder must exist and it must not be a folder."""
    if not text:
        raise argparse.ArgumentTypeError("empty path")
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder, not a file")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise argparse.ArgumentTypeError(f"{text}: folder {parent} is not writable")
    return p


_typed(output_file, "file", ("", "/nonexistent-folder/x.json", "/"))


def bad_values(action: argparse.Action) -> tuple:
    """Values the option ``action`` refuses (empty for free text and flags)."""
    return tuple(getattr(action.type, "bad", ()))

