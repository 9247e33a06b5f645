"""The optimisation problem of SPEC section 5, assembled in sparse form.

:func:`build_problem` turns a :class:`~bimodal.scenario.Scenario`, a
:class:`~bimodal.latency.LatencyModel`, a gamma and the drone switch into a
:class:`DeliveryProblem`: the per-edge weights, the variable layout and the
:class:`~bimodal.solvers.QP`. It refuses infeasible input before anything is solved.

Variables
---------
link form: ``z = [x (n_edges); y (n_nodes)]`` with conservation ``inflow - outflow = y``
at every node but the hub.
path form: ``z = [f (n_paths); x (n_edges)]`` with ``x = A f`` as equality rows and
``y = B f`` ("lifted", the default), or ``z = f`` with the dense-where-paths-share-edges
Hessian ``A' diag(p_x) A`` written out (``path_hessian="explicit"``). Both are the exact
path formulation of SPEC section 5; the lifted one keeps the Hessian diagonal, which
makes it much faster to solve.

The QP objective is J in **seconds** (J is in hours in SPEC; the factor 3600 keeps the
solvers' absolute tolerances meaningful); :attr:`DeliveryProblem.objective_scale` says so.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.sparse as sp

from ._sparse import csr_from_entries, diagonal_csc, selection_csr, transpose_times
from .errors import InfeasibleError, InputError
from .latency import LatencyModel
from . import paths as path_sets
from .paths import PathSet
from .scenario import Scenario
from .solvers import QP

__all__ = [
    "plain_link_qp",
    "DeliveryProblem",
    "ObjectiveTerms",
    "build_problem",
    "objective_terms",
    "cheapest_budget_usd_h",
    "reachable_nodes",
    "truck_edges",
    "least_societal_latency",
    "SocietalOptimum",
]

Formulation = Literal["link", "path"]
OBJECTIVE_SCALE = 3600.0  # QP objective unit: seconds (J itself is in hours)


@dataclass(frozen=True, eq=False)
class ObjectiveTerms:
    """J(x, y) = 1/2 x' diag(p_x) x + q_x' x + q_y' y + constant, in hours (SPEC section 5)."""

    p_x: np.ndarray
    q_x: np.ndarray
    q_y: np.ndarray
    constant: float
    # societal latency LS = ls_x' x + ls_const, linear in x (used by the gamma = 0 tie-break)
    ls_x: np.ndarray
    ls_const: float


@dataclass(frozen=True, eq=False)
class DeliveryProblem:
    """One assembled instance: scenario + latency weights + gamma + drones + formulation.

    Attributes
    ----------
    weights
        Per-edge latency weights, shape (n_edges, 3): w0 [h], w1, w2 [h per veh/h].
    qp
        The quadratic program over ``z`` (objective in seconds).
    paths
        The path set (path form only).
    x_of_z, y_of_z, f_of_z
        Sparse maps from z to edge truck flows (veh/h), truck arrivals (trucks/h) and, in
        the path form, path flows (trucks/h), all over the *full* network: the link form's
        z holds only the free variables (see :func:`build_problem`), the maps put them
        back in place.
    y_offset
        Constant part of the truck arrivals, ``y = y_of_z @ z + y_offset`` (the link form
        without drones fixes y = d / m, which is then not a variable); None means 0.
    info
        Size of the reduction (link form): ``edges_kept``, ``nodes_kept``, ``y_free``,
        ``budget_row``, and ``row_nodes`` (the node of each conservation row).
    build_seconds
        Wall time of :func:`build_problem` (path enumeration included).
    """

    scenario: Scenario
    latency_model: LatencyModel
    gamma: float
    drones: bool
    formulation: Formulation
    weights: np.ndarray
    terms: ObjectiveTerms
    qp: QP
    x_of_z: sp.csr_matrix
    y_of_z: sp.csr_matrix
    f_of_z: sp.csr_matrix | None
    paths: PathSet | None
    path_hessian: str | None
    max_path_edges: int | None
    k_shortest: int | None
    reachable: np.ndarray
    cheapest_budget_usd_h: float
    build_seconds: float
    objective_scale: float = OBJECTIVE_SCALE
    info: dict = field(default_factory=dict)
    y_offset: np.ndarray | None = None

    @property
    def n_variables(self) -> int:
        return self.qp.n

    @property
    def n_paths(self) -> int | None:
        return None if self.paths is None else self.paths.n_paths

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Edge truck flows x (veh/h) and truck arrivals y (trucks/h) of a solution z."""
        y = self.y_of_z @ z
        return self.x_of_z @ z, y if self.y_offset is None else y + self.y_offset

    def z_of(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The z of edge flows x and arrivals y (link form: the inverse of :meth:`split`).

        The maps are selections with one (scaled) entry per column, so each variable is read
        off its edge or node; variables that are both (none at present) take the x value.
        """
        X, Y = self.x_of_z, self.y_of_z
        xs = np.asarray(X.T.multiply(X.T).sum(axis=1)).ravel()
        ys = np.asarray(Y.T.multiply(Y.T).sum(axis=1)).ravel()
        yy = y if self.y_offset is None else y - self.y_offset
        zx = np.divide(X.T @ x, xs, out=np.zeros(xs.size), where=xs > 0)
        zy = np.divide(Y.T @ yy, ys, out=np.zeros(ys.size), where=ys > 0)
        return np.where(xs > 0, zx, zy)

    def with_gamma(self, gamma: float) -> "DeliveryProblem":
        """The same instance at another gamma, reusing the paths and constraint matrices."""
        return _assemble(
            self.scenario, self.latency_model, _check_gamma(gamma), self.drones, self.formulation,
            self.weights, self.paths, self.max_path_edges, self.k_shortest, self.reachable, time.perf_counter(),
            self.path_hessian, constraints=(self.qp, self.x_of_z, self.y_of_z, self.f_of_z, self.y_offset, self.info),
        )


