"""The planner on hand-checkable networks: optima derived by hand in each test."""

from __future__ import annotations

import os

import numpy as np
import pytest

from bimodal.errors import InfeasibleError, InputError, LatencyModelError
from bimodal.latency import LatencyModel
from bimodal.planner import plan, run_grid
from bimodal.problem import build_problem, cheapest_budget_usd_h
from bimodal.reach import reachable_nodes
from bimodal.scenario import load_scenario

from conftest import small_scenario, test_model, unit_model

FORMS = ["link", "path"]


@pytest.mark.parametrize("formulation", FORMS)
@pytest.mark.parametrize("gamma", [0.0, 0.5, 1.0])
def test_no_drones_line_fixed_flows(formulation, gamma):
    # hub 0 -> 1 -> 2; without drones every parcel goes by truck: y = d/m, x01 = 5, x12 = 3.
    sc = small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 20, 30], f0=[4, 6], m=10,
                        formulation=formulation, truck_usd_h=30, budget_usd_h=1e6)
    p = plan(sc, unit_model((1.0, 0.1, 0.01)), gamma=gamma, drones=False)
    np.testing.assert_allclose(p.x_veh_h, [5, 3], atol=1e-6)
    np.testing.assert_allclose(p.y_trucks_h, [0, 2, 3], atol=1e-6)
    # l01 = 1 + 0.1*5 + 0.01*9 = 1.59, l12 = 1 + 0.1*3 + 0.01*9 = 1.39
    # L = m (5*1.59 + 3*1.39) / 50 = 2.424 ; LS = (4*1.59 + 6*1.39) / 10 = 1.47
    assert p.metrics.parcel_latency_h == pytest.approx(2.424, rel=1e-6)
    assert p.metrics.societal_latency_h == pytest.approx(1.47, rel=1e-6)
    assert p.metrics.drone_share == pytest.approx(0.0, abs=1e-7)
    assert p.metrics.operational_cost_usd_h == pytest.approx(30 * 5, rel=1e-7)


def _star(f0, budget=8.5, formulation="link"):
    # hub 0 with roads 0->1 and 0->2 (1 km, w = (1, 0.5, 0.5)); m = 1; trucks $0.2 a parcel,
    # drones $0.5: cost = 0.2 S + 0.5 (20 - S) = 10 - 0.3 S <= 8.5  <=>  S = y1 + y2 >= 5.
    return small_scenario([(0, 1), (0, 2)], n_nodes=3, demand=[0, 10, 10], f0=f0, m=1,
                          truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=budget,
                          drone_km=[0, 5.5, 3.5], drone_speed_km_h=1.0, formulation=formulation)


@pytest.mark.parametrize("formulation", FORMS)
def test_budget_binds_parcel_latency(formulation):
    # gamma = 1: minimise sum_v y_v (a_v + b y_v) + (d_v - y_v) lA_v with a = 1.5, b = 1.
    # Unconstrained y* = (lA - a) / 2b = (2, 1), sum 3 < 5: the budget binds and KKT shifts
    # both by the same mu / 2b = 1: y = (3, 2).  L = (13.5 + 7 + 7*5.5 + 8*3.5) / 20 = 4.35.
    p = plan(_star([1, 1], formulation=formulation), unit_model((1.0, 0.5, 0.5)), gamma=1.0, drones=True)
    np.testing.assert_allclose(p.y_trucks_h, [0, 3, 2], atol=1e-5)
    assert p.metrics.parcel_latency_h == pytest.approx(4.35, rel=1e-6)
    assert p.metrics.operational_cost_usd_h == pytest.approx(8.5, rel=1e-6)
    np.testing.assert_allclose(p.drone_parcels_h, [0, 7, 8], atol=1e-4)


@pytest.mark.parametrize("formulation", FORMS)
def test_budget_not_binding_gives_interior_optimum(formulation):
    # With C0 = 10 the budget allows S >= 0: the unconstrained y* = (2, 1) is optimal.
    p = plan(_star([1, 1], budget=10.0, formulation=formulation), unit_model((1.0, 0.5, 0.5)), gamma=1.0)
    np.testing.assert_allclose(p.y_trucks_h, [0, 2, 1], atol=1e-5)


@pytest.mark.parametrize("formulation", FORMS)
def test_societal_only_sends_trucks_to_the_quiet_road(formulation):
    # gamma = 0 with f0 = (1, 3): LS = (1/4) sum f0 (w0 + x + 0.5 f0) is least with the 5
    # trucks the budget requires all on road 0->1: x = (5, 0), LS = (6.5 + 7.5) / 4 = 3.5.
    p = plan(_star([1, 3], formulation=formulation), unit_model((1.0, 0.5, 0.5)), gamma=0.0)
    np.testing.assert_allclose(p.x_veh_h, [5, 0], atol=1e-5)
    assert p.metrics.societal_latency_h == pytest.approx(3.5, rel=1e-6)
    # parcel latency: 5 (1.5 + 5) + 5 * 5.5 + 10 * 3.5 = 95 -> 4.75
    assert p.metrics.parcel_latency_h == pytest.approx(4.75, rel=1e-6)


