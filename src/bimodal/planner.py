"""Problem -> solution: solve, verify, break gamma = 0 ties, and build the :class:`Plan`.

:func:`solve_problem` takes an assembled :class:`~bimodal.problem.DeliveryProblem`;
:func:`plan` builds and solves in one call. Neither modifies its inputs.
"""

from __future__ import annotations

import dataclasses
import os
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import scipy.sparse as sp

from .decomposition import PathFlows, decompose_flows
from .errors import InfeasibleError, SolverError
from .latency import LatencyModel
from .paths import PathSet
from .problem import DeliveryProblem, SocietalOptimum, build_problem, least_societal_latency, truck_edges
from .results import Plan, compute_metrics
from .scenario import Scenario
from .solvers import QP, QPSolution, QPWorkspace, solve_qp

__all__ = ["plan", "solve_problem", "run_grid", "verify", "Verification", "TIE_BREAK_RTOL", "LINK_SETTINGS"]

TIE_BREAK_RTOL = 1e-9  # SPEC section 5: societal latency optimal to a relative 1e-9

#: Link-form backend settings used unless the caller overrides them. Clarabel's iterative
#: refinement of every KKT solve costs about a third of its time on the city networks and
#: changes neither the iteration count nor the verified solution there (the tolerances stay
#: the defaults). The path form keeps it: its fixed-flow problems need the refinement.
LINK_SETTINGS: dict[str, dict[str, Any]] = {"clarabel": {"iterative_refinement_enable": False}}


def _x_unit(solver: str) -> float | None:
    """Link-form flow unit for ``solver``: the default (total truck rate) for Clarabel, 1 veh/h
    for backends with absolute tolerances."""
    return None if solver == "clarabel" else 1.0


def _settings(solver: str, settings: Mapping[str, Any] | None, formulation: str) -> dict[str, Any]:
    base = LINK_SETTINGS.get(solver, {}) if formulation == "link" else {}
    return {**base, **(settings or {})}


@dataclass(frozen=True)
class Verification:
    """Largest violations of a plan's constraints, in the constraints' own units."""

    min_flow_veh_h: float        # most negative x (before clipping round-off)
    min_truck_arrivals: float    # most negative y
    max_over_demand_parcels_h: float  # largest m*y_v - d_v
    max_drone_shortfall_parcels_h: float  # without drones: largest |d_v - m*y_v|
    max_conservation_trucks_h: float  # largest |inflow - outflow - y_v| at v != hub
    budget_excess_usd_h: float   # C - C0 (<= 0 when within budget)
    blocked_flow_veh_h: float    # flow on edges trucks may not use
    tolerance: float             # trucks/h
    tolerance_parcels_h: float   # the same tolerance in parcels/h (x m)
    tolerance_usd_h: float       # and in $/h (x the dearer of a truck and m drones)

    @property
    def ok(self) -> bool:
        t = self.tolerance
        return (
            self.min_flow_veh_h >= -t
            and self.min_truck_arrivals >= -t
            and self.max_over_demand_parcels_h <= self.tolerance_parcels_h
            and self.max_drone_shortfall_parcels_h <= self.tolerance_parcels_h
            and self.max_conservation_trucks_h <= t
            and self.budget_excess_usd_h <= self.tolerance_usd_h
            and self.blocked_flow_veh_h <= t
        )

    def worst(self) -> str:
        items = {k: v for k, v in self.__dict__.items() if not k.startswith("tolerance")}
        return ", ".join(f"{k}={v:.3g}" for k, v in items.items())


def plan(
    scenario: Scenario,
    latency_model: LatencyModel,
    *,
    gamma: float,
    drones: bool = True,
    formulation: str | None = None,
    max_path_edges: int | None = None,
    k_shortest: int | None = None,
    budget_usd_h: float | None = None,
    solver: str = "clarabel",
    settings: Mapping[str, Any] | None = None,
    paths: PathSet | None = None,
) -> Plan:
    """Build and solve one instance; see :func:`~bimodal.problem.build_problem` for the arguments."""
    problem = build_problem(
        scenario, latency_model, gamma=gamma, drones=drones, formulation=formulation,
        max_path_edges=max_path_edges, k_shortest=k_shortest, budget_usd_h=budget_usd_h, paths=paths,
        x_unit_veh_h=_x_unit(solver),
    )
    return solve_problem(problem, solver=solver, settings=settings)


