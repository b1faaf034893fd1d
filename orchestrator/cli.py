"""``swarm run SCENARIO.toml``: the emulator from the command line.

Registered in the ``swarm`` command through the ``swarm.commands`` entry point. Exit
status: 0 converged, 1 timeout or failure (results.json is written all the same), 2 a
bad scenario or argument (one line ``swarm: error: ...``), 130 interrupted.
"""

from __future__ import annotations

import signal
import time

from swarm.errors import UserError


def cmd_run(args) -> int:
    t0 = time.monotonic()
    from .scenario import ScenarioError, build_world, dump_toml, load_scenario, parse_override, resolved_dict
    try:
        overrides = dict(parse_override(o) for o in args.set)
        sc = load_scenario(args.scenario, overrides or None)
        world = build_world(sc, args.world)
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    source = args.scenario
    from swarm import algorithms
    try:
        algorithms.get(sc.algorithm.name, world.variant)
    except algorithms.VariantError as exc:
        raise UserError(f"{source}: [algorithm] name: {exc}") from None
    from .runner import Emulation, EmulationSpec, new_run_id, parse_spawn, summary
    try:
        spawn = parse_spawn(args.spawn, world.n_robots)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    params = dict(sc.algorithm.params)
    params.setdefault("seed", sc.run.seed)     # as `swarm solve --seed`
    run_id = new_run_id(sc.run.name)
    folder = sc.run_folder(args.out, run_id=run_id)
    rrd = args.rrd if args.rrd else sc.rrd_path(folder)
    spec = EmulationSpec(name=sc.run.name, algorithm=sc.algorithm.name, params=params, mode=sc.run.mode,
                       seed=sc.run.seed, max_iterations=sc.run.max_iterations,
                       timeout_s=args.timeout if args.timeout is not None else sc.run.timeout_s,
                       ready_timeout_s=args.ready_timeout, window=args.window, spawn=spawn,
                       connect=args.connect, listen=args.listen, out_dir=folder, run_id=run_id, rrd=rrd,
                       serve=args.serve or sc.record.serve, record=not args.no_record,
                       scenario_toml=dump_toml(resolved_dict(sc)), progress=not args.quiet,
                       links=None if sc.links.ideal else sc.links.config(), faults=list(sc.faults),
                       period_s=sc.run.period_ms / 1000.0, optimal_time_limit_s=sc.run.optimal_time_limit_s)
    emu = Emulation(world, spec)
    emu.t0 = t0

    def on_term(signum, _frame):
        raise KeyboardInterrupt
    old = signal.signal(signal.SIGTERM, on_term)
    try:
        res = emu.execute()
    finally:
        signal.signal(signal.SIGTERM, old)
    print(summary(res))
    print(f"results: {emu.folder / 'results.json'}")
    if res["status"] == "interrupted":
        return 130
    return 0 if res["status"] == "converged" else 1


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="emulate a scenario: one OS process per robot over Zenoh",
                              description="Run a scenario in the multi-process emulator.")
    p.add_argument("scenario", help="scenario TOML file (see scenarios/)")
    p.add_argument("--world", default=None, help="World JSON file replacing the scenario's world")
    p.add_argument("--out", default=None, help="run folder (default runs/<name>-<timestamp>)")
    p.add_argument("--rrd", default=None, help="recording path (default <run folder>/recording.rrd)")
    p.add_argument("--serve", action="store_true", help="also serve the recording to a web viewer")
    p.add_argument("--no-record", action="store_true", help="write no .rrd recording")
    p.add_argument("--spawn", default="all",
                   help="robots to start here: all (default), none, or ids like 0,2,5-7; "
                        "the others are started by hand with the printed command")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="use an existing zenoh router instead of the embedded one")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="where the embedded router listens (default a free loopback port), "
                        "e.g. tcp/0.0.0.0:7447 for robots on other hosts")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario value, e.g. --set world.robots=30 (repeatable)")
    p.add_argument("--timeout", type=float, default=None, help="override [run] timeout_s")
    p.add_argument("--ready-timeout", type=float, default=None,
                   help="seconds to wait for every robot (default 30 + 0.5 per robot)")
    p.add_argument("--window", type=int, default=5,
                   help="iterations robots may run ahead of the convergence check (default 5)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_run)
