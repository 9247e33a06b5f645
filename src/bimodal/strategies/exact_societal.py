"""The exact gamma = 0 optimum of the link form by shortest paths, and its tie-break.

At gamma = 0 the objective is the societal latency LS, linear in x: in the link form a
shortest-path problem (:func:`least_societal_latency`), solved without an interior-point
method (for which this degenerate LP is slow). With the fit domain's truck bounds (upper
bounds on the edge variables) it is a linear program, solved by HiGHS
(:func:`least_bounded_societal_latency`), whose duals give the optimal face; so is the
several-hub link form (SPEC section 8, :class:`~bimodal.layouts.hubs.HubLinkLayout`: fleets,
payload shares and the budget as inequality rows, any of which may bind on the face), with
or without the truck bounds (:func:`least_societal_latency_by_lp`). The tie-break of SPEC
section 5 then minimises parcel latency over the exact optimal face (:func:`face_tie_break`),
falling back to the constrained tie-break of :mod:`.tie_break`.
"""

from __future__ import annotations

import threading
import time
import weakref
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import scipy.sparse as sp

from ..errors import InfeasibleError, InputError, SolverError
from ..layouts import BudgetRow, LinkLayout
from ..layouts.hubs import HubLinkLayout
from ..problem import DeliveryProblem
from ..reach import truck_edges
from .._arrays import dot
from ..solvers import QP, QPSolution, RestrictedQP, restrict_qp, solve_qp
from ..solvers.highs import HiGHSSession
from .base import Inner, SolveContext, Solved, checked
from .network import AUTO_MIN_EDGES, AUTO_SOLVER, NETWORK_SOLVER, solve_link_qp
from .tie_break import TIE_BREAK_RTOL, constrained_tie_break

__all__ = ["ExactSocietalOptimum", "SocietalOptimum", "least_societal_latency", "least_bounded_societal_latency",
           "least_societal_latency_by_lp", "face_tie_break", "FACE_RTOL"]

#: A reduced cost of the LP counts as zero up to this fraction of the largest |cost|: its
#: variable is free on the optimal face. So does an inequality row's multiplier times the
#: row's largest |coefficient| (its share of a reduced cost): the row may be slack on it.
FACE_RTOL = 1e-9
#: HiGHS's primal and dual feasibility tolerances on the LP with costs scaled to a largest
#: |cost| of 1 (its defaults, 1e-7, are coarser than :data:`FACE_RTOL`).
_LP_TOL = 1e-10


class ExactSocietalOptimum:
    """gamma = 0 in a link layout, with the tie-break: shortest paths, then the face's least parcel latency.

    With the fit domain's truck bounds on z, and with several hubs (with or without them),
    the optimum and its face come from HiGHS's LP (:func:`least_societal_latency_by_lp`); if
    HiGHS fails the strategy declines and the ones after it solve the problem.
    """

    name = "exact-societal"

    def applies(self, problem: DeliveryProblem, ctx: SolveContext) -> bool:
        # (a cone program's societal latency is not linear in x: not this route)
        if not (ctx.tie_break and problem.gamma == 0.0 and not problem.qp.has_cones):
            return False
        if isinstance(problem.layout, LinkLayout):
            # truck bounds: the LP by HiGHS, where they are upper bounds on z (the shortest
            # paths would ignore them; bound rows are not this route's face)
            return problem.truck_bounds is None or _bounds_on_z(problem)
        return _hub_lp(problem)

    def solve(self, problem: DeliveryProblem, ctx: SolveContext, inner: Inner) -> Solved | None:
        t0 = time.perf_counter()
        if problem.truck_bounds is None and isinstance(problem.layout, LinkLayout):
            opt = least_societal_latency(problem)
            qp, z = problem.qp, opt.z
            first = QPSolution(
                solver="shortest-paths", status="optimal", z=z, objective=qp.objective(z),
                primal_residual=qp.primal_residual(z), dual_residual=None, duality_gap=None, iterations=None,
                setup_seconds=0.0, solve_seconds=time.perf_counter() - t0, backend_status="exact",
            )
        else:
            found = least_societal_latency_by_lp(problem, ctx.describe(problem))
            if found is None:  # HiGHS failed: the strategies after this one solve it
                return None
            opt, first = found
            z = opt.z
        z, tb = face_tie_break(problem, z, opt, ctx)
        if tb is None:
            z, tb = constrained_tie_break(problem, z, ctx)
        runs = (first,) if tb is None else (first, tb)
        return Solved(problem=problem, z=z, runs=runs, strategy=self.name, seconds=time.perf_counter() - t0,
                      tie_broken=True)


