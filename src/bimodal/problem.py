"""The optimisation problem of SPEC section 5, assembled in sparse form.

:func:`build_problem` turns a :class:`~bimodal.scenario.Scenario`, a
:class:`~bimodal.latency.LatencyModel`, a gamma, the drone switch and a
:mod:`~bimodal.formulation` into a :class:`DeliveryProblem`: exactly one QP, its
variables' :mod:`~bimodal.layouts` layout and the per-edge weights. It refuses infeasible
input before anything is solved. How a problem is solved is :mod:`bimodal.strategies`'.

The QP objective is J in **seconds** (J is in hours in SPEC; the factor 3600 keeps the
solvers' absolute tolerances meaningful); :attr:`DeliveryProblem.objective_scale` says so.

With a convex piecewise-linear latency (``max-of-planes``, SPEC section 9) the problem is a
second-order cone program instead (:func:`cone_program`): epigraph variables appended to
the layout's z carry LR (a rotated cone per edge and plane) and LS (a linear row per edge
and plane); only Clarabel solves it.

Where the latency model keeps plans inside its fit domain (:class:`~bimodal.latency.FitDomainUse`
``stay`` or ``auto``), the problem bounds every edge's truck flow by the domain's
(:mod:`bimodal.fit_domain`): upper bounds on z where an edge's flow is one variable, rows
``x_e <= bound`` after the layout's inequality rows otherwise (:class:`TruckBounds`). The
same problem without them is kept beside (``TruckBounds.unbounded``): solved first, its
optimum is the bounded problem's where no bound binds (:mod:`bimodal.strategies.fit_domain`).
"""

from __future__ import annotations

import dataclasses
import threading
import time
import weakref
from dataclasses import dataclass
from typing import Callable, TypeVar

import numpy as np
import scipy.sparse as sp

from ._arrays import dot
from ._sparse import diagonal_csc
from .errors import InfeasibleError, InputError
from .formulation import (AllPaths, Formulation, GivenPaths, KShortestPaths, LinkForm, PathWriting,
                          resolve_formulation)
from .fit_domain import truck_bounds_veh_h
from .latency import EdgeLatency, FitDomainUse, LatencyModel
from .layouts import (ExplicitPathLayout, HopLayout, Layout, LiftedPathLayout, LinkLayout, QPRows,
                      build_hop_layout, build_link_layout, build_path_layout)
from .layouts.base import freeze
from .layouts.hub_paths import build_hub_path_layout
from .layouts.hubs import HubLinkLayout, build_hub_link_layout
from . import paths as path_sets
from .paths import PathSet
from .reach import reachable_nodes, truck_capacity_trucks_h
from .scenario import Scenario
from .solvers import QP, SOCRows

__all__ = [
    "plain_link_qp",
    "cone_program",
    "DeliveryProblem",
    "ObjectiveTerms",
    "PathScope",
    "TruckBounds",
    "build_problem",
    "layout_for",
    "objective_terms",
    "cheapest_budget_usd_h",
    "check_gamma",
    "OBJECTIVE_SCALE",
]

OBJECTIVE_SCALE = 3600.0  # QP objective unit: seconds (J itself is in hours)

_V = TypeVar("_V")

# What every problem of one scenario shares whatever its gamma: P_K's path set, the link
# layout with its rows, the last latency model's per-edge planes (most of build_problem on a
# small network, so repeated plans, e.g. the explorer's, pay them once). Scenario, RoadNetwork
# and LatencyModel are frozen, with read-only arrays, so an entry cannot go stale; entries go
# with their scenario (weak keys), at most _MEMO_ENTRIES per scenario, each of at most
# _MEMO_MAX_SIZE array entries (0.5 MB): on large networks building is a small part of a
# plan, and a plan's scenario would keep its arrays alive.
_MEMO: "weakref.WeakKeyDictionary[Scenario, dict]" = weakref.WeakKeyDictionary()
_MEMO_LOCK = threading.Lock()
_MEMO_ENTRIES = 8
_MEMO_MAX_SIZE = 1 << 16


def _memo(scenario: Scenario, key: tuple, build: Callable[[], _V],
          keep: Callable[[_V], bool] = lambda value: True,
          valid: Callable[[_V], bool] = lambda value: True) -> _V:
    """``build()``, computed once per ``scenario`` and ``key`` (a pure function of both);
    kept only if ``keep(value)``; a kept value that is not ``valid`` is built anew and
    replaced (one slot for inputs other than the scenario, e.g. the last latency model)."""
    with _MEMO_LOCK:
        entries = _MEMO.get(scenario)
        if entries is not None and key in entries and valid(entries[key]):
            return entries[key]
    value = build()  # outside the lock: other threads' problems need not wait
    if keep(value):
        with _MEMO_LOCK:
            entries = _MEMO.setdefault(scenario, {})
            if key not in entries and len(entries) >= _MEMO_ENTRIES:
                del entries[next(iter(entries))]  # the oldest
            entries[key] = value
    return value


def _edge_planes(scenario: Scenario, model: LatencyModel) -> tuple[np.ndarray, EdgeLatency]:
    """The model's per-edge all-vehicle weights (read-only) and the latency it charges, on the
    scenario's network: kept for the last model asked (both are deeply frozen; the kept entry
    holds the model, so an identical object is the same model)."""
    net = scenario.network

    def planes() -> tuple[LatencyModel, np.ndarray, EdgeLatency]:
        w = model.edge_weights(net.class_names, net.edge_class, net.length_km)
        w.setflags(write=False)
        return model, w, model.edge_latency(net.class_names, net.edge_class, net.length_km, weights=w)

    _, weights, latency = _memo(scenario, ("planes",), planes, keep=lambda kept: kept[1].size <= _MEMO_MAX_SIZE,
                                valid=lambda kept: kept[0] is model)
    return weights, latency