def _check_gamma(gamma: float) -> float:
    g = float(gamma)
    if not (np.isfinite(g) and 0.0 <= g <= 1.0):
        raise InputError(f"gamma is {gamma!r}, expected a number in [0, 1]")
    return g


def objective_terms(scenario: Scenario, weights: np.ndarray, gamma: float) -> ObjectiveTerms:
    """The coefficients of J in link space (SPEC section 5), hours."""
    m = scenario.parcels_per_truck
    D = scenario.total_demand_parcels_h
    beta = scenario.beta_veh_h
    f0 = scenario.network.nominal_flow_veh_h
    w0, w1, w2 = weights[:, 0], weights[:, 1], weights[:, 2]
    lA = scenario.drone_latency_h
    d = scenario.demand_parcels_h
    ls_x = (w1 + w2) * f0 / beta
    ls_const = float(np.dot(f0, w0 + w2 * f0) / beta)
    return ObjectiveTerms(
        p_x=2.0 * gamma * m * (w1 + w2) / D,
        q_x=gamma * m * (w0 + w2 * f0) / D + (1.0 - gamma) * ls_x,
        q_y=-gamma * m * lA / D,
        constant=gamma * float(np.dot(d, lA)) / D + (1.0 - gamma) * ls_const,
        ls_x=ls_x,
        ls_const=ls_const,
    )


def reachable_nodes(scenario: Scenario) -> np.ndarray:
    """Boolean mask of nodes trucks can reach from the hub without passing through a zone."""
    # edges usable by trucks: not into the hub, not out of a non-through node other than the hub
    mask = scenario.network.truck_reach(scenario.hub)
    mask[scenario.hub] = False
    return mask


def cheapest_budget_usd_h(scenario: Scenario, reachable: np.ndarray) -> float:
    """The least budget any plan needs: the cheaper mode where trucks reach, drones elsewhere."""
    d = scenario.demand_parcels_h
    per_parcel_truck = scenario.truck_cost_usd_h / scenario.parcels_per_truck
    cheap = min(per_parcel_truck, scenario.drone_cost_usd_h)
    return float(d[reachable].sum() * cheap + d[~reachable].sum() * scenario.drone_cost_usd_h)


