"""Tests of bimodal.metrics: SPEC section 4's numbers, computed by hand on a 2-edge line.

The line 0 -> 1 -> 2 (1 km roads, w = (1, 0.1, 0.01) per km), nominal flows f0 = (4, 6)
veh/h (beta = 10), m = 10 parcels per truck, demand 10 and 40 parcels/h, drones 2 and 4 km
away at 1 km/h, trucks $30/h and drones $0.5 a parcel.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from bimodal.metrics import MIN_PER_H, Metrics, compute_metrics, edge_latency_h
from bimodal.planner import plan
from bimodal.problem import objective_terms

from conftest import small_scenario, unit_model

W = (1.0, 0.1, 0.01)


def _scenario():
    return small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 10, 40], f0=[4, 6], m=10, truck_usd_h=30,
                          drone_usd_h=0.5, budget_usd_h=1e6, drone_km=[0, 2, 4], drone_speed_km_h=1.0)


def _weights(sc):
    return unit_model(W).edge_weights(sc.network.class_names, sc.network.edge_class, sc.network.length_km)


def test_edge_latency():
    # l = w0 + w1 x + w2 (x + f0), per edge
    w = np.array([[1.0, 0.1, 0.01], [2.0, 0.0, 0.5]])
    np.testing.assert_allclose(edge_latency_h(w, np.array([5.0, 2.0]), np.array([4.0, 6.0])),
                               [1 + 0.5 + 0.09, 2 + 0 + 4.0])


def test_all_by_truck():
    # x = (5, 4) trucks/h, y = (0, 1, 4): l01 = 1 + 0.5 + 0.01 * 9 = 1.59, l12 = 1 + 0.4 + 0.1 = 1.5
    # LR = m (5 * 1.59 + 4 * 1.5) = 139.5, LA = 0, L = 139.5 / 50 = 2.79
    # LS = (4 * 1.59 + 6 * 1.5) / 10 = 1.536; cost = 30 * 5 = 150
    sc = _scenario()
    m = compute_metrics(sc, _weights(sc), np.array([5.0, 4.0]), np.array([0.0, 1.0, 4.0]), gamma=0.5)
    assert m.truck_latency_total_h == pytest.approx(139.5)
    assert m.drone_latency_total_h == pytest.approx(0.0)
    assert m.parcel_latency_h == pytest.approx(2.79)
    assert m.societal_latency_h == pytest.approx(1.536)
    assert m.operational_cost_usd_h == pytest.approx(150.0)
    assert (m.truck_parcels_h, m.drone_parcels_h, m.drone_share) == (pytest.approx(50.0), pytest.approx(0.0),
                                                                     pytest.approx(0.0))
    assert m.objective_h == pytest.approx(0.5 * 2.79 + 0.5 * 1.536)


def test_with_drones():
    # x = (4, 3), y = (0, 1, 3): 10 parcels/h of node 2 by drone (4 h away), node 1 by truck
    # l01 = 1 + 0.4 + 0.08 = 1.48, l12 = 1.39; LR = 10 (4 * 1.48 + 3 * 1.39) = 100.9
    # LA = 10 * 4 = 40; L = (100.9 + 40) / 50 = 2.818; LS = (4 * 1.48 + 6 * 1.39) / 10 = 1.426
    # cost = 30 * 4 + 0.5 * 10 = 125; J(0.3) = 0.3 * 2.818 + 0.7 * 1.426
    sc = _scenario()
    m = compute_metrics(sc, _weights(sc), np.array([4.0, 3.0]), np.array([0.0, 1.0, 3.0]), gamma=0.3)
    assert m.truck_latency_total_h == pytest.approx(100.9)
    assert m.drone_latency_total_h == pytest.approx(40.0)
    assert m.parcel_latency_h == pytest.approx(2.818)
    assert m.societal_latency_h == pytest.approx(1.426)
    assert m.operational_cost_usd_h == pytest.approx(125.0)
    assert m.truck_parcels_h == pytest.approx(40.0) and m.drone_parcels_h == pytest.approx(10.0)
    assert m.drone_share == pytest.approx(0.2)
    assert m.objective_h == pytest.approx(0.3 * 2.818 + 0.7 * 1.426)


def test_all_by_drone():
    # no trucks: LS is the cars' free latency (4 (1 + 0.04) + 6 (1 + 0.06)) / 10 = 1.052
    # L = (10 * 2 + 40 * 4) / 50 = 3.6; cost = 0.5 * 50
    sc = _scenario()
    m = compute_metrics(sc, _weights(sc), np.zeros(2), np.zeros(3), gamma=1.0)
    assert m.parcel_latency_h == pytest.approx(3.6) and m.objective_h == pytest.approx(3.6)
    assert m.societal_latency_h == pytest.approx(1.052)
    assert m.operational_cost_usd_h == pytest.approx(25.0) and m.drone_share == pytest.approx(1.0)
    assert compute_metrics(sc, _weights(sc), np.zeros(2), np.zeros(3), gamma=0.0).objective_h == pytest.approx(1.052)


def test_societal_latency_is_over_beta_not_the_nominal_flows():
    # beta = 40 instead of sum f0 = 10: LS is a quarter of the all-by-drone 1.052; L is unchanged
    sc = _scenario().replace(beta_veh_h=40.0)
    m = compute_metrics(sc, _weights(sc), np.zeros(2), np.zeros(3), gamma=0.5)
    assert m.societal_latency_h == pytest.approx(1.052 / 4)
    assert m.parcel_latency_h == pytest.approx(3.6)


def test_minutes_and_dict():
    sc = _scenario()
    m = compute_metrics(sc, _weights(sc), np.array([4.0, 3.0]), np.array([0.0, 1.0, 3.0]), gamma=0.3)
    assert MIN_PER_H == 60.0
    assert m.parcel_latency_min == pytest.approx(60 * 2.818)
    assert m.societal_latency_min == pytest.approx(60 * 1.426)
    d = m.to_dict()
    assert set(d) == {f.name for f in dataclasses.fields(Metrics)}
    assert all(type(v) is float for v in d.values())
    assert d["drone_share"] == pytest.approx(0.2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.drone_share = 0.0


def test_a_plans_metrics_are_those_of_its_flows():
    sc = _scenario()
    p = plan(sc, unit_model(W), gamma=0.4)
    again = compute_metrics(sc, p.weights, p.x_veh_h, p.y_trucks_h, gamma=0.4)
    assert again == p.metrics


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0, 50), min_size=2, max_size=2), st.lists(st.floats(0, 5), min_size=3, max_size=3),
       st.floats(0, 1))
def test_objective_is_J_of_the_QP_terms(x, y, gamma):
    # J = 1/2 x' diag(p_x) x + q_x' x + q_y' y + constant for any x and y (SPEC section 5)
    sc = _scenario()
    w = _weights(sc)
    x, y = np.array(x), np.array(y)
    y[0] = 0.0
    T = objective_terms(sc, w, gamma)
    J = 0.5 * x @ (T.p_x * x) + T.q_x @ x + T.q_y @ y + T.constant
    m = compute_metrics(sc, w, x, y, gamma=gamma)
    assert m.objective_h == pytest.approx(J, rel=1e-10, abs=1e-12)
    # and the societal latency is linear in x with the tie-break's coefficients
    assert m.societal_latency_h == pytest.approx(T.ls_x @ x + T.ls_const, rel=1e-12)


# ------------------------------------------------------------------------------ per vehicle type (SPEC 9)
def _per_type_model():
    # all-vehicle plane (1, 1, 1) per km; trucks (1, 2, 3), cars (4, 5, 6)
    from bimodal.latency import LatencyModel

    return LatencyModel.from_weights({"road": (1.0, 1.0, 1.0)}, {"road": 1.0}, provenance={"source": "test"},
                                     truck_weights={"road": (1.0, 2.0, 3.0)}, car_weights={"road": (4.0, 5.0, 6.0)})


def test_per_type_metrics_charge_trucks_and_cars_their_own_planes():
    # hub 0 -> 1 -> 2 (1 km, 2 km), 10 parcels/h at node 2, m = 2: y_2 = 5 trucks/h on both edges
    sc = small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 0, 10], f0=[10, 20], length_km=[1, 2], m=2)
    x, y = np.array([5.0, 5.0]), np.array([0.0, 0.0, 5.0])
    model = _per_type_model()
    assert model.latency.value == "per-type"  # both planes carried: the default
    net = sc.network
    lat = model.edge_latency(net.class_names, net.edge_class, net.length_km)
    m = compute_metrics(sc, lat, x, y, gamma=0.5)
    # l^T = len (1 + 2 x + 3 (x + f0)): 1 (1 + 10 + 45) = 56, 2 (1 + 10 + 75) = 172
    assert m.truck_latency_total_h == pytest.approx(2 * (5 * 56 + 5 * 172))  # LR = m sum x l^T = 2280
    # l^C = len (4 + 5 x + 6 (x + f0)): 119 and 2 (4 + 25 + 150) = 358; beta = 30
    assert m.societal_latency_h == pytest.approx((10 * 119 + 20 * 358) / 30)
    assert m.parcel_latency_h == pytest.approx(2280 / 10)
    # the paper's plane of the same model: l = len (1 + x + (x + f0)) = 21 and 62
    paper = model.with_latency("paper").edge_latency(net.class_names, net.edge_class, net.length_km)
    mp = compute_metrics(sc, paper, x, y, gamma=0.5)
    assert mp.truck_latency_total_h == pytest.approx(2 * (5 * 21 + 5 * 62))
    assert mp.societal_latency_h == pytest.approx((10 * 21 + 20 * 62) / 30)


def test_edge_stop_metrics_charge_the_stop_once_per_edge():
    # as above; d = w0T - w0C = max(0, 1 - 4) = 0 there, so trucks (5, 2, 3) per km: d = 1 h
    from bimodal.latency import LatencyModel

    sc = small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 0, 10], f0=[10, 20], length_km=[1, 2], m=2)
    x, y = np.array([5.0, 5.0]), np.array([0.0, 0.0, 5.0])
    model = LatencyModel.from_weights({"road": (1.0, 1.0, 1.0)}, {"road": 1.0}, provenance={"source": "test"},
                                      truck_weights={"road": (5.0, 2.0, 3.0)},
                                      car_weights={"road": (4.0, 5.0, 6.0)}).with_latency("per-type-edge-stop")
    net = sc.network
    m = compute_metrics(sc, model.edge_latency(net.class_names, net.edge_class, net.length_km), x, y, gamma=0.5)
    # l^T = (5 - 1) len + 1 + len (2 x + 3 (x + f0)): 1 km 4 + 1 + 55 = 60, 2 km 8 + 1 + 170 = 179
    assert m.truck_latency_total_h == pytest.approx(2 * (5 * 60 + 5 * 179))
    # the cars' plane as per-type: 119 and 358
    assert m.societal_latency_h == pytest.approx((10 * 119 + 20 * 358) / 30)
    p = plan(sc, model, gamma=0.5)
    assert p.latency_model.latency.value == "per-type-edge-stop"
    assert compute_metrics(sc, model.edge_latency(net.class_names, net.edge_class, net.length_km), p.x_veh_h,
                           p.y_trucks_h, gamma=0.5) == p.metrics


def test_per_type_plan_recomputes_from_its_flows_and_terms():
    sc = _scenario()
    model = _per_type_model()
    p = plan(sc, model, gamma=0.4)
    net = sc.network
    lat = model.edge_latency(net.class_names, net.edge_class, net.length_km)
    assert compute_metrics(sc, lat, p.x_veh_h, p.y_trucks_h, gamma=0.4) == p.metrics
    # J of the QP terms is gamma L + (1 - gamma) LS with the trucks' plane in L and the cars' in LS
    rng = np.random.default_rng(0)
    for gamma in (0.0, 0.3, 1.0):
        T = objective_terms(sc, lat, gamma)
        for _ in range(5):
            x, y = rng.uniform(0, 50, 2), np.r_[0.0, rng.uniform(0, 5, 2)]
            J = 0.5 * x @ (T.p_x * x) + T.q_x @ x + T.q_y @ y + T.constant
            mm = compute_metrics(sc, lat, x, y, gamma=gamma)
            assert mm.objective_h == pytest.approx(J, rel=1e-10)
            assert mm.societal_latency_h == pytest.approx(T.ls_x @ x + T.ls_const, rel=1e-12)
    # P_xx = diag(2 gamma m (w1T + w2T) / D) (SPEC 9), len 1 km each
    T = objective_terms(sc, lat, 0.4)
    np.testing.assert_allclose(T.p_x, 2 * 0.4 * 10 * (2 + 3) / 50)
