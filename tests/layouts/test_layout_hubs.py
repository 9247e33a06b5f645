"""The several-hub link layout (SPEC section 8): hand-derived optima, limits binding and not."""

from __future__ import annotations

import numpy as np
import pytest

from bimodal import plan
from bimodal.errors import InfeasibleError, InputError
from bimodal.layouts.hubs import HubLinkLayout
from bimodal.problem import build_problem
from bimodal.scenario import load_scenario, scenario_from_dict
from bimodal.verification import verify

from conftest import test_model, unit_model
from test_operations import OPS, line_doc

MODEL = unit_model((0.1, 0.01, 0.001))


def sc_of(**change):
    return scenario_from_dict(line_doc(**change), source="line.toml")


def edge(sc, a, b):
    net = sc.network
    return int(np.flatnonzero((net.tail == net.index_of(a)) & (net.head == net.index_of(b)))[0])


def test_two_hubs_split_the_demand_by_truck():
    sc = sc_of()
    p = plan(sc, MODEL, gamma=1.0, drones=False)
    x = p.x_veh_h
    assert x[edge(sc, 0, 1)] == pytest.approx(10.0, abs=1e-6)
    assert x[edge(sc, 3, 2)] == pytest.approx(10.0, abs=1e-6)
    assert x.sum() == pytest.approx(20.0, abs=1e-5)  # nobody drives past a destination
    hubs = {r["hub"]: r for r in p.hub_table()}
    assert hubs[0]["trucks_h"] == pytest.approx(10.0, abs=1e-6) and hubs[0]["nodes_by_truck"] == "1"
    assert hubs[3]["trucks_h"] == pytest.approx(10.0, abs=1e-6) and hubs[3]["nodes_by_truck"] == "2"
    assert hubs[0]["cost_usd_h"] == pytest.approx(10.0, abs=1e-5)
    starts = sorted(p.path_flows.paths.start_node(sc.network).tolist())
    assert starts == [0, 3]
    p.path_flows.paths.validate(sc.network, hubs=sc.ops.hubs.node)
    assert p.verification.ok and p.metrics.drone_parcels_h == 0.0


def test_range_cuts_a_node_off_from_the_drones():
    # one hub at 0 with a 1.5 km range, drones fast and cheap: node 1 (1 km) flies, node 2 (2 km) drives
    sc = sc_of(hubs=[{"node": 0, "drone_range_km": 1.5, "drone_speed_km_h": 1000.0}])
    p = plan(sc, MODEL, gamma=1.0, drones=True)
    assert p.drone_parcels_h[1] == pytest.approx(10.0, abs=1e-5)
    assert p.truck_parcels_h[2] == pytest.approx(10.0, abs=1e-5)
    assert p.node_table()[2]["drone_hubs"] == "" and p.node_table()[1]["drone_hubs"] == "0"
    # without the range limit both fly
    q = plan(sc_of(hubs=[{"node": 0, "drone_speed_km_h": 1000.0}]), MODEL, gamma=1.0, drones=True)
    assert q.metrics.drone_parcels_h == pytest.approx(20.0, abs=1e-5)


def test_a_zone_removes_the_drone_edge():
    sc = sc_of(hubs=[{"node": 0, "drone_speed_km_h": 1000.0}], zones={"file": str(OPS / "zone.geojson")})
    p = plan(sc, MODEL, gamma=1.0, drones=True)
    assert p.drone_parcels_h[1] == pytest.approx(10.0, abs=1e-5)   # in front of the wall
    assert p.truck_parcels_h[2] == pytest.approx(10.0, abs=1e-5)   # behind it


def test_payload_share_caps_the_drone_parcels():
    sc = sc_of(hubs=[{"node": 0, "drone_speed_km_h": 1000.0}], payload={"nodes": {"1": 0.3}})
    p = plan(sc, MODEL, gamma=1.0, drones=True)
    assert p.drone_parcels_h[1] == pytest.approx(3.0, abs=1e-5)
    (pay,) = [lv for lv in p.limits if lv.kind == "payload"]
    assert pay.node == 1 and pay.binding and pay.value_min_per_unit > 0


