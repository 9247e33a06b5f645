"""Approximate optimal flows of the one-hub link QP by bush equilibration (Numba): the network
solver's warm start for a cold solve (private to :mod:`bimodal.strategies.network`).

The link QP, read as :class:`~bimodal.strategies.network._Net` reads it, is a single-origin
assignment in trucks/h, ``f_e = unit z_e``: an edge costs ``a_e f_e^2 / 2 + c_e f_e`` with
``a_e = p_e / unit^2`` and ``c_e = q_e / unit`` (its marginal cost ``a_e f_e + c_e``), every row
node takes ``b_v`` trucks/h, and with drones each destination k is a node of its own taking
``cap_k`` by one of two edges: from its road node (a truck arrival, ``y_k``, marginal cost
``q_k + s w``, s the budget row's sign and w its multiplier) or straight from the hub (by drone,
cost 0). That is a fixed-demand assignment from one origin, equilibrated here by Algorithm B
(Dial 2006) on one bush: the acyclic subgraph of the edges that lead away from the hub in the
order of the free-flow distances at first, then of the equilibrated costs (the drone and
arrival edges last; :meth:`_Bush.reorder`). Each pass computes every node's cheapest and
dearest used route in the bush (:func:`_labels`) and, node by node from the last, moves flow
from the dearest route's segment to the cheapest's, from where the two part, by one Newton
step on their cost difference (:func:`_shift`). The budget's multiplier w is found by a few
secant steps on ``s sum(y) - b``, and its last residual put on the arrivals nearest their
threshold (:func:`_meet_budget`, :func:`warm_flows`).

The result needs not be exact: the network solver takes only its face (which edges carry
flow, which arrivals are at 0, at cap or between) and polishes that exactly, falling back to
its interior point if the polish is not certified. Edges outside the last bush carry no
flow; the polish adds them where the optimum uses them.

Importing this module imports Numba; each kernel is compiled on its first call and cached
on disk (``cache=True``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

__all__ = ["WarmFlows", "warm_flows", "BUSH_PASSES", "BUSH_EDGES_PER_PASS", "BUSH_ROUNDS", "BUDGET_STEPS",
           "FLOW_EPS"]

#: Algorithm B passes at most per bush (each value of the budget multiplier has one):
#: BUSH_PASSES, or one per BUSH_EDGES_PER_PASS edges if more (10 on Chicago regional and the
#: 40k grid, 15 on the 200k grid, where 10 left its polish uncertified at gamma 0.5 and 1);
#: and the largest cost difference between a node's used routes that ends them early,
#: relative to the longest free-flow route's cost.
BUSH_PASSES = 10
BUSH_EDGES_PER_PASS = 13_000
BUSH_GAP = 0.0
#: Evaluations of the budget multiplier w (secant steps on the budget's residual) at most.
BUDGET_STEPS = 8
#: Flows below FLOW_EPS times the total demand count as none (round-off of the shifts).
FLOW_EPS = 1e-12
#: Bushes (the first, then rebuilt in the equilibrated order) where the budget does not bind;
#: where it binds, each of the multiplier's values is one.
BUSH_ROUNDS = 3


@dataclass(frozen=True)
class WarmFlows:
    """Approximate optimal flows of a one-hub link QP.

    Attributes
    ----------
    z : (ne,) float
        Edge flows in the layout's unit (``f / unit``).
    y : (ny,) float
        Truck arrivals, trucks/h (in ``[0, cap]``).
    pi : (nr,) float
        The rows' cheapest marginal cost by road from the hub (the conservation prices).
    w : float
        The budget multiplier used (0 without a budget or where it does not bind).
    passes : int
        Algorithm B passes done in all.
    """

    z: np.ndarray
    y: np.ndarray
    pi: np.ndarray
    w: float
    passes: int


# --------------------------------------------------------------------------------------
# the kernels
# --------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _labels(order, in_ptr, in_edge, tail, cost, f, lo, hi, pmin, pmax, feps):
    """Cheapest (``lo``, over every bush edge) and dearest (``hi``, over edges with a flow above
    ``feps``) route costs to every node in topological ``order`` (``order[0]`` the hub), and their
    last edges."""
    root = order[0]
    lo[root] = 0.0
    hi[root] = 0.0
    pmin[root] = -1
    pmax[root] = -1
    for k in range(1, order.size):
        j = order[k]
        lj = np.inf
        hj = -np.inf
        em = -1
        eh = -1
        for q in range(in_ptr[j], in_ptr[j + 1]):
            e = in_edge[q]
            i = tail[e]
            v = lo[i] + cost[e]
            if v < lj:
                lj = v
                em = e
            if f[e] > feps:
                v = hi[i] + cost[e]
                if v > hj:
                    hj = v
                    eh = e
        lo[j] = lj
        pmin[j] = em
        if eh < 0:
            hi[j] = lj
            pmax[j] = em
        else:
            hi[j] = hj
            pmax[j] = eh


@numba.njit(cache=True)
def _load_cheapest(order, tail, pmin, demand, f):
    """All demand on the cheapest routes (``pmin``'s tree): ``f`` set in place."""
    acc = demand.copy()
    f[:] = 0.0
    for k in range(order.size - 1, 0, -1):
        j = order[k]
        e = pmin[j]
        if e < 0 or acc[j] == 0.0:
            continue
        f[e] += acc[j]
        acc[tail[e]] += acc[j]


@numba.njit(cache=True)
def _shift(order, pos, tail, a, c, cost, f, pmin, pmax, tol, feps):
    """One Newton flow shift per node, from the last in ``order`` to the first: from the dearest
    used route's segment to the cheapest's, from where they part. Returns the largest cost
    difference met (the pass's gap). A flow left below ``feps`` (round-off) is set to 0."""
    gap = 0.0
    for k in range(order.size - 1, 0, -1):
        j = order[k]
        if pmax[j] == pmin[j] or pmax[j] < 0:
            continue
        # walk both routes back to where they part (the walker further on in the order moves)
        u = tail[pmax[j]]
        v = tail[pmin[j]]
        c_hi = cost[pmax[j]]
        d_hi = a[pmax[j]]
        f_hi = f[pmax[j]]
        c_lo = cost[pmin[j]]
        d_lo = a[pmin[j]]
        while u != v:
            if pos[u] > pos[v]:
                e = pmax[u]
                c_hi += cost[e]
                d_hi += a[e]
                if f[e] < f_hi:
                    f_hi = f[e]
                u = tail[e]
            else:
                e = pmin[v]
                c_lo += cost[e]
                d_lo += a[e]
                v = tail[e]
        diff = c_hi - c_lo
        if diff > gap:
            gap = diff
        if diff <= tol or f_hi <= feps:
            continue
        den = d_hi + d_lo
        dx = f_hi if den <= 0.0 else min(f_hi, diff / den)
        i = j
        while i != u:
            e = pmax[i]
            f[e] = f[e] - dx if f[e] - dx > feps else 0.0
            cost[e] = a[e] * f[e] + c[e]
            i = tail[e]
        i = j
        while i != u:
            e = pmin[i]
            f[e] += dx
            cost[e] = a[e] * f[e] + c[e]
            i = tail[e]
    return gap


@numba.njit(cache=True)
def _equilibrate(order, pos, in_ptr, in_edge, tail, a, c, f, lo, hi, pmin, pmax, passes, tol, stop, feps):
    """Algorithm B passes on ``f`` (in place), at most ``passes``, until the largest cost
    difference between a node's dearest used route and its cheapest is at most ``stop``; the
    labels of the result. Returns the passes done."""
    cost = a * f + c
    k = 0
    while k < passes:
        _labels(order, in_ptr, in_edge, tail, cost, f, lo, hi, pmin, pmax, feps)
        gap = _shift(order, pos, tail, a, c, cost, f, pmin, pmax, tol, feps)
        k += 1
        if gap <= stop:
            break
    _labels(order, in_ptr, in_edge, tail, cost, f, lo, hi, pmin, pmax, feps)
    return k


@numba.njit(cache=True)
def _meet_budget(order, tail, pmin, pmax, f, arrival, drone, cap, rank, change, feps):
    """Arrivals changed by ``change`` trucks/h in all (the budget's residual), one destination
    after another in ``rank`` (nearest its threshold first), each as far as its cap, its route's
    flows and its drone flow allow: along its cheapest route where trucks are added, its
    dearest used one where they are taken off. Returns what is left of ``change``."""
    root = order[0]
    for q in range(rank.size):
        if abs(change) <= feps:
            break
        k = rank[q]
        if change > 0.0:
            dx = min(change, cap[k] - f[arrival[k]], f[drone[k]])
            pred = pmin
        else:
            dx = -min(-change, f[arrival[k]])
            pred = pmax
            i = tail[arrival[k]]
            while i != root and dx < 0.0:  # the route's flows bound what can be taken off
                e = pred[i]
                if e < 0:
                    dx = 0.0
                    break
                dx = max(dx, -f[e])
                i = tail[e]
        if dx == 0.0:
            continue
        f[arrival[k]] += dx
        f[drone[k]] -= dx
        i = tail[arrival[k]]
        while i != root:
            e = pred[i]
            f[e] += dx
            i = tail[e]
        change -= dx
    return change


# --------------------------------------------------------------------------------------
# the bush and the budget multiplier
# --------------------------------------------------------------------------------------


@dataclass(eq=False)
class _Bush:
    """The bush's arrays: nodes are the rows, the hub (``nr``), then one per destination
    (with drones); edges are the layout's, then the arrival edges, then the drone edges. The
    order, and with it the bush's edges, changes (:meth:`reorder`)."""

    tail: np.ndarray
    head: np.ndarray
    a: np.ndarray        # marginal cost slope per edge (0 on the arrival and drone edges)
    c: np.ndarray        # marginal cost at zero flow (arrivals: q_k, without the budget's s w)
    demand: np.ndarray   # trucks/h taken at each node
    arrival: np.ndarray  # the arrival edges' ids
    n_road: int          # the rows and the hub (the destinations' own nodes come after)
    order: np.ndarray = None   # the bush's nodes reachable from the hub, topologically (the hub first)
    pos: np.ndarray = None     # each node's place in ``order``
    in_ptr: np.ndarray = None  # CSR by head over the bush's edges
    in_edge: np.ndarray = None

    def reorder(self, dist: np.ndarray, f: np.ndarray | None = None) -> bool:
        """The bush of the edges that lead forward in the order of ``dist`` over the road nodes
        (the hub first, unreachable nodes left out, the destinations' nodes last). With flows
        ``f``: only if every edge with flow leads forward (else the bush is kept; False)."""
        n_nodes = self.demand.size
        key = np.full(n_nodes, np.inf)
        key[:self.n_road] = dist
        fin = np.isfinite(key[:self.n_road])
        top = float(dist[fin].max()) if fin.any() else 0.0
        key[self.n_road - 1] = -np.inf  # the hub (index n_road - 1) first
        if n_nodes > self.n_road:
            key[self.n_road:] = np.where(np.isfinite(key[self.tail[self.arrival]]), top + 1.0, np.inf)
        order = np.argsort(key, kind="stable")
        order = order[np.isfinite(key[order]) | (order == self.n_road - 1)].astype(np.int64)
        pos = np.full(n_nodes, n_nodes, dtype=np.int64)
        pos[order] = np.arange(order.size)
        keep = (pos[self.tail] < pos[self.head]) & (pos[self.head] < n_nodes)
        if f is not None and np.any((f > 0.0) & ~keep):
            return False
        ids = np.flatnonzero(keep)
        ids = ids[np.argsort(self.head[ids], kind="stable")]
        in_ptr = np.zeros(n_nodes + 1, dtype=np.int64)
        np.cumsum(np.bincount(self.head[ids], minlength=n_nodes), out=in_ptr[1:])
        self.order, self.pos, self.in_ptr, self.in_edge = order, pos, in_ptr, ids.astype(np.int64)
        return True


def _bush_of(N) -> _Bush | None:
    """The first bush of a :class:`~bimodal.strategies.network._Net`, in the order of the free-flow
    distances (None if an edge costs less than 0 at zero flow, or there is none)."""
    nr, ne, ny, hub = N.nr, N.ne, N.yrow.size, N.nr
    if ne == 0 or np.any(N.qe < 0.0) or not np.all(N.p > 0.0):
        return None
    unit = float(N.unit)
    tr = np.where(N.tr >= 0, N.tr, hub).astype(np.int64)
    hr = N.hr.astype(np.int64)
    c_road = np.asarray(N.qe, dtype=float) / unit
    # free-flow distances; zero costs lifted a little so that every route's order is strict
    # (and scipy's graphs keep them: an explicit zero there is no edge)
    lift = 1e-9 * (1.0 + float(c_road.max(initial=0.0)))
    G = sp.csr_matrix((c_road + lift, (tr, hr)), shape=(nr + 1, nr + 1))
    d = csgraph.dijkstra(G, directed=True, indices=hub)
    n_nodes = nr + 1 + ny
    dest = nr + 1 + np.arange(ny)
    tail = np.concatenate([tr, N.yrow.astype(np.int64), np.full(ny, hub)])
    head = np.concatenate([hr, dest, dest])
    a = np.concatenate([np.asarray(N.p, dtype=float) / unit ** 2, np.zeros(2 * ny)])
    c = np.concatenate([c_road, np.asarray(N.qy, dtype=float), np.zeros(ny)])
    demand = np.zeros(n_nodes)
    demand[:nr] = np.asarray(N.b, dtype=float)
    demand[nr + 1:] = np.asarray(N.cap, dtype=float)
    demand[:nr + 1][~np.isfinite(d)] = 0.0
    if ny:
        demand[nr + 1:][~np.isfinite(d[N.yrow])] = 0.0
    B = _Bush(tail=tail, head=head, a=a, c=c, demand=demand, arrival=np.arange(ne, ne + ny), n_road=nr + 1)
    B.reorder(d)
    return B


def warm_flows(N, passes: int | None = None, budget_steps: int = BUDGET_STEPS,
               rounds: int = BUSH_ROUNDS) -> WarmFlows | None:
    """Approximate optimal flows of the link QP ``N`` (a ``_Net``) by Algorithm B on one bush.

    Parameters
    ----------
    N
        The link QP as the network solver reads it (:func:`~bimodal.strategies.network._network_of`).
    passes
        Algorithm B passes per bush (default: :data:`BUSH_PASSES`, more on large networks).
    budget_steps
        Values of the budget multiplier w tried at most (secant steps on the budget's residual
        ``s sum(y) - b``, from w = 0; bracketed once a sign change is seen).
    rounds
        Bushes where the budget does not bind (each value of w a binding budget tries is one):
        after each, the bush is rebuilt in the order of the equilibrated costs (edges that
        became shortcuts join, unused backward ones leave).

    Returns
    -------
    WarmFlows or None
        None where the bush is not defined (an edge of negative cost at zero flow, or no edge).
    """
    B = _bush_of(N)
    if B is None:
        return None
    if passes is None:
        passes = max(BUSH_PASSES, N.ne // BUSH_EDGES_PER_PASS)
    ne, ny, nr = N.ne, N.yrow.size, N.nr
    n_nodes = B.demand.size
    f = np.zeros(B.a.size)
    lo, hi = np.empty(n_nodes), np.empty(n_nodes)
    pmin, pmax = np.empty(n_nodes, dtype=np.int64), np.empty(n_nodes, dtype=np.int64)
    has_w = N.a is not None and not getattr(N, "pinned", False) and ny > 0
    s = float(N.a[0]) if has_w else 1.0
    scale = 1.0 + float(np.abs(B.c).max(initial=0.0))
    tol = 1e-12 * scale * (1.0 + float(n_nodes))
    feps = FLOW_EPS * (1.0 + float(B.demand.sum()))
    done = 0
    stop = 0.0  # the passes' stopping gap: BUSH_GAP times the longest free-flow route's cost

    def run(w: float, first: bool) -> float:
        nonlocal done, stop
        c = B.c.copy()
        c[B.arrival] += s * w
        if first:  # all on the free-flow cheapest routes
            _labels(B.order, B.in_ptr, B.in_edge, B.tail, c, f, lo, hi, pmin, pmax, feps)
            _load_cheapest(B.order, B.tail, pmin, B.demand, f)
            stop = BUSH_GAP * (1.0 + float(np.max(np.abs(lo[B.order]))))
        if not first:  # the bush rebuilt in the order of the equilibrated costs
            B.reorder(np.where(np.isfinite(lo[:nr + 1]), lo[:nr + 1], np.inf), f)
        done += _equilibrate(B.order, B.pos, B.in_ptr, B.in_edge, B.tail, B.a, c, f, lo, hi, pmin, pmax, passes,
                             tol, stop, feps)
        return s * float(f[B.arrival].sum()) - float(N.b_ineq) if has_w else 0.0

    w = 0.0
    g = run(w, True)
    if not (has_w and g > 1e-9 * (1.0 + abs(float(N.b_ineq)))):
        for _ in range(rounds - 1):  # no binding budget: the bush rebuilt and equilibrated again
            g = run(w, False)
    if has_w and g > 1e-9 * (1.0 + abs(float(N.b_ineq))):
        # the budget binds: w > 0 with g(w) = 0 (g falls as w grows); the first guess from the
        # arrivals' reduced costs at w = 0, then the secant (Illinois' regula falsi once
        # bracketed: the end kept twice has its residual halved)
        r = lo[N.yrow] + np.asarray(N.qy)
        w_lo, g_lo, w_hi, g_hi = 0.0, g, np.inf, -np.inf
        q_scale = 1.0 + float(np.abs(np.asarray(N.qy)).max(initial=0.0))
        w = _need_w(r, np.asarray(N.cap), s, g)
        if not w > 1e-6 * q_scale:  # (the arrivals that move are between 0 and cap already)
            w = q_scale
        side, w_prev, g_prev = 0, 0.0, g
        best = (abs(g), 0.0, f.copy(), lo.copy(), pmin.copy(), pmax.copy(), g)
        for _ in range(budget_steps - 1):
            g = run(w, False)
            if abs(g) < best[0]:  # (bushes of a few passes: g need not fall steadily)
                best = (abs(g), w, f.copy(), lo.copy(), pmin.copy(), pmax.copy(), g)
            if abs(g) <= 1e-9 * (1.0 + abs(float(N.b_ineq))):
                break
            if g > 0.0:
                if side == 1 and np.isfinite(w_hi):
                    g_hi *= 0.5
                w_lo, g_lo, side = w, g, 1
            else:
                if side == -1:
                    g_lo *= 0.5
                w_hi, g_hi, side = w, g, -1
            if np.isfinite(w_hi):
                w_new = w_lo + (w_hi - w_lo) * g_lo / (g_lo - g_hi)
                w = w_new if w_lo < w_new < w_hi else 0.5 * (w_lo + w_hi)
            else:  # not bracketed yet (g > 0): the secant through the last two points, at most 4 w
                w_new = w + (w - w_prev) * g / (g_prev - g) if g_prev > g else 4.0 * w
                w_prev, g_prev = w, g
                w = min(max(w_new, w), 4.0 * w)
        # the flows of the w that came nearest the budget
        _, w, f[:], lo[:], pmin[:], pmax[:], g = best
    if has_w and w > 0.0:
        # the budget met exactly by the arrivals nearest their threshold (the equilibrium at
        # w leaves their share open: their reduced cost is about zero), so that the face has
        # the arrivals between 0 and cap that fix w
        r = np.abs(lo[N.yrow] + np.asarray(N.qy) + s * w)
        _meet_budget(B.order, B.tail, pmin, pmax, f, B.arrival, B.arrival + ny,
                     np.asarray(N.cap, dtype=float), np.argsort(r), -s * g, feps)
    z = f[:ne] / float(N.unit)
    y = np.clip(f[B.arrival], 0.0, np.asarray(N.cap)) if ny else np.zeros(0)
    pi = np.where(np.isfinite(lo[:nr]), lo[:nr], 0.0)
    return WarmFlows(z=z, y=y, pi=pi, w=w if has_w else 0.0, passes=done)


def _need_w(r: np.ndarray, cap: np.ndarray, s: float, excess: float) -> float:
    """The budget multiplier that, at fixed route costs, turns ``excess`` trucks/h of arrivals
    (``s sum(y) - b``) away: arrivals leave, cheapest-to-lose first, as ``s w`` passes their
    reduced cost ``-r = -(pi + q)``."""
    if s > 0:  # too many trucks: w > 0 raises their cost; arrivals with r < 0 leave at w = -r
        t = -r[r < 0.0]
        k = cap[r < 0.0]
    else:      # too few: w > 0 lowers their cost; arrivals with r > 0 come at w = r
        t = r[r > 0.0]
        k = cap[r > 0.0]
    if t.size == 0:
        return 0.0
    o = np.argsort(t)
    reached = np.cumsum(k[o]) >= excess
    i = int(np.argmax(reached)) if reached.any() else t.size - 1
    return float(t[o][i])