@dataclass(frozen=True, eq=False)
class SocietalOptimum:
    """The exact gamma = 0 optimum of the link form (see :func:`least_societal_latency`).

    Attributes
    ----------
    ls_h
        The least societal latency, hours.
    z
        A minimiser over ``problem.qp`` (trucks on a shortest-path tree; with truck bounds
        HiGHS's vertex).
    face_free
        Boolean mask over z: the variables that may be nonzero on the optimal face
        (edges of zero reduced cost, arrivals at destinations of marginal cost).
    face_fixed
        Values of the other variables on the face (0 for edges, or with truck bounds their
        bound where the reduced cost is negative; 0 or d/m for arrivals).
    budget_equality
        Whether the face also has the budget row at equality (one hub: ``sum y`` at its
        minimum, the budget binding with a positive marginal cost).
    binding_rows
        Indices into ``problem.qp``'s inequality rows that hold with equality on the whole
        face (a nonzero multiplier: budget, fleets, payload shares). Default: the one-hub
        budget row (row 0) where ``budget_equality``, else none.
    """

    ls_h: float
    z: np.ndarray
    face_free: np.ndarray
    face_fixed: np.ndarray
    budget_equality: bool
    binding_rows: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.binding_rows is None:  # (one hub: the budget is the only inequality row)
            rows = np.zeros(1 if self.budget_equality else 0, dtype=np.int64)
            object.__setattr__(self, "binding_rows", rows)


def least_societal_latency(problem: DeliveryProblem) -> SocietalOptimum:
    """An exact minimiser of the societal latency LS over the link form's feasible set.

    LS is linear in x with costs ``ls_x >= 0`` and the link form has no edge capacities, so
    its minimum is a shortest-path problem: every truck to destination v takes a cheapest
    hub -> v route (cost ``dist_v``, over the :func:`truck_edges`), and the truck arrivals
    y solve ``min sum dist_v y_v`` over ``0 <= y <= d / m`` and the budget row, which a
    greedy fill of the cheapest destinations solves (the budget is one sum-of-y row). This
    is the first, linear solve of the gamma = 0 tie-break (SPEC section 5), done without
    an interior-point method, for which this degenerate LP is slow.

    The shortest-path distances are the dual potentials: the optimal face is the set of
    feasible flows on edges of zero reduced cost (``ls_x_e + dist_tail - dist_head = 0``,
    to a relative 1e-12 of the largest distance) whose arrivals fill the destinations
    cheaper than the marginal one, leave the dearer ones empty and split the rest freely.
    Every point of that face has LS = ``ls_h`` (the costs telescope along conservation),
    so the gamma = 0 tie-break can minimise parcel latency over the face alone.

    Returns
    -------
    SocietalOptimum

    Raises
    ------
    InputError
        For the path form, whose path set restricts the routes.
    """
    layout = problem.layout
    if not isinstance(layout, LinkLayout):
        raise InputError("problem: least_societal_latency needs a link layout (only the link form has "
                         "unrestricted routes)", parameter="problem", layout=type(layout).__name__)
    sc = problem.scenario
    net = sc.network
    T = problem.terms
    e, dist, pred = _cheapest_routes(sc, T.ls_x)
    cap = sc.demand_parcels_h / sc.parcels_per_truck
    dest = np.flatnonzero(problem.reachable & (cap > 0))
    finite = dist[np.isfinite(dist)]
    tol = 1e-12 * float(finite.max(initial=0.0))
    y_min = float(-problem.qp.b_ineq[0]) if (problem.drones and layout.budget is BudgetRow.MIN_TRUCKS) else 0.0
    y, y_free, y_face, equality = _fill_arrivals(dist, dest, cap, problem.drones, y_min, tol)
    x = _route_over_tree(net, e, pred, y)
    z = layout.z_of(x, y)
    # the optimal face over z: edges of zero reduced cost, the arrivals left free
    tight = np.zeros(net.n_edges, dtype=bool)
    ek = np.flatnonzero(truck_edges(sc))
    rc = T.ls_x[ek] + dist[net.tail[ek]] - dist[net.head[ek]]
    tight[ek[rc <= tol]] = True
    free = (layout.x_of_z.T @ tight.astype(float) + layout.y_of_z.T @ y_free.astype(float)) > 0
    fixed = layout.y_of_z.T @ y_face
    return SocietalOptimum(ls_h=T.ls_const + dot(T.ls_x, x), z=np.asarray(z), face_free=np.asarray(free),
                           face_fixed=np.asarray(fixed), budget_equality=equality)


