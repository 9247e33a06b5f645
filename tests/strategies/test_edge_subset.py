"""Tests of bimodal.strategies.edge_subset: the link form over a subset of edges, certified optimal.

The two-route network: 40 parcels/h to node 1 (m = 1), either on e0: 0 -> 1 (1 km) or on
the detour e1: 0 -> 2, e2: 2 -> 1 (0.6 km each); w = (1, 0.5, 0.01) per km, f0 = 1, drones
30 h away (so every parcel goes by truck). The free-flow tree takes e0 (1 < 1.2 h).

At gamma = 1 a truck on e0 with a trucks there costs marginally 1.01 + 1.02 a, on the detour
with b trucks 1.2 (1.01 + 1.02 b); equal at a + b = 40: b = 40.598 / 2.244.
"""

from __future__ import annotations

import numpy as np
import pytest

from bimodal.planner import plan, solve_problem
from bimodal.problem import build_problem
from bimodal.scenario import load_scenario
from bimodal.solvers import solve_qp
from bimodal.strategies import SolveContext, WarmStart, solve
from bimodal.strategies.edge_subset import CERTIFICATE_RTOL, EdgeSubset, solve_on_edges

from conftest import check_plan, small_scenario, test_model, unit_model

W = (1.0, 0.5, 0.01)
B_STAR = 40.598 / 2.244


def _two_routes(**kw):
    args = dict(n_nodes=3, demand=[0, 40, 0], length_km=[1, 0.6, 0.6], m=1, truck_usd_h=0.2, drone_usd_h=0.5,
                budget_usd_h=14.0, drone_km=[0, 30, 0])
    args.update(kw)
    return small_scenario([(0, 1), (0, 2), (2, 1)], **args)


def _prob(gamma=1.0, **kw):
    return build_problem(_two_routes(), unit_model(W), gamma=gamma, **kw)


def _ctx(hint):
    return SolveContext(warm=WarmStart(edge_hint=hint))


TREE_ONLY = np.zeros(3, dtype=bool)


# ---------------------------------------------------------------------------- applies
def test_applies_only_with_an_edge_hint():
    prob = _prob()
    s = EdgeSubset()
    assert s.name == "edge-subset"
    assert not s.applies(prob, SolveContext())
    assert not s.applies(prob, SolveContext(warm=WarmStart()))
    assert not s.applies(prob, SolveContext(warm=WarmStart(reuse_workspace=True)))
    assert s.applies(prob, _ctx(TREE_ONLY))
    assert s.applies(prob, _ctx(np.ones(3)))


# ---------------------------------------------------------------------------- the certificate
def test_the_tree_alone_fails_the_certificate_and_one_more_round_passes():
    prob = _prob()
    assert solve_on_edges(prob, TREE_ONLY, SolveContext(), max_rounds=1) is None
    sol = solve_on_edges(prob, TREE_ONLY, SolveContext(), max_rounds=2)
    assert sol is not None and sol.z.size == prob.qp.n
    x = prob.layout.x_of_z @ sol.z
    np.testing.assert_allclose(x, [40 - B_STAR, B_STAR, B_STAR], rtol=1e-6)
    full = solve_qp(prob.qp, "clarabel")
    assert sol.objective == pytest.approx(full.objective, rel=1e-9)
    assert sol.objective == pytest.approx(prob.qp.objective(sol.z), rel=1e-15)
    assert sol.primal_residual == pytest.approx(prob.qp.primal_residual(sol.z))
    # the restricted QP's equality and bound multipliers are not the full problem's: not reported
    assert sol.dual_eq is None and sol.dual_bounds is None
    assert sol.dual_ineq is None or sol.dual_ineq.shape == (prob.qp.n_ineq,)


def test_a_hint_with_the_detour_passes_at_once():
    prob = _prob()
    sol = solve_on_edges(prob, np.array([True, True, True]), SolveContext(), max_rounds=1)
    assert sol is not None
    np.testing.assert_allclose(prob.layout.x_of_z @ sol.z, [40 - B_STAR, B_STAR, B_STAR], rtol=1e-6)


def test_flows_of_a_neighbour_add_their_cheapest_marginal_routes():
    # the previous gamma's flows already split: their marginal costs put the detour in
    prev = plan(_two_routes(), unit_model(W), gamma=0.8)
    assert prev.x_veh_h[1] > 1
    prob = _prob()
    sol = solve_on_edges(prob, prev.x_veh_h, SolveContext(), max_rounds=1)
    assert sol is not None
    np.testing.assert_allclose(prob.layout.x_of_z @ sol.z, [40 - B_STAR, B_STAR, B_STAR], rtol=1e-6)


def test_a_neighbour_on_the_tree_only_still_gets_certified():
    prob = _prob()
    hint = np.array([40.0, 0.0, 0.0])  # everything on e0: its marginal routes include the detour
    sol = solve_on_edges(prob, hint, SolveContext(), max_rounds=2)
    assert sol is not None
    assert prob.qp.objective(sol.z) == pytest.approx(solve_qp(prob.qp, "clarabel").objective, rel=1e-9)