def _tolerance(problem: DeliveryProblem) -> float:
    # absolute tolerance in trucks/h, relative to the largest possible truck flow
    total_trucks = problem.scenario.total_demand_parcels_h / problem.scenario.parcels_per_truck
    return 1e-5 * max(1.0, total_trucks)


def verify(problem: DeliveryProblem, x: np.ndarray, y: np.ndarray) -> Verification:
    """Check bounds, conservation, demand and budget of edge flows x and arrivals y."""
    sc = problem.scenario
    net = sc.network
    m, d = sc.parcels_per_truck, sc.demand_parcels_h
    keep = np.ones(net.n_nodes, dtype=bool)
    keep[sc.hub] = False
    cons = (net.incidence @ x - y)[keep]
    dR = m * y
    cost = sc.truck_cost_usd_h * y.sum() + sc.drone_cost_usd_h * (d - dR).sum()
    blocked = ~net.truck_usable(sc.hub)
    t = _tolerance(problem)
    return Verification(
        min_flow_veh_h=float(x.min(initial=0.0)),
        min_truck_arrivals=float(y.min(initial=0.0)),
        max_over_demand_parcels_h=float((dR - d).max(initial=0.0)),
        max_drone_shortfall_parcels_h=0.0 if problem.drones else float(np.abs(d - dR).max(initial=0.0)),
        max_conservation_trucks_h=float(np.abs(cons).max(initial=0.0)),
        budget_excess_usd_h=float(cost - sc.budget_usd_h) if problem.drones else 0.0,
        blocked_flow_veh_h=float(np.abs(x[blocked]).max(initial=0.0)),
        tolerance=t,
        tolerance_parcels_h=t * m,
        tolerance_usd_h=t * max(sc.truck_cost_usd_h, m * sc.drone_cost_usd_h),
    )


def _found(sol: QPSolution, solver: str, what: str) -> QPSolution:
    """``sol`` if the solver found a solution, else the matching error."""
    if sol.status == "infeasible":
        raise InfeasibleError(f"{what}: the solver {solver} reports the problem infeasible")
    if not sol.found:
        raise SolverError(f"{what}: solver {solver} ended with status {sol.status!r} (iterations {sol.iterations})")
    return sol


def _solve_in_workspace(problem: DeliveryProblem, ws: QPWorkspace, what: str) -> QPSolution:
    qp = problem.qp
    sol = _found(ws.solve(P=qp.P, q=qp.q, warm_start=True), ws.solver, what)
    # the workspace keeps the first problem's constant: report this problem's objective
    return dataclasses.replace(sol, objective=qp.objective(sol.z))


def _solve_checked(qp: QP, solver: str, settings, what: str) -> QPSolution:
    return _found(solve_qp(qp, solver=solver, settings=settings), solver, what)