def _bounds_on_z(problem: DeliveryProblem) -> bool:
    """Whether ``problem``'s truck bounds are upper bounds on z of an LP that
    :func:`least_bounded_societal_latency` and :func:`face_tie_break` read: no bound rows, P
    zero (gamma = 0) and at most the budget row as an inequality."""
    tb, qp = problem.truck_bounds, problem.qp
    return tb is not None and tb.n_rows == 0 and qp.n_ineq <= 1 and qp.P.count_nonzero() == 0


def _hub_lp(problem: DeliveryProblem) -> bool:
    """Whether ``problem`` is a several-hub link LP that :func:`least_societal_latency_by_lp`
    reads: a :class:`~bimodal.layouts.hubs.HubLinkLayout`, P zero (gamma = 0; checked, not
    assumed) and any truck bounds upper bounds on z."""
    tb, qp = problem.truck_bounds, problem.qp
    return (isinstance(problem.layout, HubLinkLayout) and (tb is None or tb.n_rows == 0)
            and qp.P.count_nonzero() == 0)


def least_bounded_societal_latency(problem: DeliveryProblem,
                                   what: str = "the gamma = 0 LP") -> tuple[SocietalOptimum, QPSolution] | None:
    """An exact minimiser of the societal latency over the one-hub link form with truck bounds, and its face.

    :func:`least_societal_latency_by_lp` for the one-hub link form with the fit domain's
    truck bounds as upper bounds on z (``truck_bounds.n_rows == 0``); see there.

    Raises
    ------
    InfeasibleError
        If HiGHS finds the LP infeasible (as the direct strategy's solve raises it).
    InputError
        For a problem that is not of this form.
    """
    if not (isinstance(problem.layout, LinkLayout) and _bounds_on_z(problem)):
        raise InputError("problem: least_bounded_societal_latency needs a gamma = 0 link problem with truck bounds "
                         "on z", parameter="problem")
    return least_societal_latency_by_lp(problem, what)


