"""The exact MT-SR-IA optimum over routes: column generation, then route enumeration.

The problem is a set partitioning over *routes*: a route is one robot's open path of at most
K = min(L_t, N_t) tasks, a column covering its tasks at its path cost. The master

    min sum_r c_r x_r   s.t.  sum_{r covers k} x_r = 1 (every task k),
                              sum_{r of robot i} x_r <= 1 (every robot i),  x binary

is tighter than the layered arc model (each column is elementary and within capacity by
construction); on capacity-tight 20 x 80 worlds its LP is ~1-4 % below the optimum, and
subset-row cuts bring that to ~0.2-1.6 %.

1. Column generation on the LP (HiGHS through highspy, warm-started between rounds), from
   the incumbent's routes (the caller's: heuristic or warm start). Pricing is exact: with
   task duals pi and robot duals mu <= 0, the least reduced cost c_r - pi(r) - mu_i of every
   robot over *all* elementary routes is found in closed form for K <= 4 (``_price``: the
   best prefix a -> b and suffix c -> d of every middle arc (b, c), kept top-3, which is
   enough to repair any clash of a, b, c, d), and by labelling for K > 4. Because the
   pricing is exact, every round gives a valid Lagrangian bound
   L = sum pi + sum mu + sum sigma + sum_i min(0, least reduced cost of robot i),
   whichever duals the LP returned (reduced costs are recomputed here, not trusted).
2. Subset-row cuts over task triples S (sum of the routes holding >= 2 of S <= 1), a few
   rounds until they stall; their duals sigma <= 0 add a penalty to a route's reduced cost,
   so pricing then enumerates the routes of negative arc part and adds the penalty.
3. Route enumeration (exact): a solution of cost <= UB that uses route r of robot i has
   rc_r <= UB - L + min(0, least rc of i) (the other robots' terms are >= their minima).
   The routes under a threshold are enumerated by labelling with a completion bound,
   keeping the best order per (robot, task set), and the set partitioning MILP over them
   (plus the incumbent's routes, the cuts as rows) is solved by HiGHS from the incumbent.
   The threshold starts small (delta): a MILP optimum <= L + delta is the optimum; else it
   is the new incumbent and the threshold grows to UB - L, where the list is complete.

Costs are kept per robot (``first[i, k]``: robot i to task k; ``step[i, j, k]``: task j to k
driven by robot i; ``inf`` forbids an arc), so per-robot speeds and capabilities only change
``_Costs``. Statuses are honest: "optimal" only when the bound meets the incumbent or HiGHS
proved the last MILP; otherwise "time_limit" with the best certified bound.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .milp import highs_outcome
from .world import World

Paths = list[tuple[int, ...]]

#: relative / absolute MIP gap of the HiGHS MILPs: tight enough to call it exact
MIP_GAP_REL = 1e-9
MIP_GAP_ABS = 1e-7
#: a reduced cost below -TOL (times the cost scale) is a column worth adding
RC_TOL = 1e-9
#: at most this many new columns per robot per pricing round
COLS_PER_ROBOT = 12
#: at most this many rounds of subset-row cuts, this many cuts a round; stop when two
#: rounds closed less than CUT_STALL of the remaining gap
CUT_ROUNDS = 30
CUTS_PER_ROUND = 40
CUT_STALL = 0.02
#: the first route-enumeration threshold, relative to the bound
DELTA0 = 0.004
#: enumeration refuses to build more than this many labels (memory); then "time_limit"
MAX_LABELS = 4_000_000
_CHUNK = 20_000
_TRACE = bool(__import__("os").environ.get("SWARM_MT_TRACE"))


class _Costs:
    """Per-robot arc costs: ``first`` (R, T), ``step`` (R, T, T), ``inf`` = forbidden."""

    def __init__(self, first: np.ndarray, step: np.ndarray):
        R, T = first.shape
        self.R, self.T = R, T
        self.first = np.asarray(first, dtype=float)
        step = np.array(np.broadcast_to(step, (R, T, T)), dtype=float)
        idx = np.arange(T)
        step[:, idx, idx] = np.inf                      # a task is never its own successor
        self.step = step

    @classmethod
    def of(cls, world: World) -> "_Costs":
        """A world's travel times: per robot when robots differ (speed, tasks they can do)."""
        if not world.is_heterogeneous:
            return cls(np.asarray(world.robot_task, dtype=float), np.asarray(world.task_task, dtype=float))
        step = world.task_task[None, :, :] / world.speed[:, None, None]
        step = np.where(world.can[:, None, :], step, np.inf)
        return cls(np.asarray(world.robot_task_cost, dtype=float), step)

    def path_cost(self, i: int, p) -> float:
        if not p:
            return 0.0
        c = self.first[i, p[0]]
        for a, b in zip(p, p[1:]):
            c += self.step[i, a, b]
        return float(c)