def solve_problem(
    problem: DeliveryProblem,
    *,
    solver: str = "clarabel",
    settings: Mapping[str, Any] | None = None,
    tie_break: bool = True,
    workspace: QPWorkspace | None = None,
    edge_hint: np.ndarray | None = None,
) -> Plan:
    """Solve an assembled problem, verify the solution and return the :class:`Plan`.

    A path form built as ``"link-relaxation"`` (the default for the full path set P_K) is
    solved through its link relaxation and kept only with a certificate of optimality for
    P_K (:func:`_solve_path_by_relaxation`), else in its hop-layered form.

    At gamma = 0 the optimum can be a face on which parcel latency varies; with
    ``tie_break`` a second solve returns the least parcel latency among the solutions whose
    societal latency is optimal to a relative :data:`TIE_BREAK_RTOL` (SPEC section 5).
    In the link form the gamma = 0 optimum is found exactly by shortest paths
    (:func:`~bimodal.problem.least_societal_latency`) and the tie-break minimises parcel
    latency over its optimal face.

    Parameters
    ----------
    workspace
        A :class:`~bimodal.solvers.QPWorkspace` set up on a problem with the same
        constraints (``problem`` comes from :meth:`DeliveryProblem.with_gamma` of it): the
        main solve then updates P and q in place, keeping the backend's setup, and starts
        from the previous solution where the backend can (OSQP).
    edge_hint
        Link form, gamma > 0, with drones: the edge flows of a neighbouring solution (e.g.
        the previous gamma's), or a boolean mask of edges likely to carry trucks. The QP is solved over those edges (plus a
        shortest-path tree) and the result proved optimal for all edges by a
        shortest-path check of the duals (:func:`_solve_on_edges`); if the proof fails
        after a few rounds of adding edges, the full problem is solved.

    Raises
    ------
    InfeasibleError
        The solver proves infeasibility.
    SolverError
        The solver fails, or its solution fails verification.
    """
    if problem.path_hessian == "link-relaxation":
        return _solve_path_by_relaxation(problem, solver=solver, settings=settings, tie_break=tie_break)
    what = f"gamma={problem.gamma:g}, drones={'on' if problem.drones else 'off'}, {problem.formulation} form"
    t0 = time.perf_counter()
    settings = _settings(solver, settings, problem.formulation)
    if tie_break and problem.gamma == 0.0 and problem.formulation == "link":
        # gamma = 0 is linear and, in the link form, a shortest-path problem: solve it
        # exactly (no interior-point method, for which this degenerate LP is slow) and
        # then the tie-break QP
        sol, face = _exact_societal_optimum(problem)
    elif edge_hint is not None and (sub := _solve_on_edges(problem, edge_hint, solver, settings, what)) is not None:
        sol, face = sub, None
    elif workspace is not None:
        sol, face = _solve_in_workspace(problem, workspace, what), None
    else:
        sol, face = _solve_checked(problem.qp, solver, settings, what), None
    solutions = [sol]
    z = sol.z
    if tie_break and problem.gamma == 0.0:
        tb = None
        if face is not None:  # least parcel latency over the optimal face itself
            z, tb = _face_tie_break(problem, z, face, solver, settings, what)
        if tb is None:
            z, tb = _tie_break(problem, z, solver, settings, what)
        if tb is not None:
            solutions.append(tb)
    solve_seconds = time.perf_counter() - t0

    x, y = problem.split(z)
    check = verify(problem, x, y)
    if not check.ok:
        raise SolverError(f"{what}: solver {solver} returned a solution that fails verification: {check.worst()}")
    # clip round-off below the verification tolerance so that reports never show -1e-12 trucks
    snap = check.tolerance * 1e-3
    x = np.where(x <= snap, 0.0, x)
    y = np.where(y <= snap, 0.0, np.minimum(y, problem.scenario.demand_parcels_h / problem.scenario.parcels_per_truck))
    if problem.f_of_z is not None:
        f = np.maximum(problem.f_of_z @ z, 0.0)
        used = f > check.tolerance * 1e-3
        sub = problem.paths.subset(np.flatnonzero(used))
        fu = f[used]
        resid = float(np.abs(sub.edge_incidence() @ fu - x).max(initial=0.0))
        path_flows = PathFlows(paths=sub, flow_veh_h=fu, cycle_flow_cancelled_veh_h=0.0, residual_max=resid)
    else:
        # decompose the arrivals implied by x itself, so that solver round-off in y cannot
        # break conservation
        net, hub = problem.scenario.network, problem.scenario.hub
        y_x = np.maximum(net.incidence @ x, 0.0)
        y_x[hub] = 0.0
        if problem.path_hessian == "hop-layered":
            from .hops import decompose_hop_flows

            path_flows = decompose_hop_flows(problem, z)
        else:
            path_flows = decompose_flows(net, hub, x, y_x)
        # Report the flows the paths carry: they differ from the solver's x and y only by
        # its round-off (conservation holds to its tolerance, tiny cycles may be left), and
        # then paths, x and y agree exactly and conservation holds to floating point.
        x = path_flows.edge_flow_veh_h()
        y = path_flows.end_flow()
        y[hub] = 0.0
        check = verify(problem, x, y)
        if not check.ok:
            raise SolverError(f"{what}: the decomposed flows fail verification: {check.worst()}")
        path_flows = dataclasses.replace(path_flows, residual_max=0.0, cycle_edge_flow_veh_h=None)
    metrics = compute_metrics(problem.scenario, problem.weights, x, y, gamma=problem.gamma)
    qp_objective_h = problem.qp.objective(z) / problem.objective_scale
    return Plan(
        problem=problem,
        x_veh_h=x,
        y_trucks_h=y,
        metrics=metrics,
        path_flows=path_flows,
        solver=solver,
        solutions=tuple(solutions),
        verification=check,
        qp_objective_h=qp_objective_h,
        build_seconds=problem.build_seconds,
        solve_seconds=solve_seconds,
    )


