"""Figures of one world and its allocation, with matplotlib only.

Why apart from ``swarm.report``: every emulator run draws its ``allocation.png``, and
should not import the report's statistics (SciPy) to do it.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def legend_above(ax, n_entries: int) -> None:
    """The legend in one row above the axes: inside them it covers a box whatever the data
    (box plots of every algorithm side by side)."""
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=max(1, n_entries), fontsize=8,
              frameon=False, handletextpad=0.3, columnspacing=1.2)


def save(fig, out: Path, stem: str, formats=("png", "svg")) -> list[Path]:
    paths = []
    for ext in formats:
        p = out / f"{stem}.{ext}"
        fig.savefig(p, dpi=150 if ext == "png" else None, bbox_inches="tight")
        paths.append(p)
    plt.close(fig)
    return paths


def route_figure(world, paths, title: str, out: Path, stem: str, *, lost=(),
                 formats=("png", "svg")) -> list[Path]:
    """Robots, tasks and each robot's route; ``lost`` robots (crashed) crossed out.
    Names are written only where they stay legible (60 points or fewer)."""
    fig, ax = plt.subplots(figsize=(6, 6))
    R, T = world.robots, world.tasks
    legs = [(R[i] if n == 0 else T[p[n - 1]], T[j]) for i, p in enumerate(paths) for n, j in enumerate(p)]
    small = world.n_robots + world.n_tasks <= 60
    if small:       # arrows that stop short of the markers, as in the thesis' figures
        for a, b in legs:
            ax.annotate("", xy=b, xytext=a, arrowprops={"arrowstyle": "-|>", "color": "#555555", "lw": 1.0,
                                                        "shrinkA": 4, "shrinkB": 5})
    elif legs:      # one artist for hundreds of legs (an annotation each takes seconds)
        a, b = np.array([l[0] for l in legs]), np.array([l[1] for l in legs])
        d = b - a           # stop short of the task's marker, so the head shows
        length = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        gap = 0.02 * float(np.ptp(np.vstack([R, T]), axis=0).max() or 1.0)
        b = a + d * np.clip(1.0 - gap / length, 0.0, 1.0)
        ax.quiver(a[:, 0], a[:, 1], b[:, 0] - a[:, 0], b[:, 1] - a[:, 1], angles="xy", scale_units="xy",
                  scale=1, width=0.0025, headwidth=4, color="#555555", zorder=2)
    ax.scatter(R[:, 0], R[:, 1], marker="^", s=70, color="#1f77b4", zorder=3, label="robots")
    ax.scatter(T[:, 0], T[:, 1], marker="o", s=55, color="#d62728", zorder=3, label="tasks")
    lost = sorted(lost)
    if lost:
        ax.scatter(R[lost, 0], R[lost, 1], marker="x", s=120, color="black", zorder=4, label="lost robots")
    if small:
        for i, (x, y) in enumerate(R):
            ax.annotate(f"$r_{{{i}}}$", (x, y), xytext=(4, 4), textcoords="offset points", fontsize=8,
                        color="#1f77b4")
        for j, (x, y) in enumerate(T):
            ax.annotate(f"$t_{{{j}}}$", (x, y), xytext=(4, -9), textcoords="offset points", fontsize=8,
                        color="#d62728")
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.grid(alpha=0.2)
    return save(fig, out, stem, formats)
