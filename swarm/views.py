"""What each robot may know of a world: the bridge from ``World`` to the protocol's views.

The engine and the emulator's orchestrator both build views here, so a robot process
starts from exactly the state the in-process engine starts from.
"""

from __future__ import annotations

import numpy as np

from .algorithms.protocol import TeamView, View
from .world import World


def params_for(world: World, overrides: dict | None = None) -> dict:
    """Shared parameters: K (eq. 4.1-4.2) and the comm graph's diameter bound."""
    params = {"K": world.reward_constant(), "diameter": int(world.diameter)}
    params.update(overrides or {})
    return params


def robot_view(world: World, i: int, params: dict | None = None) -> View:
    return View(robot=i, position=world.robots[i].copy(), tasks=world.tasks.copy(),
                neighbours=world.neighbours(i), n_robots=world.n_robots, variant=world.variant,
                max_tasks=world.max_tasks, params=params if params is not None else params_for(world),
                speed=float(world.speed[i]),
                capable=None if world.capable is None else world.capable[i].copy())


def team_view(world: World, params: dict | None = None) -> TeamView:
    return TeamView(ids=np.arange(world.n_robots, dtype=np.int64), positions=world.robots.copy(),
                    tasks=world.tasks.copy(), n_robots=world.n_robots, variant=world.variant,
                    max_tasks=world.max_tasks,
                    params=params if params is not None else params_for(world),
                    speeds=None if world.speeds is None else world.speeds.copy(),
                    capable=None if world.capable is None else world.capable.copy())