def _solve_path_by_relaxation(problem: DeliveryProblem, *, solver: str, settings, tie_break: bool) -> Plan:
    """The path-form optimum over P_K through its link relaxation, with a certificate.

    P_K's feasible flows are a subset of the link form's, so the link optimum is a lower
    bound; if its decomposition uses only paths of at most K edges (it never passes a zone
    and starts at the hub), those paths are in P_K and carry a path-form solution with the
    same objective: it is the path-form optimum (and, at gamma = 0, the link form's least
    parcel latency over a face that contains the path form's is also the path form's).
    Otherwise the hop-layered path form (same optimum as P_K's path variables) is solved.
    """
    view = dataclasses.replace(problem, formulation="link", path_hessian=None, paths=None, max_path_edges=None)
    lp = solve_problem(view, solver=solver, settings=settings, tie_break=tie_break)
    if lp.path_flows.paths.lengths().max(initial=0) <= problem.max_path_edges:
        return dataclasses.replace(lp, problem=problem)
    hop = build_problem(problem.scenario, problem.latency_model, gamma=problem.gamma, drones=problem.drones,
                        formulation="path", max_path_edges=problem.max_path_edges, paths=None,
                        path_hessian="hop-layered")
    plan_ = solve_problem(hop, solver=solver, settings=settings, tie_break=tie_break)
    return dataclasses.replace(plan_, build_seconds=plan_.build_seconds + problem.build_seconds,
                               solve_seconds=plan_.solve_seconds + lp.solve_seconds)


def _exact_societal_optimum(problem: DeliveryProblem) -> tuple[QPSolution, SocietalOptimum]:
    """The gamma = 0 optimum of the link form by shortest paths, as a :class:`QPSolution`."""
    t0 = time.perf_counter()
    opt = least_societal_latency(problem)
    qp, z = problem.qp, opt.z
    sol = QPSolution(
        solver="shortest-paths", status="optimal", z=z, objective=qp.objective(z),
        primal_residual=qp.primal_residual(z), dual_residual=None, duality_gap=None, iterations=None,
        setup_seconds=0.0, solve_seconds=time.perf_counter() - t0, backend_status="exact",
    )
    return sol, opt


