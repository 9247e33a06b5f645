"""Warm-started sweeps of the link form: solve over a subset of edges, prove it optimal.

An interior-point method such as Clarabel cannot be warm-started itself; this strategy
shrinks its problem instead: the QP over the edges a neighbouring solution used (plus the
cheapest routes), with a shortest-path certificate that the result is optimal over all
edges (:func:`solve_on_edges`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.sparse as sp

from .._arrays import unique
from ..errors import InfeasibleError, SolverError
from ..layouts import LinkLayout
from ..problem import DeliveryProblem
from ..reach import truck_edges
from ..solvers import QPSolution, restrict_qp, solve_qp
from .base import Inner, SolveContext, Solved, checked

__all__ = ["EdgeSubset", "solve_on_edges", "CERTIFICATE_RTOL"]


class EdgeSubset:
    """Link layout, gamma > 0, drones, and an edge hint: the certified edge-subset solve.

    Declines (None) when the certificate fails after a few rounds of adding edges; the
    problem is then solved in full by the next strategy.
    """

    name = "edge-subset"

    def applies(self, problem: DeliveryProblem, ctx: SolveContext) -> bool:
        # (its certificate, detours that lower a node's marginal cost, knows no truck bounds)
        return (ctx.warm is not None and ctx.warm.edge_hint is not None and not problem.qp.has_cones
                and problem.truck_bounds is None)

    def solve(self, problem: DeliveryProblem, ctx: SolveContext, inner: Inner) -> Solved | None:
        t0 = time.perf_counter()
        sol = solve_on_edges(problem, ctx.warm.edge_hint, ctx)
        if sol is None:
            return None
        return Solved(problem=problem, z=sol.z, runs=(sol,), strategy=self.name, seconds=time.perf_counter() - t0)


#: Relative tolerance of the optimality certificate of a restricted link-form solve: a
#: detour must lower a node's marginal cost by more than this share of the largest one.
CERTIFICATE_RTOL = 1e-7


def _edge_costs(problem: DeliveryProblem, z: np.ndarray) -> np.ndarray:
    """Marginal cost of one more truck on every edge at z (QP units: seconds): p_e x_e + q_e."""
    T, s = problem.terms, problem.objective_scale
    x = problem.layout.x_of_z @ z
    return (T.p_x * x + T.q_x) * s


def solve_on_edges(problem: DeliveryProblem, hint: np.ndarray, ctx: SolveContext,
                   max_rounds: int = 4) -> QPSolution | None:
    """The link form solved over a subset of edges, proved optimal for all of them.

    The QP is restricted to the edges of ``hint`` (for instance the previous gamma's
    support) plus a free-flow shortest-path tree to every destination, all other x_e = 0.
    With c_e = p_e x_e + q_e > 0 the marginal cost of one more truck on e at the
    restricted optimum x, the shortest-path distances d_S within the subset are dual
    potentials of the restricted problem (trucks use only cheapest marginal routes, and
    the arrivals' conditions hold for them). If the distances d over *all* edges are no
    smaller (to a relative :data:`CERTIFICATE_RTOL`), d is a dual for the full problem:
    every omitted edge has reduced cost c_e + d_tail - d_head >= 0, so x satisfies the
    full KKT conditions and is its optimum. Otherwise the cheaper routes are added and
    the solve repeated. Returns the solution as one over ``problem.qp``, or None
    (after ``max_rounds``, or for the path form / gamma = 0) to let the caller solve in full.
    """
    layout = problem.layout
    if not isinstance(layout, LinkLayout) or problem.gamma == 0.0 or not problem.drones:
        return None
    what = ctx.describe(problem)
    sc = problem.scenario
    net = sc.network
    n = net.n_nodes
    usable = truck_edges(sc)
    # a free-flow shortest-path tree keeps every destination reachable in the subset
    e_all = np.flatnonzero(usable)
    w = problem.weights[e_all, 0] + 1e-12
    G = sp.csr_matrix((w, (net.tail[e_all], net.head[e_all])), shape=(n, n))
    _, pred = sp.csgraph.dijkstra(G, indices=sc.hub, return_predecessors=True)
    # edge lookup by (tail, head); parallel edges: any one will do for adding routes
    key = net.tail[e_all].astype(np.int64) * n + net.head[e_all]
    order = np.argsort(key, kind="stable")
    skey, sedge = key[order], e_all[order]

    def edges_between(t: np.ndarray, h: np.ndarray) -> np.ndarray:
        return sedge[np.searchsorted(skey, t.astype(np.int64) * n + h)]

    S = (np.asarray(hint) > 0) & usable

    def add_routes(to: np.ndarray, pred: np.ndarray) -> None:
        """Add the tree edges on the routes from the hub to the nodes ``to``."""
        seen = np.zeros(n, dtype=bool)
        frontier = unique(to)
        while frontier.size:
            p_ = pred[frontier]
            frontier = frontier[p_ >= 0]
            p_ = p_[p_ >= 0]
            S[edges_between(p_, frontier)] = True
            seen[frontier] = True
            frontier = unique(p_[~seen[p_]])

    dests = np.flatnonzero(problem.reachable & (sc.demand_parcels_h > 0))
    hint_a = np.asarray(hint)
    if hint_a.dtype == bool:
        add_routes(dests, pred)
    else:
        # flows of a neighbouring solution: also the cheapest marginal routes at those flows
        # under this problem's costs, and the edges nearly as cheap (reduced cost below 5%
        # of the median edge cost), which is where this gamma's flows move to
        z_h = layout.z_of(np.where(usable, hint_a, 0.0), np.zeros(n))
        c_h = _edge_costs(problem, z_h)[e_all]
        if np.all(c_h > 0):
            Gh = sp.csr_matrix((c_h, (net.tail[e_all], net.head[e_all])), shape=(n, n))
            d_h, pred_h = sp.csgraph.dijkstra(Gh, indices=sc.hub, return_predecessors=True)
            add_routes(dests, pred_h)
            rc = c_h + d_h[net.tail[e_all]] - d_h[net.head[e_all]]
            S[e_all[rc <= 5e-2 * float(np.median(c_h))]] = True
        else:
            add_routes(dests, pred)
    x_cols = np.asarray(layout.x_of_z.sum(axis=0)).ravel() > 0
    for _ in range(max_rounds):
        free = (layout.x_of_z.T @ S.astype(float) > 0) | ~x_cols  # chosen edges and every y
        sub = restrict_qp(problem.qp, free, np.zeros(problem.qp.n)).qp
        try:
            sol = checked(solve_qp(sub, solver=ctx.solver, settings=ctx.settings_for(problem)), ctx.solver,
                          what + " (edge subset)")
        except (SolverError, InfeasibleError):
            return None
        z = np.zeros(problem.qp.n)
        z[free] = sol.z
        c = _edge_costs(problem, z)[e_all]
        if np.any(c <= 0):
            return None
        in_S = S[e_all]
        GS = sp.csr_matrix((c[in_S], (net.tail[e_all][in_S], net.head[e_all][in_S])), shape=(n, n))
        GF = sp.csr_matrix((c, (net.tail[e_all], net.head[e_all])), shape=(n, n))
        d_S = sp.csgraph.dijkstra(GS, indices=sc.hub)
        d_F, pr = sp.csgraph.dijkstra(GF, indices=sc.hub, return_predecessors=True)
        reached = np.flatnonzero(np.isfinite(d_S))
        tol = CERTIFICATE_RTOL * float(d_S[reached].max(initial=0.0))
        bad = reached[d_F[reached] < d_S[reached] - tol]
        if bad.size == 0:
            # the certificate makes the subset's multipliers those of the full problem; the
            # inequality rows (the budget) are all kept (every arrival is free), so their
            # duals carry over; equality rows and bounds were cut down and are not reported
            same_rows = sub.n_ineq == problem.qp.n_ineq
            return dataclasses.replace(sol, z=z, objective=problem.qp.objective(z),
                                       primal_residual=problem.qp.primal_residual(z), dual_eq=None,
                                       dual_ineq=sol.dual_ineq if same_rows else None, dual_bounds=None)
        add_routes(bad, pr)  # the cheaper routes: full shortest-path tree edges to those nodes
    return None