def least_societal_latency_by_lp(problem: DeliveryProblem,
                                 what: str = "the gamma = 0 LP") -> tuple[SocietalOptimum, QPSolution] | None:
    """An exact minimiser of the societal latency over a link form's LP by HiGHS, and its optimal face.

    At gamma = 0 (P zero) the problem is the LP ``min q'z`` over ``problem.qp``'s rows and
    ``lb <= z <= ub``: the one-hub link form with the fit domain's truck bounds as upper
    bounds on the edge variables (``truck_bounds.n_rows == 0``), solved by HiGHS's dual
    simplex warm-started from the unbounded optimum's basis (:func:`_tree_basis`: the
    shortest-path tree, dual feasible for the bounded LP too, so only the bounds it breaks
    are repaired; 0.6 s on Chicago regional against 3.4 s cold), or the several-hub link
    form (:class:`~bimodal.layouts.hubs.HubLinkLayout`, with or without those bounds), solved
    by HiGHS's interior point with crossover to a vertex (on Chicago regional's several hubs
    1.1-1.9 s, the dual simplex 1.7-3.3 s), with truck bounds by the dual simplex from the
    unbounded problem's basis where that was solved first (:func:`_hub_vertex`, 0.7 s). Where
    HiGHS fails through the backend's model builder: ``scipy.optimize.linprog``'s HiGHS
    interior point and crossover (:func:`_cold_vertex`). Costs are scaled to a largest |cost| of 1, so that HiGHS's absolute tolerances are
    relative ones. The vertex's duals (in the package's sign convention in the returned
    solution) give the optimal face by complementary slackness: a variable whose reduced
    cost is zero to :data:`FACE_RTOL` of the largest |cost| is free on it, one with a
    positive reduced cost fixed at its lower bound, one with a negative reduced cost at its
    upper bound (an edge at its truck bound, a destination filled, a truck fleet used up);
    an inequality row whose multiplier (times its largest |coefficient|) exceeds that
    tolerance binds on the whole face (``binding_rows``: budget, drone fleets, payload
    shares; ``budget_equality`` where the budget row is one of them). Every point of the
    face has LS = ``ls_h``.

    Parameters
    ----------
    problem
        A gamma = 0 link problem of that form (see :class:`ExactSocietalOptimum`).
    what
        How an infeasibility error names the run.

    Returns
    -------
    (SocietalOptimum, QPSolution) or None
        The optimum and its face, and HiGHS's solution as a :class:`QPSolution` (solver
        ``"highs"``); None if HiGHS fails, ends with any status but optimal or infeasible,
        or its vertex is off the face its duals describe.

    Raises
    ------
    InfeasibleError
        If HiGHS finds the LP infeasible (as the direct strategy's solve raises it).
    InputError
        For a problem that is not of this form.
    """
    one_hub = isinstance(problem.layout, LinkLayout)
    if not ((one_hub and _bounds_on_z(problem)) or (not one_hub and _hub_lp(problem))):
        raise InputError("problem: least_societal_latency_by_lp needs a gamma = 0 link problem: one hub with truck "
                         "bounds on z, or several hubs (any truck bounds on z)", parameter="problem",
                         layout=type(problem.layout).__name__)
    t0 = time.perf_counter()
    qp = problem.qp
    lb, ub = qp.lb_full, qp.ub_full
    scale = float(np.max(np.abs(qp.q), initial=0.0)) or 1.0
    if one_hub:
        # (an infeasible answer of the warm start is checked by the cold solve, which raises)
        v = _warm_vertex(problem, scale)
        if v is None or v.status != "optimal":
            v = _cold_vertex(qp, scale)
    else:
        # (HiGHS's own cold answer, infeasible too, stands; scipy's only where it fails)
        v = _hub_vertex(problem, scale)
        if v is None or v.status not in ("optimal", "infeasible"):
            v = _cold_vertex(qp, scale)
    if v is None:
        return None
    if v.status == "infeasible":
        raise InfeasibleError(f"{what}: the solver highs reports the problem infeasible", solver="highs")
    if v.status != "optimal":
        return None
    z = np.clip(v.z, lb, ub)
    # reduced costs q - A_eq'y - A_ineq'w and the inequality rows' multipliers, in q's units
    r, w = v.reduced * scale, v.ineq * scale
    tol = FACE_RTOL * scale
    free = np.abs(r) <= tol
    fixed = np.where(free, 0.0, np.where(r > 0, lb, ub))
    if not np.all(np.isfinite(fixed)):
        return None  # (a negative reduced cost without an upper bound: not an optimum)
    # complementary slackness: HiGHS's vertex sits on the face it describes (to its tolerance)
    if np.any(np.abs(z[~free] - fixed[~free]) > 1e-7 * np.maximum(1.0, np.abs(fixed[~free]))):
        return None
    z[~free] = fixed[~free]
    rows = np.zeros(0, dtype=np.int64)
    if qp.n_ineq:
        A = qp.A_ineq.tocsr()
        # a multiplier's share of a reduced cost: w_i times the row's coefficients (rows in
        # dollars or parcels weigh alike)
        row_max = np.zeros(qp.n_ineq)
        np.maximum.at(row_max, np.repeat(np.arange(qp.n_ineq), np.diff(A.indptr)), np.abs(A.data))
        rows = np.flatnonzero(np.abs(w) * np.where(row_max > 0, row_max, 1.0) > tol)
        slack = qp.b_ineq[rows] - A[rows] @ z
        if np.any(np.abs(slack) > 1e-7 * np.maximum(1.0, np.abs(A[rows]) @ np.abs(z) + np.abs(qp.b_ineq[rows]))):
            return None  # (a binding row's multiplier at a slack row: not the vertex the duals describe)
    T = problem.terms
    ls_h = T.ls_const + dot(T.ls_x, problem.layout.x_of_z @ z)
    budget = 0 if one_hub else problem.layout.rows.budget
    opt = SocietalOptimum(ls_h=ls_h, z=z, face_free=free, face_fixed=fixed,
                          budget_equality=bool(budget is not None and np.isin(budget, rows)), binding_rows=rows)
    dual_eq = -v.eq * scale if qp.n_eq else None
    dual_ineq = -w if qp.n_ineq else None
    sol = QPSolution(
        solver="highs", status="optimal", z=z, objective=qp.objective(z), primal_residual=qp.primal_residual(z),
        dual_residual=qp.dual_residual(z, dual_eq, dual_ineq, -r), duality_gap=qp.duality_gap(z, dual_eq, dual_ineq, -r),
        iterations=v.iterations, setup_seconds=0.0, solve_seconds=time.perf_counter() - t0,
        dual_eq=dual_eq, dual_ineq=dual_ineq, dual_bounds=-r, backend_status=v.how,
    )
    return opt, sol


@dataclass(frozen=True, eq=False)
class _Vertex:
    """HiGHS's answer to the LP with costs ``q / scale``: status ("optimal", "infeasible" or
    another), the vertex, its reduced costs, the equality and inequality rows' duals (HiGHS's
    signs: ``q / scale = A_eq'eq + A_ineq'ineq + reduced``), iterations and how it was found."""

    status: str
    z: np.ndarray | None
    reduced: np.ndarray
    eq: np.ndarray
    ineq: np.ndarray
    iterations: int
    how: str