def _restrict(qp: QP, free: np.ndarray, values: np.ndarray, extra_eq: tuple | None = None,
              kept_rows: list | None = None) -> QP:
    """``qp`` with the variables outside ``free`` fixed at ``values`` and eliminated.

    Rows left without a free variable are dropped (they hold at the fixed values).
    ``extra_eq = (row, rhs)`` adds one equality row over the full z. If ``kept_rows`` is a
    list, the mask of the equality rows of ``qp`` that were kept is appended to it.
    """
    f, c = np.flatnonzero(free), np.flatnonzero(~free)
    v = values[c]
    P = qp.P.tocsc()
    Pf = P[:, f].tocsr()
    P_ff = Pf[f]
    q = qp.q[f] + P[:, c].tocsr()[f] @ v
    const = qp.constant + float(qp.q[c] @ v) + 0.5 * float(v @ (P[:, c].tocsr()[c] @ v))

    def rows(A, b):
        if A is None:
            return None, None
        Ac = A.tocsc()
        Af = Ac[:, f].tocsr()
        bf = b - Ac[:, c] @ v
        keep = np.diff(Af.indptr) > 0
        return (Af[keep], bf[keep]) if keep.any() else (None, None)

    A_eq, b_eq = rows(qp.A_eq, qp.b_eq)
    if kept_rows is not None:
        kept_rows.append(np.diff(qp.A_eq.tocsc()[:, f].tocsr().indptr) > 0 if qp.n_eq else np.zeros(0, bool))
    if extra_eq is not None:
        Ae, be = rows(extra_eq[0], extra_eq[1])
        if Ae is not None:
            A_eq = Ae if A_eq is None else sp.vstack([A_eq, Ae], format="csr")
            b_eq = be if b_eq is None else np.concatenate([b_eq, be])
    A_ineq, b_ineq = rows(qp.A_ineq, qp.b_ineq)
    return QP(P=P_ff, q=q, constant=const, A_eq=A_eq, b_eq=b_eq, A_ineq=A_ineq, b_ineq=b_ineq,
              lb=None if qp.lb is None else qp.lb[f], ub=None if qp.ub is None else qp.ub[f])


#: Relative tolerance of the optimality certificate of a restricted link-form solve: a
#: detour must lower a node's marginal cost by more than this share of the largest one.
CERTIFICATE_RTOL = 1e-7


def _edge_costs(problem: DeliveryProblem, z: np.ndarray) -> np.ndarray:
    """Marginal cost of one more truck on every edge at z (QP units: seconds): p_e x_e + q_e."""
    T, s = problem.terms, problem.objective_scale
    x = problem.x_of_z @ z
    return (T.p_x * x + T.q_x) * s


