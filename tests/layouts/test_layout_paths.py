"""Tests of bimodal.layouts.paths: the lifted and explicit path-variable layouts.

The network (hub 0, demand at 1 and 2, node 3 without demand)::

    e0: 0 -> 1    e1: 1 -> 2    e2: 0 -> 2    e3: 2 -> 3    e4: 2 -> 0

and the path set P = [0-1 (e0), 0-2 (e2), 0-1-2 (e0 e1)], which is every simple path to a
destination: the path form over P has the link form's optimum.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from bimodal.formulation import GivenPaths, PathWriting
from bimodal.layouts import ExplicitPathLayout, LiftedPathLayout, PathLayout, build_path_layout
from bimodal.paths import PathSet
from bimodal.planner import solve_problem
from bimodal.problem import budget_in_trucks, build_problem, objective_terms
from bimodal.reach import truck_capacity_trucks_h

from conftest import random_scenario, small_scenario, unit_model

EDGES = [(0, 1), (1, 2), (0, 2), (2, 3), (2, 0)]
# path -> edge incidence (5 edges x 3 paths) and end incidence (4 nodes x 3 paths)
A = np.array([[1, 0, 1], [0, 0, 1], [0, 1, 0], [0, 0, 0], [0, 0, 0]], dtype=float)
B = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 1], [0, 0, 0]], dtype=float)


def _scenario(**kw):
    args = dict(n_nodes=4, demand=[0, 4, 6, 0], m=1, truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=3.5,
                drone_km=[0, 1, 2, 3], formulation="path", max_path_edges=2)
    args.update(kw)
    return small_scenario(EDGES, **args)


def _paths(sc):
    return PathSet.from_edge_lists(sc.network, sc.hub, [[0], [2], [0, 1]])


def _layout(sc, lifted, drones=True):
    c, r = budget_in_trucks(sc)
    reach = np.array([False, True, True, False])
    return build_path_layout(_paths(sc), 4, 5, drones, reach, truck_capacity_trucks_h(sc), c, r, lifted=lifted)


# ---------------------------------------------------------------------------- lifted
def test_lifted_variables_and_maps():
    lay, _ = _layout(_scenario(), lifted=True)
    assert type(lay) is LiftedPathLayout and isinstance(lay, PathLayout)
    assert lay.n_z == 8 and lay.n_paths == 3
    assert lay.formulation == "path" and lay.diagonal_hessian and not lay.decomposes
    np.testing.assert_array_equal(lay.f_of_z.toarray(), np.eye(3, 8))
    np.testing.assert_array_equal(lay.x_of_z.toarray(), np.eye(5, 8, k=3))
    np.testing.assert_array_equal(lay.y_of_z.toarray(), np.hstack([B, np.zeros((4, 5))]))
    np.testing.assert_array_equal(lay.lb, np.zeros(8))
    np.testing.assert_array_equal(lay.ub, np.full(8, np.inf))
    assert lay.y_offset is None


def test_lifted_rows_with_drones():
    _, rows = _layout(_scenario(), lifted=True)
    # x = A f, one row per edge (also edges no path uses: x_e = 0)
    np.testing.assert_array_equal(rows.A_eq.toarray(), np.hstack([A, -np.eye(5)]))
    np.testing.assert_array_equal(rows.b_eq, np.zeros(5))
    # y_1 <= 4, y_2 <= 6, then (cT - m cD) sum y = -0.3 sum f <= 3.5 - 0.5 * 10
    np.testing.assert_allclose(rows.A_ineq.toarray(), np.vstack([np.hstack([B[1:3], np.zeros((2, 5))]),
                                                                 [[-0.3] * 3 + [0] * 5]]))
    np.testing.assert_allclose(rows.b_ineq, [4, 6, -1.5])


def test_lifted_rows_without_drones():
    _, rows = _layout(_scenario(budget_usd_h=100.0), lifted=True, drones=False)
    assert rows.A_ineq is None and rows.b_ineq is None
    np.testing.assert_array_equal(rows.A_eq.toarray()[5:], np.hstack([B[1:3], np.zeros((2, 5))]))
    np.testing.assert_array_equal(rows.b_eq, [0, 0, 0, 0, 0, 4, 6])


# ---------------------------------------------------------------------------- explicit
def test_explicit_variables_and_maps():
    lay, _ = _layout(_scenario(), lifted=False)
    assert type(lay) is ExplicitPathLayout and not lay.diagonal_hessian and not lay.decomposes
    assert lay.n_z == 3 and lay.n_paths == 3
    np.testing.assert_array_equal(lay.f_of_z.toarray(), np.eye(3))
    np.testing.assert_array_equal(lay.x_of_z.toarray(), A)
    np.testing.assert_array_equal(lay.y_of_z.toarray(), B)


def test_explicit_rows():
    _, rows = _layout(_scenario(), lifted=False)
    assert rows.A_eq is None and rows.b_eq is None  # path flows need no conservation rows
    np.testing.assert_allclose(rows.A_ineq.toarray(), np.vstack([B[1:3], [[-0.3] * 3]]))
    np.testing.assert_allclose(rows.b_ineq, [4, 6, -1.5])
    _, rows = _layout(_scenario(budget_usd_h=100.0), lifted=False, drones=False)
    assert rows.A_ineq is None
    np.testing.assert_array_equal(rows.A_eq.toarray(), B[1:3])
    np.testing.assert_array_equal(rows.b_eq, [4, 6])


def test_explicit_hessian_is_A_transpose_diag_A():
    sc = _scenario()
    prob = build_problem(sc, unit_model((1.0, 0.5, 0.25)), gamma=0.5, path_hessian="explicit")
    assert isinstance(prob.layout, ExplicitPathLayout)
    T = objective_terms(sc, prob.weights, 0.5)
    want = A.T @ np.diag(T.p_x * prob.objective_scale) @ A
    np.testing.assert_allclose(prob.qp.P.toarray(), want, rtol=1e-14)
    assert want[0, 2] != 0  # paths 0-1 and 0-1-2 share e0
    lifted = build_problem(sc, unit_model((1.0, 0.5, 0.25)), gamma=0.5, path_hessian="lifted")
    np.testing.assert_allclose(lifted.qp.P.toarray(), np.diag(np.r_[np.zeros(3), T.p_x * prob.objective_scale]))


# ---------------------------------------------------------------------------- maps and flows
@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0, 1e3, allow_nan=False), min_size=3, max_size=3), st.booleans())
def test_split_gives_A_f_and_B_f(f, lifted):
    lay, _ = _layout(_scenario(), lifted=lifted)
    f = np.array(f)
    z = np.concatenate([f, A @ f]) if lifted else f
    x, y = lay.split(z)
    np.testing.assert_allclose(x, A @ f, rtol=1e-12)
    np.testing.assert_allclose(y, B @ f, rtol=1e-12)
    np.testing.assert_allclose(lay.f_of_z @ z, f)


@pytest.mark.parametrize("lifted", [True, False])
def test_path_flows_are_read_off_the_path_variables(lifted):
    sc = _scenario()
    lay, _ = _layout(sc, lifted=lifted)
    tol = 1e-3
    f = np.array([4.0, 1e-7, 0.5])  # path 0-2 below tolerance * 1e-3: dropped
    z = np.concatenate([f, A @ f]) if lifted else f
    x = A @ f
    pf = lay.path_flows(sc.network, sc.hub, z, x, tol)
    assert pf.paths.n_paths == 2
    assert [list(pf.paths.edges_of(p)) for p in range(2)] == [[0], [0, 1]]
    np.testing.assert_array_equal(pf.flow_veh_h, [4.0, 0.5])
    assert pf.cycle_flow_cancelled_veh_h == 0.0
    assert pf.residual_max == pytest.approx(1e-7)  # the dropped path's flow on e2


def test_negative_round_off_in_f_is_clipped():
    sc = _scenario()
    lay, _ = _layout(sc, lifted=False)
    pf = lay.path_flows(sc.network, sc.hub, np.array([4.0, -1e-9, 6.0]), A @ np.array([4.0, 0, 6.0]), 1e-5)
    assert pf.paths.n_paths == 2 and np.all(pf.flow_veh_h > 0)
    assert pf.residual_max == 0.0


def test_path_flows_report_a_residual_against_x():
    sc = _scenario()
    lay, _ = _layout(sc, lifted=False)
    f = np.array([4.0, 5.5, 0.5])
    pf = lay.path_flows(sc.network, sc.hub, f, A @ f + np.array([0, 0, 0, 0.25, 0]), 1e-5)
    assert pf.residual_max == pytest.approx(0.25)


# ---------------------------------------------------------------------------- frozen
@pytest.mark.parametrize("lifted", [True, False])
def test_arrays_are_read_only(lifted):
    lay, _ = _layout(_scenario(), lifted=lifted)
    for arr in (lay.f_of_z.data, lay.x_of_z.data, lay.y_of_z.indptr, lay.lb, lay.ub):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 3


# ---------------------------------------------------------------------------- optima
def test_hand_derived_optimum_without_drones():
    # gamma = 1, w = (1, 1, 1), f0 = 1: every edge costs x l(x) = x (2 + 2x). Node 1 takes
    # path 0-1 alone (f_a = 4); node 2 splits f_b + f_c = 6 between 0-2 and 0-1-2, with
    # x = (4 + f_c, f_c, f_b): d/dc [2(4+c) + 2(4+c)^2 + 2c + 2c^2 + 2(6-c) + 2(6-c)^2] = 12c - 6,
    # so f = (4, 5.5, 0.5), x = (4.5, 0.5, 5.5, 0, 0) and
    # L = (4.5 * 11 + 0.5 * 3 + 5.5 * 13) / 10 = 12.25 h.
    sc = _scenario(budget_usd_h=100.0)
    for how in ("lifted", "explicit", "hop-layered", "auto"):
        p = solve_problem(build_problem(sc, unit_model((1.0, 1.0, 1.0)), gamma=1.0, drones=False,
                                        path_hessian=how))
        np.testing.assert_allclose(p.x_veh_h, [4.5, 0.5, 5.5, 0, 0], atol=1e-6, err_msg=how)
        assert p.metrics.parcel_latency_h == pytest.approx(12.25, rel=1e-7), how
        flows = {tuple(p.path_flows.paths.edges_of(i)): f for i, f in enumerate(p.path_flows.flow_veh_h)}
        assert flows == {(0,): pytest.approx(4.0, abs=1e-6), (2,): pytest.approx(5.5, abs=1e-6),
                         (0, 1): pytest.approx(0.5, abs=1e-6)}, how


@pytest.mark.parametrize("gamma", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("drones", [True, False])
def test_lifted_and_explicit_have_the_same_optimum(gamma, drones):
    sc = _scenario(budget_usd_h=3.5 if drones else 100.0)
    model = unit_model((1.0, 0.5, 0.25))
    form = lambda w: GivenPaths(_paths(sc), w)  # noqa: E731
    a = solve_problem(build_problem(sc, model, gamma=gamma, drones=drones, formulation=form(PathWriting.LIFTED)))
    b = solve_problem(build_problem(sc, model, gamma=gamma, drones=drones, formulation=form(PathWriting.EXPLICIT)))
    assert a.metrics.objective_h == pytest.approx(b.metrics.objective_h, rel=1e-7)
    assert a.metrics.parcel_latency_h == pytest.approx(b.metrics.parcel_latency_h, rel=1e-5)
    assert a.n_variables == 8 and b.n_variables == 3


# ---------------------------------------------------------------------------- moved from test_problem.py
@pytest.mark.parametrize("gamma", [0.0, 0.5, 1.0])
def test_explicit_path_hessian_gives_the_lifted_optimum(gamma):
    sc = random_scenario(3, formulation="path")
    model = unit_model((0.3, 0.2, 0.05))
    lifted = build_problem(sc, model, gamma=gamma, path_hessian="lifted")
    explicit = build_problem(sc, model, gamma=gamma, path_hessian="explicit")
    # P = A' diag(p_x) A exactly, and it is not diagonal where paths share edges
    A = explicit.paths.edge_incidence()
    T = objective_terms(sc, explicit.weights, gamma)
    want = (A.T @ np.diag(T.p_x * explicit.objective_scale) @ A.toarray())
    np.testing.assert_allclose(explicit.qp.P.toarray(), want, atol=1e-12)
    if gamma > 0:
        assert np.count_nonzero(np.triu(want, 1)) > 0

    a, b = solve_problem(lifted), solve_problem(explicit)
    assert a.metrics.objective_h == pytest.approx(b.metrics.objective_h, rel=1e-6)
