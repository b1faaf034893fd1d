"""Can a learned team encoder steer the learned bidders' choice? A study, not a shipped bidder.

    .venv/bin/python bench/owner_predictor.py                         # train, then valid10 (500 worlds)
    .venv/bin/python bench/owner_predictor.py --sets valid5 valid10 --epochs 40

Once its teammates' starts have arrived (the team context of ``swarm.algorithms.learned``),
a robot knows every start and every task. This study trains a small set-attention network
over those (robots and tasks as tokens, 3 layers, H = 64) to predict which robot the MILP
optimum gives each task (cross-entropy on the optimum's owners of the cached ``train5`` and
``train10`` worlds; seeded), and then runs the choice rule "take the live task of highest
``lam`` x log p(owner = me) + ``beta`` x team_saving - Delta D / S", several tasks per
iteration (``learned_reference.several_per_iteration``), settling at 4 with fill. It prints
percent optimality and iterations beside CBBA, ``learned-reference`` and the shipped hybrid
on the same worlds, with paired Wilcoxon tests, and the predictor's owner accuracy beside
the nearest robot's.

``bench/learned_reference.py oracle`` gives the ceiling of that rule (the predictor replaced
by the optimum itself). Optima not cached yet are solved first (about 5 minutes for the
2,000 training worlds here); needs PyTorch (the ``learn`` extra).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from learned_reference import F, owners, several_per_iteration, world_set  # noqa: E402
from swarm.algorithms.learned_features import scale_of  # noqa: E402
from swarm.learn import data  # noqa: E402


def tokens(world) -> tuple[np.ndarray, np.ndarray]:
    """Starts (R, 2) and tasks (T, 2) about the task centroid, in units of S."""
    starts, tasks = np.asarray(world.robots, float), np.asarray(world.tasks, float)
    scale = scale_of(np.hypot(*(tasks[:, None] - tasks[None]).transpose(2, 0, 1)))
    centre = tasks.mean(axis=0)
    return ((starts - centre) / scale).astype(np.float32), ((tasks - centre) / scale).astype(np.float32)


def model(hidden: int = 64, layers: int = 3, heads: int = 4):
    import torch
    from torch import nn

    class Owners(nn.Module):
        """Logits (B, T, R) of each task's owner; padding masks are True where padded."""

        def __init__(self):
            super().__init__()
            self.robot, self.task = nn.Linear(2, hidden), nn.Linear(2, hidden)
            self.kind = nn.Parameter(torch.randn(2, hidden) * 0.1)
            layer = nn.TransformerEncoderLayer(hidden, heads, 2 * hidden, dropout=0.0, batch_first=True)
            self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
            self.key, self.query = nn.Linear(hidden, hidden), nn.Linear(hidden, hidden)
            self.distance = nn.Parameter(torch.tensor(-5.0))

        def forward(self, starts, tasks, robot_pad, task_pad):
            x = torch.cat([self.robot(starts) + self.kind[0], self.task(tasks) + self.kind[1]], 1)
            y = self.encoder(x, src_key_padding_mask=torch.cat([robot_pad, task_pad], 1))
            R = starts.shape[1]
            logit = torch.einsum("btk,brk->btr", self.query(y[:, R:]), self.key(y[:, :R])) / math.sqrt(hidden)
            logit = logit + self.distance * torch.cdist(tasks, starts)
            return logit.masked_fill(robot_pad[:, None, :], -1e9)
    return Owners()


def batch(items):
    import torch
    R = max(len(s) for s, _, _ in items)
    T = max(len(t) for _, t, _ in items)
    B = len(items)
    starts, tasks = torch.zeros(B, R, 2), torch.zeros(B, T, 2)
    who = torch.full((B, T), -100, dtype=torch.long)
    robot_pad, task_pad = torch.ones(B, R, dtype=torch.bool), torch.ones(B, T, dtype=torch.bool)
    for b, (s, t, o) in enumerate(items):
        starts[b, :len(s)], tasks[b, :len(t)] = torch.tensor(s), torch.tensor(t)
        who[b, :len(o)] = torch.tensor(o)
        robot_pad[b, :len(s)] = False
        task_pad[b, :len(t)] = False
    return starts, tasks, robot_pad, task_pad, who


def labelled(ws) -> list:
    """(starts, tasks, owners) of every world of ``ws``; optima not cached yet are solved first."""
    opt = data.precompute(ws, time_limit=60.0)
    worlds = {k: ws.world(k) for k in sorted(opt)}
    return [(*tokens(w), owners(w, opt[k])) for k, w in worlds.items()]


