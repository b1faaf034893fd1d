"""The bidders' math, written ONCE for NumPy and PyTorch (no torch import here).

Every architecture is a pure function ``forward(p, x, mask, memory, ops) -> (bids, memory)``:

- ``p``: a mapping name -> array (NumPy arrays at execution, torch Parameters in training);
- ``x``: (..., N_t, F) observations (``swarm.algorithms.learned_features.phi``), ``mask`` (..., N_t) 1.0
  for real tasks, 0.0 for padding (training pads task sets of different sizes);
- ``memory``: the recurrent state carried between auction iterations, a tuple of arrays
  of shape (..., N_t, H) (empty tuple for memoryless bidders);
- ``ops``: ``NP`` (``NumpyOps``) or ``swarm.learn.models.TORCH``: the handful of primitives
  that differ between the two libraries. ``@``, ``+``, ``*``, indexing and ``.sum`` are
  shared syntax.

The same function runs in a robot process (NumPy, float64) and in PPO (torch, float32);
``tests/test_learned.py`` checks that the two give the same bids to 1e-6.

Every actor is a *residual bidder* (``forward``): bid = reference(o) + 0.5 g_theta(o), where
reference(o) is the hand-built sequential greedy-insertion bid of
``swarm.algorithms.learned_features.reference_bids`` (a fixed function of the observation) and g_theta the
architecture below, whose last layer starts at zero; from auction iteration ``anneal`` on (a checkpoint setting, 10 for the shipped checkpoints) the bid is
the reference's own bid capped at the last bid of the robot's bundle (the settling rule,
which restores CBBA's diminishing marginal gain for the bids published from then on).
Without these pieces PPO broke convergence within 10 updates on this budget (11-13 %
timeouts on the dev worlds, see swarm/learn/checkpoints/README.md).

Architectures g_theta (hidden width H, default 32):

``nam``    Neural Additive Model: bid = b + sum_f g_f(x_f), one small MLP
           (1 -> H/2 -> H/2 -> 1, ReLU) per feature (thesis 5.5.1). Memoryless.
``lstm``   per-task encoder e = ReLU(W_e x); robot context = [masked mean_j e, masked max_j e];
           an LSTM cell per task over auction iterations with input [e, context] (its (h, c)
           is the belief state the robot carries between iterations, thesis 5.5.2); head
           MLP [h, e] -> H -> 1.
``st``     Set Transformer: encoder, two SABs (4-head self-attention over the robot's task
           set with residuals and LayerNorm, then a row-wise feed-forward), head MLP
           (thesis 5.5.3). Memoryless.
``hybrid`` one SAB, then the LSTM cell per task, then the head (ST + LSTM).
"""

from __future__ import annotations

import math

import numpy as np


class NumpyOps:
    """The primitives of the shared math, in NumPy."""

    @staticmethod
    def relu(x):
        return np.maximum(x, 0.0)

    tanh = staticmethod(np.tanh)
    exp = staticmethod(np.exp)
    log = staticmethod(np.log)
    sqrt = staticmethod(np.sqrt)

    @staticmethod
    def sigmoid(x):
        return 1.0 / (1.0 + np.exp(-x))

    @staticmethod
    def cat(xs, axis=-1):
        return np.concatenate(xs, axis=axis)

    @staticmethod
    def einsum(eq, *xs):
        return np.einsum(eq, *xs)

    @staticmethod
    def amax(x, axis, keepdims=False):
        return np.max(x, axis=axis, keepdims=keepdims)

    @staticmethod
    def sum(x, axis, keepdims=False):
        return np.sum(x, axis=axis, keepdims=keepdims)

    where = staticmethod(np.where)
    minimum = staticmethod(np.minimum)

    @staticmethod
    def mean(x, axis, keepdims=False):
        return np.mean(x, axis=axis, keepdims=keepdims)

    @staticmethod
    def cumsum(x, axis):
        return np.cumsum(x, axis=axis)

    @staticmethod
    def expand_as(x, like):
        return np.broadcast_to(x, like.shape)

    @staticmethod
    def zeros(shape, like):
        return np.zeros(shape, dtype=like.dtype)

    @staticmethod
    def reshape(x, shape):
        return np.reshape(x, shape)

    @staticmethod
    def swap(x, a, b):
        return np.swapaxes(x, a, b)