# -- pricing ---------------------------------------------------------------------------------

def _price(costs: _Costs, pi: np.ndarray, mu: np.ndarray, K: int):
    """Exact pricing for K <= 4: every robot's least reduced cost over all elementary routes
    of 1..K tasks, the candidates' reduced costs ``vals`` (R, n), and ``tasks(i, c)``, the
    paths (m, K; -1 pads) of candidates c of robots i (built only for those asked for).

    Length 4, middle arc (b, c): the prefix a (a != b, c) is one of the two best of P2[., b]
    that differ from c (the three best of P2[., b] contain them), and the suffix d (d != a, b,
    c) the best of the three best successors of c that differ from a and b. If an optimal
    (a*, d*) had a* outside those two, one of the two differs from d* and is no worse, so the
    search is exact.
    """
    R, T = costs.R, costs.T
    rows = np.arange(R)[:, None, None]
    P1 = costs.first - pi[None, :]                              # (R, T)
    Dt = costs.step - pi[None, None, :]                         # (R, T, T)
    out_t, out_v = [], []

    def emit(val, tasks):
        """val (R, ...) reduced costs; tasks: list of index arrays broadcastable to val."""
        val = val - mu.reshape((R,) + (1,) * (val.ndim - 1))
        out_v.append(val.reshape(R, -1))
        out_t.append((val.shape, [np.broadcast_to(t, val.shape) for t in tasks]))

    ar = np.arange(T)
    emit(P1, [ar[None, :]])
    if K >= 2:
        P2 = P1[:, :, None] + Dt                                # (R, a, b)
        emit(P2, [ar[None, :, None], ar[None, None, :]])
    if K >= 3:
        k = min(3, T)
        top = np.argsort(P2, axis=1)[:, :k, :]                  # (R, k, b): best a per b
        b = ar[None, :, None]
        c = ar[None, None, :]
        a1 = top[:, 0, :][:, :, None]
        a2 = top[:, 1, :][:, :, None]
        a = np.where(a1 != c, a1, a2)                           # (R, b, c)
        v3 = P2[rows, a, b] + Dt                                # Dt[i, b, c]
        emit(v3, [a, b, c])
    if K >= 4:
        a3 = top[:, 2, :][:, :, None] if k >= 3 else a2
        # the two best a != c (a != b holds: P2[., b, b] is inf)
        first_a = np.where(a1 != c, a1, a2)
        second_a = np.where(a1 == c, a3, np.where(a2 != c, a2, a3))
        sd = np.argsort(Dt, axis=2)[:, :, :k]                   # (R, c, k): best d per c
        best_v = np.full((R, T, T), np.inf)
        best_a = np.zeros((R, T, T), dtype=int)
        best_d = np.zeros((R, T, T), dtype=int)
        for aa in (first_a, second_a):
            d = np.broadcast_to(sd[:, None, :, k - 1], (R, T, T)).copy()
            for q in range(k - 2, -1, -1):                       # first of the list not in {a, b}
                cand = sd[:, None, :, q]                         # (R, 1, c)
                ok = (cand != aa) & (cand != b)
                d = np.where(ok, cand, d)
            v = P2[rows, aa, b] + Dt + Dt[rows, c, d]
            better = v < best_v
            best_v = np.where(better, v, best_v)
            best_a = np.where(better, aa, best_a)
            best_d = np.where(better, d, best_d)
        emit(best_v, [best_a, b, c, best_d])
    vals = np.concatenate(out_v, axis=1)                         # (R, n)
    vals = np.where(np.isnan(vals), np.inf, vals)
    least = vals.min(axis=1)
    offsets = np.cumsum([0] + [v.shape[1] for v in out_v])

    def tasks(i, c):
        i, c = np.atleast_1d(np.asarray(i)), np.atleast_1d(np.asarray(c))
        out = np.full((len(c), K), -1)
        blk = np.searchsorted(offsets, c, side="right") - 1
        for b_, (shape, ts) in enumerate(out_t):
            sel = np.flatnonzero(blk == b_)
            if len(sel) == 0:
                continue
            idx = np.unravel_index(c[sel] - offsets[b_], shape[1:])
            for q, t in enumerate(ts):
                out[sel, q] = t[(i[sel],) + idx]
        return out

    return least, vals, tasks


