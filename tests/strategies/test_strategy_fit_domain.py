"""Tests of bimodal.strategies.fit_domain (named apart from tests/test_fit_domain.py) and of the problem's truck bounds (bimodal.problem.TruckBounds).

The "two roads" network, hub 0, 5 trucks/h to node 1 (m = 1, no drones)::

    e0: 0 -> 1 (1 km)        e1: 0 -> 2,  e2: 2 -> 1 (1 km each)

With w = (1, 0.1, 0.1) per km and f0 = 1, an edge carrying x trucks takes 1.1 + 0.2 x hours.
At gamma = 1 the marginal costs are 1.1 + 0.4 x_d direct and 2 (1.1 + 0.4 x_r) around:
equal at x_d = 4.25, x_r = 0.75. With the fit domain's 3 trucks/h per km the direct road
takes 3 (its marginal cost 2.3 below the detour's 3.8 at x_r = 2): x = (3, 2, 2). At
gamma = 0 (LS linear in x: 0.2 / 3 per truck and edge) every truck goes direct unbounded.
"""

from __future__ import annotations

import numpy as np
import pytest

from bimodal.errors import InfeasibleError
from bimodal.latency import FitDomainUse
from bimodal.planner import plan, run_grid, solve_problem
from bimodal.problem import build_problem
from bimodal.strategies import SolveContext, solve, strategy_names

from conftest import small_scenario, unit_model, with_domain

W = (1.0, 0.1, 0.1)
BOUNDED_X = [3.0, 2.0, 2.0]


def _two_roads(**kw):
    args = dict(n_nodes=3, demand=[0, 5, 0], m=1, formulation="link", max_path_edges=2)
    args.update(kw)
    return small_scenario([(0, 1), (0, 2), (2, 1)], **args)


def _model(per_km=3.0, use=None):
    m = with_domain(unit_model(W), max_total_flow_veh_h=1e6, max_truck_flow_veh_h=per_km)
    return m.with_fit_domain(use)


def _ref(problem):
    """The bounded QP solved as it stands (every strategy after this one)."""
    return solve(problem, SolveContext(), start=strategy_names().index("fit-domain") + 1)


# ---------------------------------------------------------------------------- the problem
def test_bounds_are_upper_bounds_where_a_flow_is_one_variable_else_rows():
    sc = _two_roads()
    link = build_problem(sc, _model(), gamma=1.0, drones=False)
    tb = link.truck_bounds
    assert tb is not None and tb.use is FitDomainUse.AUTO and tb.n_rows == 0
    assert tb.edges.tolist() == [0, 1, 2] and tb.bound_veh_h.tolist() == [3.0, 3.0, 3.0]
    unit = link.layout.x_unit_veh_h
    np.testing.assert_allclose(link.qp.ub_full[:3], np.full(3, 3.0 / unit))
    assert np.all(np.isinf(tb.unbounded.qp.ub_full[:3]))
    assert tb.unbounded.truck_bounds is None and tb.unbounded.latency_model.fit_domain is FitDomainUse.EXTRAPOLATE
    # every edge on one path: x_e = f_p, a bound on f_p
    path = build_problem(_two_roads(formulation="path"), _model(), gamma=1.0, drones=False, path_hessian="explicit")
    assert path.truck_bounds.n_rows == 0 and path.qp.ub_full.tolist() == [3.0, 3.0]
    # hop layers: x_e sums an edge's copies (1 -> 3 is the 2nd or the 3rd edge of a path),
    # so a row per bounded edge after the layout's own rows, x_of_z's row
    sc = small_scenario([(0, 1), (0, 2), (2, 1), (1, 3)], n_nodes=4, demand=[0, 0, 0, 5], m=1, formulation="path",
                        max_path_edges=3)
    hop = build_problem(sc, _model(), gamma=1.0, drones=False, path_hessian="hop-layered")
    tb = hop.truck_bounds
    assert tb.n_rows == 4 and tb.edges.tolist() == [0, 1, 2, 3]
    assert hop.qp.n_ineq == (tb.unbounded.qp.n_ineq or 0) + 4
    np.testing.assert_array_equal(hop.qp.b_ineq[-4:], [3.0] * 4)
    np.testing.assert_array_equal(hop.qp.A_ineq[-4:].toarray(), hop.layout.x_of_z.toarray())
    assert hop.layout.x_of_z[3].nnz == 2


