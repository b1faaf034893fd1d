"""Bytes per bid message: CBBA against the learned bidders (which add the team context).

A learned bidder's message carries CBBA's fields (y, z, s) plus the sender's start and path
(``swarm.algorithms.learned``, "Information model"). This prints the size of one encoded bid
frame (``swarm.wire``, what travels on Zenoh) for each, on worlds of the validation sizes
with the most tasks the generator draws (4 per robot).

    .venv/bin/python bench/learned_messages.py
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from swarm import wire  # noqa: E402
from swarm.algorithms import get  # noqa: E402
from swarm.algorithms.protocol import RobotMachine  # noqa: E402
from swarm.views import robot_view  # noqa: E402
from swarm.world import World  # noqa: E402


def frame_bytes(algorithm: str, world: World) -> int:
    machine = RobotMachine(get(algorithm), robot_view(world, 0))
    machine.select()
    return len(wire.encode_bids(machine.outgoing("run"), 0))


def main() -> int:
    rng = np.random.default_rng(0)
    print("| robots | tasks | CBBA bytes | learned bytes | added | added % |\n|---|---|---|---|---|---|")
    for n in (5, 10, 15, 20):
        t = 4 * n
        w = World(rng.uniform(0, 50, (n, 2)), rng.uniform(0, 50, (t, 2)), variant="mt", max_tasks=4)
        cbba, learned = frame_bytes("cbba", w), frame_bytes("learned-nam", w)
        print(f"| {n} | {t} | {cbba} | {learned} | {learned - cbba} | {100 * (learned - cbba) / cbba:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
