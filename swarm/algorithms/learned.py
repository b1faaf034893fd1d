"""Learned bidding inside CBBA (thesis chapter V): NAM, LSTM, Set Transformer, hybrid.

Phase 1 (``select``) is Algorithm 1 of chapter V ("Learned Bundle Construction"):

1. o_i(t) = phi(y_i, z_i, b_i, p_i, Q) (``swarm.algorithms.learned_features``: one row of features per task);
2. c_i(t) = pi_theta(o_i(t)), computed ONCE per iteration; tasks already in b_i get -inf;
3. h_ij = 1(c_ij > y_ij) (strict, as in CBBA);
4. while |b_i| < L_t and some h_ij = 1: J = argmax_j c_ij h_ij (ties to the lower task index),
   inserted into p_i at its least-added-distance position (eq. 5.1, ties to the earlier
   position), appended to b_i, y_iJ = c_iJ, z_iJ = i. The bids are not recomputed inside
   the loop (line 9 of Algorithm 1 is outside it), so a robot takes its top bids that beat
   the current winners, in descending order.

Phase 2 (``consensus``) is CBBA's consensus table and bundle release, inherited unchanged
from ``swarm.algorithms.cbba.CBBA`` (``bundle_consensus``). There is NO diminishing-marginal-
gain cap on the learned bids (thesis 5.2.3), so CBBA's convergence guarantee does not hold:
a run can reach the engine's iteration cap, which the engine reports as a timeout.

The bid function itself (``swarm.algorithms.learned_nets.forward``) is a residual bidder: a hand-built
greedy-insertion reference bid plus a learned correction for the first ``anneal`` iterations (a checkpoint setting), and the
reference's bid capped at the bundle's last bid from then on. That cap lives in the policy's
output layer, not in Phase 2.

Information model. An actor sees only what its robot knows: its own start, bundle and path,
every task position, and what arrives in bid messages. CBBA's message carries the winning
bids y, winners z and timestamps s; a learned bidder's message adds the sender's start
``pos`` (2 floats) and ``bundle`` (task ids in the order it added them, -1 padded to L_t): 16 + 8 L_t bytes on CBBA's
16 N_t + 8 N_r (``bench/learned_messages.py`` reports both). From them each robot computes
the *team context* of ``learned_features`` (columns 22-24): for every task, the cheapest
insertion any teammate it has heard from could make. A robot keeps the latest start and
bundle of each sender (a crashed robot's are dropped by ``forget``) and ignores team fields
that are malformed (``valid_team_fields``). Nothing else of the world travels. The critic
of training sees everything (CTDE; ``swarm.learn.ppo``).

Execution is deterministic (the policy's mean bid, no sampling) and runs in NumPy: the
shipped checkpoints are ``.npz`` weights and ``swarm.algorithms.learned_nets`` holds the one definition of
each architecture's math, shared with the PyTorch training code. This module never imports
torch (a robot process running a learned bidder stays at NumPy's footprint; see
``swarm/learn/checkpoints/README.md`` for the measurements behind that choice).

Recurrent bidders (LSTM, hybrid) keep their (h, c) in the robot's state (``memory_h``,
``memory_c``: one (N_t, H) pair per robot), updated once per ``select`` and carried across
auction iterations. The forward pass runs robot by robot, so a batch of one (a robot
process) computes the same floating-point numbers as the whole-team engine.

``params["checkpoint"]`` overrides the shipped checkpoint path; ``params["uncapped"] = True``
runs the thesis' uncapped Algorithm 1 with it (the learned choice at every iteration, no
DMG cap, no fill): better allocations, about 2.6x the iterations
(swarm/learn/checkpoints/README.md).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import learned_nets as nets
from .cbba import CBBA, CBBAState, insert_tasks, insertion_costs
from .learned_features import REF_ANNEAL, in_bundle_mask, phi, reference_bids, teammate_insertion
from .protocol import Bids, Inbox, TeamView, copy_state

CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "learn" / "checkpoints"
#: the settling iteration of the uncapped form (never reached: engine caps are far lower)
UNCAPPED = 10 ** 6

_MODELS: dict[str, tuple[str, dict, dict]] = {}


def model_key(path) -> str:
    return str(Path(path).resolve())


def load_model(path) -> tuple[str, dict, dict]:
    """(arch, params, config) of a checkpoint, cached per resolved path."""
    key = model_key(path)
    if key not in _MODELS:
        if not Path(key).exists():
            raise ValueError(f"learned bidder checkpoint not found: {path}")
        _MODELS[key] = nets.load_npz(key)
    return _MODELS[key]


@dataclass
class LearnedState(CBBAState):
    tasks: np.ndarray = None       # (N_t, 2) task positions
    positions: np.ndarray = None   # (R, 2) robot positions
    n_robots: int = 0
    memory_h: np.ndarray = None    # (R, N_t, H) recurrent state (H = 0 when memoryless)
    memory_c: np.ndarray = None
    model: str = ""                # resolved checkpoint path (the bid function of this state)
    uncapped: bool = False         # the thesis' Algorithm 1: the learned choice at every iteration
    team_pos: np.ndarray = None    # (R, N_r, 2) teammates' start positions as last heard (NaN: not heard)
    team_bundle: np.ndarray = None # (R, N_r, L) teammates' bundles as last heard (-1 padded)


def learned_state(base: CBBAState, team: TeamView, hidden: int = 0, model: str = "") -> LearnedState:
    """CBBA's initial state plus what the bid function needs (task and robot positions,
    an (N_t, ``hidden``) recurrent memory per robot, the bid function's key)."""
    R, T = team.size, team.n_tasks
    return LearnedState(**vars(base), tasks=np.asarray(team.tasks, dtype=float).copy(),
                        positions=np.asarray(team.positions, dtype=float).copy(),
                        n_robots=int(team.n_robots), memory_h=np.zeros((R, T, hidden)),
                        memory_c=np.zeros((R, T, hidden)), model=model,
                        team_pos=np.full((R, team.n_robots, 2), np.nan),
                        team_bundle=np.full((R, team.n_robots, base.max_tasks), -1, dtype=np.int64))