def _J_min(sc, **kw):
    return plan(sc, MODEL, **kw).metrics.objective_h * 60.0


@pytest.mark.parametrize("kind, table, h", [
    ("drone-fleet", {"drone_fleet_parcels_h": 5.0, "drone_speed_km_h": 1000.0}, 0.05),
    ("truck-fleet", {"truck_fleet_trucks_h": 5.0}, 0.05),
])
def test_a_binding_fleet_has_the_finite_difference_marginal_value(kind, table, h):
    key = "drone_fleet_parcels_h" if kind == "drone-fleet" else "truck_fleet_trucks_h"
    drones = kind == "drone-fleet"
    hubs = [{"node": 0, **table}, {"node": 3}]
    p = plan(sc_of(hubs=hubs), MODEL, gamma=0.7, drones=drones)
    (lv,) = [v for v in p.limits if v.kind == kind]
    assert lv.node == 0 and lv.binding and lv.used == pytest.approx(5.0, abs=1e-5)
    more = [{"node": 0, **{**table, key: 5.0 + h}}, {"node": 3}]
    less = [{"node": 0, **{**table, key: 5.0 - h}}, {"node": 3}]
    fd = (_J_min(sc_of(hubs=less), gamma=0.7, drones=drones) - _J_min(sc_of(hubs=more), gamma=0.7, drones=drones)) / (2 * h)
    assert fd > 0
    assert lv.value_min_per_unit == pytest.approx(fd, rel=2e-3)
    # a loose fleet does not bind and is worth nothing
    loose = [{"node": 0, **{**table, key: 500.0}}, {"node": 3}]
    (lv2,) = [v for v in plan(sc_of(hubs=loose), MODEL, gamma=0.7, drones=drones).limits if v.kind == kind]
    assert not lv2.binding and lv2.value_min_per_unit == pytest.approx(0.0, abs=1e-6)


def test_binding_budget_value_by_finite_differences():
    hubs = [{"node": 0, "drone_speed_km_h": 1000.0, "drone_usd_h": 2.0}, {"node": 3}]
    base = line_doc(hubs=hubs)
    def with_budget(b):
        doc = line_doc(hubs=hubs)
        doc["costs"] = {**base["costs"], "budget_usd_h": b}
        return scenario_from_dict(doc, source="x.toml")
    p = plan(with_budget(30.0), MODEL, gamma=1.0)
    (lv,) = [v for v in p.limits if v.kind == "budget"]
    assert lv.binding and lv.used == pytest.approx(30.0, rel=1e-6)
    fd = (_J_min(with_budget(29.9), gamma=1.0) - _J_min(with_budget(30.1), gamma=1.0)) / 0.2
    assert lv.value_min_per_unit == pytest.approx(fd, rel=2e-3)


def test_paper_case_budget_value_on_sioux_falls(networks_dir):
    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    b = 30_000.0
    p = plan(sc, test_model(), gamma=0.5, drones=True, formulation="link", budget_usd_h=b)
    (lv,) = [v for v in p.limits if v.kind == "budget"]
    assert lv.binding
    f = lambda c: plan(sc, test_model(), gamma=0.5, formulation="link", budget_usd_h=c).metrics.objective_h * 60
    fd = (f(b - 20.0) - f(b + 20.0)) / 40.0
    assert lv.value_min_per_unit == pytest.approx(fd, rel=5e-3)


