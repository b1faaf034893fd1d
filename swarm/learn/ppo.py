"""PPO with centralized training and decentralized execution for the learned bidders (thesis 5.3-5.4).

One readable file, CleanRL style: ``Args`` (every field documented; the defaults are the
recipe of the shipped checkpoints), the environment (the auction-consensus run itself), the
shaped reward of eq. 5.2, imitation of the MILP optimum as the warm start, PPO, evaluation,
checkpoints and the training curve.

Environment. An episode is one auction on one training world (``train_sizes`` robots, 2-4
tasks per robot, sides 25-55; ``swarm.learn.data``). At iteration t every robot observes
o_i(t) = phi(...) (its own state, the consensus and the team context its teammates'
messages bring), the actor acts, and the *same* code the robots run executes Algorithm 1's
bundle construction (``swarm.algorithms.learned.build_bundles``; with ``fill`` also
``fill_settled``) and the learned bidders' consensus. With the choice policy (the default)
the action is which live task the robot adds, sampled from a softmax over its scores; with
the bid policy it is the bid vector, with Gaussian noise (sigma = exp(log_std)) on the bids
that could win (free tasks whose bid plus 3 sigma beats the winning bid; only those carry
log-probability). The episode ends by the engine's convergence rule, or at
``max_iterations`` (a timeout).

Reward (eq. 5.2) r(t) = w_D r_D(t) + w_C r_C(t) + w_A r_A(t), written as differences of
three potentials measured on the robots' paths after consensus at iteration t (each
potential is in [0, 1], so each difference is in [-1, 1]):

- coverage  C(t) = fraction of tasks held by exactly one robot;
- agreement A(t) = fraction of tasks held by exactly one robot, the one the MILP optimum
  assigns them to;
- distance  D(t) = C(t) * min(1, C* / team cost(t)): the team's percent optimality / 100
  once the allocation is complete, less while tasks are missing (C* = the MILP optimum).

r_X(t) = X(t) - X(t-1) with X(0) = 0, so the return of an episode is the final weighted
quality (telescoping): the dense signal says which iteration improved or spoiled it. At a
timeout ``timeout_penalty`` is subtracted (an addition to eq. 5.2, documented as such).

CTDE: the actor sees only o_i(t); the critic sees ``global_obs``: pooled features of all
robots, C(t), A(t), D(t), the conflict rate of the last bids (``conflict_rate``) and the
iteration, which no robot knows.
All robots of a world share the team reward and the advantage (one value per world-step);
each robot-step is one PPO sample whose action is its whole bid vector.

Starting point. Every actor starts at the reference bidder
(``swarm.algorithms.learned_features.reference_bids``; its last layer is zero). Output layer
(``policy``): ``choice`` (the default) scores the live tasks by g_theta - Delta D / S
(``swarm.algorithms.learned_nets.choice_scores``) and bids the reference's bid on the top
one, so exploration changes which task a robot takes; ``bid`` (the first checkpoints) adds
g_theta to the reference's bid vector, whose -1 on every task but the greedy choice leaves
exploration nothing to change. ``bc_rounds`` > 0 clones the reference's bids first (bid
policy only).

Imitation (``imitation_rounds``, choice policy). DAgger towards the MILP optimum: the
current policy runs on training worlds, and at each of a robot's decisions the target is the
set of live tasks the optimum gives that robot (``optimum_targets``); the loss is the
cross-entropy of choosing any of them (``imitation_loss``). The data of every round is kept
and trained on again.

Advantage (``advantage``). ``gae``: the critic's GAE. ``greedy``: self-critical, an episode's
return minus the deterministic policy's on the same world. ``group``: POMO-style, several
sampled rollouts of each world, each against its group's mean return.

Outputs under ``runs/<name>/``: ``checkpoint.pt`` (everything needed to resume), ``best.npz``
(the NumPy actor with the best dev-set score), ``last.npz``, ``history.json`` and
``curve.png`` (percent optimality on each size's dev worlds vs imitation rounds and PPO
updates). The dev score that picks ``best.npz`` is the mean over sizes, evaluated after
every imitation round and every ``eval_every`` updates.
"""

from __future__ import annotations

import io
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from ..algorithms import learned_nets as nets
from ..algorithms.cbba import CBBA
from ..algorithms.learned import LearnedBidder, build_bundles, fill_settled, learned_state, observe
from ..algorithms.learned_features import N_FEATURES, REF_ANNEAL, reference_bids
from ..convergence import SyncConvergence
from ..executors import EXECUTORS
from ..files import write_atomic
from ..metrics import percent_optimality
from ..views import params_for, team_view
from . import data