def team_context(state: LearnedState) -> np.ndarray:
    """M (R, N_t): each robot's best known teammate insertion cost (``learned_features``)."""
    return teammate_insertion(state.ids, state.tasks, state.d_task, state.team_pos,
                              state.team_bundle, state.max_tasks, state.z)


def _fit(paths: np.ndarray, width: int) -> np.ndarray:
    """Paths (S, n) cut or -1 padded to ``width`` columns."""
    if paths.shape[1] >= width:
        return paths[:, :width]
    return np.concatenate([paths, np.full((len(paths), width - paths.shape[1]), -1, paths.dtype)], axis=1)


def valid_team_fields(pos: np.ndarray, path: np.ndarray, n_tasks: int, max_tasks: int) -> np.ndarray:
    """(S,) bool: a message's start and bundle are usable (finite position; task ids in range,
    -1 only as padding after them, at most ``max_tasks`` of them, none twice). A robot
    ignores the team fields of any other message (what it received is not trusted)."""
    finite = np.isfinite(pos).all(axis=1)
    in_range = ((path >= -1) & (path < n_tasks)).all(axis=1)
    real = path >= 0
    prefix = (np.cumsum(~real, axis=1) == 0) == real
    n = real.sum(axis=1)
    ok = finite & in_range & prefix.all(axis=1) & (n <= max_tasks)
    for k in np.flatnonzero(ok):
        p = path[k][real[k]]
        ok[k] = len(np.unique(p)) == len(p)
    return ok


def observe(state: LearnedState) -> tuple[np.ndarray, np.ndarray]:
    """o_i(t) for every robot of the batch, and the in-bundle mask."""
    return phi(state.ids, state.positions, state.tasks, state.d_robot, state.d_task, state.y,
               state.z, state.bundle, state.path, state.length, state.round, state.n_robots,
               state.max_tasks,
               state.bids[np.arange(len(state.ids)), np.maximum(state.length - 1, 0)],
               team_context(state))


def build_bundles(state: LearnedState, bids: np.ndarray, memory=None) -> LearnedState:
    """Lines 10-23 of Algorithm 1 with the bid vectors ``bids`` (R, N_t); returns a new state.

    ``memory`` (h, c), when given, becomes the state's recurrent memory.
    """
    s = copy_state(state)
    if memory is not None and len(memory):
        s.memory_h, s.memory_c = memory[0].copy(), memory[1].copy()
    R, T = s.y.shape
    L = s.max_tasks
    inb = in_bundle_mask(s.bundle, T)
    c = np.where(inb, -np.inf, bids)
    h = (c > s.y) & ~inb
    rows_all = np.arange(R)
    active = (s.length < L) & h.any(axis=1)
    while active.any():
        rows = rows_all[active]
        J = np.argmax(np.where(h[rows], c[rows], -np.inf), axis=1)
        _, where = insertion_costs(s.d_robot[rows], s.d_task, s.path[rows], s.length[rows])
        k = np.arange(len(rows))
        at = where[k, J]
        n = s.length[rows]
        s.path[rows] = insert_tasks(s.path[rows], at, J)
        s.bundle[rows, n] = J
        s.bids[rows, n] = c[rows, J]
        s.length[rows] = n + 1
        s.y[rows, J] = c[rows, J]
        s.z[rows, J] = s.ids[rows]
        h[rows, J] = False
        active = (s.length < L) & h.any(axis=1)
    return s


