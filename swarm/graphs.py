"""Communication graphs G_c (thesis 3.2): undirected, connected, no self-loops.

Every builder returns an (N_r, N_r) symmetric 0/1 ``numpy.int8`` array with a zero
diagonal. Builders are deterministic given their arguments; random ones take a
``numpy.random.Generator`` so that a sweep seeds every world's graph.
"""

from __future__ import annotations

from collections import deque

import numpy as np

GRAPH_KINDS = ("complete", "disk", "ring", "line", "random")


def _finish(adj: np.ndarray) -> np.ndarray:
    adj = np.asarray(adj, dtype=bool)
    adj = adj | adj.T
    np.fill_diagonal(adj, False)
    return adj.astype(np.int8)


def complete(n: int) -> np.ndarray:
    """Everybody hears everybody (the thesis' experiments)."""
    return _finish(np.ones((n, n), dtype=bool))


def ring(n: int) -> np.ndarray:
    """Robot i hears i-1 and i+1 (mod n); diameter n // 2."""
    adj = np.zeros((n, n), dtype=bool)
    if n > 1:
        idx = np.arange(n)
        adj[idx, (idx + 1) % n] = True
    return _finish(adj)


def line(n: int) -> np.ndarray:
    """Robot i hears i-1 and i+1; the worst case for propagation (diameter n - 1)."""
    adj = np.zeros((n, n), dtype=bool)
    idx = np.arange(n - 1)
    adj[idx, idx + 1] = True
    return _finish(adj)


def disk(positions: np.ndarray, comm_range: float) -> np.ndarray:
    """Robots closer than ``comm_range`` hear each other (unit-disk model)."""
    positions = np.asarray(positions, dtype=float)
    d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    return _finish(d < comm_range)


def min_connected_range(positions: np.ndarray) -> float:
    """Smallest disk range that keeps the robots connected (longest edge of the MST)."""
    positions = np.asarray(positions, dtype=float)
    n = len(positions)
    if n <= 1:
        return 0.0
    d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    in_tree = np.zeros(n, dtype=bool)
    in_tree[0] = True
    best = d[0].copy()
    longest = 0.0
    for _ in range(n - 1):
        cand = np.where(in_tree, np.inf, best)
        k = int(np.argmin(cand))
        longest = max(longest, float(cand[k]))
        in_tree[k] = True
        best = np.minimum(best, d[k])
    return longest


def random_connected(n: int, p: float, rng: np.random.Generator) -> np.ndarray:
    """A random spanning tree (so it is connected) plus each other edge with probability p."""
    adj = np.zeros((n, n), dtype=bool)
    order = rng.permutation(n)
    for k in range(1, n):
        parent = order[rng.integers(0, k)]
        adj[order[k], parent] = True
    extra = np.triu(rng.random((n, n)) < p, 1)
    return _finish(adj | extra)


def build(kind: str, n: int, *, positions: np.ndarray | None = None,
          comm_range: float | None = None, p: float = 0.2,
          rng: np.random.Generator | None = None) -> np.ndarray:
    """Build a graph by name; the scenario files' ``[network] graph`` uses these names."""
    if kind == "complete":
        return complete(n)
    if kind == "ring":
        return ring(n)
    if kind == "line":
        return line(n)
    if kind == "disk":
        if positions is None:
            raise ValueError("graph 'disk' needs robot positions")
        if comm_range is None:
            comm_range = 1.0001 * min_connected_range(positions) + 1e-9
        return disk(positions, comm_range)
    if kind == "random":
        return random_connected(n, p, rng if rng is not None else np.random.default_rng(0))
    raise ValueError(f"unknown graph kind {kind!r}; expected one of {', '.join(GRAPH_KINDS)}")


def neighbours(adj: np.ndarray, i: int) -> tuple[int, ...]:
    return tuple(int(k) for k in np.flatnonzero(adj[i]))


def hop_distances(adj: np.ndarray, source: int) -> np.ndarray:
    """Breadth-first hop counts from ``source``; -1 where unreachable."""
    n = len(adj)
    dist = np.full(n, -1, dtype=int)
    dist[source] = 0
    queue = deque([source])
    while queue:
        v = queue.popleft()
        for u in np.flatnonzero(adj[v]):
            if dist[u] < 0:
                dist[u] = dist[v] + 1
                queue.append(int(u))
    return dist


def is_connected(adj: np.ndarray) -> bool:
    n = len(adj)
    return n <= 1 or bool((hop_distances(adj, 0) >= 0).all())


def diameter(adj: np.ndarray) -> int:
    """Longest shortest path in hops; raises on a disconnected graph."""
    n = len(adj)
    if n <= 1:
        return 0
    if np.all(adj[~np.eye(n, dtype=bool)]):
        return 1
    worst = 0
    for s in range(n):
        dist = hop_distances(adj, s)
        if (dist < 0).any():
            raise ValueError("diameter of a disconnected graph is undefined")
        worst = max(worst, int(dist.max()))
    return worst
