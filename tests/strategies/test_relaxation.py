"""Tests of bimodal.strategies.relaxation: P_K through its link relaxation, certified or not.

Not certified: the "long direct road" network, K = 2, demand only at node 3::

    e0: 0 -> 3 (10 km)    e1: 0 -> 1    e2: 1 -> 2    e3: 2 -> 3 (1 km each)

Node 3 is in reach of P_2 by e0 alone, but its cheapest route has 3 edges. With
w = (1, 0.1, 0.1) per km and f0 = 1, a 1 km edge carrying x trucks takes 1.1 + 0.2 x hours:
the link optimum sends all 5 trucks over the 3 short edges (marginal cost 3 (1.1 + 0.4 * 5)
= 9.3 < 11 on e0), so its paths are longer than K; the path form P_2 must use e0:
at gamma = 1, L = 10 (1.1 + 0.2 * 5) = 21 h (and the link form's 3 (1.1 + 0.2 * 5) = 6.3 h).
"""

from __future__ import annotations

import numpy as np
import pytest

from bimodal.formulation import AllPaths, KShortestPaths
from bimodal.layouts import HopLayout, LinkLayout
from bimodal.planner import plan_of, solve_problem
from bimodal.problem import build_problem
from bimodal.strategies import SolveContext, Solved, WarmStart, solve, strategy_names
from bimodal.strategies.relaxation import LinkRelaxation

from conftest import small_scenario, unit_model

W = (1.0, 0.1, 0.1)


def _long_road(**kw):
    args = dict(n_nodes=4, demand=[0, 0, 0, 5], length_km=[10, 1, 1, 1], m=1, truck_usd_h=0.2, drone_usd_h=0.5,
                budget_usd_h=100, drone_km=[0, 0, 0, 100], formulation="path", max_path_edges=2)
    args.update(kw)
    return small_scenario([(0, 3), (0, 1), (1, 2), (2, 3)], **args)


def _star(**kw):
    # hub 0 with roads 0->1 and 0->2: every link route is a path of one edge (always certified)
    args = dict(n_nodes=3, demand=[0, 10, 10], m=1, truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=8.5,
                drone_km=[0, 5.5, 3.5], formulation="path", max_path_edges=2)
    args.update(kw)
    return small_scenario([(0, 1), (0, 2)], **args)


# ---------------------------------------------------------------------------- applies
@pytest.mark.parametrize("how, applies", [
    (dict(), True),                                          # P_K written AUTO: its link relaxation
    (dict(formulation="link"), False),
    (dict(path_hessian="hop-layered"), False),
    (dict(path_hessian="lifted"), False),
    (dict(path_hessian="explicit"), False),
    (dict(k_shortest=2), False),
    (dict(formulation=AllPaths(2), layout=LinkLayout), True),
    (dict(formulation=KShortestPaths(2), layout=LinkLayout), False),  # a relaxation, but not of P_K
])
def test_applies_only_to_the_relaxation_of_P_K(how, applies):
    prob = build_problem(_star(), unit_model(W), gamma=0.5, **how)
    assert LinkRelaxation().applies(prob, SolveContext()) is applies
    assert LinkRelaxation.name == "link-relaxation"


# ---------------------------------------------------------------------------- certified
@pytest.mark.parametrize("gamma, inner, runs", [(0.5, "direct", 1), (0.0, "exact-societal", 2)])
def test_certified_keeps_the_link_solution(gamma, inner, runs):
    prob = build_problem(_star(), unit_model(W), gamma=gamma)
    out = solve(prob, SolveContext())
    assert out.strategy == f"link-relaxation (certified) > {inner}"
    assert out.problem is prob and out.problem.is_relaxation
    assert out.flows is not None and out.flows.path_flows.paths.lengths().max() <= 2
    assert len(out.runs) == runs and out.tie_broken is (gamma == 0.0)
    assert out.extra_build_seconds == 0.0
    p = plan_of(prob, out, SolveContext())
    assert p.formulation == "path" and p.strategy == out.strategy and p.n_paths == 2


def test_certified_equals_the_path_variables():
    sc = _star()
    a = solve_problem(build_problem(sc, unit_model(W), gamma=1.0))
    b = solve_problem(build_problem(sc, unit_model(W), gamma=1.0, path_hessian="lifted"))
    assert a.strategy.startswith("link-relaxation (certified)") and b.strategy == "direct"
    assert a.metrics.objective_h == pytest.approx(b.metrics.objective_h, rel=1e-7)