def test_no_bounds_where_they_cannot_bind_or_the_model_extrapolates():
    sc = _two_roads()
    assert build_problem(sc, _model(per_km=5.0), gamma=1.0, drones=False).truck_bounds is None  # 5 trucks in all
    assert build_problem(sc, _model(use="extrapolate"), gamma=1.0, drones=False).truck_bounds is None
    assert build_problem(sc, unit_model(W), gamma=1.0, drones=False).truck_bounds is None  # no domain


# ---------------------------------------------------------------------------- solving
@pytest.mark.parametrize("how", [
    dict(formulation="link"),
    dict(formulation="path"),                                   # P_K through its link relaxation
    dict(formulation="path", path_hessian="explicit"),
    dict(formulation="path", path_hessian="lifted"),
    dict(formulation="path", path_hessian="hop-layered"),
    dict(formulation="path", k_shortest=2),
])
def test_a_binding_bound_is_kept_in_every_layout(how):
    prob = build_problem(_two_roads(), _model(), gamma=1.0, drones=False, **how)
    p = solve_problem(prob)
    np.testing.assert_allclose(p.x_veh_h, BOUNDED_X, atol=1e-6)
    assert p.strategy.startswith("fit-domain (bounded: 1 edge(s) over it unbounded) > ")
    assert p.verification.ok and len(p.out_of_domain_edges()) == 0
    assert p.latency_model.fit_domain is FitDomainUse.AUTO
    ref = _ref(prob)
    np.testing.assert_allclose(prob.split(ref.z)[0], BOUNDED_X, atol=1e-6)
    free = solve_problem(build_problem(_two_roads(), _model(use="extrapolate"), gamma=1.0, drones=False, **how))
    np.testing.assert_allclose(free.x_veh_h, [4.25, 0.75, 0.75], atol=1e-6)
    assert free.out_of_domain_edges().tolist() == [0]
    assert p.metrics.objective_h > free.metrics.objective_h


@pytest.mark.parametrize("formulation", ["link", "path"])
@pytest.mark.parametrize("drones", [False, True])
def test_several_hubs_keep_the_bounds(formulation, drones):
    # Sioux Falls with three depots: one edge goes over its bound unbounded, in either form
    from bimodal import load_scenario
    from bimodal.fit_domain import truck_bounds_veh_h
    from bimodal.latency import default_latency_model

    sc = load_scenario("sioux-falls-hubs")
    prob = build_problem(sc, default_latency_model(), gamma=0.5, drones=drones, formulation=formulation)
    bound = truck_bounds_veh_h(sc.network, default_latency_model())
    p = solve_problem(prob)
    assert p.strategy.startswith("fit-domain (bounded: ") and p.verification.ok
    assert np.all(p.x_veh_h <= bound * (1 + 1e-6) + 1e-6)
    ref = _ref(prob)
    assert p.metrics.objective_h == pytest.approx(prob.qp.objective(ref.z) / prob.objective_scale, rel=1e-6)


def test_where_no_bound_binds_the_unbounded_plan_is_the_plan():
    sc = _two_roads()
    p = plan(sc, _model(per_km=4.5), gamma=1.0, drones=False)
    free = plan(sc, _model(per_km=4.5, use="extrapolate"), gamma=1.0, drones=False)
    assert p.strategy == f"fit-domain (no bound binds) > {free.strategy}"
    np.testing.assert_array_equal(p.x_veh_h, free.x_veh_h)
    assert len(p.solver_runs) == len(free.solver_runs)  # one solve, not two