@dataclass
class Args:
    name: str = "lstm"
    """run name: everything is written under <runs>/<name>/"""
    arch: str = "lstm"
    """actor architecture: nam | lstm | st | hybrid"""
    hidden: int = 32
    """hidden width of the actor"""
    seed: int = 1
    """seed of weights, noise and world order"""
    runs: str = "runs"
    """folder that holds the run folders"""
    cache: str = str(data.DEFAULT_CACHE)
    """folder of the cached MILP optima (swarm.learn.data)"""
    executor: str = "local"
    """where missing optima are solved: local (a process pool) or ray (a Ray cluster)"""
    address: str = ""
    """with --executor ray: the cluster to join (default: a private local Ray instance)"""
    train_sizes: str = "5,10"
    """robot counts of the training and dev worlds, comma-separated (e.g. 5,10: mixed sizes;
    a PPO update, and every minibatch, takes its worlds from one size)"""
    train_worlds: int = 1000
    """number of training worlds per size (2-4 tasks per robot, sides 25-55)"""
    dev_worlds: int = 100
    """worlds per size of the separate dev set used for periodic evaluation and checkpoint choice"""
    max_iterations: int = 60
    """auction iteration cap of a training episode (reaching it is a timeout)"""
    eval_max_iterations: int = 200
    """iteration cap of the periodic deterministic evaluation"""
    bc_rounds: int = 0
    """DAgger rounds of behaviour cloning towards the reference bidder before PPO (0: none; the
    residual actors already start at the reference)"""
    bc_episodes: int = 200
    """episodes collected per behaviour-cloning round"""
    bc_epochs: int = 6
    """passes over the aggregated behaviour-cloning data per round"""
    bc_lr: float = 3e-3
    """learning rate of behaviour cloning"""
    imitation_rounds: int = 4
    """choice policy: DAgger rounds of imitation of the MILP optimum before PPO (each
    decision's target: the live tasks the optimum gives this robot; 0: none)"""
    imitation_episodes: int = 200
    """episodes (worlds) collected per imitation round, spread over the training sizes"""
    imitation_epochs: int = 4
    """passes over the aggregated imitation data per round"""
    imitation_lr: float = 3e-3
    """learning rate of the imitation phase"""
    updates: int = 20
    """PPO updates"""
    episodes_per_update: int = 64
    """episodes (worlds) per PPO rollout"""
    update_epochs: int = 4
    """PPO epochs over each rollout"""
    minibatches: int = 4
    """minibatches per PPO epoch (split by episodes, sequences stay whole)"""
    lr: float = 3e-3
    """Adam learning rate of PPO (actor and critic)"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip_coef: float = 0.2
    """PPO ratio clipping"""
    ent_coef: float = 0.0
    """entropy bonus"""
    vf_coef: float = 0.5
    """value loss weight"""
    max_grad_norm: float = 0.5
    """gradient clipping"""
    init_log_std: float = math.log(0.1)
    """initial log standard deviation of the Gaussian over bids"""
    anneal: int = 4
    """settling iteration: from this auction iteration on, the bid is the reference's
    DMG-capped bid and the learned correction is off (stored in the checkpoint)"""
    policy: str = "choice"
    """output layer: bid (the network corrects the bid vector; Gaussian exploration on bids) |
    choice (the network scores which live task to add; categorical exploration, the bid is
    the reference's; swarm.algorithms.learned_nets.choice_scores)"""
    advantage: str = "group"
    """gae (the critic's GAE, CTDE) | greedy (self-critical: an episode's return minus the
    return of the deterministic policy on the same world, for every step) | group (POMO-style:
    ``group_size`` sampled rollouts of each world, an episode's return minus its group's
    mean); with greedy and group the critic is still trained but not used"""
    group_size: int = 4
    """with --advantage group: rollouts per world (episodes_per_update / group_size worlds)"""
    fill: bool = True
    """once settled (from iteration ``anneal``), robots fill their bundles in one iteration with
    the reference's capped bids (``swarm.algorithms.learned.fill_settled``; stored in the checkpoint)"""
    choice_tau: float = 0.3
    """temperature of the choice policy's scores (g_theta - Delta D / S) / tau"""
    opening: str = "wait"
    """choice policy, first auction iteration (no teammate heard yet): wait (take nothing) |
    reference (take the reference's greedy pick); stored in the checkpoint"""
    w_distance: float = 1.0
    """w_D of eq. 5.2"""
    w_coverage: float = 0.5
    """w_C of eq. 5.2"""
    w_agreement: float = 0.5
    """w_A of eq. 5.2"""
    timeout_penalty: float = 1.0
    """subtracted from the reward of the last iteration of a timed-out episode"""
    eval_every: int = 5
    """PPO updates between dev-set evaluations (and checkpoints)"""
    time_budget_min: float = 0.0
    """stop PPO (saving everything) after this many minutes of wall time; 0 = no limit"""
    threads: int = 1
    """torch CPU threads"""
    progress: bool = True
    """show tqdm progress bars"""


# ------------------------------------------------------------------------------------
# the environment: one auction run, the robots' code, the shaped reward
# ------------------------------------------------------------------------------------

class Episode:
    """What one auction on one world produced, step by step (numpy)."""

    def __init__(self):
        self.x, self.inb, self.act, self.logp, self.g = [], [], [], [], []
        self.rew, self.comp = [], []
        self.converged = False
        self.iterations = 0
        self.cost = float("nan")
        self.pct = float("nan")

    def __len__(self):
        return len(self.rew)


def potentials(world, paths, opt_cost: float, opt_owner: np.ndarray) -> np.ndarray:
    """(D, C, A) of the reward's docstring, each in [0, 1]."""
    T = world.n_tasks
    owners = np.zeros(T, dtype=int)
    who = np.full(T, -1)
    for i, p in enumerate(paths):
        for j in p:
            owners[j] += 1
            who[j] = i
    single = owners == 1
    C = single.mean()
    A = (single & (who == opt_owner)).mean()
    cost = world.team_cost(paths)
    D = C * (min(1.0, opt_cost / cost) if cost > 0 else (1.0 if opt_cost == 0 else 0.0))
    return np.array([D, C, A])


def global_obs(x: np.ndarray, pot: np.ndarray, conflicts: float, t: int, args: Args, R: int) -> np.ndarray:
    """The critic's global observation (CTDE): what no single robot knows."""
    T = x.shape[1]
    return np.concatenate([x.mean(axis=(0, 1)), x.max(axis=(0, 1)), pot,
                           [conflicts, t / args.max_iterations, T / 20.0, R / 20.0]])


N_GLOBAL = 2 * N_FEATURES + 3 + 4


def conflict_rate(bundle: np.ndarray, n_tasks: int) -> float:
    """Fraction of tasks in more than one robot's bundle (after the robots' bids, before
    consensus resolves them): the critic's conflict input for the next step."""
    held = bundle[bundle >= 0]
    return float((np.bincount(held, minlength=n_tasks) > 1).mean()) if n_tasks else 0.0


def run_episode(world, opt: dict | None, policy, args: Args, sigma: float, rng, cap: int,
                record: bool = True) -> Episode:
    """Run one auction with ``policy(x, memory) -> (mean bids, memory)``.

    With sigma > 0 the bids are sampled (training); sigma = 0 is the deterministic bidder
    that the robots run. Follows the engine's convergence rule and iteration count.
    """
    alg = LearnedBidder()          # the robots' own consensus and messages (team context included)
    team = team_view(world, params_for(world))
    base = CBBA.init(alg, team)
    R, T = team.size, team.n_tasks
    state = learned_state(base, team)
    opt_cost = float(opt["cost"]) if opt else float("nan")
    opt_owner = np.full(T, -1)
    if opt:
        for i, p in enumerate(opt["paths"]):
            for j in p:
                opt_owner[j] = i
    ep = Episode()
    memory = None
    prev_pot = np.zeros(3)
    rule = SyncConvergence(world.check_paths)
    w = np.array([args.w_distance, args.w_coverage, args.w_agreement])
    conflicts = 0.0
    for it in range(1, cap + 1):
        x, inb = observe(state)
        mean, memory = policy(x, memory)
        # act: the bids the robots use; taken, scored: the action PPO scores and its mask
        if args.policy == "choice":
            act, logp, chosen, scored = _sample_choice(x, *mean, args.anneal, sigma > 0, rng)
            taken = chosen                         # one-hot choice among the live tasks
        else:
            # the bids that can change the allocation: a free task whose bid, with the noise,
            # could beat its winning bid (the rest stay at the mean and carry no log-probability)
            scored = ~inb & (mean + 3.0 * sigma > x[..., 3])
            if sigma > 0:
                act = np.where(scored, mean + sigma * rng.standard_normal(mean.shape), mean)
                lp = (-0.5 * ((act - mean) / sigma) ** 2 - math.log(sigma) - 0.5 * math.log(2 * math.pi))
                logp = np.where(scored, lp, 0.0).sum(axis=1)
            else:
                act, logp = mean, np.zeros(R)
            taken = act
        if record:
            ep.g.append(global_obs(x, prev_pot, conflicts, it - 1, args, R))
            ep.x.append(x.astype(np.float32))
            ep.inb.append(~scored)                 # _pad_batch's action mask is ~inb
            ep.act.append(taken.astype(np.float32))
            ep.logp.append(logp)
        state = build_bundles(state, act)
        if args.fill:
            state = fill_settled(state, args.anneal)
        conflicts = conflict_rate(state.bundle, T)
        state = alg.consensus(state, _inbox(alg, state))
        paths = alg.assignment(state)
        done = rule.confirms(alg.convergence_key(state), paths)
        if opt:
            pot = potentials(world, paths, opt_cost, opt_owner)
            r = float(w @ (pot - prev_pot))
            comp = pot - prev_pot
            prev_pot = pot
        else:
            r, comp = 0.0, np.zeros(3)
        if done:
            ep.converged = True
            ep.iterations = SyncConvergence.iterations(it)
        elif it == cap:
            r -= args.timeout_penalty
            ep.iterations = cap
        if record:
            ep.rew.append(r)
            ep.comp.append(comp)
        if done:
            break
    ep.cost = world.team_cost(paths)
    if opt and ep.converged:
        ep.pct = percent_optimality(ep.cost, opt_cost)
    return ep


def _sample_choice(x, scores, live, anneal: int, stochastic: bool, rng):
    """The choice policy's step: (bids, log-probability per robot, one-hot choice, live mask).

    Before ``anneal`` a robot with live tasks picks one: sampled from softmax(scores) over
    its live tasks in training, the top score at execution (``nets.top_choice``, what the
    robots run). From ``anneal`` on, and for robots with no live task, nothing is decided
    (log-probability 0, no choice, no live task: such steps carry no gradient).
    """
    R, T = scores.shape
    decide = ~nets.is_late(x, anneal)[:, 0] & live.any(axis=1)
    live = live & decide[:, None]
    if stochastic:
        z = np.where(live, scores, -np.inf)
        z = z - np.where(decide, z.max(axis=1), 0.0)[:, None]
        prob = np.where(live, np.exp(z), 0.0)
        prob = prob / np.where(decide, prob.sum(axis=1), 1.0)[:, None]
        chosen = np.zeros((R, T), dtype=bool)
        logp = np.zeros(R)
        for r in np.flatnonzero(decide):
            j = rng.choice(T, p=prob[r])
            chosen[r, j] = True
            logp[r] = math.log(prob[r, j])
    else:
        chosen = nets.top_choice(scores, live) & decide[:, None]
        logp = np.zeros(R)
    return nets.bids_for_choice(x, chosen, anneal), logp, chosen, live


def _inbox(alg, state):
    from ..algorithms.protocol import Inbox
    return Inbox(alg.outgoing(state), None)   # training worlds use the complete graph


def numpy_policy(arch: str, params: dict, anneal: int = REF_ANNEAL, policy: str = "bid",
                 tau: float = nets.CHOICE_TAU, opening: str = "wait"):
    """The execution-path actor (NumPy) as a ``policy(x, memory)`` for ``run_episode``:
    it returns (mean bids, memory) for the bid policy, ((scores, live), memory) for the
    choice policy."""
    recurrent = nets.RECURRENT[arch]

    def act(x, memory):
        R, T, _ = x.shape
        if recurrent and memory is None:
            H = params["lstm_wh"].shape[0]
            memory = (np.zeros((R, T, H)), np.zeros((R, T, H)))
        mem_in = memory if recurrent else ()
        if policy == "choice":
            scores, live, mem = nets.choice_scores(arch, params, x, np.ones((R, T)), mem_in, tau=tau,
                                                   opening=opening)
            out = (scores, live)
        else:
            out, mem = nets.forward(arch, params, x, np.ones((R, T)), mem_in, anneal=anneal)
        return out, (mem if recurrent else None)
    return act


def _policy_of(args: "Args", params: dict):
    return numpy_policy(args.arch, params, args.anneal, args.policy, args.choice_tau, args.opening)


def teacher_policy(anneal: int = REF_ANNEAL):
    """The reference bidder (the actors' starting point) as a ``policy(x, memory)``."""
    return lambda x, memory: (reference_bids(x, anneal), None)


# ------------------------------------------------------------------------------------
# batching episodes for torch
# ------------------------------------------------------------------------------------

def _pad_batch(episodes: list[Episode], targets: list | None = None):
    """Pad episodes into (B = E*R agents, S steps, T tasks, ...) torch tensors."""
    import torch
    E = len(episodes)
    R = episodes[0].x[0].shape[0]
    S = max(len(e.x) for e in episodes)
    T = max(e.x[0].shape[1] for e in episodes)
    X = np.zeros((E, S, R, T, N_FEATURES), np.float32)
    A = np.zeros((E, S, R, T), np.float32)
    M = np.zeros((E, S, R, T), bool)          # action mask: real step, real task, not in bundle
    TM = np.zeros((E, R, T), np.float32)       # task mask (padding)
    SM = np.zeros((E, S), bool)
    for k, e in enumerate(episodes):
        n, t = len(e.x), e.x[0].shape[1]
        X[k, :n, :, :t] = np.stack(e.x)
        A[k, :n, :, :t] = np.stack(e.act) if targets is None else np.stack(targets[k])
        M[k, :n, :, :t] = ~np.stack(e.inb)
        TM[k, :, :t] = 1.0
        SM[k, :n] = True
    to = torch.from_numpy
    B = E * R
    X = to(X).permute(0, 2, 1, 3, 4).reshape(B, S, T, N_FEATURES)
    A = to(A).permute(0, 2, 1, 3).reshape(B, S, T)
    M = to(M).permute(0, 2, 1, 3).reshape(B, S, T)
    TM = to(TM).reshape(B, T)
    return X, A, M, TM, to(SM), R


def _actor_means(actor, X, TM):
    """Mean bids (B, S, T) of the actor over whole sequences (memory carried step to step);
    for the choice policy its scores (B, S, T)."""
    import torch
    B, S, T, _ = X.shape
    memory = actor.initial_memory((B, T))
    outs = []
    for s in range(S):
        if actor.policy == "choice":
            mu, _, memory = actor.scores(X[:, s], TM, memory)
        else:
            mu, memory = actor(X[:, s], TM, memory)
        outs.append(mu)
    return torch.stack(outs, dim=1)


def _log_prob(actor, mu, A, M):
    """log pi(action) per agent-step (B, S): Gaussian over the free tasks' bids (bid policy),
    or the log-softmax over the live tasks at the one-hot choice (choice policy; 0 where no
    choice was made)."""
    import torch
    m = M.float()
    if actor.policy == "choice":
        z = torch.where(M, mu, torch.full_like(mu, -1e9))
        return (torch.log_softmax(z, dim=-1) * A * m).sum(-1)
    std = torch.exp(actor.log_std)
    return ((-0.5 * ((A - mu) / std) ** 2 - actor.log_std - 0.5 * math.log(2 * math.pi)) * m).sum(-1)


# ------------------------------------------------------------------------------------
# training
# ------------------------------------------------------------------------------------

def explained_variance(values: np.ndarray, returns: np.ndarray) -> float:
    """1 - Var(returns - values) / Var(returns): how much of the return the critic predicts
    (1 perfect, 0 no better than a constant, NaN when the returns do not vary)."""
    var = float(np.var(returns))
    return float("nan") if var == 0 else 1.0 - float(np.var(returns - values)) / var


def _step(optimiser, loss, params, max_norm: float = 1.0) -> float:
    """One supervised gradient step (behaviour cloning, imitation), gradients clipped."""
    import torch
    optimiser.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(params, max_norm)
    optimiser.step()
    return float(loss.item())


def sizes_of(args: Args) -> tuple[int, ...]:
    """The training robot counts of ``args.train_sizes``."""
    try:
        sizes = tuple(int(t) for t in str(args.train_sizes).split(",") if t.strip())
    except ValueError:
        raise ValueError(f"train_sizes: expected robot counts like 5,10, got {args.train_sizes!r}") from None
    if not sizes or any(n < 2 or n > 50 for n in sizes):
        raise ValueError(f"train_sizes: expected robot counts from 2 to 50, got {args.train_sizes!r}")
    return tuple(dict.fromkeys(sizes))


def _pool(ws, args: Args, where: dict) -> tuple[list, dict]:
    """The worlds of a set and their optima (solved and cached now where missing)."""
    return ws.worlds(), data.precompute(ws, args.cache, progress=args.progress, **where)


def optimum_targets(ep: Episode, opt: dict) -> list[np.ndarray]:
    """Per recorded step, (R, N_t) float: the live tasks (what the robot could choose) that the
    optimum gives that robot: the imitation phase's targets."""
    T = ep.x[0].shape[1]
    R = ep.x[0].shape[0]
    mine = np.zeros((R, T), bool)
    for i, p in enumerate(opt["paths"]):
        mine[i, list(p)] = True
    return [(~inb & mine).astype(np.float32) for inb in ep.inb]


def imitation_loss(scores, target, live):
    """Cross-entropy of choosing any target among the live tasks: mean over decisions that
    have a target of logsumexp(live scores) - logsumexp(target scores)."""
    import torch
    neg = torch.full_like(scores, -1e9)
    target = target & live
    has = target.any(-1)
    if not bool(has.any()):
        return scores.sum() * 0.0
    lse_all = torch.logsumexp(torch.where(live, scores, neg), dim=-1)
    lse_t = torch.logsumexp(torch.where(target, scores, neg), dim=-1)
    return (lse_all - lse_t)[has].mean()


def evaluate_sizes(policy, pools: dict, args: Args) -> dict:
    """A deterministic policy (None: CBBA) on the dev worlds of every size: the mean over
    sizes of percent optimality, iterations and timeouts, and each size's own figures."""
    per = {n: (evaluate_cbba(*pools[n]) if policy is None else evaluate_policy(policy, *pools[n], args))
           for n in pools}
    out = {key: float(np.mean([per[n][key] for n in per])) for key in ("pct", "pct_median", "iterations")
           if all(key in per[n] for n in per)}
    out["timeouts"] = int(sum(per[n].get("timeouts", 0) for n in per))
    out["worlds"] = int(sum(per[n].get("worlds", 0) for n in per))
    out["sizes"] = {str(n): per[n] for n in per}
    return out


def _score(ev: dict) -> float:
    """Checkpoint choice: percent optimality, a timeout counts as 0 % optimality."""
    n = ev["worlds"]
    ok = n - ev["timeouts"]
    return (ev["pct"] * ok) / n if ok else 0.0


def plot_curve(history: dict, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ev = history.get("eval", [])
    if not ev:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    sizes = sorted(ev[-1].get("sizes", {}), key=int)
    for k, n in enumerate(sizes or [None]):
        colour = f"C{k}"
        pick = (lambda e: e["sizes"][n]["pct"]) if n else (lambda e: e["pct"])
        ax.plot([e["update"] for e in ev], [pick(e) for e in ev], marker="o", c=colour,
                label=f"dev, {n} robots" if n else "dev mean % optimality")
        for base, ls, name in (("reference", "--", "learned-reference"), ("cbba", ":", "CBBA")):
            ref = history.get(base)
            if ref:
                ax.axhline(ref["sizes"][n]["pct"] if n and "sizes" in ref else ref["pct"], ls=ls, c=colour,
                           alpha=0.6, label=f"{name}, {n} robots" if n else name)
    ax.set_xlabel("imitation rounds (<= 0) and PPO updates (> 0)")
    ax.set_ylabel("percent optimality (converged)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def check_args(args: Args) -> None:
    """Bad arguments fail here, before any optimum is solved (ValueError naming the argument)."""
    if args.arch not in nets.ARCHS:
        raise ValueError(f"arch: expected one of {', '.join(nets.ARCHS)}, got {args.arch!r}")
    if args.advantage not in ("gae", "greedy", "group"):
        raise ValueError(f"advantage: expected gae, greedy or group, got {args.advantage!r}")
    if args.policy not in nets.POLICIES:
        raise ValueError(f"policy: expected one of {', '.join(nets.POLICIES)}, got {args.policy!r}")
    if args.opening not in nets.OPENINGS:
        raise ValueError(f"opening: expected one of {', '.join(nets.OPENINGS)}, got {args.opening!r}")
    if args.executor not in EXECUTORS:
        raise ValueError(f"executor: expected one of {', '.join(EXECUTORS)}, got {args.executor!r}")
    if args.address and args.executor != "ray":
        raise ValueError("address: only with executor ray")
    if args.policy == "choice" and args.bc_rounds:
        raise ValueError("bc_rounds: behaviour cloning is for the bid policy (the choice policy starts at the reference)")
    if args.policy != "choice" and args.imitation_rounds:
        raise ValueError("imitation_rounds: imitation of the optimum is for the choice policy (--policy choice)")
    sizes_of(args)
    for name in ("updates", "episodes_per_update", "update_epochs", "minibatches", "train_worlds",
                 "dev_worlds", "max_iterations", "eval_every", "hidden", "anneal", "group_size"):
        if getattr(args, name) < 1:
            raise ValueError(f"{name}: expected a positive integer, got {getattr(args, name)}")


def train(args: Args) -> dict:
    check_args(args)
    import torch
    from tqdm import tqdm
    torch.set_num_threads(max(1, int(args.threads)))
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    out = Path(args.runs) / args.name
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    # worlds and their cached optima (solved now if missing), one pool per training size
    where = {"executor": args.executor, "address": args.address or None}
    sizes = sizes_of(args)
    train_pool = {n: _pool(data.train_set(args.train_worlds, n), args, where) for n in sizes}
    dev_pool = {n: _pool(data.dev_set(args.dev_worlds, n), args, where) for n in sizes}

    from .models import Actor, Critic
    actor = Actor(args.arch, args.hidden, seed=args.seed, init_log_std=args.init_log_std,
                  anneal=args.anneal, policy=args.policy, tau=args.choice_tau, fill=args.fill,
                  opening=args.opening)
    critic = Critic(N_GLOBAL)
    opt = torch.optim.Adam(list(actor.parameters()) + list(critic.parameters()), lr=args.lr, eps=1e-5)
    history = {"args": asdict(args), "eval": [], "train": [], "bc": [], "phase": "bc", "update": 0,
               "elapsed_s": 0.0, "best_score": -1.0}
    ckpt = out / "checkpoint.pt"
    # the actor weights that collected each imitation round (a resumed run rebuilds the
    # rounds' data from them) and the imitation optimiser
    rollout_policies: list[dict] = []
    imitation_opt_state = None
    im_opt = None
    if ckpt.exists():
        saved = torch.load(ckpt, weights_only=False)
        actor.load_state_dict(saved["actor"])
        critic.load_state_dict(saved["critic"])
        opt.load_state_dict(saved["opt"])
        history = saved["history"]
        rng = np.random.default_rng()
        rng.bit_generator.state = saved["rng"]
        torch.set_rng_state(saved["torch_rng"])
        rollout_policies = saved.get("imitation_policies", [])
        imitation_opt_state = saved.get("imitation_opt")
        print(f"resuming {args.name}: phase {history['phase']}, update {history['update']}", file=sys.stderr)
    elapsed0 = history["elapsed_s"]

    def save():
        history["elapsed_s"] = elapsed0 + time.perf_counter() - started
        buf = io.BytesIO()
        torch.save({"actor": actor.state_dict(), "critic": critic.state_dict(), "opt": opt.state_dict(),
                    "history": history, "rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(), "imitation_policies": rollout_policies,
                    "imitation_opt": im_opt.state_dict() if im_opt is not None else imitation_opt_state}, buf)
        write_atomic(ckpt, buf.getvalue())
        actor.save_npz(out / "last.npz")
        (out / "history.json").write_text(json.dumps(history, indent=1))
        plot_curve(history, out / "curve.png", f"{args.arch} actor ({args.name})")

    def do_eval(update: int):
        ev = evaluate_sizes(_policy_of(args, actor.numpy_params()), dev_pool, args)
        ev["update"] = update
        ev["elapsed_s"] = elapsed0 + time.perf_counter() - started
        history["eval"].append(ev)
        sc = _score(ev)
        if sc > history["best_score"]:
            history["best_score"] = sc
            actor.save_npz(out / "best.npz")
        print(f"[{args.name}] update {update}: dev {ev['pct']:.2f}% (median {ev['pct_median']:.2f}), "
              f"iterations {ev['iterations']:.1f}, timeouts {ev['timeouts']}/{ev['worlds']}", file=sys.stderr)

    if "reference" not in history:
        history["reference"] = evaluate_sizes(teacher_policy(args.anneal), dev_pool, replace(args, policy="bid", fill=False))
        history["cbba"] = evaluate_sizes(None, dev_pool, args)

    # -- phase 1: behaviour cloning warm start (DAgger towards reference_bids) -------------
    if history["phase"] == "bc":
        bc_opt = torch.optim.Adam(actor.p.parameters(), lr=args.bc_lr)
        buffer: list[Episode] = []
        targets: list = []
        for rnd in range(len(history["bc"]), args.bc_rounds):
            pol = (teacher_policy(args.anneal) if rnd == 0
                   else _policy_of(args, actor.numpy_params()))
            worlds, optima = train_pool[sizes[rnd % len(sizes)]]
            ks = rng.choice(len(worlds), size=min(args.bc_episodes, len(worlds)), replace=False)
            for k in tqdm(ks, desc=f"BC round {rnd + 1} rollouts", disable=not args.progress, file=sys.stderr):
                ep = run_episode(worlds[k], optima.get(int(k)), pol, args, 0.0, None, args.max_iterations)
                buffer.append(ep)
                targets.append([reference_bids(x.astype(np.float64), args.anneal) for x in ep.x])
            losses = []
            for _ in range(args.bc_epochs):
                order = rng.permutation(len(buffer))
                for b0 in range(0, len(order), 16):
                    idx = order[b0:b0 + 16]
                    X, Y, M, TM, SM, _ = _pad_batch([buffer[i] for i in idx], [targets[i] for i in idx])
                    mu = _actor_means(actor, X, TM)
                    m = M.float()
                    losses.append(_step(bc_opt, (((mu - Y) ** 2) * m).sum() / m.sum().clamp(min=1.0),
                                        actor.p.parameters()))
            history["bc"].append({"round": rnd + 1, "loss": float(np.mean(losses[-20:])),
                                  "episodes": len(buffer)})
            print(f"[{args.name}] BC round {rnd + 1}: mse {history['bc'][-1]['loss']:.4f}", file=sys.stderr)
            save()
        history["phase"] = "imitation"
        save()

    # -- phase 1b: imitation of the MILP optimum (choice policy; DAgger) ---------------------
    if history["phase"] == "imitation":
        history.setdefault("imitation", [])
        im_opt = torch.optim.Adam(actor.p.parameters(), lr=args.imitation_lr)
        if imitation_opt_state is not None:
            im_opt.load_state_dict(imitation_opt_state)
        buffers: dict[int, list] = {n: [] for n in sizes}

        def collect(rnd: int, params: dict, picked: dict) -> None:
            """Round ``rnd``'s episodes: the policy ``params`` on the worlds ``picked`` (size -> ks)."""
            pol = _policy_of(args, params)
            for n in sizes:
                worlds, optima = train_pool[n]
                for k in tqdm(picked[str(n)], desc=f"imitation round {rnd + 1}, {n} robots",
                              disable=not args.progress, file=sys.stderr):
                    if int(k) in optima:
                        ep = run_episode(worlds[k], optima[int(k)], pol, args, 0.0, None, args.max_iterations)
                        buffers[n].append((ep, optimum_targets(ep, optima[int(k)])))

        for rnd, done in enumerate(history["imitation"]):          # a resumed run: the data so far
            collect(rnd, rollout_policies[rnd], done["worlds"])
        for rnd in range(len(history["imitation"]), args.imitation_rounds):
            picked = {str(n): rng.choice(len(train_pool[n][0]), replace=False,
                                         size=min(max(1, args.imitation_episodes // len(sizes)),
                                                  len(train_pool[n][0]))).tolist() for n in sizes}
            rollout_policies.append(actor.numpy_params())
            collect(rnd, rollout_policies[rnd], picked)
            losses = []
            for _ in range(args.imitation_epochs):
                batches = [(n, idx) for n in sizes for idx in np.array_split(
                    rng.permutation(len(buffers[n])), max(1, len(buffers[n]) // 16))]
                for q in rng.permutation(len(batches)):
                    n, idx = batches[q]
                    X, Y, M, TM, SM, _ = _pad_batch([buffers[n][i][0] for i in idx], [buffers[n][i][1] for i in idx])
                    losses.append(_step(im_opt, imitation_loss(_actor_means(actor, X, TM), Y > 0, M),
                                        actor.p.parameters()))
            history["imitation"].append({"round": rnd + 1, "loss": float(np.mean(losses[-20:])),
                                         "episodes": sum(len(b) for b in buffers.values()), "worlds": picked})
            print(f"[{args.name}] imitation round {rnd + 1}: cross-entropy {history['imitation'][-1]['loss']:.4f}",
                  file=sys.stderr)
            do_eval(rnd + 1 - args.imitation_rounds)      # the last round is update 0, PPO's start
            save()
        history["phase"] = "ppo"
        if not args.imitation_rounds:
            do_eval(0)
        save()

    # -- phase 2: PPO with the shaped reward of eq. 5.2 --------------------------------------
    bar = tqdm(total=args.updates, initial=history["update"], desc=f"PPO {args.name}",
               disable=not args.progress, file=sys.stderr)
    while history["update"] < args.updates:
        if args.time_budget_min and (elapsed0 + time.perf_counter() - started) > 60 * args.time_budget_min:
            print(f"[{args.name}] time budget reached at update {history['update']}", file=sys.stderr)
            break
        sigma = float(torch.exp(actor.log_std).detach())
        pol = _policy_of(args, actor.numpy_params())
        train_worlds, train_opt = train_pool[sizes[history["update"] % len(sizes)]]
        group = args.group_size if args.advantage == "group" else 1
        ks = rng.choice(len(train_worlds), size=min(max(1, args.episodes_per_update // group), len(train_worlds)),
                        replace=False)
        ks = np.repeat(ks, group)
        eps = [run_episode(train_worlds[k], train_opt.get(int(k)), pol, args, sigma, rng, args.max_iterations)
               for k in ks]
        # values and GAE (one value per world-step, shared by the robots)
        with torch.no_grad():
            vals = [critic(torch.tensor(np.stack(e.g), dtype=torch.float32)).numpy() for e in eps]
        advs, rets = [], []
        for e, v in zip(eps, vals):
            n = len(e)
            adv = np.zeros(n)
            last = 0.0
            for t in reversed(range(n)):
                nv = v[t + 1] if t + 1 < n else 0.0
                delta = e.rew[t] + args.gamma * nv - v[t]
                last = delta + args.gamma * args.gae_lambda * last
                adv[t] = last
            advs.append(adv)
            rets.append(adv + v)
        if args.advantage == "greedy":
            # world difficulty cancels: what the sampled bids did better than the policy's own
            # deterministic bids on the same world (Kool et al. 2019's greedy rollout baseline)
            greedy = {int(k): run_episode(train_worlds[k], train_opt.get(int(k)), pol, args, 0.0, None,
                                          args.max_iterations) for k in set(ks.tolist())}
            advs = [np.full(len(e), sum(e.rew) - sum(greedy[int(k)].rew)) for e, k in zip(eps, ks)]
        elif args.advantage == "group":
            # world difficulty cancels: each rollout against the mean of its world's rollouts
            # (Kwon et al. 2020's shared baseline)
            total = np.array([sum(e.rew) for e in eps])
            mean = {int(k): total[ks == k].mean() for k in set(ks.tolist())}
            advs = [np.full(len(e), t - mean[int(k)]) for e, t, k in zip(eps, total, ks)]
        stats = []
        for _ in range(args.update_epochs):
            order = rng.permutation(len(eps))
            for mb in np.array_split(order, args.minibatches):
                batch = [eps[i] for i in mb]
                X, A, M, TM, SM, R = _pad_batch(batch)
                S = SM.shape[1]
                adv = np.zeros((len(mb), S), np.float32)
                ret = np.zeros((len(mb), S), np.float32)
                G = np.zeros((len(mb), S, N_GLOBAL), np.float32)
                oldlp = np.zeros((len(mb), S, R), np.float32)
                for q, i in enumerate(mb):
                    n = len(eps[i])
                    adv[q, :n], ret[q, :n] = advs[i], rets[i]
                    G[q, :n] = np.stack(eps[i].g)
                    oldlp[q, :n] = np.stack(eps[i].logp)
                adv_t = torch.from_numpy(adv)
                sm = SM.float()
                mu_a = adv_t[SM].mean()
                sd_a = adv_t[SM].std() + 1e-8 if SM.sum() > 1 else torch.tensor(1.0)
                adv_t = (adv_t - mu_a) / sd_a
                mu = _actor_means(actor, X, TM)                       # (B, S, T)
                m = M.float()
                lp = _log_prob(actor, mu, A, M)                        # (B, S)
                lp = lp.reshape(len(mb), R, S).permute(0, 2, 1)        # (E, S, R)
                ratio_log = lp - torch.from_numpy(oldlp)
                ratio = torch.exp(ratio_log.clamp(-20, 20))
                a = adv_t[..., None]
                pg = -torch.min(ratio * a, ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef) * a)
                w = sm[..., None].expand_as(pg)
                pg_loss = (pg * w).sum() / w.sum()
                v = critic(torch.from_numpy(G))
                v_loss = (((v - torch.from_numpy(ret)) ** 2) * sm).sum() / sm.sum()
                if actor.policy == "choice":
                    lsm = torch.log_softmax(torch.where(M, mu, torch.full_like(mu, -1e9)), dim=-1)
                    ent = -(lsm.exp() * lsm * m).sum(-1).mean()
                else:
                    ent = (actor.log_std + 0.5 * math.log(2 * math.pi * math.e)) * m.mean()
                loss = pg_loss + args.vf_coef * v_loss - args.ent_coef * ent
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(list(actor.parameters()) + list(critic.parameters()),
                                               args.max_grad_norm)
                opt.step()
                with torch.no_grad():
                    clipfrac = float((((ratio - 1).abs() > args.clip_coef).float() * w).sum() / w.sum())
                    # CleanRL's approx-KL (Schulman's k3 estimator) over the steps that decided
                    approx_kl = float(((((ratio - 1) - ratio_log.clamp(-20, 20)) * w).sum() / w.sum()))
                stats.append((pg_loss.item(), v_loss.item(), clipfrac, approx_kl))
        history["update"] += 1
        conv = [e for e in eps if e.converged]
        history["train"].append({
            "update": history["update"], "return": float(np.mean([sum(e.rew) for e in eps])),
            "pct": float(np.mean([e.pct for e in conv])) if conv else float("nan"),
            "timeouts": len(eps) - len(conv), "iterations": float(np.mean([e.iterations for e in eps])),
            "sigma": sigma, "pg_loss": float(np.mean([s[0] for s in stats])),
            "v_loss": float(np.mean([s[1] for s in stats])), "clipfrac": float(np.mean([s[2] for s in stats])),
            "approx_kl": float(np.mean([s[3] for s in stats])),
            "explained_variance": explained_variance(np.concatenate(vals), np.concatenate(rets))})
        bar.update(1)
        bar.set_postfix(ret=f"{history['train'][-1]['return']:.3f}", pct=f"{history['train'][-1]['pct']:.1f}")
        if history["update"] % args.eval_every == 0 or history["update"] == args.updates:
            do_eval(history["update"])
            save()
    bar.close()
    if not history["eval"] or history["eval"][-1]["update"] != history["update"]:
        do_eval(history["update"])
    save()
    history["wall_s_this_call"] = time.perf_counter() - started
    (out / "history.json").write_text(json.dumps(history, indent=1))
    return history


def evaluate_policy(policy, worlds, optima, args: Args) -> dict:
    """A deterministic ``policy(x, memory)`` on ``worlds``: percent optimality (converged
    runs), iterations, timeouts."""
    pct, its, to = [], [], 0
    for k, w in enumerate(worlds):
        ep = run_episode(w, optima.get(k), policy, args, 0.0, None, args.eval_max_iterations, record=False)
        if ep.converged:
            pct.append(ep.pct)
            its.append(ep.iterations)
        else:
            to += 1
    return {"pct": float(np.mean(pct)) if pct else float("nan"),
            "pct_median": float(np.median(pct)) if pct else float("nan"),
            "iterations": float(np.mean(its)) if its else float("nan"),
            "timeouts": to, "worlds": len(worlds)}


def evaluate_cbba(worlds, optima) -> dict:
    from ..engine import run_sync
    pct, its = [], []
    for k, w in enumerate(worlds):
        r = run_sync(w, "cbba")
        if k in optima:
            pct.append(percent_optimality(r.cost, optima[k]["cost"]))
        its.append(r.iterations)
    return {"pct": float(np.mean(pct)) if pct else float("nan"),
            "pct_median": float(np.median(pct)) if pct else float("nan"),
            "iterations": float(np.mean(its)), "timeouts": 0, "worlds": len(worlds)}


def args_from_namespace(ns) -> Args:
    return Args(**{f.name: getattr(ns, f.name) for f in fields(Args) if hasattr(ns, f.name)})