@pytest.mark.parametrize("change, drones, words", [
    ({"hubs": [{"node": 0, "drone_range_km": 0.5}], "network": None}, True, "out of every hub's drone range"),
    ({"hubs": [{"node": 0}], "zones": {"file": str(OPS / "zone.geojson")}, "network": None}, True,
     "crosses a no-fly zone"),
    ({"hubs": [{"node": 0}], "payload": {"share": 0.5}, "network": None}, True, "payload share 0.5"),
    ({"hubs": [{"node": 0}, {"node": 3}], "network": None}, False, "drones are off"),
])
def test_destinations_no_mode_may_serve_are_named(change, drones, words):
    doc = line_doc(**{k: v for k, v in change.items() if k != "network"})
    # cut the roads into node 2: no truck reaches it
    doc["network"]["edges"] = [e for e in doc["network"]["edges"] if e["to"] != 2]
    sc = scenario_from_dict(doc, source="x.toml")
    with pytest.raises(InfeasibleError, match=r"cannot be served: 2 \(no truck route.*" + words) as err:
        plan(sc, MODEL, gamma=0.5, drones=drones)
    assert err.value.values["nodes"] == [2]


@pytest.mark.parametrize("form", ["link", "path"])
def test_drone_fleet_too_small_for_drone_only_nodes_says_by_how_much(form):
    doc = line_doc(hubs=[{"node": 0, "drone_fleet_parcels_h": 4.0}, {"node": 3, "drone_fleet_parcels_h": 2.0}])
    doc["network"]["edges"] = [e for e in doc["network"]["edges"] if e["to"] != 2]  # node 2: drones only
    sc = scenario_from_dict(doc, source="x.toml")
    with pytest.raises(InfeasibleError, match=r"destinations 2 have no truck route and need 10 parcels/h by drone.*"
                                              r"hubs that reach them \(0, 3\) fly at most 6: short by 4") as err:
        plan(sc, MODEL, gamma=0.5, formulation=form, max_path_edges=3 if form == "path" else None)
    assert err.value.parameter == "drone_fleet_parcels_h"


def test_truck_fleet_too_small_says_by_how_much():
    sc = sc_of(hubs=[{"node": 0, "truck_fleet_trucks_h": 4.0}, {"node": 3, "truck_fleet_trucks_h": 6.0}])
    with pytest.raises(InfeasibleError, match="short by 10.0 trucks/h"):
        plan(sc, MODEL, gamma=0.5, drones=False)


