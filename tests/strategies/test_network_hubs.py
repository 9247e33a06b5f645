"""The network solver on several hubs (SPEC section 8: hubs, fleets, drone edges, payload shares).

The several-hub link QP (:class:`~bimodal.layouts.hubs.HubLinkLayout`) solved by
:mod:`bimodal.strategies.network` must reach Clarabel's optimum (relative 1e-7 in the
objective) with a certificate computed from its primal and dual alone, on the built-in
several-hub scenarios and on hundreds of seeded random small networks (drones on and off,
budgets and fleets binding and not, drone ranges, a node only drones reach, gamma 1 and
small); the certificate must fail on a perturbed solution, and the limits' marginal values
read off its duals must be Clarabel's.
"""

from __future__ import annotations

import numpy as np
import pytest

from bimodal.errors import InfeasibleError
from bimodal.latency import default_latency_model
from bimodal.layouts.hubs import HubLinkLayout
from bimodal.planner import plan
from bimodal.problem import build_problem
from bimodal.scenario import builtin_scenarios, load_scenario, scenario_from_dict
from bimodal.solvers import network_flow_settings, solve_qp

from test_network_solver import _with_random_edge_bounds  # the one generator of random edge bounds
from bimodal.strategies.network import certificate, handles, solve_network

from conftest import unit_model

OBJ_RTOL = 1e-7
OPERATIONS_CASES = [n for n in builtin_scenarios() if not load_scenario(n).is_paper_case]
MODEL = unit_model((0.1, 0.01, 0.001))


def _clarabel(prob):
    return solve_qp(prob.qp, "clarabel", settings=network_flow_settings("clarabel"))


def _assert_same(prob, sol, ref):
    assert isinstance(prob.layout, HubLinkLayout)
    assert sol.solver == "network"
    assert sol.status == "optimal", sol.backend_status
    assert ref.found
    assert abs(sol.objective - ref.objective) <= OBJ_RTOL * max(1.0, abs(ref.objective)), \
        (sol.objective, ref.objective, sol.backend_status)
    cert = certificate(prob.qp, sol.z, sol.dual_eq, sol.dual_ineq)  # recomputed from z and the duals alone
    assert cert.ok, cert.relative


# ------------------------------------------------------------------------ the built-in cases
@pytest.mark.parametrize("name", OPERATIONS_CASES)
@pytest.mark.parametrize("gamma", [0.5, 1.0, 0.01])
@pytest.mark.parametrize("drones", [True, False])
def test_equals_clarabel_on_the_builtin_several_hub_scenarios(name, gamma, drones):
    sc = load_scenario(name)
    if drones and sc.drones_unavailable:
        pytest.skip(sc.drones_unavailable)
    if sc.network.n_edges > 1000 and gamma != 0.5:
        pytest.skip("the large case at gamma 0.5 only (benchmarks/bench_network_hubs.py --gammas for more)")
    try:
        prob = build_problem(sc, default_latency_model().with_fit_domain("extrapolate"), gamma=gamma, drones=drones, formulation="link")
    except InfeasibleError:
        pytest.skip("infeasible without drones")
    assert handles(prob)
    _assert_same(prob, solve_network(prob), _clarabel(prob))


def test_limit_values_from_the_network_duals_equal_clarabels():
    sc = load_scenario("sioux-falls-hubs")
    a = plan(sc, default_latency_model().with_fit_domain("extrapolate"), gamma=0.5, solver="network")
    b = plan(sc, default_latency_model().with_fit_domain("extrapolate"), gamma=0.5)
    assert a.strategy == "network"
    va = [(v.kind, v.node, v.binding) for v in a.limits]
    assert va == [(v.kind, v.node, v.binding) for v in b.limits]
    assert any(v.binding for v in a.limits)  # (the file says both fleets bind at gamma 1/2)
    for u, v in zip(a.limits, b.limits):
        assert u.value_min_per_unit == pytest.approx(v.value_min_per_unit, rel=1e-5, abs=1e-9)


