"""The ``swarm`` command.

Built-in subcommands live here (solve, optimal, generate, demo); others are contributed
by modules that expose ``register(subparsers)``: the experiment sweeps in the core, and
``swarm run`` from the orchestrator package, found through the ``swarm.commands`` entry
point group so that the core never imports the emulator.

Every error that a user can cause prints one line, ``swarm: error: ...``, and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from importlib.metadata import entry_points


from . import algorithms, limits
from .errors import UserError
from .graphs import GRAPH_KINDS
from .options import Parser, count, number, one_of, output_file, seconds, seed
from .jsonable import json_default, strict
from .metrics import percent_optimality
from .world import MAX_COORDINATE, World, generate, generate_mt

#: Core modules that add subcommands (each has ``register(subparsers)``).
CORE_COMMAND_MODULES = ("swarm.experiments", "swarm.fault_sweep", "swarm.learn.commands")

__all__ = ["UserError", "build_parser", "main"]


def _load_world(path: str) -> World:
    try:
        world = World.load(path)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    limits.check_world(world.n_robots, world.n_tasks, path)
    return world


def _print_json(obj) -> None:
    print(json.dumps(strict(obj), default=json_default, allow_nan=False))


def cmd_solve(args) -> int:
    from . import solve
    world = _load_world(args.world)
    try:
        result = solve(world, args.algorithm, seed=args.seed, max_iterations=args.max_iterations)
    except ValueError as exc:
        raise UserError(f"{args.world}: {exc}") from None
    if args.json:
        _print_json(result.to_dict())
    else:
        print(f"{result.algorithm}: cost {result.cost:.4f}, iterations {result.iterations}, "
              f"{'converged' if result.converged else 'TIMEOUT'}")
        for i, p in enumerate(result.paths):
            print(f"  r{i}: {' -> '.join(f't{j}' for j in p) or '(idle)'}")
    return 0 if result.converged else 1


def cmd_optimal(args) -> int:
    from . import optimal
    world = _load_world(args.world)
    if not args.quiet and (world.variant == "mt" or world.n_robots * world.n_tasks > 40_000):  # may take a while
        limit = f"time limit {args.time_limit:g} s" if args.time_limit else "no time limit"
        print(f"swarm: solving the exact optimum of {args.world} ({world.n_robots} robots, "
              f"{world.n_tasks} tasks, {limit})...", file=sys.stderr, flush=True)
    from .waiting import wait_bar
    with wait_bar("optimum", args.time_limit, quiet=args.quiet):
        result = optimal(world, time_limit=args.time_limit)
    if args.json:
        _print_json(result.to_dict())
    else:
        print(f"optimum ({result.solver}, {result.status}): cost {result.cost:.4f} "
              f"in {result.solve_s:.3f} s")
        for i, p in enumerate(result.paths):
            print(f"  r{i}: {' -> '.join(f't{j}' for j in p) or '(idle)'}")
    return 0 if result.optimal else 1


def cmd_generate(args) -> int:
    if len(args.side) > 2:
        raise UserError("--side: one side, or LOW HIGH")
    if len(args.side) == 2 and args.side[0] > args.side[1]:
        raise UserError(f"--side: LOW {args.side[0]:g} is above HIGH {args.side[1]:g}")
    side = tuple(args.side) if len(args.side) == 2 else args.side[0]
    if args.tasks is not None:
        limits.check_world(args.robots, args.tasks, "--robots")
    else:
        limits.check_team(args.robots, args.variant, "--robots")
    try:
        if args.variant == "mt" and args.tasks is None:
            world = generate_mt(args.robots, seed=args.seed, side=side,
                                max_tasks=args.max_tasks or 4, graph=args.graph)
        else:
            world = generate(args.robots, args.tasks, side=side, variant=args.variant,
                             max_tasks=args.max_tasks, seed=args.seed, graph=args.graph,
                             comm_range=args.comm_range)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if args.out:
        world.save(args.out)
    else:
        print(world.to_json())
    return 0


def cmd_demo(args) -> int:
    """Solve one generated world with every algorithm and compare with the optimum."""
    from . import optimal, solve
    limits.check_team(args.robots, "st", "--robots")
    world = generate(args.robots, args.robots, side=15.0, variant="st", seed=args.seed)
    opt = optimal(world)
    rows = []
    for name in ("cbaa", "gcaa", "acalm"):
        r = solve(world, name)
        rows.append((name, r.cost, percent_optimality(r.cost, opt.cost), r.iterations,
                     "yes" if r.converged else "TIMEOUT", r.wall_s * 1e3))
    print(f"ST-SR-IA world: {world.n_robots} robots, {world.n_tasks} tasks, 15 x 15, "
          f"complete graph, seed {args.seed}")
    print(f"optimum ({opt.solver}): {opt.cost:.3f} in {opt.solve_s * 1e3:.0f} ms\n")
    print(f"{'algorithm':<10} {'cost':>9} {'% optimal':>10} {'iterations':>11} {'converged':>10} {'ms':>7}")
    for name, cost, pct, its, conv, ms in rows:
        print(f"{name:<10} {cost:>9.3f} {pct:>10.2f} {its:>11d} {conv:>10} {ms:>7.1f}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="swarm", description="Decentralized multi-robot task allocation by auction-"
                    "consensus: the algorithms, an exact optimum, a multi-process emulator over Zenoh, "
                    "sweeps and reports.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("solve", help="run one algorithm on a world file")
    p.add_argument("--world", required=True, help="World JSON file")
    p.add_argument("--algorithm", "-a", default="acalm", type=one_of(algorithms.names, "algorithm"),
                   help=f"one of {', '.join(algorithms.names())}")
    p.add_argument("--seed", type=seed, default=0, help="the algorithm's random seed (default 0)")
    p.add_argument("--max-iterations", type=count(1), default=None,
                   help="iteration cap; a run that reaches it is a timeout")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("optimal", help="the exact MILP optimum of a world file")
    p.add_argument("--world", required=True, help="World JSON file")
    p.add_argument("--time-limit", type=seconds, default=None,
                   help="seconds the MILP solver may take (default: no limit)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", "-q", action="store_true", help="no notice or progress bar while solving")
    p.set_defaults(func=cmd_optimal)

    p = sub.add_parser("generate", help="write a random world as JSON")
    p.add_argument("--robots", type=count(1), required=True, help="number of robots")
    p.add_argument("--tasks", type=count(1), default=None, help="default: = robots (st), 2-4 per robot (mt)")
    p.add_argument("--variant", choices=("st", "mt"), default="st",
                   help="st: one task per robot; mt: several (default st)")
    p.add_argument("--max-tasks", type=count(1), default=None, help="tasks one robot may take (default 1 for st, 4 for mt)")
    p.add_argument("--side", type=number(0.0, MAX_COORDINATE, above=True), nargs="+", default=[15.0],
                   help="square side, or LOW HIGH to draw it per world (default 15)")
    p.add_argument("--graph", default="complete", choices=GRAPH_KINDS, help="communication graph (default complete)")
    p.add_argument("--comm-range", type=number(0.0, above=True), default=None,
                   help="disk graph radius (default: the smallest that keeps the robots connected)")
    p.add_argument("--seed", type=seed, default=0, help="world seed (default 0)")
    p.add_argument("--out", "-o", type=output_file, default=None, help="file to write (default: stdout)")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("demo", help="every algorithm on one generated world, against the optimum")
    p.add_argument("--robots", type=count(1), default=15, help="robots (and tasks) of the world (default 15)")
    p.add_argument("--seed", type=seed, default=0, help="world seed (default 0)")
    p.set_defaults(func=cmd_demo)

    for module in CORE_COMMAND_MODULES:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is None or not module.startswith(exc.name):
                raise   # a real import error inside the module, not its absence
            continue
        mod.register(sub)
    for ep in entry_points(group="swarm.commands"):
        ep.load()(sub)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("swarm-auction")
    except PackageNotFoundError:
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
