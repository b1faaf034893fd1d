"""Measure what a robot process pays for a learned bidder: NumPy path vs PyTorch path.

``python -m swarm.learn.footprint [--checkpoint PATH] [--repeat 5]`` starts fresh Python
processes that each: import what they need, load the checkpoint, build one robot's
``RobotMachine`` on a 5-robot/20-task world and run ``select`` 20 times (20 auction
iterations). Reported per path: wall time from interpreter start to the first bid
vector (start-up), peak RSS (``ru_maxrss``), and the time per bid computation.
A third path, ``owners``, is a robot process running ``learned-owners`` (NumPy) on a
20-robot world with every teammate's start heard: ``bid_ms`` is then one prediction of
who owns each task (``learned_owners.believed_owners`` with its memo cleared: the cost
of an iteration in which the starts a robot knows changed).
The PyTorch path runs the same math (``swarm.algorithms.learned_nets.forward``) with torch tensors in
one thread, as a robot process would if it executed the torch actor. ``bid_ms`` is one
forward pass of the actor (the observation is built by the same NumPy code in both).
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys

CHILD = r"""
import time, resource, sys, json
t0 = time.perf_counter()
path, mode = sys.argv[1], sys.argv[2]
import numpy as np
if mode == "numpy":
    from swarm.algorithms.learned import LearnedLSTM, load_model
    from swarm.algorithms.protocol import RobotMachine
    from swarm.views import robot_view
    from swarm.world import generate_mt
    w = generate_mt(5, seed=3, tasks_per_robot=4)
    m = RobotMachine(LearnedLSTM(checkpoint=path), robot_view(w, 0))
    m.select()
    t1 = time.perf_counter()
    from swarm.algorithms.learned import observe
    from swarm.algorithms import learned_nets as nets
    arch, p, cfg = load_model(path)
    x, _ = observe(m.state)
    mem = (m.state.memory_h, m.state.memory_c)
    t1b = time.perf_counter()
    for _ in range(20):
        b, mem = nets.forward(arch, p, x, np.ones((1, w.n_tasks)), mem, **nets.head_settings(cfg))
    t2 = time.perf_counter()
    bid_s = (t2 - t1b) / 20
elif mode == "owners":
    from swarm.algorithms.learned import load_model
    from swarm.algorithms.learned_owners import PREDICTIONS, LearnedOwners, believed_owners
    from swarm.algorithms.protocol import RobotMachine
    from swarm.views import robot_view
    from swarm.world import generate_mt
    w = generate_mt(20, seed=3)
    m = RobotMachine(LearnedOwners(checkpoint=path), robot_view(w, 0))
    m.select()
    t1 = time.perf_counter()
    m.state.team_pos[0] = np.asarray(w.robots, float)        # every teammate's start heard
    _, p, cfg = load_model(path)
    t1b = time.perf_counter()
    for _ in range(20):
        PREDICTIONS.clear()                                   # the network runs, not the memo
        believed_owners(m.state, p, bool(cfg.get("symmetric", False)))
    bid_s = (time.perf_counter() - t1b) / 20
else:
    import torch
    torch.set_num_threads(1)
    from swarm.algorithms import learned_nets as nets
    from swarm.learn.models import TORCH
    from swarm.algorithms.learned import LearnedLSTM, observe
    from swarm.algorithms.protocol import TeamView
    from swarm.views import robot_view
    from swarm.world import generate_mt
    arch, p, cfg = nets.load_npz(path)
    tp = {k: torch.tensor(v, dtype=torch.float32) for k, v in p.items()}
    w = generate_mt(5, seed=3, tasks_per_robot=4)
    alg = LearnedLSTM(checkpoint=path)
    st = alg.init(TeamView.of([robot_view(w, 0)]))
    x, _ = observe(st)
    H = int(cfg["hidden"])
    mem = (torch.zeros(1, w.n_tasks, H), torch.zeros(1, w.n_tasks, H))
    with torch.no_grad():
        b, mem = nets.forward(arch, tp, torch.tensor(x, dtype=torch.float32), torch.ones(1, w.n_tasks), mem, TORCH,
                              **nets.head_settings(cfg))
        t1 = time.perf_counter()
        for _ in range(20):
            b, mem = nets.forward(arch, tp, torch.tensor(x, dtype=torch.float32), torch.ones(1, w.n_tasks), mem, TORCH,
                              **nets.head_settings(cfg))
        t2 = time.perf_counter()
    bid_s = (t2 - t1) / 20
print(json.dumps({"startup_s": t1 - t0, "bid_ms": 1000 * bid_s,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "torch_loaded": "torch" in sys.modules}))
"""


def measure(path: str, mode: str, repeat: int) -> dict:
    runs = []
    for _ in range(repeat):
        out = subprocess.run([sys.executable, "-c", CHILD, path, mode], capture_output=True, text=True,
                             check=True, env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return {k: statistics.median(r[k] for r in runs) for k in ("startup_s", "bid_ms", "rss_mb")} | {
        "torch_loaded": runs[0]["torch_loaded"], "repeat": repeat}


def main(argv=None) -> int:
    import argparse
    from ..algorithms.learned import CHECKPOINT_DIR
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(CHECKPOINT_DIR / "lstm.npz"))
    ap.add_argument("--owners-checkpoint", default=str(CHECKPOINT_DIR / "owners.npz"))
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    res = {mode: measure(a.checkpoint, mode, a.repeat) for mode in ("numpy", "torch")}
    res["owners"] = measure(a.owners_checkpoint, "owners", a.repeat)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
