"""``robot-agent`` / ``python -m robot_agent``: run exactly one robot as one OS process.

    robot-agent --connect tcp/HOST:PORT --run RUN --robot I

The robot learns its view from the orchestrator of run RUN, so only the connection,
the run id and the robot id are needed. Exit status: 0 after a stop command or a
signal, 3 if the orchestrator never answered, 4 if the orchestrator went away.
"""

from __future__ import annotations

import argparse
import os
import sys

from .net import add_connection_args, make_config, valid_run_id


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="robot-agent", description=__doc__.splitlines()[0])
    add_connection_args(p)
    p.add_argument("--run", required=True, help="run id (as printed by `swarm run`)")
    p.add_argument("--robot", type=int, required=True, help="this robot's id")
    p.add_argument("--view-timeout", type=float, default=60.0,
                   help="seconds to wait for the orchestrator's answer (default 60)")
    p.add_argument("--parent-pid", type=int, default=None,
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
    from .agent import serve
    conf = make_config(args.mode, args.connect, args.listen, args.config, args.no_multicast_scouting)
    rc = serve(conf, args.run, args.robot, view_timeout_s=args.view_timeout,
               parent_pid=args.parent_pid)
    # The session is closed: skip the interpreter's teardown (numpy, zenoh modules), which
    # costs more CPU than the run itself at 120 robots on 2 cores.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":
    sys.exit(main())
