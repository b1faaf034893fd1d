"""A learned bidder that predicts who should own each task (``learned-owners``).

The four thesis architectures (``swarm.algorithms.learned``) rank a robot's candidate
tasks from its own row of features. This bidder adds what those cannot see: from every
start it has heard and every task, a set-attention network (``swarm.algorithms.owner_net``,
trained on MILP optima by ``swarm train-owners``) predicts which robot the optimum gives
each task, and the robot prefers the tasks it is predicted to own.

Phase 1 (``select``): each robot reads log p(owner = me) (R, N_t) each iteration over
the starts it knows (its own, and every teammate's as last heard in a bid message: on a
sparse graph, only its neighbours'; computed again only when that set changes), then
adds, several per iteration (``learned.add_choices``), the live task of highest

    owner_weight x log p(owner = me) - Delta D / S

at the reference bid raised by ``owner_bid`` x p(owner = me), so that a conflict goes to
the likelier owner, until it adds none (a checkpoint with ``symmetric`` set averages the
prediction over the world turned and mirrored, as it was trained). In the first iteration it takes nothing (its
teammates' starts arrive with that iteration's messages). From the settling iteration
(``anneal``, a checkpoint setting) on, it fills its bundle with the reference's
DMG-capped bids (``learned.fill_settled``), which restores CBBA's convergence;
``params["uncapped"]`` removes the settling iteration.

Phase 2 and the message are the learned bidders': CBBA's consensus plus each sender's start
and bundle, so this bidder sends no byte more than they do. It runs in NumPy from an ``.npz``
checkpoint (no torch in a robot process), robot by robot, so a robot process and the
whole-team engine compute the same numbers.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import replace

import numpy as np

from . import owner_net
from .cbba import CBBA
from .learned import LearnedBidder, LearnedState, add_choices, fill_settled, learned_state, load_model, model_key
from .learned_features import FEATURE_NAMES
from .protocol import TeamView

INSERT = FEATURE_NAMES.index("insert")


def believed_owners(state: LearnedState, p, symmetric: bool = False) -> np.ndarray:
    """(R, N_t): each robot's log p(the optimum gives task j to me), over the starts it knows;
    ``symmetric``: averaged over the world turned and mirrored (``owner_net.log_owner_symmetric``)."""
    out = np.empty(state.y.shape)
    for r, me in enumerate(state.ids):
        known = state.team_pos[r].copy()
        known[me] = state.positions[r]
        rows = np.flatnonzero(np.isfinite(known).all(axis=1))
        out[r] = _prediction(p, known[rows], state.tasks, symmetric)[:, int(np.searchsorted(rows, me))]
    return out


#: recent predictions, (id(p), starts, tasks, symmetric) -> (p, log p (N_t, starts));
#: holding p keeps its id from being reused while its entry lives
PREDICTIONS: OrderedDict = OrderedDict()
PREDICTIONS_KEPT = 64


def _prediction(p, starts_xy: np.ndarray, tasks_xy: np.ndarray, symmetric: bool) -> np.ndarray:
    """The network's log p(owner) for one set of known starts, memoised: once the first
    messages are in, the starts a robot knows stop changing (on a complete graph every robot
    knows the same set), and the network is this bidder's largest cost per iteration."""
    key = (id(p), starts_xy.tobytes(), tasks_xy.tobytes(), symmetric)
    hit = PREDICTIONS.get(key)
    if hit is not None and hit[0] is p:
        PREDICTIONS.move_to_end(key)
        return hit[1]
    starts, tasks = owner_net.tokens(starts_xy, tasks_xy)
    log_p = (owner_net.log_owner_symmetric(p, starts, tasks) if symmetric else
             owner_net.log_owner(p, starts, tasks, np.ones(len(starts)), np.ones(len(tasks))))
    PREDICTIONS[key] = (p, log_p)
    if len(PREDICTIONS) > PREDICTIONS_KEPT:
        PREDICTIONS.popitem(last=False)
    return log_p


class LearnedOwners(LearnedBidder):
    """The owner-predicting bidder; see the module docstring."""

    name = "learned-owners"
    default_checkpoint = "owners.npz"

    def init(self, team: TeamView) -> LearnedState:
        path = self._path(team.params)
        arch, _, config = load_model(path)
        if arch != owner_net.ARCH:
            raise ValueError(f"{path}: learned-owners needs an owner-predictor checkpoint "
                             f"(swarm train-owners), not a {arch!r} one")
        wrong = self.wrong_type(team.params)
        if wrong:
            raise ValueError(f"{wrong[0]}: {wrong[1]}")
        state = learned_state(CBBA.init(self, team), team, 0, model_key(path))
        return replace(state, uncapped=team.params.get("uncapped", False))

    def select(self, state: LearnedState) -> LearnedState:
        _, p, config = load_model(state.model)
        anneal = self.head(state)["anneal"]
        weight = float(config["owner_weight"])
        log_p = believed_owners(state, p, bool(config.get("symmetric", False)))
        raise_by = float(config.get("owner_bid", 0.0))
        s = add_choices(state, lambda x: weight * log_p - x[..., INSERT], anneal,
                        bonus=raise_by * np.exp(log_p) if raise_by else None)
        return fill_settled(s, anneal) if self.fills(state) else s

    def bids(self, state: LearnedState):
        raise NotImplementedError("learned-owners chooses tasks (select); it has no bid vector")