def _completion_bounds(Dt: np.ndarray, K: int) -> list[np.ndarray]:
    """B[r][i, k]: a lower bound on the reduced cost that up to r more tasks after task k add
    to a route of robot i (paths need not be elementary here; stopping adds 0)."""
    R, T, _ = Dt.shape
    B = [np.zeros((R, T))]
    for _ in range(1, K):
        B.append(np.minimum(0.0, (Dt + B[-1][:, None, :]).min(axis=2)))
    return B


def _enumerate(costs: _Costs, pi, mu, K: int, thr: np.ndarray, deadline: float | None,
               max_labels: int = MAX_LABELS):
    """Every route of robot i with reduced cost <= thr[i], one (the best) order per task set.

    Labelling by layers: a partial path (robot, tasks, last) survives while its reduced cost
    plus the completion bound can still end under the threshold; of partial paths with the
    same robot, task set and last task only the cheapest is kept (any completion of the
    others is no better). Returns (robots, tasks (n, K) padded with -1, reduced costs), or
    None when the deadline or the label cap is hit.
    """
    P1 = costs.first - pi[None, :] - mu[:, None]
    Dt = costs.step - pi[None, None, :]
    B = _completion_bounds(Dt, K)
    rr, aa = np.nonzero(P1 + B[K - 1] <= thr[:, None])
    lab_r = rr
    lab_t = aa[:, None]
    lab_v = P1[rr, aa]
    done_r, done_t, done_v = [], [], []

    def finish(r, t, v):
        ok = v <= thr[r]
        if ok.any():
            pad = np.full((int(ok.sum()), K), -1)
            pad[:, :t.shape[1]] = t[ok]
            done_r.append(r[ok]); done_t.append(pad); done_v.append(v[ok])

    finish(lab_r, lab_t, lab_v)
    for l in range(1, K):
        if deadline is not None and time.perf_counter() > deadline:
            return None
        rem = B[K - l - 1]
        nr, nt, nv = [], [], []
        count = 0
        for s in range(0, len(lab_r), _CHUNK):
            r, t, v = lab_r[s:s + _CHUNK], lab_t[s:s + _CHUNK], lab_v[s:s + _CHUNK]
            val = v[:, None] + Dt[r, t[:, -1], :]                # (n, T)
            ok = val + rem[r] <= thr[r][:, None]
            for q in range(t.shape[1]):                         # elementary: not visited yet
                ok[np.arange(len(r)), t[:, q]] = False
            li, kk = np.nonzero(ok)
            count += len(li)
            if count > max_labels:
                return None
            nr.append(r[li]); nt.append(np.concatenate([t[li], kk[:, None]], axis=1))
            nv.append(val[li, kk])
            if deadline is not None and time.perf_counter() > deadline:
                return None
        if not nr or count == 0:
            break
        lab_r, lab_t, lab_v = np.concatenate(nr), np.concatenate(nt), np.concatenate(nv)
        # dominance: one label per (robot, task set, last task)
        key = np.concatenate([lab_r[:, None], np.sort(lab_t[:, :-1], axis=1), lab_t[:, -1:]], axis=1)
        lab_r, lab_t, lab_v = _best_per_key(key, lab_r, lab_t, lab_v)
        finish(lab_r, lab_t, lab_v)
    if not done_r:
        return np.zeros(0, dtype=int), np.zeros((0, K), dtype=int), np.zeros(0)
    r, t, v = np.concatenate(done_r), np.concatenate(done_t), np.concatenate(done_v)
    key = np.concatenate([r[:, None], np.sort(t, axis=1)], axis=1)
    return _best_per_key(key, r, t, v)


