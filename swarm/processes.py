"""Child processes that die with their parent, however the parent dies.

A pool worker or a robot process left running after its parent was killed with SIGKILL
keeps working for nobody, holds inherited file locks (a sweep folder's lock, so a resume
is refused) and, if it was stopped with SIGSTOP, never runs again. Linux's
``PR_SET_PDEATHSIG`` has the kernel send the child SIGKILL when its parent exits, which
also ends a stopped child. Elsewhere this is a no-op and children rely on their own
checks (``os.getppid``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor

_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int | None = None) -> bool:
    """Ask the kernel to SIGKILL this process when its parent exits. ``parent_pid``: the
    parent it expects; if that one is already gone (it died before this ran), exit now.
    Returns whether the kernel took the request."""
    taken = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            taken = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
        except (OSError, AttributeError):
            taken = False
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)
    return taken


def worker_pool(max_workers: int) -> ProcessPoolExecutor:
    """A process pool whose workers end with the process that made it."""
    return ProcessPoolExecutor(max_workers=max_workers, initializer=die_with_parent,
                               initargs=(os.getpid(),))
