"""Training the owner predictor of ``learned-owners`` (one file, CleanRL style).

    swarm train-owners                                   # the shipped owners.npz recipe
    swarm train-owners --name quick --train-worlds 200 200 100 --epochs 5

``Args`` holds every setting (its defaults are the shipped recipe). The network
(``swarm.algorithms.owner_net``) reads every start and every task of a world and is
trained by cross-entropy to predict which robot the optimum gives each task.

Labels: the MILP optimum (``swarm.optimal``) of the first ``train_worlds`` worlds of each
training size (``swarm.learn.data.train_set``), cached in ``cache``; the ones not cached yet
are solved first, with ``label_time_limit`` seconds per world. A world whose solve stopped at
the limit contributes its incumbent, a near-optimal label; the MILP stays the judge of every
evaluation, on separate worlds.

Resumable: after every epoch ``runs/<name>/checkpoint.pt`` holds the network, the optimiser,
the learning-rate schedule and the history, and running the same command again continues
from there (epoch e shuffles with seed + e, so a resumed run equals an unbroken one).
``time_budget_h`` stops a run between epochs; the next run continues it.

Outputs under ``runs/<name>/``: ``owners.npz`` (the last epoch's weights: no selection on
dev worlds, so no selection optimism to correct), ``history.json`` (loss, owner accuracy on
the dev worlds, seconds, per epoch; the bidder's dev figures at the end), ``curve.png``.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..algorithms import owner_net
from ..algorithms.learned_nets import save_npz
from . import data


@dataclass
class Args:
    name: str = "owners"
    """run name: outputs go to <runs>/<name>/"""
    runs: str = "runs"
    """folder of the runs"""
    cache: str = str(data.DEFAULT_CACHE)
    """optimum cache folder"""
    seed: int = 0
    """seed of the initial weights and of every epoch's order"""
    train_sizes: tuple[int, ...] = (5, 10, 15)
    """robot counts of the training worlds"""
    train_worlds: tuple[int, ...] = (3000,)
    """training worlds per size (one number for all sizes, or one per size)"""
    label_time_limit: float = 10.0
    """MILP seconds per training world whose optimum is not cached yet"""
    dev_sizes: tuple[int, ...] = (5, 10)
    """robot counts of the dev worlds (owner accuracy per epoch; the bidder at the end)"""
    dev_worlds: int = 200
    """dev worlds per size"""
    epochs: int = 40
    """passes over the training worlds"""
    batch: int = 32
    """worlds per gradient step (each batch holds worlds of one size)"""
    lr: float = 1e-3
    """Adam's learning rate, cosine-annealed to 0 over the epochs"""
    hidden: int = 64
    """width H of every token's encoding"""
    layers: int = 3
    """set attention blocks over robots and tasks together"""
    augment: bool = False
    """show each world turned or mirrored at random (``owner_net.SYMMETRIES``: the labels do
    not change); measured: a better owner accuracy but a worse allocation, so off"""
    symmetric: bool = True
    """the bidder averages its prediction over the world turned and mirrored (a checkpoint setting)"""
    owner_weight: float = 3.0
    """the bidder's weight of log p(owner = me) against Delta D / S (a checkpoint setting)"""
    owner_bid: float = 0.15
    """the bidder raises its reference bid by this x p(owner = me), so that a conflict goes to
    the likelier owner (a checkpoint setting; 0: the reference bid)"""
    anneal: int = 4
    """the bidder's settling iteration (a checkpoint setting)"""
    time_budget_h: float = 2.5
    """stop between epochs after this many hours (labels included); rerun to continue"""
    threads: int = 2
    """torch CPU threads"""


def check_args(a: Args) -> None:
    """A ValueError naming the first setting that cannot work."""
    if not a.train_sizes or any(n < 2 for n in a.train_sizes):
        raise ValueError(f"train_sizes: robot counts of at least 2, got {a.train_sizes}")
    if len(a.train_worlds) not in (1, len(a.train_sizes)) or any(c < 1 for c in a.train_worlds):
        raise ValueError(f"train_worlds: one positive count, or one per training size, got {a.train_worlds}")
    if any(n < 2 for n in a.dev_sizes):
        raise ValueError(f"dev_sizes: robot counts of at least 2, got {a.dev_sizes}")
    for name in ("epochs", "batch", "hidden", "layers", "threads", "anneal"):
        if getattr(a, name) < 1:
            raise ValueError(f"{name}: at least 1, got {getattr(a, name)}")
    if a.hidden % 4:
        raise ValueError(f"hidden: a multiple of 4 (the attention heads), got {a.hidden}")
    for name in ("lr", "label_time_limit", "time_budget_h"):
        if not getattr(a, name) > 0:
            raise ValueError(f"{name}: a positive number, got {getattr(a, name)}")


#: settings a resumed run may change: they do not change what it computes
RESUMABLE_CHANGES = ("time_budget_h", "threads")


def same_run(args: dict) -> str:
    """The settings that define a run's results, to compare a resumed run with its start."""
    return json.dumps({k: v for k, v in args.items() if k not in RESUMABLE_CHANGES})


