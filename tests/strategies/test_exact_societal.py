"""Tests of bimodal.strategies.exact_societal: the gamma = 0 optimum by shortest paths and the
least parcel latency over its optimal face.

The star of most tests: hub 0, roads 0 -> 1 and 0 -> 2 (1 km, w = (1, 0.5, 0.5)), m = 1,
demand 10 at each, trucks $0.2 and drones $0.5 a parcel; beta = sum f0. The societal
latency is LS = (1/beta) sum_e f0_e (1 + x_e + 0.5 f0_e), so one more truck on e costs
ls_e = f0_e / beta. With C0 = 8.5 the budget needs S = y1 + y2 >= 5.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from bimodal.errors import InputError
from bimodal.layouts import BudgetRow
from bimodal.metrics import compute_metrics
from bimodal.planner import plan_of, solve_problem
from bimodal.problem import build_problem
from bimodal.scenario import load_scenario
from bimodal.solvers import solve_qp
from bimodal.strategies import SolveContext, least_societal_latency, solve
from bimodal.strategies import tie_break
from bimodal.strategies.exact_societal import ExactSocietalOptimum, face_tie_break
from bimodal.strategies.tie_break import constrained_tie_break

from conftest import small_scenario, test_model, unit_model

W = (1.0, 0.5, 0.5)
DIRECT = 4  # index of the direct strategy in STRATEGIES


def _star(f0=(1, 1), budget=8.5, **kw):
    return small_scenario([(0, 1), (0, 2)], n_nodes=3, demand=[0, 10, 10], f0=list(f0), m=1, truck_usd_h=0.2,
                          drone_usd_h=0.5, budget_usd_h=budget, drone_km=[0, 5.5, 3.5], **kw)


def _prob(sc, gamma=0.0, **kw):
    return build_problem(sc, unit_model(W), gamma=gamma, **kw)


# ---------------------------------------------------------------------------- applies
@pytest.mark.parametrize("gamma, tie_break, how, applies", [
    (0.0, True, dict(), True),
    (0.0, False, dict(), False),
    (0.3, True, dict(), False),
    (0.0, True, dict(formulation="path"), True),                       # the link relaxation of P_K
    (0.0, True, dict(formulation="path", path_hessian="lifted"), False),
    (0.0, True, dict(formulation="path", path_hessian="hop-layered"), False),
])
def test_applies(gamma, tie_break, how, applies):
    prob = _prob(_star(), gamma=gamma, **how)
    assert ExactSocietalOptimum().applies(prob, SolveContext(tie_break=tie_break)) is applies


# ---------------------------------------------------------------------------- the optimum and its face
def test_equal_roads_any_split_of_the_budgets_trucks():
    # ls = (1/2, 1/2): every truck costs the same; the budget's 5 trucks go to the first
    # destination in the greedy fill, and the face leaves every split of S = 5 free
    prob = _prob(_star())
    assert prob.layout.budget is BudgetRow.MIN_TRUCKS
    opt = least_societal_latency(prob)
    assert opt.ls_h == pytest.approx(4.0)  # (1/2) (2 (1 + 0.5) + 5)
    x, y = prob.split(opt.z)
    np.testing.assert_allclose(x, [5, 0])
    np.testing.assert_allclose(y, [0, 5, 0])
    np.testing.assert_array_equal(opt.face_free, [True, True, True, True])
    np.testing.assert_array_equal(opt.face_fixed, np.zeros(4))
    assert opt.budget_equality


def test_a_quieter_road_takes_every_truck():
    # f0 = (1, 3), beta = 4: ls = (1/4, 3/4); the 5 trucks go to node 1; y2 is fixed at 0
    opt = least_societal_latency(_prob(_star((1, 3))))
    assert opt.ls_h == pytest.approx(3.5)  # (1/4) (1 (1 + 5 + 0.5) + 3 (1 + 1.5))
    np.testing.assert_array_equal(opt.face_free, [True, True, True, False])
    np.testing.assert_array_equal(opt.face_fixed, np.zeros(4))
    assert opt.budget_equality


def test_cheap_destinations_are_filled_and_fixed():
    # C0 = 4.5: S >= (4.5 - 10) / (-0.3) = 55/3. Node 1 (ls 1/4) is filled with 10, node 2
    # (ls 3/4, the marginal one) takes 25/3 and stays free; LS = (11.5 + 3 * 32.5 / 3) / 4 = 11
    prob = _prob(_star((1, 3), budget=4.5))
    opt = least_societal_latency(prob)
    x, y = prob.split(opt.z)
    np.testing.assert_allclose(y, [0, 10, 25 / 3])
    np.testing.assert_allclose(x, [10, 25 / 3])
    assert opt.ls_h == pytest.approx(11.0)
    np.testing.assert_array_equal(opt.face_free, [True, True, False, True])
    np.testing.assert_allclose(opt.face_fixed, [0, 0, 10, 0])
    assert opt.budget_equality


def test_a_slack_budget_sends_no_truck():
    # C0 = 10 pays for all drones: S >= 0; trucks only add LS, so y = 0 and no y is free
    opt = least_societal_latency(_prob(_star(budget=10.0)))
    assert opt.ls_h == pytest.approx(1.5)
    np.testing.assert_array_equal(opt.z, np.zeros(4))
    np.testing.assert_array_equal(opt.face_free, [True, True, False, False])
    assert not opt.budget_equality


def test_without_drones_every_parcel_by_truck():
    prob = _prob(_star(budget=100.0), drones=False)
    opt = least_societal_latency(prob)
    assert opt.ls_h == pytest.approx(11.5)  # (1/2) 2 (1 + 10 + 0.5)
    x, _ = prob.split(opt.z)
    np.testing.assert_allclose(x, [10, 10])
    assert not opt.budget_equality


def test_free_trucks_leave_the_cheapest_destinations_free():
    # no cars at all (f0 = 0): trucks cost no societal latency, any y with S >= 5 is optimal
    sc = _star((0, 0), beta=1.0)
    opt = least_societal_latency(_prob(sc))
    assert opt.ls_h == pytest.approx(0.0)
    np.testing.assert_array_equal(opt.face_free, [True, True, True, True])
    assert not opt.budget_equality


def test_shortest_paths_through_the_tree():
    # 0 -> 1 -> 2 and 0 -> 2 with f0 making the detour cheaper: node 2 is served via node 1
    sc = small_scenario([(0, 1), (1, 2), (0, 2)], n_nodes=3, demand=[0, 10, 10], f0=[1, 1, 5], m=1,
                        truck_usd_h=0.2, budget_usd_h=100)
    prob = _prob(sc, drones=False)
    opt = least_societal_latency(prob)
    x, _ = prob.split(opt.z)
    np.testing.assert_allclose(x, [20, 10, 0])
    # the direct road is not tight: ls = 5/7 > 1/7 + 1/7
    np.testing.assert_array_equal(opt.face_free, [True, True, False])
    assert prob.qp.primal_residual(opt.z) < 1e-12


def test_path_layouts_are_refused():
    prob = _prob(_star(formulation="path"), path_hessian="lifted")
    with pytest.raises(InputError, match="needs a link layout") as info:
        least_societal_latency(prob)
    assert info.value.parameter == "problem" and info.value.values["layout"] == "LiftedPathLayout"


@st.composite
def small_networks(draw):
    n = draw(st.integers(3, 6))
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    edges = draw(st.lists(st.sampled_from(pairs), min_size=2, max_size=12, unique=True))
    edges = edges if (0, 1) in edges else edges + [(0, 1)]
    demand = [0.0, 5.0] + [draw(st.sampled_from([0.0, 5.0, 10.0])) for _ in range(n - 2)]
    f0 = [draw(st.sampled_from([0.5, 1.0, 4.0])) for _ in edges]
    truck = draw(st.sampled_from([0.2, 1.0]))  # trucks cheaper, or dearer, than drones
    # a budget between the cheapest and one that allows any mix
    budget = draw(st.floats(0.5, 1.5)) * sum(demand) * 0.5
    return small_scenario(edges, n_nodes=n, demand=demand, f0=f0, m=1, truck_usd_h=truck, drone_usd_h=0.5,
                          budget_usd_h=budget, drone_km=[0] + [2.0] * (n - 1))


@settings(max_examples=40, deadline=None)
@given(small_networks(), st.booleans())
def test_the_exact_optimum_is_the_lp_optimum(sc, drones):
    from bimodal.errors import InfeasibleError

    try:
        prob = _prob(sc, drones=drones)
    except InfeasibleError:
        return
    opt = least_societal_latency(prob)
    lp = solve_qp(prob.qp, "clarabel")
    assert lp.status == "optimal"
    assert opt.ls_h * prob.objective_scale == pytest.approx(lp.objective, rel=1e-7, abs=1e-7)
    assert prob.qp.objective(opt.z) == pytest.approx(lp.objective, rel=1e-7, abs=1e-7)
    assert prob.qp.primal_residual(opt.z) < 1e-9
    # the LP's optimum lies on the face: its free part may move, its fixed part is the face's
    assert np.allclose(lp.z[~opt.face_free], opt.face_fixed[~opt.face_free], atol=1e-5)


# ---------------------------------------------------------------------------- the strategy
def test_solve_returns_the_tie_broken_optimum():
    # every split of S = 5 has LS = 4; the least parcel latency is the gamma = 1 split y = (3, 2)
    prob = _prob(_star())
    out = ExactSocietalOptimum().solve(prob, SolveContext(), inner=None)
    assert out.strategy == "exact-societal" and out.tie_broken and out.problem is prob
    assert [r.solver for r in out.runs] == ["shortest-paths", "clarabel"]
    first = out.runs[0]
    assert first.status == "optimal" and first.backend_status == "exact" and first.iterations is None
    assert first.objective == pytest.approx(4.0 * prob.objective_scale)
    p = plan_of(prob, out, SolveContext())
    np.testing.assert_allclose(p.y_trucks_h, [0, 3, 2], atol=1e-5)
    assert p.metrics.societal_latency_h == pytest.approx(4.0, rel=1e-9)
    assert p.metrics.parcel_latency_h == pytest.approx(4.35, rel=1e-6)


def test_the_dispatcher_does_not_tie_break_again():
    prob = _prob(_star())
    out = solve(prob, SolveContext())
    assert out.strategy == "exact-societal" and len(out.runs) == 2


def test_a_failing_tie_break_keeps_the_shortest_path_optimum():
    # one iteration is too few for both the face and the constrained tie-break: the first optimum stands
    prob = _prob(_star((1, 3)))
    out = ExactSocietalOptimum().solve(prob, SolveContext(settings={"max_iter": 1}), inner=None)
    assert out.tie_broken and len(out.runs) == 1 and out.runs[0].solver == "shortest-paths"
    np.testing.assert_allclose(prob.split(out.z)[1], [0, 5, 0])


def test_face_tie_break_reports_failure_as_none():
    prob = _prob(_star())
    opt = least_societal_latency(prob)
    z, sol = face_tie_break(prob, opt.z, opt, SolveContext(settings={"max_iter": 1}))
    assert sol is None and z is opt.z
    z, sol = face_tie_break(prob, opt.z, opt, SolveContext())
    assert sol is not None and sol.status == "optimal"
    np.testing.assert_allclose(prob.split(z)[1], [0, 3, 2], atol=1e-5)


@pytest.mark.parametrize("f0, budget, drones", [((1, 1), 8.5, True), ((1, 3), 8.5, True), ((1, 3), 4.5, True),
                                               ((1, 1), 10.0, True), ((2, 1), 100.0, False)])
def test_exact_agrees_with_direct_and_the_constrained_tie_break(f0, budget, drones):
    prob = _prob(_star(f0, budget), drones=drones)
    fast = plan_of(prob, solve(prob, SolveContext()), SolveContext())
    slow_solved = solve(prob, SolveContext(), start=DIRECT)
    assert slow_solved.strategy.startswith("direct") and slow_solved.tie_broken
    slow = plan_of(prob, slow_solved, SolveContext())
    assert fast.strategy == "exact-societal"
    # (the interior-point solve meets the budget row to its tolerance only: LS within 1e-7)
    assert fast.metrics.societal_latency_h == pytest.approx(slow.metrics.societal_latency_h, rel=1e-7)
    assert fast.metrics.parcel_latency_h == pytest.approx(slow.metrics.parcel_latency_h, rel=1e-5)


# ---------------------------------------------------------------------------- moved from test_city_scale.py
@pytest.fixture(scope="module")
def city(networks_dir):
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = load_scenario(name, data_dir=networks_dir)
        return cache[name]

    return get


@pytest.mark.parametrize("name", ["anaheim", "chicago-sketch"])
def test_exact_societal_optimum_is_the_lp_optimum(city, name):
    prob = build_problem(city(name), test_model(), gamma=0.0)
    opt = least_societal_latency(prob)
    lp = solve_qp(prob.qp, "clarabel")
    assert opt.ls_h * prob.objective_scale == pytest.approx(lp.objective, rel=1e-7)
    assert prob.qp.objective(opt.z) == pytest.approx(lp.objective, rel=1e-7)
    assert prob.qp.primal_residual(opt.z) < 1e-9


@pytest.mark.parametrize("name", ["anaheim", "chicago-sketch"])
def test_face_tie_break_matches_the_constrained_tie_break(city, name):
    prob = build_problem(city(name), test_model(), gamma=0.0)
    fast = solve_problem(prob)
    assert fast.solver_runs[0].solver == "shortest-paths" and len(fast.solver_runs) == 2
    # SPEC's recipe: solve the LP, then least parcel latency subject to LS <= (1 + 1e-9) LS*
    lp = solve_qp(prob.qp, "clarabel")
    z, tb = constrained_tie_break(prob, lp.z, SolveContext())
    assert tb is not None
    x, y = prob.split(z)
    slow = compute_metrics(prob.scenario, prob.weights, x, y, gamma=0.0)
    # the face is the exact optimal set: societal latency no higher ...
    assert fast.metrics.societal_latency_h <= slow.societal_latency_h * (1 + 1e-12)
    assert slow.societal_latency_h <= fast.metrics.societal_latency_h * (1 + 2e-9)
    # ... and parcel latency no lower than over the relaxed set LS <= (1 + 1e-9) LS*, which
    # contains the face; close to it (the relaxation is relative to all of LS, mostly the
    # cars' latency, so it lets trucks trade a little societal latency for parcel latency)
    assert fast.metrics.parcel_latency_h >= slow.parcel_latency_h * (1 - 1e-6)
    assert fast.metrics.parcel_latency_h == pytest.approx(slow.parcel_latency_h, rel=1e-3)


# ---------------------------------------------------------------------------- the face by the network solver
def _both_routes(prob):
    """The face tie-break by the network solver and by Clarabel: ((z, solution), (z, solution), face)."""
    opt = least_societal_latency(prob)
    net = face_tie_break(prob, opt.z, opt, SolveContext(solver="network"))
    cla = face_tie_break(prob, opt.z, opt, SolveContext(solver="clarabel"))
    return net, cla, opt


def _societal(prob, z):
    T = prob.terms
    return float(T.ls_x @ (prob.layout.x_of_z @ z)) + T.ls_const


def _assert_same_tie_break(prob, net, cla, opt):
    (zn, sn), (zc, sc) = net, cla
    assert sn.solver == "network" and sn.status == "optimal", sn.backend_status
    assert sc.solver == "clarabel" and sc.found
    assert "tie-break on the optimal face" in sn.backend_status
    assert abs(sn.objective - sc.objective) <= 1e-7 * max(1.0, abs(sc.objective))
    # the same face: the fixed part as the face says, the societal latency the optimum's
    np.testing.assert_array_equal(zn[~opt.face_free], opt.face_fixed[~opt.face_free])
    assert _societal(prob, zn) <= opt.ls_h * (1 + 1e-9) + 1e-12
    assert _societal(prob, zn) == pytest.approx(_societal(prob, zc), rel=1e-7, abs=1e-12)
    # the certificate, recomputed on the face's QP from z and the duals alone
    from bimodal.solvers import restrict_qp
    from bimodal.strategies.network import certificate

    qp = prob.with_gamma(1.0).qp
    extra = (qp.A_ineq[:1], qp.b_ineq[:1]) if (opt.budget_equality and qp.A_ineq is not None) else None
    sub = restrict_qp(qp, opt.face_free, opt.face_fixed, extra).qp
    pinned = extra is not None and sub.n_eq > 0 and sub.n_ineq > 0
    if pinned:  # the network solves without the budget row the pinned one implies
        from bimodal.solvers import QP

        sub = QP(P=sub.P, q=sub.q, constant=sub.constant, A_eq=sub.A_eq, b_eq=sub.b_eq, lb=sub.lb, ub=sub.ub)
    assert certificate(sub, sn.z, sn.dual_eq, sn.dual_ineq).ok


def test_the_network_solvers_face_tie_break_equals_clarabels_on_random_networks():
    # the gamma = 0 face (tight edges, arrivals fixed outside the marginal destinations,
    # sum y pinned where the budget binds with a positive marginal cost) by the network
    # solver: Clarabel's optimum, certified, on seeded random networks
    from bimodal.errors import InfeasibleError
    from test_network_solver import _random_instance

    rng = np.random.default_rng(20261217)
    pinned = several_free = slack = no_drones = 0
    for _ in range(300):
        sc, model = _random_instance(rng)
        drones = bool(rng.random() < 0.8)
        try:
            prob = build_problem(sc, model, gamma=0.0, drones=drones, formulation="link")
        except InfeasibleError:
            continue
        if not ExactSocietalOptimum().applies(prob, SolveContext()):
            continue
        if not np.all(prob.with_gamma(1.0).qp.P.diagonal()[:prob.layout.edges.size] > 0):
            continue  # (an edge without a quadratic term at gamma = 1: not the network solver's form)
        net, cla, opt = _both_routes(prob)
        if cla[1] is None:
            continue
        _assert_same_tie_break(prob, net, cla, opt)
        ne = prob.layout.edges.size
        n_free_y = int(opt.face_free[ne:].sum())
        pinned += opt.budget_equality and n_free_y > 0
        several_free += opt.budget_equality and n_free_y > 1
        slack += drones and not opt.budget_equality and n_free_y > 0
        no_drones += not drones
    assert pinned >= 50 and several_free >= 5 and slack >= 30 and no_drones >= 10, (pinned, several_free, slack,
                                                                                     no_drones)


@pytest.mark.parametrize("f0, budget, drones", [((1, 1), 8.5, True), ((1, 3), 8.5, True), ((1, 3), 4.5, True),
                                               ((1, 1), 10.0, True), ((2, 1), 100.0, False)])
def test_the_network_solvers_face_tie_break_on_the_star(f0, budget, drones):
    prob = _prob(_star(f0, budget), drones=drones)
    net, cla, opt = _both_routes(prob)
    _assert_same_tie_break(prob, net, cla, opt)
    if (f0, budget) == ((1, 1), 8.5):  # the gamma = 1 split of the 5 pinned trucks
        np.testing.assert_allclose(prob.split(net[0])[1], [0, 3, 2], atol=1e-9)


def test_the_network_solvers_face_tie_break_on_chicago_regional(city):
    from bimodal.latency import default_latency_model

    model = default_latency_model().with_latency("paper").with_fit_domain("extrapolate")
    for drones in (True, False):
        prob = build_problem(city("chicago-regional"), model, gamma=0.0, drones=drones, formulation="link")
        net, cla, opt = _both_routes(prob)
        assert opt.budget_equality is drones
        _assert_same_tie_break(prob, net, cla, opt)


def test_auto_takes_the_network_solver_for_the_face_from_the_edge_threshold(monkeypatch):
    import bimodal.strategies.exact_societal as es

    prob = _prob(_star())
    opt = least_societal_latency(prob)
    assert face_tie_break(prob, opt.z, opt, SolveContext(solver="auto"))[1].solver == "clarabel"
    monkeypatch.setattr(es, "AUTO_MIN_EDGES", prob.layout.edges.size)
    assert face_tie_break(prob, opt.z, opt, SolveContext(solver="auto"))[1].solver == "network"
    # clarabel asked for: the network solver is not called
    monkeypatch.setattr(es, "solve_link_qp", lambda *a, **k: pytest.fail("the network solver was called"))
    assert face_tie_break(prob, opt.z, opt, SolveContext(solver="clarabel"))[1].solver == "clarabel"


@pytest.mark.parametrize("how", ["inaccurate", "off the face", "not its form"])
def test_a_failed_network_face_tie_break_falls_back_to_clarabel(monkeypatch, how):
    import dataclasses

    import bimodal.strategies.exact_societal as es

    prob = _prob(_star())
    opt = least_societal_latency(prob)
    real = es.solve_link_qp
    calls = []

    def broken(qp, *args, **kwargs):
        sol = real(qp, *args, **kwargs)
        assert sol.status == "optimal"
        calls.append(sol)
        if how == "inaccurate":  # not certified
            return dataclasses.replace(sol, status="inaccurate", z=sol.z * 0.5)
        if how == "off the face":  # "certified", but more societal latency than the optimum
            z = sol.z.copy()
            z[:2] += 1.0  # one more truck on each road, to no one
            return dataclasses.replace(sol, z=z)
        return None

    monkeypatch.setattr(es, "solve_link_qp", broken)
    z, sol = face_tie_break(prob, opt.z, opt, SolveContext(solver="network"))
    assert len(calls) == 1 and sol.solver == "clarabel" and sol.status == "optimal"
    np.testing.assert_allclose(prob.split(z)[1], [0, 3, 2], atol=1e-5)
    assert _societal(prob, z) <= opt.ls_h * (1 + 1e-9)


# ---------------------------------------------------------------------------- with the fit domain's truck bounds
# The star with the fit domain's bound of `per_km` trucks/h on each (1 km) road: at gamma = 0
# the bounded problem is an LP solved by HiGHS, its face read from the LP's duals.
def _bounded_model(per_km=3.0, use=None, w=W):
    from conftest import with_domain

    return with_domain(unit_model(w), max_total_flow_veh_h=1e6, max_truck_flow_veh_h=per_km).with_fit_domain(use)


def _bounded(sc, per_km=3.0, use=None, gamma=0.0, **kw):
    return build_problem(sc, _bounded_model(per_km, use), gamma=gamma, **kw)


def _direct(prob, ctx=None):
    """The bounded problem by the direct strategy and the constrained tie-break."""
    from bimodal.strategies import strategy_names

    out = solve(prob, ctx or SolveContext(), start=strategy_names().index("direct"))
    assert out.strategy.startswith("direct") and out.tie_broken
    return out


def _assert_exact_and_no_worse(prob, ctx=None):
    """The exact route on a bounded problem against the direct one: the same societal
    latency, parcel latency no worse, the bounds kept. Returns (exact plan, direct metrics)."""
    ctx = ctx or SolveContext()
    assert prob.truck_bounds is not None and prob.truck_bounds.n_rows == 0
    assert ExactSocietalOptimum().applies(prob, ctx)
    out = ExactSocietalOptimum().solve(prob, ctx, inner=None)
    assert out is not None and out.strategy == "exact-societal" and out.tie_broken and out.problem is prob
    assert out.runs[0].solver == "highs" and out.runs[0].status == "optimal"
    fast = plan_of(prob, out, ctx)
    # (the direct solution's metrics from its flows: its plan's path decomposition may refuse
    # Clarabel's conservation round-off)
    slow = compute_metrics(prob.scenario, prob.weights, *prob.split(_direct(prob, ctx).z), gamma=0.0)
    assert fast.metrics.societal_latency_h == pytest.approx(slow.societal_latency_h, rel=1e-7)
    # on the face: the LP vertex's societal latency (Clarabel's may be below it, meeting the
    # budget row to its tolerance only)
    first = compute_metrics(prob.scenario, prob.weights, *prob.split(out.runs[0].z), gamma=0.0)
    assert fast.metrics.societal_latency_h <= first.societal_latency_h * (1 + 1e-9)
    # the constrained tie-break spends up to 1e-9 of LS (mostly the cars') on parcel latency,
    # which the face cannot: up to ~1e-5 less parcel latency on these networks. Against the
    # same tie-break within 1e-12 of the exact LP optimum the face is no worse to 1e-6.
    assert fast.metrics.parcel_latency_h <= slow.parcel_latency_h * (1 + 1e-4) + 1e-12
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tie_break, "RETRY_RTOLS", (1e-12,))
        z, sol = constrained_tie_break(prob, out.runs[0].z, ctx)
    if sol is not None:
        tight = compute_metrics(prob.scenario, prob.weights, *prob.split(z), gamma=0.0)
        assert fast.metrics.parcel_latency_h <= tight.parcel_latency_h * (1 + 1e-6) + 1e-12
    tb = prob.truck_bounds
    assert tb.violated(fast.x_veh_h, rtol=1e-7).size == 0
    assert np.all(prob.qp.lb_full - 1e-9 <= out.z) and np.all(out.z <= prob.qp.ub_full + 1e-9)
    assert prob.qp.primal_residual(out.z) < 1e-7
    return fast, slow


def test_applies_to_bounded_link_problems_at_gamma_zero():
    prob = _bounded(_star((1, 3)))
    assert prob.truck_bounds is not None and prob.truck_bounds.n_rows == 0
    assert np.isfinite(prob.qp.ub_full[:prob.layout.edges.size]).all()
    assert ExactSocietalOptimum().applies(prob, SolveContext())
    assert not ExactSocietalOptimum().applies(prob, SolveContext(tie_break=False))
    assert not ExactSocietalOptimum().applies(_bounded(_star((1, 3)), gamma=0.3), SolveContext())
    # bounds as rows (the hop-layered path form): not this route
    sc = small_scenario([(0, 1), (0, 2), (2, 1), (1, 3)], n_nodes=4, demand=[0, 0, 0, 5], m=1, formulation="path",
                        max_path_edges=3)
    hop = _bounded(sc, drones=False, path_hessian="hop-layered")
    assert hop.truck_bounds.n_rows > 0 and not ExactSocietalOptimum().applies(hop, SolveContext())


def test_the_bound_moves_trucks_to_the_dearer_road():
    # f0 = (1, 3): unbounded, the 5 budget trucks all take road 1 (ls 1/4 < 3/4); within 3
    # trucks/h it takes 3 and road 2 the other 2: LS = (1 (1 + 3 + 0.5) + 3 (1 + 2 + 1.5)) / 4 = 4.5
    prob = _bounded(_star((1, 3)))
    from bimodal.strategies.exact_societal import least_bounded_societal_latency

    opt, sol = least_bounded_societal_latency(prob)
    assert opt.ls_h == pytest.approx(4.5, rel=1e-12)
    np.testing.assert_allclose(prob.split(opt.z)[0], [3, 2], atol=1e-12)
    assert opt.budget_equality  # the 5 trucks the budget needs, at the marginal cost 3/4
    # road 1 at its bound (a negative reduced cost), its arrivals too; road 2's free
    unit = prob.layout.x_unit_veh_h
    assert not opt.face_free[0] and opt.face_fixed[0] == pytest.approx(3.0 / unit)
    # the duals certify the vertex: stationarity and the gap in the package's convention
    assert sol.dual_residual < 1e-12 * np.abs(prob.qp.q).max() and sol.duality_gap < 1e-9 * abs(sol.objective)
    fast, _ = _assert_exact_and_no_worse(prob)
    np.testing.assert_allclose(fast.x_veh_h, [3, 2], atol=1e-6)
    np.testing.assert_allclose(fast.y_trucks_h, [0, 3, 2], atol=1e-6)


@pytest.mark.parametrize("f0, budget, per_km", [((1, 1), 8.5, 3.0), ((1, 3), 8.5, 3.0), ((1, 3), 4.5, 9.5),
                                                ((1, 1), 4.5, 9.8), ((2, 1), 8.5, 2.5), ((1, 1), 8.5, 2.5)])
def test_bounded_star_agrees_with_direct(f0, budget, per_km):
    prob = _bounded(_star(f0, budget), per_km)
    fast, _ = _assert_exact_and_no_worse(prob)
    assert np.all(fast.x_veh_h <= per_km + 1e-6)


def test_bounded_two_roads_without_drones():
    # tests/strategies/test_strategy_fit_domain.py's two roads: 5 trucks/h, 3 of them direct
    sc = small_scenario([(0, 1), (0, 2), (2, 1)], n_nodes=3, demand=[0, 5, 0], m=1, formulation="link")
    model = _bounded_model(w=(1.0, 0.1, 0.1))
    fast, _ = _assert_exact_and_no_worse(build_problem(sc, model, gamma=0.0, drones=False))
    np.testing.assert_allclose(fast.x_veh_h, [3, 2, 2], atol=1e-6)


def test_the_dispatcher_takes_the_exact_route_where_a_bound_binds():
    sc = _star((1, 3))
    from bimodal.planner import plan

    p = plan(sc, _bounded_model(), gamma=0.0)
    assert p.strategy == "fit-domain (bounded: 1 edge(s) over it unbounded) > exact-societal"
    assert [r.solver for r in p.solver_runs] == ["highs", "clarabel"]  # (the bounded problem's runs)
    np.testing.assert_allclose(p.x_veh_h, [3, 2], atol=1e-6)
    # the bound's value: the first run of the bounded problem has HiGHS's duals
    fd = [lv for lv in p.limits if lv.kind == "fit-domain"]
    assert [lv.binding for lv in fd] == [True]


def test_the_network_route_of_the_face_gives_the_same_plan():
    # the face's QP keeps the free edges' bounds: the network solver may decline it, Clarabel
    # answers; either way the same plan
    prob = _bounded(_star((1, 1)), 2.5)
    a = plan_of(prob, ExactSocietalOptimum().solve(prob, SolveContext(solver="network"), None), SolveContext())
    b = plan_of(prob, ExactSocietalOptimum().solve(prob, SolveContext(), None), SolveContext())
    np.testing.assert_allclose(a.x_veh_h, b.x_veh_h, atol=1e-6)
    assert a.metrics.parcel_latency_h == pytest.approx(b.metrics.parcel_latency_h, rel=1e-7)


def test_where_no_bound_binds_the_plan_is_the_unbounded_one():
    # 15 trucks/h per road (below the 20 in all: bounded), the budget's 5 trucks never reach it
    prob = _bounded(_star((1, 1)), 15.0)
    assert prob.truck_bounds is not None
    out = ExactSocietalOptimum().solve(prob, SolveContext(), None)
    free = solve(prob.truck_bounds.unbounded, SolveContext())
    assert free.strategy == "exact-societal" and free.runs[0].solver == "shortest-paths"
    a, b = plan_of(prob, out, SolveContext()), plan_of(free.problem, free, SolveContext())
    np.testing.assert_allclose(a.x_veh_h, b.x_veh_h, atol=1e-6)
    np.testing.assert_allclose(a.y_trucks_h, b.y_trucks_h, atol=1e-6)
    np.testing.assert_allclose(a.y_trucks_h, [0, 3, 2], atol=1e-5)  # the gamma = 1 split of the 5
    assert a.metrics.societal_latency_h == pytest.approx(b.metrics.societal_latency_h, rel=1e-9)
    assert a.metrics.parcel_latency_h == pytest.approx(b.metrics.parcel_latency_h, rel=1e-7)


@pytest.mark.parametrize("drones, per_km", [(False, 3.0), (True, 2.0)])
def test_an_infeasible_bounded_problem_raises_as_direct_does(drones, per_km):
    # without drones 10 trucks/h to each node over 3-truck roads; with them the budget's 5
    # trucks over two 2-truck roads
    from bimodal.errors import InfeasibleError
    from bimodal.planner import plan

    sc = _star()
    prob = _bounded(sc, per_km, drones=drones)
    with pytest.raises(InfeasibleError, match="reports the problem infeasible") as exact:
        ExactSocietalOptimum().solve(prob, SolveContext(), None)
    with pytest.raises(InfeasibleError, match="reports the problem infeasible") as direct:
        _direct(prob)
    assert str(exact.value).split(": the solver")[0] == str(direct.value).split(": the solver")[0]
    # the fit-domain strategy's answers to it: 'stay' refuses naming fit_domain, 'auto' extrapolates
    with pytest.raises(InfeasibleError) as err:
        plan(sc, _bounded_model(per_km, "stay"), gamma=0.0, drones=drones)
    assert err.value.parameter == "fit_domain"
    p = plan(sc, _bounded_model(per_km), gamma=0.0, drones=drones)
    assert p.strategy.startswith("fit-domain (no plan within the domain: extrapolated on ")


def test_the_lp_is_warm_started_from_the_shortest_path_tree():
    # the unbounded optimum's basis: the dual simplex only repairs the bound it breaks
    from bimodal.strategies.exact_societal import _AT_UPPER, _BASIC, _tree_basis, least_bounded_societal_latency

    prob = _bounded(_star((1, 3)))
    col, row = _tree_basis(prob)
    # both roads basic (the tree), the arrivals at 0 but node 1's (the marginal one, basic);
    # the budget row at its bound; as many basic as rows
    assert col.tolist() == [_BASIC, _BASIC, _BASIC, 0] and row.tolist() == [0, 0, _AT_UPPER]
    assert np.count_nonzero(col == _BASIC) + np.count_nonzero(row == _BASIC) == prob.qp.n_eq + prob.qp.n_ineq
    opt, sol = least_bounded_societal_latency(prob)
    assert "dual simplex from the shortest-path tree's basis" in sol.backend_status
    assert sol.iterations <= 2
    np.testing.assert_allclose(prob.split(opt.z)[0], [3, 2], atol=1e-12)


@pytest.mark.parametrize("warm", ["fails", "infeasible"])
def test_the_cold_lp_answers_where_the_warm_start_does_not(monkeypatch, warm):
    import bimodal.strategies.exact_societal as es

    def broken(problem, scale):
        if warm == "fails":
            return None
        return es._Vertex("infeasible", None, np.zeros(0), np.zeros(0), np.zeros(0), 0, "(told infeasible)")

    monkeypatch.setattr(es, "_warm_vertex", broken)
    prob = _bounded(_star((1, 3)))
    opt, sol = es.least_bounded_societal_latency(prob)
    assert "HiGHS Status 7: Optimal" in sol.backend_status and "tree" not in sol.backend_status
    np.testing.assert_allclose(prob.split(opt.z)[0], [3, 2], atol=1e-9)
    fast, _ = _assert_exact_and_no_worse(prob)
    np.testing.assert_allclose(fast.y_trucks_h, [0, 3, 2], atol=1e-6)


@pytest.mark.parametrize("how", ["iteration limit", "raises"])
def test_a_failing_highs_declines_to_the_next_strategies(monkeypatch, how):
    import types

    import scipy.optimize

    import bimodal.strategies.exact_societal as es

    def broken(*args, **kwargs):
        if how == "raises":
            raise ValueError("broken")
        return types.SimpleNamespace(status=1, x=None, nit=7, message="iteration limit")

    monkeypatch.setattr(es, "_warm_vertex", lambda problem, scale: None)
    monkeypatch.setattr(scipy.optimize, "linprog", broken)  # (exact_societal imports it where it calls it)
    prob = _bounded(_star((1, 3)))
    assert ExactSocietalOptimum().solve(prob, SolveContext(), None) is None
    out = solve(prob, SolveContext())
    assert out.strategy == "fit-domain (bounded: 1 edge(s) over it unbounded) > direct + constrained tie-break"
    np.testing.assert_allclose(prob.split(out.z)[0], [3, 2], atol=1e-5)


def test_bounded_random_networks_agree_with_direct():
    # seeded random networks with bounds of a random fraction of all trucks per km: the
    # exact route's societal latency is direct's, its parcel latency no worse
    from bimodal.errors import InfeasibleError
    from conftest import with_domain
    from test_network_solver import _random_instance

    rng = np.random.default_rng(20261215)
    binding = infeasible = compared = 0
    for _ in range(120):
        sc, model = _random_instance(rng)
        total = float((sc.demand_parcels_h / sc.parcels_per_truck).sum())
        model = with_domain(model, max_total_flow_veh_h=1e9, max_truck_flow_veh_h=float(rng.uniform(0.02, 0.5)) * total)
        drones = bool(rng.random() < 0.8)
        try:
            prob = build_problem(sc, model, gamma=0.0, drones=drones, formulation="link")
        except InfeasibleError:
            continue
        if prob.truck_bounds is None or not ExactSocietalOptimum().applies(prob, SolveContext()):
            continue
        try:
            ExactSocietalOptimum().solve(prob, SolveContext(), None)
        except InfeasibleError:
            with pytest.raises(InfeasibleError):
                _direct(prob)
            infeasible += 1
            continue
        _assert_exact_and_no_worse(prob)
        compared += 1
        free = solve(prob.truck_bounds.unbounded, SolveContext())
        binding += prob.truck_bounds.violated(free.problem.split(free.z)[0]).size > 0
    assert compared >= 30 and binding >= 15 and infeasible >= 3, (compared, binding, infeasible)


def test_the_bounded_face_tie_break_goes_to_the_network_solver_and_agrees_with_clarabel():
    # the face's QP keeps the fit domain's bounds on its free edges: the one-hub network
    # solver takes them (solve_link_qp), and its tie-break equals Clarabel's on the same face
    from bimodal.errors import InfeasibleError
    from conftest import with_domain
    from test_network_solver import _random_instance

    rng = np.random.default_rng(20261217)
    by_network = bounded_free = 0
    for _ in range(80):
        sc, model = _random_instance(rng)
        total = float((sc.demand_parcels_h / sc.parcels_per_truck).sum())
        model = with_domain(model, max_total_flow_veh_h=1e9, max_truck_flow_veh_h=float(rng.uniform(0.05, 0.5)) * total)
        try:
            prob = build_problem(sc, model, gamma=0.0, drones=True, formulation="link")
            if prob.truck_bounds is None or not ExactSocietalOptimum().applies(prob, SolveContext()):
                continue
            ours = ExactSocietalOptimum().solve(prob, SolveContext(solver="network"), None)
            ref = ExactSocietalOptimum().solve(prob, SolveContext(solver="clarabel"), None)
        except InfeasibleError:
            continue
        if ours is None or ref is None or len(ours.runs) < 2:
            continue
        if ours.runs[1].solver != "network":
            continue
        by_network += 1
        lay = prob.layout
        free_edges = np.flatnonzero(lay.x_of_z.T @ np.ones(sc.network.n_edges) > 0)
        ub = prob.qp.ub_full
        bounded_free += bool(np.isfinite(ub[free_edges]).any())
        a = compute_metrics(sc, prob.weights, *prob.split(ours.z), gamma=0.0)
        b = compute_metrics(sc, prob.weights, *prob.split(ref.z), gamma=0.0)
        assert a.societal_latency_h == pytest.approx(b.societal_latency_h, rel=1e-9)
        assert a.parcel_latency_h == pytest.approx(b.parcel_latency_h, rel=1e-6, abs=1e-12)
        assert np.all(ours.z <= ub + 1e-9)
    assert by_network >= 20 and bounded_free >= 20, (by_network, bounded_free)


# ---------------------------------------------------------------------------- several hubs
# The several-hub link form (SPEC section 8, HubLinkLayout): at gamma = 0 an LP over the
# conservation and demand rows, the payload, drone-fleet and budget inequality rows and the
# truck fleets' bounds on t (with the fit domain's truck bounds on the edges, or not), solved
# by HiGHS; its face pins every inequality row with a nonzero multiplier.
def _hub_problem(doc, model, drones):
    from bimodal.layouts.hubs import HubLinkLayout
    from bimodal.scenario import scenario_from_dict

    sc = scenario_from_dict(doc, source=f"{doc['name']}.toml")
    prob = build_problem(sc, model, gamma=0.0, drones=drones, formulation="link")
    return prob if isinstance(prob.layout, HubLinkLayout) else None


def _binding_kinds(prob, opt):
    """Which limits the exact face pins: inequality rows among ``opt.binding_rows``, truck
    fleets fixed at their bound."""
    rows, out = prob.layout.rows, set()
    if rows.budget is not None and rows.budget in opt.binding_rows:
        out.add("budget")
    if np.isin(rows.drone_fleet, opt.binding_rows).any():
        out.add("drone fleet")
    if np.isin(rows.payload, opt.binding_rows).any():
        out.add("payload")
    t = rows.truck_fleet_var
    if t.size and np.any(~opt.face_free[t] & (opt.face_fixed[t] == prob.qp.ub_full[t])):
        out.add("truck fleet")
    return out


def _hub_metrics(prob, z):
    """The metrics of z with its drone parcels (several hubs: LA over the drone edges)."""
    return compute_metrics(prob.scenario, prob.latency, *prob.split(z), gamma=0.0,
                           drone_parcels_h=prob.layout.drone_flows(z))


def _assert_hub_exact_and_no_worse(prob, ctx=None):
    """The exact route on a several-hub gamma = 0 problem against direct + constrained
    tie-break (Clarabel): the same societal latency, parcel latency no worse (as
    :func:`_assert_exact_and_no_worse`), every row and bound kept, the result on the LP's
    face. Returns the limits the face pins (:func:`_binding_kinds`)."""
    from bimodal.strategies.exact_societal import least_societal_latency_by_lp

    ctx = ctx or SolveContext()
    assert ExactSocietalOptimum().applies(prob, ctx)
    out = ExactSocietalOptimum().solve(prob, ctx, inner=None)
    assert out is not None and out.strategy == "exact-societal" and out.tie_broken and out.problem is prob
    assert out.runs[0].solver == "highs" and out.runs[0].status == "optimal"
    direct = _direct(prob, ctx)
    fast, slow = _hub_metrics(prob, out.z), _hub_metrics(prob, direct.z)
    assert fast.societal_latency_h <= _hub_metrics(prob, out.runs[0].z).societal_latency_h * (1 + 1e-9)
    kinds = set()
    if direct.runs[0].primal_residual <= 1e-7:
        assert fast.societal_latency_h == pytest.approx(slow.societal_latency_h, rel=1e-7)
        # (see _assert_exact_and_no_worse: the constrained tie-break may spend 1e-9 of LS; and
        # Clarabel's flows may be a hair below 0, its parcel latency too where drones take all)
        assert fast.parcel_latency_h <= slow.parcel_latency_h * (1 + 1e-4) + 1e-9
    else:
        # Clarabel's optimum breaks a row by more than that (met on one seeded operation, a
        # payload row by 2.6e-6: its LS 1.5e-6 below the true optimum): against the LP's
        # optimum by HiGHS's dual simplex instead
        import scipy.optimize

        qp = prob.qp
        lp = scipy.optimize.linprog(qp.q, A_ub=qp.A_ineq, b_ub=qp.b_ineq, A_eq=qp.A_eq, b_eq=qp.b_eq,
                                    bounds=np.column_stack([qp.lb_full, qp.ub_full]), method="highs-ds")
        assert lp.status == 0
        assert qp.objective(out.z) == pytest.approx(lp.fun + qp.constant, rel=1e-9)
        kinds.add("direct inaccurate")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tie_break, "RETRY_RTOLS", (1e-12,))
        z, sol = constrained_tie_break(prob, out.runs[0].z, ctx)
    if sol is not None:
        assert fast.parcel_latency_h <= _hub_metrics(prob, z).parcel_latency_h * (1 + 1e-6) + 1e-9
    # every row and bound (the fleets' and the fit domain's too)
    qp = prob.qp
    assert np.all(qp.lb_full - 1e-9 <= out.z) and np.all(out.z <= qp.ub_full + 1e-9)
    assert qp.primal_residual(out.z) < 1e-7
    if qp.n_ineq:
        assert np.all(qp.A_ineq @ out.z <= qp.b_ineq + 1e-7 * np.maximum(1.0, np.abs(qp.b_ineq)))
    if prob.truck_bounds is not None:
        assert prob.truck_bounds.violated(prob.split(out.z)[0], rtol=1e-7).size == 0
    # on the face: fixed where the duals fix, the pinned rows at equality
    opt, _ = least_societal_latency_by_lp(prob)
    np.testing.assert_allclose(out.z[~opt.face_free], opt.face_fixed[~opt.face_free], rtol=1e-7, atol=1e-9)
    r = opt.binding_rows
    if r.size:
        np.testing.assert_allclose(qp.A_ineq[r] @ out.z, qp.b_ineq[r], rtol=1e-7, atol=1e-7)
    return kinds | _binding_kinds(prob, opt)


@pytest.mark.parametrize("use", ["extrapolate", None])
@pytest.mark.parametrize("drones", [True, False])
def test_several_hubs_on_sioux_falls_agree_with_direct(use, drones):
    # sioux-falls-hubs at gamma 0: the default model (its truck bounds on z bind on one edge)
    # and without the bounds; the truck fleet binds, with drones both drone fleets too
    from bimodal.latency import default_latency_model
    from bimodal.layouts.hubs import HubLinkLayout

    prob = build_problem(load_scenario("sioux-falls-hubs"), default_latency_model().with_fit_domain(use), gamma=0.0,
                         drones=drones, formulation="link")
    assert isinstance(prob.layout, HubLinkLayout) and prob.qp.P.count_nonzero() == 0
    assert (prob.truck_bounds is None) is (use == "extrapolate")
    kinds = _assert_hub_exact_and_no_worse(prob)
    assert "truck fleet" in kinds and (("drone fleet" in kinds) is drones), kinds


def test_several_hubs_dispatch_to_the_exact_route():
    from bimodal.latency import default_latency_model
    from bimodal.planner import plan

    sc = load_scenario("sioux-falls-hubs")
    model = default_latency_model()
    p = plan(sc, model.with_fit_domain("extrapolate"), gamma=0.0, drones=True, formulation="link")
    assert p.strategy == "exact-societal" and [r.solver for r in p.solver_runs] == ["highs", "clarabel"]
    # the bounded problem and its unbounded relaxation both by the exact route
    p = plan(sc, model, gamma=0.0, drones=True, formulation="link")
    assert p.strategy == "fit-domain (bounded: 1 edge(s) over it unbounded) > exact-societal"
    # the limits' values from HiGHS's duals: those of direct's (Clarabel's) here
    prob = build_problem(sc, model, gamma=0.0, drones=True, formulation="link")
    ref = plan_of(prob, _direct(prob), SolveContext())
    assert [(v.kind, v.node, v.binding) for v in p.limits] == [(v.kind, v.node, v.binding) for v in ref.limits]
    for u, v in zip(p.limits, ref.limits):
        assert u.value_min_per_unit == pytest.approx(v.value_min_per_unit, rel=1e-5, abs=1e-12)


def test_several_hubs_applies_only_at_gamma_zero_with_the_tie_break():
    from bimodal.latency import default_latency_model

    sc = load_scenario("sioux-falls-hubs")
    for model in (default_latency_model(), default_latency_model().with_fit_domain("extrapolate")):
        prob = build_problem(sc, model, gamma=0.0, drones=True, formulation="link")
        assert ExactSocietalOptimum().applies(prob, SolveContext())
        assert not ExactSocietalOptimum().applies(prob, SolveContext(tie_break=False))
        assert not ExactSocietalOptimum().applies(prob.with_gamma(0.5), SolveContext())
    # the path form of several hubs is not this route
    prob = build_problem(sc, default_latency_model().with_fit_domain("extrapolate"), gamma=0.0, drones=True,
                         formulation="path")
    assert not ExactSocietalOptimum().applies(prob, SolveContext())


def test_several_hubs_with_a_quadratic_term_are_declined():
    # (P is zero at gamma = 0 in the link form; the check is made, not assumed)
    import dataclasses

    from bimodal.latency import default_latency_model
    from bimodal.strategies.exact_societal import least_societal_latency_by_lp

    prob = build_problem(load_scenario("sioux-falls-hubs"), default_latency_model().with_fit_domain("extrapolate"),
                         gamma=0.0, drones=True, formulation="link")
    curved = dataclasses.replace(prob, qp=dataclasses.replace(prob.qp, P=prob.with_gamma(0.5).qp.P))
    assert not ExactSocietalOptimum().applies(curved, SolveContext())
    with pytest.raises(InputError, match="least_societal_latency_by_lp needs") as info:
        least_societal_latency_by_lp(curved)
    assert info.value.parameter == "problem"


def test_several_hubs_random_operations_agree_with_direct():
    # seeded random several-hub operations (tests/strategies/test_network_hubs.py's: fleets,
    # payload shares, budgets, drone-only nodes), drones on and off, with and without the fit
    # domain's truck bounds: the exact route's societal latency is direct's, its parcel
    # latency no worse; the limits that bind on the face include every kind
    from bimodal.errors import InfeasibleError
    from conftest import with_domain
    from test_network_hubs import MODEL, _random_doc

    from collections import Counter

    rng = np.random.default_rng(20261218)
    seen: Counter[str] = Counter()
    compared = bounded = infeasible = inaccurate = 0
    for seed in range(100):
        doc = _random_doc(seed)
        drones = bool(rng.random() < 0.75)
        if rng.random() < 0.3:
            # drones dearer than trucks and a budget between all-truck and all-drone: the
            # budget forces trucks, which cost societal latency (it binds at gamma 0)
            parcels = sum(doc["demand"]["parcels_h"].values())
            m = doc["costs"]["parcels_per_truck"]
            doc["costs"].update(drone_usd_h=2.0, budget_usd_h=float(rng.uniform(1.1, 1.9)) * parcels * min(1.0 / m, 2.0))
            for hub in doc["hubs"]:
                hub.pop("drone_usd_h", None)
                hub.pop("truck_usd_h", None)
        model = MODEL
        if rng.random() < 0.4:
            total = sum(doc["demand"]["parcels_h"].values()) / doc["costs"]["parcels_per_truck"]
            model = with_domain(MODEL, max_total_flow_veh_h=1e9, max_truck_flow_veh_h=float(rng.uniform(0.1, 0.6)) * total)
        try:
            prob = _hub_problem(doc, model, drones)
        except InfeasibleError:
            continue
        if prob is None:
            continue
        try:
            ExactSocietalOptimum().solve(prob, SolveContext(), None)
        except InfeasibleError as err:
            assert "reports the problem infeasible" in str(err)
            with pytest.raises(InfeasibleError):
                _direct(prob)
            infeasible += 1
            continue
        try:
            kinds = _assert_hub_exact_and_no_worse(prob)
        except AssertionError as e:
            raise AssertionError(f"seed {seed} (drones {drones}): {e}") from e
        seen.update(kinds)
        compared += 1
        bounded += prob.truck_bounds is not None
        inaccurate += "direct inaccurate" in kinds
    assert compared >= 60 and bounded >= 20 and infeasible >= 5 and inaccurate <= 0.1 * compared, \
        (compared, bounded, infeasible, inaccurate)
    # (74 compared, 30 bounded, 9 infeasible; the face pins the budget in 17, payload shares in
    # 16, a truck fleet in 4 and drone fleets in 4)
    assert seen["budget"] >= 10 and seen["payload"] >= 10 and seen["truck fleet"] >= 3 and seen["drone fleet"] >= 3, \
        seen


@pytest.mark.parametrize("how", ["fails", "not optimal"])
def test_several_hubs_decline_to_direct_where_highs_fails(monkeypatch, how):
    import bimodal.strategies.exact_societal as es
    from bimodal.latency import default_latency_model

    def broken(qp, scale):
        if how == "fails":
            return None
        return es._Vertex("error", None, np.zeros(0), np.zeros(0), np.zeros(0), 7, "iteration limit")

    monkeypatch.setattr(es, "_cold_vertex", broken)
    monkeypatch.setattr(es, "_hub_vertex", lambda problem, scale: None if how == "fails" else broken(None, scale))
    prob = build_problem(load_scenario("sioux-falls-hubs"), default_latency_model().with_fit_domain("extrapolate"),
                         gamma=0.0, drones=True, formulation="link")
    assert ExactSocietalOptimum().applies(prob, SolveContext())
    assert ExactSocietalOptimum().solve(prob, SolveContext(), None) is None
    out = solve(prob, SolveContext())
    assert out.strategy == "direct + constrained tie-break"


def test_an_infeasible_several_hub_problem_raises_as_direct_does():
    # three hubs with cheap drones but drone fleets of 0.5 parcels/h, and a budget 5% above the
    # all-drone cost (the least any plan needs, as the build sees it): the fleets leave the
    # parcels to dearer trucks, which the budget cannot pay; only the solve finds that
    from bimodal.errors import InfeasibleError
    from test_network_hubs import MODEL, _random_doc

    doc = _random_doc(0)
    doc["costs"].update(truck_usd_h=1.0, drone_usd_h=0.1, parcels_per_truck=1.0, budget_usd_h=1e6)
    for hub in doc["hubs"]:
        for key in ("drone_usd_h", "truck_usd_h", "truck_fleet_trucks_h"):
            hub.pop(key, None)
        hub["drone_fleet_parcels_h"] = 0.5
    assert len(doc["hubs"]) == 3
    doc["costs"]["budget_usd_h"] = 1.05 * _hub_problem(doc, MODEL, True).cheapest_budget_usd_h
    prob = _hub_problem(doc, MODEL, True)
    assert prob is not None and ExactSocietalOptimum().applies(prob, SolveContext())
    with pytest.raises(InfeasibleError, match="reports the problem infeasible") as exact:
        ExactSocietalOptimum().solve(prob, SolveContext(), None)
    with pytest.raises(InfeasibleError, match="reports the problem infeasible") as direct:
        _direct(prob)
    assert str(exact.value).split(": the solver")[0] == str(direct.value).split(": the solver")[0]
    # with room in the budget the same operation is solved by the exact route
    doc["costs"]["budget_usd_h"] = 1e6
    _assert_hub_exact_and_no_worse(_hub_problem(doc, MODEL, True))


def test_one_hub_binding_rows_are_the_budget_row():
    # one hub: the budget is the only inequality row; where it binds on the face it is row 0
    prob = _prob(_star((1, 3)))
    opt = least_societal_latency(prob)
    assert opt.budget_equality and opt.binding_rows.tolist() == [0]
    assert least_societal_latency(_prob(_star(budget=10.0))).binding_rows.size == 0
    from bimodal.strategies.exact_societal import least_bounded_societal_latency

    bounded, _ = least_bounded_societal_latency(_bounded(_star((1, 3))))
    assert bounded.budget_equality and bounded.binding_rows.tolist() == [0]


def test_the_bounded_several_hub_lp_starts_from_the_unbounded_problems_basis(monkeypatch):
    # the fit-domain strategy solves the unbounded problem first: its LP's optimal basis is
    # the bounded LP's dual simplex start; the same optimum as a cold solve, fewer iterations
    import bimodal.strategies.exact_societal as es
    from bimodal.latency import default_latency_model
    from bimodal.strategies.exact_societal import least_societal_latency_by_lp

    prob = build_problem(load_scenario("sioux-falls-hubs"), default_latency_model(), gamma=0.0, drones=True,
                         formulation="link")
    cold_opt, cold = least_societal_latency_by_lp(prob)
    assert "interior point and crossover" in cold.backend_status
    free = prob.truck_bounds.unbounded
    least_societal_latency_by_lp(free)
    assert free in es._LP_BASES
    opt, sol = least_societal_latency_by_lp(prob)
    assert "dual simplex from the unbounded problem's basis" in sol.backend_status
    assert sol.iterations < cold.iterations
    assert sol.objective == pytest.approx(cold.objective, rel=1e-12)
    np.testing.assert_array_equal(opt.binding_rows, cold_opt.binding_rows)
    # through the dispatcher: both problems by the exact route, the bounded one warm
    p = plan_of(prob, solve(prob, SolveContext()), SolveContext())
    assert "dual simplex from the unbounded problem's basis" in p.solver_runs[0].backend_status
    # a basis HiGHS refuses (or that fails): the cold solve answers
    real = es._highs_vertex
    monkeypatch.setattr(es, "_highs_vertex", lambda qp, scale, options, basis, how:
                        None if basis is not None else real(qp, scale, options, basis, how))
    opt2, sol2 = least_societal_latency_by_lp(prob)
    assert "interior point and crossover" in sol2.backend_status
    assert sol2.objective == pytest.approx(cold.objective, rel=1e-12)
