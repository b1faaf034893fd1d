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
    "learned-owners": "swarm.algorithms.learned_owners:LearnedOwners",
}


def register(name: str, target: str) -> None:
    _REGISTRY[name] = target


def names() -> list[str]:
    return list(_REGISTRY)


class VariantError(ValueError):
    """An algorithm asked to solve a world variant (ST or MT) that it does not solve."""


def get(name: str, variant: str | None = None, heterogeneous: bool = False) -> Algorithm:
    """A fresh algorithm instance by name; a clear ValueError for unknown names.

    With ``variant`` ("st" or "mt", a world's ``variant``), a ``VariantError`` unless the
    algorithm solves worlds of that variant, and with ``heterogeneous`` (the world's robots
    differ in speed or capabilities) unless it handles those: every engine and front end
    checks a world against its algorithm here, with one message.
    """
    try:
        target = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; expected one of {', '.join(names())}") from None
    module, cls = target.split(":")
    alg = getattr(importlib.import_module(module), cls)()
    if variant is not None and variant not in alg.variants:
        raise VariantError(f"algorithm {name!r} solves {'/'.join(alg.variants)} worlds, not {variant!r}")
    if heterogeneous and not alg.heterogeneous:
        raise VariantError(f"algorithm {name!r} does not solve worlds whose robots differ "
                           f"(speeds, capable): {alg.heterogeneous_refusal}")
    return alg


__all__ = ["Algorithm", "Bids", "Inbox", "RobotMachine", "TeamView", "VariantError", "View", "get",
           "names", "register"]
