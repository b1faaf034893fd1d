"""Who should own each task: a set-attention network over starts and tasks (NumPy and torch alike).

Once its teammates' starts have arrived in their bid messages, a robot knows every start
it has heard and every task. This network reads those as tokens (robots and tasks, each a
position about the task centroid in units of the task spread S, ``tokens``), runs
``layers`` set attention blocks over all of them together
(``learned_nets.set_attention_block``) and scores each (task, robot) pair by a scaled dot
product of their encodings plus a learned multiple of their distance: ``owner_logits``
(..., N_t, R). A softmax over the robots is the network's belief of which robot the
optimum gives the task to; ``swarm.learn.owners`` trains it on the MILP optima of the
training worlds (cross-entropy), and ``swarm.algorithms.learned_owners`` bids with it.

The math is written once, over ``ops`` (``learned_nets.NP`` in a robot process,
``swarm.learn.models.TORCH`` in training), as the bidders' networks are; padded robots or
tasks (training batches worlds of different sizes) carry 0 in their mask.
"""

from __future__ import annotations

import math

import numpy as np

from . import learned_nets as nets
from .learned_features import scale_of

ARCH = "owners"


def _square_symmetries() -> np.ndarray:
    turns = [np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]).round() for a in np.arange(4) * np.pi / 2]
    return np.array(turns + [t @ np.diag([1.0, -1.0]) for t in turns])


#: (8, 2, 2): the square's symmetries (quarter turns, each also mirrored). The optimum's
#: owners do not change when a world is turned or mirrored, and neither does the
#: distribution of the worlds (uniform in a square), so training may show the network any
#: of them and a robot may average its prediction over all of them.
SYMMETRIES = _square_symmetries()


def param_shapes(hidden: int, layers: int) -> dict[str, tuple]:
    """name -> shape of every parameter."""
    H = hidden
    shapes = {"robot_w": (2, H), "robot_b": (H,), "task_w": (2, H), "task_b": (H,),
              "query_w": (H, H), "query_b": (H,), "key_w": (H, H), "key_b": (H,), "distance": (1,)}
    for k in range(layers):
        shapes.update(nets.set_attention_shapes(k, H))
    return shapes


def init_params(hidden: int, layers: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Glorot-uniform matrices, zero biases, unit LayerNorm gains; the distance weight starts
    at -5, so the untrained network already leans to the nearest robot."""
    out = {}
    for name, shape in param_shapes(hidden, layers).items():
        if name == "distance":
            out[name] = np.full(shape, -5.0)
        elif name.endswith(("ln1g", "ln2g")):
            out[name] = np.ones(shape)
        elif len(shape) == 1:
            out[name] = np.zeros(shape)
        else:
            lim = math.sqrt(6.0 / (shape[0] + shape[1]))
            out[name] = rng.uniform(-lim, lim, shape)
    return out


def n_layers(p) -> int:
    return sum(1 for name in p if name.endswith("_ln2g"))


def tokens(starts, tasks) -> tuple[np.ndarray, np.ndarray]:
    """Starts (R, 2) and tasks (N_t, 2) about the task centroid, in units of the task spread S
    (``scale_of``): what every robot computes alike from the positions it knows."""
    tasks = np.asarray(tasks, float)
    centre = tasks.mean(axis=0)
    scale = scale_of(np.linalg.norm(tasks[:, None, :] - tasks[None, :, :], axis=-1))
    return (np.asarray(starts, float) - centre) / scale, (tasks - centre) / scale


def owner_logits(p, starts, tasks, robot_mask, task_mask, ops=nets.NP):
    """(..., N_t, R): the score that robot r owns task j; padded robots score -1e9."""
    H = p["robot_w"].shape[1]
    x = ops.cat([starts @ p["robot_w"] + p["robot_b"], tasks @ p["task_w"] + p["task_b"]], axis=-2)
    mask = ops.cat([robot_mask, task_mask], axis=-1)
    for k in range(n_layers(p)):
        x = nets.set_attention_block(p, k, x, mask, ops)
    R = starts.shape[-2]
    query = x[..., R:, :] @ p["query_w"] + p["query_b"]
    key = x[..., :R, :] @ p["key_w"] + p["key_b"]
    diff = tasks[..., :, None, :] - starts[..., None, :, :]
    distance = ops.sqrt(ops.sum(diff * diff, -1) + 1e-12)
    logits = (query @ ops.swap(key, -1, -2)) / math.sqrt(H) + p["distance"][0] * distance
    return logits - (1.0 - robot_mask[..., None, :]) * 1e9


def log_owner(p, starts, tasks, robot_mask, task_mask, ops=nets.NP):
    """(..., N_t, R): log p(the optimum gives task j to robot r), a softmax over the robots."""
    z = owner_logits(p, starts, tasks, robot_mask, task_mask, ops)
    z = z - ops.amax(z, axis=-1, keepdims=True)
    return z - ops.log(ops.sum(ops.exp(z), -1, True))


def log_owner_symmetric(p, starts, tasks) -> np.ndarray:
    """NumPy, one world: (N_t, R) ``log_owner`` averaged over the world's 8 ``SYMMETRIES``
    (one batched forward pass), so the prediction does not depend on the world's orientation."""
    s, t = starts @ SYMMETRIES.transpose(0, 2, 1), tasks @ SYMMETRIES.transpose(0, 2, 1)
    lp = log_owner(p, s, t, np.ones(s.shape[:2]), np.ones(t.shape[:2]))
    return lp.mean(axis=0)
