"""The algorithm registry: one name per algorithm, every one behind the same protocol."""

from __future__ import annotations

import importlib

from .protocol import Algorithm, Bids, Inbox, RobotMachine, TeamView, View

#: name -> "module:Class"; modules are imported on first use (a robot loads only its own).
_REGISTRY = {
    "cbaa": "swarm.algorithms.cbaa:CBAA",
    "gcaa": "swarm.algorithms.gcaa:GCAA",
    "acalm": "swarm.algorithms.acalm:ACALM",
    "cbba": "swarm.algorithms.cbba:CBBA",
    "learned-nam": "swarm.algorithms.learned:LearnedNAM",
    "learned-lstm": "swarm.algorithms.learned:LearnedLSTM",
    "learned-st": "swarm.algorithms.learned:LearnedSetTransformer",
    "learned-hybrid": "swarm.algorithms.learned:LearnedHybrid",
    "learned-reference": "swarm.algorithms.learned:LearnedReference",
}


def register(name: str, target: str) -> None:
    _REGISTRY[name] = target


def names() -> list[str]:
    return list(_REGISTRY)


def get(name: str) -> Algorithm:
    """A fresh algorithm instance by name; a clear ValueError for unknown names."""
    try:
        target = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; expected one of {', '.join(names())}") from None
    module, cls = target.split(":")
    return getattr(importlib.import_module(module), cls)()


__all__ = ["Algorithm", "Bids", "Inbox", "RobotMachine", "TeamView", "View", "get", "names", "register"]
