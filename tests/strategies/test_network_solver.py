"""Tests of bimodal.strategies.network: the link form solved by its network structure.

The network solver must reach Clarabel's optimum (relative 1e-7 in the objective, the
unique edge flows close) on every built-in scenario and on hundreds of seeded random
networks, certify it by KKT residuals computed from its primal and dual alone (and that
certificate must fail on a perturbed solution), and hand what it does not solve to
Clarabel, saying so.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bimodal.errors import InfeasibleError
from bimodal.latency import default_latency_model  # with the paper's plane: the tolerances were set on it
from bimodal.layouts import BudgetRow
from bimodal.planner import plan, run_grid, solve_problem
from bimodal.problem import build_problem
from bimodal.scenario import builtin_scenarios, load_scenario
from bimodal.solvers import backend, network_flow_settings, solve_qp
from bimodal.strategies import STRATEGIES, SolveContext, least_societal_latency, strategy_names
from bimodal.strategies.network import CERTIFICATE_TOL, EDGE_BOUNDED, NetworkSolver, certificate, handles, solve_network
from bimodal.strategies.network import POLISH_HOPELESS, _face_of_interior, _ground, _interior_point
from bimodal.strategies.network import _IPState, _Link, _edge_capped, _max_step, _network_of, _polish

from conftest import small_scenario, unit_model

OBJ_RTOL = 1e-7


def _clarabel(prob):
    return solve_qp(prob.qp, "clarabel", settings=network_flow_settings("clarabel"))


def _assert_same(prob, sol, ref, x_atol=None):
    assert sol.solver == "network"
    assert sol.status == "optimal", sol.backend_status
    assert ref.found
    assert abs(sol.objective - ref.objective) <= OBJ_RTOL * max(1.0, abs(ref.objective))
    ne = prob.layout.edges.size
    scale = max(1.0, float(np.abs(ref.z[:ne]).max(initial=0.0)))
    tol = (1e-5 if x_atol is None else x_atol) * scale
    assert np.abs(sol.z[:ne] - ref.z[:ne]).max(initial=0.0) <= tol
    # the certificate, recomputed here from z and the duals alone
    cert = certificate(prob.qp, sol.z, sol.dual_eq, sol.dual_ineq)
    assert cert.ok, cert.relative


# ---------------------------------------------------------------------------- registration
def test_registered_before_edge_subset_and_applies_only_when_asked():
    names = strategy_names()
    assert names.index("network") == names.index("edge-subset") - 1
    s = STRATEGIES[names.index("network")]
    assert isinstance(s, NetworkSolver)
    prob = build_problem(load_scenario("example"), default_latency_model().with_latency("paper").with_fit_domain("extrapolate"), gamma=0.5, formulation="link")
    assert s.applies(prob, SolveContext(solver="network"))
    assert not s.applies(prob, SolveContext())
    assert handles(prob)
    assert not handles(prob.with_gamma(0.0))


def test_network_is_a_solver_name_that_stands_for_clarabel_for_qp_backends():
    assert backend("network").name == "clarabel"
    assert network_flow_settings("network") == network_flow_settings("clarabel")


# ---------------------------------------------------------------------------- built-in scenarios
PAPER_CASES = [n for n in builtin_scenarios() if load_scenario(n).is_paper_case]
OPERATIONS_CASES = [n for n in builtin_scenarios() if not load_scenario(n).is_paper_case]


@pytest.mark.parametrize("name", PAPER_CASES)
@pytest.mark.parametrize("gamma", [0.5, 1.0])
@pytest.mark.parametrize("drones", [True, False])
def test_equals_clarabel_on_every_builtin_scenario(name, gamma, drones):
    sc = load_scenario(name)
    if drones and sc.drones_unavailable:
        pytest.skip(sc.drones_unavailable)
    prob = build_problem(sc, default_latency_model().with_latency("paper").with_fit_domain("extrapolate"), gamma=gamma, drones=drones, formulation="link")
    sol = solve_network(prob)
    _assert_same(prob, sol, _clarabel(prob))


@pytest.mark.parametrize("name", OPERATIONS_CASES)
def test_several_hubs_in_the_link_form_solved_and_the_path_form_falls_back_to_clarabel(name):
    sc = load_scenario(name)
    m = default_latency_model().with_latency("paper").with_fit_domain("extrapolate")
    drones = not sc.drones_unavailable
    a = plan(sc, m, gamma=0.5, drones=drones, formulation="link", solver="network")
    b = plan(sc, m, gamma=0.5, drones=drones, formulation="link")
    assert a.strategy == "network"  # (tests/strategies/test_network_hubs.py: the several-hub solver)
    assert a.solver_runs[0].solver == "network"
    assert a.qp_objective_h == pytest.approx(b.qp_objective_h, rel=OBJ_RTOL)
    if sc.network.n_edges > 1000:
        return  # (the path form from every hub: Sioux Falls is enough)
    a = plan(sc, m, gamma=0.5, drones=drones, formulation="path", solver="network")
    b = plan(sc, m, gamma=0.5, drones=drones, formulation="path")
    assert a.strategy.startswith("network (not for HubPathLayout: clarabel) > ")
    assert a.solver_runs[0].solver == "clarabel"
    assert a.qp_objective_h == pytest.approx(b.qp_objective_h, rel=1e-9)


def test_plan_with_the_network_solver_in_every_formulation():
    sc = load_scenario("sioux-falls")
    m = default_latency_model().with_latency("paper").with_fit_domain("extrapolate")
    for form in ("link", "path"):
        for g in (0.0, 0.5, 1.0):
            a = plan(sc, m, gamma=g, formulation=form, solver="network")
            b = plan(sc, m, gamma=g, formulation=form)
            assert a.qp_objective_h == pytest.approx(b.qp_objective_h, rel=OBJ_RTOL)
            assert np.allclose(a.x_veh_h, b.x_veh_h, rtol=1e-5, atol=1e-5 * max(1.0, b.x_veh_h.max()))
            if g > 0:
                assert a.strategy.endswith("network")
                assert a.solver_runs[0].solver == "network"
            else:
                assert "exact-societal" in a.strategy  # gamma = 0: the exact shortest-path strategy


def test_sweep_with_the_network_solver_equals_clarabel():
    sc = load_scenario("sioux-falls")
    m = default_latency_model().with_latency("paper").with_fit_domain("extrapolate")
    gs = (0.0, 0.25, 0.5, 0.75, 1.0)
    a = run_grid(sc, m, gammas=gs, solver="network", formulation="link")
    b = run_grid(sc, m, gammas=gs, formulation="link")
    for pa, pb in zip(a, b):
        assert pa.qp_objective_h == pytest.approx(pb.qp_objective_h, rel=OBJ_RTOL)
        if pa.gamma > 0:
            assert pa.strategy == "network"


def test_the_cli_accepts_the_network_solver():
    from typer.testing import CliRunner

    from bimodal.cli import app

    res = CliRunner().invoke(app, ["solve", "sioux-falls", "--solver", "network", "--gamma", "0.5", "--json"])
    assert res.exit_code == 0, res.output
    assert '"network"' in res.output


# ---------------------------------------------------------------------------- random networks
def _random_instance(rng: np.random.Generator):
    """A random small network: zones, a node reachable only by drone, parallel edges, budgets."""
    n = int(rng.integers(3, 16))
    k = int(rng.integers(n, 4 * n))
    tail = rng.integers(0, n, size=k)
    head = rng.integers(0, n, size=k)
    keep = tail != head
    tail, head = tail[keep], head[keep]
    # a spanning arborescence from the hub over most nodes keeps most destinations reachable
    order = rng.permutation(np.arange(1, n))
    drone_only = int(order[-1]) if rng.random() < 0.5 and n > 3 else -1
    prev = [0]
    tree = []
    for v in order:
        if v == drone_only:
            continue
        tree.append((int(rng.choice(prev)), int(v)))
        prev.append(int(v))
    edges = tree + [(int(a), int(b)) for a, b in zip(tail, head) if b != drone_only]
    if rng.random() < 0.3 and edges:
        edges.append(edges[int(rng.integers(len(edges)))])  # a parallel edge
    ne = len(edges)
    demand = np.where(rng.random(n) < 0.7, rng.uniform(1.0, 40.0, n), 0.0)
    demand[0] = 0.0
    demand[int(rng.integers(1, n))] += 10.0  # some demand
    through = rng.random(n) > 0.15  # zones: destinations trucks never pass through
    through[0] = True
    f0 = np.where(rng.random(ne) < 0.1, 0.0, rng.uniform(0.0, 50.0, ne))
    m = float(rng.choice([1.0, 2.0, 5.0]))
    # prices: trucks cheaper per parcel (the budget forces a minimum truck share) or dearer
    truck = float(rng.uniform(0.2, 3.0)) * m
    drone = float(rng.uniform(0.2, 3.0))
    total = float(demand.sum())
    lo, hi = total * min(truck / m, drone), total * max(truck / m, drone)
    budget = float(lo + rng.uniform(-0.05, 1.2) * (hi - lo))
    sc = small_scenario(edges, n_nodes=n, demand=list(demand), f0=list(f0),
                        length_km=list(rng.uniform(0.2, 2.0, ne)), drone_km=list(rng.uniform(0.5, 6.0, n)),
                        through=list(through), m=m, truck_usd_h=truck, drone_usd_h=drone, budget_usd_h=budget)
    w = (float(rng.choice([0.0, rng.uniform(0.1, 2.0)])), float(rng.uniform(0.0, 1.0)), float(rng.uniform(0.01, 1.0)))
    return sc, unit_model(w)


def _random_problems(rng, n: int, *, gamma: float | None = None, drones: bool | None = None):
    """The link problems of ``n`` random instances (:func:`_random_instance`), infeasible ones
    skipped: gamma drawn from 0.5, 1 and U(0.05, 1), drones with probability 0.75, unless given."""
    for _ in range(n):
        sc, model = _random_instance(rng)
        g = float(rng.choice([0.5, 1.0, rng.uniform(0.05, 1.0)])) if gamma is None else gamma
        d = bool(rng.random() < 0.75) if drones is None else drones
        try:
            prob = build_problem(sc, model, gamma=g, drones=d, formulation="link")
        except InfeasibleError:
            continue
        yield prob


@pytest.mark.parametrize("warm_start", [None, False], ids=["default", "interior-point"])
def test_equals_clarabel_on_hundreds_of_random_networks(warm_start):
    # (by default a cold solve starts from the bush warm start; False: the interior point from
    # its start, which the warm start leaves to the cases it does not certify)
    rng = np.random.default_rng(20261215)
    solved = binding = drone_only = no_drones = zones = 0
    kinds = set()
    for prob in _random_problems(rng, 400):
        sc, drones = prob.scenario, prob.drones
        ref = _clarabel(prob)
        if not ref.found:
            continue
        sol = solve_network(prob, warm_start=warm_start)
        _assert_same(prob, sol, ref, x_atol=1e-4)
        assert warm_start is None or "warm start" not in sol.backend_status
        solved += 1
        kinds.add(prob.layout.budget)
        if sol.dual_ineq is not None and sol.dual_ineq[0] > 1e-9:
            binding += 1
        no_drones += not drones
        zones += bool((~sc.network.through).any())
        d = sc.demand_parcels_h > 0
        drone_only += bool(drones and np.any(d & ~prob.reachable & (np.arange(d.size) != sc.hub)))
    assert solved >= 250
    assert binding >= 20 and no_drones >= 25 and zones >= 100 and drone_only >= 20
    assert {BudgetRow.NONE, BudgetRow.MIN_TRUCKS, BudgetRow.MAX_TRUCKS} <= kinds


def test_binding_budget_dual_equals_clarabel():
    rng = np.random.default_rng(7)
    seen = 0
    for prob in _random_problems(rng, 200, gamma=0.5, drones=True):
        if prob.layout.budget is BudgetRow.NONE:
            continue
        ref = _clarabel(prob)
        sol = solve_network(prob)
        if ref.dual_ineq is None or ref.dual_ineq[0] < 1e-6 * (1 + np.abs(prob.qp.q).max()):
            continue
        assert sol.dual_ineq[0] == pytest.approx(ref.dual_ineq[0], rel=1e-4)
        seen += 1
    assert seen >= 10


# ---------------------------------------------------------------------------- degenerate cases
def test_zero_cost_edges():
    # w0 = 0 and f0 = 0: q_e = 0 on every edge; two parallel routes of zero free-flow cost
    sc = small_scenario([(0, 1), (0, 2), (2, 1), (1, 3), (2, 3)], n_nodes=4, demand=[0, 10, 0, 5],
                        f0=[0, 0, 0, 0, 0], m=1, drone_km=[0, 3, 2, 1], budget_usd_h=1e9, beta=1.0)
    for drones in (True, False):
        prob = build_problem(sc, unit_model((0.0, 1.0, 0.0)), gamma=0.7, drones=drones, formulation="link")
        assert np.all(prob.qp.q[:prob.layout.edges.size] == 0.0)
        _assert_same(prob, solve_network(prob), _clarabel(prob))


def test_a_node_reachable_only_by_drone():
    sc = small_scenario([(0, 1), (1, 2)], n_nodes=4, demand=[0, 10, 10, 10], m=1, drone_km=[0, 3, 2, 1],
                        truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=11.0)
    prob = build_problem(sc, unit_model((1.0, 0.5, 0.5)), gamma=0.5, formulation="link")
    assert not prob.reachable[3]
    sol = solve_network(prob)
    _assert_same(prob, sol, _clarabel(prob))
    p = solve_problem(prob, solver="network")
    assert p.y_trucks_h[3] == 0.0 and p.strategy == "network"


def test_no_demand_reachable_by_truck():
    sc = small_scenario([(0, 1)], n_nodes=3, demand=[0, 0, 10], m=1, drone_km=[0, 3, 2])
    prob = build_problem(sc, unit_model((1.0, 0.5, 0.5)), gamma=0.5, formulation="link")
    _assert_same(prob, solve_network(prob), _clarabel(prob))


# ---------------------------------------------------------------------------- the certificate
def _solved_sioux(drones=True):
    prob = build_problem(load_scenario("sioux-falls"), default_latency_model().with_latency("paper").with_fit_domain("extrapolate"), gamma=0.5, drones=drones,
                         formulation="link")
    return prob, solve_network(prob)


def test_the_certificate_passes_on_clarabels_solution_too():
    prob, _ = _solved_sioux()
    ref = _clarabel(prob)
    # (an interior-point solution: its flows are 1e-11 off the bounds, its duals less exact)
    assert certificate(prob.qp, ref.z, ref.dual_eq, ref.dual_ineq, tol=1e-5).ok


@pytest.mark.parametrize("drones", [True, False])
def test_the_certificate_fails_on_a_perturbed_solution(drones):
    prob, sol = _solved_sioux(drones)
    qp = prob.qp
    assert certificate(qp, sol.z, sol.dual_eq, sol.dual_ineq).ok
    ne = prob.layout.edges.size
    used = np.flatnonzero(sol.z[:ne] > 1e-3 * sol.z[:ne].max())
    # (a) more flow on one edge: conservation broken
    z = sol.z.copy()
    z[used[0]] *= 1.001
    assert not certificate(qp, z, sol.dual_eq, sol.dual_ineq).ok
    # (b) a node price moved: stationarity broken on its edges
    d = sol.dual_eq.copy()
    d[len(d) // 2] += 1e-3 * (1 + np.abs(d).max())
    assert not certificate(qp, sol.z, d, sol.dual_ineq).ok
    # (c) a feasible but suboptimal flow (all trucks on the free-flow tree): fails with any duals
    z0 = least_societal_latency(prob.with_gamma(0.0)).z
    assert qp.primal_residual(z0) < 1e-9
    assert not certificate(qp, z0, sol.dual_eq, sol.dual_ineq).ok
    # (d) a negative budget multiplier is no certificate
    if sol.dual_ineq is not None:
        assert not certificate(qp, sol.z, sol.dual_eq, -np.abs(sol.dual_ineq) - 1.0).ok


def test_reported_residuals_are_the_certificate():
    prob, sol = _solved_sioux()
    cert = certificate(prob.qp, sol.z, sol.dual_eq, sol.dual_ineq)
    assert sol.primal_residual == pytest.approx(cert.primal_residual)
    assert sol.dual_residual == pytest.approx(cert.dual_residual)
    assert sol.duality_gap == pytest.approx(cert.duality_gap)
    assert max(cert.relative) <= CERTIFICATE_TOL
    assert sol.objective == pytest.approx(prob.qp.objective(sol.z))
    assert "certificate passed" in sol.backend_status


# ---------------------------------------------------------------------------- warm start (sweeps)
def _hint_of(prob, sol):
    x = np.zeros(prob.scenario.network.n_edges)
    x[prob.layout.edges] = sol.z[:prob.layout.edges.size] * prob.layout.x_unit_veh_h
    return x


def test_polish_from_a_neighbours_face_equals_clarabel_on_random_networks():
    rng = np.random.default_rng(314)
    solved = warm = 0
    for _ in range(150):
        sc, model = _random_instance(rng)
        g1 = float(rng.uniform(0.1, 0.9))
        g2 = float(np.clip(g1 + rng.choice([-1, 1]) * rng.uniform(0.02, 0.2), 0.05, 1.0))
        try:
            p1 = build_problem(sc, model, gamma=g1, drones=True, formulation="link")
        except InfeasibleError:
            continue
        p2 = p1.with_gamma(g2)
        if not handles(p1):
            continue
        ref = _clarabel(p2)
        if not ref.found:
            continue
        s1 = solve_network(p1)
        sol = solve_network(p2, edge_hint=_hint_of(p1, s1))
        _assert_same(p2, sol, ref, x_atol=1e-4)
        solved += 1
        warm += "interior point" not in sol.backend_status
    assert solved >= 80
    assert warm >= 0.5 * solved  # most neighbours' faces are certified without the interior point


def test_a_polish_far_from_the_face_is_given_up_after_one_step():
    # the face of no edge at all: its first step's primal residual is far above
    # POLISH_HOPELESS, and the interior point's next iterate is the cheaper try
    prob = build_problem(load_scenario("anaheim"), default_latency_model().with_latency("paper").with_fit_domain("extrapolate"), gamma=0.5,
                         formulation="link")
    L = _Link(_network_of(prob))
    act = np.zeros(L.ne, dtype=bool)
    state = np.ones(L.ny, dtype=np.int8)
    cert, *_, steps = _polish(L, prob.qp, act, state, False, 0.0, CERTIFICATE_TOL)
    assert not cert.ok and cert.relative[0] > POLISH_HOPELESS
    assert steps == 1


def test_undetermined_nodes_get_the_cheapest_price_by_road():
    # _ground against a plain reference: parallel roads reduced to the cheapest by a loop,
    # then Dijkstra from every determined node at its price (random networks, 30 % with a
    # parallel edge, random determined sets)
    import scipy.sparse as sp

    rng = np.random.default_rng(11)
    checked = parallel = 0
    for prob in _random_problems(rng, 120, gamma=0.5, drones=True):
        if not handles(prob):
            continue
        L = _Link(_network_of(prob))
        N, nr = L.N, L.nr
        if nr < 2:
            continue
        det = rng.random(nr) < 0.4
        pi = rng.uniform(-5.0, 5.0, nr)
        got = _ground(L, pi, det)
        cheapest = {}
        for t, h, q in zip(L.tr, N.hr, N.qe):
            if not det[h]:
                cheapest[(t, h)] = min(cheapest.get((t, h), np.inf), max(q, 0.0) / N.unit)
        parallel += len(cheapest) < int((~det[N.hr]).sum())
        pe = np.append(pi, 0.0)
        src = nr + 1
        known = np.flatnonzero(np.append(det, True))
        r = [t for t, _ in cheapest] + [src] * known.size
        c = [h for _, h in cheapest] + list(known)
        v = list(cheapest.values()) + list(pe[known] - pe[known].min())
        H = sp.coo_matrix((np.array(v, float), (r, c)), shape=(nr + 2, nr + 2)).tocsr()
        d = sp.csgraph.dijkstra(H, directed=True, indices=src)[:nr] + pe[known].min()
        reach = ~det & np.isfinite(d)
        assert np.allclose(got[reach], d[reach], rtol=0, atol=1e-12)
        assert np.array_equal(got[det], pi[det])
        assert np.all(got[~det & ~np.isfinite(d)] > np.abs(pe).max())
        checked += 1
    assert checked >= 60 and parallel >= 5


def test_the_interior_points_face_counts_an_edge_by_flow_against_multiplier_times_face_ratio():
    # flows (in the layout's unit) and bound multipliers (the objective's) have different
    # scales: an edge with flow 1e-3 and multiplier 1 counts as used, one with 1e-9 as not
    prob = build_problem(load_scenario("sioux-falls"), default_latency_model(), gamma=0.5, drones=True,
                         formulation="link")
    L = _Link(_network_of(prob))
    x, zl = np.full(L.n, 1e-3), np.ones(L.n)
    x[0], zl[0] = 1e-3, 1.0       # ratio 1e-3: on the face
    x[1], zl[1] = 1e-9, 1.0       # ratio 1e-9: at its bound
    st = _IPState(x, np.zeros(L.m), zl, np.zeros(L.n))
    act, *_ = _face_of_interior(L, st)
    assert act[0] and not act[1]


def test_the_step_to_the_boundary_is_the_largest_that_keeps_every_value_nonnegative():
    # _max_step (one division and one reduction) against the masked ratio test, with values
    # at zero, directions that do not move them, and no entry at all
    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(0, 40))
        v = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0.0, 3.0, n))
        dv = np.where(rng.random(n) < 0.2, 0.0, rng.normal(0.0, 2.0, n))
        with np.errstate(divide="ignore", invalid="ignore"):
            ref = min(1.0, float(np.min(np.where(dv < 0, -v / dv, np.inf), initial=np.inf)))
        a = _max_step(v, dv)
        assert a == pytest.approx(ref, rel=1e-14, abs=0.0)
        assert np.all(v + a * dv >= -1e-12 * (1.0 + np.abs(v)))


@pytest.mark.parametrize("name", ["anaheim", "berlin-friedrichshain", "sioux-falls"])
def test_the_interior_point_starts_from_the_reduced_costs(name):
    # bound multipliers from the start's reduced costs instead of one: fewer iterations
    # to the same optimum (run here to 1e-14, without the polish)
    prob = build_problem(load_scenario(name), default_latency_model().with_fit_domain("extrapolate"), gamma=0.5, drones=True, formulation="link")
    L = _Link(_network_of(prob))
    (st1, it1, _), (st0, it0, _) = (_interior_point(L, lambda st: None, CERTIFICATE_TOL, reduced_cost_start=r)
                                    for r in (True, False))
    assert it1 < it0
    assert prob.qp.objective(st1.x[:prob.qp.n]) == pytest.approx(prob.qp.objective(st0.x[:prob.qp.n]), rel=1e-9)


def test_a_useless_hint_still_gives_the_certified_optimum():
    prob = build_problem(load_scenario("sioux-falls"), default_latency_model().with_latency("paper").with_fit_domain("extrapolate"), gamma=0.5, formulation="link")
    ref = _clarabel(prob)
    n = prob.scenario.network.n_edges
    for hint in (np.zeros(n), np.random.default_rng(1).uniform(0.0, 1e4, n)):
        sol = solve_network(prob, edge_hint=hint)
        _assert_same(prob, sol, ref)
        assert "interior point" in sol.backend_status


def test_a_sweep_polishes_from_the_neighbours_face():
    sc = load_scenario("sioux-falls")
    gs = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
    a = run_grid(sc, default_latency_model().with_latency("paper").with_fit_domain("extrapolate"), gammas=gs, solver="network", formulation="link", drones=(True,))
    b = run_grid(sc, default_latency_model().with_latency("paper").with_fit_domain("extrapolate"), gammas=gs, formulation="link", drones=(True,))
    for pa, pb in zip(a, b):
        assert pa.qp_objective_h == pytest.approx(pb.qp_objective_h, rel=OBJ_RTOL)
    # (the sweep may run in chunks, each starting cold)
    statuses = [p.solver_runs[0].backend_status for p in a if p.gamma > 0]
    assert any("neighbour's face" in s and "interior point" not in s for s in statuses), statuses


# ---------------------------------------------------------------------------- a link QP given as a QP
def test_the_network_read_from_a_link_qp_is_the_problems_and_solves_the_same():
    # solve_link_qp reads the network from the QP's rows (for the gamma = 0 tie-break's
    # face, which has no problem of its own): on whole link problems it must read what the
    # layout says, and give solve_network's optimum
    from bimodal.strategies.network import _network_of_qp, solve_link_qp

    rng = np.random.default_rng(99)
    seen = budgets = 0
    for _ in range(80):
        sc, model = _random_instance(rng)
        drones = bool(rng.random() < 0.75)
        try:
            prob = build_problem(sc, model, gamma=float(rng.uniform(0.1, 1.0)), drones=drones, formulation="link")
        except InfeasibleError:
            continue
        if not handles(prob) or _edge_capped(prob):
            continue
        qp, lay = prob.qp, prob.layout
        a, b = _network_of(prob), _network_of_qp(qp, lay.edges.size, lay.x_unit_veh_h, qp.n_eq)
        assert b is not None and not b.pinned
        for f in ("ne", "nr", "unit", "b_ineq"):
            assert getattr(a, f) == getattr(b, f), f
        for f in ("tr", "hr", "p", "qe", "yrow", "qy", "cap", "b"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
        assert (a.a is None) == (b.a is None)
        if a.a is not None:
            np.testing.assert_array_equal(a.a, b.a)
            budgets += 1
        sol = solve_link_qp(qp, lay.edges.size, lay.x_unit_veh_h, qp.n_eq, what="test")
        _assert_same(prob, sol, solve_network(prob))
        assert sol.backend_status.split("; ")[1] == "test"
        seen += 1
    assert seen >= 40 and budgets >= 10


def test_a_pinned_budget_row_is_an_equality_with_a_multiplier_of_either_sign():
    # the star: sum y = S pinned as an equality row, with S above and below what the
    # unconstrained split wants; Clarabel solves the same QP, the multiplier takes either sign
    import scipy.sparse as sp

    from bimodal.solvers import QP
    from bimodal.strategies.network import solve_link_qp

    sc = small_scenario([(0, 1), (0, 2)], n_nodes=3, demand=[0, 10, 10], f0=[1, 1], m=1, truck_usd_h=0.2,
                        drone_usd_h=0.5, budget_usd_h=8.5, drone_km=[0, 5.5, 3.5])
    prob = build_problem(sc, unit_model((1.0, 0.5, 0.5)), gamma=1.0, formulation="link")
    qp, lay = prob.qp, prob.layout
    ne = lay.edges.size
    row = sp.csr_matrix(np.r_[np.zeros(ne), np.ones(lay.destinations.size)][None, :])
    signs = set()
    for S in (1.0, 5.0, 19.0):
        pinned = QP(P=qp.P, q=qp.q, constant=qp.constant, A_eq=sp.vstack([qp.A_eq, row], format="csr"),
                    b_eq=np.r_[qp.b_eq, S], lb=qp.lb, ub=qp.ub)
        sol = solve_link_qp(pinned, ne, lay.x_unit_veh_h, qp.n_eq)
        ref = solve_qp(pinned, "clarabel")
        assert sol.status == "optimal", sol.backend_status
        assert sol.dual_ineq is None and sol.dual_eq.size == qp.n_eq + 1
        assert sol.objective == pytest.approx(ref.objective, rel=1e-7)
        assert sol.z[ne:].sum() == pytest.approx(S, rel=1e-12)
        assert certificate(pinned, sol.z, sol.dual_eq, None).ok
        signs.add(np.sign(sol.dual_eq[-1]))
    assert signs == {-1.0, 1.0}


def test_a_qp_not_of_the_link_form_is_not_read():
    from bimodal.strategies.network import _network_of_qp, solve_link_qp

    prob = build_problem(load_scenario("sioux-falls"), default_latency_model().with_latency("paper").with_fit_domain("extrapolate"),
                         gamma=0.5, formulation="link")
    qp, lay = prob.qp, prob.layout
    ne, unit = lay.edges.size, lay.x_unit_veh_h
    assert _network_of_qp(qp, ne, unit, qp.n_eq) is not None
    P = qp.P.tolil()
    P[0, 1] = P[1, 0] = 1e-3  # not separable
    A = qp.A_eq.tolil()
    A[0, 0] = 2.0 * unit      # an edge with two heads
    for bad in (dataclasses.replace(qp, P=P.tocsc()), dataclasses.replace(qp, A_eq=A.tocsr())):
        assert solve_link_qp(bad, ne, unit, qp.n_eq) is None
    assert _network_of_qp(qp, ne, unit * 2.0, qp.n_eq) is None  # the wrong unit
    assert _network_of_qp(qp, ne, unit, qp.n_eq - 1) is None  # a conservation row taken for a budget


# ---------------------------------------------------------------------------- solver="auto"
def test_auto_uses_the_network_solver_only_on_large_link_problems(monkeypatch):
    import bimodal.strategies.network as network

    sc = load_scenario("sioux-falls")
    m = default_latency_model().with_latency("paper").with_fit_domain("extrapolate")
    ref = plan(sc, m, gamma=0.5, formulation="link")
    small = plan(sc, m, gamma=0.5, formulation="link", solver="auto")
    assert "network" not in small.strategy and small.solver_runs[0].solver == "clarabel"
    assert small.qp_objective_h == pytest.approx(ref.qp_objective_h, rel=1e-12)
    prob = build_problem(sc, m, gamma=0.5, formulation="link")
    assert prob.layout.edges.size < network.AUTO_MIN_EDGES
    monkeypatch.setattr(network, "AUTO_MIN_EDGES", prob.layout.edges.size)
    large = plan(sc, m, gamma=0.5, formulation="link", solver="auto")
    assert large.strategy == "network" and large.solver_runs[0].solver == "network"
    assert large.qp_objective_h == pytest.approx(ref.qp_objective_h, rel=OBJ_RTOL)
    # gamma = 0 stays exact-societal, other layouts Clarabel without a detour
    assert "exact-societal" in plan(sc, m, gamma=0.0, formulation="link", solver="auto").strategy
    assert backend("auto").name == "clarabel"


def test_auto_on_an_operations_layout_follows_the_edge_threshold(monkeypatch):
    import bimodal.strategies.network as network

    if not OPERATIONS_CASES:
        pytest.skip("no built-in scenario with real operations")
    sc = min((load_scenario(n) for n in OPERATIONS_CASES), key=lambda s: s.network.n_edges)
    m = default_latency_model().with_latency("paper").with_fit_domain("extrapolate")
    drones = not sc.drones_unavailable
    b = plan(sc, m, gamma=0.5, drones=drones, formulation="link")
    a = plan(sc, m, gamma=0.5, drones=drones, formulation="link", solver="auto")
    assert sc.network.n_edges < network.AUTO_MIN_EDGES and "network" not in a.strategy
    monkeypatch.setattr(network, "AUTO_MIN_EDGES", 0)
    a = plan(sc, m, gamma=0.5, drones=drones, formulation="link", solver="auto")
    assert a.strategy == "network"
    assert a.qp_objective_h == pytest.approx(b.qp_objective_h, rel=OBJ_RTOL)


def test_the_cli_accepts_auto():
    from typer.testing import CliRunner

    from bimodal.cli import app

    res = CliRunner().invoke(app, ["solve", "sioux-falls", "--solver", "auto", "--gamma", "0.5", "--json"])
    assert res.exit_code == 0, res.output


# ---------------------------------------------------------------------------- edge upper bounds
# (the fit domain's truck bounds: ub on an edge's z where its flow is one variable; the one-hub
# operator's face polish then has edges saturated at their bound, see EDGE_BOUNDED)


def _at_ub(prob, z, rtol=1e-6):
    """The edges whose flow z sits at its finite upper bound."""
    ne = prob.layout.edges.size
    ub = prob.qp.ub_full[:ne]
    return np.flatnonzero(np.isfinite(ub) & (ub - z[:ne] <= rtol * (1.0 + np.abs(np.where(np.isfinite(ub), ub, 0)))))


@pytest.mark.parametrize("name", PAPER_CASES)
@pytest.mark.parametrize("gamma", [0.5, 1.0])
@pytest.mark.parametrize("drones", [True, False])
def test_equals_clarabel_with_the_default_models_fit_domain_bounds(name, gamma, drones):
    sc = load_scenario(name)
    if drones and sc.drones_unavailable:
        pytest.skip(sc.drones_unavailable)
    prob = build_problem(sc, default_latency_model(), gamma=gamma, drones=drones, formulation="link")
    if prob.truck_bounds is None or prob.truck_bounds.n_rows:
        pytest.skip("no edge bound can bind here")
    assert handles(prob)  # (declined to Clarabel before)
    ref = _clarabel(prob)
    sol = solve_network(prob)
    if not ref.found:  # no plan within the domain (fit domain auto then extrapolates)
        assert sol.status != "optimal"
        pytest.skip("infeasible within the fit domain")
    _assert_same(prob, sol, ref, x_atol=1e-4)
    assert "edge bounds" in sol.backend_status
    if _at_ub(prob, ref.z).size:
        assert _at_ub(prob, sol.z, 1e-9).size  # the network solver puts an edge exactly on its bound
        assert np.max(sol.dual_bounds[_at_ub(prob, sol.z, 1e-9)]) > 0.0


def test_the_default_models_bounds_bind_on_some_builtin_scenarios():
    """The test above meets binding bounds (so that it can fail where the face polish would)."""
    for name, drones in (("sioux-falls", False), ("chicago-sketch", True), ("berlin-friedrichshain", True),
                         ("chicago-regional", True)):
        prob = build_problem(load_scenario(name), default_latency_model(), gamma=0.5, drones=drones,
                             formulation="link")
        assert prob.truck_bounds is not None and prob.truck_bounds.n_rows == 0
        assert _at_ub(prob, _clarabel(prob).z).size, name


def _with_random_edge_bounds(prob, ref, rng):
    """``prob`` with random upper bounds on the edges' z around its unbounded optimum ``ref``: some
    below the optimum's flow (binding), some above (not), one used edge's bound exactly its flow."""
    ne = prob.layout.edges.size
    z = ref.z[:ne]
    ub = np.array(prob.qp.ub_full, dtype=float)
    kind = rng.integers(0, 4, ne)
    scale = max(float(z.max(initial=0.0)), 1e-3)
    ub[:ne] = np.where(kind == 0, np.inf,
                       np.where(kind == 1, np.maximum(z * rng.uniform(0.3, 0.95, ne), 0.05 * scale),
                                np.where(kind == 2, z * rng.uniform(1.2, 3.0, ne) + 0.1 * scale,
                                         rng.uniform(0.05, 2.0, ne) * scale)))
    used = np.flatnonzero(z > 1e-3 * scale)
    if used.size:
        e = int(rng.choice(used))
        ub[e] = z[e]  # exactly the unbounded flow: carried at exactly its bound, multiplier 0
    return dataclasses.replace(prob, qp=prob.qp.with_upper_bounds(ub))


def test_equals_clarabel_on_hundreds_of_random_networks_with_edge_bounds():
    rng = np.random.default_rng(20261216)
    solved = binding = exact = uncertified = 0
    for free in _random_problems(rng, 300):
        ref0 = _clarabel(free)
        if not ref0.found or free.layout.edges.size == 0:
            continue
        prob = _with_random_edge_bounds(free, ref0, rng)
        assert handles(prob)
        ref = _clarabel(prob)
        sol = solve_network(prob)
        if not ref.found:
            assert sol.status != "optimal"
            continue
        solved += 1
        if sol.status != "optimal":
            # (the solver says so, and the strategy hands the problem to Clarabel: one case of
            # 212, gamma 0.09, an arrival of 2e-7 trucks/h that the face polish fixes at 0)
            uncertified += 1
            continue
        _assert_same(prob, sol, ref, x_atol=1e-3)
        at = _at_ub(prob, sol.z, 1e-9)
        binding += bool(at.size and np.max(sol.dual_bounds[at]) > 1e-9)
        exact += bool(at.size and np.min(sol.dual_bounds[at]) <= 1e-9)  # at its bound, not binding
    assert solved >= 200 and uncertified <= 0.01 * solved, (solved, uncertified)
    assert binding >= 100 and exact >= 20, (binding, exact)


def test_the_certificate_fails_above_an_edge_bound():
    prob = build_problem(load_scenario("sioux-falls"), default_latency_model(), gamma=0.5, drones=False,
                         formulation="link")
    sol = solve_network(prob)
    qp = prob.qp
    assert sol.status == "optimal" and certificate(qp, sol.z, sol.dual_eq, sol.dual_ineq).ok
    at = _at_ub(prob, sol.z, 1e-9)
    e = int(at[np.argmax(sol.dual_bounds[at])])
    assert sol.dual_bounds[e] > 0.0
    # (a) more flow on an edge at its bound: above the bound (and conservation broken)
    z = sol.z.copy()
    z[e] *= 1.001
    assert not certificate(qp, z, sol.dual_eq, sol.dual_ineq).ok
    # (b) the same flows with that bound a little lower: only the bound is broken
    ub = np.array(qp.ub_full, dtype=float)
    ub[e] *= 0.999
    assert certificate(qp.with_upper_bounds(np.array(qp.ub_full)), sol.z, sol.dual_eq, sol.dual_ineq).ok
    assert not certificate(qp.with_upper_bounds(ub), sol.z, sol.dual_eq, sol.dual_ineq).ok
    # (c) the bound removed: the flow is below its free optimum, its multiplier has nothing to sit on
    ub[e] = np.inf
    assert not certificate(qp.with_upper_bounds(ub), sol.z, sol.dual_eq, sol.dual_ineq).ok


def test_the_default_plan_on_chicago_regional_uses_the_network_solver_and_reports_its_bounds():
    sc = load_scenario("chicago-regional")
    p = plan(sc, default_latency_model(), gamma=0.5)
    assert p.strategy.startswith("fit-domain (bounded: ")
    assert p.strategy.endswith(f"> {EDGE_BOUNDED}")
    ref = plan(sc, default_latency_model(), gamma=0.5, solver="clarabel")
    assert "network" not in ref.strategy
    ours = {(v.node, v.to_node): v for v in p.limits if v.kind == "fit-domain"}
    theirs = {(v.node, v.to_node): v for v in ref.limits if v.kind == "fit-domain"}
    assert ours and ours.keys() == theirs.keys()
    differ = []
    for k, v in ours.items():
        assert v.binding and v.used == pytest.approx(v.limit, rel=1e-9)
        if v.value_min_per_unit != pytest.approx(theirs[k].value_min_per_unit, rel=1e-4):
            differ.append(k)
    # every value Clarabel's but those of two bounds (1960->1961 and 2074->2073) on one route
    # whose prices between them the optimum leaves free within an interval: only their sum is
    # determined (equal to 1e-9), and Clarabel takes the interval's centre, the polish an end
    assert len(differ) <= 2, differ
    assert sum(ours[k].value_min_per_unit for k in differ) == pytest.approx(
        sum(theirs[k].value_min_per_unit for k in differ), rel=1e-4)


def test_the_exact_face_of_a_bounded_optimum_is_certified_in_one_polish_step(monkeypatch):
    """Chicago regional's default bounded plan: its face has saturated edges that feed chains of
    active edges no active edge ties to the hub ("floating" components, their prices fixed only up
    to a constant); from the face of the optimum (the several-hub operator's) the one-hub polish
    certifies at once, and without the floating components' anchors it does not."""
    from bimodal.strategies import network as nw

    prob = build_problem(load_scenario("chicago-regional"), default_latency_model(), gamma=0.5, drones=True,
                         formulation="link")
    ref = nw._solve_hubs(prob, CERTIFICATE_TOL, False)
    assert ref.status == "optimal"
    L = _Link(_network_of(prob))
    N = L.N
    act, state, binding, sat = nw._face_of_flows(L, ref.z[:N.ne])
    assert sat.sum() >= 10 and binding
    w = float(ref.dual_ineq[0])
    cert, *_, steps = _polish(L, prob.qp, act, state, binding, w, CERTIFICATE_TOL, give_up=False, sat=sat)
    assert cert.ok and steps == 1
    z = _polish(L, prob.qp, act, state, binding, w, CERTIFICATE_TOL, give_up=False, sat=sat)[3]
    np.testing.assert_allclose(z, ref.z[:N.ne], atol=1e-9 * float(ref.z.max()))
    monkeypatch.setattr(nw, "_floating", lambda L, sat, det, comp, y: (np.zeros(0, dtype=np.int64),
                                                                         np.full(det.size, -1)))
    cert, *_, steps = _polish(L, prob.qp, act, state, binding, w, CERTIFICATE_TOL, give_up=False, sat=sat)
    assert not (cert.ok and steps == 1)


def test_a_default_model_sweep_polishes_each_bounded_plan_from_the_previous_one():
    sc = load_scenario("chicago-sketch")
    gammas = (0.3, 0.4, 0.5, 0.6)
    bound = build_problem(sc, default_latency_model(), gamma=0.5, formulation="link").truck_bounds.bound_veh_h
    ours = run_grid(sc, default_latency_model(), gammas=gammas, drones=(True,), formulation="link", solver="network")
    ref = run_grid(sc, default_latency_model(), gammas=gammas, drones=(True,), formulation="link", solver="clarabel")
    for p, r in zip(ours, ref):
        assert p.strategy.startswith("fit-domain (bounded: ") and p.strategy.endswith(EDGE_BOUNDED)
        (run,) = p.solver_runs
        assert "polish from the neighbour's face" in run.backend_status
        assert "interior point" not in run.backend_status and run.status == "optimal"
        assert p.qp_objective_h == pytest.approx(r.qp_objective_h, rel=1e-7)
        assert np.all(p.x_veh_h <= bound * (1 + 1e-9) + 1e-9)


def test_round_off_flows_are_not_on_a_neighbours_face():
    from bimodal.strategies.network import FACE_FLOW_EPS, _face_of_flows

    prob = build_problem(load_scenario("sioux-falls"), default_latency_model().with_fit_domain("extrapolate"),
                         gamma=0.5, drones=True, formulation="link")
    L = _Link(_network_of(prob))
    z = np.zeros(L.ne)
    z[:3] = [2.0, 0.5 * FACE_FLOW_EPS * 2.0, 2.0 * FACE_FLOW_EPS * 2.0]
    act, _, _, sat = _face_of_flows(L, z)
    assert act[:3].tolist() == [True, False, True] and not act[3:].any() and sat is None


# ---------------------------------------------------------------------------- infeasible bounds
def _bounded_small(edges, demand, length_km, per_km, **kw):
    from conftest import with_domain

    sc = small_scenario(edges, n_nodes=len(demand), demand=demand, length_km=length_km, m=1, **kw)
    model = with_domain(unit_model((1.0, 0.1, 0.1)), max_total_flow_veh_h=1e6, max_truck_flow_veh_h=per_km)
    return sc, model


def test_the_cut_around_the_hub_proves_a_bounded_problem_infeasible_without_a_solve():
    # hub 0's two roads take 2 trucks/h each within the fit domain; node 1 needs 5 by truck
    sc, model = _bounded_small([(0, 1), (0, 2), (2, 1)], [0, 5, 0], [1, 1, 1], 2.0)
    prob = build_problem(sc, model, gamma=1.0, drones=False)
    sol = solve_network(prob)
    assert sol.status == "infeasible" and sol.iterations == 0 and sol.z is None
    assert "hub's 2 road edges let at most 4 trucks/h leave it, and the plan needs 5" in sol.backend_status
    with pytest.raises(InfeasibleError, match="cut around the hub"):
        NetworkSolver().solve(prob, SolveContext(solver="network"), inner=None)
    p = plan(sc, model, gamma=1.0, drones=False, solver="network")  # (auto: extrapolated, and says so)
    assert p.strategy.startswith("fit-domain (no plan within the domain: extrapolated")
    assert p.strategy.endswith("> network") and "clarabel" not in p.strategy
    with pytest.raises(InfeasibleError) as err:
        plan(sc, model.with_fit_domain("stay"), gamma=1.0, drones=False, solver="network")
    assert err.value.parameter == "fit_domain" and str(err.value).startswith("fit_domain: no plan keeps")
    # room for the 5 trucks: no proof, and the network solver solves it
    sc2, model2 = _bounded_small([(0, 1), (0, 2), (2, 1)], [0, 5, 0], [1, 1, 1], 3.0)
    assert solve_network(build_problem(sc2, model2, gamma=1.0, drones=False)).status == "optimal"


def test_an_infeasible_problem_the_hub_cut_misses_stalls_and_a_maximum_flow_proves_it(monkeypatch):
    # the hub's road takes 3 trucks/h, but the short road 1 -> 2 only 0.3 of the 1 node 2 needs
    import bimodal.strategies.network as nw

    sc, model = _bounded_small([(0, 1), (1, 2)], [0, 0, 1], [1, 0.1], 3.0)
    prob = build_problem(sc, model, gamma=1.0, drones=False)
    assert np.isfinite(prob.qp.ub_full[1])  # (the hub's road carries every truck within its bound: none)
    sol = solve_network(prob)
    assert sol.iterations <= 2 * nw.STALL_ITERATIONS + 10  # the interior point stopped (not max_iter = 100)
    assert sol.status == "infeasible" and sol.z is None
    assert "at most 0.3 trucks/h reach the destinations, and the plan needs 1 (a maximum flow" in sol.backend_status
    with pytest.raises(InfeasibleError, match="a maximum flow from the hub"):
        NetworkSolver().solve(prob, SolveContext(solver="network"), inner=None)
    # without the proof the failed certificate is what is reported (and the strategy hands it on)
    monkeypatch.setattr(nw, "_max_flow_short", lambda L: None)
    assert solve_network(prob).status == "inaccurate"


def test_a_maximum_flow_proves_nothing_where_the_trucks_have_room():
    import bimodal.strategies.network as nw

    # the short road 1 -> 2 takes 10 trucks/h per km: 1 truck/h at 0.1 km (exactly what node 2
    # needs), 2 at 0.2 km; neither is a proof, and both problems solve
    for short_km in (0.1, 0.2):
        sc, model = _bounded_small([(0, 1), (1, 2)], [0, 0, 1], [1, short_km], 10.0)
        prob = build_problem(sc, model, gamma=1.0, drones=False)
        assert nw._max_flow_short(nw._Link(nw._network_of(prob))) is None
        assert solve_network(prob).status == "optimal"