def optimum_owners(n_tasks: int, paths) -> np.ndarray:
    """(N_t,): the robot an allocation's ``paths`` give each task (-1: none)."""
    who = np.full(n_tasks, -1)
    for r, path in enumerate(paths):
        who[list(path)] = r
    return who


def labelled(ws: data.WorldSet, count: int, time_limit: float | None, proven_only: bool = False) -> list:
    """(starts, tasks, owners) of worlds 0..count-1 of ``ws``, solving the optima not cached."""
    optima = data.precompute(ws, count=count, time_limit=time_limit)
    out = []
    for k in sorted(k for k in optima if k < count):
        rec = optima[k]
        if proven_only and rec["status"] != "optimal":
            continue
        w = ws.world(k)
        starts, tasks = owner_net.tokens(w.robots, w.tasks)
        out.append((starts, tasks, optimum_owners(w.n_tasks, rec["paths"])))
    return out


def batch_of(items, turns=None):
    """Padded torch tensors (starts, tasks, robot mask, task mask, owners; -100 where padded);
    ``turns`` (B,): each world's index into ``owner_net.SYMMETRIES`` (None: as it is)."""
    import torch
    if turns is not None:
        items = [(s @ owner_net.SYMMETRIES[g].T, t @ owner_net.SYMMETRIES[g].T, o)
                 for (s, t, o), g in zip(items, turns)]
    R, T = max(len(s) for s, _, _ in items), max(len(t) for _, t, _ in items)
    starts, tasks = torch.zeros(len(items), R, 2), torch.zeros(len(items), T, 2)
    robot_mask, task_mask = torch.zeros(len(items), R), torch.zeros(len(items), T)
    who = torch.full((len(items), T), -100, dtype=torch.long)
    for b, (s, t, o) in enumerate(items):
        starts[b, :len(s)], tasks[b, :len(t)] = torch.as_tensor(s), torch.as_tensor(t)
        robot_mask[b, :len(s)], task_mask[b, :len(t)] = 1.0, 1.0
        who[b, :len(o)] = torch.as_tensor(o)
    return starts, tasks, robot_mask, task_mask, who


def accuracy(params, items, symmetric: bool = False) -> float:
    """Share of tasks whose most likely owner (NumPy forward, as the bidder predicts) is the optimum's."""
    right = total = 0
    for s, t, o in items:
        lp = (owner_net.log_owner_symmetric(params, s, t) if symmetric else
              owner_net.log_owner(params, s, t, np.ones(len(s)), np.ones(len(t))))
        right += int((lp.argmax(-1) == o).sum())
        total += len(o)
    return right / max(total, 1)


def config(a: Args) -> dict:
    """What the bidder reads from the checkpoint (``learned_owners``, ``learned_nets.head_settings``)."""
    return {"hidden": a.hidden, "layers": a.layers, "owner_weight": a.owner_weight, "anneal": a.anneal,
            "symmetric": a.symmetric, "owner_bid": a.owner_bid,
            "fill": True, "train_sizes": list(a.train_sizes), "train_worlds": list(worlds_per_size(a)),
            "seed": a.seed, "format": 1}


def worlds_per_size(a: Args) -> tuple[int, ...]:
    return tuple(a.train_worlds) * len(a.train_sizes) if len(a.train_worlds) == 1 else tuple(a.train_worlds)


def dev_bidder(path: Path, a: Args) -> dict:
    """The bidder and ``learned-reference`` on the dev worlds with a proven optimum: mean
    percent optimality, iterations and timeouts, per size."""
    from ..engine import run_sync
    from ..metrics import percent_optimality
    out = {}
    for n in a.dev_sizes:
        ws = data.dev_set(a.dev_worlds, n)
        optima = data.precompute(ws, count=a.dev_worlds, time_limit=60.0)
        row = {}
        for alg, params in (("learned-owners", {"checkpoint": str(path)}), ("learned-reference", {})):
            pct, its, timeouts = [], [], 0
            for k in sorted(k for k, v in optima.items() if v["status"] == "optimal"):
                r = run_sync(ws.world(k), alg, params=params)
                if r.converged:
                    pct.append(percent_optimality(r.cost, optima[k]["cost"]))
                    its.append(r.iterations)
                else:
                    timeouts += 1
            row[alg] = {"pct": float(np.mean(pct)), "iterations": float(np.mean(its)), "timeouts": timeouts}
        out[str(n)] = row
    return out