def fill_settled(state: LearnedState, anneal: int) -> LearnedState:
    """Several tasks per iteration once the auction has settled: a robot past iteration
    ``anneal`` keeps adding the reference's DMG-capped greedy insertion (the bid that
    ``learned_nets.reference`` gives then) until its bundle is full or no task is left that
    it would win, as CBBA builds its bundle. Capped bids do not increase along a bundle, so
    this keeps the settled auction's convergence; it only saves iterations."""
    s = state
    while True:
        x, _ = observe(s)
        late = nets.is_late(x, anneal)[:, 0] & (s.length < s.max_tasks)
        if not late.any():
            return s
        bids = np.where(late[:, None], reference_bids(x, anneal), -1.0)
        grown = build_bundles(s, bids)
        if np.array_equal(grown.length, s.length):
            return s
        s = grown


def add_choices(state: LearnedState, score, anneal: int, once: bool = False,
                bonus: np.ndarray | None = None) -> LearnedState:
    """Phase 1 by a choice rule: before ``anneal`` each robot adds its live task of highest
    ``score(x)`` (R, N_t) (``learned_nets.live_tasks``, team-aware: nothing in the first
    iteration) at the reference bid, then observes its grown bundle and scores again, until it
    adds none (bundle full, or no live task left that it would win): several tasks per
    iteration, as Algorithm 1 builds a bundle. ``once`` stops after the first addition.
    ``bonus`` (R, N_t) >= 0 is added to the reference bid; a task that the raised bid wins
    over the winning bid known is live too."""
    x, _ = observe(state)
    may = ~nets.is_late(x, anneal)[:, 0]
    while True:
        may &= state.length < state.max_tasks
        bid = nets.reference_bid(x[..., 1])
        live = nets.live_tasks(x, team_aware=True)
        if bonus is not None:
            bid = bid + bonus
            live |= nets.live_tasks(x, team_aware=True, wins=bid > state.y)
        live &= may[:, None]
        if not live.any():
            return state
        chosen = nets.top_choice(score(x), live)
        before = state.length.copy()
        state = build_bundles(state, np.where(chosen, bid, -1.0))
        if once:
            return state
        may &= state.length > before
        x, _ = observe(state)