# ------------------------------------------------------------------------ random networks
def _random_doc(seed: int) -> dict:
    """A seeded random operation: 5-10 nodes on the plane, two-way roads of a random tree plus
    chords, 1-3 hubs with random fleets, ranges and prices, payload shares, a budget; sometimes
    a node with no road into it (only drones reach it)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 11))
    xy = rng.uniform(0.0, 6.0, size=(n, 2))
    pairs = {(int(rng.integers(0, v)), v) for v in range(1, n)}
    pairs |= {tuple(sorted(map(int, rng.choice(n, 2, replace=False)))) for _ in range(int(rng.integers(0, n)))}
    drone_only = int(rng.integers(1, n)) if rng.random() < 0.25 else -1
    edges = []
    for a, b in sorted(pairs):
        length = float(np.hypot(*(xy[a] - xy[b]))) + 0.1
        f0 = float(rng.uniform(0.0, 20.0))
        for t, h in ((a, b), (b, a)):
            if h != drone_only:
                edges.append({"from": t, "to": h, "class": "road", "length_km": length, "nominal_flow_veh_h": f0})
    nh = int(rng.integers(1, 4))
    hub_nodes = [int(h) for h in rng.choice([v for v in range(n) if v != drone_only], nh, replace=False)]
    hubs = []
    for h in hub_nodes:
        hub = {"node": h}
        if rng.random() < 0.4:
            hub["truck_fleet_trucks_h"] = float(rng.uniform(5.0, 40.0))
        if rng.random() < 0.4:
            hub["drone_fleet_parcels_h"] = float(rng.uniform(5.0, 60.0))
        if rng.random() < 0.5 or nh == 1:  # (one hub without limits is the paper's case)
            hub["drone_range_km"] = float(rng.uniform(2.0, 9.0))
        if rng.random() < 0.3:
            hub["truck_usd_h"] = float(rng.uniform(0.5, 3.0))
            hub["drone_usd_h"] = float(rng.uniform(0.01, 0.3))
        if rng.random() < 0.3:
            hub["drone_speed_km_h"] = float(rng.uniform(5.0, 30.0))
        hubs.append(hub)
    dests = [v for v in range(n) if v not in hub_nodes]
    demand = {str(v): float(rng.uniform(1.0, 20.0)) for v in dests
              if rng.random() < 0.8 or v in (drone_only, dests[0])}
    doc = {
        "name": f"random-{seed}",
        "network": {"kind": "inline", "classes": ["road"],
                    "nodes": [{"id": i, "x_km": float(xy[i, 0]), "y_km": float(xy[i, 1])} for i in range(n)],
                    "edges": edges},
        "hubs": hubs,
        "demand": {"rule": "per-node", "parcels_h": demand},
        "costs": {"truck_usd_h": 1.0, "drone_usd_h": 0.1, "parcels_per_truck": float(rng.choice([1.0, 4.0])),
                  "budget_usd_h": float(rng.choice([1e6, rng.uniform(5.0, 60.0)]))},
        "drone": {"speed_km_h": 10.0},
        "solve": {"formulation": "link"},
    }
    if rng.random() < 0.4:
        doc["payload"] = {"nodes": {k: float(rng.uniform(0.2, 1.0)) for k in demand if rng.random() < 0.5}}
    return doc


SEEDS = range(300)
GROUPS = 10


def _random_cases(group: int):
    for seed in SEEDS[group::GROUPS]:
        rng = np.random.default_rng(10_000 + seed)
        doc = _random_doc(seed)
        drones = bool(rng.random() < 0.7)
        gamma = float(rng.choice([1.0, 0.5, 1e-3]))
        yield seed, doc, drones, gamma


def _binding(prob, sol) -> set[str]:
    """Which limits bind at the network solver's solution (a positive multiplier)."""
    rows, out = prob.layout.rows, set()
    w = sol.dual_ineq if sol.dual_ineq is not None else np.zeros(0)
    if rows.budget is not None and w[rows.budget] > 1e-9:
        out.add("budget")
    if rows.drone_fleet.size and np.any(w[rows.drone_fleet] > 1e-9):
        out.add("drone fleet")
    if rows.payload.size and np.any(w[rows.payload] > 1e-9):
        out.add("payload")
    if rows.truck_fleet_var.size and np.any(sol.dual_bounds[rows.truck_fleet_var] > 1e-9):
        out.add("truck fleet")
    return out


def _random_problems(group: int):
    """(seed, doc, drones, gamma, scenario, problem) of the random cases that build a
    several-hub link problem (feasible as far as building can tell)."""
    for seed, doc, drones, gamma in _random_cases(group):
        sc = scenario_from_dict(doc, source=f"random-{seed}.toml")
        try:
            prob = build_problem(sc, MODEL, gamma=gamma, drones=drones, formulation="link")
        except InfeasibleError:
            continue
        if isinstance(prob.layout, HubLinkLayout):
            yield seed, doc, drones, gamma, sc, prob


@pytest.mark.parametrize("group", range(GROUPS))
def test_equals_clarabel_on_random_several_hub_networks(group):
    solved = 0
    for seed, _doc, drones, gamma, _sc, prob in _random_problems(group):
        ref = _clarabel(prob)
        if ref.status != "optimal":
            continue  # (infeasible limits that only the solve finds: a budget below the fleets' mix)
        sol = solve_network(prob)
        try:
            _assert_same(prob, sol, ref)
        except AssertionError as e:
            raise AssertionError(f"seed {seed} (drones {drones}, gamma {gamma}): {e}") from e
        solved += 1
    assert solved >= 15, solved