#: Basis statuses of :func:`_tree_basis` (HiGHS's kLower, kBasic, kUpper).
_AT_LOWER, _BASIC, _AT_UPPER = 0, 1, 2


def _tree_basis(problem: DeliveryProblem) -> tuple[np.ndarray, np.ndarray]:
    """The optimal basis of the problem without its truck bounds, from the shortest paths:
    ``(column statuses, row statuses)`` (:data:`_AT_LOWER`, :data:`_BASIC`, :data:`_AT_UPPER`).

    Each conservation row's node enters by its tree edge (basic; a row of a node the tree
    misses is basic itself); arrivals filled to d/m sit at their upper bound, the others at
    0; where the budget binds with a positive marginal cost the marginal destination's
    arrival is basic and the row at its bound, else the row is basic. These are the
    reduced costs of :func:`least_societal_latency`, all of the right sign: dual feasible
    for the bounded LP, whose truck bounds only change the primal side.
    """
    layout, sc, qp = problem.layout, problem.scenario, problem.qp
    net = sc.network
    n = net.n_nodes
    e, dist, pred = _cheapest_routes(sc, problem.terms.ls_x)
    ne = layout.edges.size
    col = np.full(qp.n, _AT_LOWER, dtype=np.int64)
    row = np.full(qp.n_eq + qp.n_ineq, _AT_LOWER, dtype=np.int64)
    nodes = layout.row_nodes
    reached = pred[nodes] >= 0
    v = nodes[reached]
    key = net.tail[e].astype(np.int64) * n + net.head[e]  # sorted (see _cheapest_routes)
    tree_edge = e[np.searchsorted(key, pred[v].astype(np.int64) * n + v)]
    col[np.searchsorted(layout.edges, tree_edge)] = _BASIC  # (layout.edges is sorted)
    row[:qp.n_eq][~reached] = _BASIC
    dest = layout.destinations
    if dest.size:
        cap = np.zeros(n)
        cap[dest] = qp.ub_full[ne:]
        finite = dist[np.isfinite(dist)]
        tol = 1e-12 * float(finite.max(initial=0.0))
        y_min = float(-qp.b_ineq[0]) if layout.budget is BudgetRow.MIN_TRUCKS else 0.0
        y, _, _, equality = _fill_arrivals(dist, dest, cap, True, y_min, tol)
        col[ne:][(y[dest] >= cap[dest]) & (cap[dest] > 0)] = _AT_UPPER
        if qp.n_ineq:
            served = np.flatnonzero(y[dest] > 0)
            if equality and served.size:
                col[ne + served[np.argmax(dist[dest[served]])]] = _BASIC
                row[qp.n_eq] = _AT_UPPER
            else:
                row[qp.n_eq] = _BASIC
    return col, row


#: HiGHS's dual simplex from a given basis; devex pricing: a third of the iterations of the
#: default on the one-hub tree's basis, and faster per iteration.
_DUAL_SIMPLEX = {"solver": "simplex", "simplex_strategy": 1, "simplex_dual_edge_weight_strategy": 1}
#: HiGHS's interior point with crossover to a vertex (and its basis): the fastest cold solve
#: measured on Chicago regional's several hubs (1.1 s against the dual simplex's 1.7-3.3 s).
_IPM = {"solver": "ipm", "run_crossover": "on"}

#: The optimal basis of each several-hub LP solved, by problem (weakly: it lives as long as
#: the problem): the bounded problem's dual simplex starts from its unbounded problem's basis
#: (:func:`_hub_vertex`; the fit-domain strategy solves that one first).
_LP_BASES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_LP_BASES_LOCK = threading.Lock()