def _best_per_key(key, *arrays):
    """The rows of ``arrays`` with the least last array (the value) per distinct key row."""
    v = arrays[-1]
    order = np.lexsort((v,) + tuple(key[:, q] for q in range(key.shape[1] - 1, -1, -1)))
    ks = key[order]
    first = np.ones(len(order), dtype=bool)
    if len(order) > 1:
        first[1:] = (ks[1:] != ks[:-1]).any(axis=1)
    sel = order[first]
    return tuple(a[sel] for a in arrays)


# -- the master ---------------------------------------------------------------------------

class _Master:
    """The set partitioning LP in HiGHS: rows 0..T-1 tasks (= 1), T..T+R-1 robots (<= 1),
    then one row per subset-row cut (<= 1)."""

    def __init__(self, R: int, T: int, K: int, threads: int | None):
        import highspy
        self.hs = highspy
        self.R, self.T, self.K = R, T, K
        h = self.h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        if threads:
            h.setOptionValue("threads", int(threads))
        inf = highspy.kHighsInf
        e = np.zeros(0, dtype=np.int32)
        h.addRows(T, np.ones(T), np.ones(T), 0, e, e, np.zeros(0))
        h.addRows(R, np.full(R, -inf), np.ones(R), 0, e, e, np.zeros(0))
        self.robot: list[int] = []
        self.path: list[tuple[int, ...]] = []
        self.cost: list[float] = []
        self.known: dict[tuple, int] = {}          # (robot, sorted tasks) -> column
        self.cuts: list[tuple[int, ...]] = []
        self.cut_of: list[list[int]] = [[] for _ in range(T)]

    def _cut_rows_of(self, p) -> list[int]:
        seen: dict[int, int] = {}
        for t in p:
            for q in self.cut_of[t]:
                seen[q] = seen.get(q, 0) + 1
        return sorted(q for q, n in seen.items() if n >= 2)

    def add(self, routes: list[tuple[int, tuple[int, ...], float]]) -> int:
        """Add routes (robot, path, cost); a task set already held at no higher cost is
        skipped. Returns the number added."""
        new = []
        for i, p, c in routes:
            key = (i, tuple(sorted(p)))
            j = self.known.get(key)
            if j is not None and self.cost[j] <= c + 1e-12:
                continue
            self.known[key] = len(self.robot) + len(new)
            new.append((i, p, c))
        if not new:
            return 0
        starts, idx = [], []
        base = self.T + self.R
        for i, p, _ in new:
            starts.append(len(idx))
            idx.extend(p)
            idx.append(self.T + i)
            idx.extend(base + q for q in self._cut_rows_of(p))
        n = len(new)
        cost = np.array([c for _, _, c in new], dtype=float)
        # no upper bound 1 (the task rows imply it): a bound's dual would hide reduced costs
        self.h.addCols(n, cost, np.zeros(n), np.full(n, self.hs.kHighsInf), len(idx),
                       np.asarray(starts, dtype=np.int32), np.asarray(idx, dtype=np.int32),
                       np.ones(len(idx)))
        for i, p, c in new:
            self.robot.append(i); self.path.append(tuple(p)); self.cost.append(c)
        return n

    def add_cuts(self, cuts: list[tuple[int, ...]]) -> None:
        """Subset-row cuts over task triples S: sum_r [|r & S| >= 2] x_r <= 1."""
        import scipy.sparse as sp
        first = len(self.cuts)
        for q, S in enumerate(cuts):
            self.cuts.append(tuple(S))
            for t in S:
                self.cut_of[t].append(first + q)
        n = len(cuts)
        lens = np.array([len(p) for p in self.path])
        A = sp.csr_matrix((np.ones(int(lens.sum())), (np.repeat(np.arange(len(lens)), lens),
                           np.concatenate([list(p) for p in self.path]))), shape=(len(lens), self.T))
        cr = np.repeat(np.arange(n), [len(S) for S in cuts])
        C = sp.csr_matrix((np.ones(len(cr)), (np.concatenate([list(S) for S in cuts]), cr)),
                          shape=(self.T, n))
        M = (A @ C).T.tocsr()                                       # (cuts, columns)
        M.data = (M.data >= 2).astype(float)
        M.eliminate_zeros()
        self.h.addRows(n, np.full(n, -self.hs.kHighsInf), np.ones(n), M.nnz,
                       M.indptr[:-1].astype(np.int32), M.indices.astype(np.int32), M.data)

    def solve_lp(self, time_limit: float | None):
        h = self.h
        h.setOptionValue("time_limit", math.inf if time_limit is None else max(0.01, time_limit))
        h.run()
        if h.getModelStatus() != self.hs.HighsModelStatus.kOptimal:
            return None
        sol = h.getSolution()
        y = np.asarray(sol.row_dual, dtype=float)
        T, R = self.T, self.R
        return (float(h.getInfo().objective_function_value), y[:T], np.minimum(y[T:T + R], 0.0),
                np.minimum(y[T + R:], 0.0), np.asarray(sol.col_value, dtype=float))

    def penalty(self, tasks: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """-sum of the duals (<= 0) of the cuts that routes ``tasks`` (n, K; -1 pads) enter."""
        n = len(tasks)
        act = np.flatnonzero(sigma < 0)
        if n == 0 or len(act) == 0:
            return np.zeros(n)
        import scipy.sparse as sp
        rows, cols = np.nonzero(tasks >= 0)
        A = sp.csr_matrix((np.ones(len(rows)), (rows, tasks[rows, cols])), shape=(n, self.T))
        cr = np.repeat(np.arange(len(act)), [len(self.cuts[q]) for q in act])
        ct = np.concatenate([self.cuts[q] for q in act])
        C = sp.csr_matrix((np.ones(len(ct)), (ct, cr)), shape=(self.T, len(act)))
        cnt = (A @ C).tocsr()
        cnt.data = (cnt.data >= 2).astype(float)
        return -(cnt @ sigma[act])

    def separate(self, x: np.ndarray, max_cuts: int, tol: float = 1e-6) -> list[tuple[int, ...]]:
        """The most violated subset-row cuts over task triples at LP point x."""
        import itertools
        cols = np.flatnonzero((x > tol) & (x < 1 - tol))
        if len(cols) < 2:
            return []
        tasks = sorted({t for c in cols for t in self.path[c]})
        pos = {t: q for q, t in enumerate(tasks)}
        M = np.zeros((len(cols), len(tasks)))
        for r, c in enumerate(cols):
            M[r, [pos[t] for t in self.path[c]]] = 1.0
        xv = x[cols]
        trip = np.array(list(itertools.combinations(range(len(tasks)), 3)), dtype=np.int64)
        have = set(self.cuts)
        found = []
        for s in range(0, len(trip), 20000):
            tr = trip[s:s + 20000]
            cnt = M[:, tr[:, 0]] + M[:, tr[:, 1]] + M[:, tr[:, 2]]
            lhs = xv @ (cnt >= 2)
            for q in np.flatnonzero(lhs > 1 + 1e-4):
                found.append((float(lhs[q]), tuple(tasks[int(k)] for k in tr[q])))
        found.sort(reverse=True)
        out, per_task = [], {}
        for _, S in found:
            if S in have or any(per_task.get(t, 0) >= 3 for t in S):
                continue
            out.append(S)
            for t in S:
                per_task[t] = per_task.get(t, 0) + 1
            if len(out) >= max_cuts:
                break
        return out


def _solve_sp(R: int, T: int, robot, paths, cost, start: Paths | None, costs: _Costs,
              time_limit: float | None, threads: int | None, options: dict | None = None,
              warm: bool = True, cuts: list | None = None) -> dict:
    """The set partitioning MILP over the given routes, from ``start`` (one path per robot),
    with the subset-row ``cuts`` as rows (valid for every integer point; they give HiGHS the
    column generation's bound at its root).

    The solution read back is rebuilt into paths and checked against the objective HiGHS
    proved (HiGHS 1.16 once handed back its start solution with "optimal"); on a mismatch
    the model is solved again without the start, and a second mismatch is not proven.
    """
    import highspy
    t0 = time.perf_counter()
    out = {"paths": None, "cost": math.inf, "proven": False, "lb": -math.inf, "columns": len(cost)}
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    if threads:
        h.setOptionValue("threads", int(threads))
    h.setOptionValue("mip_rel_gap", MIP_GAP_REL)
    h.setOptionValue("mip_abs_gap", MIP_GAP_ABS)
    if time_limit is not None:
        h.setOptionValue("time_limit", max(0.01, float(time_limit)))
    for k, v in (options or {}).items():
        h.setOptionValue(k, v)
    n = len(cost)
    inf = highspy.kHighsInf
    lens = np.array([len(p) for p in paths], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lens + 1)[:-1]]).astype(np.int32)
    idx = np.empty(int((lens + 1).sum()), dtype=np.int32)
    pos = 0
    for i, p in zip(robot, paths):
        idx[pos:pos + len(p)] = p
        idx[pos + len(p)] = T + i
        pos += len(p) + 1
    h.addRows(T, np.ones(T), np.ones(T), 0, np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int32), np.zeros(0))
    h.addRows(R, np.full(R, -inf), np.ones(R), 0, np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int32), np.zeros(0))
    h.addCols(n, np.asarray(cost, dtype=float), np.zeros(n), np.ones(n), len(idx), starts, idx, np.ones(len(idx)))
    if cuts:
        import scipy.sparse as sp
        K = max(1, max(len(p) for p in paths))
        t = np.full((n, K), -1)
        for c, p in enumerate(paths):
            t[c, :len(p)] = p
        rows, cols = np.nonzero(t >= 0)
        A = sp.csr_matrix((np.ones(len(rows)), (rows, t[rows, cols])), shape=(n, T))
        cr = np.repeat(np.arange(len(cuts)), [len(S) for S in cuts])
        C = sp.csr_matrix((np.ones(len(cr)), (np.concatenate([list(S) for S in cuts]), cr)),
                          shape=(T, len(cuts)))
        cnt = (A @ C).tocsc()
        cnt.data = (cnt.data >= 2).astype(float)
        cnt.eliminate_zeros()
        cnt = cnt.T.tocsr()                                 # (cuts, columns)
        m = len(cuts)
        h.addRows(m, np.full(m, -inf), np.ones(m), cnt.nnz, cnt.indptr[:-1].astype(np.int32),
                  cnt.indices.astype(np.int32), cnt.data.astype(float))
    h.changeColsIntegrality(n, np.arange(n, dtype=np.int32), np.full(n, 1, dtype=np.uint8))
    if warm and start is not None:
        where = {(int(i), tuple(p)): c for c, (i, p) in enumerate(zip(robot, paths))}
        on = [where.get((i, tuple(p))) for i, p in enumerate(start) if p]
        if all(c is not None for c in on):
            val = np.zeros(n)
            val[on] = 1.0
            h.setSolution(n, np.arange(n, dtype=np.int32), val)
    h.run()
    out["mip_s"] = time.perf_counter() - t0
    if highs_outcome(h, out):
        x = np.asarray(h.getSolution().col_value)
        got: list[tuple[int, ...]] = [() for _ in range(R)]
        ok = True
        for c in np.flatnonzero(x > 0.5):
            if got[robot[c]]:
                ok = False
            got[robot[c]] = tuple(int(j) for j in paths[c])
        covered = sorted(j for p in got for j in p)
        if ok and covered == list(range(T)):
            out["paths"] = got
            out["cost"] = sum(costs.path_cost(i, p) for i, p in enumerate(got))
        elif out["proven"]:
            raise RuntimeError("set partitioning MILP returned an infeasible allocation")
    if out["proven"]:
        proved = float(h.getInfo().objective_function_value)
        if out["paths"] is None or abs(out["cost"] - proved) > 1e-6 * max(1.0, abs(proved)):
            out["stale_start_solution"] = True
            left = None if time_limit is None else time_limit - (time.perf_counter() - t0)
            if warm and (left is None or left > 0.05):
                again = _solve_sp(R, T, robot, paths, cost, None, costs, left, threads, options,
                                  warm=False, cuts=cuts)
                again["stale_start_solution"] = True
                return again
            out["proven"] = False
    return out