def test_random_networks_cover_every_kind_of_limit():
    """The random cases above do meet every limit binding, and the drone-only node (so that the
    test can fail where the solver would: a face with those rows active)."""
    seen: set[str] = set()
    drone_only = 0
    for group in range(GROUPS):
        for _seed, doc, drones, gamma, sc, prob in _random_problems(group):
            sol = solve_network(prob)
            if sol.status != "optimal":
                continue
            seen |= _binding(prob, sol) | {f"drones {drones}", f"gamma {gamma:g}", f"hubs {sc.ops.hubs.n_hubs}"}
            into = {e["to"] for e in doc["network"]["edges"]}
            dem = {int(k) for k in doc["demand"]["parcels_h"]}
            drone_only += bool(drones and dem - into - {h["node"] for h in doc["hubs"]})
    assert {"budget", "drone fleet", "truck fleet", "payload"} <= seen, seen
    assert {"drones True", "drones False", "gamma 1", "gamma 0.001", "hubs 1", "hubs 2", "hubs 3"} <= seen, seen
    assert drone_only >= 5, drone_only


# ------------------------------------------------------------------------ the certificate
def test_the_certificate_fails_on_a_perturbed_solution():
    sc = load_scenario("sioux-falls-hubs")
    prob = build_problem(sc, default_latency_model().with_fit_domain("extrapolate"), gamma=0.5, formulation="link")
    sol = solve_network(prob)
    qp, lay = prob.qp, prob.layout
    assert certificate(qp, sol.z, sol.dual_eq, sol.dual_ineq).ok
    z = sol.z.copy()
    z[int(np.argmax(z[:lay.edges.size]))] *= 1.001  # flow added to an edge: conservation broken
    assert not certificate(qp, z, sol.dual_eq, sol.dual_ineq).ok
    z = sol.z.copy()
    a = lay.a_cols[np.argmax(sol.z[lay.a_cols])]
    z[a] *= 0.999  # fewer drone parcels: demand broken
    assert not certificate(qp, z, sol.dual_eq, sol.dual_ineq).ok
    nu = sol.dual_eq.copy()
    nu[0] += 1e-3 * (1.0 + abs(nu[0]))  # a price moved: stationarity broken
    assert not certificate(qp, sol.z, nu, sol.dual_ineq).ok
    w = sol.dual_ineq.copy()
    r = int(np.argmax(w))
    assert w[r] > 0.0  # a binding fleet: its multiplier dropped
    w[r] = 0.0
    assert not certificate(qp, sol.z, sol.dual_eq, w).ok
    w[r] = -1e-3  # a multiplier of the wrong sign
    assert not certificate(qp, sol.z, sol.dual_eq, w).ok


def test_gamma_zero_and_the_path_form_are_handed_on():
    sc = load_scenario("sioux-falls-hubs")
    prob = build_problem(sc, default_latency_model().with_fit_domain("extrapolate"), gamma=0.0, formulation="link")
    assert not handles(prob)
    p = plan(sc, default_latency_model().with_fit_domain("extrapolate"), gamma=0.0, solver="network")
    # (gamma = 0 with several hubs is exact-societal's now: HiGHS's LP, then the face's tie-break)
    assert p.strategy == "exact-societal"
    from bimodal.strategies import SolveContext, solve

    out = solve(prob, SolveContext(solver="network", tie_break=False))  # (without the tie-break: handed on)
    assert out.strategy.startswith("network (not for gamma = 0: clarabel) > ")


def test_without_qdldl_the_faces_are_factorised_by_superlu(monkeypatch):
    import sys

    import bimodal.strategies.network as network

    prob = build_problem(load_scenario("sioux-falls-hubs"), default_latency_model().with_fit_domain("extrapolate"), gamma=0.5, formulation="link")
    monkeypatch.setitem(sys.modules, "qdldl", None)  # (import qdldl now raises ImportError)
    H = network._HubLink(prob.qp, prob.layout.edges.size, prob.layout.x_unit_veh_h)
    assert network._FaceKKT(H)._qdldl is None
    _assert_same(prob, solve_network(prob), _clarabel(prob))