def plot(history: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    epochs = [e["epoch"] for e in history["epochs"]]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    ax[0].plot(epochs, [e["loss"] for e in history["epochs"]])
    ax[0].set(xlabel="epoch", ylabel="cross-entropy (train)")
    for n in history["epochs"][0]["dev_accuracy"]:
        ax[1].plot(epochs, [e["dev_accuracy"][n] for e in history["epochs"]], label=f"dev, {n} robots")
    ax[1].set(xlabel="epoch", ylabel="owner accuracy")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def train(a: Args) -> dict:
    import torch
    check_args(a)
    torch.set_num_threads(a.threads)
    out = Path(a.runs) / a.name
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint.pt"
    started = time.perf_counter()

    # -- the network, the optimiser and a run to resume --------------------------------
    torch.manual_seed(a.seed)
    init = owner_net.init_params(a.hidden, a.layers, np.random.default_rng(a.seed))
    p = torch.nn.ParameterDict({k: torch.nn.Parameter(torch.tensor(v, dtype=torch.float32)) for k, v in init.items()})
    opt = torch.optim.Adam(p.parameters(), a.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, a.epochs)
    history = {"args": asdict(a), "epochs": [], "elapsed_s": 0.0}
    if ckpt.exists():
        saved = torch.load(ckpt, weights_only=False)
        if same_run(saved["history"]["args"]) != same_run(asdict(a)):
            raise ValueError(f"name: {ckpt} was trained with other settings; "
                             f"rerun with them or choose another --name")
        p.load_state_dict(saved["params"])
        opt.load_state_dict(saved["opt"])
        sched.load_state_dict(saved["sched"])
        history = saved["history"]
        print(f"resuming {a.name} after epoch {len(history['epochs'])}", file=sys.stderr)
    elapsed0 = history["elapsed_s"]

    # -- labels: the optima of the training worlds (solved when not cached) ------------
    pools = [labelled(data.train_set(c, n), c, a.label_time_limit)
             for n, c in zip(a.train_sizes, worlds_per_size(a))]
    dev = {str(n): labelled(data.dev_set(a.dev_worlds, n), a.dev_worlds, 60.0, proven_only=True)
           for n in a.dev_sizes}
    from .models import TORCH

    def numpy_params() -> dict:
        return {k: v.detach().double().numpy().copy() for k, v in p.items()}

    # -- epochs ------------------------------------------------------------------------
    for epoch in range(len(history["epochs"]), a.epochs):
        if elapsed0 + time.perf_counter() - started > a.time_budget_h * 3600:
            print(f"[{a.name}] time budget reached after epoch {epoch}; rerun to continue", file=sys.stderr)
            break
        rng = np.random.default_rng([a.seed, epoch])
        steps = [(i, order[b:b + a.batch]) for i, pool in enumerate(pools)
                 for order in [rng.permutation(len(pool))] for b in range(0, len(pool), a.batch)]
        total = 0.0
        for i in rng.permutation(len(steps)):
            pool, idx = steps[i]
            turns = rng.integers(len(owner_net.SYMMETRIES), size=len(idx)) if a.augment else None
            starts, tasks, rmask, tmask, who = batch_of([pools[pool][j] for j in idx], turns)
            logits = owner_net.owner_logits(p, starts, tasks, rmask, tmask, TORCH)
            loss = torch.nn.functional.cross_entropy(logits.reshape(-1, logits.shape[-1]), who.reshape(-1),
                                                     ignore_index=-100)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item()
        sched.step()
        params = numpy_params()
        history["epochs"].append({"epoch": epoch + 1, "loss": total / len(steps),
                                  "dev_accuracy": {n: accuracy(params, items, a.symmetric) for n, items in dev.items()},
                                  "lr": float(sched.get_last_lr()[0])})
        history["elapsed_s"] = elapsed0 + time.perf_counter() - started
        torch.save({"params": p.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                    "history": history}, ckpt)
        save_npz(out / "owners.npz", owner_net.ARCH, params, config(a))
        last = history["epochs"][-1]
        print(f"[{a.name}] epoch {epoch + 1}/{a.epochs}: loss {last['loss']:.4f}, dev owner accuracy "
              + ", ".join(f"{n}: {v:.3f}" for n, v in last["dev_accuracy"].items()), file=sys.stderr, flush=True)

    # -- the trained bidder on the dev worlds --------------------------------------------
    if len(history["epochs"]) == a.epochs and "dev" not in history:
        history["dev"] = dev_bidder(out / "owners.npz", a)
        history["elapsed_s"] = elapsed0 + time.perf_counter() - started
    (out / "history.json").write_text(json.dumps(history, indent=1))
    if history["epochs"]:
        plot(history, out / "curve.png")
    return history


def summary(history: dict) -> str:
    a = history["args"]
    done = len(history["epochs"])
    line = f"trained {a['name']}: {done}/{a['epochs']} epochs, {history['elapsed_s'] / 60:.1f} min in all"
    for n, row in history.get("dev", {}).items():
        own, ref = row["learned-owners"], row["learned-reference"]
        line += (f"; dev{n}: {own['pct']:.2f}% optimality ({own['pct'] - ref['pct']:+.2f} on learned-reference), "
                 f"{own['iterations']:.2f} iterations, {own['timeouts']} timeouts")
    return line + (f"; checkpoint {a['runs']}/{a['name']}/owners.npz" if done else "; rerun to continue")


if __name__ == "__main__":
    raise SystemExit("run it as: swarm train-owners")
