"""Tests of bimodal.layouts.link: the link form's free variables, rows, budget row and maps.

The network of most tests (hub 0, demand at 1 and 2, node 3 a dead end without demand)::

    e0: 0 -> 1    e1: 1 -> 2    e2: 0 -> 2    e3: 2 -> 3    e4: 2 -> 0

The kept edges are e0, e1, e2 (e3 leads to no destination, e4 enters the hub); the
conservation rows are at nodes 1 and 2 only (node 3 is touched by no kept edge).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from bimodal.layouts import BudgetRow, LinkLayout, build_link_layout
from bimodal.planner import solve_problem
from bimodal.problem import budget_in_trucks, build_problem, plain_link_qp
from bimodal.reach import reachable_nodes, truck_capacity_trucks_h
from bimodal.scenario import load_scenario
from bimodal.solvers import solve_qp

from conftest import small_scenario, test_model, unit_model

EDGES = [(0, 1), (1, 2), (0, 2), (2, 3), (2, 0)]


def _scenario(**kw):
    args = dict(n_nodes=4, demand=[0, 4, 6, 0], m=1, truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=3.5,
                drone_km=[0, 1, 2, 3])
    args.update(kw)
    return small_scenario(EDGES, **args)


def _layout(sc, drones=True, x_unit=None, coef=None, rhs=None):
    c, r = budget_in_trucks(sc)
    return build_link_layout(sc, drones, reachable_nodes(sc), truck_capacity_trucks_h(sc),
                             c if coef is None else coef, r if rhs is None else rhs, x_unit)


# ---------------------------------------------------------------------------- variables
def test_free_variables_and_shapes():
    lay, rows = _layout(_scenario())
    np.testing.assert_array_equal(lay.edges, [0, 1, 2])
    np.testing.assert_array_equal(lay.destinations, [1, 2])
    np.testing.assert_array_equal(lay.row_nodes, [1, 2])
    assert lay.n_z == 5 and lay.n_edge_variables == 3 and lay.n_paths is None
    assert lay.x_of_z.shape == (5, 5) and lay.y_of_z.shape == (4, 5)
    assert lay.y_offset is None
    assert lay.formulation == "link" and lay.diagonal_hessian and lay.decomposes
    # x in units of the total truck rate D/m = 10
    assert lay.x_unit_veh_h == 10.0
    np.testing.assert_array_equal(lay.x_of_z.toarray()[:, :3], 10.0 * np.eye(5)[:, :3])
    np.testing.assert_array_equal(lay.y_of_z.toarray(), [[0, 0, 0, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1],
                                                         [0, 0, 0, 0, 0]])
    assert rows.A_eq.shape == (2, 5)


def test_bounds():
    lay, _ = _layout(_scenario())
    np.testing.assert_array_equal(lay.lb, np.zeros(5))
    np.testing.assert_array_equal(lay.ub, [np.inf, np.inf, np.inf, 4.0, 6.0])  # y_v <= d_v / m


def test_conservation_rows_only_at_touched_nodes():
    lay, rows = _layout(_scenario())
    # node 1: 10 x01 - 10 x12 - y1 = 0 ; node 2: 10 x12 + 10 x02 - y2 = 0 (z_e = x_e / 10)
    np.testing.assert_array_equal(rows.A_eq.toarray(), [[10, -10, 0, -1, 0], [0, 10, 10, 0, -1]])
    np.testing.assert_array_equal(rows.b_eq, [0.0, 0.0])
    assert 3 not in lay.row_nodes and 0 not in lay.row_nodes


def test_without_drones_the_arrivals_are_constants():
    sc = _scenario(budget_usd_h=100.0)
    lay, rows = _layout(sc, drones=False)
    assert lay.n_z == 3 and lay.destinations.size == 0
    assert lay.y_of_z.shape == (4, 3) and lay.y_of_z.nnz == 0
    np.testing.assert_array_equal(lay.y_offset, [0, 4, 6, 0])
    np.testing.assert_array_equal(rows.b_eq, [4.0, 6.0])  # inflow - outflow = d / m
    np.testing.assert_array_equal(rows.A_eq.toarray(), [[10, -10, 0], [0, 10, 10]])
    assert rows.A_ineq is None and rows.b_ineq is None and lay.budget is BudgetRow.NONE
    x, y = lay.split(np.array([0.4, 0.0, 0.6]))
    np.testing.assert_allclose(x, [4, 0, 6, 0, 0])
    np.testing.assert_array_equal(y, [0, 4, 6, 0])


def test_x_unit_is_the_one_given():
    lay, rows = _layout(_scenario(), x_unit=1.0)
    assert lay.x_unit_veh_h == 1.0
    np.testing.assert_array_equal(rows.A_eq.toarray(), [[1, -1, 0, -1, 0], [0, 1, 1, 0, -1]])


def test_unit_defaults_to_at_least_one():
    # D / m = 0.5 trucks/h: the unit is 1, not 0.5
    lay, _ = _layout(_scenario(demand=[0, 0.2, 0.3, 0]))
    assert lay.x_unit_veh_h == 1.0


def test_unreached_demand_has_no_variable():
    # node 3 with demand but only reachable through e3 from 2: it is kept; node 4 unreachable
    sc = small_scenario(EDGES + [(4, 3)], n_nodes=5, demand=[0, 4, 6, 2, 9], m=1, truck_usd_h=0.2,
                        budget_usd_h=1e3)
    lay, rows = _layout(sc)
    np.testing.assert_array_equal(lay.edges, [0, 1, 2, 3])  # 4 -> 3 starts where no truck gets
    np.testing.assert_array_equal(lay.destinations, [1, 2, 3])
    np.testing.assert_array_equal(lay.row_nodes, [1, 2, 3])


# ---------------------------------------------------------------------------- maps
def test_split_gives_the_flows_put_in_and_z_of_inverts_it():
    lay, _ = _layout(_scenario())
    x = np.array([3.0, 1.0, 5.0, 0.0, 0.0])
    y = np.array([0.0, 2.0, 6.0, 0.0])
    z = lay.z_of(x, y)
    np.testing.assert_allclose(z, [0.3, 0.1, 0.5, 2.0, 6.0])
    x2, y2 = lay.split(z)
    np.testing.assert_allclose(x2, x)
    np.testing.assert_allclose(y2, y)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 1e4, allow_nan=False), min_size=5, max_size=5),
       st.floats(0.1, 1e3), st.booleans())
def test_z_of_split_is_the_identity(zs, unit, drones):
    lay, _ = _layout(_scenario(budget_usd_h=100.0), drones=drones, x_unit=unit)
    z = np.array(zs[: lay.n_z])
    np.testing.assert_allclose(lay.z_of(*lay.split(z)), z, rtol=1e-12, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from([0.0, -0.0, 1e-300, -2.5, 3.0, 1e12]), min_size=5, max_size=5),
       st.lists(st.sampled_from([0.0, -0.0, 0.7, -4.0, 1e-9]), min_size=5, max_size=5),
       st.lists(st.sampled_from([0.0, -0.0, 0.3, -1.5]), min_size=4, max_size=4),
       st.floats(0.1, 1e3), st.booleans())
def test_maps_by_index_are_the_sparse_products_to_the_bit(zs, qx, qy, unit, drones):
    # the layout's own split, Hessian diagonal and linear term against the generic ones (scipy's
    # products): the same bits, zero signs included
    from bimodal.layouts.base import Layout
    from bimodal.problem import ObjectiveTerms

    lay, _ = _layout(_scenario(budget_usd_h=100.0), drones=drones, x_unit=unit)
    z = np.array(zs[: lay.n_z])
    T = ObjectiveTerms(p_x=np.abs(np.array(qx)), q_x=np.array(qx), q_y=np.array(qy), constant=0.25,
                       ls_x=np.zeros(5), ls_const=0.0)
    for mine, generic in zip(lay.split(z), Layout.split(lay, z)):
        assert mine.tobytes() == generic.tobytes()
    assert lay.hessian_diagonal(T.p_x * 3.0).tobytes() == Layout.hessian_diagonal(lay, T.p_x * 3.0).tobytes()
    (q, c), (q0, c0) = lay.linear_and_constant(T, 3.0), Layout.linear_and_constant(lay, T, 3.0)
    assert q.tobytes() == q0.tobytes() and c == c0


def test_z_of_drops_the_flows_without_a_variable():
    lay, _ = _layout(_scenario())
    x, y = lay.split(lay.z_of(np.array([1.0, 2, 3, 4, 5]), np.array([7.0, 1, 2, 3])))
    np.testing.assert_allclose(x, [1, 2, 3, 0, 0])  # e3, e4 have no variable
    np.testing.assert_allclose(y, [0, 1, 2, 0])     # hub and node 3 have no arrival


def test_edge_and_arrival_columns():
    lay, _ = _layout(_scenario())
    np.testing.assert_array_equal(lay.edge_columns(np.array([True, False, True, True, True])),
                                  [True, False, True, False, False])
    np.testing.assert_array_equal(lay.edge_columns(np.zeros(5, bool)), np.zeros(5, bool))
    np.testing.assert_array_equal(lay.arrival_columns(), [False, False, False, True, True])
    np.testing.assert_array_equal(lay.arrival_columns(np.array([False, False, True, True])),
                                  [False, False, False, False, True])
    # every column is an edge column or an arrival column, never both
    all_e = lay.edge_columns(np.ones(5, bool))
    assert not np.any(all_e & lay.arrival_columns()) and np.all(all_e | lay.arrival_columns())


# ---------------------------------------------------------------------------- budget row
def test_trucks_cheaper_gives_a_min_trucks_row():
    # cost = 0.2 S + 0.5 (10 - S) <= 3.5  <=>  S >= 5
    lay, rows = _layout(_scenario())
    assert lay.budget is BudgetRow.MIN_TRUCKS and lay.budget_trucks_h == pytest.approx(5.0)
    np.testing.assert_array_equal(rows.A_ineq.toarray(), [[0, 0, 0, -1, -1]])
    np.testing.assert_allclose(rows.b_ineq, [-5.0])


def test_trucks_cheaper_and_budget_slack_gives_no_row():
    lay, rows = _layout(_scenario(budget_usd_h=5.0))  # S >= 0: cannot bind
    assert lay.budget is BudgetRow.NONE and lay.budget_trucks_h is None
    assert rows.A_ineq is None and rows.b_ineq is None


def test_drones_cheaper_gives_a_max_trucks_row():
    # trucks $1, drones $0.5 a parcel: cost = S + 0.5 (10 - S) <= 8  <=>  S <= 6
    lay, rows = _layout(_scenario(truck_usd_h=1.0, budget_usd_h=8.0))
    assert lay.budget is BudgetRow.MAX_TRUCKS and lay.budget_trucks_h == pytest.approx(6.0)
    np.testing.assert_array_equal(rows.A_ineq.toarray(), [[0, 0, 0, 1, 1]])
    np.testing.assert_allclose(rows.b_ineq, [6.0])


def test_drones_cheaper_and_budget_for_all_trucks_gives_no_row():
    lay, rows = _layout(_scenario(truck_usd_h=1.0, budget_usd_h=10.0))  # S <= 10 = every truck
    assert lay.budget is BudgetRow.NONE and rows.A_ineq is None


def test_equal_prices_give_no_row():
    lay, rows = _layout(_scenario(truck_usd_h=0.5, budget_usd_h=5.0))  # cT = m cD: cost is fixed
    assert lay.budget is BudgetRow.NONE and rows.A_ineq is None


@pytest.mark.parametrize("coef, rhs, kind, bound", [
    (-2.0, -3.0, BudgetRow.MIN_TRUCKS, 1.5),
    (-2.0, 0.0, BudgetRow.NONE, None),
    (-2.0, 1.0, BudgetRow.NONE, None),
    (2.0, 19.0, BudgetRow.MAX_TRUCKS, 9.5),
    (2.0, 20.0, BudgetRow.NONE, None),
    (0.0, -1.0, BudgetRow.NONE, None),
])
def test_budget_row_from_coefficients(coef, rhs, kind, bound):
    lay, rows = _layout(_scenario(), coef=coef, rhs=rhs)
    assert lay.budget is kind
    assert lay.budget_trucks_h == (None if bound is None else pytest.approx(bound))
    assert (rows.A_ineq is None) == (kind is BudgetRow.NONE)


def test_no_budget_row_without_destinations():
    sc = small_scenario([(1, 2)], n_nodes=3, demand=[0, 5, 5], budget_usd_h=1e9)
    lay, rows = _layout(sc, coef=-1.0, rhs=-3.0)
    assert lay.n_z == 0 and lay.budget is BudgetRow.NONE and rows.A_ineq is None
    assert rows.A_eq.shape == (0, 0)


# ---------------------------------------------------------------------------- frozen
@pytest.mark.parametrize("what", ["x_of_z", "y_of_z"])
@pytest.mark.parametrize("part", ["data", "indices", "indptr"])
def test_maps_are_read_only(what, part):
    lay, _ = _layout(_scenario())
    arr = getattr(getattr(lay, what), part)
    if arr.size:
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 7


@pytest.mark.parametrize("what", ["lb", "ub", "edges", "destinations", "row_nodes"])
def test_arrays_are_read_only(what):
    lay, _ = _layout(_scenario())
    with pytest.raises(ValueError, match="read-only"):
        getattr(lay, what)[0] = 1


def test_y_offset_is_read_only_and_the_layout_frozen():
    lay, _ = _layout(_scenario(budget_usd_h=100.0), drones=False)
    with pytest.raises(ValueError, match="read-only"):
        lay.y_offset[1] = 0.0
    with pytest.raises(AttributeError):
        lay.x_unit_veh_h = 2.0


# ---------------------------------------------------------------------------- decomposition
def test_path_flows_carry_x():
    sc = _scenario()
    lay, _ = _layout(sc)
    # 3 trucks/h 0->1, of which 1 goes on to 2; 5 trucks/h 0->2: y = (0, 2, 6, 0)
    x = np.array([3.0, 1.0, 5.0, 0.0, 0.0])
    y = np.array([0.0, 2.0, 6.0, 0.0])
    pf = lay.path_flows(sc.network, sc.hub, lay.z_of(x, y), x, 1e-5)
    np.testing.assert_allclose(pf.edge_flow_veh_h(), x)
    np.testing.assert_allclose(pf.end_flow(), y)
    got = {tuple(pf.paths.edges_of(p)): f for p, f in enumerate(pf.flow_veh_h)}
    assert got == {(0,): pytest.approx(2.0), (0, 1): pytest.approx(1.0), (2,): pytest.approx(5.0)}


def test_path_flows_read_the_arrivals_off_x_not_off_y():
    # a y that misses conservation by round-off is not used: the arrivals implied by x are
    sc = _scenario()
    lay, _ = _layout(sc)
    x = np.array([3.0, 1.0, 5.0, 0.0, 0.0])
    z = lay.z_of(x, np.array([0.0, 2.0 + 1e-7, 6.0 - 1e-7, 0.0]))
    pf = lay.path_flows(sc.network, sc.hub, z, x, 1e-5)
    np.testing.assert_allclose(pf.end_flow(), [0, 2, 6, 0], atol=1e-12)


# ---------------------------------------------------------------------------- the QP
@pytest.mark.parametrize("drones", [True, False])
@pytest.mark.parametrize("gamma", [0.0, 0.5, 1.0])
def test_reduced_qp_has_the_optimum_of_the_plain_one_on_the_small_network(drones, gamma):
    prob = build_problem(_scenario(budget_usd_h=3.5 if drones else 100.0), unit_model((1.0, 0.5, 0.5)),
                         gamma=gamma, drones=drones)
    full = solve_qp(plain_link_qp(prob), "clarabel")
    reduced = solve_qp(prob.qp, "clarabel")
    assert full.status == reduced.status == "optimal"
    assert reduced.objective == pytest.approx(full.objective, rel=1e-7, abs=1e-9)
    assert prob.qp.n == (5 if drones else 3)


def test_the_optimum_does_not_depend_on_the_unit():
    sc = _scenario()
    model = unit_model((1.0, 0.5, 0.5))
    a = solve_problem(build_problem(sc, model, gamma=0.7, x_unit_veh_h=1.0))
    b = solve_problem(build_problem(sc, model, gamma=0.7, x_unit_veh_h=123.0))
    assert a.metrics.objective_h == pytest.approx(b.metrics.objective_h, rel=1e-8)
    np.testing.assert_allclose(a.x_veh_h, b.x_veh_h, atol=1e-6)


def test_hand_derived_optimum_at_gamma_one():
    # the star 0 -> 1, 0 -> 2 (w = (1, 0.5, 0.5), f0 = 1, m = 1): trucks cost a + b y_v with
    # a = 1.5, b = 1 per truck on each road, drones lA = (5.5, 3.5); the budget needs S >= 5:
    # y = (3, 2) (see tests/test_planner.py); the link layout has 4 variables and one row
    sc = small_scenario([(0, 1), (0, 2)], n_nodes=3, demand=[0, 10, 10], m=1, truck_usd_h=0.2,
                        drone_usd_h=0.5, budget_usd_h=8.5, drone_km=[0, 5.5, 3.5])
    prob = build_problem(sc, unit_model((1.0, 0.5, 0.5)), gamma=1.0)
    assert prob.layout.budget is BudgetRow.MIN_TRUCKS and prob.layout.budget_trucks_h == pytest.approx(5.0)
    p = solve_problem(prob)
    np.testing.assert_allclose(p.y_trucks_h, [0, 3, 2], atol=1e-5)


# ---------------------------------------------------------------------------- moved from test_city_scale.py
@pytest.fixture(scope="module")
def chicago_sketch(networks_dir):
    return load_scenario("chicago-sketch", data_dir=networks_dir)


@pytest.mark.parametrize("gamma", [0.0, 0.3, 1.0])
@pytest.mark.parametrize("drones", [True, False])
def test_reduced_link_qp_has_the_optimum_of_the_full_one(chicago_sketch, gamma, drones):
    sc = chicago_sketch
    if not drones:
        sc = sc.replace(budget_usd_h=0.25 * sc.total_demand_parcels_h)
    prob = build_problem(sc, test_model(), gamma=gamma, drones=drones)
    assert isinstance(prob.layout, LinkLayout)
    full = solve_qp(plain_link_qp(prob), "clarabel")
    reduced = solve_qp(prob.qp, "clarabel")
    assert full.status == reduced.status == "optimal"
    assert reduced.objective == pytest.approx(full.objective, rel=1e-7)
    assert prob.qp.n < full.z.size and prob.qp.n_eq <= sc.network.n_nodes - 1

