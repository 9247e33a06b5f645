"""Tests of bimodal.fit_domain: the fit domain on a network, per km for trucks, per edge for the total."""

from __future__ import annotations

import numpy as np
import pytest

from bimodal.errors import LatencyModelError
from bimodal.fit_domain import outside_domain, total_flow_bounds_veh_h, truck_bounds_veh_h
from bimodal.latency import FitDomainUse, LatencyModel, default_latency_model

from conftest import small_scenario, unit_model, with_domain


def _net(lengths):
    return small_scenario([(0, 1)] * len(lengths), n_nodes=2, demand=[0, 1], length_km=lengths,
                          f0=[100.0] * len(lengths)).network


def test_truck_bounds_are_the_trucks_per_km_times_the_length():
    # 280 trucks/h per km (the shipped two-lane domain: 140 on its 0.5 km road)
    m = with_domain(unit_model(), max_total_flow_veh_h=3000.0, max_truck_flow_veh_h=140.0,
                    max_truck_flow_veh_h_per_km=280.0)
    np.testing.assert_allclose(truck_bounds_veh_h(_net([0.25, 0.5, 2.0]), m), [70.0, 140.0, 560.0])
    np.testing.assert_allclose(total_flow_bounds_veh_h(_net([0.25, 0.5, 2.0]), m), [3000.0] * 3)


def test_without_a_per_km_value_the_road_s_truck_flow_over_its_length():
    # the unit model's road is 1 km: 50 trucks/h on it is 50 per km
    m = with_domain(unit_model(), max_total_flow_veh_h=3000.0, max_truck_flow_veh_h=50.0)
    assert m.classes["road"].max_truck_flow_veh_h_per_km == 50.0
    np.testing.assert_allclose(truck_bounds_veh_h(_net([0.2, 3.0]), m), [10.0, 150.0])


def test_a_class_without_a_domain_is_unbounded():
    net = _net([1.0, 2.0])
    assert np.all(np.isinf(truck_bounds_veh_h(net, unit_model())))
    assert not outside_domain(net, unit_model(), np.array([1e6, 1e6])).any()


def test_outside_flags_trucks_above_their_bound_or_total_above_the_domain():
    m = with_domain(unit_model(), max_total_flow_veh_h=200.0, max_truck_flow_veh_h=50.0)
    net = _net([1.0, 1.0, 2.0, 1.0])  # truck bounds 50, 50, 100, 50; f0 = 100 each, total <= 200
    x = np.array([50.0, 50.0 + 1e-3, 99.0, 100.0 + 1e-3])
    # at the bound: inside; just above: outside; 99 on a 2 km edge: inside (but not on 1 km);
    # the last: 100 trucks are above 50 and 200.001 total above 200
    assert outside_domain(net, m, x).tolist() == [False, True, False, True]
    assert outside_domain(net, m, np.array([0.0, 0.0, 0.0, 0.0])).tolist() == [False] * 4


def test_the_shipped_model_records_trucks_per_km():
    m = default_latency_model()
    assert m.fit_domain is FitDomainUse.AUTO
    two, three = m.classes["two-lane"], m.classes["three-lane"]
    assert two.max_truck_flow_veh_h_per_km == pytest.approx(two.domain.max_truck_flow_veh_h / two.length_km)
    assert three.max_truck_flow_veh_h_per_km == pytest.approx(three.domain.max_truck_flow_veh_h / three.length_km)


def test_the_use_round_trips_through_the_document():
    m = default_latency_model()
    doc = m.with_fit_domain("stay").to_dict()
    assert doc["planner_fit_domain"] == "stay"
    back = LatencyModel.from_dict(doc)
    assert back.fit_domain is FitDomainUse.STAY and back.latency is m.latency
    assert "planner_fit_domain" not in m.to_dict()  # the default is not written
    assert LatencyModel.from_dict(m.with_fit_domain("auto").to_dict()).fit_domain is FitDomainUse.AUTO


@pytest.mark.parametrize("value", ["inside", 3, ""])
def test_an_unknown_use_is_refused_naming_the_field(value):
    doc = default_latency_model().to_dict()
    doc["planner_fit_domain"] = value
    with pytest.raises(LatencyModelError, match=r"field 'planner_fit_domain' is .*expected one of stay, extrapolate, auto"):
        LatencyModel.from_dict(doc)
    with pytest.raises(LatencyModelError, match="fit_domain: expected one of") as err:
        default_latency_model().with_fit_domain(str(value) or "x")
    assert err.value.parameter == "fit_domain"