@pytest.mark.parametrize("how, gamma", [(dict(drones=False), 1.0), (dict(), 0.0),
                                        (dict(formulation="path", path_hessian="lifted"), 1.0),
                                        (dict(formulation="path", path_hessian="hop-layered"), 1.0)])
def test_declines_where_the_certificate_does_not_hold(how, gamma):
    prob = _prob(gamma=gamma, **how)
    assert solve_on_edges(prob, np.ones(3, bool), SolveContext()) is None
    assert EdgeSubset().solve(prob, _ctx(np.ones(3, bool)), inner=None) is None


def test_certificate_tolerance():
    assert CERTIFICATE_RTOL == 1e-7


# ---------------------------------------------------------------------------- the strategy and the dispatcher
def test_solve_returns_the_full_problems_solution():
    prob = _prob()
    out = EdgeSubset().solve(prob, _ctx(TREE_ONLY), inner=None)
    assert out.strategy == "edge-subset" and len(out.runs) == 1 and not out.tie_broken and out.problem is prob
    np.testing.assert_allclose(prob.layout.x_of_z @ out.z, [40 - B_STAR, B_STAR, B_STAR], rtol=1e-6)


def test_dispatcher_uses_it_with_a_hint():
    p = solve_problem(_prob(), edge_hint=TREE_ONLY)
    assert p.strategy == "edge-subset" and len(p.solver_runs) == 1
    np.testing.assert_allclose(p.x_veh_h, [40 - B_STAR, B_STAR, B_STAR], rtol=1e-6)


@pytest.mark.parametrize("how", [dict(drones=False), dict(formulation="path", path_hessian="lifted")])
def test_a_declined_problem_goes_to_direct(how):
    # the hint rules the workspace strategy out, so the next strategy is direct
    prob = _prob(**how)
    out = solve(prob, _ctx(np.ones(3, bool)))
    assert out.strategy == "direct"
    full = solve(prob, SolveContext())
    assert prob.qp.objective(out.z) == pytest.approx(prob.qp.objective(full.z), rel=1e-9)


def test_a_failed_certificate_goes_to_direct(monkeypatch):
    import bimodal.strategies.edge_subset as mod

    calls = []

    def one_round(problem, hint, ctx, max_rounds=4):
        calls.append(max_rounds)
        return solve_on_edges(problem, hint, ctx, max_rounds=1)

    monkeypatch.setattr(mod, "solve_on_edges", one_round)
    out = solve(_prob(), _ctx(TREE_ONLY))
    assert calls == [4] and out.strategy == "direct"
    np.testing.assert_allclose(_prob().layout.x_of_z @ out.z, [40 - B_STAR, B_STAR, B_STAR], rtol=1e-6)


def test_gamma_zero_with_a_hint_is_exact_societal_first():
    out = solve(_prob(gamma=0.0), _ctx(TREE_ONLY))
    assert out.strategy == "exact-societal"


def test_hints_on_edges_trucks_cannot_use_are_ignored():
    # 2 -> 0 enters the hub: a hint on it changes nothing
    sc = small_scenario([(0, 1), (0, 2), (2, 1), (2, 0)], n_nodes=3, demand=[0, 40, 0],
                        length_km=[1, 0.6, 0.6, 1], m=1, truck_usd_h=0.2, budget_usd_h=14.0, drone_km=[0, 30, 0])
    prob = build_problem(sc, unit_model(W), gamma=1.0)
    a = solve_on_edges(prob, np.array([True, True, True, True]), SolveContext(), max_rounds=1)
    b = solve_on_edges(prob, np.array([True, True, True, False]), SolveContext(), max_rounds=1)
    np.testing.assert_allclose(a.z, b.z, atol=1e-9)


# ---------------------------------------------------------------------------- moved from test_city_scale.py
@pytest.fixture(scope="module")
def chicago_sketch(networks_dir):
    return load_scenario("chicago-sketch", data_dir=networks_dir)


@pytest.mark.parametrize("hint", ["previous", "tree-only"])
def test_edge_subset_solve_is_proved_optimal_for_all_edges(chicago_sketch, hint):
    sc = chicago_sketch
    prev = plan(sc, test_model(), gamma=0.4)
    prob = build_problem(sc, test_model(), gamma=0.6)
    full = solve_qp(prob.qp, "clarabel")
    h = prev.x_veh_h if hint == "previous" else np.zeros(sc.network.n_edges, bool)
    sub = solve_on_edges(prob, h, SolveContext(), max_rounds=20)
    assert sub is not None  # proved optimal after adding the cheaper routes
    assert sub.objective == pytest.approx(full.objective, rel=1e-7)
    x_full = prob.layout.x_of_z @ full.z
    np.testing.assert_allclose(prob.layout.x_of_z @ sub.z, x_full, atol=1e-4 * x_full.max())
    # a subset that misses the optimum is not accepted: one round on a bare tree fails the check
    if hint == "tree-only":
        assert solve_on_edges(prob, h, SolveContext(), max_rounds=1) is None
    p = solve_problem(prob, edge_hint=h)
    check_plan(p)
