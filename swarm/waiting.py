"""A progress bar for a wait whose bound is known but whose work reports nothing (an exact
optimum under its time limit): the seconds spent against the limit, on stderr, ticking from
a thread, so a user at a terminal sees the command is working and how long it may take.
Shown only on a terminal (tqdm's ``disable=None``); logs keep the one-line notice."""

from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager

TICK_S = 0.5


@contextmanager
def wait_bar(desc: str, limit_s: float | None, *, quiet: bool = False):
    """Show ``desc`` with the elapsed seconds (of ``limit_s`` when there is one) while the
    ``with`` block runs."""
    if quiet:
        yield
        return
    from tqdm import tqdm
    total = float(limit_s) if limit_s else None
    bar = tqdm(total=total, desc=desc, unit="s", file=sys.stderr, disable=None, leave=False,
               bar_format="{desc}: {bar}| {n:.0f}/{total:.0f} s" if total else "{desc}: {n:.0f} s")
    stop = threading.Event()
    t0 = time.monotonic()

    def tick():
        while not stop.wait(TICK_S):
            bar.n = min(time.monotonic() - t0, total) if total else time.monotonic() - t0
            bar.refresh()

    ticker = threading.Thread(target=tick, name="wait-bar", daemon=True)
    ticker.start()
    try:
        yield
    finally:
        stop.set()
        ticker.join()
        bar.close()