NP = NumpyOps()

ARCHS = ("nam", "lstm", "st", "hybrid")
RECURRENT = {"nam": False, "lstm": True, "st": False, "hybrid": True}
N_HEADS = 4


# -- parameter shapes and initialisation ------------------------------------------------

def param_shapes(arch: str, n_features: int, hidden: int) -> dict[str, tuple]:
    """name -> shape of every parameter of an architecture."""
    F, H = n_features, hidden
    if arch == "nam":
        h = max(hidden // 2, 4)
        return {"nam_w1": (F, h), "nam_b1": (F, h), "nam_w2": (F, h, h), "nam_b2": (F, h),
                "nam_w3": (F, h), "nam_b": (1,)}
    shapes = {"enc_w": (F, H), "enc_b": (H,)}
    if arch in ("st", "hybrid"):
        for k in range(2 if arch == "st" else 1):
            shapes.update(set_attention_shapes(k, H))
    if arch in ("lstm", "hybrid"):
        shapes.update({"lstm_wi": (3 * H, 4 * H), "lstm_wh": (H, 4 * H), "lstm_b": (4 * H,)})
    shapes.update({"head_w1": (2 * H, H), "head_b1": (H,), "head_w2": (H, 1), "head_b2": (1,)})
    return shapes


def set_attention_shapes(k: int, H: int) -> dict[str, tuple]:
    """The parameters of set attention block ``k`` (``set_attention_block``) of width H."""
    return {f"sab{k}_q": (H, H), f"sab{k}_k": (H, H), f"sab{k}_v": (H, H),
            f"sab{k}_o": (H, H), f"sab{k}_ln1g": (H,), f"sab{k}_ln1b": (H,),
            f"sab{k}_f1": (H, H), f"sab{k}_f1b": (H,), f"sab{k}_f2": (H, H),
            f"sab{k}_f2b": (H,), f"sab{k}_ln2g": (H,), f"sab{k}_ln2b": (H,)}


def init_params(arch: str, n_features: int, hidden: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Glorot-style initial weights (float64); LayerNorm gains 1, biases 0, LSTM forget bias 1."""
    out = {}
    for name, shape in param_shapes(arch, n_features, hidden).items():
        if name.endswith(("ln1g", "ln2g")):
            out[name] = np.ones(shape)
        elif name in ("head_w2", "nam_w3"):
            out[name] = np.zeros(shape)           # residual bidders start at the reference
        elif len(shape) == 1 or name in ("nam_b1", "nam_b2") or name.endswith("b"):
            out[name] = np.zeros(shape)
            if name == "lstm_b":
                out[name][hidden:2 * hidden] = 1.0
            if name == "nam_b1":
                out[name] = rng.normal(0.0, 0.5, shape)
        else:
            fan_in, fan_out = (shape[-2], shape[-1]) if len(shape) >= 2 else (1, shape[0])
            if name == "nam_w1":
                fan_in = 1
            lim = math.sqrt(6.0 / (fan_in + fan_out))
            out[name] = rng.uniform(-lim, lim, shape)
    return out


# -- building blocks --------------------------------------------------------------------

def _masked_pool(e, mask, ops):
    """[masked mean, masked max] over the task axis, broadcast back to every task."""
    m = mask[..., None]
    n = ops.sum(m, -2, True)
    mean = ops.sum(e * m, -2, True) / (n + (n == 0) * 1.0)
    mx = ops.amax(e * m - (1.0 - m) * 1e9, axis=-2, keepdims=True)
    mx = mx * (n > 0)
    return ops.cat([ops.expand_as(mean, e), ops.expand_as(mx, e)], axis=-1)


def _layer_norm(x, g, b, ops, eps=1e-5):
    mu = ops.mean(x, -1, True)
    var = ops.mean((x - mu) * (x - mu), -1, True)
    return (x - mu) / ops.sqrt(var + eps) * g + b


def set_attention_block(p, k, x, mask, ops):
    """Set attention block: LN(X + MHA(X, X)), then LN(H + FF(H)); padded keys masked out."""
    H = x.shape[-1]
    dh = H // N_HEADS
    lead = tuple(x.shape[:-1])

    def heads(t):
        return ops.swap(ops.reshape(t, lead + (N_HEADS, dh)), -2, -3)   # (..., heads, T, dh)

    q, kk, v = heads(x @ p[f"sab{k}_q"]), heads(x @ p[f"sab{k}_k"]), heads(x @ p[f"sab{k}_v"])
    logits = (q @ ops.swap(kk, -1, -2)) / math.sqrt(dh)                  # (..., heads, T, T)
    logits = logits - (1.0 - mask[..., None, None, :]) * 1e9
    logits = logits - ops.amax(logits, axis=-1, keepdims=True)
    w = ops.exp(logits)
    w = w / ops.sum(w, -1, True)
    att = ops.reshape(ops.swap(w @ v, -2, -3), lead + (H,)) @ p[f"sab{k}_o"]
    h = _layer_norm(x + att, p[f"sab{k}_ln1g"], p[f"sab{k}_ln1b"], ops)
    ff = ops.relu(h @ p[f"sab{k}_f1"] + p[f"sab{k}_f1b"]) @ p[f"sab{k}_f2"] + p[f"sab{k}_f2b"]
    return _layer_norm(h + ff, p[f"sab{k}_ln2g"], p[f"sab{k}_ln2b"], ops)


def _lstm_cell(p, inp, memory, ops):
    h, c = memory
    H = h.shape[-1]
    g = inp @ p["lstm_wi"] + h @ p["lstm_wh"] + p["lstm_b"]
    i, f = ops.sigmoid(g[..., :H]), ops.sigmoid(g[..., H:2 * H])
    gg, o = ops.tanh(g[..., 2 * H:3 * H]), ops.sigmoid(g[..., 3 * H:])
    c = f * c + i * gg
    h = o * ops.tanh(c)
    return h, c


def _head(p, h, e, ops):
    z = ops.relu(ops.cat([h, e], axis=-1) @ p["head_w1"] + p["head_b1"])
    return (z @ p["head_w2"] + p["head_b2"])[..., 0]


#: scale of the learned correction added to the reference bid
RESIDUAL_SCALE = 0.5


#: settling iteration of a checkpoint that does not store one (the first ones used 10)
LEGACY_ANNEAL = 10
#: the reference bid scale: the reference bids K_REF - Delta D / S (features 17-21 use it too)
K_REF = 3.0
#: where the reference bid leaves its linear form K_REF - Delta D / S: beyond, it decays as
#: exp(-(Delta D / S - REF_KNEE)), so it stays positive and keeps ranking robots by cost.
#: Why: S is the task spread, so tasks lying close together far from the robots make
#: Delta D / S exceed K_REF, and a bid that went negative was never placed: such a world
#: was never allocated. On the thesis' worlds Delta D / S stays below 2 (at most 1.87 on
#: every training and validation set), where nothing changes.
REF_KNEE = K_REF - 1.0


def reference_bid(d, ops=NP):
    """The reference bid for Delta D / S = ``d``: K_REF - d up to REF_KNEE, then the
    positive, decreasing tail (continuous at the knee, where both are 1)."""
    return ops.where(d <= REF_KNEE, K_REF - d, ops.exp(-ops.relu(d - REF_KNEE)))


def is_late(x, anneal: int):
    """1(auction iteration >= anneal), read from feature 16 (= min(t, 20) / 20); never for an
    ``anneal`` above 20."""
    # feature 16 stops counting at 20: a settling iteration beyond it means never settling
    return x[..., 16] >= (int(anneal) / 20.0 - 1e-9 if int(anneal) <= 20 else 2.0)


def reference(x, ops=NP, anneal: int = LEGACY_ANNEAL):
    """``swarm.algorithms.learned_features.reference_bids`` in shared math (no gradient flows through it)."""
    late = is_late(x, anneal)
    ref = reference_bid(x[..., 1], ops)
    capped = ops.minimum(ref, x[..., 17])
    return ops.where(late, ops.where(x[..., 20] > 0, capped, ref * 0.0 - 1.0),
                     ops.where(x[..., 19] > 0, ref, ref * 0.0 - 1.0))


#: the first team-context column of the observation (``learned_features.LOCAL_FEATURES``)
TEAM_COLUMN = 22
#: temperature of the choice policy: scores are (g_theta - Delta D / S) / tau
CHOICE_TAU = 0.05
#: output layers: "bid" (residual bid vector, Gaussian exploration) or "choice" (which task to
#: add, categorical exploration; the bid itself is the reference's)
POLICIES = ("bid", "choice")
#: what a team-context choice policy does in the first auction iteration, before any
#: teammate's start has arrived: "wait" (take nothing) or "reference" (take the reference's
#: greedy pick, feature 19, which needs no team context and saves that iteration)
OPENINGS = ("wait", "reference")


def fills_late(config: dict) -> bool:
    """Whether a checkpoint was trained to fill its bundle in one iteration once settled
    (``swarm.algorithms.learned.fill_settled``); the first checkpoints add one task per iteration."""
    return bool(config.get("fill", False))


def head_settings(config: dict) -> dict:
    """The output-layer settings a checkpoint was trained with, as ``forward`` keywords
    (a setting a checkpoint does not store has the value the first checkpoints used)."""
    opening = str(config.get("opening", "wait"))
    if opening not in OPENINGS:
        raise ValueError(f"unknown opening {opening!r}; expected one of {OPENINGS}")
    return {"anneal": int(config.get("anneal", LEGACY_ANNEAL)), "policy": str(config.get("policy", "bid")),
            "tau": float(config.get("tau", CHOICE_TAU)), "opening": opening}


def choice_scores(arch: str, p, x, mask, memory, ops=NP, tau: float = CHOICE_TAU, opening: str = "wait"):
    """The choice policy: scores (..., N_t), the live tasks (..., N_t) bool, next memory.

    Live tasks are those the reference bid K_REF - Delta D / S would win (feature 18) and
    that are not in the bundle (in the first iteration, for a network that reads the team
    context, what its ``opening`` allows: ``live_tasks``); score = (g_theta(o) - Delta D / S) / tau: the network
    corrects the insertion cost (in units of S) by which the robot ranks its candidates, so
    with its zero-initialised head the top score is the reference's greedy choice.
    """
    out, memory = _network(arch, p, x, mask, memory, ops)
    live = live_tasks(x, n_inputs(p) > TEAM_COLUMN, opening) & (mask > 0)
    return (out - x[..., 1]) / tau, live, memory


def live_tasks(x, team_aware: bool, opening: str = "wait", wins=None):
    """(..., N_t) bool: the tasks a choice policy may add: those the reference bid would win
    (feature 18; or where ``wins``, for another bid) that are not in the bundle. A bidder
    that reads the team context first hears its teammates, whose starts arrive with the
    first auction iteration's messages: in that iteration it takes nothing (``opening``
    "wait") or only the reference's greedy pick (feature 19; "reference")."""
    live = ((x[..., 18] > 0) if wins is None else wins) & (x[..., 7] == 0)
    if not team_aware:
        return live
    heard = x[..., 16] > 0
    return live & (heard | (x[..., 19] > 0)) if opening == "reference" else live & heard


def bids_for_choice(x, chosen, anneal: int, ops=NP):
    """Bids when ``chosen`` (..., N_t) bool marks at most one task per robot: before
    ``anneal`` the reference bid K_REF - Delta D / S on it and -1 elsewhere (so one task joins
    the bundle per iteration, as with the reference); from ``anneal`` on the reference's
    DMG-capped bid."""
    early = ops.where(chosen, reference_bid(x[..., 1], ops), x[..., 1] * 0.0 - 1.0)
    return ops.where(is_late(x, anneal), reference(x, ops, anneal), early)


def top_choice(scores, live, ops=NP):
    """(..., N_t) bool: the live task with the highest score (the lowest index among ties)."""
    masked = ops.where(live, scores, scores * 0.0 - 1e30)
    top = live & (masked >= ops.amax(masked, -1, True))
    return top & (ops.cumsum(top * 1.0, -1) <= 1.0)


def forward(arch: str, p, x, mask, memory, ops=NP, anneal: int = LEGACY_ANNEAL, policy: str = "bid",
            tau: float = CHOICE_TAU, opening: str = "wait"):
    """Bids (..., N_t) and the next memory, for one auction iteration.

    Every architecture is a residual bidder: bid = reference(o) + RESIDUAL_SCALE * g_theta(o),
    where reference(o) is the hand-built sequential greedy-insertion bid (a fixed function of
    the observation) and g_theta the network; from iteration ``anneal`` on the bid is the
    reference's DMG-capped bid (see below). The network's last layer starts at zero, so
    training starts from the reference bidder and PPO learns the corrections. ``anneal`` is
    part of a checkpoint (its config), because the network was trained under it.

    ``policy="choice"``: the network scores the tasks instead (``choice_scores``) and the
    robot adds its top-scored live task at the reference's bid (``bids_for_choice``).
    """
    if policy == "choice":
        scores, live, memory = choice_scores(arch, p, x, mask, memory, ops, tau, opening)
        return bids_for_choice(x, top_choice(scores, live, ops), anneal, ops), memory
    out, memory = _network(arch, p, x, mask, memory, ops)
    ref = reference(x, ops, anneal)
    # the output layer's settling rule: from iteration ``anneal`` on, the bid is the
    # reference's DMG-capped bid (col 20, capped at the bundle's last bid, col 17): a
    # stationary bid function whose bids are non-increasing along a bundle, so the auction
    # settles; the learned correction shapes the first iterations, where most of the
    # allocation is decided (a time-varying recurrent correction kept bidding wars going)
    late = is_late(x, anneal)
    return ops.where(late, ref, ref + RESIDUAL_SCALE * out), memory


def n_inputs(p) -> int:
    """How many leading observation columns a network reads (a checkpoint trained on the
    thesis' local features reads fewer than ``phi`` now computes)."""
    return int((p["nam_w1"] if "nam_w1" in p else p["enc_w"]).shape[0])


def _network(arch: str, p, x, mask, memory, ops=NP):
    F = n_inputs(p)
    if x.shape[-1] != F:
        x = x[..., :F]
    if arch == "nam":
        # g_f(x_f) for every feature f at once: (..., T, F, h)
        h1 = ops.relu(x[..., None] * p["nam_w1"] + p["nam_b1"])
        h2 = ops.relu(ops.einsum("...fi,fij->...fj", h1, p["nam_w2"]) + p["nam_b2"])
        contrib = ops.sum(h2 * p["nam_w3"], -1)                              # (..., T, F)
        return ops.sum(contrib, -1) + p["nam_b"][0], ()
    e = ops.relu(x @ p["enc_w"] + p["enc_b"])
    if arch == "st":
        s = set_attention_block(p, 1, set_attention_block(p, 0, e, mask, ops), mask, ops)
        return _head(p, s, e, ops), ()
    if arch == "hybrid":
        e = set_attention_block(p, 0, e, mask, ops)
    inp = ops.cat([e, _masked_pool(e, mask, ops)], axis=-1)
    h, c = _lstm_cell(p, inp, memory, ops)
    return _head(p, h, e, ops), (h, c)


def nam_contributions(p, x):
    """NumPy only: (..., T, F) per-feature contributions g_f(x_f) of a NAM (interpretability)."""
    x = x[..., :n_inputs(p)]
    h1 = np.maximum(x[..., None] * p["nam_w1"] + p["nam_b1"], 0.0)
    h2 = np.maximum(np.einsum("...fi,fij->...fj", h1, p["nam_w2"]) + p["nam_b2"], 0.0)
    return (h2 * p["nam_w3"]).sum(axis=-1)


# -- shipped checkpoints (NumPy .npz, no torch needed) ------------------------------------

def save_npz(path, arch: str, params: dict, config: dict) -> None:
    import json
    arrays = {f"p.{k}": np.asarray(v, dtype=np.float32) for k, v in params.items()}
    np.savez_compressed(path, config=np.array(json.dumps(dict(config, arch=arch))), **arrays)


def load_npz(path) -> tuple[str, dict[str, np.ndarray], dict]:
    """(arch, params as float64 arrays, config) of a shipped checkpoint."""
    import json
    with np.load(path, allow_pickle=False) as f:
        config = json.loads(str(f["config"]))
        params = {k[2:]: f[k].astype(np.float64) for k in f.files if k.startswith("p.")}
    return config["arch"], params, config