@pytest.mark.parametrize("gamma", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("drones", [False, True])
def test_path_form_from_every_hub_equals_the_link_form_when_k_covers_it(gamma, drones):
    from bimodal.layouts.hub_paths import HubPathLayout

    sc = sc_of(hubs=[{"node": 0, "drone_fleet_parcels_h": 5.0, "drone_speed_km_h": 1000.0},
                     {"node": 3, "truck_fleet_trucks_h": 8.0}], payload={"nodes": {"2": 0.6}})
    link = plan(sc, MODEL, gamma=gamma, drones=drones, formulation="link")
    path = plan(sc, MODEL, gamma=gamma, drones=drones, formulation="path", max_path_edges=3)
    assert isinstance(build_problem(sc, MODEL, gamma=gamma, drones=drones, formulation="path",
                                    max_path_edges=3).layout, HubPathLayout)
    assert path.formulation == "path" and path.n_paths == 4  # 0-1, 0-1-2, 3-2, 3-2-1
    assert path.metrics.objective_h == pytest.approx(link.metrics.objective_h, rel=1e-6, abs=1e-9)
    assert path.metrics.parcel_latency_h == pytest.approx(link.metrics.parcel_latency_h, rel=1e-5)
    np.testing.assert_allclose(path.drone_flow_parcels_h, link.drone_flow_parcels_h, atol=1e-4)
    assert starts_ok(path, sc)
    if gamma > 0:  # unique edge flows and multipliers
        np.testing.assert_allclose(path.x_veh_h, link.x_veh_h, atol=1e-4)
        by = {(lv.kind, lv.node): lv for lv in link.limits}
        for lv in path.limits:
            assert lv.binding == by[(lv.kind, lv.node)].binding
            assert lv.value_min_per_unit == pytest.approx(by[(lv.kind, lv.node)].value_min_per_unit, rel=1e-3,
                                                          abs=1e-7)


def starts_ok(p, sc) -> bool:
    p.path_flows.paths.validate(sc.network, hubs=sc.ops.hubs.node)
    return bool(np.isin(p.path_flows.paths.start_node(sc.network), sc.ops.hubs.node).all())


def test_k_shortest_from_every_hub_is_an_upper_bound(networks_dir):
    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    link = plan(sc, test_model(), gamma=0.5, formulation="link")
    k2 = plan(sc, test_model(), gamma=0.5, formulation="path", k_shortest=2)
    assert k2.n_paths <= 2 * 3 * 23
    assert k2.metrics.objective_h >= link.metrics.objective_h * (1 - 1e-7)
    assert k2.verification.ok and starts_ok(k2, sc)


def test_several_hubs_need_path_variables():
    with pytest.raises(InputError, match="lifted") as err:
        build_problem(sc_of(), MODEL, gamma=0.5, formulation="path", path_hessian="hop-layered")
    assert err.value.parameter == "path_hessian"


@pytest.mark.parametrize("name", ["example", "sioux-falls", "anaheim", "chicago-sketch"])
@pytest.mark.parametrize("drones", [False, True])
def test_one_hub_without_limits_equals_the_paper_model(name, drones, networks_dir):
    sc = load_scenario(name, data_dir=networks_dir)
    for g in (0.5, 1.0):
        a = plan(sc, test_model(), gamma=g, drones=drones, formulation="link")
        from bimodal.planner import solve_problem

        b = solve_problem(build_problem(sc, test_model(), gamma=g, drones=drones, formulation="link",
                                        layout=HubLinkLayout))
        assert b.metrics.objective_h == pytest.approx(a.metrics.objective_h, rel=1e-6)
        np.testing.assert_allclose(b.x_veh_h, a.x_veh_h, atol=1e-4 * max(1.0, a.x_veh_h.max()))
        assert verify(sc, drones, b.x_veh_h, b.y_trucks_h).ok


def test_hub_plan_round_trips(tmp_path):
    from bimodal.results import Plan

    sc = sc_of(hubs=[{"node": 0, "drone_fleet_parcels_h": 5.0, "drone_speed_km_h": 1000.0}, {"node": 3}])
    p = plan(sc, MODEL, gamma=0.7)
    files = p.write(tmp_path)
    assert {"hubs", "limits"} <= set(files)
    back = Plan.read(files["json"], scenario=sc)
    np.testing.assert_array_equal(back.drone_flow_parcels_h, p.drone_flow_parcels_h)
    assert back.limits == p.limits and back.hub_table() == p.hub_table() and back.verification.ok
    assert back.metrics.objective_h == pytest.approx(p.metrics.objective_h, rel=1e-12)


def test_budget_below_the_cheapest_modes_is_named_with_the_numbers():
    # 20 parcels/h; trucks at $1/h per parcel (m = 1), drones at $0.1: at least $2/h
    sc = sc_of(hubs=[{"node": 0}, {"node": 3}])
    with pytest.raises(InfeasibleError, match=r"budget C0 = \$1.00/h is below \$2.00/h") as err:
        plan(sc, MODEL, gamma=0.5, budget_usd_h=1.0)
    assert err.value.parameter == "budget_usd_h" and err.value.values["needed"] == pytest.approx(2.0)
    assert plan(sc, MODEL, gamma=0.5, budget_usd_h=2.0).metrics.operational_cost_usd_h <= 2.0 + 1e-6


@pytest.mark.parametrize("form", ["link", "path"])
def test_fleets_too_small_for_all_parcels_say_by_how_much(form):
    # trucks may carry 12 of the 20 parcels/h, drones fly 5 more: 3 parcels/h have no vehicle
    sc = sc_of(hubs=[{"node": 0, "truck_fleet_trucks_h": 12.0, "drone_fleet_parcels_h": 5.0},
                     {"node": 3, "truck_fleet_trucks_h": 0.0, "drone_fleet_parcels_h": 0.0}])
    with pytest.raises(InfeasibleError, match=r"demand is 20 parcels/h, but the truck fleets carry at most 12 and the "
                                              r"drone fleets fly at most 5: short by 3 parcels/h") as err:
        plan(sc, MODEL, gamma=0.5, formulation=form, max_path_edges=3 if form == "path" else None)
    assert err.value.parameter == "truck_fleet_trucks_h"
    # one more parcel/h of drone fleet each way still leaves it short; enough fleet plans
    ok = sc_of(hubs=[{"node": 0, "truck_fleet_trucks_h": 12.0, "drone_fleet_parcels_h": 8.0},
                     {"node": 3, "truck_fleet_trucks_h": 0.0, "drone_fleet_parcels_h": 0.0}])
    p = plan(ok, MODEL, gamma=0.5, formulation=form, max_path_edges=3 if form == "path" else None)
    assert p.verification.ok


# ---------------------------------------------------------------- the several-hub decomposition


def _decompose_from_hubs_reference(network, hub_nodes, x):
    """decompose_from_hubs as it was before it sliced the CSR arrays (per-path lists,
    ``PathSet.from_edge_lists``, the residual through ``edge_incidence()``): the reference."""
    from bimodal.decomposition import PathFlows, decompose_flows
    from bimodal.network import RoadNetwork
    from bimodal.paths import PathSet

    net = network
    n = net.n_nodes
    net_out = -(net.incidence @ x)
    t = np.maximum(net_out[hub_nodes], 0.0)
    s = n
    tail = np.concatenate([net.tail, np.full(hub_nodes.size, s)])
    head = np.concatenate([net.head, hub_nodes])
    through = np.concatenate([np.ones(n, dtype=bool), [True]])
    big = RoadNetwork(name=f"{net.name} (+ super-source)", node_ids=np.arange(n + 1), tail=tail, head=head,
                      length_km=np.ones(tail.size), edge_class=np.zeros(tail.size, dtype=np.int64),
                      class_names=("road",), nominal_flow_veh_h=np.zeros(tail.size), through=through)
    xa = np.concatenate([x, t])
    y = np.maximum(big.incidence @ xa, 0.0)
    y[s] = 0.0
    pf = decompose_flows(big, s, xa, y, conservation_tol=1e-5)
    keep = np.ones(pf.paths.edges.size, dtype=bool)
    keep[pf.paths.indptr[:-1]] = False
    lists = np.split(pf.paths.edges[keep], pf.paths.indptr[1:-1] - np.arange(1, pf.paths.n_paths)) \
        if pf.paths.n_paths else []
    paths = PathSet.from_edge_lists(net, int(hub_nodes[0]), [e.tolist() for e in lists])
    return PathFlows(paths=paths, flow_veh_h=pf.flow_veh_h, cycle_flow_cancelled_veh_h=pf.cycle_flow_cancelled_veh_h,
                     residual_max=float(np.abs(paths.edge_incidence() @ pf.flow_veh_h - x).max(initial=0.0)))


def _grid(rows: int, cols: int):
    """A two-way street grid, rows x cols nodes."""
    from bimodal.network import RoadNetwork

    idx = np.arange(rows * cols).reshape(rows, cols)
    pairs = np.concatenate([np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
                            np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1)])
    tail, head = np.concatenate([pairs[:, 0], pairs[:, 1]]), np.concatenate([pairs[:, 1], pairs[:, 0]])
    m = tail.size
    return RoadNetwork("grid", np.arange(1, idx.size + 1), tail, head, np.ones(m), np.zeros(m, np.int64),
                       ("road",), np.zeros(m), np.ones(idx.size, bool))