@pytest.mark.parametrize("formulation", FORMS)
def test_gamma0_tie_break_takes_least_parcel_latency(formulation):
    # Equal f0: LS depends only on S = y1 + y2, so every split of S = 5 is optimal; the
    # lexicographic optimum is the gamma = 1 split of the budget case: y = (3, 2), L = 4.35.
    p = plan(_star([1, 1], formulation=formulation), unit_model((1.0, 0.5, 0.5)), gamma=0.0)
    assert p.metrics.societal_latency_h == pytest.approx(4.0, rel=1e-7)
    np.testing.assert_allclose(p.y_trucks_h, [0, 3, 2], atol=1e-4)
    assert p.metrics.parcel_latency_h == pytest.approx(4.35, rel=1e-5)
    assert len(p.solver_runs) == 2


def test_budget_below_cheapest_is_refused_with_numbers():
    # cheapest budget = 20 parcels x min(0.2, 0.5) = $4.00/h
    sc = _star([1, 1], budget=3.0)
    with pytest.raises(InfeasibleError, match=r"\$3\.00/h is below the cheapest feasible budget, \$4\.00/h \(short by \$1\.00/h\)"):
        build_problem(sc, unit_model(), gamma=0.5, drones=True)


def test_no_drone_budget_below_all_truck_cost_is_refused():
    sc = _star([1, 1], budget=3.0)
    with pytest.raises(InfeasibleError, match=r"every parcel by truck, \$4\.00/h"):
        build_problem(sc, unit_model(), gamma=0.5, drones=False)


@pytest.mark.parametrize("formulation", FORMS)
def test_unreachable_destination_without_drones_is_refused(formulation):
    # node 2 has demand but no road into it
    sc = small_scenario([(0, 1), (2, 1)], n_nodes=3, demand=[0, 10, 10], m=1, truck_usd_h=0.2,
                        budget_usd_h=100, formulation=formulation)
    with pytest.raises(InfeasibleError, match=r"1 destination\(s\).*nodes 2; 10 parcels/h"):
        build_problem(sc, unit_model(), gamma=0.5, drones=False)
    # with drones node 2 is served by air; the cheapest budget counts it at the drone price
    p = plan(sc, unit_model(), gamma=0.5, drones=True)
    assert p.drone_parcels_h[2] == pytest.approx(10, abs=1e-6)
    assert cheapest_budget_usd_h(p.scenario, reachable_nodes(p.scenario)) == pytest.approx(10 * 0.2 + 10 * 0.5)


def test_path_form_unreachable_within_K():
    sc = small_scenario([(0, 1), (1, 2), (2, 3)], n_nodes=4, demand=[0, 1, 1, 1], m=1, truck_usd_h=0.2,
                        formulation="path", max_path_edges=2, budget_usd_h=100)
    with pytest.raises(InfeasibleError, match="within 2 edges"):
        build_problem(sc, unit_model(), gamma=1.0, drones=False)


@pytest.mark.parametrize("gamma", [-0.1, 1.5, float("nan")])
def test_gamma_outside_unit_interval_is_refused(gamma):
    with pytest.raises(InputError, match="gamma"):
        build_problem(_star([1, 1]), unit_model(), gamma=gamma)


def test_negative_demand_is_refused():
    with pytest.raises(InputError, match=r"demand of node 1 is -1\.0 parcels/h, expected >= 0"):
        small_scenario([(0, 1)], n_nodes=2, demand=[0, -1])


@pytest.mark.parametrize("w", [(-1.0, 1.0, 1.0), (1.0, -0.1, 0.2), (1.0, 0.0, 0.0)])
def test_negative_or_flat_weights_are_refused(w):
    with pytest.raises(LatencyModelError):
        LatencyModel.from_weights({"road": w}, {"road": 1.0})


def test_zone_nodes_are_never_passed_through():
    # 0 -> 1 -> 2 with node 1 a zone: node 2 is unreachable by truck, node 1 still a destination
    sc = small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 5, 5], m=1, truck_usd_h=0.2,
                        budget_usd_h=100, through=[True, False, True])
    p = plan(sc, unit_model(), gamma=1.0, drones=True)
    assert p.x_veh_h[1] == pytest.approx(0.0, abs=1e-9)
    assert p.drone_parcels_h[2] == pytest.approx(5.0, abs=1e-6)