def build_problem(
    scenario: Scenario,
    latency_model: LatencyModel,
    *,
    gamma: float,
    drones: bool = True,
    formulation: Formulation | None = None,
    max_path_edges: int | None = None,
    k_shortest: int | None = None,
    budget_usd_h: float | None = None,
    paths: PathSet | None = None,
    max_paths: int = 2_000_000,
    path_hessian: Literal["auto", "link-relaxation", "hop-layered", "lifted", "explicit"] = "auto",
    x_unit_veh_h: float | None = None,
) -> DeliveryProblem:
    """Assemble the QP of SPEC section 5 and refuse infeasible input with the numbers.

    Parameters
    ----------
    scenario
        The delivery scenario.
    latency_model
        Per-class latency weights (every class of the network must be present).
    gamma
        Weight of parcel latency against societal latency, in [0, 1].
    drones
        With drones (0 <= dR_v <= d_v) or without (dR_v = d_v).
    formulation
        ``"path"`` or ``"link"``; default the scenario's.
    max_path_edges, k_shortest
        Path form: the longest path K, or k shortest paths per destination instead
        (defaults: the scenario's).
    budget_usd_h
        Override the scenario's budget C0.
    paths
        A path set to reuse (path form), for instance across a gamma sweep.
    max_paths
        Path form: refuse (``PathLimitError``) rather than enumerate more paths.
    path_hessian
        How the path form is written; all give the same optimum (tests check it):
        ``"link-relaxation"`` (the link form's QP, a relaxation of P_K; ``solve_problem``
        keeps its solution only when every decomposed path has at most K edges, which
        proves it optimal for P_K, and otherwise solves the hop-layered form),
        ``"hop-layered"`` (edge flows per hop on the hop-expanded network, no path
        variables, see :mod:`bimodal.hops`), both only for the full path set P_K;
        ``"lifted"`` (path flows f plus edge flows x = A f, diagonal Hessian) or
        ``"explicit"`` (path flows only, Hessian ``A' diag A`` written out). ``"auto"``:
        link-relaxation for P_K, lifted for k shortest paths or a given ``paths``.
    x_unit_veh_h
        Link form: the unit of the edge-flow variables (z_e = x_e / unit). Default: the
        total truck rate D/m, which makes the flows O(1) and saves Clarabel about a quarter
        of its iterations on the city networks; use 1 for OSQP, whose tolerances are
        absolute (:func:`~bimodal.planner.plan` and ``run_grid`` do). The optimum and
        the maps x_of_z, y_of_z do not depend on it.

    Raises
    ------
    InputError
        gamma outside [0, 1], a bad formulation, a path set too large.
    InfeasibleError
        Budget below the cheapest feasible budget, or a destination trucks cannot reach in
        a run without drones.
    """
    t0 = time.perf_counter()
    g = _check_gamma(gamma)
    if budget_usd_h is not None:
        scenario = scenario.replace(budget_usd_h=float(budget_usd_h))
    form = formulation or scenario.formulation
    if form not in ("link", "path"):
        raise InputError(f"formulation is {form!r}, expected 'link' or 'path'")
    net = scenario.network
    weights = latency_model.edge_weights(net.class_names, net.edge_class, net.length_km)

    K = k = None
    given_paths = paths
    if form == "path":
        k = k_shortest if k_shortest is not None else scenario.k_shortest
        K = None if k else (max_path_edges if max_path_edges is not None else scenario.max_path_edges)
        if paths is None:
            dest = scenario.demand_parcels_h > 0
            if k:
                paths = path_sets.k_shortest_paths(net, scenario.hub, int(k), weights[:, 0], destinations=np.flatnonzero(dest))
            else:
                paths = path_sets.enumerate_paths(net, scenario.hub, int(K), max_paths=max_paths, destinations=dest)
        reachable = np.zeros(net.n_nodes, dtype=bool)
        reachable[paths.end_node] = True
        reachable[scenario.hub] = False
        how = f"within {K} edges" if K else f"by the {k} shortest paths"
    else:
        paths = None
        reachable = reachable_nodes(scenario)
        how = "by road"
    choices = ("auto", "link-relaxation", "hop-layered", "lifted", "explicit")
    if path_hessian not in choices:
        raise InputError(f"path_hessian is {path_hessian!r}, expected one of {', '.join(choices)}")
    if form == "path" and path_hessian == "auto":
        path_hessian = "link-relaxation" if (K and given_paths is None) else "lifted"
    if form == "path" and path_hessian in ("link-relaxation", "hop-layered") and not K:
        raise InputError(f"path_hessian {path_hessian!r} needs the full path set (max_path_edges), not k shortest paths")
    _check_feasible(scenario, drones, reachable, how)
    return _assemble(scenario, latency_model, g, drones, form, weights, paths, K, k, reachable, t0,
                     path_hessian if form == "path" else None, x_unit=x_unit_veh_h)


