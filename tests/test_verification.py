"""Tests of bimodal.verification: each violation measured, tolerances scaled, ok decided.

The network: e0: 0 -> 1, e1: 0 -> 2, e2: 1 -> 0 (enters the hub: blocked), e3: 2 -> 1
(leaves the zone 2: blocked). Demand 10 parcels/h at 1 and 2, m = 2 parcels per truck,
trucks $1/h, drones $0.2 a parcel. D / m = 10 trucks/h, so the tolerance is 1e-4 trucks/h,
2e-4 parcels/h and 1e-4 * max(1, 2 * 0.2) = 1e-4 $/h.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from bimodal.verification import Verification, tolerance_trucks_h, verify

from conftest import small_scenario, unit_model

TOL = 1e-4


def _scenario(**kw):
    args = dict(n_nodes=3, demand=[0, 10, 10], m=2.0, truck_usd_h=1.0, drone_usd_h=0.2, budget_usd_h=7.0,
                through=[True, True, False])
    args.update(kw)
    return small_scenario([(0, 1), (0, 2), (1, 0), (2, 1)], **args)


def _good():
    # 3 trucks to 1, 2 to 2: cost 1 * 5 + 0.2 * (20 - 2 * 5) = 7 = C0
    return np.array([3.0, 2.0, 0.0, 0.0]), np.array([0.0, 3.0, 2.0])


def test_a_feasible_plan_is_ok_with_zero_violations():
    v = verify(_scenario(), True, *_good())
    assert v.ok
    assert (v.min_flow_veh_h, v.min_truck_arrivals, v.max_over_demand_parcels_h, v.max_drone_shortfall_parcels_h,
            v.max_conservation_trucks_h, v.blocked_flow_veh_h) == (0, 0, 0, 0, 0, 0)
    assert v.budget_excess_usd_h == pytest.approx(0.0, abs=1e-12)


def test_tolerances():
    v = verify(_scenario(), True, *_good())
    assert v.tolerance == pytest.approx(TOL)
    assert v.tolerance_parcels_h == pytest.approx(2 * TOL)
    assert v.tolerance_usd_h == pytest.approx(TOL)  # the dearer of a truck ($1) and m drones ($0.4)
    # drones dearer: m cD = 2 * 3 = 6 > cT = 1
    v = verify(_scenario(drone_usd_h=3.0, budget_usd_h=1e3), True, *_good())
    assert v.tolerance_usd_h == pytest.approx(6 * TOL)


@pytest.mark.parametrize("demand, m, want", [
    ([0, 10, 10], 2.0, 1e-4),      # D / m = 10 trucks/h
    ([0, 0.5, 0.5], 2.0, 1e-5),    # D / m = 0.5: at least 1 truck/h
    ([0, 5e5, 5e5], 1.0, 10.0),    # 1e6 trucks/h
])
def test_tolerance_is_relative_to_the_total_truck_rate(demand, m, want):
    assert tolerance_trucks_h(_scenario(demand=demand, m=m)) == pytest.approx(want)


# ---------------------------------------------------------------------------- each kind, measured
def test_negative_flow():
    x, y = _good()
    x[1] = -0.5
    v = verify(_scenario(), True, x, y)
    assert v.min_flow_veh_h == -0.5 and not v.ok


def test_negative_arrivals():
    x, y = _good()
    y[2] = -0.25
    v = verify(_scenario(), True, x, y)
    assert v.min_truck_arrivals == -0.25 and not v.ok


def test_more_than_the_demand():
    # 6 trucks to node 1 carry 12 parcels/h, 2 over its demand
    x, y = np.array([6.0, 2.0, 0.0, 0.0]), np.array([0.0, 6.0, 2.0])
    v = verify(_scenario(budget_usd_h=100.0), True, x, y)
    assert v.max_over_demand_parcels_h == pytest.approx(2.0) and not v.ok
    assert v.max_conservation_trucks_h == 0.0


def test_drone_shortfall_only_without_drones():
    x, y = _good()  # 10 of 20 parcels by truck
    assert verify(_scenario(), True, x, y).max_drone_shortfall_parcels_h == 0.0
    v = verify(_scenario(budget_usd_h=100.0), False, x, y)
    assert v.max_drone_shortfall_parcels_h == pytest.approx(6.0)  # node 2: 10 - 2 * 2
    assert not v.ok
    x, y = np.array([5.0, 5.0, 0.0, 0.0]), np.array([0.0, 5.0, 5.0])
    assert verify(_scenario(budget_usd_h=100.0), False, x, y).ok


def test_conservation():
    x, y = _good()
    y[1] = 2.5  # 3 trucks in, 2.5 delivered, none out
    v = verify(_scenario(budget_usd_h=100.0), True, x, y)
    assert v.max_conservation_trucks_h == pytest.approx(0.5) and not v.ok


def test_conservation_is_not_checked_at_the_hub():
    # 1 -> 0 carries 1 truck back into the hub: blocked, but the hub has no conservation row
    x, y = np.array([4.0, 2.0, 1.0, 0.0]), np.array([0.0, 3.0, 2.0])
    v = verify(_scenario(budget_usd_h=100.0), True, x, y)
    assert v.max_conservation_trucks_h == 0.0
    assert v.blocked_flow_veh_h == 1.0 and not v.ok


def test_budget_excess_only_with_drones():
    x, y = _good()
    v = verify(_scenario(budget_usd_h=6.5), True, x, y)
    assert v.budget_excess_usd_h == pytest.approx(0.5) and not v.ok
    v = verify(_scenario(budget_usd_h=8.0), True, x, y)
    assert v.budget_excess_usd_h == pytest.approx(-1.0) and v.ok
    assert verify(_scenario(budget_usd_h=6.5), False, x, y).budget_excess_usd_h == 0.0


def test_flow_out_of_a_zone_is_blocked():
    # 2 -> 1 leaves the zone 2
    x, y = np.array([3.0, 2.5, 0.0, 0.5]), np.array([0.0, 3.5, 2.0])
    v = verify(_scenario(budget_usd_h=100.0), True, x, y)
    assert v.max_conservation_trucks_h == pytest.approx(0.0) and v.max_over_demand_parcels_h == 0.0
    assert v.blocked_flow_veh_h == pytest.approx(0.5) and not v.ok


# ---------------------------------------------------------------------------- ok and its tolerances
FIELDS = {
    # field: (sign of a violation, its tolerance in units of TOL)
    "min_flow_veh_h": (-1, 1),
    "min_truck_arrivals": (-1, 1),
    "max_over_demand_parcels_h": (1, 2),
    "max_drone_shortfall_parcels_h": (1, 2),
    "max_conservation_trucks_h": (1, 1),
    "budget_excess_usd_h": (1, 1),
    "blocked_flow_veh_h": (1, 1),
    # several hubs and drone limits (SPEC section 8)
    "min_departures_trucks_h": (-1, 1),
    "truck_fleet_excess_trucks_h": (1, 1),
    "drone_fleet_excess_parcels_h": (1, 2),
    "payload_excess_parcels_h": (1, 2),
    "min_drone_flow_parcels_h": (-1, 2),
}


def test_every_violation_field_has_its_tolerance_pinned_here():
    names = {f.name for f in dataclasses.fields(Verification) if not f.name.startswith("tolerance")}
    assert names == set(FIELDS)


@pytest.mark.parametrize("field", list(FIELDS))
@pytest.mark.parametrize("factor, ok", [(0.5, True), (0.999, True), (1.001, False), (3.0, False)])
def test_ok_compares_each_violation_with_its_tolerance(field, factor, ok):
    good = verify(_scenario(), True, *_good())
    sign, scale = FIELDS[field]
    v = dataclasses.replace(good, **{field: sign * factor * scale * TOL})
    assert v.ok is ok


@settings(max_examples=100, deadline=None)
@given(st.floats(1e-3, 1e3), st.floats(0.1, 100.0), st.floats(0.0, 3.0))
def test_tolerance_scales_with_the_truck_rate(per_node, m, factor):
    # the same relative violation of conservation passes or fails at every scale
    sc = _scenario(demand=[0, per_node, per_node], m=m, budget_usd_h=1e9)
    y = np.array([0.0, per_node / m, per_node / m])
    x = np.array([y[1], y[2], 0.0, 0.0])
    t = tolerance_trucks_h(sc)
    assert t == pytest.approx(1e-5 * max(1.0, 2 * per_node / m))
    x2 = x.copy()
    x2[0] += factor * t
    v = verify(sc, True, x2, y)
    assert v.max_conservation_trucks_h == pytest.approx(factor * t, rel=1e-6, abs=1e-12)
    if abs(factor - 1.0) > 1e-3:
        assert v.ok is (factor < 1.0)


# ---------------------------------------------------------------------------- reporting
def test_worst_and_to_dict():
    x, y = _good()
    y[1] = 2.5
    v = verify(_scenario(budget_usd_h=100.0), True, x, y)
    w = v.worst()
    assert "max_conservation_trucks_h=0.5" in w and "tolerance" not in w
    assert w.count("=") == len(FIELDS)
    d = v.to_dict()
    assert d["ok"] is False and d["max_conservation_trucks_h"] == 0.5 and d["tolerance"] == pytest.approx(TOL)
    assert set(d) == {f.name for f in dataclasses.fields(Verification)} | {"ok"}
    assert all(type(val) is float for k, val in d.items() if k != "ok")


def test_verification_is_frozen():
    v = verify(_scenario(), True, *_good())
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.tolerance = 1.0


# ---------------------------------------------------------------------------- moved from test_planner.py
def _star(f0, budget=8.5, formulation="link"):
    # hub 0 with roads 0->1 and 0->2 (1 km, w = (1, 0.5, 0.5)); m = 1; trucks $0.2 a parcel,
    # drones $0.5: cost = 0.2 S + 0.5 (20 - S) = 10 - 0.3 S <= 8.5  <=>  S = y1 + y2 >= 5.
    return small_scenario([(0, 1), (0, 2)], n_nodes=3, demand=[0, 10, 10], f0=f0, m=1,
                          truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=budget,
                          drone_km=[0, 5.5, 3.5], drone_speed_km_h=1.0, formulation=formulation)


def test_verification_tolerances_follow_the_scenario_prices():
    # m = 1, trucks $0.2 and drones $0.5 a parcel: a plan $0.003/h over budget, or 0.003
    # parcels/h over a node's demand, is a violation (the tolerance is 2e-4 trucks/h here)
    from bimodal.planner import plan, verify

    p = plan(_star([1, 1]), unit_model((1.0, 0.5, 0.5)), gamma=1.0)
    assert verify(p.scenario, p.drones, p.x_veh_h, p.y_trucks_h).ok
    y = p.y_trucks_h.copy()
    y[1] -= 0.003 / 0.3  # fewer trucks: $0.003/h more spent on drones
    x = p.x_veh_h.copy()
    x[0] -= 0.003 / 0.3
    assert not verify(p.scenario, p.drones, x, y).ok
    y2, x2 = p.y_trucks_h.copy(), p.x_veh_h.copy()
    y2[1] = 10.003  # demand at node 1 is 10 parcels/h, m = 1
    x2[0] = 10.003
    assert not verify(p.scenario, p.drones, x2, y2).ok