def test_gamma_zero_is_bounded_too_and_tie_broken():
    sc = _two_roads()
    free = plan(sc, _model(use="extrapolate"), gamma=0.0, drones=False)
    np.testing.assert_allclose(free.x_veh_h, [5.0, 0.0, 0.0], atol=1e-6)
    p = plan(sc, _model(), gamma=0.0, drones=False)
    np.testing.assert_allclose(p.x_veh_h, BOUNDED_X, atol=1e-6)
    # (shortest paths know no bounds: the bounded problem's exact optimum is HiGHS's LP, then the
    # tie-break on its optimal face)
    assert p.strategy.split("unbounded) > ")[1] == "exact-societal"
    assert len(p.solver_runs) == 2 and p.solver_runs[0].solver.startswith("highs")


def test_a_sweep_keeps_the_bounds_at_every_gamma():
    sc = _two_roads()
    grid = run_grid(sc, _model(), gammas=(0.0, 0.5, 1.0), drones=(False,))
    for g, p in zip((0.0, 0.5, 1.0), grid):
        one = plan(sc, _model(), gamma=g, drones=False)
        assert p.x_veh_h[0] == pytest.approx(3.0, abs=1e-6)
        np.testing.assert_allclose(p.x_veh_h, one.x_veh_h, atol=1e-6)


def test_with_gamma_keeps_the_bounds_and_rebuilds_the_unbounded_problem():
    prob = build_problem(_two_roads(), _model(), gamma=1.0, drones=False)
    other = prob.with_gamma(0.5)
    assert other.truck_bounds is not None and other.truck_bounds.unbounded.gamma == 0.5
    np.testing.assert_array_equal(other.qp.ub_full, prob.qp.ub_full)


# ---------------------------------------------------------------------------- no room within the domain
def _one_road():
    return small_scenario([(0, 1)], n_nodes=2, demand=[0, 5], m=1, formulation="link")


def test_auto_extrapolates_where_no_plan_stays_inside_and_says_so():
    p = plan(_one_road(), _model(), gamma=1.0, drones=False)
    np.testing.assert_allclose(p.x_veh_h, [5.0], atol=1e-6)
    assert p.strategy.startswith("fit-domain (no plan within the domain: extrapolated on 1 edges) > ")
    assert p.out_of_domain_edges().tolist() == [0]


def test_stay_refuses_with_the_room_the_hub_s_edges_have():
    with pytest.raises(InfeasibleError) as err:
        plan(_one_road(), _model(use="stay"), gamma=1.0, drones=False)
    assert err.value.parameter == "fit_domain"
    msg = str(err.value)
    assert msg.startswith("fit_domain: no plan keeps every edge's truck flow within the latency fit's domain")
    assert "(gamma=1, drones=off, link form): the hubs' 1 road edges take at most 3.0 trucks/h within it" in msg
    assert msg.endswith("(the edges outside are then flagged), with drones or with more hubs") and "\n" not in msg


def test_drones_make_room():
    # 5 parcels/h, the road takes 3 trucks within the domain: the drones carry the rest
    sc = small_scenario([(0, 1)], n_nodes=2, demand=[0, 5], m=1, formulation="link", drone_km=[0, 1.0],
                        truck_usd_h=1.0, drone_usd_h=1.0)
    p = plan(sc, _model(use="stay"), gamma=1.0, drones=True)
    assert p.x_veh_h[0] <= 3.0 + 1e-6 and p.verification.ok


# ---------------------------------------------------------------------------- the bounds' marginal values
@pytest.mark.parametrize("how", [dict(formulation="link"), dict(formulation="path", path_hessian="explicit"),
                                 dict(formulation="path")])
def test_a_binding_bound_s_value_is_the_marginal_cost_it_holds_back(how):
    # at gamma = 1, J = L = m sum x l / D: one more truck/h on e0 saves the detour's marginal cost
    # minus the direct road's, 2 (1.1 + 0.4 * 2) - (1.1 + 0.4 * 3) = 1.5 h, times m / D = 1/5: 18 min
    p = solve_problem(build_problem(_two_roads(), _model(), gamma=1.0, drones=False, **how))
    fd = [lv for lv in p.limits if lv.kind == "fit-domain"]
    assert [(lv.node, lv.to_node, lv.label, lv.binding) for lv in fd] == [(0, 1, "fit-domain 0->1", True)]
    assert fd[0].limit == 3.0 and fd[0].used == pytest.approx(3.0, abs=1e-6) and fd[0].unit == "trucks_h"
    assert fd[0].value_min_per_unit == pytest.approx(18.0, rel=1e-4)