def _check_feasible(scenario: Scenario, drones: bool, reachable: np.ndarray, how: str) -> None:
    d = scenario.demand_parcels_h
    ids = scenario.network.node_ids
    unreachable = np.flatnonzero((d > 0) & ~reachable)
    if not drones and unreachable.size:
        shown = ", ".join(str(int(ids[v])) for v in unreachable[:10]) + (" ..." if unreachable.size > 10 else "")
        raise InfeasibleError(
            f"infeasible without drones: {unreachable.size} destination(s) with demand cannot be reached "
            f"from hub {int(ids[scenario.hub])} {how} (nodes {shown}; "
            f"{d[unreachable].sum():,.0f} parcels/h); allow drones or use --formulation link"
        )
    m, cT, cD = scenario.parcels_per_truck, scenario.truck_cost_usd_h, scenario.drone_cost_usd_h
    if drones:
        need = cheapest_budget_usd_h(scenario, reachable)
        what = "the cheapest feasible budget"
    else:
        need = float(d.sum() * cT / m)
        what = "the cost of delivering every parcel by truck"
    C0 = scenario.budget_usd_h
    if C0 < need * (1 - 1e-12):
        raise InfeasibleError(
            f"infeasible: budget C0 = ${C0:,.2f}/h is below {what}, ${need:,.2f}/h "
            f"(short by ${need - C0:,.2f}/h); raise --budget to at least {need:,.2f}"
        )


def _assemble(
    scenario: Scenario,
    latency_model: LatencyModel,
    gamma: float,
    drones: bool,
    form: Formulation,
    weights: np.ndarray,
    paths: PathSet | None,
    K: int | None,
    k: int | None,
    reachable: np.ndarray,
    t0: float,
    path_hessian: str | None,
    constraints: tuple | None = None,
    x_unit: float | None = None,
) -> DeliveryProblem:
    net = scenario.network
    T = objective_terms(scenario, weights, gamma)
    s = OBJECTIVE_SCALE
    if constraints is None:
        x_of_z, y_of_z, f_of_z, A_eq, b_eq, A_ineq, b_ineq, lb, ub, y_offset, info = _constraints(
            scenario, drones, form, paths, reachable, path_hessian, x_unit)
    else:
        old, x_of_z, y_of_z, f_of_z, y_offset, info = constraints
        A_eq, b_eq, A_ineq, b_ineq, lb, ub = old.A_eq, old.b_eq, old.A_ineq, old.b_ineq, old.lb, old.ub
    if path_hessian in ("explicit", "hop-layered"):
        # X' diag(p_x) X: path space (dense wherever paths share edges), or the copies of
        # an edge across hop layers (one small block per edge)
        A = x_of_z
        P = (A.T @ sp.diags(T.p_x * s) @ A).tocsc()
    else:
        # x is a block of z (link form, lifted path form): a diagonal Hessian on x
        # (x_of_z is a selection, scaled in the link form: P = X' diag(p_x) X is diagonal)
        P = diagonal_csc(transpose_times(x_of_z, T.p_x * s, squared=True))
    q = transpose_times(x_of_z, T.q_x * s) + transpose_times(y_of_z, T.q_y * s)
    constant = T.constant * s
    if y_offset is not None:
        constant += float(T.q_y @ y_offset) * s  # fixed arrivals: their term is a constant
    qp = QP(P=P, q=np.asarray(q, dtype=float), constant=constant, A_eq=A_eq, b_eq=b_eq,
            A_ineq=A_ineq, b_ineq=b_ineq, lb=lb, ub=ub)
    return DeliveryProblem(
        scenario=scenario,
        latency_model=latency_model,
        gamma=gamma,
        drones=drones,
        formulation=form,
        weights=weights,
        terms=T,
        qp=qp,
        x_of_z=x_of_z,
        y_of_z=y_of_z,
        f_of_z=f_of_z,
        paths=paths,
        path_hessian=path_hessian,
        max_path_edges=K,
        k_shortest=k,
        reachable=reachable,
        cheapest_budget_usd_h=cheapest_budget_usd_h(scenario, reachable),
        build_seconds=time.perf_counter() - t0,
        info=dict(info),
        y_offset=y_offset,
    )


def truck_edges(scenario: Scenario) -> np.ndarray:
    """Boolean mask of the edges some delivering truck can use (the link form's variables).

    An edge is kept iff trucks may drive it (it does not enter the hub and does not leave
    a zone other than the hub), its tail is reachable from the hub along such edges, and
    its head leads, along such edges, to a destination with demand. Every other edge has
    x_e = 0 in every feasible cycle-free flow, so dropping it keeps the problem exact.
    """
    net = scenario.network
    hub = scenario.hub
    usable = net.truck_usable(hub)
    fwd = net.truck_reach(hub)
    dest = np.flatnonzero((scenario.demand_parcels_h > 0) & fwd)
    bwd = net.truck_reach(hub, dest, reverse=True)
    return usable & fwd[net.tail] & bwd[net.head]