@dataclass(frozen=True, eq=False)
class ObjectiveTerms:
    """J(x, y) = 1/2 x' diag(p_x) x + q_x' x + q_y' y + constant, in hours (SPEC section 5).

    In a cone program (:func:`cone_program`) the edge terms live in the epigraph variables:
    ``p_x`` and ``q_x`` are 0, ``ls_x`` NaN (LS is not linear in x) and ``ls_const`` the part
    of LS on the edges no truck may use.
    """

    p_x: np.ndarray
    q_x: np.ndarray
    q_y: np.ndarray
    constant: float
    # societal latency LS = ls_x' x + ls_const, linear in x (used by the gamma = 0 tie-break)
    ls_x: np.ndarray
    ls_const: float
    gamma: float = 0.0


@dataclass(frozen=True, eq=False)
class PathScope:
    """Which destinations a formulation's trucks can reach, and over which path set.

    Attributes
    ----------
    reachable
        Nodes (the hub excluded) some truck route of the formulation ends at.
    paths
        The path set (path forms; for P_K its enumeration), None for the link form.
    how
        "by road", "within K edges", "by the k shortest paths": for messages.
    """

    reachable: np.ndarray
    paths: PathSet | None
    how: str

    @property
    def n_paths(self) -> int | None:
        return None if self.paths is None else self.paths.n_paths


@dataclass(frozen=True, eq=False)
class TruckBounds:
    """The fit domain's bound on edge truck flows in a problem (:mod:`bimodal.fit_domain`).

    Attributes
    ----------
    use
        ``STAY`` (a plan keeps them or there is none) or ``AUTO`` (kept where possible).
    bound_veh_h
        Per edge, the largest truck flow inside the domain (inf: none), read-only.
    edges
        The edges the QP bounds: a finite bound below the total truck rate, on an edge some
        variable puts trucks on.
    n_rows
        How many of the QP's inequality rows are these bounds, right after the layout's own
        (0: they are upper bounds on z).
    unbounded
        The same problem without them (its model extrapolates the fit).
    """

    use: FitDomainUse
    bound_veh_h: np.ndarray
    edges: np.ndarray
    n_rows: int
    unbounded: "DeliveryProblem"

    def __post_init__(self) -> None:
        freeze(self.bound_veh_h, self.edges)

    def violated(self, x_veh_h: np.ndarray, rtol: float = 1e-6) -> np.ndarray:
        """The bounded edges whose flow in ``x_veh_h`` exceeds the bound (by more than ``rtol``
        of it, or of 1 truck/h)."""
        b = self.bound_veh_h[self.edges]
        return self.edges[x_veh_h[self.edges] > b + rtol * np.maximum(b, 1.0)]