def test_run_grid_reuses_paths_and_matches_single_solves(model):
    from bimodal.scenario import load_scenario

    sc = load_scenario("example")
    plans = run_grid(sc, model, gammas=(0.0, 0.5, 1.0), drones=(False, True))
    assert [(p.gamma, p.drones) for p in plans] == [(0.0, False), (0.5, False), (1.0, False),
                                                     (0.0, True), (0.5, True), (1.0, True)]
    assert plans[0].n_paths == plans[-1].n_paths == 6
    for p in plans:
        single = plan(sc, model, gamma=p.gamma, drones=p.drones)
        assert single.metrics.objective_h == pytest.approx(p.metrics.objective_h, rel=1e-6)



def test_budget_sweep_is_warm_started_and_equals_cold_solves(networks_dir):
    from bimodal.planner import run_budgets

    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    budgets = (27_600.0, 30_000.0, 34_000.0, 40_000.0)
    sweep = run_budgets(sc, test_model(), gamma=0.5, budgets_usd_h=budgets, formulation="link")
    assert [p.scenario.budget_usd_h for p in sweep] == list(budgets)
    assert any(p.strategy == "edge-subset" for p in sweep[1:])  # started from the previous budget
    for p in sweep:
        cold = plan(sc, test_model(), gamma=0.5, formulation="link", budget_usd_h=p.scenario.budget_usd_h)
        assert p.metrics.objective_h == pytest.approx(cold.metrics.objective_h, rel=1e-7)
        (b,) = [lv for lv in p.limits if lv.kind == "budget"] or [None]
        (c,) = [lv for lv in cold.limits if lv.kind == "budget"] or [None]
        assert (b is None) == (c is None)
        if b is not None:
            assert b.binding == c.binding
            assert b.value_min_per_unit == pytest.approx(c.value_min_per_unit, rel=1e-3, abs=1e-9)
    # more money never makes J worse
    J = [p.metrics.objective_h for p in sweep]
    assert all(a >= b - 1e-12 for a, b in zip(J, J[1:]))


def test_the_default_solver_is_auto_the_network_solver_where_faster():
    """``plan``'s default "auto": Clarabel below 5,000 edge variables, the network solver from
    there on (the same optimum, certified); the CLI's --solver defaults to it too."""
    import inspect

    from bimodal import cli
    from bimodal.latency import default_latency_model
    from bimodal.planner import run_budgets, solve_problem

    for f in (plan, run_grid, solve_problem, run_budgets):
        assert inspect.signature(f).parameters["solver"].default == "auto"
    assert inspect.signature(cli.solve).parameters["solver"].default.default == "auto"
    model = default_latency_model().with_fit_domain("extrapolate")  # (bounds binding go to Clarabel)
    small = plan(load_scenario("sioux-falls"), model, gamma=0.5, formulation="link")
    assert "network" not in small.strategy and small.solver_runs[-1].solver == "clarabel"
    big_sc = load_scenario("chicago-regional")
    big = plan(big_sc, model, gamma=0.5, formulation="link")
    assert big.strategy.startswith("network") and big.verification.ok
    ref = plan(big_sc, model, gamma=0.5, formulation="link", solver="clarabel")
    assert big.metrics.objective_h == pytest.approx(ref.metrics.objective_h, rel=1e-7)


def test_a_sweep_the_network_solver_solves_runs_in_one_chain(monkeypatch):
    """Where the network solver solves one hub, run_grid solves the gammas in this thread,
    each from its neighbour; elsewhere (Clarabel, or several hubs, whose solves start cold
    anyway) it splits them over two threads."""
    from bimodal import planner
    from bimodal.latency import default_latency_model

    pools = []

    class Pool(planner.ThreadPoolExecutor):
        def __init__(self, *a, **kw):
            pools.append(a)
            super().__init__(*a, **kw)

    monkeypatch.setattr(planner, "ThreadPoolExecutor", Pool)
    m = default_latency_model().with_fit_domain("extrapolate")
    big = run_grid(load_scenario("chicago-regional"), m, gammas=(0.4, 0.5), drones=(True,), formulation="link")
    assert pools == [] and all(p.strategy.startswith("network") for p in big)
    run_grid(load_scenario("sioux-falls"), m, gammas=(0.4, 0.5), drones=(True,), formulation="link", workers=None)
    assert len(pools) == 1  # Clarabel on Sioux Falls: two threads, as before
    hubs = run_grid(load_scenario("sioux-falls-hubs"), m, gammas=(0.4, 0.5), drones=(True,), formulation="link",
                    solver="network")
    assert all(p.strategy.startswith("network") for p in hubs)
    if (os.cpu_count() or 1) >= 2:
        assert len(pools) == 2  # several hubs: two threads
    one = run_grid(load_scenario("sioux-falls-hubs"), m, gammas=(0.4, 0.5), drones=(True,), formulation="link",
                   solver="network", workers=1)
    assert [p.metrics.objective_h for p in one] == [p.metrics.objective_h for p in hubs]
