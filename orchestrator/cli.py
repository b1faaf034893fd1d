"""``swarm run SCENARIO.toml``: the emulator from the command line.

Registered in the ``swarm`` command through the ``swarm.commands`` entry point. Exit
status: 0 converged, 1 timeout or failure (results.json is written all the same), 2 a
bad scenario or argument (one line ``swarm: error: ...``), 130 interrupted (Ctrl-C), 143
terminated (SIGTERM).
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

from swarm.errors import UserError
from swarm.options import count, seconds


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
        algorithms.get(sc.algorithm.name, world.variant, world.is_heterogeneous)
    except algorithms.VariantError as exc:
        raise UserError(f"{source}: [algorithm] name: {exc}") from None
    from swarm import arrivals
    try:
        schedule = arrivals.parse(sc.arrivals, world, timed=sc.run.mode == "async", seed=sc.run.seed)
    except ValueError as exc:
        raise UserError(f"{source}: [[arrivals]]: {exc}") from None
    if schedule and sc.run.mode == "async" and algorithms.get(sc.algorithm.name).synchronous_rounds:
        raise UserError(f"{source}: [[arrivals]]: {sc.algorithm.name!r} runs in lockstep rounds; "
                        "tasks that arrive are emulated for it in synchronous runs only")
    if schedule and sc.run.mode == "sync" and schedule[-1].at > sc.run.max_iterations:
        raise UserError(f"{source}: [[arrivals]]: at_iteration {schedule[-1].at} is past "
                        f"[run] max_iterations ({sc.run.max_iterations})")
    from .runner import Emulation, EmulationSpec, new_run_id, parse_spawn, summary
    try:
        spawn = parse_spawn(args.spawn, world.n_robots)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    from swarm import limits
    limits.check_world(world.n_robots, world.n_tasks, f"{source}: [world]")
    here = len(spawn) if isinstance(spawn, list) else {"all": world.n_robots, "none": 0}[spawn]
    limits.check_robot_processes(here, f"{source}: [world] robots")
    from .security import check_endpoints
    check_endpoints(args.listen, args.connect, args.insecure)
    if args.credentials is not None and args.insecure:
        raise UserError("--credentials and --insecure exclude each other")
    serve = args.serve or sc.record.serve or args.serve_for is not None
    if serve and args.no_record:
        raise UserError("--serve serves the recording: it cannot go with --no-record")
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
                       serve=serve, record=not args.no_record,
                       scenario_toml=dump_toml(resolved_dict(sc)), progress=not args.quiet,
                       links=None if sc.links.ideal else sc.links.config(), faults=list(sc.faults),
                       period_s=sc.run.period_ms / 1000.0, optimal_time_limit_s=sc.run.optimal_time_limit_s,
                       insecure=args.insecure, credentials=args.credentials,
                       arrivals=list(sc.arrivals))
    emu = Emulation(world, spec)
    emu.t0 = t0

    terminated = []

    def on_term(signum, _frame):
        terminated.append(signum)
        raise KeyboardInterrupt
    old = signal.signal(signal.SIGTERM, on_term)     # SIGTERM ends the run, or the serving, as Ctrl-C
    try:
        res = emu.execute()
        print(summary(res))
        print(f"results: {emu.folder / 'results.json'}")
        if res["status"] == "interrupted":
            return 143 if terminated else 130     # 128 + the signal, as shells report it
        if serve and emu.feed.url:
            keep_serving(emu.feed.url, args.serve_for)
        return 0 if res["status"] == "converged" else 1
    finally:
        signal.signal(signal.SIGTERM, old)


def keep_serving(url: str, seconds: float | None) -> None:
    """The web viewer lives in this process: keep it up after the run, until Ctrl-C (or
    SIGTERM, which ``cmd_run`` turns into it) or for ``seconds``."""
    until = "Ctrl-C" if seconds is None else f"{seconds:g} s (or Ctrl-C)"
    print(f"serving the recording at {url} for {until}", flush=True)
    try:
        if seconds is None:
            while True:
                time.sleep(3600)
        time.sleep(seconds)
    except KeyboardInterrupt:
        pass


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="emulate a scenario: one OS process per robot over Zenoh",
                              description="Run a scenario in the multi-process emulator.")
    p.add_argument("scenario", help="scenario TOML file (see scenarios/)")
    p.add_argument("--world", default=None, help="World JSON file replacing the scenario's world")
    p.add_argument("--out", default=None, help="run folder (default runs/<name>-<timestamp>)")
    p.add_argument("--rrd", default=None, help="recording path (default <run folder>/recording.rrd)")
    p.add_argument("--serve", action="store_true",
                   help="also serve the recording to a web viewer, live, and keep serving it after the "
                        "run until Ctrl-C")
    p.add_argument("--serve-for", type=seconds, default=None, metavar="SECONDS",
                   help="like --serve, but stop serving this long after the run")
    p.add_argument("--no-record", action="store_true", help="write no .rrd recording")
    p.add_argument("--spawn", default="all",
                   help="robots to start here: all (default), none, or ids like 0,2,5-7; "
                        "the others are started by hand with the printed command")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="use an existing zenoh router instead of the embedded one")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="where the embedded router listens (default a free loopback port), "
                        "e.g. tls/0.0.0.0:7447 for robots on other hosts (TLS is required "
                        "beyond loopback)")
    p.add_argument("--credentials", default=None, metavar="DIR", type=Path,
                   help="use the authority and identities of DIR (made by `swarm credentials`) "
                        "instead of new ones, so robots elsewhere can be provisioned ahead")
    p.add_argument("--insecure", action="store_true",
                   help="no authentication, TLS or access control (also allows tcp/ beyond "
                        "loopback); prints a warning")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a scenario value, e.g. --set world.robots=30 (repeatable)")
    p.add_argument("--timeout", type=seconds, default=None, help="override [run] timeout_s")
    p.add_argument("--ready-timeout", type=seconds, default=None,
                   help="seconds to wait for every robot (default 30 + 0.5 per robot)")
    p.add_argument("--window", type=count(1, 1000), default=5,
                   help="iterations robots may run ahead of the convergence check (default 5)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_run)
    register_credentials(subparsers)


def cmd_credentials(args) -> int:
    from . import credentials
    from .security import check_endpoints
    check_endpoints((), args.connect, False)
    folder = Path(args.folder)
    if (folder / credentials.CA_CERT).exists() and not args.force:
        raise UserError(f"{folder}: already holds credentials (--force replaces them)")
    t0 = time.monotonic()
    creds = credentials.provision(folder, args.robots, args.connect)
    from .security import provisioned_router_config
    router = provisioned_router_config(creds, args.robots, args.connect)
    print(f"credentials for {args.robots} robots, the orchestrator and an observer in {folder}/ "
          f"({time.monotonic() - t0:.2f} s); keep {credentials.CA_KEY} private, give each robot "
          f"host its robot-<i>.json5, run `swarm run ... --credentials {folder}`; a router of "
          f"your own (--connect) loads {router}")
    return 0


def register_credentials(subparsers) -> None:
    p = subparsers.add_parser("credentials", help="make an authority and robot credentials ahead of runs",
                              description="Make a certificate authority and one credential per "
                                          "robot, the orchestrator and an observer, for "
                                          "`swarm run --credentials DIR`.")
    p.add_argument("folder", help="folder to write (created, mode 0700)")
    p.add_argument("--robots", type=count(1, 100_000), required=True, help="number of robot credentials")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", required=True,
                   help="the endpoint robots will connect to, e.g. tls/orchestrator-host:7447")
    p.add_argument("--force", action="store_true", help="replace credentials already in the folder")
    p.set_defaults(func=cmd_credentials)