@dataclass(frozen=True, eq=False)
class SocietalOptimum:
    """The exact gamma = 0 optimum of the link form (see :func:`least_societal_latency`).

    Attributes
    ----------
    ls_h
        The least societal latency, hours.
    z
        A minimiser over ``problem.qp`` (trucks on a shortest-path tree).
    face_free
        Boolean mask over z: the variables that may be nonzero on the optimal face
        (edges of zero reduced cost, arrivals at destinations of marginal cost).
    face_fixed
        Values of the other variables on the face (0 for edges; 0 or d/m for arrivals).
    budget_equality
        Whether the face also has ``sum y`` at its minimum (the budget row binds with a
        positive marginal cost).
    """

    ls_h: float
    z: np.ndarray
    face_free: np.ndarray
    face_fixed: np.ndarray
    budget_equality: bool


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
    if problem.formulation != "link":
        raise InputError("least_societal_latency: only the link form has unrestricted routes")
    sc = problem.scenario
    net = sc.network
    n, hub = net.n_nodes, sc.hub
    T = problem.terms
    e = np.flatnonzero(truck_edges(sc))
    c = T.ls_x[e]
    # parallel edges: keep the cheapest (a sparse matrix would add them up)
    order = np.lexsort((c, net.head[e], net.tail[e]))
    e, c = e[order], c[order]
    first = np.ones(e.size, dtype=bool)
    first[1:] = (net.tail[e][1:] != net.tail[e][:-1]) | (net.head[e][1:] != net.head[e][:-1])
    e, c = e[first], c[first]
    G = sp.csr_matrix((c, (net.tail[e], net.head[e])), shape=(n, n))  # explicit zeros are edges
    dist, pred = sp.csgraph.dijkstra(G, directed=True, indices=hub, return_predecessors=True)
    cap = sc.demand_parcels_h / sc.parcels_per_truck
    dest = np.flatnonzero(problem.reachable & (cap > 0))
    y = np.zeros(n)
    finite = dist[np.isfinite(dist)]
    tol = 1e-12 * float(finite.max(initial=0.0))
    y_face = np.zeros(n)                 # value on the face where fixed
    y_free = np.zeros(n, dtype=bool)
    equality = False
    if not problem.drones:
        y[dest] = cap[dest]
    else:
        y_min = float(-problem.qp.b_ineq[0]) if problem.info.get("budget_row") == "min-trucks" else 0.0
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
    # route y over the tree: subtree sums, deepest level first (depth by pointer doubling)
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
    z = problem.z_of(x, y)
    # the optimal face over z
    tight = np.zeros(net.n_edges, dtype=bool)
    ek = np.flatnonzero(truck_edges(sc))
    rc = T.ls_x[ek] + dist[net.tail[ek]] - dist[net.head[ek]]
    tight[ek[rc <= tol]] = True
    free = (problem.x_of_z.T @ tight.astype(float) + problem.y_of_z.T @ y_free.astype(float)) > 0
    fixed = problem.y_of_z.T @ y_face
    return SocietalOptimum(ls_h=float(T.ls_const + T.ls_x @ x), z=np.asarray(z), face_free=np.asarray(free),
                           face_fixed=np.asarray(fixed), budget_equality=equality)