@dataclass(frozen=True, eq=False)
class DeliveryProblem:
    """One QP: scenario + latency weights + gamma + drones, a formulation and its layout.

    Attributes
    ----------
    form
        The formulation asked for (:mod:`bimodal.formulation`).
    layout
        The QP's variables (:mod:`bimodal.layouts`): a :class:`~bimodal.layouts.LinkLayout`
        for the link form, or for the link relaxation of P_K (``is_relaxation``), a
        :class:`~bimodal.layouts.HopLayout` or a path-variable layout for a path form.
    weights
        Per-edge all-vehicle latency weights (the paper's plane), shape (n_edges, 3): w0 [h],
        w1, w2 [h per veh/h]; free-flow times for path sets.
    latency
        The latency the objective charges (``latency_model.latency``): the planes of
        delivering trucks and of nominal traffic per edge (SPEC section 9).
    qp
        The quadratic program over ``z`` (objective in seconds).
    scope
        The destinations the formulation reaches and its path set.
    cheapest_budget_usd_h
        The least budget any plan needs (SPEC section 5); with several hubs or drone
        limits, the cost of every parcel at its cheapest allowed mode and hub (a lower bound).
    build_seconds
        Wall time of :func:`build_problem` (path enumeration included).
    truck_bounds
        The fit domain's bounds on edge truck flows in the QP (None: none, the model
        extrapolates or no bound can bind).
    """

    scenario: Scenario
    latency_model: LatencyModel
    gamma: float
    drones: bool
    form: Formulation
    layout: Layout
    weights: np.ndarray
    terms: ObjectiveTerms
    qp: QP
    scope: PathScope
    cheapest_budget_usd_h: float
    build_seconds: float
    objective_scale: float = OBJECTIVE_SCALE
    latency: EdgeLatency | None = None
    truck_bounds: TruckBounds | None = None

    def __post_init__(self) -> None:
        if self.latency is None:  # the paper's: the all-vehicle plane for trucks and cars
            object.__setattr__(self, "latency", EdgeLatency.of_weights(self.weights))

    @property
    def formulation(self) -> str:
        """"link" or "path": the formulation the QP writes (the layout's)."""
        return self.layout.formulation

    @property
    def is_relaxation(self) -> bool:
        """Whether this is the link QP standing in for a path form (its relaxation)."""
        return isinstance(self.layout, LinkLayout) and not isinstance(self.form, LinkForm)

    @property
    def reachable(self) -> np.ndarray:
        return self.scope.reachable

    @property
    def n_variables(self) -> int:
        return self.qp.n

    @property
    def n_paths(self) -> int | None:
        """Size of the formulation's path set (None for the link form)."""
        return self.scope.n_paths

    @property
    def paths(self) -> PathSet | None:
        """The formulation's path set (None for the link form)."""
        return self.scope.paths

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Edge truck flows x (veh/h) and truck arrivals y (trucks/h) of a solution z."""
        return self.layout.split(z)

    def with_gamma(self, gamma: float) -> "DeliveryProblem":
        """The same instance at another gamma, reusing the layout and constraint rows."""
        t0 = time.perf_counter()
        g = check_gamma(gamma)
        if not self.latency.is_affine:  # a cone program: its epigraph rows are rebuilt with it
            return build_problem(self.scenario, self.latency_model, gamma=g, drones=self.drones, formulation=self.form,
                                 layout=type(self.layout), x_unit_veh_h=getattr(self.layout, "x_unit_veh_h", None))
        T = objective_terms(self.scenario, self.latency, g)
        old = self.qp
        rows = QPRows(A_eq=old.A_eq, b_eq=old.b_eq, A_ineq=old.A_ineq, b_ineq=old.b_ineq)
        qp = _qp(self.layout, rows, T)  # (the layout's and the rows' truck bounds with them)
        tb = self.truck_bounds
        return DeliveryProblem(
            scenario=self.scenario, latency_model=self.latency_model, gamma=g, drones=self.drones, form=self.form,
            layout=self.layout, weights=self.weights, terms=T, qp=qp, scope=self.scope,
            cheapest_budget_usd_h=self.cheapest_budget_usd_h, build_seconds=time.perf_counter() - t0,
            latency=self.latency,
            truck_bounds=None if tb is None else dataclasses.replace(tb, unbounded=tb.unbounded.with_gamma(g)),
        )


def check_gamma(gamma: float) -> float:
    """``gamma`` as a float in [0, 1], or an :class:`InputError` naming it."""
    try:
        g = float(gamma)
    except (TypeError, ValueError) as err:
        raise InputError(f"gamma is {gamma!r}, expected a number in [0, 1]", parameter="gamma",
                         value=gamma) from err
    if not (np.isfinite(g) and 0.0 <= g <= 1.0):
        raise InputError(f"gamma is {gamma!r}, expected a number in [0, 1]", parameter="gamma", value=gamma)
    return g


def objective_terms(scenario: Scenario, latency: EdgeLatency | np.ndarray, gamma: float) -> ObjectiveTerms:
    """The coefficients of J in link space (SPEC sections 5 and 9), hours.

    ``latency`` is the problem's :class:`~bimodal.latency.EdgeLatency` (an affine kind: the
    trucks' plane in LR, the cars' plane in LS), or the paper's all-vehicle weights
    (n_edges, 3) for both.
    """
    lat = latency if isinstance(latency, EdgeLatency) else EdgeLatency.of_weights(latency)
    m = scenario.parcels_per_truck
    D = scenario.total_demand_parcels_h
    beta = scenario.beta_veh_h
    f0 = scenario.network.nominal_flow_veh_h
    wT, wC = lat.truck_plane, lat.car_plane
    w0, w1, w2 = wT[:, 0], wT[:, 1], wT[:, 2]
    lA = scenario.drone_latency_h
    d = scenario.demand_parcels_h
    ls_x = (wC[:, 1] + wC[:, 2]) * f0 / beta
    ls_const = dot(f0, wC[:, 0] + wC[:, 2] * f0) / beta
    return ObjectiveTerms(
        p_x=2.0 * gamma * m * (w1 + w2) / D,
        q_x=gamma * m * (w0 + w2 * f0) / D + (1.0 - gamma) * ls_x,
        q_y=-gamma * m * lA / D,
        constant=gamma * dot(d, lA) / D + (1.0 - gamma) * ls_const,
        ls_x=ls_x,
        ls_const=ls_const,
        gamma=float(gamma),
    )


def cheapest_budget_usd_h(scenario: Scenario, reachable: np.ndarray) -> float:
    """The least budget any plan needs: the cheaper mode where trucks reach, drones elsewhere."""
    d = scenario.demand_parcels_h
    per_parcel_truck = scenario.truck_cost_usd_h / scenario.parcels_per_truck
    cheap = min(per_parcel_truck, scenario.drone_cost_usd_h)
    return float(d[reachable].sum() * cheap + d[~reachable].sum() * scenario.drone_cost_usd_h)


def budget_in_trucks(scenario: Scenario) -> tuple[float, float]:
    """The budget as a row in y: ``coef * sum(y) <= rhs`` with (cT - m cD) and C0 - cD D."""
    coef = scenario.truck_cost_usd_h - scenario.parcels_per_truck * scenario.drone_cost_usd_h
    rhs = scenario.budget_usd_h - scenario.drone_cost_usd_h * scenario.total_demand_parcels_h
    return coef, rhs


def layout_for(form: Formulation) -> type[Layout]:
    """The layout of ``form``'s QP.

    P_K written ``AUTO`` gets its link relaxation (a :class:`LinkLayout` over the
    destinations P_K reaches), which the link-relaxation strategy solves and certifies,
    or replaces by the hop-layered QP (:mod:`bimodal.strategies.relaxation`).
    """
    if isinstance(form, LinkForm):
        return LinkLayout
    if form.writing is PathWriting.EXPLICIT:
        return ExplicitPathLayout
    if isinstance(form, AllPaths):
        return {PathWriting.AUTO: LinkLayout, PathWriting.HOP_LAYERED: HopLayout}.get(form.writing,
                                                                                      LiftedPathLayout)
    return LiftedPathLayout


def path_scope(scenario: Scenario, weights: np.ndarray, form: Formulation) -> PathScope:
    """The path set and reachable destinations of ``form`` (enumerating P_K or k shortest)."""
    net = scenario.network
    if isinstance(form, LinkForm):
        return PathScope(reachable=reachable_nodes(scenario), paths=None, how="by road")
    dest = scenario.demand_parcels_h > 0
    if isinstance(form, GivenPaths):
        paths, how = form.paths, "by the given paths"
    elif isinstance(form, KShortestPaths):
        paths = path_sets.k_shortest_paths(net, scenario.hub, form.k, weights[:, 0], destinations=np.flatnonzero(dest))
        how = f"by the {form.k} shortest paths"
    else:
        # P_K depends on the scenario and K alone (a PathSet is immutable): enumerated once
        paths = _memo(scenario, ("paths", form.max_edges, form.max_paths),
                      lambda: path_sets.enumerate_paths(net, scenario.hub, form.max_edges, max_paths=form.max_paths,
                                                        destinations=dest),
                      keep=lambda p: p.edges.size <= _MEMO_MAX_SIZE)
        how = f"within {form.max_edges} edges"
    reachable = np.zeros(net.n_nodes, dtype=bool)
    reachable[paths.end_node] = True
    reachable[scenario.hub] = False
    return PathScope(reachable=reachable, paths=paths, how=how)


def build_problem(
    scenario: Scenario,
    latency_model: LatencyModel,
    *,
    gamma: float,
    drones: bool = True,
    formulation: str | Formulation | None = None,
    max_path_edges: int | None = None,
    k_shortest: int | None = None,
    budget_usd_h: float | None = None,
    paths: PathSet | None = None,
    max_paths: int = 2_000_000,
    path_hessian: str | PathWriting = PathWriting.AUTO,
    layout: type[Layout] | None = None,
    x_unit_veh_h: float | None = None,
) -> DeliveryProblem:
    """Assemble the QP of SPEC section 5 and refuse infeasible input with the numbers.

    Parameters
    ----------
    scenario
        The delivery scenario.
    latency_model
        Per-class latency weights (every class of the network must be present); the latency
        the objective charges is its :attr:`~bimodal.latency.LatencyModel.latency` (the
        scenario's ``latency`` where the model has none selected; SPEC section 9).
    gamma
        Weight of parcel latency against societal latency, in [0, 1].
    drones
        With drones (0 <= dR_v <= d_v) or without (dR_v = d_v).
    formulation
        A :mod:`~bimodal.formulation` object, or ``"path"`` / ``"link"`` (default: the
        scenario's), then read with ``max_path_edges``, ``k_shortest``, ``paths``,
        ``path_hessian`` and ``max_paths`` (see
        :func:`~bimodal.formulation.resolve_formulation`).
    budget_usd_h
        Override the scenario's budget C0.
    layout
        Write the formulation with this layout instead of its own: ``LinkLayout`` for a
        path form gives its link relaxation (the link QP over the destinations the path
        set reaches; a lower bound, see :mod:`bimodal.strategies.relaxation`);
        ``HubLinkLayout`` writes the link form of SPEC section 8 (hubs, drone edges) also
        for the paper's one-hub set-up, which it then solves to the same optimum. Scenarios
        with several hubs or drone limits always get ``HubLinkLayout``.
    x_unit_veh_h
        Link layout: the unit of the edge-flow variables (z_e = x_e / unit). Default: the
        total truck rate D/m, which makes the flows O(1) (for Clarabel);
        :func:`~bimodal.solvers.flow_unit_veh_h` gives each backend's. The optimum does
        not depend on it.

    Raises
    ------
    InputError
        gamma outside [0, 1], a bad formulation, a path set too large.
    InfeasibleError
        Budget below the cheapest feasible budget, or a destination trucks cannot reach in
        a run without drones.

    Notes
    -----
    Problems built from the same ``scenario`` object share its P_K path set and its link
    layout (read-only, computed on the first build); each gets its own QP.
    """
    t0 = time.perf_counter()
    g = check_gamma(gamma)
    if scenario.latency is not None and latency_model.selected is None:
        latency_model = latency_model.with_latency(scenario.latency)  # the scenario's, unless the model's is chosen
    if drones and scenario.drones_unavailable:
        raise InputError(f"scenario {scenario.name!r} has no drones to plan with ({scenario.drones_unavailable}); "
                         "plan without drones", parameter="drones")
    if budget_usd_h is not None:
        scenario = scenario.replace(budget_usd_h=float(budget_usd_h))
    if isinstance(formulation, (LinkForm, AllPaths, KShortestPaths, GivenPaths)):
        form = formulation
    else:
        form = resolve_formulation(formulation, default=scenario.formulation, max_path_edges=max_path_edges,
                                   k_shortest=k_shortest, default_max_path_edges=scenario.max_path_edges,
                                   default_k_shortest=scenario.k_shortest, paths=paths,
                                   path_hessian=path_hessian, max_paths=max_paths)
    net = scenario.network
    weights, latency = _edge_planes(scenario, latency_model)
    if not scenario.is_paper_case or layout is HubLinkLayout:
        return _build_operations_problem(scenario, latency_model, g, drones, form, weights, latency, t0,
                                         x_unit_veh_h)
    scope = path_scope(scenario, weights, form)
    kind = layout or layout_for(form)
    cheapest = _check_feasible(scenario, drones, scope.reachable, scope.how)
    cap = truck_capacity_trucks_h(scenario)
    coef, rhs = budget_in_trucks(scenario)
    if kind is LinkLayout:
        # (the relaxation of a path form uses the destinations it reaches: still contains it)
        def link() -> tuple[LinkLayout, QPRows]:
            lay, rows = build_link_layout(scenario, drones, scope.reachable, cap, coef, rhs, x_unit_veh_h)
            freeze(rows.A_eq, rows.b_eq, rows.A_ineq, rows.b_ineq)  # shared by the problems and their QPs
            return lay, rows

        if isinstance(form, (LinkForm, AllPaths)):  # reach from the scenario and the form alone: kept
            lay, rows = _memo(scenario, ("link-layout", form, drones, x_unit_veh_h), link,
                              keep=lambda kept: kept[1].A_eq.nnz + kept[0].x_of_z.nnz <= _MEMO_MAX_SIZE)
        else:
            lay, rows = link()
    elif kind is HopLayout:
        if not isinstance(form, AllPaths):
            raise InputError("layout: the hop-layered QP needs the full path set P_K (max_path_edges)",
                             parameter="path_hessian", value=kind.__name__)
        # walks as long as the longest simple path of P_K cover P_K; longer ones only add cycles
        K = int(scope.paths.lengths().max(initial=0))
        lay, rows = build_hop_layout(scenario, drones, scope.reachable, max(K, 1), cap, coef, rhs,
                                     scope.paths.n_paths)
    elif kind in (LiftedPathLayout, ExplicitPathLayout):
        lay, rows = build_path_layout(scope.paths, net.n_nodes, net.n_edges, drones, scope.reachable, cap, coef,
                                      rhs, lifted=kind is LiftedPathLayout)
    else:
        raise InputError(f"layout: unknown layout {kind!r}", parameter="layout", value=kind)
    lay, T, qp = _program(scenario, form, lay, rows, latency, g)
    return _within_fit_domain(DeliveryProblem(
        scenario=scenario, latency_model=latency_model, gamma=g, drones=drones, form=form, layout=lay,
        weights=weights, terms=T, qp=qp, scope=scope,
        cheapest_budget_usd_h=cheapest,
        build_seconds=time.perf_counter() - t0, latency=latency,
    ), t0)


def _build_operations_problem(scenario: Scenario, latency_model: LatencyModel, gamma: float, drones: bool,
                              form: Formulation, weights: np.ndarray, latency: EdgeLatency, t0: float,
                              x_unit: float | None) -> DeliveryProblem:
    """Several hubs or drone limits (SPEC section 8): the link form over hubs and drone edges."""
    ops = scenario.ops
    cheapest = _check_fleets(scenario, drones)
    net = scenario.network
    reachable = np.zeros(net.n_nodes, dtype=bool)
    paths = None
    if isinstance(form, LinkForm):
        lay, rows = build_hub_link_layout(scenario, ops, drones, x_unit)
        reachable[lay.destinations] = True
        how = "by road"
    else:
        paths, path_hub, how = _paths_from_every_hub(scenario, weights, form)
        lay, rows = build_hub_path_layout(scenario, ops, drones, paths, path_hub)
        reachable[paths.end_node] = True
    lay, T, qp = _program(scenario, form, lay, rows, latency, gamma)
    return _within_fit_domain(DeliveryProblem(
        scenario=scenario, latency_model=latency_model, gamma=gamma, drones=drones, form=form, layout=lay,
        weights=weights, terms=T, qp=qp, scope=PathScope(reachable=reachable, paths=paths, how=how),
        cheapest_budget_usd_h=cheapest, build_seconds=time.perf_counter() - t0, latency=latency,
    ), t0)


def _within_fit_domain(problem: DeliveryProblem, t0: float) -> DeliveryProblem:
    """``problem`` with the fit domain's truck bounds (:class:`TruckBounds`) where its model
    keeps plans inside the domain and a bound can bind; else ``problem`` itself."""
    model, sc = problem.latency_model, problem.scenario
    use = model.fit_domain
    if use is FitDomainUse.EXTRAPOLATE:
        return problem
    net = sc.network
    bound = _memo(sc, ("truck-bounds",), lambda: (model, _readonly(truck_bounds_veh_h(net, model))),
                  valid=lambda kept: kept[0] is model)[1]
    X = problem.layout.x_of_z.tocsr()
    per_edge = np.diff(X.indptr)
    total_trucks = float(truck_capacity_trucks_h(sc).sum())
    edges = np.flatnonzero((per_edge > 0) & (bound < total_trucks))
    if edges.size == 0:
        return problem
    free = dataclasses.replace(problem, latency_model=_extrapolating(sc, model))
    qp, lay = problem.qp, problem.layout
    first = X.indptr[edges]
    if np.all(per_edge[edges] == 1) and np.all(X.data[first] > 0):
        # each bounded edge's flow is one variable (times its unit): an upper bound on it
        ub = np.array(qp.ub_full, dtype=float)
        cols = X.indices[first]
        np.minimum.at(ub, cols, bound[edges] / X.data[first])  # (several edges may share one: a path)
        lay = dataclasses.replace(lay, ub=_readonly(ub[:lay.n_z].copy()))
        qp = qp.with_upper_bounds(ub)
        n_rows = 0
    else:
        XE = X[edges]
        A = XE if XE.shape[1] == qp.n else sp.hstack([XE, sp.csr_matrix((edges.size, qp.n - XE.shape[1]))],
                                                     format="csr")
        qp = qp.with_rows(A, bound[edges])
        n_rows = int(edges.size)
    tb = TruckBounds(use=use, bound_veh_h=bound, edges=edges, n_rows=n_rows, unbounded=free)
    return dataclasses.replace(problem, layout=lay, qp=qp, truck_bounds=tb, build_seconds=time.perf_counter() - t0)


def _extrapolating(scenario: Scenario, model: LatencyModel) -> LatencyModel:
    """``model`` extrapolating its fit (one object per model, for the memo of its planes)."""
    return _memo(scenario, ("extrapolating",), lambda: (model, model.with_fit_domain(FitDomainUse.EXTRAPOLATE)),
                 valid=lambda kept: kept[0] is model)[1]


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _paths_from_every_hub(scenario: Scenario, weights: np.ndarray,
                          form: Formulation) -> tuple[PathSet, np.ndarray, str]:
    """The path form's paths from every hub (each hub's P_K or k shortest), and each path's hub."""
    from .layouts.hub_paths import concat_path_sets

    if form.writing not in (PathWriting.AUTO, PathWriting.LIFTED):
        raise InputError(f"path_hessian: several hubs are written with path variables (lifted), not "
                         f"{form.writing.value!r}", parameter="path_hessian", value=form.writing.value)
    net = scenario.network
    hubs = scenario.ops.hubs.node
    dest = scenario.demand_parcels_h > 0
    if isinstance(form, GivenPaths):
        start = form.paths.start_node(net) if form.paths.n_paths else np.zeros(0, np.int64)
        hub_of = np.full(net.n_nodes, -1, dtype=np.int64)
        hub_of[hubs] = np.arange(hubs.size)
        if np.any(hub_of[start] < 0):
            p = int(np.flatnonzero(hub_of[start] < 0)[0])
            raise InputError(f"paths: path {p} starts at node {int(net.node_ids[start[p]])}, which is not a hub",
                             parameter="paths")
        return form.paths, hub_of[start], "by the given paths"
    sets = []
    for h in hubs:
        if isinstance(form, KShortestPaths):
            sets.append(path_sets.k_shortest_paths(net, int(h), form.k, weights[:, 0],
                                                   destinations=np.flatnonzero(dest)))
        else:
            sets.append(path_sets.enumerate_paths(net, int(h), form.max_edges, max_paths=form.max_paths,
                                                  destinations=dest))
    path_hub = np.repeat(np.arange(hubs.size), [s.n_paths for s in sets])
    how = (f"by the {form.k} shortest paths from each hub" if isinstance(form, KShortestPaths)
           else f"within {form.max_edges} edges of a hub")
    return concat_path_sets(net, sets), path_hub, how


def _check_fleets(scenario: Scenario, drones: bool) -> float:
    """Refuse fleets too small for the demand they must carry, and a budget below every parcel's
    cheapest allowed mode and hub, with the shortfall; return that least cost ($/h)."""
    ops = scenario.ops
    H = ops.hubs
    d = scenario.demand_parcels_h
    de = ops.drone_edges
    flyable = np.zeros(d.size, dtype=bool)
    if drones:
        flyable[de.node] = True
    # parcels that must go by truck: the share drones may not carry, and every parcel of a
    # destination with no drone edge
    by_truck = float(np.sum(np.where(flyable, (1.0 - ops.payload_share) * d, d)))
    truck_cap = float(np.sum(H.truck_fleet_trucks_h)) * scenario.parcels_per_truck
    if by_truck > truck_cap * (1 + 1e-9):
        raise InfeasibleError(
            f"infeasible: the truck fleets carry at most {truck_cap:,.0f} parcels/h, but {by_truck:,.0f} parcels/h "
            f"must go by truck (payload shares, destinations no drone may serve): short by "
            f"{(by_truck - truck_cap) / scenario.parcels_per_truck:,.1f} trucks/h",
            parameter="truck_fleet_trucks_h", capacity_parcels_h=truck_cap, needed_parcels_h=by_truck)
    # all parcels: the truck fleets plus what the drone fleets may fly (within the payload shares)
    may_fly = float(np.sum(np.where(flyable, ops.payload_share * d, 0.0)))
    drone_cap = min(float(np.sum(H.drone_fleet_parcels_h)), may_fly) if drones else 0.0
    total = float(d.sum())
    if total > (truck_cap + drone_cap) * (1 + 1e-9):
        raise InfeasibleError(
            f"infeasible: the demand is {total:,.0f} parcels/h, but the truck fleets carry at most {truck_cap:,.0f} "
            f"and the drone fleets fly at most {drone_cap:,.0f}: short by {total - truck_cap - drone_cap:,.0f} "
            "parcels/h; raise a truck_fleet_trucks_h or drone_fleet_parcels_h",
            parameter="truck_fleet_trucks_h", capacity_parcels_h=truck_cap + drone_cap, needed_parcels_h=total)
    # the budget: at least every parcel at its cheapest allowed mode (a lower bound on any plan's cost)
    m = scenario.parcels_per_truck
    truck_parcel = float(H.truck_cost_usd_h.min()) / m
    cheapest_drone = np.full(d.size, np.inf)
    if drones and de.n_edges:
        np.minimum.at(cheapest_drone, de.node, de.cost_usd_parcel)
    pi = np.where(np.isfinite(cheapest_drone), ops.payload_share, 0.0)
    flyable_share = np.minimum(pi, 1.0)
    per_parcel = flyable_share * np.minimum(cheapest_drone, truck_parcel) + (1 - flyable_share) * truck_parcel
    need = float(np.sum(d * np.where(np.isfinite(per_parcel), per_parcel, truck_parcel)))
    if scenario.budget_usd_h < need * (1 - 1e-12):
        raise InfeasibleError(
            f"infeasible: budget C0 = ${scenario.budget_usd_h:,.2f}/h is below ${need:,.2f}/h, the cost of every "
            f"parcel at its cheapest allowed mode and hub (short by ${need - scenario.budget_usd_h:,.2f}/h); "
            f"raise budget_usd_h to at least {need:,.2f}",
            parameter="budget_usd_h", value=scenario.budget_usd_h, needed=need)
    return need


def _program(scenario: Scenario, form: Formulation, layout: Layout, rows: QPRows, latency: EdgeLatency,
             gamma: float) -> tuple[Layout, ObjectiveTerms, QP]:
    """The QP of an affine latency, or the cone program of a maximum of planes (with its
    layout extended by the epigraph variables)."""
    if latency.is_affine:
        T = objective_terms(scenario, latency, gamma)
        return layout, T, _qp(layout, rows, T)
    if isinstance(layout, HopLayout):
        raise InputError(
            f"formulation: {form.name} is written hop-layered here, and a max-of-planes latency (a cone program) is "
            "written in the link form and the path forms with path variables only; use the link formulation, "
            "k_shortest, or path_hessian 'lifted'", parameter="formulation", value=form.name)
    return cone_program(scenario, layout, rows, latency, gamma)


def cone_program(scenario: Scenario, layout: Layout, rows: QPRows, latency: EdgeLatency,
                 gamma: float) -> tuple[Layout, ObjectiveTerms, QP]:
    """The second-order cone program of SPEC section 9 over ``layout``'s z and epigraph variables.

    With ``l^T_e(x) = max_k (a_k + b_k x)`` (a_k = w0_k + w2_k f0_e, b_k = w1_k + w2_k > 0)
    LR = m sum_e r_e where ``r_e >= a_k x_e + b_k x_e^2`` for every plane k: a rotated cone,
    written ``||(t - 1, 2 sqrt(beta) xi)|| <= t + 1`` in scaled units (``xi = x_e / u``,
    ``r_e = rho_e r~_e``, ``t = r~_e - a_k u xi / rho_e``, ``beta = b_k u^2 / rho_e``);
    LS = (1/beta) sum_e f0_e s_e with ``s_e >= c_k + d_k x_e`` (the cars' planes) on the
    edges trucks may use, and ``f0_e l^C_e(0)`` a constant on the others. ``u`` is the total
    truck rate D/m, ``rho_e`` and the scale of s_e an edge's latency at 1% of it, so that
    the epigraph variables are O(1) for the interior point.

    Returns the layout with the epigraph variables appended (zero columns in its maps, bounds
    ``>= 0``), the objective terms (edge terms 0, see :class:`ObjectiveTerms`) and the program.
    """
    net = scenario.network
    m, D, beta = scenario.parcels_per_truck, scenario.total_demand_parcels_h, scenario.beta_veh_h
    f0 = net.nominal_flow_veh_h
    X = layout.x_of_z.tocsr()
    n = X.shape[1]
    E = np.flatnonzero(np.diff(X.indptr) > 0)  # edges some variable puts trucks on
    u = max(1.0, D / m)
    scale = OBJECTIVE_SCALE
    # trucks: a, b per (edge, plane); rho_e > 0 since every b > 0
    wt = latency.truck[E]
    a = wt[:, :, 0] + wt[:, :, 2] * f0[E, None]
    b = wt[:, :, 1] + wt[:, :, 2]
    rho = u * (a + 0.01 * u * b).max(axis=1)
    # cars: c, d per (edge, plane) on the edges with nominal flow that trucks may use
    S = E[f0[E] > 0]
    wc = latency.car[S]
    c = wc[:, :, 0] + wc[:, :, 2] * f0[S, None]
    d = wc[:, :, 1] + wc[:, :, 2]
    lam = (c + 0.01 * u * d).max(axis=1)
    off = np.ones(net.n_edges, dtype=bool)
    off[E] = False
    cars_fixed = dot(f0[off], latency.car_h(np.zeros(net.n_edges), f0)[off])
    nE, nS, K = E.size, S.size, a.shape[1]
    n2 = n + nE + nS
    # objective: the drone terms through the layout (fixed arrivals included), then r~ and s~
    lA = scenario.drone_latency_h
    T = ObjectiveTerms(p_x=np.zeros(net.n_edges), q_x=np.zeros(net.n_edges), q_y=-gamma * m * lA / D,
                       constant=gamma * dot(scenario.demand_parcels_h, lA) / D + (1.0 - gamma) * cars_fixed / beta,
                       ls_x=np.full(net.n_edges, np.nan), ls_const=cars_fixed / beta, gamma=float(gamma))
    q_z, constant = layout.linear_and_constant(T, scale)
    q = np.concatenate([q_z, scale * gamma * m * rho / D, scale * (1.0 - gamma) * f0[S] * lam / beta])

    def widen(M: sp.spmatrix | None) -> sp.csr_matrix | None:
        return None if M is None else sp.hstack([M, sp.csr_matrix((M.shape[0], n2 - n))], format="csr")

    XE = X[E]
    r_cols = sp.csr_matrix((np.ones(nE), (np.arange(nE), n + np.arange(nE))), shape=(nE, n2))
    XE2 = widen(XE)
    # cone blocks (k, e): rows t+1, t-1, 2 sqrt(beta) xi of s = b - A z, each block 3 rows
    chunks, bs = [], []
    for k in range(K):
        alpha = a[:, k] / rho  # per veh/h of x: t = r~ - alpha x
        root = 2.0 * np.sqrt(b[:, k] / rho)  # 2 sqrt(beta) xi = 2 sqrt(b / rho) x
        t_row = sp.diags(alpha) @ XE2 - r_cols
        chunk = sp.vstack([t_row, t_row, -(sp.diags(root) @ XE2)], format="csr")
        order = (np.arange(3)[None, :] * nE + np.arange(nE)[:, None]).reshape(-1)  # block by block
        chunks.append(chunk[order])
        bs.append(np.tile([1.0, -1.0, 0.0], nE))
    soc = SOCRows(A=sp.vstack(chunks, format="csr"), b=np.concatenate(bs), dims=(3,) * (nE * K)) if nE else None
    # cars: d_k x_e - lam_e s~_e <= -c_k, scaled by 1/lam_e
    XS2 = widen(X[S])
    s_cols = sp.csr_matrix((np.ones(nS), (np.arange(nS), n + nE + np.arange(nS))), shape=(nS, n2))
    Kc = c.shape[1] if nS else 0  # (the cars may carry another number of planes than the trucks)
    car_rows = [sp.diags(d[:, k] / lam) @ XS2 - s_cols for k in range(Kc)]
    car_b = [-c[:, k] / lam for k in range(Kc)]
    A_ineq, b_ineq = widen(rows.A_ineq), rows.b_ineq
    if car_rows:
        A_ineq = sp.vstack(([A_ineq] if A_ineq is not None else []) + car_rows, format="csr")
        b_ineq = np.concatenate(([b_ineq] if b_ineq is not None else []) + car_b)
    lb = np.concatenate([layout.lb, np.zeros(nE + nS)])
    ub = np.concatenate([layout.ub, np.full(nE + nS, np.inf)])
    changes = {"x_of_z": widen(layout.x_of_z), "y_of_z": widen(layout.y_of_z), "lb": lb, "ub": ub}
    if hasattr(layout, "f_of_z"):
        changes["f_of_z"] = widen(layout.f_of_z)
    wide = dataclasses.replace(layout, **changes)
    qp = QP(P=sp.csc_matrix((n2, n2)), q=q, constant=constant, A_eq=widen(rows.A_eq), b_eq=rows.b_eq,
            A_ineq=A_ineq, b_ineq=b_ineq, lb=lb, ub=ub, soc=soc)
    return wide, T, qp


def _qp(layout: Layout, rows: QPRows, T: ObjectiveTerms) -> QP:
    """The QP over the layout's z: J's terms mapped through x_of_z and y_of_z, in seconds."""
    s = OBJECTIVE_SCALE
    X = layout.x_of_z
    if layout.diagonal_hessian:
        # x is a (scaled) block of z: P = X' diag(p_x) X is diagonal
        P = diagonal_csc(layout.hessian_diagonal(T.p_x * s))
    else:
        # path space (dense wherever paths share edges), or the copies of an edge across
        # hop layers (one small block per edge)
        P = (X.T @ sp.diags(T.p_x * s) @ X).tocsc()
    q, constant = layout.linear_and_constant(T, s)
    q = np.asarray(q, dtype=float)
    freeze(P, q)  # (the QP shares frozen data, as it does the layout's rows and bounds)
    return QP(P=P, q=q, constant=constant, A_eq=rows.A_eq, b_eq=rows.b_eq,
              A_ineq=rows.A_ineq, b_ineq=rows.b_ineq, lb=layout.lb, ub=layout.ub)


def _check_feasible(scenario: Scenario, drones: bool, reachable: np.ndarray, how: str) -> float:
    """Refuse a plan no budget or road allows; return :func:`cheapest_budget_usd_h`."""
    d = scenario.demand_parcels_h
    ids = scenario.network.node_ids
    unreachable = np.flatnonzero((d > 0) & ~reachable)
    if not drones and unreachable.size:
        shown = ", ".join(str(int(ids[v])) for v in unreachable[:10]) + (" ..." if unreachable.size > 10 else "")
        hint = "allow drones" + ("" if how == "by road" else " or use the link formulation")
        raise InfeasibleError(
            f"infeasible without drones: {unreachable.size} destination(s) with demand cannot be reached "
            f"from hub {int(ids[scenario.hub])} {how} (nodes {shown}; "
            f"{d[unreachable].sum():,.0f} parcels/h); {hint}",
            parameter="drones", unreachable_nodes=[int(ids[v]) for v in unreachable],
        )
    m, cT = scenario.parcels_per_truck, scenario.truck_cost_usd_h
    cheapest = cheapest_budget_usd_h(scenario, reachable)
    if drones:
        need = cheapest
        what = "the cheapest feasible budget"
    else:
        need = float(d.sum() * cT / m)
        what = "the cost of delivering every parcel by truck"
    C0 = scenario.budget_usd_h
    if C0 < need * (1 - 1e-12):
        raise InfeasibleError(
            f"infeasible: budget C0 = ${C0:,.2f}/h is below {what}, ${need:,.2f}/h "
            f"(short by ${need - C0:,.2f}/h); raise budget_usd_h to at least {need:,.2f}",
            parameter="budget_usd_h", value=C0, needed=need,
        )
    return cheapest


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