class LearnedBidder(CBBA):
    """CBBA with a learned bid function (Algorithm 1 of chapter V); see the module docstring."""

    name = "learned"
    variants = ("mt",)
    heterogeneous = False
    heterogeneous_refusal = ("its features and checkpoints know identical robots only (no "
                             "speed or capability input); it must be retrained with them first")
    parameters = CBBA.parameters + ("checkpoint", "uncapped")
    parameter_types = {"uncapped": bool}
    default_checkpoint = ""

    def __init__(self, checkpoint: str | Path | None = None):
        self._checkpoint = checkpoint

    def message_schema(self, n_tasks: int, n_robots: int, max_tasks: int):
        """CBBA's fields plus the sender's start ``pos`` and ``bundle`` (task ids, -1 padded
        to L_t): the team context of ``learned_features`` (16 + 4 L_t bytes more than CBBA;
        integers travel in 32 bits)."""
        return {**super().message_schema(n_tasks, n_robots, max_tasks), "pos": (np.float64, (2,)),
                "bundle": (np.int64, (max_tasks,))}

    def outgoing(self, state: LearnedState) -> Bids:
        out = super().outgoing(state)
        return Bids(sender=out.sender, round=out.round,
                    fields={**out.fields, "pos": state.positions,
                            "bundle": _fit(state.bundle, state.max_tasks)})

    def consensus(self, state: LearnedState, inbox: Inbox) -> LearnedState:
        s = super().consensus(state, inbox)
        bids = inbox.bids
        if not len(bids):
            return s
        T = s.y.shape[1]
        pos, bundle = bids.fields["pos"], bids.fields["bundle"]
        ok = valid_team_fields(pos, bundle, T, s.max_tasks)
        heard = np.ones((len(s.ids), len(bids)), bool) if inbox.everyone else np.asarray(inbox.heard, bool)
        heard = heard & ok[None, :] & (bids.sender >= 0)[None, :] & (bids.sender < s.team_pos.shape[1])[None, :]
        rows, k = np.nonzero(heard)
        s.team_pos[rows, bids.sender[k]] = pos[k]
        s.team_bundle[rows, bids.sender[k]] = _fit(bundle, s.max_tasks)[k]
        return s

    def forget(self, state: LearnedState, dead_ids):
        s = super().forget(state, dead_ids)
        dead = [int(i) for i in dead_ids if 0 <= int(i) < s.team_pos.shape[1]]
        s.team_pos[:, dead] = np.nan
        s.team_bundle[:, dead] = -1
        return s

    def _path(self, params):
        return params.get("checkpoint") or self._checkpoint or CHECKPOINT_DIR / self.default_checkpoint

    def identity(self) -> str:
        """The sha256 of the checkpoint it loads by default."""
        import hashlib
        return hashlib.sha256(Path(self._path({})).read_bytes()).hexdigest()

    def init(self, team: TeamView) -> LearnedState:
        base = super().init(team)
        path = self._path(team.params)
        arch, p, config = load_model(path)
        H = int(config["hidden"]) if nets.RECURRENT[arch] else 0
        wrong = self.wrong_type(team.params)
        if wrong:
            raise ValueError(f"{wrong[0]}: {wrong[1]}")
        return replace(learned_state(base, team, H, model_key(path)), uncapped=team.params.get("uncapped", False))

    def bids(self, state: LearnedState) -> tuple[np.ndarray, tuple]:
        """The deterministic bid vectors c_i(t) (R, N_t) and the next memory, robot by robot."""
        arch, p, config = load_model(state.model)
        head = self.head(state)
        x, _ = observe(state)
        R, T = state.y.shape
        mask = np.ones((1, T))
        out = np.empty((R, T))
        hs, cs = state.memory_h.copy(), state.memory_c.copy()
        recurrent = nets.RECURRENT[arch]
        for r in range(R):
            mem = (state.memory_h[r:r + 1], state.memory_c[r:r + 1]) if recurrent else ()
            b, mem = nets.forward(arch, p, x[r:r + 1], mask, mem, **head)
            out[r] = b[0]
            if recurrent:
                hs[r], cs[r] = mem[0][0], mem[1][0]
        return out, ((hs, cs) if recurrent else ())

    def select(self, state: LearnedState) -> LearnedState:
        bids, memory = self.bids(state)
        s = build_bundles(state, bids, memory)
        return fill_settled(s, self.head(state)["anneal"]) if self.fills(state) else s

    def head(self, state: LearnedState) -> dict:
        """The checkpoint's output-layer settings (``learned_nets.head_settings``);
        ``params["uncapped"]`` runs the thesis' form instead: no settling iteration."""
        head = nets.head_settings(load_model(state.model)[2])
        return {**head, "anneal": UNCAPPED} if state.uncapped else head

    def fills(self, state: LearnedState) -> bool:
        """Whether a settled robot fills its bundle in one iteration (never when uncapped)."""
        return not state.uncapped and nets.fills_late(load_model(state.model)[2])


class LearnedNAM(LearnedBidder):
    name = "learned-nam"
    default_checkpoint = "nam.npz"


class LearnedLSTM(LearnedBidder):
    name = "learned-lstm"
    default_checkpoint = "lstm.npz"


class LearnedSetTransformer(LearnedBidder):
    name = "learned-st"
    default_checkpoint = "st.npz"


class LearnedHybrid(LearnedBidder):
    name = "learned-hybrid"
    default_checkpoint = "hybrid.npz"


class LearnedReference(LearnedBidder):
    """The learned bidders' starting point with no network (g_theta = 0): the hand-built
    reference bid of ``swarm.algorithms.learned_features.reference_bids``. A baseline, so that what the
    training adds can be measured on the same worlds (``swarm evaluate``);
    ``params["anneal"]`` sets its settling iteration (default ``REF_ANNEAL``)."""

    name = "learned-reference"
    parameters = LearnedBidder.parameters + ("anneal",)

    def init(self, team: TeamView) -> LearnedState:
        return learned_state(CBBA.init(self, team), team,
                             model=f"reference:{int(team.params.get('anneal', REF_ANNEAL))}")

    def bids(self, state: LearnedState) -> tuple[np.ndarray, tuple]:
        x, _ = observe(state)
        return reference_bids(x, int(state.model.split(":")[1])), ()

    def head(self, state: LearnedState) -> dict:
        return {"anneal": int(state.model.split(":")[1])}

    def fills(self, state: LearnedState) -> bool:
        return False

    def identity(self) -> str:
        return ""          # no checkpoint: the code alone

