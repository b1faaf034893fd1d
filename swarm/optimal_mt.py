"""The exact MT-SR-IA optimum (thesis 3.4.2 and 3.5): open paths of at most L_t tasks.

Every robot i drives an open path from its own position through at most L_t tasks (no
return), path cost eq. 3.26, every task is executed exactly once (eq. 3.24) and the team
cost eq. 3.29 is minimised; robots may stay idle.

The default method ("routes") is the set partitioning over routes of
``swarm.optimal_mt_routes`` (column generation, subset-row cuts, route enumeration; much
faster on capacity-tight worlds); this module holds the entry point, the heuristic that
gives both methods their incumbent, brute force, and the "arcs" method described here.

Formulation of the "arcs" method: a *layered* (position-indexed) MILP. Node (j, l) means "task j is the l-th
task of some path", l = 1..K with K = min(L_t, N_t). Its arcs are

* a_ij:      robot i -> (j, 1)               cost d_ij           (first task of robot i)
* b_ljk:     (j, l) -> (k, l+1), l < K        cost d_{N_r+j, k}   (next task)

with the constraints

* sum_j a_ij <= 1                                 (a robot starts at most one path)
* sum_i a_ik + sum_{l, j} b_ljk = 1               (task k is visited exactly once, eq. 3.24)
* sum_k b_ljk <= inflow(j, l)                     (a path leaves (j, l) only if it got there)

where inflow(j, 1) = sum_i a_ij and inflow(j, l) = sum_m b_{l-1,m,j}. The layered graph is
acyclic, so no subtour constraints are needed, and a path has at most K tasks by
construction, so the L_t capacity (eq. 3.23) needs no constraint either; an integer point
decomposes into disjoint robot paths. There are no big-M (MTZ) constraints.

Speed-ups, all of which keep the optimum exact:

1. Elimination cuts. The plain layered LP lets half a robot "cover" a task twice
   (r -> j -> k -> j at half flow). Two valid inequality families are separated on the
   LP (a few rounds, HiGHS through SciPy) and kept in the MILP:
   2-cycle  b[(k,l) -> (j,l+1)] <= sum_{m != j} b[(m,l-1) -> (k,l)]
   3-cycle  b[(m,p+2) -> (j,p+3)] <= sum_{q != k} b[(q,p+1) -> (m,p+2)]
                                     + sum_{q != j} b[(q,p) -> (k,p+1)]
   (see ``_Arcs.separate`` for why every integer solution satisfies them). On uniform
   20 x 60 worlds they lift the LP bound from ~5-8 % to ~0.5-3.5 % below the optimum.
2. An incumbent: a heuristic written here (regret-2 insertion, then relocate / swap with
   best reinsertion / in-place swap / tail exchange / exact in-path reordering, then
   ruin-and-recreate for a small time budget), or ``warm_start`` if better; then a
   *restricted* MILP over the ~8 N_t arcs of least LP reduced cost (plus the incumbent's)
   improves it. The restricted MILP is only a heuristic: its bound is never used.
3. Reduced-cost fixing. The final LP's duals y, projected onto their sign constraints,
   give a Lagrangian bound that holds for *every* feasible point: for any feasible x with
   x_e = 1, cost(x) >= L(y) + max(0, d_e), where d = c - A^T y is recomputed here (so the
   bound does not trust the solver's tolerances) and L(y) = y^T b + sum_k min(0, d_k).
   Any arc with L(y) + d_e > UB (+ a small margin) can only be used by solutions strictly
   worse than the incumbent we already hold, so it is dropped. The incumbent's own arcs
   satisfy L(y) + d_e <= UB and are always kept, so the pruned MILP stays feasible and
   its optimum is the true optimum. On 20 x 60 worlds this keeps ~4-20 % of the arcs.
4. The pruned MILP goes to HiGHS with the incumbent as a start solution (PuLP's HiGHS
   does not pass one, ``_HiGHSWarm`` does) and a relative gap of 1e-9 (not the default
   1e-4), so "optimal" means optimal, not "within 0.01 %". The solution read back must
   have the objective HiGHS proved (HiGHS 1.16 once handed back the start solution with
   "optimal"); otherwise the model is solved again without the start.

Status is reported honestly: "optimal" only when HiGHS (or CBC) proved optimality, or when
the Lagrangian bound already meets the incumbent. A time limit gives "time_limit" with the
best incumbent, the best bound and the gap (UB - LB) / UB.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import replace

import numpy as np
import pulp
import scipy.sparse as sp
from scipy.optimize import linprog

from .milp import OptimalResult, highs_outcome, pulp_solver, solver_name, solver_unit
from .optimal_mt_routes import solve_routes
from .world import World, capable_assignment

Paths = list[tuple[int, ...]]

#: relative / absolute MIP gap at which HiGHS may stop: tight enough to call it exact.
MIP_GAP_REL = 1e-9
MIP_GAP_ABS = 1e-7
#: caps of the restricted MILP (small reduced costs only) that improves the incumbent: a
#: wall-clock cap, and a node cap that keeps it short (and steadier) on a loaded machine
RESTRICTED_S = 5.0
RESTRICTED_OPTIONS: dict = {"mip_max_nodes": 200}
#: HiGHS options of the final (proving) MILP, whose incumbent is usually already optimal
FINAL_MIP_OPTIONS: dict = {}
#: the restricted MILP keeps about this many arcs per task (those of least reduced cost)
RESTRICTED_PER_TASK = 8
#: set SWARM_MT_HIGHS_LOG=1 to see HiGHS' log of every MILP (debugging)
_MSG = bool(__import__("os").environ.get("SWARM_MT_HIGHS_LOG"))


# -- brute force (tests) ------------------------------------------------------------------

def brute_force_mt(world: World, max_tasks_bf: int = 7) -> tuple[Paths, float]:
    """The exact optimum by enumeration, for tiny worlds (N_t <= ``max_tasks_bf``).

    For every robot and every task subset of size <= L_t, all orders are enumerated (the
    best open path); then the subsets are distributed over the robots by enumerating the
    partitions of the task set (a DP over subsets, robot by robot). Independent of the MILP.
    """
    R, T, L = world.n_robots, world.n_tasks, world.max_tasks
    if T > max_tasks_bf:
        raise ValueError(f"brute force is for tiny worlds (N_t <= {max_tasks_bf}), got {T}")
    full = (1 << T) - 1
    best_path: list[dict[int, tuple[float, tuple[int, ...]]]] = []
    for i in range(R):
        table = {0: (0.0, ())}
        for mask in range(1, full + 1):
            members = [j for j in range(T) if mask >> j & 1]
            if len(members) > L or not world.can[i, members].all():
                continue
            table[mask] = min((world.path_cost(i, perm), perm)
                              for perm in itertools.permutations(members))
        best_path.append(table)
    # f[mask] = best cost of covering exactly ``mask`` with robots 0..i-1, plus choices
    inf = math.inf
    f = {0: (0.0, [])}
    for i in range(R):
        g: dict[int, tuple[float, list]] = {}
        for done, (c0, chosen) in f.items():
            rest = full & ~done
            sub = rest
            while True:
                if sub in best_path[i]:
                    c = c0 + best_path[i][sub][0]
                    key = done | sub
                    if c < g.get(key, (inf,))[0]:
                        g[key] = (c, chosen + [best_path[i][sub][1]])
                if sub == 0:
                    break
                sub = (sub - 1) & rest
        f = g
    if full not in f:
        raise ValueError("infeasible: not enough robot capacity for the tasks")
    paths = [tuple(p) for p in f[full][1]]
    return paths, world.team_cost(paths)


# -- heuristic -----------------------------------------------------------------------------

class _Heuristic:
    """Regret-2 insertion + local search + ruin-and-recreate, on plain Python lists."""

    def __init__(self, world: World, rng: np.random.Generator):
        self.R, self.T, self.L = world.n_robots, world.n_tasks, world.max_tasks
        self.Dr_np = np.asarray(world.robot_task, dtype=float)
        self.Dt_np = np.asarray(world.task_task, dtype=float)
        self.Dr = self.Dr_np.tolist()
        self.Dt = self.Dt_np.tolist()
        # heterogeneous robots: a path's length is scaled by 1/speed, other robots' tasks forbidden
        self.scaled = world.is_heterogeneous
        self.w = (1.0 / world.speed).tolist()
        self.can_np = np.asarray(world.can)
        self.can = self.can_np.tolist()
        self.start = _capable_start(world) if world.capable is not None else None
        self.rng = rng
        k = min(self.T - 1, 10)
        self.near = np.argsort(self.Dt_np, axis=1)[:, 1:k + 1] if k > 0 else None

    def pcost(self, i: int, p) -> float:
        if not p:
            return 0.0
        Dt = self.Dt
        c = self.Dr[i][p[0]]
        for a, b in zip(p, p[1:]):
            c += Dt[a][b]
        if self.scaled:
            can = self.can[i]
            return c * self.w[i] if all(can[j] for j in p) else math.inf
        return c

    def total(self, paths) -> float:
        return sum(self.pcost(i, p) for i, p in enumerate(paths))

    # construction: regret-2 insertion, vectorised over the unassigned tasks
    def insert(self, paths, tasks, noise: float = 0.0) -> None:
        """Insert ``tasks`` into ``paths``: repeatedly the task whose best and second-best
        robots differ most (regret), at its cheapest position (optionally with noise)."""
        todo = np.zeros(self.T, dtype=bool)
        todo[list(tasks)] = True
        if not todo.any():
            return
        C = np.full((self.R, self.T), np.inf)
        P = np.zeros((self.R, self.T), dtype=int)

        def refresh(i):
            if len(paths[i]) >= self.L:
                C[i] = np.inf
            else:
                C[i], P[i] = self._best_insertion(i, paths[i])
                if noise:
                    C[i] *= 1.0 + noise * self.rng.random(self.T)

        for i in range(self.R):
            refresh(i)
        while todo.any():
            cols = np.flatnonzero(todo)
            sub = C[:, cols]
            if self.R > 1:
                two = np.partition(sub, 1, axis=0)[:2]
                regret = np.where(np.isfinite(two[1]), two[1] - two[0], 1e18)
            else:
                regret = -sub[0]
            k = int(np.argmax(regret))
            t = int(cols[k])
            i = int(np.argmin(C[:, t]))
            paths[i].insert(int(P[i, t]), t)
            todo[t] = False
            refresh(i)

    def best_order(self, i: int, p: list) -> list:
        """Best order of the tasks of one path (exact for up to 7 tasks, else 2-opt)."""
        n = len(p)
        if n <= 1:
            return p
        if n <= 7:
            best, best_c = p, self.pcost(i, p)
            for perm in itertools.permutations(p):
                c = self.pcost(i, perm)
                if c < best_c - 1e-12:
                    best, best_c = list(perm), c
            return list(best)
        improved = True
        best_c = self.pcost(i, p)
        while improved:
            improved = False
            for a in range(n - 1):
                for b in range(a + 1, n):
                    q = p[:a] + p[a:b + 1][::-1] + p[b + 1:]
                    c = self.pcost(i, q)
                    if c < best_c - 1e-12:
                        p, best_c, improved = q, c, True
        return p

    def _best_insertion(self, i: int, p: list) -> tuple[np.ndarray, np.ndarray]:
        """For every task: the cheapest cost increase of inserting it into path p of
        robot i, and the position that achieves it."""
        Dr, Dt = self.Dr_np, self.Dt_np
        best = np.full(self.T, np.inf)
        where = np.zeros(self.T, dtype=int)
        for pos in range(len(p) + 1):
            prev = Dr[i] if pos == 0 else Dt[p[pos - 1]]
            if pos < len(p):
                nxt = p[pos]
                base = Dr[i, nxt] if pos == 0 else Dt[p[pos - 1], nxt]
                delta = prev + Dt[:, nxt] - base
            else:
                delta = prev
            better = delta < best
            best[better] = delta[better]
            where[better] = pos
        if self.scaled:
            best = np.where(self.can_np[i], best * self.w[i], np.inf)
        return best, where

    def swap_star(self, paths, costs) -> bool:
        """Best-improvement exchange of two tasks of different paths, each inserted at its
        best position of the other path (vectorised over all pairs). True if improved."""
        eps = 1e-9
        any_move = False
        for _ in range(10 * self.T):
            slots = [(A, a) for A in range(self.R) for a in range(len(paths[A]))]
            if len(slots) < 2:
                return any_move
            n = len(slots)
            owner = np.array([A for A, _ in slots])
            task = np.array([paths[A][a] for A, a in slots])
            M = np.empty((n, self.T))
            W = np.empty((n, self.T), dtype=int)
            for s, (A, a) in enumerate(slots):
                rest = paths[A][:a] + paths[A][a + 1:]
                ins, where = self._best_insertion(A, rest)
                M[s] = self.pcost(A, rest) + ins
                W[s] = where
            cost = np.asarray(costs, dtype=float)
            # new cost of pair (s, t): M[s, task[t]] + M[t, task[s]]
            new = M[:, task] + M[:, task].T
            gain = cost[owner][:, None] + cost[owner][None, :] - new
            gain[owner[:, None] == owner[None, :]] = -np.inf
            s, t = np.unravel_index(int(np.argmax(gain)), gain.shape)
            if gain[s, t] <= eps:
                return any_move
            (A, a), (B, b) = slots[s], slots[t]
            ta, tb = paths[A][a], paths[B][b]
            ra = paths[A][:a] + paths[A][a + 1:]
            rb = paths[B][:b] + paths[B][b + 1:]
            ra.insert(int(W[s, tb]), tb)
            rb.insert(int(W[t, ta]), ta)
            paths[A], paths[B] = self.best_order(A, ra), self.best_order(B, rb)
            costs[A], costs[B] = self.pcost(A, paths[A]), self.pcost(B, paths[B])
            any_move = True
        return any_move

    def local_search(self, paths) -> None:
        eps = 1e-9
        L = self.L
        costs = [self.pcost(i, p) for i, p in enumerate(paths)]
        for i in range(self.R):
            paths[i] = self.best_order(i, paths[i])
            costs[i] = self.pcost(i, paths[i])
        improved = True
        while improved:
            improved = False
            # relocate one task to any position of any other path
            for A in range(self.R):
                a = 0
                while a < len(paths[A]):
                    t = paths[A][a]
                    rest = paths[A][:a] + paths[A][a + 1:]
                    gain = costs[A] - self.pcost(A, rest)
                    best = (eps, -1, -1)
                    for B in range(self.R):
                        if B == A or len(paths[B]) >= L or not self.can[B][t]:
                            continue
                        q = paths[B]
                        for b in range(len(q) + 1):
                            prev_c = self.Dr[B][t] if b == 0 else self.Dt[q[b - 1]][t]
                            if b < len(q):
                                base = self.Dr[B][q[b]] if b == 0 else self.Dt[q[b - 1]][q[b]]
                                add = prev_c + self.Dt[t][q[b]] - base
                            else:
                                add = prev_c
                            if self.scaled:
                                add *= self.w[B]
                            if gain - add > best[0]:
                                best = (gain - add, B, b)
                    if best[1] >= 0:
                        _, B, b = best
                        paths[A] = self.best_order(A, rest)
                        paths[B] = self.best_order(B, paths[B][:b] + [t] + paths[B][b:])
                        costs[A], costs[B] = self.pcost(A, paths[A]), self.pcost(B, paths[B])
                        improved = True
                    else:
                        a += 1
            # swap two tasks between paths, each reinserted at its best position
            if self.swap_star(paths, costs):
                improved = True
            # swap two tasks between paths in place; exchange path tails (2-opt*)
            for A in range(self.R):
                for B in range(A + 1, self.R):
                    pa, pb = paths[A], paths[B]
                    if not pa and not pb:
                        continue
                    cur = costs[A] + costs[B]
                    best = (cur - eps, None, None)
                    for a in range(len(pa)):
                        for b in range(len(pb)):
                            qa = pa[:a] + [pb[b]] + pa[a + 1:]
                            qb = pb[:b] + [pa[a]] + pb[b + 1:]
                            c = self.pcost(A, qa) + self.pcost(B, qb)
                            if c < best[0]:
                                best = (c, qa, qb)
                    for a in range(len(pa) + 1):
                        for b in range(len(pb) + 1):
                            qa = pa[:a] + pb[b:]
                            qb = pb[:b] + pa[a:]
                            if len(qa) > L or len(qb) > L:
                                continue
                            c = self.pcost(A, qa) + self.pcost(B, qb)
                            if c < best[0]:
                                best = (c, qa, qb)
                    if best[1] is not None:
                        paths[A] = self.best_order(A, best[1])
                        paths[B] = self.best_order(B, best[2])
                        costs[A], costs[B] = self.pcost(A, paths[A]), self.pcost(B, paths[B])
                        improved = True

    def ruin_recreate(self, paths) -> list:
        """Remove a cluster of nearby tasks and a few random ones, reinsert with noise."""
        new = [list(p) for p in paths]
        seed = int(self.rng.integers(self.T))
        k = int(self.rng.integers(2, max(3, min(self.T, 8)) + 1))
        removed = {seed}
        if self.near is not None:
            removed.update(int(j) for j in self.near[seed][:k - 1])
        if self.T > 2 and self.rng.random() < 0.5:
            removed.add(int(self.rng.integers(self.T)))
        for i in range(self.R):
            new[i] = [j for j in new[i] if j not in removed]
        self.insert(new, removed, noise=0.3)
        self.local_search(new)
        return new

    def run(self, budget_s: float, start_paths=None) -> tuple[Paths, float]:
        t0 = time.perf_counter()
        paths = [[] for _ in range(self.R)]
        if start_paths is not None:
            paths = [list(p) for p in start_paths]
        else:
            self.insert(paths, range(self.T))
            if self.start is not None and not math.isfinite(self.total(paths)):
                paths = [list(p) for p in self.start]   # greedy insertion left a task stranded
        self.local_search(paths)
        best, best_c = paths, self.total(paths)
        cur, cur_c = best, best_c
        while time.perf_counter() - t0 < budget_s and self.T > 1:
            cand = self.ruin_recreate(cur)
            c = self.total(cand)
            if c <= cur_c + 1e-9 or self.rng.random() < 0.05:
                cur, cur_c = cand, c
            if c < best_c - 1e-9:
                best, best_c = cand, c
            elif self.rng.random() < 0.1:
                cur, cur_c = best, best_c
        return [tuple(p) for p in best], best_c


def _capable_start(world: World) -> Paths:
    """A feasible allocation under ``capable`` (a matching of tasks to robot slots)."""
    owner = capable_assignment(np.asarray(world.can), world.max_tasks)
    return [tuple(int(j) for j in np.flatnonzero(owner == i)) for i in range(world.n_robots)]


def heuristic_mt(world: World, *, time_budget: float = 0.5, seed=0, start_paths=None) -> tuple[Paths, float]:
    """A good feasible MT-SR-IA allocation (an upper bound), in about ``time_budget`` s."""
    h = _Heuristic(world, np.random.default_rng(seed))
    paths, _ = h.run(time_budget, start_paths)
    return paths, world.team_cost(paths)


# -- the layered model --------------------------------------------------------------------

class _Arcs:
    """Columns of the layered model: kind 0 = robot->task (layer 1), 1 = task->task."""

    def __init__(self, world: World):
        R, T = world.n_robots, world.n_tasks
        K = min(world.max_tasks, T)
        self.R, self.T, self.K = R, T, K
        ii, jj = np.meshgrid(np.arange(R), np.arange(T), indexing="ij")
        src = [ii.ravel()]
        dst = [jj.ravel()]
        lay = [np.zeros(R * T, dtype=int)]        # layer of the *destination* node, 0-based
        kind = [np.zeros(R * T, dtype=int)]
        cost = [np.asarray(world.robot_task, dtype=float).ravel()]
        if K > 1:
            jj2, kk2 = np.meshgrid(np.arange(T), np.arange(T), indexing="ij")
            off = jj2 != kk2
            j1, k1 = jj2[off], kk2[off]
            ctt = np.asarray(world.task_task, dtype=float)[j1, k1]
            for l in range(1, K):
                src.append(j1)
                dst.append(k1)
                lay.append(np.full(len(j1), l))
                kind.append(np.ones(len(j1), dtype=int))
                cost.append(ctt)
        self.src = np.concatenate(src)
        self.dst = np.concatenate(dst)
        self.lay = np.concatenate(lay)
        self.kind = np.concatenate(kind)
        self.cost = np.concatenate(cost)
        self.cuts2: list[tuple[int, int, int]] = []
        self.cuts3: list[tuple[int, int, int, int]] = []

    def __len__(self):
        return len(self.cost)

    def copy(self) -> "_Arcs":
        new = object.__new__(_Arcs)
        new.__dict__.update(self.__dict__)
        new.cuts2, new.cuts3 = list(self.cuts2), list(self.cuts3)
        return new

    def subset(self, keep: np.ndarray) -> None:
        for name in ("src", "dst", "lay", "kind", "cost"):
            setattr(self, name, getattr(self, name)[keep])

    def index(self) -> np.ndarray:
        """idx[l, j, k] = the column of task arc (j, l-1) -> (k, l), or -1."""
        idx = np.full((self.K, self.T, self.T), -1, dtype=np.int64)
        m = self.kind == 1
        idx[self.lay[m], self.src[m], self.dst[m]] = np.flatnonzero(m)
        return idx

    def matrices(self):
        """(A_ub, b_ub, A_eq, b_eq) of the layered model (and its cuts) over the columns."""
        R, T, K = self.R, self.T, self.K
        n = len(self)
        cols = np.arange(n)
        # robot rows: a_ij
        rob = self.kind == 0
        A_r = sp.csr_matrix((np.ones(rob.sum()), (self.src[rob], cols[rob])), shape=(R, n))
        # task rows: every column enters its destination task
        A_t = sp.csr_matrix((np.ones(n), (self.dst, cols)), shape=(T, n))
        # flow rows for nodes (j, l), l = 0..K-2 (0-based): out - in <= 0
        rows, vals, cc = [], [], []
        out = self.kind == 1            # leaves node (src, lay - 1)
        rows.append((self.lay[out] - 1) * T + self.src[out])
        vals.append(np.ones(out.sum()))
        cc.append(cols[out])
        inn = self.lay < K - 1          # enters node (dst, lay)
        rows.append(self.lay[inn] * T + self.dst[inn])
        vals.append(-np.ones(inn.sum()))
        cc.append(cols[inn])
        nf = max(K - 1, 0) * T
        A_f = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cc))),
                            shape=(nf, n))
        blocks = [A_r, A_f]
        nc = len(self.cuts2) + len(self.cuts3)
        if nc:
            blocks.append(self._cut_rows())
        A_ub = sp.vstack(blocks).tocsr()
        b_ub = np.concatenate([np.ones(R), np.zeros(nf + nc)])
        return A_ub, b_ub, A_t, np.ones(T)

    def _cut_rows(self):
        """Rows of the elementarity cuts (see ``separate``), all of the form lhs <= 0."""
        idx = self.index()
        rows, cols, vals = [], [], []

        def into(l, k, but):
            c = idx[l, :, k].copy()
            c[but] = -1
            return c[c >= 0]

        r = 0
        for l, k, j in self.cuts2:
            if idx[l + 1, k, j] >= 0:
                rows.append(r); cols.append(int(idx[l + 1, k, j])); vals.append(1.0)
            c = into(l, k, j)
            rows.extend([r] * len(c)); cols.extend(c.tolist()); vals.extend([-1.0] * len(c))
            r += 1
        for p, j, k, m in self.cuts3:
            if idx[p + 3, m, j] >= 0:
                rows.append(r); cols.append(int(idx[p + 3, m, j])); vals.append(1.0)
            for c in (into(p + 2, m, k), into(p + 1, k, j)):
                rows.extend([r] * len(c)); cols.extend(c.tolist()); vals.extend([-1.0] * len(c))
            r += 1
        return sp.csr_matrix((vals, (rows, cols)), shape=(r, len(self)))

    def separate(self, x: np.ndarray, tol: float = 1e-6) -> int:
        """Add the violated elementarity cuts of an LP point; returns how many.

        2-cycle cut for a middle node (k, l), 1 <= l <= K-2, and a task j:
            b[(k,l) -> (j,l+1)] <= sum_{m != j} b[(m,l-1) -> (k,l)]
        valid because a path that goes k -> j after reaching k must have reached k from
        some task other than j (j is visited once). 3-cycle cut for j at layer p, then k,
        m, and j again at p+3 (p + 3 <= K-1):
            b[(m,p+2) -> (j,p+3)] <= sum_{q != k} b[(q,p+1) -> (m,p+2)]
                                     + sum_{q != j} b[(q,p) -> (k,p+1)]
        valid because if m -> j is used, either m's predecessor is not k, or it is k and
        then k's predecessor is not j. Both cut off the LP's non-elementary half-paths.
        """
        T, K = self.T, self.K
        B = np.zeros((K, T, T))
        m1 = self.kind == 1
        B[self.lay[m1], self.src[m1], self.dst[m1]] = x[m1]
        inn = B.sum(axis=1)                      # inn[l, k] = task inflow into (k, l)
        found = 0
        have2, have3 = set(self.cuts2), set(self.cuts3)
        for l in range(1, K - 1):
            V = B[l + 1] - (inn[l][:, None] - B[l].T)          # V[k, j]
            for k, j in zip(*np.nonzero(V > tol)):
                key = (l, int(k), int(j))
                if key not in have2:
                    self.cuts2.append(key)
                    found += 1
        for p in range(0, K - 3):
            # V[j,k,m] = B[p+3][m,j] - (inn[p+2][m] - B[p+2][k,m]) - (inn[p+1][k] - B[p+1][j,k])
            V = (B[p + 3].T[:, None, :] - inn[p + 2][None, None, :] + B[p + 2][None, :, :]
                 - inn[p + 1][None, :, None] + B[p + 1][:, :, None])
            cand = np.argwhere(V > tol)
            if len(cand) > 200:
                order = np.argsort(-V[tuple(cand.T)])[:200]
                cand = cand[order]
            for j, k, m in cand:
                if j == k or k == m or j == m:
                    continue
                key = (p, int(j), int(k), int(m))
                if key not in have3:
                    self.cuts3.append(key)
                    found += 1
        return found

    def incumbent_mask(self, paths) -> np.ndarray:
        """The columns used by an allocation."""
        used = set()
        for i, p in enumerate(paths):
            for l, j in enumerate(p):
                used.add((0, i, j, 0) if l == 0 else (1, p[l - 1], j, l))
        keys = zip(self.kind.tolist(), self.src.tolist(), self.dst.tolist(), self.lay.tolist())
        return np.fromiter(((k in used) for k in keys), dtype=bool, count=len(self))


def _lp_bound(arcs: _Arcs, ub: float, deadline: float | None, rounds: int = 25):
    """LP relaxation + elimination cuts (added to ``arcs``) until none is violated.

    Returns (lp value, valid Lagrangian lower bound, reduced costs d, LP rounds), or None
    when no LP could be solved in time (then nothing is pruned).
    """
    best = None
    for it in range(rounds + 1):
        A_ub, b_ub, A_eq, b_eq = arcs.matrices()
        opts = {"presolve": True}
        if deadline is not None:
            left = deadline - time.perf_counter()
            if left <= 0.05:
                break
            opts["time_limit"] = left
        res = linprog(arcs.cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=(0, 1),
                      method="highs", options=opts)
        if res.status != 0:
            break
        y_ub = np.minimum(np.asarray(res.ineqlin.marginals, dtype=float), 0.0)   # sign-feasible
        y_eq = np.asarray(res.eqlin.marginals, dtype=float)
        d = arcs.cost - A_ub.T @ y_ub - A_eq.T @ y_eq
        bound = float(y_ub @ b_ub + y_eq @ b_eq + np.minimum(d, 0.0).sum())
        best = (float(res.fun), bound, d, it)
        if bound >= ub - 1e-9 * max(1.0, abs(ub)) or it == rounds or not arcs.separate(res.x):
            break
    if best is None:
        return None
    lp_value, bound, d, it = best
    return lp_value, bound, d, it + 1


def _keep(bound: float, d: np.ndarray, ub: float, inc_mask: np.ndarray) -> np.ndarray:
    """Reduced-cost fixing: the arcs that a solution of cost <= ub may use."""
    margin = 1e-7 * max(1.0, abs(ub))
    return (bound + np.maximum(d, 0.0) <= ub + margin) | inc_mask


class _HiGHSWarm(pulp.HiGHS):
    """PuLP's HiGHS that also passes the variables' initial values as a start solution."""

    def callSolver(self, lp):
        values = [(v.index, v.varValue) for v in lp.variables() if v.varValue is not None]
        if values:
            idx, val = zip(*values)
            lp.solverModel.setSolution(len(idx), np.asarray(idx, dtype=np.int32),
                                       np.asarray(val, dtype=float))
        lp.solverModel.run()


def _paths_from_arcs(world: World, arcs: _Arcs, on: np.ndarray) -> Paths:
    R = world.n_robots
    first = {}
    nxt = {}
    for c in np.flatnonzero(on):
        if arcs.kind[c] == 0:
            first[int(arcs.src[c])] = int(arcs.dst[c])
        else:
            nxt[(int(arcs.src[c]), int(arcs.lay[c]) - 1)] = int(arcs.dst[c])
    paths = []
    for i in range(R):
        p = []
        if i in first:
            j, l = first[i], 0
            p.append(j)
            while (j, l) in nxt:
                j = nxt[(j, l)]
                l += 1
                p.append(j)
        paths.append(tuple(p))
    return paths


#: what an MT solve reports in cost units (given back in the world's units by ``solve_mt``)
COST_OUTPUTS = ("incumbent_cost", "heuristic_cost", "warm_start_cost", "restricted_cost", "lower_bound",
                "lp_bound", "lp_bound_nocuts", "lagrangian_bound", "threshold")


def solve_mt(world: World, **kwargs) -> OptimalResult:
    """The exact MT-SR-IA optimum (eq. 3.23-3.29); see the module doc and ``_solve_mt``.
    A world whose costs lie outside ``milp.SOLVER_SCALE`` is solved in units of its
    longest cost (``milp.solver_unit``); the result is in the world's units."""
    unit = solver_unit(world.robot_task_cost)
    if unit == 1.0:
        return _solve_mt(world, **kwargs)
    origin = np.minimum(world.robots.min(axis=0), world.tasks.min(axis=0))    # costs are distances
    res = _solve_mt(replace(world, robots=(world.robots - origin) / unit, tasks=(world.tasks - origin) / unit),
                    **kwargs)
    if math.isfinite(res.cost):
        res.cost = world.team_cost(res.paths)
    res.objective *= unit
    for key in COST_OUTPUTS:
        if isinstance(res.extra.get(key), float):
            res.extra[key] *= unit
    return res