def test_nearly_linear_problems_are_certified_or_handed_to_clarabel():
    """At gamma 1e-6 the faces are nearly singular: what the solver certifies is Clarabel's
    optimum, and through ``plan`` what it does not certify is Clarabel's plan, said so."""
    certified = handed = 0
    for seed in range(0, 120):
        sc = scenario_from_dict(_random_doc(seed), source=f"random-{seed}.toml")
        try:
            prob = build_problem(sc, MODEL, gamma=1e-6, drones=True, formulation="link")
        except InfeasibleError:
            continue
        if not isinstance(prob.layout, HubLinkLayout):
            continue
        ref = _clarabel(prob)
        if ref.status != "optimal":
            continue
        sol = solve_network(prob)
        if sol.status == "optimal":
            _assert_same(prob, sol, ref)
            certified += 1
            continue
        p = plan(sc, MODEL, gamma=1e-6, formulation="link", solver="network")
        assert p.strategy == "network (certificate failed: clarabel) > direct"
        assert p.qp_objective_h == pytest.approx(plan(sc, MODEL, gamma=1e-6, formulation="link").qp_objective_h,
                                                 rel=1e-9)
        handed += 1
    assert certified >= 40, (certified, handed)


def test_an_uncertified_solve_falls_back_to_clarabel_and_says_so(monkeypatch):
    import bimodal.strategies.network as network

    sc = load_scenario("sioux-falls-hubs")
    monkeypatch.setattr(network, "_hub_polish", lambda *a, **k: None)  # no face ever polished
    # ... and the interior point stopped early: run to its end, its own point can pass the certificate
    real = network._interior_point
    monkeypatch.setattr(network, "_interior_point", lambda *a, **k: real(*a, **{**k, "max_iter": 5}))
    prob = build_problem(sc, default_latency_model().with_fit_domain("extrapolate"), gamma=0.5, formulation="link")
    assert solve_network(prob).status == "inaccurate"
    a = plan(sc, default_latency_model().with_fit_domain("extrapolate"), gamma=0.5, solver="network")
    b = plan(sc, default_latency_model().with_fit_domain("extrapolate"), gamma=0.5)
    assert a.strategy == "network (certificate failed: clarabel) > direct"
    assert a.solver_runs[0].solver == "clarabel"
    assert a.qp_objective_h == pytest.approx(b.qp_objective_h, rel=1e-9)


# ------------------------------------------------------------------------ edge upper bounds
# (the fit domain's truck bounds on the edges' variables: handled by the face polish, which
# fixes a variable at its upper bound)


def _edges_at_ub(prob, z, rtol):
    ne = prob.layout.edges.size
    ub = prob.qp.ub_full[:ne]
    fin = np.isfinite(ub)
    return np.flatnonzero(fin & (np.where(fin, ub, 0.0) - z[:ne] <= rtol * (1.0 + np.where(fin, ub, 0.0))))


@pytest.mark.parametrize("name", ["sioux-falls-hubs", "chicago-regional-hubs"])
@pytest.mark.parametrize("gamma", [0.5, 1.0])
@pytest.mark.parametrize("drones", [True, False])
def test_equals_clarabel_with_the_default_models_edge_bounds(name, gamma, drones):
    prob = build_problem(load_scenario(name), default_latency_model(), gamma=gamma, drones=drones, formulation="link")
    assert prob.truck_bounds is not None and prob.truck_bounds.n_rows == 0
    assert np.isfinite(prob.qp.ub_full[:prob.layout.edges.size]).any()
    assert handles(prob)  # (declined to Clarabel before)
    ref = _clarabel(prob)
    assert _edges_at_ub(prob, ref.z, 1e-6).size  # a bound binds
    sol = solve_network(prob)
    _assert_same(prob, sol, ref)
    at = _edges_at_ub(prob, sol.z, 1e-9)
    assert at.size and np.max(sol.dual_bounds[at]) > 0.0


def test_equals_clarabel_on_random_several_hub_networks_with_edge_bounds():
    rng = np.random.default_rng(20261217)
    solved = binding = uncertified = 0
    for group in range(GROUPS):
        for seed, _doc, drones, gamma, _sc, free in _random_problems(group):
            if gamma < 0.1:
                continue  # (nearly linear: see test_nearly_linear_problems_are_certified_or_handed_to_clarabel)
            ref0 = _clarabel(free)
            if ref0.status != "optimal":
                continue
            prob = _with_random_edge_bounds(free, ref0, rng)
            assert handles(prob)
            ref = _clarabel(prob)
            if ref.status != "optimal":
                continue  # (no room within the bounds)
            sol = solve_network(prob)
            solved += 1
            if sol.status != "optimal":
                # (handed to Clarabel by the strategy: 3 of 127, gamma 1, gap 5e-8..7e-7 with the
                # primal and dual exact: a row no free variable touches kept a price of 1e8 from
                # the interior point, its bound multipliers cancelling at +-1.2e8)
                uncertified += 1
                continue
            try:
                _assert_same(prob, sol, ref)
            except AssertionError as e:
                raise AssertionError(f"seed {seed} (drones {drones}, gamma {gamma}): {e}") from e
            at = _edges_at_ub(prob, sol.z, 1e-9)
            binding += bool(at.size and np.max(sol.dual_bounds[at]) > 1e-9)
    assert solved >= 100 and uncertified <= 0.03 * solved, (solved, uncertified)
    assert binding >= 30, binding  # (43 of the 124 certified)