def _highs_vertex(qp: QP, scale: float, options: dict, basis: Callable[[Any], Any] | None,
                  how: str) -> tuple[_Vertex, Any] | None:
    """The LP ``min q'z / scale`` over ``qp``'s rows and bounds by HiGHS with ``options``
    (from ``basis(highspy)``'s basis if given): ``(vertex, HiGHS's final basis)``, or None
    if HiGHS refuses the basis or fails. (Through the HiGHS backend's model builder:
    ``scipy.optimize.linprog`` takes no basis and returns none.)"""
    try:
        import highspy

        lp = QP(P=qp.P, q=np.asarray(qp.q) / scale, A_eq=qp.A_eq, b_eq=qp.b_eq, A_ineq=qp.A_ineq, b_ineq=qp.b_ineq,
                lb=qp.lb, ub=qp.ub)
        sess = HiGHSSession(lp, {**options, "primal_feasibility_tolerance": _LP_TOL,
                                 "dual_feasibility_tolerance": _LP_TOL}, False)
        h, _ = sess._build()
        if basis is not None and h.setBasis(basis(highspy)) != highspy.HighsStatus.kOk:
            return None
        h.run()
        ms = h.getModelStatus()
        sol = h.getSolution()
        if not (sol.value_valid and sol.dual_valid) and ms == highspy.HighsModelStatus.kOptimal:
            return None
        info = h.getInfo()
        iterations = int(info.simplex_iteration_count) + max(int(info.ipm_iteration_count), 0)
        final = h.getBasis()
    except Exception:  # (HiGHS missing or failing: the cold solve decides)
        return None
    MS = highspy.HighsModelStatus
    name = {MS.kOptimal: "optimal", MS.kInfeasible: "infeasible"}.get(ms, "error")
    if name != "optimal":
        return _Vertex(name, None, np.zeros(0), np.zeros(0), np.zeros(0), iterations, h.modelStatusToString(ms)), None
    y = np.asarray(sol.row_dual, dtype=np.float64)
    v = _Vertex("optimal", np.asarray(sol.col_value, dtype=np.float64), np.asarray(sol.col_dual, dtype=np.float64),
                y[:qp.n_eq], y[qp.n_eq:], iterations, f"{h.modelStatusToString(ms)} ({how})")
    return v, (final if final.valid else None)


def _warm_vertex(problem: DeliveryProblem, scale: float) -> _Vertex | None:
    """The one-hub LP by HiGHS's dual simplex from :func:`_tree_basis`, or None if HiGHS
    refuses the basis or fails."""

    def tree(highspy):
        col, row = _tree_basis(problem)
        status = (highspy.HighsBasisStatus.kLower, highspy.HighsBasisStatus.kBasic, highspy.HighsBasisStatus.kUpper)
        basis = highspy.HighsBasis()
        basis.col_status = [status[i] for i in col]
        basis.row_status = [status[i] for i in row]
        basis.valid = True
        return basis

    found = _highs_vertex(problem.qp, scale, _DUAL_SIMPLEX, tree, "dual simplex from the shortest-path tree's basis")
    return None if found is None else found[0]


def _hub_vertex(problem: DeliveryProblem, scale: float) -> _Vertex | None:
    """The several-hub LP by HiGHS: with truck bounds by the dual simplex from the unbounded
    problem's optimal basis where that problem was solved here (dual feasible for the bounded
    LP too, whose bounds only change the primal side: 0.6 s on Chicago regional's several hubs
    against 1.5 s cold), else (or if that fails) by the interior point and crossover; its
    optimal basis kept for the problem (:data:`_LP_BASES`). None if HiGHS fails."""
    qp, tb = problem.qp, problem.truck_bounds
    with _LP_BASES_LOCK:
        start = _LP_BASES.get(tb.unbounded) if tb is not None else None
    found = None
    if start is not None and len(start.col_status) == qp.n and len(start.row_status) == qp.n_eq + qp.n_ineq:
        found = _highs_vertex(qp, scale, _DUAL_SIMPLEX, lambda highspy: start,
                              "dual simplex from the unbounded problem's basis")
        if found is not None and found[0].status != "optimal":
            found = None  # (an infeasible answer too: the cold solve decides)
    if found is None:
        found = _highs_vertex(qp, scale, _IPM, None, "interior point and crossover")
    if found is None:
        return None
    v, basis = found
    if v.status == "optimal" and basis is not None:
        with _LP_BASES_LOCK:
            _LP_BASES[problem] = basis
    return v


def _cold_vertex(qp: QP, scale: float) -> _Vertex | None:
    """The LP by ``scipy.optimize.linprog`` (HiGHS's interior point and crossover), or None if it fails."""
    import scipy.optimize  # (here, not with the module: its import is 0.12 s of every command's start)

    try:
        res = scipy.optimize.linprog(
            np.asarray(qp.q) / scale, A_ub=qp.A_ineq, b_ub=qp.b_ineq, A_eq=qp.A_eq, b_eq=qp.b_eq,
            bounds=np.column_stack([qp.lb_full, qp.ub_full]), method="highs-ipm",
            options={"primal_feasibility_tolerance": _LP_TOL, "dual_feasibility_tolerance": _LP_TOL})
    except (ValueError, RuntimeError):
        return None
    name = {0: "optimal", 2: "infeasible"}.get(res.status, "error")
    if name != "optimal" or res.x is None:
        return _Vertex(name, None, np.zeros(0), np.zeros(0), np.zeros(0), int(getattr(res, "nit", 0) or 0),
                       str(res.message))
    # (linprog puts each reduced cost on its bound's side)
    return _Vertex("optimal", np.asarray(res.x), np.asarray(res.lower.marginals + res.upper.marginals),
                   np.asarray(res.eqlin.marginals) if qp.n_eq else np.zeros(0),
                   np.asarray(res.ineqlin.marginals) if qp.n_ineq else np.zeros(0), int(res.nit), str(res.message))