def _hub_walk_flows(net, cols: int, hubs, rng, n_walks: int, max_len: int, acyclic: bool) -> np.ndarray:
    """Edge flows of random self-avoiding walks from random hubs (through other hubs, some
    ending at one), plus circulations on grid squares: what a several-hub optimum may hold;
    ``acyclic``: only edges to a higher node index, no circulations (a sum without cycles)."""
    out = [[] for _ in range(net.n_nodes)]
    for e, t in enumerate(net.tail.tolist()):
        out[t].append(e)
    x = np.zeros(net.n_edges)
    for _ in range(n_walks):
        u = int(rng.choice(hubs))
        seen, edges = {u}, []
        for _ in range(int(rng.integers(1, max_len + 1))):
            nxt = [e for e in out[u] if int(net.head[e]) not in seen
                   and not (acyclic and net.head[e] < u)]
            if not nxt:
                break
            e = nxt[int(rng.integers(len(nxt)))]
            edges.append(e)
            u = int(net.head[e])
            seen.add(u)
        x[edges] += 10.0 ** rng.uniform(-2.0, 2.0)  # magnitudes apart: round-off depends on the order of sums
    eid = {(int(t), int(h)): e for e, (t, h) in enumerate(zip(net.tail, net.head))}
    # circulations on squares a, a+1, a+1+cols, a+cols (where those edges exist)
    for a in rng.integers(0, net.n_nodes, 0 if acyclic else 4).tolist():
        sq = [(a, a + 1), (a + 1, a + 1 + cols), (a + 1 + cols, a + cols), (a + cols, a)]
        if all(p in eid for p in sq):
            x[[eid[p] for p in sq]] += rng.uniform(0.5, 5.0)
    return x


