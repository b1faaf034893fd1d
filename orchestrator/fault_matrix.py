"""The fault matrix: one fault of every kind, in both modes, on real robot processes with
the recording on, and the checks every such run must pass.

The tests run a share of it (``tests/test_faults_emulator.py``); ``bench/fault_matrix.py``
runs all of it over many worlds. Each case is 12 robots (11 tasks on ST worlds, so that
the 11 survivors of a crash can still hold them all; the thesis' MT worlds for CBBA),
one fault from ``FAULT_OF_KIND``, and ``check`` says what is wrong with its result, if
anything: not converged, a conflict, a task without a live owner, a crashed robot
still holding a path, or a recording that does not show the fault.
"""

from __future__ import annotations

from pathlib import Path

#: One fault of each kind on 12 robots, as a scenario's [[faults]] would give it.
FAULT_OF_KIND = {
    "crash": {"at": 0.3, "what": "crash", "targets": [3]},
    "pause": {"at": 0.3, "what": "pause", "targets": [2], "duration": 1.0},
    "restart": {"at": 0.3, "what": "restart", "targets": [4], "duration": 0.5},
    "partition": {"at": 0.2, "what": "partition", "targets": "halves", "duration": 1.0},
    "link": {"at": 0.2, "what": "link", "targets": ["*->5"], "duration": 1.0, "link": {"drop": 0.8}},
}
#: What the recording's event log says when the fault starts.
FAULT_TEXT = {"crash": "crash robots [3]", "pause": "pause robots [2]", "restart": "restart robots [4]",
              "partition": "partition 'halves'", "link": "links ['*->5'] changed"}
MODES = ("sync", "async")
ALGORITHMS = ("acalm", "cbaa", "cbba")
MATRIX = [(kind, mode, alg) for kind in FAULT_OF_KIND for mode in MODES for alg in ALGORITHMS]
N_ROBOTS = 12


def world_for(alg: str, seed: int):
    from swarm import generate, generate_mt
    if alg == "cbba":
        return generate_mt(N_ROBOTS, seed=seed, tasks_per_robot=2, max_tasks=4)
    return generate(N_ROBOTS, N_ROBOTS - 1, seed=seed)


def run_case(kind: str, mode: str, alg: str, seed: int, out_dir: Path, timeout_s: float = 90.0):
    """Run one case; returns (the emulation, its results, what is wrong or None)."""
    from .runner import Emulation, EmulationSpec
    world = world_for(alg, seed)
    spec = EmulationSpec(name=f"{kind}-{mode}-{alg}", algorithm=alg, out_dir=Path(out_dir),
                         mode=mode, faults=[FAULT_OF_KIND[kind]], timeout_s=timeout_s,
                         max_iterations=2000, progress=False)
    emu = Emulation(world, spec)
    res = emu.execute()
    return emu, res, check(kind, world, res, emu.rrd_path)


def check(kind: str, world, res: dict, rrd_path) -> str | None:
    """What is wrong with the result of a matrix case, or None."""
    from .recording import read_recording
    if res["status"] != "converged":
        return f"{res['status']} ({res['reason']})"
    if not (res["conflict_free"] and res["all_tasks_owned_by_live"]):
        return "a conflict or a task without a live owner"
    crashed = [3] if kind == "crash" else []
    if res["live_robots"] != [i for i in range(N_ROBOTS) if i not in crashed]:
        return f"live robots {res['live_robots']}"
    bad = world.check_paths(res["paths"])
    if bad:
        return f"paths: {bad}"
    if any(res["paths"][i] for i in crashed):
        return "a crashed robot holds a path"
    rec = read_recording(rrd_path)
    if not any(FAULT_TEXT[kind] in e for e in rec["events"]):
        return f"the recording does not show the fault: {rec['events']}"
    if not (any("converged" in e for e in rec["events"]) and rec["iterations"]):
        return "the recording has no convergence or no iterations"
    return None