def train(sizes, epochs: int, seed: int, count: int = 1000):
    import torch
    torch.manual_seed(seed)
    net = model()
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    pools = [labelled(data.train_set(count, n)) for n in sizes]
    rng = np.random.default_rng(seed)
    for epoch in range(epochs):
        total, steps = 0.0, 0
        for pool in pools:
            order = rng.permutation(len(pool))
            for b in range(0, len(pool), 32):
                starts, tasks, rp, tp, who = batch([pool[i] for i in order[b:b + 32]])
                logit = net(starts, tasks, rp, tp)
                loss = torch.nn.functional.cross_entropy(logit.reshape(-1, logit.shape[-1]), who.reshape(-1),
                                                         ignore_index=-100)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total, steps = total + loss.item(), steps + 1
        sched.step()
        print(f"epoch {epoch}: loss {total / steps:.3f}", file=sys.stderr, flush=True)
    return net.eval()


def log_owner(net, world) -> np.ndarray:
    """(R, T): log p(the optimum gives task j to robot r)."""
    import torch
    s, t = tokens(world)
    with torch.no_grad():
        logit = net(*batch([(s, t, np.zeros(len(t), int))])[:4])[0]
    return torch.log_softmax(logit, -1).numpy().T.astype(float)


def main(argv=None) -> int:
    from scipy.stats import wilcoxon
    from swarm.engine import run_sync
    from swarm.metrics import percent_optimality
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", nargs="+", default=["valid10"])
    ap.add_argument("--worlds", type=int, default=500)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-sizes", type=int, nargs="+", default=[5, 10])
    ap.add_argument("--train-worlds", type=int, default=1000, help="training worlds per size (cached optima)")
    ap.add_argument("--lam", type=float, default=3.0, help="weight of log p(owner = me)")
    ap.add_argument("--beta", type=float, default=0.0, help="weight of the team saving")
    a = ap.parse_args(argv)
    import torch
    torch.set_num_threads(2)
    t0 = time.perf_counter()
    net = train(a.train_sizes, a.epochs, a.seed, a.train_worlds)
    print(f"trained on {a.train_worlds} worlds of train{a.train_sizes} optima in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    for name in a.sets:
        worlds, optima = world_set(name, a.worlds)
        rows = {alg: ([], []) for alg in ("cbba", "learned-reference", "learned-hybrid", "owner predictor")}
        right = near = total = 0
        for k, w in enumerate(worlds):
            opt = optima[k]
            for alg in ("cbba", "learned-reference", "learned-hybrid"):
                r = run_sync(w, alg)
                rows[alg][0].append(percent_optimality(r.cost, opt["cost"]))
                rows[alg][1].append(r.iterations)
            lp = log_owner(net, w)
            who = owners(w, opt)
            d = np.hypot(*(np.asarray(w.tasks)[None] - np.asarray(w.robots)[:, None]).transpose(2, 0, 1))
            right += int((lp.argmax(0) == who).sum())
            near += int((d.argmin(0) == who).sum())
            total += len(who)
            cost, n, ok = several_per_iteration(
                w, lambda x: a.lam * lp + a.beta * x[..., F["team_saving"]] - x[..., F["insert"]], 4, True)
            if not ok:
                raise SystemExit(f"{name} world {k}: the owner-predictor rule did not converge")
            rows["owner predictor"][0].append(percent_optimality(cost, opt["cost"]))
            rows["owner predictor"][1].append(n)
        print(f"\n{name}: {len(worlds)} worlds with a proven optimum; owner accuracy {right / total:.3f} "
              f"(nearest robot {near / total:.3f})")
        print("| algorithm | % opt mean | iterations (x CBBA) | vs learned-reference (p) | vs hybrid (p) |")
        print("|---|---|---|---|---|")
        cb = np.mean(rows["cbba"][1])
        for alg, (pct, its) in rows.items():
            cells = []
            for base in ("learned-reference", "learned-hybrid"):
                diff = np.subtract(pct, rows[base][0])
                cells.append("" if alg == base or not diff.any() else f"{diff.mean():+.2f} ({wilcoxon(diff).pvalue:.1e})")
            print(f"| {alg} | {np.mean(pct):.2f} | {np.mean(its):.2f} ({np.mean(its) / cb:.2f}) | {cells[0]} | {cells[1]} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