def _solve_mt(world: World, *, time_limit: float | None = None, warm_start=None,
              threads: int | None = None, heuristic_s: float | None = None,
              prune: bool = True, seed=0, method: str = "routes") -> OptimalResult:
    """The exact MT-SR-IA optimum of a world in the solver's units.

    ``time_limit`` bounds the whole call (heuristic, LP and MILP); ``warm_start`` is an
    optional feasible allocation (one path per robot) used as an incumbent; ``threads`` is
    passed to the solver. ``heuristic_s`` (default: 0.2 s, or less under a tight time limit)
    is the heuristic's time budget. ``method`` is "routes" (set partitioning: column
    generation and route enumeration, ``swarm.optimal_mt_routes``; the default, much faster
    on capacity-tight worlds) or "arcs" (the layered MILP of this module); ``prune=False``
    means the plain layered MILP (no LP, restricted MILP or reduced-cost fixing).
    """
    if method not in ("routes", "arcs"):
        raise ValueError(f"method: expected 'routes' or 'arcs', got {method!r}")
    if world.is_heterogeneous and (method == "arcs" or not prune):
        raise ValueError("method: the layered MILP ('arcs') models identical robots; worlds "
                         "with speeds or capable use 'routes'")
    if method == "routes":
        try:
            import highspy  # noqa: F401  (the route method drives HiGHS directly)
        except ImportError:
            method = "arcs"
    if method == "arcs" or not prune:
        return _solve_arcs(world, time_limit=time_limit, warm_start=warm_start, threads=threads,
                           heuristic_s=heuristic_s, prune=prune, seed=seed)
    t0 = time.perf_counter()
    c0 = time.process_time()
    deadline = None if time_limit is None else t0 + float(time_limit)
    R, T, L = world.n_robots, world.n_tasks, world.max_tasks
    extra: dict = {"n_robots": R, "n_tasks": T, "max_tasks": L}
    if R * L < T:
        return OptimalResult(paths=[() for _ in range(R)], cost=float("nan"), status="infeasible",
                             solver="none", solve_s=time.perf_counter() - t0, gap=float("nan"),
                             extra=extra)
    inc_paths, inc_cost = _incumbent(world, extra, time_limit, heuristic_s, warm_start, seed)
    out = solve_routes(world, inc_paths, deadline=deadline, threads=threads)
    paths, status, lb = out.pop("paths"), out.pop("status"), out.pop("lower_bound")
    cost = world.team_cost(paths)
    out.pop("cost")
    solver = out.pop("solver")
    extra.update(out)
    extra["incumbent_cost"] = inc_cost
    extra["lower_bound"] = lb if status != "optimal" else max(lb, cost) if math.isfinite(lb) else cost
    extra["cpu_s"] = time.process_time() - c0
    gap = 0.0 if status == "optimal" else \
        (max(0.0, (cost - lb) / max(abs(cost), 1e-12)) if math.isfinite(lb) else 1.0)
    if status != "optimal":
        extra["lower_bound"] = lb if math.isfinite(lb) else 0.0
        if not math.isfinite(lb):
            gap = max(0.0, min(1.0, gap))
    return OptimalResult(paths=list(paths), cost=cost, status=status, solver=solver,
                         solve_s=time.perf_counter() - t0, gap=gap, objective=cost if status == "optimal"
                         else float("nan"), extra=extra)