def _cheapest_routes(sc, cost: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shortest-path tree from the hub over the truck edges by ``cost``: the deduplicated edges
    (sorted by (tail, head); of parallel edges the cheapest), distances and predecessors."""
    net = sc.network
    n = net.n_nodes
    e = np.flatnonzero(truck_edges(sc))
    c = cost[e]
    # parallel edges: keep the cheapest (a sparse matrix would add them up)
    order = np.lexsort((c, net.head[e], net.tail[e]))
    e, c = e[order], c[order]
    first = np.ones(e.size, dtype=bool)
    first[1:] = (net.tail[e][1:] != net.tail[e][:-1]) | (net.head[e][1:] != net.head[e][:-1])
    e, c = e[first], c[first]
    G = sp.csr_matrix((c, (net.tail[e], net.head[e])), shape=(n, n))  # explicit zeros are edges
    dist, pred = sp.csgraph.dijkstra(G, directed=True, indices=sc.hub, return_predecessors=True)
    return e, dist, pred


def _fill_arrivals(dist: np.ndarray, dest: np.ndarray, cap: np.ndarray, drones: bool, y_min: float,
                   tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Arrivals y minimising sum dist_v y_v over 0 <= y <= cap, sum y >= y_min: the cheapest
    destinations filled first. Also the face: which arrivals are free, the fixed values,
    and whether sum y is pinned (the budget binds with a positive marginal cost)."""
    n = dist.size
    y = np.zeros(n)
    y_face = np.zeros(n)                 # value on the face where fixed
    y_free = np.zeros(n, dtype=bool)
    equality = False
    if not drones:
        y[dest] = cap[dest]
        return y, y_free, y_face, equality
    by_cost = dest[np.argsort(dist[dest], kind="stable")]
    before = np.concatenate([[0.0], np.cumsum(cap[by_cost])[:-1]])
    y[by_cost] = np.minimum(cap[by_cost], np.maximum(y_min - before, 0.0))
    served = by_cost[y[by_cost] > 0]
    theta = float(dist[served].max()) if served.size else 0.0  # marginal cost per truck
    if theta <= tol:  # free trucks: any split of the cheapest destinations, sum y >= y_min
        y_free[dest[dist[dest] <= tol]] = True
    else:
        y_free[dest[np.abs(dist[dest] - theta) <= tol]] = True
        cheap = dest[dist[dest] < theta - tol]
        y_face[cheap] = cap[cheap]
        equality = True
    return y, y_free, y_face, equality


def _route_over_tree(net, e: np.ndarray, pred: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Edge flows that carry the arrivals y along the shortest-path tree: subtree sums, deepest
    level first (depth by pointer doubling, one vectorised step per level)."""
    n = net.n_nodes
    in_tree = np.flatnonzero(pred >= 0)
    parent = np.arange(n)
    parent[in_tree] = pred[in_tree]
    depth = (parent != np.arange(n)).astype(np.int64)
    anc = parent.copy()
    while True:
        nxt = anc[anc]
        depth = depth + depth[anc] * (anc != nxt)
        if np.array_equal(nxt, anc):
            break
        anc = nxt
    # the tree edge into each node: (tail, head) keys of the deduplicated edges are sorted
    key = net.tail[e].astype(np.int64) * n + net.head[e]
    tree_edge = e[np.searchsorted(key, parent[in_tree].astype(np.int64) * n + in_tree)]
    acc = y.copy()
    x = np.zeros(net.n_edges)
    d_tree = depth[in_tree]
    by_depth = np.argsort(-d_tree, kind="stable")
    bounds = np.flatnonzero(np.diff(d_tree[by_depth])) + 1
    for level in np.split(by_depth, bounds):
        v = in_tree[level]
        x[tree_edge[level]] = acc[v]
        np.add.at(acc, parent[v], acc[v])
    return x


def face_tie_break(problem: DeliveryProblem, z: np.ndarray, face: SocietalOptimum,
                   ctx: SolveContext) -> tuple[np.ndarray, QPSolution | None]:
    """Least parcel latency over the exact optimal face of the societal latency (gamma = 0).

    Every point of the face has the optimal societal latency, so no LS row is needed (that
    row makes the full tie-break QP degenerate and slow for interior-point methods). The
    face's QP (the gamma = 1 QP restricted to the face, its binding inequality rows
    ``face.binding_rows`` pinned as equalities) is solved by the network solver where
    :func:`_by_network` says so (:func:`_face_by_network`, one hub only); by ``ctx.solver``'s
    QP backend (Clarabel) otherwise, or if the network solver's solution is not certified or
    leaves the face's societal latency (:func:`_on_face`).
    Returns ``(z, solution)`` or ``(z, None)`` if the solve fails.
    """
    qp = problem.with_gamma(1.0).qp
    one_hub = isinstance(problem.layout, LinkLayout)
    extra = None
    rows = face.binding_rows
    if rows.size and qp.A_ineq is not None:
        extra = (qp.A_ineq[rows], qp.b_ineq[rows])  # the binding rows hold with equality on the face
        if not one_hub:
            # several hubs: the pinned rows leave the inequalities (an inequality that can
            # hold only with equality leaves the interior point no interior)
            keep = np.ones(qp.n_ineq, dtype=bool)
            keep[rows] = False
            qp = QP(P=qp.P, q=qp.q, constant=qp.constant, A_eq=qp.A_eq, b_eq=qp.b_eq,
                    A_ineq=qp.A_ineq[keep] if keep.any() else None, b_ineq=qp.b_ineq[keep] if keep.any() else None,
                    lb=qp.lb, ub=qp.ub)
    sub = restrict_qp(qp, face.face_free, face.face_fixed, extra)
    if one_hub and _by_network(problem, ctx):  # (the network solver reads one-hub face QPs only)
        sol = _face_by_network(problem, sub, face)
        z2 = None if sol is None else _on_face(problem, face, sol.z)
        if z2 is not None:
            return z2, sol
    try:
        sol = checked(solve_qp(sub.qp, solver=ctx.solver, settings=ctx.settings_for(problem)), ctx.solver,
                      ctx.describe(problem) + " (tie-break on the optimal face)")
    except (SolverError, InfeasibleError):
        return z, None
    z2 = _on_face(problem, face, sol.z)
    return (z, None) if z2 is None else (z2, sol)


def _on_face(problem: DeliveryProblem, face: SocietalOptimum, z_free: np.ndarray) -> np.ndarray | None:
    """The full z of the face's free values ``z_free``, or None if its societal latency exceeds
    the optimum's by more than :data:`~.tie_break.TIE_BREAK_RTOL`."""
    z2 = np.array(face.face_fixed, dtype=float)
    z2[face.face_free] = z_free
    T = problem.terms
    ls2 = dot(T.ls_x, problem.layout.x_of_z @ z2) + T.ls_const
    if ls2 > face.ls_h * (1.0 + TIE_BREAK_RTOL) + 1e-15:
        return None
    return z2


def _by_network(problem: DeliveryProblem, ctx: SolveContext) -> bool:
    """Whether the face's QP goes to the network solver: asked for (``solver="network"``), or
    ``"auto"`` on a link layout of at least :data:`~.network.AUTO_MIN_EDGES` edge variables,
    the rule :class:`~.network.NetworkSolver` follows at gamma > 0 (below it Clarabel was
    measured faster)."""
    if ctx.solver == NETWORK_SOLVER:
        return True
    return ctx.solver == AUTO_SOLVER and problem.layout.edges.size >= AUTO_MIN_EDGES


def _face_by_network(problem: DeliveryProblem, sub: RestrictedQP, face: SocietalOptimum) -> QPSolution | None:
    """The face's QP (``sub``, from :func:`restrict_qp`) solved by the network solver
    (:func:`~.network.solve_link_qp`), or None if it is not of the link form that solver
    reads or its solution is not certified.

    ``sub``'s columns are the face's edges (the tight ones, in the layout's order and unit)
    and then its free arrivals; its rows the conservation rows (``sub.kept_eq_rows``), the
    pinned budget (``sum y`` at its minimum, when ``face.budget_equality``) and the budget
    row itself. The pinned row implies the budget row, which is left out here (an
    inequality that can hold only with equality leaves an interior point no interior): the
    same optimum, certified on the QP solved.
    """
    qp = sub.qp
    n_cons = int(np.count_nonzero(sub.kept_eq_rows))
    if qp.n_eq > n_cons and qp.n_ineq:
        qp = QP(P=qp.P, q=qp.q, constant=qp.constant, A_eq=qp.A_eq, b_eq=qp.b_eq, lb=qp.lb, ub=qp.ub)
    ne = int(np.count_nonzero(face.face_free[:problem.layout.edges.size]))
    sol = solve_link_qp(qp, ne, problem.layout.x_unit_veh_h, n_cons,
                        what="the gamma = 0 tie-break on the optimal face")
    return sol if (sol is not None and sol.status == "optimal") else None