def _solve_on_edges(problem: DeliveryProblem, hint: np.ndarray, solver: str, settings, what: str,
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
    if problem.formulation != "link" or problem.gamma == 0.0 or not problem.drones:
        return None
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
        frontier = np.unique(to)
        while frontier.size:
            p_ = pred[frontier]
            frontier = frontier[p_ >= 0]
            p_ = p_[p_ >= 0]
            S[edges_between(p_, frontier)] = True
            seen[frontier] = True
            frontier = np.unique(p_[~seen[p_]])

    dests = np.flatnonzero(problem.reachable & (sc.demand_parcels_h > 0))
    hint_a = np.asarray(hint)
    if hint_a.dtype == bool:
        add_routes(dests, pred)
    else:
        # flows of a neighbouring solution: also the cheapest marginal routes at those flows
        # under this problem's costs, and the edges nearly as cheap (reduced cost below 5%
        # of the median edge cost), which is where this gamma's flows move to
        z_h = problem.z_of(np.where(usable, hint_a, 0.0), np.zeros(n))
        c_h = _edge_costs(problem, z_h)[e_all]
        if np.all(c_h > 0):
            Gh = sp.csr_matrix((c_h, (net.tail[e_all], net.head[e_all])), shape=(n, n))
            d_h, pred_h = sp.csgraph.dijkstra(Gh, indices=sc.hub, return_predecessors=True)
            add_routes(dests, pred_h)
            rc = c_h + d_h[net.tail[e_all]] - d_h[net.head[e_all]]
            S[e_all[rc <= 5e-2 * float(np.median(c_h))]] = True
        else:
            add_routes(dests, pred)
    row_nodes = problem.info["row_nodes"]
    x_cols = np.asarray(problem.x_of_z.sum(axis=0)).ravel() > 0
    for _ in range(max_rounds):
        free = (problem.x_of_z.T @ S.astype(float) > 0) | ~x_cols  # chosen edges and every y
        kept: list = []
        sub = _restrict(problem.qp, free, np.zeros(problem.qp.n), kept_rows=kept)
        try:
            sol = _solve_checked(sub, solver, settings, what + " (edge subset)")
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
            return dataclasses.replace(sol, z=z, objective=problem.qp.objective(z),
                                       primal_residual=problem.qp.primal_residual(z),
                                       dual_eq=None, dual_ineq=None, dual_bounds=None)
        add_routes(bad, pr)  # the cheaper routes: full shortest-path tree edges to those nodes
    return None


def _face_tie_break(problem: DeliveryProblem, z: np.ndarray, face: SocietalOptimum, solver: str, settings,
                    what: str):
    """Least parcel latency over the exact optimal face of the societal latency (gamma = 0).

    Every point of the face has the optimal societal latency, so no LS row is needed (that
    row makes the full tie-break QP degenerate and slow for interior-point methods).
    Returns ``(z, solution)`` or ``(z, None)`` if the solve fails.
    """
    qp = problem.with_gamma(1.0).qp
    extra = None
    if face.budget_equality and qp.A_ineq is not None:
        extra = (qp.A_ineq[:1], qp.b_ineq[:1])  # the budget row binds: sum y at its minimum
    sub = _restrict(qp, face.face_free, face.face_fixed, extra)
    try:
        sol = _solve_checked(sub, solver, settings, what + " (tie-break on the optimal face)")
    except (SolverError, InfeasibleError):
        return z, None
    z2 = np.array(face.face_fixed, dtype=float)
    z2[face.face_free] = sol.z
    T = problem.terms
    ls2 = float(T.ls_x @ (problem.x_of_z @ z2)) + T.ls_const
    if ls2 > face.ls_h * (1.0 + TIE_BREAK_RTOL) + 1e-15:
        return z, None
    return z2, sol


def _tie_break(problem: DeliveryProblem, z: np.ndarray, solver: str, settings, what: str):
    """Least parcel latency subject to societal latency <= (1 + rtol) * optimum (gamma = 0).

    Returns ``(z, solution)``, or ``(z, None)`` when the refinement fails and the first
    optimum stands.
    """
    T = problem.terms
    x_map = problem.x_of_z
    # LS(z) = ls_row z + ls_const  (hours)
    ls_row = sp.csr_matrix(np.asarray(x_map.T @ T.ls_x).reshape(1, -1))
    ls_opt = float((ls_row @ z)[0]) + T.ls_const
    rhs = ls_opt * (1.0 + TIE_BREAK_RTOL) - T.ls_const
    # the parcel-latency objective is J at gamma = 1; reuse the assembly
    p1 = problem.with_gamma(1.0)
    qp = p1.qp
    s = problem.objective_scale
    A_ineq = ls_row * s if qp.A_ineq is None else sp.vstack([qp.A_ineq, ls_row * s], format="csr")
    b_ineq = np.array([rhs * s]) if qp.b_ineq is None else np.concatenate([qp.b_ineq, [rhs * s]])
    qp2 = QP(P=qp.P, q=qp.q, constant=qp.constant, A_eq=qp.A_eq, b_eq=qp.b_eq,
             A_ineq=A_ineq, b_ineq=b_ineq, lb=qp.lb, ub=qp.ub)
    try:
        sol2 = _solve_checked(qp2, solver, settings, what + " (tie-break)")
    except (SolverError, InfeasibleError):
        return z, None  # the first optimum stands; the tie-break is a refinement only
    x2 = x_map @ sol2.z
    ls2 = float(T.ls_x @ x2) + T.ls_const
    if ls2 > ls_opt * (1.0 + 1e-6):  # numerically drifted off the optimal face: keep the first
        return z, None
    return sol2.z, sol2


def run_grid(
    scenario: Scenario,
    latency_model: LatencyModel,
    *,
    gammas: tuple[float, ...] | None = None,
    drones: tuple[bool, ...] = (False, True),
    formulation: str | None = None,
    max_path_edges: int | None = None,
    k_shortest: int | None = None,
    budget_usd_h: float | None = None,
    solver: str = "clarabel",
    settings: Mapping[str, Any] | None = None,
    progress=None,
    workers: int | None = None,
    reuse_workspace: bool = True,
    warm_start: bool = True,
) -> list[Plan]:
    """Solve every (drones, gamma) combination; the path set and constraints are built once
    per drone setting and reused across gammas.

    The gammas of one drone setting are split into ``workers`` runs of neighbouring values,
    solved in parallel threads if ``workers > 1`` (the backends release the GIL while they
    solve). Within a run, each gamma starts from the previous one's plan:

    * link form with drones (``warm_start``): the previous edge flows are the
      ``edge_hint`` of :func:`solve_problem`, which solves over the edges they use (plus
      the cheapest routes at their marginal costs) and proves the result optimal for all
      edges by a shortest-path check, adding edges if needed. An interior-point method
      such as Clarabel cannot be warm-started itself; this shrinks its problem instead.
    * otherwise (``reuse_workspace``): one :class:`~bimodal.solvers.QPWorkspace` per run,
      set up once, with only P and q updated from gamma to gamma; OSQP also starts from
      the previous solution.

    Parameters
    ----------
    gammas
        Default: the scenario's gammas.
    progress
        Optional callable ``progress(plan)``, called in the calling thread for every plan
        (with several workers, as each worker's run of gammas completes).
    workers
        Threads; default ``min(2, os.cpu_count())``; 1 solves in order, in this thread.
        Measured on the 2-core benchmark machine, 11 gammas on Chicago regional: 2.4 s
        with 2 threads, 2.7 s with 1 when the machine is otherwise idle; when other
        processes compete for the cores, 2 threads lose (each solve slows down twice).
    reuse_workspace
        Set up the backend once per run of gammas (default) instead of once per solve.
    warm_start
        Link form with drones: solve each gamma over the previous gamma's edges first.

    Returns
    -------
    list of Plan
        Ordered by drone setting, then by gamma as given.
    """
    gs = tuple(scenario.gammas if gammas is None else gammas)
    n_workers = max(1, min(workers or min(2, os.cpu_count() or 1), len(gs)))
    plans: list[Plan] = []
    paths = None
    for with_drones in drones:
        base = build_problem(
            scenario, latency_model, gamma=gs[0], drones=with_drones, formulation=formulation,
            max_path_edges=max_path_edges, k_shortest=k_shortest, budget_usd_h=budget_usd_h, paths=paths,
            x_unit_veh_h=_x_unit(solver),
        )
        paths = base.paths if base.f_of_z is not None else None  # reuse explicit path variables only
        problems = [base] + [base.with_gamma(g) for g in gs[1:]]
        chunks = [c for c in np.array_split(np.arange(len(gs)), n_workers) if c.size]

        def run(chunk: np.ndarray) -> list[tuple[int, Plan]]:
            ws = None
            out = []
            prev_x = None
            for i in chunk:
                prob = problems[int(i)]
                needs_qp = not (prob.gamma == 0.0 and prob.formulation == "link")
                hint = prev_x if (warm_start and prob.formulation == "link" and prob.drones) else None
                if reuse_workspace and needs_qp and hint is None and ws is None:
                    ws = QPWorkspace(prob.qp, solver, settings=_settings(solver, settings, prob.formulation))
                p = solve_problem(prob, solver=solver, settings=settings,
                                  workspace=ws if needs_qp and hint is None else None, edge_hint=hint)
                # a gamma = 0 plan is a poor start (the tie-break packs trucks on few routes)
                prev_x = p.x_veh_h if prob.gamma > 0 else None
                out.append((int(i), p))
            return out

        done: dict[int, Plan] = {}
        if n_workers == 1:
            for i, p in run(chunks[0]):
                done[i] = p
                if progress is not None:
                    progress(p)
        else:
            with ThreadPoolExecutor(n_workers) as pool:
                futures = [pool.submit(run, c) for c in chunks]
                for fut in as_completed(futures):
                    for i, p in fut.result():
                        done[i] = p
                        if progress is not None:
                            progress(p)
        plans.extend(done[i] for i in range(len(gs)))
    return plans
