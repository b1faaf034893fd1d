"""Sizes this machine can hold, refused up front with the estimate.

Why: a world too large for memory fails deep inside numpy ("cannot allocate 14.6 TiB")
or, in the emulator, after spawning thousands of processes. The estimates are coarse on
purpose (a refusal names what it assumed); the sizes the project targets (500 robot
processes, thesis worlds) stay well inside them.
"""

from __future__ import annotations

import os
import resource

from .errors import UserError
from .world import MT_TASKS_PER_ROBOT

#: float64 robot x task matrices an algorithm and its engine hold at once (costs, bids,
#: winners, the team's stacked messages, ...), a generous count
MATRICES = 16
#: memory of one robot process (proportional set size measured at 500 robots is about
#: 20 MB; RSS with shared pages counted whole about 45 MB)
ROBOT_PROCESS_MB = 30
#: threads one robot process runs (main, bid pump, Zenoh's worker, Python's helpers)
ROBOT_THREADS = 6


def available_bytes() -> int:
    """Memory available to new work (``MemAvailable``), else physical memory."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def _gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB"


def world_problem(robots: int, tasks: int) -> str | None:
    """Why a world of this size would not fit in the memory available, or None."""
    need = 8 * robots * tasks * MATRICES + robots * robots
    have = available_bytes()
    if need > have:
        return (f"{robots} robots x {tasks} tasks needs about {_gib(need)} "
                f"for its matrices; this machine has {_gib(have)} available")
    return None


def check_world(robots: int, tasks: int, where: str) -> None:
    """Refuse a world whose matrices would not fit in the memory available."""
    problem = world_problem(robots, tasks)
    if problem:
        raise UserError(f"{where}: {problem}")


def check_team(robots: int, variant: str, where: str) -> None:
    """``check_world`` for a generated world of ``robots`` whose task count is drawn
    (one per robot in ST, at most ``max(MT_TASKS_PER_ROBOT)`` per robot in MT)."""
    check_world(robots, robots * (max(MT_TASKS_PER_ROBOT) if variant == "mt" else 1), where)


def check_robot_processes(n: int, where: str) -> None:
    """Refuse to spawn more robot processes than memory and the process limit allow."""
    need = n * ROBOT_PROCESS_MB * 2**20
    have = available_bytes()
    if need > have:
        raise UserError(f"{where}: {n} robot processes need about {_gib(need)} "
                        f"({ROBOT_PROCESS_MB} MB each); this machine has {_gib(have)} available")
    soft, _ = resource.getrlimit(resource.RLIMIT_NPROC)
    if soft != resource.RLIM_INFINITY and n * ROBOT_THREADS > soft:
        raise UserError(f"{where}: {n} robot processes run about {n * ROBOT_THREADS} threads; "
                        f"the process limit (ulimit -u) is {soft}")
