"""Tests of bimodal.reach: the nodes trucks reach, the edges they may use, d / m."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from bimodal.planner import plan
from bimodal.reach import reachable_nodes, truck_capacity_trucks_h, truck_edges

from conftest import small_scenario, unit_model


def _unit():
    return unit_model((1.0, 0.5, 0.5))


def test_reachable_nodes_exclude_the_hub_and_stop_at_zones():
    # 0 -> 1 -> 2 -> 3 with node 2 a zone: 2 is reached, 3 only through it (not reached);
    # 4 -> 0 and 5 have no road from the hub
    sc = small_scenario([(0, 1), (1, 2), (2, 3), (4, 0)], n_nodes=6, demand=[0, 1, 1, 1, 1, 1],
                        through=[True, True, False, True, True, True])
    np.testing.assert_array_equal(reachable_nodes(sc), [False, True, True, False, False, False])


def test_the_hub_itself_may_be_a_zone():
    # a hub that is a zone node still sends trucks out
    sc = small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 1, 1], through=[False, True, True])
    np.testing.assert_array_equal(reachable_nodes(sc), [False, True, True])
    np.testing.assert_array_equal(truck_edges(sc), [True, True])


def test_reachable_nodes_is_a_fresh_array():
    sc = small_scenario([(0, 1)], n_nodes=2, demand=[0, 1])
    a = reachable_nodes(sc)
    a[1] = False
    assert reachable_nodes(sc)[1]


def test_capacity_is_demand_over_parcels_per_truck():
    sc = small_scenario([(0, 1), (0, 2)], n_nodes=3, demand=[0, 10, 25], m=5.0)
    np.testing.assert_array_equal(truck_capacity_trucks_h(sc), [0, 2, 5])


def test_truck_edges_keep_roads_to_zone_destinations_but_not_out_of_them():
    # 2 -> 1 into the zone 1 (a destination) is kept; 1 -> 3 leaves the zone
    sc = small_scenario([(0, 2), (2, 1), (1, 3), (0, 3)], n_nodes=4, demand=[0, 5, 0, 5],
                        through=[True, False, True, True])
    np.testing.assert_array_equal(truck_edges(sc), [True, True, False, True])


def test_truck_edges_drop_roads_to_zones_without_demand():
    # 0 -> 1 -> 2 with 1 a zone without demand: neither edge can serve anyone
    sc = small_scenario([(0, 1), (1, 2), (0, 2)], n_nodes=3, demand=[0, 0, 5], through=[True, False, True])
    np.testing.assert_array_equal(truck_edges(sc), [False, False, True])


def test_truck_edges_do_not_depend_on_prices_weights_or_formulation():
    sc = small_scenario([(0, 1), (1, 2), (2, 3), (2, 0)], n_nodes=4, demand=[0, 1, 0, 1])
    want = truck_edges(sc)
    other = sc.replace(truck_cost_usd_h=99.0, drone_cost_usd_h=0.01, budget_usd_h=5.0, formulation="path")
    np.testing.assert_array_equal(truck_edges(other), want)
    np.testing.assert_array_equal(reachable_nodes(other), reachable_nodes(sc))
    np.testing.assert_array_equal(want, [True, True, True, False])


# ---------------------------------------------------------------------------- Hypothesis
@st.composite
def scenarios(draw):
    n = draw(st.integers(2, 7))
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    edges = draw(st.lists(st.sampled_from(pairs), min_size=1, max_size=14))  # parallel edges allowed
    demand = [0.0, 1.0] + [draw(st.sampled_from([0.0, 2.0])) for _ in range(n - 2)]
    through = [draw(st.booleans()) for _ in range(n)]
    hub = draw(st.integers(0, n - 1))
    if hub:
        demand[0], demand[hub] = demand[hub], 0.0  # node 1 or node 0 keeps some demand
    return small_scenario(edges, n_nodes=n, demand=demand, through=through, hub=hub)


def _bfs(n, arcs, sources):
    seen = set(sources)
    queue = deque(sources)
    while queue:
        v = queue.popleft()
        for a, b in arcs:
            if a == v and b not in seen:
                seen.add(b)
                queue.append(b)
    return seen


@settings(max_examples=150, deadline=None)
@given(scenarios())
def test_reach_and_truck_edges_follow_their_definitions(sc):
    net, hub = sc.network, sc.hub
    n = net.n_nodes
    edges = list(zip(net.tail.tolist(), net.head.tolist()))
    # a truck may drive an edge unless it enters the hub or leaves a zone other than the hub
    drivable = [t == hub or bool(net.through[t]) for t, h in edges]
    drivable = [ok and h != hub for ok, (t, h) in zip(drivable, edges)]
    arcs = [e for e, ok in zip(edges, drivable) if ok]
    fwd = _bfs(n, arcs, [hub])
    reach = np.array([v in fwd and v != hub for v in range(n)])
    np.testing.assert_array_equal(reachable_nodes(sc), reach)
    dest = [v for v in range(n) if reach[v] and sc.demand_parcels_h[v] > 0]
    bwd = _bfs(n, [(b, a) for a, b in arcs], dest)
    want = [ok and t in fwd and h in bwd for ok, (t, h) in zip(drivable, edges)]
    np.testing.assert_array_equal(truck_edges(sc), want)


# ---------------------------------------------------------------------------- moved from test_city_scale.py
def test_truck_edges_drop_only_edges_no_truck_can_use():
    # 0 hub; 1 zone (destination), 2 through, 3 a dead end without demand, 4 unreachable
    sc = small_scenario([(0, 1), (1, 2), (0, 2), (2, 3), (2, 0), (4, 2)], n_nodes=5,
                        demand=[0, 5, 5, 0, 0], through=[True, False, True, True, True])
    keep = truck_edges(sc)
    # 1 -> 2 leaves a zone, 2 -> 3 leads to no destination, 2 -> 0 enters the hub, 4 -> 2
    # starts where no truck gets
    np.testing.assert_array_equal(keep, [True, False, True, False, False, False])
    p = plan(sc, _unit(), gamma=0.5)
    assert p.verification.ok and p.n_variables == 2 + 2  # x01, x02, y1, y2


def test_the_reach_is_what_the_plan_serves_by_truck():
    # node 3 (behind the zone 2) gets every parcel by drone
    sc = small_scenario([(0, 1), (1, 2), (2, 3)], n_nodes=4, demand=[0, 5, 5, 5], m=1, truck_usd_h=0.2,
                        budget_usd_h=100, drone_km=[0, 9, 9, 9], through=[True, True, False, True])
    p = plan(sc, _unit(), gamma=1.0)
    assert p.drone_parcels_h[3] == pytest.approx(5.0)
    assert p.x_veh_h[2] == 0.0
