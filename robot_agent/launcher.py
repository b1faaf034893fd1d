"""A fork server for robot processes: import once, then start each robot with ``fork``.

A robot process spends most of its start-up CPU importing Python, numpy, zenoh and the
algorithms (about 0.3 s each; 500 robots on 2 cores wait minutes for it). The launcher
imports all of that once and forks one child per robot. Each child is still its own OS
process with its own Zenoh session: the launcher never opens a session (forking after
``zenoh.open`` hangs the child) and starts no thread, so a fork copies a quiet
interpreter.

``python -m robot_agent.launcher --parent-pid PID`` reads JSON lines on stdin and writes
JSON lines on stdout:

    {"spawn": TAG, "argv": [robot-agent arguments], "log": PATH, "append": bool, "nice": N}
      -> {"spawned": TAG, "pid": PID}  or  {"spawned": TAG, "error": "..."}
    (a child exits)  -> {"exited": PID, "rc": STATUS}   (negative: killed by that signal)

Each child starts a new session (its own process group, as ``start_new_session``),
writes stdout and stderr to its log, runs ``robot_agent.__main__.main(argv)`` and dies
with the launcher (``PR_SET_PDEATHSIG``); the launcher dies with its parent, the
orchestrator, so a SIGKILLed orchestrator leaves no robot behind, stopped ones included.
The orchestrator's side is ``orchestrator.supervisor.Launcher``.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import select
import signal
import sys
import traceback

import setproctitle


def _preload() -> None:
    """What every robot imports (the point of the launcher)."""
    import numpy  # noqa: F401
    import zenoh  # noqa: F401

    from swarm import algorithms
    from . import agent  # noqa: F401
    for name in algorithms.names():
        algorithms.get(name)


def _child(argv: list[str], log: str, append: bool, nice: int) -> None:
    """In the forked child: become a robot process, never return."""
    code = 1
    try:
        os.setsid()
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC), 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        if nice:
            os.nice(nice)
        setproctitle.setproctitle(" ".join(["robot-agent", *argv]))   # what ps and pkill see
        from .__main__ import main
        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 2
    except BaseException:
        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code if isinstance(code, int) else 1)


def _spawn(req: dict) -> dict:
    tag = req.get("spawn")
    try:
        argv = [str(a) for a in req["argv"]]
        log, append, nice = str(req["log"]), bool(req.get("append")), int(req.get("nice", 0))
    except (KeyError, TypeError, ValueError) as exc:
        return {"spawned": tag, "error": f"bad request: {exc}"}
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        pid = os.fork()
    except OSError as exc:
        return {"spawned": tag, "error": f"fork failed: {exc}"}
    if pid == 0:
        _child(argv + ["--parent-pid", str(os.getppid())], log, append, nice)
    return {"spawned": tag, "pid": pid}


def _reap(out) -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        rc = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        out({"exited": pid, "rc": rc})


def serve() -> None:
    """Answer spawn requests until stdin closes; report every child's exit."""
    def out(msg: dict) -> None:
        sys.stdout.write(json.dumps(msg) + "\n")
        sys.stdout.flush()

    buf = b""
    stdin = sys.stdin.fileno()
    while True:
        ready, _, _ = select.select([stdin], [], [], 0.05)
        _reap(out)
        if not ready:
            continue
        chunk = os.read(stdin, 1 << 16)
        if not chunk:
            return
        buf += chunk
        *lines, buf = buf.split(b"\n")
        for line in lines:
            try:
                req = json.loads(line)
            except ValueError:
                out({"spawned": None, "error": "malformed request"})
                continue
            if isinstance(req, dict):
                out(_spawn(req))

#: Zenoh's runtimes in each robot, all on one worker thread: a robot's traffic is a few
#: frames per round, and with 120 or more robots per core every extra thread a copy
#: passes through is one more wake-up of a process whose caches are cold (an
#: ``ZENOH_RUNTIME`` already set is kept).
ROBOT_ZENOH_RUNTIME = ("(rx: (handover: app), tx: (handover: app), acc: (handover: app), "
                       "net: (handover: app), app: (worker_threads: 1))")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m robot_agent.launcher", description=__doc__.splitlines()[0])
    ap.add_argument("--parent-pid", type=int, required=True, help="die with this process")
    args = ap.parse_args(argv)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"   # no BLAS thread pool: it would be a thread at fork time
    os.environ.setdefault("ZENOH_RUNTIME", ROBOT_ZENOH_RUNTIME)
    from swarm.processes import die_with_parent
    die_with_parent(args.parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # Ctrl-C is the orchestrator's to handle
    _preload()
    # What was imported is never garbage: keep it out of every child's collections, which
    # would otherwise walk (and so copy, page by page) the whole inherited heap.
    gc.freeze()
    try:
        serve()
    finally:
        # stdin closed: the orchestrator is done with us; children die with this process
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
