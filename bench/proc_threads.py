"""CPU time and wake-ups per thread of a process tree, sampled from ``/proc`` (Linux).

Why: most of a robot's CPU goes to waking its Zenoh thread for arrived copies, so how
often each thread of robots and router woke (its voluntary context switches) explains a
CPU figure that a total cannot. ``bench/side_by_side.py --threads`` runs one sampler per
run. The sampler reads every thread of the tree once a second and keeps each thread's
last reading, so a thread's final second is not counted; it costs about 2 % of a core
at 120 robots.
"""

from __future__ import annotations

import os
import re
import threading
from collections import defaultdict

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def _ppid_map() -> dict[int, int]:
    out = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat") as fh:
                    out[int(name)] = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    return out


def _thread(pid: int, tid: str) -> tuple[str, float, int] | None:
    """(name, CPU seconds, voluntary switches) of one thread, None if it ended."""
    try:
        with open(f"/proc/{pid}/task/{tid}/stat") as fh:
            head, rest = fh.read().rsplit(")", 1)
        with open(f"/proc/{pid}/task/{tid}/status") as fh:
            status = fh.read()
    except OSError:
        return None
    fields = rest.split()
    m = re.search(r"^voluntary_ctxt_switches:\s*(\d+)", status, re.M)
    return (head.split("(", 1)[1], (int(fields[11]) + int(fields[12])) / CLOCK_TICKS,
            int(m.group(1)) if m else 0)


class ThreadSampler:
    """Samples the threads of ``root`` (the "orchestrator" process) and of every process
    below it ("robots") until ``stop``; ``totals`` sums them by process kind and thread
    name (digits dropped: ``rx-0`` and ``rx-1`` are ``rx-``)."""

    def __init__(self, root: int, period_s: float = 1.0):
        self.root, self.period_s = root, period_s
        self.last: dict[tuple[int, str], tuple[str, str, float, int]] = {}
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._run, daemon=True)
        self._worker.start()

    def _sample(self) -> None:
        parents = _ppid_map()
        tree, grew = {self.root}, True
        while grew:
            below = {p for p, pp in parents.items() if pp in tree} - tree
            grew, tree = bool(below), tree | below
        for pid in tree:
            kind = "orchestrator" if pid == self.root else "robots"
            try:
                tids = os.listdir(f"/proc/{pid}/task")
            except OSError:
                continue
            for tid in tids:
                got = _thread(pid, tid)
                if got is not None:
                    self.last[(pid, tid)] = (kind, *got)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self._sample()

    def stop(self) -> dict[tuple[str, str], tuple[float, int]]:
        self._stop.set()
        self._worker.join()
        return self.totals()

    def totals(self) -> dict[tuple[str, str], tuple[float, int]]:
        """(kind, thread name) -> (CPU seconds, voluntary switches) over every thread seen."""
        out: dict[tuple[str, str], list] = defaultdict(lambda: [0.0, 0])
        for kind, name, cpu, wakes in self.last.values():
            t = out[(kind, re.sub(r"\d+", "", name))]
            t[0] += cpu
            t[1] += wakes
        return {k: (v[0], v[1]) for k, v in out.items()}