def _incumbent(world: World, extra: dict, time_limit, heuristic_s, warm_start, seed):
    """The heuristic's allocation, or ``warm_start`` (validated) when it is cheaper."""
    if heuristic_s is None:
        heuristic_s = 0.2 if time_limit is None else min(0.2, 0.1 * float(time_limit))
    th = time.perf_counter()
    h_paths, h_cost = heuristic_mt(world, time_budget=heuristic_s, seed=seed)
    extra["heuristic_cost"] = h_cost
    extra["heuristic_s"] = time.perf_counter() - th
    inc_paths, inc_cost = h_paths, h_cost
    if warm_start is not None:
        ws = [tuple(int(j) for j in p) for p in warm_start]
        problems = world.check_paths(ws)
        if problems:
            raise ValueError(f"warm_start is not a feasible allocation: {problems[0]}")
        ws_cost = world.team_cost(ws)
        extra["warm_start_cost"] = ws_cost
        if ws_cost < inc_cost:
            inc_paths, inc_cost = ws, ws_cost
    return inc_paths, inc_cost


def _solve_arcs(world: World, *, time_limit: float | None = None, warm_start=None,
                threads: int | None = None, heuristic_s: float | None = None,
                prune: bool = True, seed=0) -> OptimalResult:
    """The layered MILP (the module doc), ``solve_mt(method="arcs")``."""
    t0 = time.perf_counter()
    c0 = time.process_time()
    deadline = None if time_limit is None else t0 + float(time_limit)
    R, T, L = world.n_robots, world.n_tasks, world.max_tasks
    extra: dict = {"n_robots": R, "n_tasks": T, "max_tasks": L}

    def left():
        return math.inf if deadline is None else deadline - time.perf_counter()

    if R * L < T:
        return OptimalResult(paths=[() for _ in range(R)], cost=float("nan"), status="infeasible",
                             solver="none", solve_s=time.perf_counter() - t0, gap=float("nan"),
                             extra=extra)

    # 1. incumbent
    inc_paths, inc_cost = _incumbent(world, extra, time_limit, heuristic_s, warm_start, seed)

    # 2. arcs, LP bound (with cuts), restricted MILP for a better incumbent, pruning
    arcs = _Arcs(world)
    extra["arcs_full"] = len(arcs)
    lower = 0.0
    inc_mask = arcs.incumbent_mask(inc_paths)

    def done(paths, status, solver, lb, objective=float("nan")):
        cost = world.team_cost(paths)
        gap = 0.0 if status == "optimal" else max(0.0, (cost - lb) / max(abs(cost), 1e-12))
        extra["lower_bound"] = lb
        extra["cpu_s"] = time.process_time() - c0
        return OptimalResult(paths=list(paths), cost=cost, status=status, solver=solver,
                             solve_s=time.perf_counter() - t0, gap=gap,
                             objective=cost if math.isnan(objective) and status == "optimal" else objective,
                             extra=extra)

    def proved(lb, ub):
        return lb >= ub - MIP_GAP_ABS - MIP_GAP_REL * abs(ub)

    if prune and left() > 0.05:
        tl = time.perf_counter()
        out = _lp_bound(arcs, inc_cost, deadline)
        extra["lp_s"] = time.perf_counter() - tl
        if out is not None:
            lp_value, lower, d, extra["lp_rounds"] = out
            extra["cuts"] = len(arcs.cuts2) + len(arcs.cuts3)
            extra["lp_bound"] = lp_value
            extra["lagrangian_bound"] = lower
            if not proved(lower, inc_cost) and left() > 0.2:
                # restricted MILP over the arcs of small reduced cost: only a heuristic
                # (its solution is an incumbent, its bound is not used)
                tr = time.perf_counter()
                k = min(len(d) - 1, RESTRICTED_PER_TASK * T)
                small = (d <= np.partition(d, k)[k]) | inc_mask
                sub = arcs.copy()
                sub.subset(small)
                r = _solve_mip(world, sub, inc_mask[small],
                               min(RESTRICTED_S, 0.25 * left()), threads, RESTRICTED_OPTIONS)
                extra["restricted_arcs"] = int(small.sum())
                extra["restricted_s"] = time.perf_counter() - tr
                if r["paths"] is not None and r["cost"] < inc_cost:
                    inc_paths, inc_cost = r["paths"], r["cost"]
                    inc_mask = arcs.incumbent_mask(inc_paths)
                extra["restricted_cost"] = r["cost"]
            keep = _keep(lower, d, inc_cost, inc_mask)
            arcs.subset(keep)
            inc_mask = inc_mask[keep]
    extra["arcs"] = len(arcs)
    extra["incumbent_cost"] = inc_cost

    # The Lagrangian bound may already prove the incumbent optimal.
    if proved(lower, inc_cost):
        extra["proved_by"] = "lagrangian_bound"
        return done(inc_paths, "optimal", "highs-lp", lower, inc_cost)
    if left() <= 0.05:
        return done(inc_paths, "time_limit", "heuristic", lower)

    # 3. the MILP on the surviving arcs
    r = _solve_mip(world, arcs, inc_mask, None if deadline is None else left(), threads,
                   FINAL_MIP_OPTIONS)
    for k in ("build_s", "variables", "constraints", "mip_s", "highs_status", "nodes", "stale_start_solution"):
        if k in r:
            extra[k] = r[k]
    best_paths, best_cost = inc_paths, inc_cost
    if r["paths"] is not None and r["cost"] < best_cost:
        best_paths, best_cost = r["paths"], r["cost"]
    lb = max(lower, r["lb"])
    if r["proven"]:
        return done(best_paths, "optimal", r["solver"], lb, r["objective"])
    status = "time_limit" if left() <= 0.5 or r.get("highs_status", "").lower().startswith("time") \
        else "not_solved"
    return done(best_paths, status, r["solver"], lb, r["objective"])