# ---------------------------------------------------------------------------- not certified
@pytest.mark.parametrize("drones", [True, False])
def test_not_certified_falls_back_to_the_hop_layered_qp(drones):
    sc = _long_road()
    model = unit_model(W)
    prob = build_problem(sc, model, gamma=1.0, drones=drones)
    assert prob.is_relaxation
    out = solve(prob, SolveContext())
    assert "(not certified) > hop-layered" in out.strategy
    assert out.strategy == "link-relaxation (not certified) > hop-layered > direct"
    assert isinstance(out.problem.layout, HopLayout) and not out.problem.is_relaxation
    assert out.extra_build_seconds > 0.0 and len(out.runs) == 1 and out.flows is None
    p = plan_of(prob, out, SolveContext())
    assert p.path_flows.paths.lengths().max() <= 2
    np.testing.assert_allclose(p.x_veh_h, [5, 0, 0, 0], atol=1e-6)
    assert p.metrics.parcel_latency_h == pytest.approx(21.0, rel=1e-7)
    assert p.build_seconds >= prob.build_seconds + out.extra_build_seconds - 1e-12
    lifted = solve_problem(build_problem(sc, model, gamma=1.0, drones=drones, path_hessian="lifted"))
    assert p.metrics.objective_h == pytest.approx(lifted.metrics.objective_h, rel=1e-7)
    # the link form itself takes the short edges: 6.3 h
    link = solve_problem(build_problem(sc, model, gamma=1.0, drones=drones, formulation="link"))
    assert link.metrics.parcel_latency_h == pytest.approx(6.3, rel=1e-6)


@pytest.mark.parametrize("gamma", [0.0, 0.5])
def test_not_certified_at_other_gammas_equals_the_lifted_path_form(gamma):
    sc = _long_road()
    model = unit_model(W)
    p = solve_problem(build_problem(sc, model, gamma=gamma, drones=False))
    lifted = solve_problem(build_problem(sc, model, gamma=gamma, drones=False, path_hessian="lifted"))
    assert "(not certified) > hop-layered" in p.strategy
    assert p.path_flows.paths.lengths().max() <= 2
    assert p.metrics.objective_h == pytest.approx(lifted.metrics.objective_h, rel=1e-7)
    if gamma == 0.0:  # the gamma = 0 tie-break is applied to the hop-layered solution, once
        assert p.strategy.endswith("> direct + constrained tie-break") and len(p.solver_runs) == 2


# ---------------------------------------------------------------------------- how it calls the others
class _Recorder:
    """An ``inner`` that records what it is handed and solves with the dispatcher after the relaxation."""

    def __init__(self):
        self.calls = []

    def __call__(self, problem, ctx) -> Solved:
        self.calls.append((problem, ctx))
        return solve(problem, ctx, start=strategy_names().index("link-relaxation") + 1)


@pytest.mark.parametrize("sc, n_calls", [(_star(), 1), (_long_road(), 2)])
def test_inner_is_called_cold_once_or_twice(sc, n_calls):
    prob = build_problem(sc, unit_model(W), gamma=0.5)
    ctx = SolveContext(warm=WarmStart(edge_hint=np.ones(sc.network.n_edges), reuse_workspace=True))
    rec = _Recorder()
    LinkRelaxation().solve(prob, ctx, rec)
    assert len(rec.calls) == n_calls
    assert all(c.warm is None for _, c in rec.calls)  # the warm state is for the link form of a sweep
    assert rec.calls[0][0] is prob
    if n_calls == 2:
        hop = rec.calls[1][0]
        assert isinstance(hop.layout, HopLayout) and hop.form == AllPaths(2, hop.form.writing)
        assert hop.gamma == 0.5 and hop.drones == prob.drones


# ---------------------------------------------------------------------------- moved from test_problem.py
def test_link_certificate_is_refused_when_the_link_optimum_needs_longer_paths():
    """A line 0 -> 1 -> 2 -> 3 with K = 2: node 3 needs 3 edges, so the link optimum (which
    serves it by truck) is no P_2 solution; the path form must fall back and send drones."""
    sc = small_scenario([(0, 1), (1, 2), (2, 3)], n_nodes=4, demand=[0, 1, 1, 1], m=1, truck_usd_h=0.2,
                        drone_km=[0, 50, 50, 50], formulation="path", max_path_edges=2, budget_usd_h=100)
    prob = build_problem(sc, unit_model(), gamma=1.0)
    p = solve_problem(prob)
    assert p.drone_parcels_h[3] == pytest.approx(1.0, abs=1e-6)
    assert p.path_flows.paths.lengths().max() <= 2
    link = solve_problem(build_problem(sc, unit_model(), gamma=1.0, formulation="link"))
    assert link.drone_parcels_h[3] == pytest.approx(0.0, abs=1e-6)  # trucks go 3 edges there
