"""Operations (SPEC section 8): hubs, drone edges (range, zones), payload shares, and their scenario tables."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bimodal.errors import InputError
from bimodal.operations import Hubs, drone_edges
from bimodal.scenario import scenario_from_dict

from conftest import DATA

OPS = DATA / "operations"


def line_doc(**extra) -> dict:
    """Nodes 0..3 on a line 1 km apart (planar), two-way roads; hubs at 0 and 3."""
    nodes = [{"id": i, "x_km": float(i), "y_km": 0.0} for i in range(4)]
    edges = []
    for i in range(3):
        edges += [{"from": i, "to": i + 1, "class": "road", "length_km": 1.0, "nominal_flow_veh_h": 10.0},
                  {"from": i + 1, "to": i, "class": "road", "length_km": 1.0, "nominal_flow_veh_h": 10.0}]
    doc = {
        "name": "line", "network": {"kind": "inline", "classes": ["road"], "nodes": nodes, "edges": edges},
        "hubs": [{"node": 0}, {"node": 3}],
        "demand": {"rule": "per-node", "parcels_h": {"1": 10.0, "2": 10.0}},
        "costs": {"truck_usd_h": 1.0, "drone_usd_h": 0.1, "parcels_per_truck": 1.0, "budget_usd_h": 1000.0},
        "drone": {"speed_km_h": 10.0},
        "solve": {"formulation": "link"},
    }
    doc.update(extra)
    return doc


def test_hubs_validate_and_freeze():
    h = Hubs(node=[0, 3], truck_fleet_trucks_h=[np.inf, 2.0], drone_fleet_parcels_h=np.inf, drone_range_km=np.inf,
             drone_speed_km_h=10.0, truck_cost_usd_h=1.0, drone_cost_usd_h=0.1)
    assert h.n_hubs == 2 and h.truck_fleet_trucks_h.tolist() == [np.inf, 2.0]
    with pytest.raises(ValueError):
        h.node[0] = 5
    with pytest.raises(InputError, match="hub nodes must differ"):
        Hubs(node=[1, 1], truck_fleet_trucks_h=np.inf, drone_fleet_parcels_h=np.inf, drone_range_km=np.inf,
             drone_speed_km_h=1.0, truck_cost_usd_h=1.0, drone_cost_usd_h=1.0)
    with pytest.raises(InputError, match=r"hubs\[1\].drone_speed_km_h is 0.0"):
        Hubs(node=[1, 2], truck_fleet_trucks_h=np.inf, drone_fleet_parcels_h=np.inf, drone_range_km=np.inf,
             drone_speed_km_h=[1.0, 0.0], truck_cost_usd_h=1.0, drone_cost_usd_h=1.0)


def test_range_cuts_off_far_destinations():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    h = Hubs(node=[0, 3], truck_fleet_trucks_h=np.inf, drone_fleet_parcels_h=np.inf, drone_range_km=[1.5, 0.5],
             drone_speed_km_h=[10.0, 20.0], truck_cost_usd_h=1.0, drone_cost_usd_h=[0.1, 0.2])
    e, far, zone = drone_edges(xy, "planar", 1.0, h, np.array([1, 2]))
    # hub 0 reaches node 1 (1 km) but not node 2 (2 km); hub 3 reaches neither (0.5 km range)
    assert list(zip(e.hub.tolist(), e.node.tolist())) == [(0, 1)]
    assert e.distance_km.tolist() == [1.0] and e.latency_h.tolist() == [0.1] and e.cost_usd_parcel.tolist() == [0.1]
    assert far.tolist() == [False, False, True, False] and not zone.any()


def test_a_zone_removes_the_flights_that_cross_it():
    from shapely.geometry import Polygon

    xy = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    h = Hubs(node=[0], truck_fleet_trucks_h=np.inf, drone_fleet_parcels_h=np.inf, drone_range_km=np.inf,
             drone_speed_km_h=10.0, truck_cost_usd_h=1.0, drone_cost_usd_h=0.1)
    wall = Polygon([(1.4, -1), (1.6, -1), (1.6, 1), (1.4, 1)])
    e, far, zone = drone_edges(xy, "planar", 1.0, h, np.array([1, 2, 3]), (wall,))
    assert e.node.tolist() == [1]  # 2 and 3 lie behind the wall
    assert zone.tolist() == [False, False, True, True] and not far.any()
    # touching the boundary counts as crossing
    edge = Polygon([(1.0, 0.0), (1.2, 0.5), (1.2, -0.5)])
    e2, _, _ = drone_edges(xy, "planar", 1.0, h, np.array([1]), (edge,))
    assert e2.n_edges == 0


def test_lonlat_flights_follow_the_great_circle_arc():
    """A flight along a parallel bulges poleward: a thin zone just north of the parallel's
    midpoint is hit by the arc, not by the straight lon/lat segment."""
    from shapely.geometry import Polygon

    xy = np.array([[-10.0, 60.0], [10.0, 60.0]])
    h = Hubs(node=[0], truck_fleet_trucks_h=np.inf, drone_fleet_parcels_h=np.inf, drone_range_km=np.inf,
             drone_speed_km_h=10.0, truck_cost_usd_h=1.0, drone_cost_usd_h=0.1)
    north = Polygon([(-0.5, 60.3), (0.5, 60.3), (0.5, 61.0), (-0.5, 61.0)])
    e, _, zone = drone_edges(xy, "lonlat", 1.0, h, np.array([1]), (north,))
    assert e.n_edges == 0 and zone[1]
    e_planar, _, _ = drone_edges(xy, "planar", 1.0, h, np.array([1]), (north,))
    assert e_planar.n_edges == 1


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=2, max_size=8),
       st.floats(0.1, 10.0))
def test_drone_edges_are_the_pairs_within_range(points, radius):
    xy = np.array(points)
    h = Hubs(node=[0], truck_fleet_trucks_h=np.inf, drone_fleet_parcels_h=np.inf, drone_range_km=radius,
             drone_speed_km_h=2.0, truck_cost_usd_h=1.0, drone_cost_usd_h=0.1)
    dests = np.arange(1, len(points))
    e, far, _ = drone_edges(xy, "planar", 1.0, h, dests)
    d = np.hypot(*(xy[dests] - xy[0]).T)
    assert e.node.tolist() == dests[d <= radius * (1 + 1e-12)].tolist()
    np.testing.assert_allclose(e.latency_h, e.distance_km / 2.0)
    assert far[dests].tolist() == (d > radius * (1 + 1e-12)).tolist()


def test_scenario_tables_build_the_operations():
    doc = line_doc(hubs=[{"node": 0, "drone_range_km": 1.5, "truck_fleet_trucks_h": 7, "truck_usd_h": 2.0},
                         {"node": 3, "drone_fleet_parcels_h": 4, "drone_speed_km_h": 20}],
                   payload={"share": 0.5, "nodes": {"2": 0.75}},
                   zones={"file": str(OPS / "zone.geojson")})
    sc = scenario_from_dict(doc, source="line.toml")
    ops = sc.ops
    assert not sc.is_paper_case and sc.hub == 0
    assert ops.hubs.node.tolist() == [0, 3]
    assert ops.hubs.truck_fleet_trucks_h.tolist() == [7.0, np.inf]
    assert ops.hubs.truck_cost_usd_h.tolist() == [2.0, 1.0]          # per hub, else the [costs] price
    assert ops.hubs.drone_speed_km_h.tolist() == [10.0, 20.0]        # per hub, else [drone] speed
    assert ops.payload_share.tolist() == [0.5, 0.5, 0.75, 0.5]
    # hub 0: node 1 (1 km) in range, node 2 behind the zone at x = 1.5; hub 3: 2 in, 1 behind
    assert sorted(zip(ops.drone_edges.hub.tolist(), ops.drone_edges.node.tolist())) == [(0, 1), (1, 2)]
    csv_doc = line_doc(payload={"file": str(OPS / "payload.csv")})
    assert scenario_from_dict(csv_doc, source="x.toml").ops.payload_share.tolist() == [1.0, 0.25, 1.0, 1.0]


def test_one_hub_table_is_the_paper_case():
    doc = line_doc(hubs=[{"node": 0}])
    sc = scenario_from_dict(doc, source="x.toml")
    assert sc.is_paper_case
    old = copy.deepcopy(doc)
    del old["hubs"]
    old["hub"] = {"node": 0}
    assert scenario_from_dict(old, source="x.toml").ops.drone_edges.node.tolist() == sc.ops.drone_edges.node.tolist()


@pytest.mark.parametrize("change, words", [
    ({"hub": {"node": 0}}, r"both \[hub\] and \[\[hubs\]\]"),
    ({"hubs": []}, "at least one"),
    ({"hubs": [{"node": 9}]}, "hubs\\[0\\].node' is 9, which is not a node"),
    ({"hubs": [{"node": 0}, {"node": 0}]}, "hub nodes repeat"),
    ({"hubs": [{"node": 0, "drone_range_km": -1}]}, "drone_range_km"),
    ({"payload": {"share": 1.5}}, "share"),
    ({"payload": {"nodes": {"1": -0.1}}}, "payload share -0.1"),
    ({"payload": {"file": str(OPS / "bad_payload.csv")}}, "bad_payload.csv: line 3: node 2 has payload share 2.5"),
    ({"payload": {"file": str(OPS / "missing.csv")}}, "cannot read"),
    ({"zones": {"file": str(OPS / "not_polygon.geojson")}}, "not a Polygon"),
    ({"zones": {"polygons": [[[0, 0], [1, 1]]]}}, "expected a list of \\[x, y\\] points"),
    ({"zones": {"polygons": [[[0, 0], [1, 1], [2, 2]]]}}, "not a valid polygon"),
])
def test_bad_operations_tables_are_refused_with_the_field(change, words):
    doc = line_doc(**change)
    with pytest.raises(InputError, match=words):
        scenario_from_dict(doc, source="line.toml")
