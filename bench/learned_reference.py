"""The learned bidders' starting point, the reference bidder, under small changes.

    .venv/bin/python bench/learned_reference.py anneal                 # settling iteration 4..12
    .venv/bin/python bench/learned_reference.py anneal --set valid10 --worlds 100
    .venv/bin/python bench/learned_reference.py perturb                # one-feature rule changes
    .venv/bin/python bench/learned_reference.py team --set dev10 --worlds 200   # the team context
    .venv/bin/python bench/learned_reference.py uncapped --checkpoint swarm/learn/checkpoints/lstm.npz
    .venv/bin/python bench/learned_reference.py settle --checkpoint swarm/learn/checkpoints/hybrid.npz
    .venv/bin/python bench/learned_reference.py oracle --set dev10 --worlds 100

``anneal``: percent optimality and iterations of the reference bidder
(``swarm.algorithms.learned_features.reference_bids``) for several settling iterations: the trade-off
behind ``swarm train --anneal`` (fewer iterations for an earlier DMG cap).

``perturb``: the reference with one hand-made change at a time (bid shading by the regret
to the second-best insertion; re-ranking the candidate tasks by one feature), each run with
``swarm.learn.ppo``'s evaluation on the same worlds. It asks whether the reference is a
local optimum that PPO would have to climb out of (swarm/learn/checkpoints/README.md).

``team``: what the team context (``swarm.algorithms.learned_features`` columns 22-24, from
the teammates' messages) is worth to a hand-made rule: the choice rule that takes the live
task minimising Delta D / S - beta x team_saving (the regret to the best teammate), waiting
one iteration for the teammates' starts as the team-context bidders do, against the
reference at the same settling iteration. It sizes what a learned bidder could get from
that information.

``uncapped``: a trained checkpoint as shipped (choice until its settling iteration, then the
DMG-capped reference) against the thesis' uncapped form of Algorithm 1 (the learned choice at
every iteration, no cap, no fill) and with a late settling iteration (20, no fill): the
convergence price of the settling rule.

``settle``: a trained checkpoint with its settling iteration moved (3 to 6, each with the
shipped fill rule): what each iteration of learned choice is worth against the iterations
it costs.

``oracle``: how much a choice policy could get if it knew which tasks the optimum gives its
robot, and whether several choices per iteration (a robot re-scores and adds tasks until
none is left that it would win, as Algorithm 1 builds a bundle) beat one per iteration (the
shipped bidders) for such a choice and for the regret rule of ``team``. Settling at 4, fill,
waiting one iteration for the teammates' starts, as the shipped bidders do. It sizes the
mechanism's ceiling apart from what a robot can predict.

Worlds: a ``swarm.learn.data`` set (dev5 by default) whose optima are cached (run
``swarm train`` or ``python -m swarm.learn.data`` first; worlds without a proven optimum
are skipped). Prints one row per variant: mean percent optimality, mean iterations,
timeouts.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm.algorithms import learned_nets as nets  # noqa: E402
from swarm.algorithms.learned_features import FEATURE_NAMES, reference_bids  # noqa: E402
from swarm.learn import data, ppo  # noqa: E402
from swarm.learn.owners import optimum_owners  # noqa: E402

F = {name: k for k, name in enumerate(FEATURE_NAMES)}


def world_set(name: str, count: int):
    kind, n = name.rstrip("0123456789"), int(name[len(name.rstrip("0123456789")):])
    ws = {"dev": data.dev_set, "valid": data.valid_set, "train": data.train_set}[kind](count, n) \
        if kind != "valid" else data.valid_set(n, count)
    # the optima not cached yet are solved first (a progress bar on stderr), then kept
    opt = {k: v for k, v in data.precompute(ws, time_limit=60.0).items() if v["status"] == "optimal"}
    keys = sorted(opt)
    return [ws.world(k) for k in keys], {i: opt[k] for i, k in enumerate(keys)}


def shaded(alpha: float, anneal: int):
    """Reference, with the greedy bid raised by alpha x (second-best - best insertion) / S."""
    def policy(x, memory):
        b = reference_bids(x, anneal)
        early = ~nets.is_late(x, anneal)
        win = nets.live_tasks(x, team_aware=False)
        d = np.sort(np.where(win, x[..., F["insert"]], np.inf), axis=-1)
        second = np.where(np.isfinite(d[..., 1:2]), d[..., 1:2], d[..., 0:1] + 0.5)
        with np.errstate(invalid="ignore"):          # no winnable task: inf - inf
            regret = np.minimum(np.nan_to_num(second - d[..., 0:1], nan=0.0), 0.5)
        return np.where(early & (x[..., F["best_ref"]] > 0), b + alpha * regret, b), None
    return policy


def reranked(feature: str, weight: float, anneal: int):
    """Reference, choosing the winnable task that minimises insertion - weight x feature
    (the choice output layer's bids, ``swarm.algorithms.learned_nets``, with a hand-made score)."""
    def policy(x, memory):
        live = nets.live_tasks(x, team_aware=False)
        value = (np.hypot(x[..., F["q_x"]], x[..., F["q_y"]]) if feature == "centroid_distance"
                 else x[..., F[feature]])
        chosen = nets.top_choice(weight * value - x[..., F["insert"]], live)
        return nets.bids_for_choice(x, chosen, anneal), None
    return policy


def regret(beta: float, anneal: int):
    """The choice rule: live task minimising Delta D / S - beta x team_saving; nothing in the
    first iteration (the team-context bidders' rule, ``learned_nets.choice_scores``)."""
    def policy(x, memory):
        live = nets.live_tasks(x, team_aware=True)
        chosen = nets.top_choice(beta * x[..., F["team_saving"]] - x[..., F["insert"]], live)
        return nets.bids_for_choice(x, chosen, anneal), None
    return policy


def owner_bonus(world, optimum) -> np.ndarray:
    """(R, N_t): 100 where the optimum gives the task to the robot (the oracle's score bonus)."""
    who = optimum_owners(world.n_tasks, optimum["paths"])
    return 100.0 * (who[None, :] == np.arange(world.n_robots)[:, None])


def several_per_iteration(world, score, anneal: int, many: bool, cap: int = 200):
    """One auction with the choice rule ``score(x)`` (R, N_t): before ``anneal`` each robot
    adds its top-scored live task at the reference bid, once (``many`` False) or re-scoring
    after each addition until it adds none; settled robots fill. (cost, iterations, converged)."""
    from swarm.algorithms.cbba import CBBA
    from swarm.algorithms.learned import LearnedBidder, add_choices, fill_settled, learned_state
    from swarm.algorithms.protocol import Inbox
    from swarm.convergence import SyncConvergence
    from swarm.views import params_for, team_view
    alg = LearnedBidder()
    team = team_view(world, params_for(world))
    state = learned_state(CBBA.init(alg, team), team)
    rule = SyncConvergence(world.check_paths)
    for it in range(1, cap + 1):
        state = fill_settled(add_choices(state, score, anneal, once=not many), anneal)
        state = alg.consensus(state, Inbox(alg.outgoing(state), None))
        paths = alg.assignment(state)
        if rule.confirms(alg.convergence_key(state), paths):
            return world.team_cost(paths), SyncConvergence.iterations(it), True
    return world.team_cost(paths), cap, False


def oracle_study(worlds, optima) -> None:
    from swarm.metrics import percent_optimality
    for name, kind in (("regret beta 3", "regret"), ("oracle (knows the optimum's owners)", "oracle")):
        for many in (False, True):
            pct, its, timeouts = [], [], 0
            for k, w in enumerate(worlds):
                bonus = owner_bonus(w, optima[k]) if kind == "oracle" else 0.0
                cost, n, ok = several_per_iteration(
                    w, lambda x: bonus + 3.0 * x[..., F["team_saving"]] - x[..., F["insert"]], 4, many)
                if ok:
                    pct.append(percent_optimality(cost, optima[k]["cost"]))
                    its.append(n)
                else:
                    timeouts += 1
            label = f"{name}, {'several tasks' if many else 'one task'} per iteration"
            print(f"| {label} | {np.mean(pct):.2f} | {np.mean(its):.2f} | {timeouts} |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", choices=["anneal", "perturb", "team", "uncapped", "settle", "oracle"])
    ap.add_argument("--checkpoint", default=None, help="the trained bidder of the uncapped and settle studies")
    ap.add_argument("--set", default="dev5", help="world set: dev5, valid5, valid10, ...")
    ap.add_argument("--worlds", type=int, default=300)
    ap.add_argument("--anneal", type=int, default=6, help="settling iteration of the perturb and team studies")
    ap.add_argument("--fill", action="store_true",
                    help="team study: settled robots fill their bundles in one iteration (the shipped bidders' rule)")
    a = ap.parse_args(argv)
    worlds, optima = world_set(a.set, a.worlds)
    if not worlds:
        raise SystemExit(f"no world of {a.set} has a proven optimum")
    args = replace(ppo.Args(), policy="bid", fill=a.fill and a.study == "team")
    print(f"{len(worlds)} worlds of {a.set} with a proven optimum", file=sys.stderr)
    print("| variant | % optimality (mean) | iterations (mean) | timeouts |\n|---|---|---|---|")
    if a.study == "oracle":
        oracle_study(worlds, optima)
        return 0
    if a.study == "anneal":
        variants = [(f"anneal {k}", ppo.teacher_policy(k)) for k in (4, 6, 8, 10, 12)]
    elif a.study in ("uncapped", "settle"):
        if not a.checkpoint:
            raise SystemExit(f"{a.study}: --checkpoint PATH is needed")
        arch, params, config = nets.load_npz(a.checkpoint)
        head = nets.head_settings(config)
        shipped = replace(args, arch=arch, policy=head["policy"], anneal=head["anneal"], fill=nets.fills_late(config),
                          choice_tau=head["tau"], opening=head["opening"])
        if a.study == "uncapped":
            runs = [("as shipped", shipped), ("settling at 20, no fill", replace(shipped, anneal=20, fill=False)),
                    ("uncapped (thesis)", replace(shipped, anneal=10 ** 6, fill=False))]
        else:
            runs = [(f"settling at {k}" + (" (shipped)" if k == shipped.anneal else ""), replace(shipped, anneal=k))
                    for k in (3, 4, 5, 6)]
        for name, run in runs:
            ev = ppo.evaluate_policy(ppo.numpy_policy(arch, params, run.anneal, run.policy, run.choice_tau, run.opening),
                                     worlds, optima, run)
            print(f"| {name} | {ev['pct']:.2f} | {ev['iterations']:.2f} | {ev['timeouts']} |", flush=True)
        return 0
    elif a.study == "team":
        variants = [("reference", ppo.teacher_policy(a.anneal))]
        variants += [(f"team regret beta {b:g}", regret(b, a.anneal)) for b in (0.0, 1.0, 2.0, 3.0, 4.0)]
    else:
        variants = [("reference", ppo.teacher_policy(a.anneal))]
        variants += [(f"regret shading {s:+.2f}", shaded(s, a.anneal)) for s in (0.25, 0.5, 1.0, -0.25)]
        for feature, weights in (("z_other", (-0.05, -0.15, 0.05)), ("nearest", (-0.1, 0.1)),
                                 ("centroid_distance", (0.05, -0.05)), ("dist", (-0.1, 0.1))):
            variants += [(f"rank by {feature} {w:+.2f}", reranked(feature, w, a.anneal)) for w in weights]
    for name, policy in variants:
        ev = ppo.evaluate_policy(policy, worlds, optima, args)
        print(f"| {name} | {ev['pct']:.2f} | {ev['iterations']:.2f} | {ev['timeouts']} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
