"""Approximate optimal flows of the one-hub link QP by bush equilibration (compiled): the network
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

The passes' kernels are compiled at install (:mod:`._bush`, Cython): where that module was
not built (no C compiler), importing this one fails, and the network solver solves cold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

# the compiled kernels (Cython, built at install; without them this module does not import)
from ._bush import equilibrate as _equilibrate
from ._bush import labels as _labels
from ._bush import load_cheapest as _load_cheapest
from ._bush import meet_budget as _meet_budget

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
#: where it binds, each of the multiplier's values is one (so at most as many as BUDGET_STEPS
#: there too). With 3, Chicago regional under the paper's latency model (its budget does not
#: bind) left 142 of the optimum's 8,544 used edges out of the face and the polish was not
#: certified at gamma 0.1, 0.5 and 1 (then the interior point: 0.29-0.32 s CPU in all); with 8,
#: 1-2 polish steps and 0.10-0.11 s (a scratch script, session 9).
BUSH_ROUNDS = 8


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
    by_head: np.ndarray  # every edge's id, sorted by head (stably): the bush's CSR is its part that leads forward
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
        ids = self.by_head[keep[self.by_head]]  # (by head, then id: no sort per bush)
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
    B = _Bush(tail=tail, head=head, a=a, c=c, demand=demand, arrival=np.arange(ne, ne + ny), n_road=nr + 1,
              by_head=np.argsort(head, kind="stable").astype(np.int64))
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
    # (nodes the bush does not reach keep these: no cost, no route)
    lo, hi = np.full(n_nodes, np.inf), np.full(n_nodes, -np.inf)
    pmin, pmax = np.full(n_nodes, -1, dtype=np.int64), np.full(n_nodes, -1, dtype=np.int64)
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
                     np.ascontiguousarray(N.cap, dtype=float), np.argsort(r), -s * g, feps)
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
