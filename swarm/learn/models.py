"""PyTorch actors and critic for training (thesis 5.3-5.5). Imported only by training code.

The actors hold their weights in a ``ParameterDict`` whose names and shapes are those of
``swarm.algorithms.learned_nets.param_shapes`` and run ``swarm.algorithms.learned_nets.forward`` with torch
primitives (``TORCH``): the very function the NumPy execution path runs. Each actor adds a
state-independent log standard deviation for PPO's Gaussian over bids (training only;
execution bids the mean).

The critic (CTDE) sees a *global* observation that no robot has at execution time: pooled
features of every robot, the team's coverage, agreement with the MILP assignment and
current percent optimality (``swarm.learn.ppo.global_obs``).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ..algorithms import learned_nets as nets
from ..algorithms.learned_features import N_FEATURES, REF_ANNEAL


class TorchOps:
    relu = staticmethod(torch.relu)
    tanh = staticmethod(torch.tanh)
    exp = staticmethod(torch.exp)
    log = staticmethod(torch.log)
    sqrt = staticmethod(torch.sqrt)
    sigmoid = staticmethod(torch.sigmoid)
    einsum = staticmethod(torch.einsum)

    @staticmethod
    def cat(xs, axis=-1):
        return torch.cat(xs, dim=axis)

    @staticmethod
    def amax(x, axis, keepdims=False):
        return torch.amax(x, dim=axis, keepdim=keepdims)

    @staticmethod
    def sum(x, axis, keepdims=False):
        return torch.sum(x, dim=axis, keepdim=keepdims)

    @staticmethod
    def mean(x, axis, keepdims=False):
        return torch.mean(x, dim=axis, keepdim=keepdims)

    @staticmethod
    def cumsum(x, axis):
        return torch.cumsum(x, dim=axis)

    where = staticmethod(torch.where)
    minimum = staticmethod(torch.minimum)

    @staticmethod
    def expand_as(x, like):
        return x.expand_as(like)

    @staticmethod
    def zeros(shape, like):
        return torch.zeros(shape, dtype=like.dtype)

    @staticmethod
    def reshape(x, shape):
        return x.reshape(shape)

    @staticmethod
    def swap(x, a, b):
        return x.transpose(a, b)


TORCH = TorchOps()


class Actor(nn.Module):
    """A neural bidder: o_i(t) (..., N_t, F) -> bids (..., N_t) (+ recurrent memory)."""

    def __init__(self, arch: str, hidden: int = 32, n_features: int = N_FEATURES, seed: int = 0,
                 init_log_std: float = math.log(0.2), anneal: int = REF_ANNEAL, policy: str = "bid",
                 tau: float = nets.CHOICE_TAU, fill: bool = False, opening: str = "wait"):
        super().__init__()
        self.fill = bool(fill)
        if arch not in nets.ARCHS:
            raise ValueError(f"unknown architecture {arch!r}; expected one of {nets.ARCHS}")
        self.arch, self.hidden, self.n_features = arch, hidden, n_features
        if policy not in nets.POLICIES:
            raise ValueError(f"unknown policy {policy!r}; expected one of {nets.POLICIES}")
        if opening not in nets.OPENINGS:
            raise ValueError(f"unknown opening {opening!r}; expected one of {nets.OPENINGS}")
        self.anneal, self.policy, self.tau, self.opening = int(anneal), policy, float(tau), opening
        init = nets.init_params(arch, n_features, hidden, np.random.default_rng(seed))
        self.p = nn.ParameterDict({k: nn.Parameter(torch.tensor(v, dtype=torch.float32))
                                   for k, v in init.items()})
        self.log_std = nn.Parameter(torch.tensor(float(init_log_std)))

    @property
    def recurrent(self) -> bool:
        return nets.RECURRENT[self.arch]

    def initial_memory(self, lead: tuple, dtype=torch.float32):
        if not self.recurrent:
            return ()
        z = torch.zeros(lead + (self.hidden,), dtype=dtype)
        return (z, z.clone())

    def forward(self, x, mask, memory=()):
        return nets.forward(self.arch, self.p, x, mask, memory, TORCH, **self.head())

    def scores(self, x, mask, memory=()):
        """The choice policy's (scores, live, memory) (``swarm.algorithms.learned_nets.choice_scores``)."""
        return nets.choice_scores(self.arch, self.p, x, mask, memory, TORCH, self.tau, self.opening)

    def head(self) -> dict:
        return {"anneal": self.anneal, "policy": self.policy, "tau": self.tau, "opening": self.opening}

    def numpy_params(self) -> dict[str, np.ndarray]:
        return {k: v.detach().cpu().double().numpy().copy() for k, v in self.p.items()}

    def config(self) -> dict:
        return {"arch": self.arch, "hidden": self.hidden, "n_features": self.n_features,
                **self.head(), "fill": self.fill, "format": 1}

    def save_npz(self, path) -> None:
        nets.save_npz(path, self.arch, self.numpy_params(), self.config())


class Critic(nn.Module):
    """V(global observation): an MLP used only during training (CTDE)."""

    def __init__(self, n_inputs: int, hidden: int = 64):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(n_inputs, hidden), nn.Tanh(), nn.Linear(hidden, hidden),
                                 nn.Tanh(), nn.Linear(hidden, 1))

    def forward(self, g):
        return self.net(g)[..., 0]