def _solve_mip(world: World, arcs: _Arcs, inc_mask: np.ndarray, time_limit: float | None,
               threads: int | None, options: dict | None = None, warm: bool = True) -> dict:
    """The layered MILP over ``arcs`` (with its cuts), started from ``inc_mask`` (``warm``).

    The solution read back is checked against the objective HiGHS proved: HiGHS 1.16 can
    report a proven optimum yet hand back the start solution (seen on models it solves
    in presolve). Then the model is solved again without the start; a mismatch there too
    is reported as not proven, never as optimal.
    """
    t_call = time.perf_counter()
    out: dict = {"paths": None, "cost": math.inf, "proven": False, "lb": -math.inf,
                 "objective": float("nan")}
    tb = time.perf_counter()
    prob = pulp.LpProblem("mt_sr_ia", pulp.LpMinimize)
    if hasattr(prob, "add_variable"):
        x = [prob.add_variable(f"x{c}", 0, 1, cat="Binary") for c in range(len(arcs))]
    else:
        x = [pulp.LpVariable(f"x{c}", cat="Binary") for c in range(len(arcs))]
    prob += pulp.lpSum(float(arcs.cost[c]) * x[c] for c in range(len(arcs)))
    A_ub, b_ub, A_eq, b_eq = arcs.matrices()
    for A, b, sense, tag in ((A_ub, b_ub, "<=", "u"), (A_eq, b_eq, "==", "e")):
        A = A.tocsr()
        for r in range(A.shape[0]):
            s, e = A.indptr[r], A.indptr[r + 1]
            if s == e:
                continue
            expr = pulp.LpAffineExpression([(x[int(c)], float(v))
                                            for c, v in zip(A.indices[s:e], A.data[s:e])])
            prob += (expr <= float(b[r])) if sense == "<=" else (expr == float(b[r])), f"{tag}{r}"
    if warm:
        for c in range(len(arcs)):
            x[c].setInitialValue(1.0 if inc_mask[c] else 0.0)
    out["build_s"] = time.perf_counter() - tb
    out["variables"] = len(x)
    out["constraints"] = prob.numConstraints()

    base = pulp_solver(time_limit, threads)
    name = out["solver"] = solver_name(base)
    if name == "highs":
        solver = _HiGHSWarm(msg=_MSG, timeLimit=time_limit, threads=threads,
                            gapRel=MIP_GAP_REL, gapAbs=MIP_GAP_ABS,
                            **{k: v for k, v in (options or {}).items() if k != "threads"})
    else:
        solver = pulp.PULP_CBC_CMD(msg=False, timeLimit=time_limit, threads=threads,
                                   warmStart=True, gapRel=MIP_GAP_REL, gapAbs=MIP_GAP_ABS)
    tm = time.perf_counter()
    prob.solve(solver)
    out["mip_s"] = time.perf_counter() - tm

    has_sol = False
    if name == "highs":
        h = prob.solverModel
        has_sol = highs_outcome(h, out)
    else:
        out["proven"] = prob.status == pulp.LpStatusOptimal and prob.sol_status == pulp.LpSolutionOptimal
        has_sol = prob.sol_status in (pulp.LpSolutionOptimal, pulp.LpSolutionIntegerFeasible)
    if has_sol:
        on = np.array([(v.varValue or 0.0) > 0.5 for v in x], dtype=bool)
        cand = _paths_from_arcs(world, arcs, on)
        problems = world.check_paths(cand)
        if problems:
            if out["proven"]:
                raise RuntimeError("MILP returned an infeasible allocation: " + "; ".join(problems))
            out["proven"] = False
        else:
            out["paths"], out["cost"] = cand, world.team_cost(cand)
            out["objective"] = float(pulp.value(prob.objective))
    if out["proven"] and out["paths"] is None:
        out["proven"] = False
    if name == "highs" and out["proven"]:
        proved = float(prob.solverModel.getObjectiveValue())
        if abs(out["cost"] - proved) > 1e-6 * max(1.0, abs(proved)):
            if warm:
                left = None if time_limit is None else time_limit - (time.perf_counter() - t_call)
                if left is None or left > 0.05:
                    again = _solve_mip(world, arcs, inc_mask, left, threads, options, warm=False)
                    again["stale_start_solution"] = True
                    if again["paths"] is None or again["cost"] > out["cost"]:
                        again["paths"], again["cost"] = out["paths"], out["cost"]
                        again["proven"] = False
                    return again
            out["proven"] = False
            out["stale_start_solution"] = True
    return out