@pytest.mark.parametrize("walks", ["compiled", "interpreted"])
@pytest.mark.parametrize("seed", range(6))
def test_decompose_from_hubs_equals_the_per_path_reference_to_the_bit(seed, walks, monkeypatch):
    from bimodal import decomposition
    from bimodal.layouts.hubs import decompose_from_hubs

    if walks == "compiled":
        if decomposition._kernel() is None:
            pytest.skip("bimodal._peel was not built (setup.py's optional extension)")
        monkeypatch.setattr(decomposition, "_COMPILED_MIN_EDGES", 0)
    else:
        monkeypatch.setattr(decomposition, "_kernel", lambda: None)
    rng = np.random.default_rng(1400 + seed)
    net = _grid(12, 15)
    hubs = rng.choice(net.n_nodes, size=int(rng.integers(2, 5)), replace=False)
    acyclic = seed >= 3  # then the residual is the paths' round-off alone, its bits the order of the sums
    x = _hub_walk_flows(net, 15, hubs, rng, 300, 40, acyclic)
    if seed % 2:  # solver-like round-off
        x = x * (1 + 1e-12 * rng.standard_normal(x.size))
    new, ref = decompose_from_hubs(net, hubs, x), _decompose_from_hubs_reference(net, hubs, x)
    assert ref.paths.n_paths > 50 and (ref.cycle_flow_cancelled_veh_h == 0) == acyclic
    assert set(new.paths.start_node(net).tolist()) <= set(hubs.tolist())
    for name in ("hub", "n_nodes", "n_edges"):
        assert getattr(new.paths, name) == getattr(ref.paths, name), name
    for name in ("indptr", "edges", "end_node"):
        a, b = getattr(new.paths, name), getattr(ref.paths, name)
        assert a.dtype == b.dtype == np.int64 and np.array_equal(a, b), name
        assert not a.flags.writeable, name
    assert new.flow_veh_h.tobytes() == ref.flow_veh_h.tobytes() and not new.flow_veh_h.flags.writeable
    assert new.cycle_flow_cancelled_veh_h == ref.cycle_flow_cancelled_veh_h
    assert new.residual_max == ref.residual_max
    assert new.cycle_edge_flow_veh_h is None and ref.cycle_edge_flow_veh_h is None
    assert new.edge_flow_veh_h().tobytes() == ref.edge_flow_veh_h().tobytes()


def test_decompose_from_hubs_of_no_flow_has_no_paths():
    from bimodal.layouts.hubs import decompose_from_hubs

    net = _grid(3, 4)
    hubs = np.array([0, 5])
    new, ref = decompose_from_hubs(net, hubs, np.zeros(net.n_edges)), \
        _decompose_from_hubs_reference(net, hubs, np.zeros(net.n_edges))
    assert new.paths.n_paths == ref.paths.n_paths == 0 and new.paths.indptr.tolist() == [0]
    assert new.residual_max == ref.residual_max == 0.0 and new.paths.hub == ref.paths.hub == 0
