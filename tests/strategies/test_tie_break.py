"""Tests of bimodal.strategies.tie_break: least parcel latency at optimal societal latency (gamma = 0).

The star: hub 0, roads 0 -> 1 and 0 -> 2 (1 km, w = (1, 0.5, 0.5), f0 = 1), m = 1, demand 10
at each, trucks $0.2 and drones $0.5 a parcel, C0 = 8.5 so S = y1 + y2 >= 5. Both roads have
the same societal cost per truck, so every split of S = 5 has LS = 4; the least parcel
latency among them is y = (3, 2) with L = 4.35 (derived in tests/test_planner.py).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import bimodal.strategies.tie_break as tb_module
from bimodal.metrics import compute_metrics
from bimodal.problem import build_problem
from bimodal.solvers import solve_qp
from bimodal.strategies import SolveContext, least_societal_latency, solve
from bimodal.strategies.tie_break import TIE_BREAK_RTOL, constrained_tie_break

from conftest import small_scenario, unit_model

W = (1.0, 0.5, 0.5)


def _star(**kw):
    args = dict(n_nodes=3, demand=[0, 10, 10], m=1, truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=8.5,
                drone_km=[0, 5.5, 3.5], formulation="path", max_path_edges=1)
    args.update(kw)
    return small_scenario([(0, 1), (0, 2)], **args)


def _metrics(prob, z):
    x, y = prob.split(z)
    return compute_metrics(prob.scenario, prob.weights, x, y, gamma=0.0), y


def test_rtol():
    assert TIE_BREAK_RTOL == 1e-9


@pytest.mark.parametrize("how", [dict(formulation="link"), dict(path_hessian="lifted"),
                                 dict(path_hessian="explicit"), dict(path_hessian="hop-layered"), dict()])
def test_from_an_lp_optimum_to_the_least_parcel_latency(how):
    prob = build_problem(_star(), unit_model(W), gamma=0.0, **how)
    lp = solve_qp(prob.qp, "clarabel")
    z, sol = constrained_tie_break(prob, lp.z, SolveContext())
    assert sol is not None and sol.found  # (the link layouts' network-flow settings may end "inaccurate")
    np.testing.assert_array_equal(z, sol.z)
    m, y = _metrics(prob, z)
    np.testing.assert_allclose(y, [0, 3, 2], atol=1e-4)
    assert m.parcel_latency_h == pytest.approx(4.35, rel=1e-5)
    # LS stays optimal: to the row's 1e-9 where the solve is accurate, and never beyond the 1e-6
    # drift the function accepts (the link layouts' network-flow settings are looser)
    ls0 = _metrics(prob, lp.z)[0].societal_latency_h
    assert ls0 == pytest.approx(4.0, rel=1e-9)
    assert m.societal_latency_h <= ls0 * (1 + 1e-6)
    assert m.societal_latency_h == pytest.approx(4.0, rel=1e-8 if sol.status == "optimal" else 1e-6)


def test_from_the_shortest_path_optimum():
    prob = build_problem(_star(), unit_model(W), gamma=0.0, formulation="link")
    opt = least_societal_latency(prob)
    np.testing.assert_allclose(prob.split(opt.z)[1], [0, 5, 0])  # L = (5 * 6.5 + 5 * 5.5 + 10 * 3.5) / 20
    z, sol = constrained_tie_break(prob, opt.z, SolveContext())
    np.testing.assert_allclose(prob.split(z)[1], [0, 3, 2], atol=1e-4)


def test_the_qp_is_parcel_latency_with_one_more_row(monkeypatch):
    prob = build_problem(_star(), unit_model(W), gamma=0.0, path_hessian="lifted")
    z0 = solve_qp(prob.qp, "clarabel").z
    seen = []

    def spy(qp, solver, settings):
        seen.append(qp)
        return solve_qp(qp, solver, settings=settings)

    monkeypatch.setattr(tb_module, "solve_qp", spy)
    constrained_tie_break(prob, z0, SolveContext())
    (qp2,) = seen
    g1 = prob.with_gamma(1.0).qp
    assert (qp2.P != g1.P).nnz == 0
    np.testing.assert_array_equal(qp2.q, g1.q)
    assert qp2.n_ineq == prob.qp.n_ineq + 1
    # the last row: LS(z) <= (1 + rtol) LS(z0), in the QP's units (seconds)
    T, s = prob.terms, prob.objective_scale
    ls_row = prob.layout.x_of_z.T @ T.ls_x
    np.testing.assert_allclose(qp2.A_ineq.toarray()[-1], ls_row * s, rtol=1e-14)
    ls0 = float(ls_row @ z0) + T.ls_const
    assert qp2.b_ineq[-1] == pytest.approx((ls0 * (1 + TIE_BREAK_RTOL) - T.ls_const) * s, rel=1e-14)


def test_a_failed_solve_keeps_the_first_optimum():
    prob = build_problem(_star(), unit_model(W), gamma=0.0, path_hessian="lifted")
    z0 = solve_qp(prob.qp, "clarabel").z
    z, sol = constrained_tie_break(prob, z0, SolveContext(settings={"max_iter": 1}))
    assert sol is None and z is z0


def test_a_solution_drifted_off_the_optimal_face_is_not_taken(monkeypatch):
    # a "solution" with every truck on one road costs the same LS here; make it cost more:
    # f0 = (1, 3), so the 5 trucks on the busy road 0 -> 2 raise LS by 5 * (3 - 1) / 4 = 2.5
    prob = build_problem(_star(f0=[1, 3]), unit_model(W), gamma=0.0, path_hessian="lifted")
    z0 = solve_qp(prob.qp, "clarabel").z
    good = solve_qp(prob.with_gamma(1.0).qp, "clarabel")
    busy = np.array([0.0, 5.0, 0.0, 5.0])  # f (paths 0-1, 0-2) and x (edges 0-1, 0-2)
    monkeypatch.setattr(tb_module, "solve_qp", lambda qp, solver, settings: dataclasses.replace(good, z=busy))
    z, sol = constrained_tie_break(prob, z0, SolveContext())
    assert sol is None and z is z0


def test_the_dispatcher_applies_it_to_path_layouts_at_gamma_zero():
    prob = build_problem(_star(), unit_model(W), gamma=0.0, path_hessian="lifted")
    out = solve(prob, SolveContext())
    assert out.strategy == "direct + constrained tie-break" and out.tie_broken and len(out.runs) == 2
    np.testing.assert_allclose(prob.split(out.z)[1], [0, 3, 2], atol=1e-4)
    off = solve(prob, SolveContext(tie_break=False))
    assert off.strategy == "direct" and not off.tie_broken and len(off.runs) == 1


@pytest.mark.parametrize("formulation", ["link", "path"])
def test_a_cone_program_is_tie_broken_too(formulation):
    """max-of-planes with the one plane W (SPEC 9: the cone program of K = 1 has the QP's
    optimum): at gamma = 0 the same least parcel latency y = (3, 2), L = 4.35, LS = 4."""
    from bimodal.latency import LatencyModel

    model = LatencyModel.from_dict({"schema": "bimodal.latency-model/2",
                                    "classes": {"road": {"length_km": 1.0, "w": list(W),
                                                         "piecewise": {"planes": [list(W)]}}},
                                    "provenance": {"source": "test"}}).with_latency("max-of-planes")
    prob = build_problem(_star(formulation=formulation), model, gamma=0.0)
    assert prob.qp.has_cones
    out = solve(prob, SolveContext())
    assert out.strategy.endswith("+ constrained tie-break")
    x, y = prob.split(out.z)
    np.testing.assert_allclose(y, [0, 3, 2], atol=1e-4)
    lat = model.edge_latency(prob.scenario.network.class_names, prob.scenario.network.edge_class,
                             prob.scenario.network.length_km)
    m = compute_metrics(prob.scenario, lat, x, y, gamma=0.0)
    assert m.parcel_latency_h == pytest.approx(4.35, rel=1e-5)
    assert m.societal_latency_h == pytest.approx(4.0, rel=1e-6)
