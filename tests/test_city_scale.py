"""City-scale scenarios (Anaheim, Chicago sketch, Chicago regional) and the exact link form.

The latency model is typed in the test (conftest.test_model), never the shipped one.
Chicago regional solves are marked slow; everything else runs in a few seconds.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from bimodal import datasets
from bimodal.network import FOOT_KM, RoadNetwork, great_circle_km, planar_distance_km
from bimodal.paths import PathLimitError, PathSet, count_paths
from bimodal.planner import plan, run_grid, solve_problem
from bimodal.problem import build_problem
from bimodal.reach import truck_edges
from bimodal.scenario import Scenario, load_scenario, scenario_from_dict

from conftest import check_plan, test_model

MILE_KM = 1.609344
CITY = {
    # name: (dataset, nodes, links, zones, length unit km, planar coordinates?, parcels per zone)
    "anaheim": ("anaheim", 416, 914, 38, FOOT_KM, False, 2000.0),
    "chicago-sketch": ("chicago-sketch", 933, 2950, 387, MILE_KM, True, 500.0),
    "chicago-regional": ("chicago-regional", 12982, 39018, 1790, MILE_KM, True, 100.0),
}


@pytest.fixture(scope="module")
def city(networks_dir):
    cache: dict[str, Scenario] = {}

    def get(name: str) -> Scenario:
        if name not in cache:
            cache[name] = load_scenario(name, data_dir=networks_dir)
        return cache[name]

    return get


# ---------------------------------------------------------------------------- scenarios
@pytest.mark.parametrize("name", list(CITY))
def test_city_scenario_follows_its_stated_rules(city, networks_dir, name):
    ds, n_nodes, n_links, n_zones, unit_km, planar, per_zone = CITY[name]
    sc = city(name)
    raw = datasets.load_dataset(ds, data_dir=networks_dir)
    net = sc.network
    assert (net.n_nodes, net.n_edges) == (n_nodes, n_links)
    # length: the length column in its unit
    np.testing.assert_allclose(net.length_km, raw.length * unit_km, rtol=1e-12)
    # road class: three-lane iff capacity > 3,000 veh/h
    assert net.class_names == ("two-lane", "three-lane")
    np.testing.assert_array_equal(net.edge_class, (raw.capacity > 3000).astype(int))
    # nominal flow: the best-known flows; beta their sum
    np.testing.assert_allclose(net.nominal_flow_veh_h, raw.flow)
    assert sc.beta_veh_h == pytest.approx(raw.flow.sum())
    # zones: nodes 1..n_zones are destinations only
    zone = net.node_ids <= n_zones
    np.testing.assert_array_equal(~net.through, zone)
    # demand: per_zone parcels/h at every zone centroid, nothing elsewhere
    np.testing.assert_array_equal(sc.demand_parcels_h, np.where(zone, per_zone, 0.0))
    # hub: the through node nearest to the demand-weighted centroid, in the stated system
    xy = raw.node_xy
    c = (xy * sc.demand_parcels_h[:, None]).sum(0) / sc.demand_parcels_h.sum()
    if planar:
        d = planar_distance_km(xy[:, 0], xy[:, 1], c[0], c[1], FOOT_KM)
    else:
        d = great_circle_km(xy[:, 0], xy[:, 1], c[0], c[1])
    d[zone] = np.inf
    assert sc.hub == int(np.argmin(d))
    # drone distance: straight line / great circle from the hub
    h = xy[sc.hub]
    want = (planar_distance_km(h[0], h[1], xy[:, 0], xy[:, 1], FOOT_KM) if planar
            else great_circle_km(h[0], h[1], xy[:, 0], xy[:, 1]))
    np.testing.assert_allclose(sc.drone_distance_km, want, rtol=1e-12)
    # the paper's prices; a budget of $0.37 a parcel, above the cheapest ($0.24 a parcel)
    assert (sc.truck_cost_usd_h, sc.drone_cost_usd_h, sc.parcels_per_truck, sc.drone_speed_km_h) == (30, 0.5, 125, 25)
    assert sc.budget_usd_h == pytest.approx(0.37 * sc.total_demand_parcels_h)
    prob = build_problem(sc, test_model(), gamma=0.5)
    assert sc.budget_usd_h > prob.cheapest_budget_usd_h
    assert sc.formulation == "link"


def test_hub_rule_can_be_overridden(networks_dir):
    import tomllib
    from importlib import resources

    text = resources.files("bimodal").joinpath("scenarios", "anaheim.toml").read_text()
    data = tomllib.loads(text)
    data["hub"] = {"node": 100}
    sc = scenario_from_dict(data, data_dir=networks_dir)
    assert int(sc.network.node_ids[sc.hub]) == 100
    assert sc.drone_distance_km[sc.hub] == 0.0


def test_chicago_sketch_centroids_are_zones_despite_the_metadata(city, networks_dir):
    raw = datasets.load_dataset("chicago-sketch", data_dir=networks_dir)
    assert raw.first_thru_node == 1  # the file's metadata
    sc = city("chicago-sketch")
    assert int((~sc.network.through).sum()) == 387


# ---------------------------------------------------------------------------- link form
@pytest.mark.parametrize("name", ["anaheim", "chicago-sketch"])
@pytest.mark.parametrize("gamma", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("drones", [True, False])
def test_link_form_solves_verifies_and_decomposes(city, name, gamma, drones):
    sc = city(name)
    if not drones:  # all by truck costs $0.24 a parcel: give the budget for it
        sc = sc.replace(budget_usd_h=0.25 * sc.total_demand_parcels_h)
    p = plan(sc, test_model(), gamma=gamma, drones=drones)
    assert p.status == "optimal"
    check_plan(p)
    assert p.n_variables < sc.network.n_edges + sc.network.n_nodes  # fixed variables eliminated


def _unit():
    from conftest import unit_model

    return unit_model((1.0, 0.5, 0.5))


# ---------------------------------------------------------------------------- path form
def _subnetwork(sc: Scenario, radius: int) -> Scenario:
    """The nodes within ``radius`` hops of the hub (either direction) and their edges."""
    net = sc.network
    G = sp.csr_matrix((np.ones(net.n_edges), (net.tail, net.head)), shape=(net.n_nodes,) * 2)
    hops = sp.csgraph.shortest_path(G + G.T, indices=sc.hub, unweighted=True)
    keep = hops <= radius
    e = keep[net.tail] & keep[net.head]
    idx = np.flatnonzero(keep)
    new = np.full(net.n_nodes, -1)
    new[idx] = np.arange(idx.size)
    sub = RoadNetwork(name="anaheim-sub", node_ids=net.node_ids[idx], tail=new[net.tail[e]],
                      head=new[net.head[e]], length_km=net.length_km[e], edge_class=net.edge_class[e],
                      class_names=net.class_names, nominal_flow_veh_h=net.nominal_flow_veh_h[e],
                      through=net.through[idx], xy=net.xy[idx])
    hub = int(new[sc.hub])
    demand = np.full(idx.size, 2000.0)
    demand[hub] = 0.0
    return Scenario(name="anaheim-sub", title="", network=sub, hub=hub, demand_parcels_h=demand,
                    drone_distance_km=sc.drone_distance_km[idx], parcels_per_truck=125,
                    truck_cost_usd_h=30, drone_cost_usd_h=0.5, budget_usd_h=0.45 * demand.sum(),
                    drone_speed_km_h=25, beta_veh_h=float(net.nominal_flow_veh_h[e].sum()),
                    formulation="link")


@pytest.mark.parametrize("gamma", [0.0, 0.5, 1.0])
def test_link_equals_path_form_with_all_simple_paths_of_an_anaheim_subnetwork(city, gamma):
    sc = _subnetwork(city("anaheim"), 4)
    n = sc.network.n_nodes
    count = count_paths(sc.network, sc.hub, n - 1)
    assert count.exact and 1000 < count < 10_000  # K = n - 1: every simple path
    link = plan(sc, test_model(), gamma=gamma)
    path = plan(sc, test_model(), gamma=gamma, formulation="path", max_path_edges=n - 1)
    assert path.n_paths == count
    assert link.metrics.objective_h == pytest.approx(path.metrics.objective_h, rel=1e-6)
    assert link.metrics.parcel_latency_h == pytest.approx(path.metrics.parcel_latency_h, rel=1e-4)
    short = plan(sc, test_model(), gamma=gamma, formulation="path", max_path_edges=4)
    assert link.metrics.objective_h <= short.metrics.objective_h * (1 + 1e-7)


def test_link_form_is_a_lower_bound_and_exact_when_k_covers_the_optimum(city):
    sc = city("anaheim")
    model = test_model()
    link = plan(sc, model, gamma=0.5)
    k5 = plan(sc, model, gamma=0.5, formulation="path", k_shortest=5)
    assert k5.n_paths <= 5 * sc.destinations.size
    assert link.metrics.objective_h <= k5.metrics.objective_h * (1 + 1e-7)
    # add the paths the link optimum uses to the k shortest: the path form reaches it
    net = sc.network
    k5_paths = build_problem(sc, model, gamma=0.5, formulation="path", k_shortest=5).paths
    lists = {tuple(k5_paths.edges_of(p)) for p in range(k5_paths.n_paths)}
    used = link.path_flows.paths
    lists |= {tuple(used.edges_of(p)) for p in range(used.n_paths)}
    covering = PathSet.from_edge_lists(net, sc.hub, sorted(lists))
    both = plan(sc, model, gamma=0.5, formulation="path", paths=covering)
    assert both.metrics.objective_h == pytest.approx(link.metrics.objective_h, rel=1e-6)
    np.testing.assert_allclose(both.x_veh_h, link.x_veh_h, atol=1e-3 * link.x_veh_h.max())


def test_path_form_refuses_with_the_count_it_would_need(city):
    sc = city("chicago-sketch")
    assert sc.max_path_edges == 18  # the fewest edges that reach every destination
    with pytest.raises(PathLimitError, match=r"more than 100,000 paths .* with at most 18 edges") as info:
        build_problem(sc, test_model(), gamma=0.5, formulation="path", max_paths=100_000)
    assert info.value.count_at_least > 100_000
    assert "k_shortest" in str(info.value) and "--" not in str(info.value)


def test_k_shortest_paths_per_destination(city):
    sc = city("chicago-sketch")
    prob = build_problem(sc, test_model(), gamma=0.5, formulation="path", k_shortest=5)
    ends = prob.paths.end_node
    per_dest = np.bincount(ends, minlength=sc.network.n_nodes)
    assert per_dest.max() <= 5 and np.all(per_dest[sc.destinations] >= 1)
    # each destination's paths come in order of free-flow latency and the first is the shortest
    cost = prob.paths.costs(prob.weights[:, 0])
    keep = truck_edges(sc)
    w = np.where(keep, prob.weights[:, 0], np.inf)
    ok = np.isfinite(w)
    G = sp.csr_matrix((w[ok], (sc.network.tail[ok], sc.network.head[ok])), shape=(sc.network.n_nodes,) * 2)
    dist = sp.csgraph.dijkstra(G, indices=sc.hub)
    firsts = np.r_[0, np.flatnonzero(np.diff(ends)) + 1]
    np.testing.assert_allclose(cost[firsts], dist[ends[firsts]], rtol=1e-9)
    grouped = np.split(cost, firsts[1:])
    assert all(np.all(np.diff(g) >= -1e-12) for g in grouped)
    p = solve_problem(prob)
    link = plan(sc, test_model(), gamma=0.5)
    assert p.verification.ok
    assert link.metrics.objective_h <= p.metrics.objective_h * (1 + 1e-7)


# ---------------------------------------------------------------------------- sweep
def test_sweep_in_threads_with_workspaces_matches_fresh_solves(city):
    sc = city("anaheim")
    gs = (0.0, 0.25, 0.5, 0.75, 1.0)
    fresh = [plan(sc, test_model(), gamma=g) for g in gs]
    swept = run_grid(sc, test_model(), gammas=gs, drones=(True,), workers=2)
    assert [p.gamma for p in swept] == list(gs)
    for a, b in zip(fresh, swept):
        assert b.metrics.objective_h == pytest.approx(a.metrics.objective_h, rel=1e-7)
        assert b.qp_objective_h == pytest.approx(b.metrics.objective_h, rel=1e-6)
    osqp = run_grid(sc, test_model(), gammas=gs[1:], drones=(True,), workers=1, solver="osqp")
    for a, b in zip(fresh[1:], osqp):
        assert b.metrics.objective_h == pytest.approx(a.metrics.objective_h, rel=1e-4)


@pytest.mark.slow
def test_chicago_regional_link_form(city):
    sc = city("chicago-regional")
    for g in (0.0, 0.5):
        p = plan(sc, test_model(), gamma=g)
        check_plan(p)


@pytest.mark.parametrize("gamma", [0.0, 0.5])
def test_no_destination_reachable_by_road_sends_everything_by_drone(gamma):
    from conftest import small_scenario

    sc = small_scenario([(1, 2)], n_nodes=3, demand=[0, 5, 5], budget_usd_h=1e9)
    p = plan(sc, _unit(), gamma=gamma)
    assert p.n_variables == 0 and p.verification.ok
    assert p.metrics.drone_share == pytest.approx(1.0)