def _pricing(master: _Master, costs: _Costs, pi, mu, sigma, K: int, tol: float, deadline):
    """Routes of negative reduced cost and a lower bound on every robot's least one.

    Reduced cost = arc part (pi, mu) + the subset-row penalty (>= 0). Without active cuts the
    closed form (K <= 4) is exact. With cuts, the closed form's routes are tried first (its
    least arc part is a valid, weaker bound); when none of them is negative after its
    penalty, every route of negative arc part is enumerated (exact). Returns (least,
    [(robot, path, reduced cost)], exact) or None when the deadline cut labelling short.
    """
    R = costs.R
    cuts = bool((sigma < 0).any())
    if K <= 4:
        least, vals, tasks = _price(costs, pi, mu, K)
        if not cuts:
            return least, _candidates(vals, tasks, 0.0, tol), True
        ii, cc = np.nonzero(vals < -tol)
        pen = np.zeros_like(vals)
        pen[ii, cc] = master.penalty(tasks(ii, cc), sigma)
        found = _candidates(vals, tasks, pen, tol)
        if found:
            return least, found, False
    en = _enumerate(costs, pi, mu, K, np.full(R, -tol), deadline, max_labels=20 * MAX_LABELS)
    if en is None:
        return None
    r, t, v = en
    full = v + master.penalty(t, sigma)
    least = np.full(R, -tol)
    np.minimum.at(least, r, full)
    neg = full < -tol
    r, t, full = r[neg], t[neg], full[neg]
    order = np.lexsort((full, r))
    out, per = [], np.zeros(R, dtype=int)
    for q in order:
        i = int(r[q])
        if per[i] < COLS_PER_ROBOT:
            per[i] += 1
            out.append((i, tuple(int(j) for j in t[q] if j >= 0), float(full[q])))
    return least, out, True