@pytest.mark.parametrize("retry", [True, False])
def test_a_face_matrix_that_loses_a_pivot_is_factorised_by_qdldl_with_more_regularisation(monkeypatch, retry):
    """Chicago regional's several-hub operation with the default model's bounds: QDLDL meets a
    zero pivot on the faces' KKT matrices at the first regularisation (round-off); with 100
    times it they factorise, without the retry SuperLU takes them (0.4-0.5 s each)."""
    import bimodal.strategies.network as nw

    if not retry:
        monkeypatch.setattr(nw, "HUB_FACE_REG_RETRY", (1.0,))
    used = []
    real = nw._FaceKKT.factor

    def factor(self, free, reg):
        ok = real(self, free, reg)
        used.append(("superlu" if self._lu is not None else "qdldl", self._retry))
        return ok

    monkeypatch.setattr(nw._FaceKKT, "factor", factor)
    prob = build_problem(load_scenario("chicago-regional-hubs"), default_latency_model(), gamma=0.5, drones=True,
                         formulation="link")
    sol = solve_network(prob)
    assert sol.status == "optimal" and used
    if retry:
        assert all(b == "qdldl" for b, _ in used) and any(i == 1 for _, i in used), used
    else:
        assert any(b == "superlu" for b, _ in used), used


def _two_hub_line(per_km: float):
    """Hubs at both ends of a line 0 - 1 - 2 - 3 (1 km roads both ways), 5 parcels/h at 1 and 2
    (m = 1), no drone range; the fit domain allows ``per_km`` trucks/h per km of road."""
    from conftest import with_domain

    edges = [{"from": a, "to": b, "class": "road", "length_km": 1.0, "nominal_flow_veh_h": 1.0}
             for a, b in ((0, 1), (1, 0), (1, 2), (2, 1), (2, 3), (3, 2))]
    doc = {"name": "line", "network": {"kind": "inline", "classes": ["road"],
                                        "nodes": [{"id": i, "x_km": float(i), "y_km": 0.0} for i in range(4)],
                                        "edges": edges},
           "hubs": [{"node": 0}, {"node": 3}], "demand": {"rule": "per-node", "parcels_h": {"1": 5.0, "2": 5.0}},
           "costs": {"truck_usd_h": 1.0, "drone_usd_h": 0.1, "parcels_per_truck": 1.0, "budget_usd_h": 1e6},
           "drone": {"speed_km_h": 10.0}, "solve": {"formulation": "link"}}
    sc = scenario_from_dict(doc, source="line.toml")
    model = with_domain(unit_model((1.0, 0.1, 0.1)), max_total_flow_veh_h=1e6, max_truck_flow_veh_h=per_km)
    return build_problem(sc, model, gamma=1.0, drones=False, formulation="link")


def test_a_maximum_flow_from_the_hubs_proves_bounds_without_room_infeasible(monkeypatch):
    import bimodal.strategies.network as nw
    from bimodal.strategies import SolveContext
    from bimodal.strategies.network import NetworkSolver

    prob = _two_hub_line(2.0)  # each hub's one road takes 2 trucks/h of the 10 the nodes need
    assert isinstance(prob.layout, HubLinkLayout) and np.isfinite(prob.qp.ub_full[:prob.layout.edges.size]).all()
    sol = solve_network(prob)
    assert sol.status == "infeasible" and sol.z is None
    assert "at most 4 trucks/h reach the destinations, and the plan needs 10 by truck" in sol.backend_status
    with pytest.raises(InfeasibleError, match="a maximum flow from the hubs"):
        NetworkSolver().solve(prob, SolveContext(solver="network"), inner=None)
    assert solve_network(_two_hub_line(6.0)).status == "optimal"  # 6 a road: room for 5 each side
    assert nw._hubs_max_flow_short(_two_hub_line(6.0)) is None
    monkeypatch.setattr(nw, "_hubs_max_flow_short", lambda problem: None)  # without the proof: uncertified
    assert solve_network(prob).status == "inaccurate"