def test_bound_rows_carry_the_same_values_as_bounds_on_z():
    # 1 -> 3 is the 2nd or 3rd edge of a path: hop layers and paths bound it by a row, the link
    # form by z; 0 -> 2 and 1 -> 3 bind (x = 2, 3, 1, 3, 2), each alone on its cut (unique duals)
    sc = small_scenario([(0, 1), (0, 2), (2, 1), (1, 3), (2, 3)], n_nodes=4, demand=[0, 0, 0, 5], m=1,
                        formulation="path", max_path_edges=3, length_km=[2, 1, 0.5, 1, 3])
    link = solve_problem(build_problem(sc, _model(), gamma=1.0, drones=False, formulation="link"))
    np.testing.assert_allclose(link.x_veh_h, [2, 3, 1, 3, 2], atol=1e-5)
    a = {lv.label: lv.value_min_per_unit for lv in link.limits if lv.kind == "fit-domain"}
    assert sorted(a) == ["fit-domain 0->2", "fit-domain 1->3"]
    for writing in ("hop-layered", "explicit"):
        prob = build_problem(sc, _model(), gamma=1.0, drones=False, path_hessian=writing)
        assert prob.truck_bounds.n_rows > 0
        p = solve_problem(prob)
        np.testing.assert_allclose(p.x_veh_h, link.x_veh_h, atol=1e-5)
        b = {lv.label: lv.value_min_per_unit for lv in p.limits if lv.kind == "fit-domain"}
        assert b.keys() == a.keys()
        for k in a:
            assert b[k] == pytest.approx(a[k], rel=1e-4)


# ---------------------------------------------------------------------------- edge hints
def _spy_inner(seen):
    def inner(p, c):
        seen.append((p.truck_bounds is None, None if c.warm is None else c.warm.edge_hint))
        return solve(p, c, start=strategy_names().index("fit-domain") + 1)
    return inner


def test_the_bounded_problem_starts_from_the_unbounded_optimum_and_a_sweep_carries_both():
    from bimodal.strategies import WarmStart
    from bimodal.strategies.fit_domain import StayInFitDomain

    prob = build_problem(_two_roads(), _model(), gamma=1.0, drones=False)
    seen = []
    out = StayInFitDomain().solve(prob, SolveContext(), _spy_inner(seen))  # (a single plan: no warm state)
    np.testing.assert_allclose(out.problem.layout.x_of_z @ out.z, BOUNDED_X, atol=1e-6)
    (free, h0), (bounded, h1) = seen
    assert free and h0 is None and not bounded
    np.testing.assert_allclose(h1, [4.25, 0.75, 0.75], atol=1e-6)  # the unbounded optimum's flows
    # a sweep: the unbounded problem from the previous unbounded optimum, the bounded one from the
    # previous plan, and the warm state then holds this unbounded optimum for the next
    prev_plan, prev_free = np.array([3.0, 2.0, 2.0]), np.array([4.0, 1.0, 1.0])
    warm = WarmStart(edge_hint=prev_plan, unbounded_edge_hint=prev_free)
    seen.clear()
    StayInFitDomain().solve(prob, SolveContext(warm=warm), _spy_inner(seen))
    (_, h0), (_, h1) = seen
    assert h0 is prev_free and h1 is prev_plan
    np.testing.assert_allclose(warm.unbounded_edge_hint, [4.25, 0.75, 0.75], atol=1e-6)
    # at gamma 0 no hint goes on (the tie-break packs trucks on few routes)
    StayInFitDomain().solve(prob.with_gamma(0.0), SolveContext(warm=warm), _spy_inner([]))
    assert warm.unbounded_edge_hint is None