def _candidates(vals, tasks, pen, tol):
    """Per robot, up to COLS_PER_ROBOT routes of distinct task sets, most negative first."""
    out = []
    full = vals + pen
    for i in np.flatnonzero((full < -tol).any(axis=1)):
        v = full[i]
        cand = np.flatnonzero(v < -tol)
        cand = cand[np.argsort(v[cand], kind="stable")][:4 * COLS_PER_ROBOT]
        rows = tasks(np.full(len(cand), i), cand)
        seen = set()
        for c, row in zip(cand, rows):
            p = tuple(int(j) for j in row if j >= 0)
            s = tuple(sorted(p))
            if s in seen:
                continue
            seen.add(s)
            out.append((int(i), p, float(v[c])))
            if len(seen) >= COLS_PER_ROBOT:
                break
    return out


def solve_routes(world: World, inc_paths: Paths, *, deadline: float | None = None,
                 threads: int | None = None, costs: _Costs | None = None,
                 cut_rounds: int = CUT_ROUNDS) -> dict:
    """Column generation (with subset-row cuts) + route enumeration from the incumbent
    ``inc_paths`` (feasible).

    Returns a dict: paths, cost, status ("optimal" / "time_limit" / "not_solved": the route list
    outgrew MAX_LABELS with time left), lower_bound, solver,
    and counters (CG rounds, columns, cuts, enumerated routes, times)."""
    costs = costs or _Costs.of(world)
    R, T = costs.R, costs.T
    K = min(world.max_tasks, T)
    inc_paths = [tuple(int(j) for j in p) for p in inc_paths]
    inc_cost = sum(costs.path_cost(i, p) for i, p in enumerate(inc_paths))
    scale = max(1.0, abs(inc_cost))
    tol = RC_TOL * scale
    info: dict = {"method": "routes"}
    # with no negative arc cost, 0 bounds every allocation (early Lagrangian bounds may not)
    lower = 0.0 if (costs.first >= 0).all() and (costs.step >= 0).all() else -math.inf

    def left():
        return math.inf if deadline is None else deadline - time.perf_counter()

    def proved(lb, ub):
        return lb >= ub - MIP_GAP_ABS - MIP_GAP_REL * abs(ub)

    def result(status, solver):
        info.update(paths=inc_paths, cost=inc_cost, status=status, lower_bound=lower, solver=solver)
        return info

    # 1. column generation, then rounds of subset-row cuts
    tc = time.perf_counter()
    master = _Master(R, T, K, threads)
    master.add([(i, p, costs.path_cost(i, p)) for i, p in enumerate(inc_paths) if p])
    duals = None
    rounds = rounds_cut = 0
    history = []
    while left() > 0.05:
        lp = master.solve_lp(None if deadline is None else left())
        if lp is None:
            break
        rounds += 1
        z, pi, mu, sigma, x = lp
        pr = _pricing(master, costs, pi, mu, sigma, K, tol, deadline)
        if pr is None:
            break
        least, new, exact = pr
        if _TRACE:
            print(f"  round {rounds} cuts {len(master.cuts)} lp {z:.4f} new {len(new)} exact {exact}"
                  f" t {time.perf_counter() - tc:.2f}", flush=True)
        bound = float(pi.sum() + mu.sum() + sigma.sum() + np.minimum(least, 0.0).sum())
        if bound > lower:
            lower = bound
            duals = (pi, mu, sigma, least)
        if proved(lower, inc_cost):
            break
        if new and master.add([(i, p, costs.path_cost(i, p)) for i, p, _ in new]) > 0:
            continue
        # the LP is optimal over all routes for the cuts held
        history.append(lower)
        if rounds_cut == 0:
            info["lp_bound_nocuts"] = lower
        if rounds_cut >= cut_rounds or left() <= 0.05:
            break
        if len(history) >= 3 and history[-1] - history[-3] < CUT_STALL * (inc_cost - history[-1]):
            break
        cuts = master.separate(x, CUTS_PER_ROUND)
        if not cuts:
            break
        master.add_cuts(cuts)
        rounds_cut += 1
    info.update(cg_rounds=rounds, cg_columns=len(master.cost), cg_s=time.perf_counter() - tc,
                cut_rounds=rounds_cut, cuts=len(master.cuts), lp_bound=lower)
    if proved(lower, inc_cost):
        info["proved_by"] = "lagrangian_bound"
        return result("optimal", "highs-lp")
    if duals is None or left() <= 0.05:
        return result("time_limit", "heuristic")
    # 2. the routes a better solution could use, and the MILP over them. The threshold
    # starts at a small delta: routes with reduced cost <= delta hold every solution of
    # cost <= lower + delta, so a MILP optimum under lower + delta is the optimum; else its
    # solution is the incumbent and the threshold grows (doubles, or to UB - lower, where the
    # enumeration is complete by itself, once the incumbent is within 3 delta).
    pi, mu, sigma, least = duals
    delta = DELTA0 * max(abs(lower), 1.0)
    info["routes"] = 0
    info["mip_s"] = 0.0
    info["enumerate_s"] = 0.0
    while True:
        gap = inc_cost - lower
        complete = delta >= gap
        d = min(delta, gap)
        thr = d + np.minimum(least, 0.0) + 1e-7 * scale
        te = time.perf_counter()
        en = _enumerate(costs, pi, mu, K, thr, deadline)
        if en is not None:
            er, et, ev = en
            keep = ev + master.penalty(et, sigma) <= thr[er]
            er, et = er[keep], et[keep]
        info["enumerate_s"] += time.perf_counter() - te
        if en is None:
            info["enumeration"] = "cut short"
            return result("time_limit" if left() <= 0.05 else "not_solved", "highs")
        robot = [int(i) for i in er]
        paths = [tuple(int(j) for j in row if j >= 0) for row in et]
        have = set(zip(robot, paths))
        for i, p in enumerate(inc_paths):
            if p and (i, p) not in have:
                robot.append(i); paths.append(p)
        cost = [costs.path_cost(i, p) for i, p in zip(robot, paths)]
        info["routes"] = len(cost)
        info["threshold"] = d
        if _TRACE:
            print(f"  delta {d:.4f} (complete {complete}): {len(cost)} routes in "
                  f"{time.perf_counter() - te:.2f} s", flush=True)
        if left() <= 0.05:
            return result("time_limit", "highs")
        r = _solve_sp(R, T, robot, paths, cost, inc_paths, costs,
                      None if deadline is None else left(), threads, cuts=master.cuts)
        info["mip_s"] += r["mip_s"]
        for k in ("highs_status", "nodes", "stale_start_solution"):
            if k in r:
                info[k] = r[k]
        if _TRACE:
            print(f"  MILP {r['highs_status']} {r['cost']:.4f} nodes {r['nodes']} in {r['mip_s']:.2f} s",
                  flush=True)
        if r["paths"] is not None and r["cost"] < inc_cost:
            inc_paths, inc_cost = r["paths"], r["cost"]
        if not r["proven"]:
            # a solution better than the incumbent within these routes: >= the MILP bound
            if complete and math.isfinite(r["lb"]):
                lower = max(lower, min(inc_cost, r["lb"]))
            return result("time_limit", "highs")
        if complete or inc_cost <= lower + d:
            lower = max(lower, inc_cost)
            return result("optimal", "highs")
        # complete when the incumbent is close, else a doubled delta (a better incumbent)
        delta = math.inf if inc_cost - lower <= 3.0 * delta else 2.0 * delta