def _constraints(scenario: Scenario, drones: bool, form: Formulation, paths: PathSet | None,
                 reachable: np.ndarray, path_hessian: str | None,
                 x_unit: float | None = None):
    """Maps z -> (x, y, f), the constraints over z, the fixed part of y and size info."""
    net = scenario.network
    n, m_e = net.n_nodes, net.n_edges
    m = scenario.parcels_per_truck
    cap = scenario.demand_parcels_h / m  # trucks/h that deliver all of v's demand by road
    # budget in y: (cT - m cD) sum y <= C0 - cD D
    budget_coef = scenario.truck_cost_usd_h - m * scenario.drone_cost_usd_h
    budget_rhs = scenario.budget_usd_h - scenario.drone_cost_usd_h * scenario.total_demand_parcels_h
    if form == "link" or path_hessian == "link-relaxation":
        # (the relaxation uses the destinations reachable within K: still contains P_K)
        return _link_constraints(scenario, drones, reachable, cap, budget_coef, budget_rhs, x_unit)
    if path_hessian == "hop-layered":
        from .hops import hop_layered_constraints

        # walks as long as the longest simple path of P_K cover P_K; longer ones only add cycles
        K = int(paths.lengths().max(initial=0)) if paths is not None else 0
        return hop_layered_constraints(scenario, drones, reachable, max(K, 1), cap, budget_coef, budget_rhs)
    assert paths is not None
    n_p = paths.n_paths
    A = paths.edge_incidence().tocsr()
    B = paths.end_incidence().tocsr()
    dest = np.flatnonzero(reachable)
    if path_hessian == "explicit":
        n_z = n_p
        f_of_z = sp.eye(n_p, format="csr")
        x_of_z, y_of_z = A, B
        link_rows, link_rhs = None, None
    else:
        n_z = n_p + m_e
        f_of_z = sp.eye(n_p, n_z, format="csr")
        x_of_z = sp.eye(m_e, n_z, k=n_p, format="csr")
        y_of_z = sp.hstack([B, sp.csr_matrix((n, m_e))], format="csr")
        # x = A f
        link_rows, link_rhs = sp.hstack([A, -sp.eye(m_e, format="csr")], format="csr"), np.zeros(m_e)
    lb, ub = np.zeros(n_z), np.full(n_z, np.inf)
    ends = y_of_z[dest]
    eq = [(link_rows, link_rhs)] if link_rows is not None else []
    ineq = []
    if drones:
        ineq.append((ends, cap[dest]))
        ineq.append(_budget_row(budget_coef, budget_rhs, y_of_z, drones))
    else:
        eq.append((ends, cap[dest]))
    A_eq = sp.vstack([r for r, _ in eq], format="csr") if eq else None
    b_eq = np.concatenate([b for _, b in eq]) if eq else None
    A_ineq = sp.vstack([r for r, _ in ineq], format="csr") if ineq else None
    b_ineq = np.concatenate([b for _, b in ineq]) if ineq else None
    return x_of_z, y_of_z, f_of_z, A_eq, b_eq, A_ineq, b_ineq, lb, ub, None, {}


def _link_constraints(scenario: Scenario, drones: bool, reachable: np.ndarray, cap: np.ndarray,
                      budget_coef: float, budget_rhs: float, x_unit: float | None = None):
    """The link form over the free variables only (exact; SPEC section 3).

    z = [x_E'; y_V'] where E' are the :func:`truck_edges` and V' the destinations trucks
    reach (with drones; without drones y = d / m is fixed and not a variable). Fixed
    variables are eliminated rather than handed to the solver as equality rows: x_e = 0
    on every other edge, y_v = 0 at nodes without demand or out of reach. Conservation
    rows exist only for the nodes the kept edges touch, and the budget row only if it can
    bind.
    """
    net = scenario.network
    n, m_e, hub = net.n_nodes, net.n_edges, scenario.hub
    keep_e = truck_edges(scenario)
    edges = np.flatnonzero(keep_e)
    ne = edges.size
    dest = np.flatnonzero(reachable & (cap > 0))  # reachable excludes the hub
    touched = np.zeros(n, dtype=bool)
    touched[net.head[edges]] = True
    touched[net.tail[edges]] = True
    touched[hub] = False
    rows = np.flatnonzero(touched)
    row_of = np.full(n, -1, dtype=np.int64)
    row_of[rows] = np.arange(rows.size)
    ny = dest.size if drones else 0
    nz = ne + ny
    # x in units of the total truck rate D/m by default (z_e = x_e / unit, a share of all
    # trucks): with flows of O(1) Clarabel needs a quarter fewer iterations on the city
    # networks. Solvers with absolute tolerances (OSQP) want unit 1 (plan/run_grid do so).
    unit = max(1.0, float(cap.sum())) if x_unit is None else float(x_unit)
    x_of_z = selection_csr(edges, m_e, 0, nz, unit)
    y_offset = None
    # conservation: inflow - outflow (- y) = 0 (or = d/m without drones) at the touched
    # nodes, written entry by entry (one sort instead of slicing the incidence matrix);
    # the hub has no row, and no kept edge enters it
    at_tail = row_of[net.tail[edges]] >= 0
    cols = np.arange(ne)
    r = [row_of[net.head[edges]], row_of[net.tail[edges]][at_tail]]
    c = [cols, cols[at_tail]]
    v = [np.full(ne, unit), np.full(int(at_tail.sum()), -unit)]
    if drones:
        y_of_z = selection_csr(dest, n, ne, nz, 1.0)
        r.append(row_of[dest])
        c.append(ne + np.arange(ny))
        v.append(-np.ones(ny))
        b_eq = np.zeros(rows.size)
    else:
        y_of_z = sp.csr_matrix((n, nz))
        y_offset = np.zeros(n)
        y_offset[dest] = cap[dest]
        b_eq = y_offset[rows]
    A_eq = csr_from_entries(np.concatenate(r), np.concatenate(c), np.concatenate(v), (rows.size, nz))
    lb = np.zeros(nz)
    ub = np.concatenate([np.full(ne, np.inf), cap[dest] if drones else np.zeros(0)])
    A_ineq = b_ineq = None
    budget = "none"
    if drones and ny:
        total = float(cap[dest].sum())
        if budget_coef < 0:  # trucks are the cheaper mode: the budget forces sum y >= y_min
            y_min = budget_rhs / budget_coef
            if y_min > 0:
                A_ineq = selection_csr(np.zeros(ny, dtype=np.int64), 1, ne, nz, -1.0)
                b_ineq = np.array([-y_min])
                budget = "min-trucks"
        elif budget_coef > 0:  # drones are cheaper: the budget caps sum y
            y_max = budget_rhs / budget_coef
            if y_max < total:
                A_ineq = selection_csr(np.zeros(ny, dtype=np.int64), 1, ne, nz, 1.0)
                b_ineq = np.array([y_max])
                budget = "max-trucks"
    info = {"edges_kept": int(ne), "nodes_kept": int(rows.size), "y_free": int(ny), "budget_row": budget,
            "row_nodes": rows, "x_unit_veh_h": unit}
    return x_of_z, y_of_z, None, A_eq, b_eq, A_ineq, b_ineq, lb, ub, y_offset, info


