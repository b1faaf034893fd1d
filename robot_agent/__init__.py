"""One robot = one OS process: a Zenoh session around the core's ``RobotMachine``.

Design of the emulator (robots here, the orchestrator in ``orchestrator.runner``):

Keys (``robot_agent.net.Keys``), all under ``swarm/<run>/`` with a unique run id
(``<name>-<timestamp>-<6 hex>``) so that runs never mix:
    robot/<i>/bids     robot i's bid frames (``CongestionControl.BLOCK``)
    robot/<i>/state    its state after each iteration: path, round, counters, a digest of
                       its convergence key, its winning bids; a last ``final`` state
                       with peak RSS and CPU when it exits
    alive/<i>          liveliness token, declared after all of the robot's subscribers
    alive/orchestrator the orchestrator's token: robots leave when it goes
    ctl/view/<i>       queryable (orchestrator): robot i's View, algorithm, mode (JSON)
    ctl/start          {"horizon": H}     ctl/horizon {"horizon": H}
    ctl/stop           {"reason": ...}
    ctl/links          {"down": [[a, b], ...], "retune": [["A->B", {...}], ...]}: the
                       nemesis' complete link state (partitions, timed link changes)

Who may put, declare or query each key is enforced by the run's router (default-deny
access control over per-run credentials: ``orchestrator.acl``, ``orchestrator.credentials``);
a robot still validates every payload (``robot_agent.control``, ``swarm.wire``).

Wire format: ``swarm.wire`` (binary: 28-byte header + raw little-endian arrays;
float64 bit-exact; validated on receipt, bad frames dropped and counted).

Synchroniser (sync mode): a robot runs iteration t = select, publish its round-t frame,
wait for the round-t frame of every neighbour (later ones are buffered), consensus,
publish state. No central barrier. Robots may complete at most ``horizon`` iterations;
the orchestrator moves the horizon to (last complete iteration checked) + window, so
robots stop at most ``window`` iterations past the convergence check and never pass
``max_iterations``.

Convergence is decided by the orchestrator from the states alone, with the engine's
rule: iteration t is complete when all N states of iteration t are in; converged at t
when every robot's convergence key equals iteration t-1's and the allocation is
feasible; ``iterations = t - 1``. So an ideal run equals ``swarm.engine.run_sync``.

Faults (``orchestrator.nemesis``, ``robot_agent.agent``): link faults are applied by
each receiver with ``swarm.links``; crashes are seen through ``alive/*``; asynchronous
mode runs ``swarm.async_engine``'s semantics on a wall clock with local settling.

A robot exits cleanly (final state, session closed) on ``ctl/stop``, SIGTERM/SIGINT, when
the orchestrator's token vanishes, or when its parent (the orchestrator that spawned it,
``--parent-pid``) dies.
"""
