"""``robot-agent`` / ``python -m robot_agent``: run exactly one robot as one OS process.

    robot-agent --config RUN_FOLDER/credentials/robot-I.json5 --run RUN --robot I
    robot-agent --connect tcp/HOST:PORT --run RUN --robot I       (a run with --insecure)

The robot learns its view from the orchestrator of run RUN, so only the connection,
the run id and the robot id are needed; on a secured run (the default) ``--config``
names the robot's credential, ``credentials/robot-<i>.json5`` in the run folder (it
names the router too; ``--connect`` overrides that). Exit status: 0 after a stop command
or a signal, 2 a bad argument or configuration file, 3 if the orchestrator never answered,
4 if the orchestrator went away, 5 on a Zenoh error, above all a session that could not
be opened (refused: no or a wrong credential; or an unreachable router).
"""

from __future__ import annotations

import argparse
import os
import sys

from swarm.options import Parser, count, seconds

from .net import add_connection_args, make_config, retry_connecting, valid_run_id


#: a Zenoh error: mostly the router refused the session (no or a wrong credential) or
#: could not be reached
EXIT_NO_SESSION = 5


def _first_line(exc) -> str:
    """Zenoh's message without its source location."""
    return str(exc).splitlines()[0].split("  at /")[0].split(" at /root/")[0].strip()


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="robot-agent", description="Run one robot as one OS process: it joins a run's "
               "Zenoh router, asks the orchestrator for its view and bids until told to stop.")
    add_connection_args(p)
    p.add_argument("--run", required=True, help="run id (as printed by `swarm run`)")
    p.add_argument("--robot", type=count(0), required=True, help="this robot's id")
    p.add_argument("--view-timeout", type=seconds, default=60.0,
                   help="seconds to wait for the orchestrator's answer (default 60)")
    p.add_argument("--parent-pid", type=count(1), default=None,
                   help="die with this parent process, even while stopped (set by the orchestrator)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not valid_run_id(args.run):
        print(f"robot-agent: error: invalid run id {args.run!r}", file=sys.stderr)
        return 2
    if args.robot < 0:
        print("robot-agent: error: --robot must be >= 0", file=sys.stderr)
        return 2
    if args.parent_pid is not None:
        from swarm.processes import die_with_parent
        die_with_parent(args.parent_pid)
    import zenoh
    from .agent import serve
    try:
        conf = make_config(args.mode, args.connect, args.listen, args.config, args.no_multicast_scouting)
    except zenoh.ZError as exc:
        print(f"robot-agent: error: --config {args.config}: {_first_line(exc)}", file=sys.stderr)
        return 2
    if args.parent_pid is not None:
        retry_connecting(conf)
    try:
        rc = serve(conf, args.run, args.robot, view_timeout_s=args.view_timeout,
                   parent_pid=args.parent_pid)
    except zenoh.ZError as exc:     # refused (no or a wrong credential) or unreachable
        print(f"robot-agent: error: zenoh: {_first_line(exc)}", file=sys.stderr)
        return EXIT_NO_SESSION
    # The session is closed: skip the interpreter's teardown (numpy, zenoh modules), which
    # costs more CPU than the run itself at 120 robots on 2 cores.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":
    sys.exit(main())