def _budget_row(coef: float, rhs: float, y_of_z: sp.csr_matrix, drones: bool):
    """The budget as one row over z, or None without drones (the cost is then fixed and checked)."""
    if not drones:
        return None, None
    row = sp.csr_matrix(coef * np.asarray(y_of_z.sum(axis=0)).ravel())
    return row, np.array([rhs])


def plain_link_qp(problem: DeliveryProblem) -> QP:
    """The link QP of SPEC section 3 written out over every edge and node, unreduced.

    ``z = [x (all edges); y (all nodes)]``; conservation at every node but the hub;
    ``x_e = 0`` on edges trucks may not use; ``0 <= y <= d/m`` where trucks reach (0
    elsewhere; ``y = d/m`` without drones); the budget row with drones. The objective is
    ``problem``'s (same gamma and units). A reference for tests and benchmark peers: the
    reduced QP that :func:`build_problem` hands the solver must have the same optimum.
    """
    sc = problem.scenario
    net = sc.network
    n, m_e = net.n_nodes, net.n_edges
    T = problem.terms
    s = problem.objective_scale
    keep = np.arange(n) != sc.hub
    A_eq = sp.hstack([net.incidence[keep], -sp.eye(n, format="csr")[keep]], format="csr")
    blocked = ~net.truck_usable(sc.hub)
    cap = sc.demand_parcels_h / sc.parcels_per_truck
    lb = np.zeros(m_e + n)
    ub = np.concatenate([np.where(blocked, 0.0, np.inf), np.where(problem.reachable, cap, 0.0)])
    A_ineq = b_ineq = None
    if problem.drones:
        coef = sc.truck_cost_usd_h - sc.parcels_per_truck * sc.drone_cost_usd_h
        A_ineq = sp.csr_matrix(np.concatenate([np.zeros(m_e), np.full(n, coef)]))
        b_ineq = np.array([sc.budget_usd_h - sc.drone_cost_usd_h * sc.total_demand_parcels_h])
    else:
        lb[m_e:] = ub[m_e:]
    return QP(P=sp.diags(np.concatenate([T.p_x * s, np.zeros(n)]), format="csc"),
              q=np.concatenate([T.q_x * s, T.q_y * s]), constant=T.constant * s,
              A_eq=A_eq, b_eq=np.zeros(n - 1), A_ineq=A_ineq, b_ineq=b_ineq, lb=lb, ub=ub)
