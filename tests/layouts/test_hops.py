"""Tests of bimodal.layouts.hops: the hop-layered QP of P_K, its pruning and decomposition.

The network of the hand-checked tests (hub 0, demand at 1 and 2, node 3 without demand)::

    e0: 0 -> 1    e1: 1 -> 2    e2: 0 -> 2    e3: 2 -> 3    e4: 2 -> 0

With K = 2 the layered copies are (e0, 0), (e2, 0) and (e1, 1): (e3, 1) leads to node 3,
which has no demand, and e4 enters the hub. The arrivals are (1, 1), (2, 1) and (2, 2).
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from bimodal.errors import InfeasibleError, InputError
from bimodal.formulation import KShortestPaths
from bimodal.layouts import HopLayout, build_hop_layout
from bimodal.layouts.hops import _erase_cycles, decompose_hop_flows
from bimodal.paths import enumerate_paths
from bimodal.planner import solve_problem
from bimodal.problem import budget_in_trucks, build_problem
from bimodal.reach import reachable_nodes, truck_capacity_trucks_h
from bimodal.scenario import load_scenario

from conftest import random_scenario, small_scenario, test_model, unit_model

EDGES = [(0, 1), (1, 2), (0, 2), (2, 3), (2, 0)]


def _scenario(**kw):
    args = dict(n_nodes=4, demand=[0, 4, 6, 0], m=1, truck_usd_h=0.2, drone_usd_h=0.5, budget_usd_h=3.5,
                drone_km=[0, 1, 2, 3])
    args.update(kw)
    return small_scenario(EDGES, **args)


def _hop(sc, K, drones=True, reachable=None, n_paths=0):
    c, r = budget_in_trucks(sc)
    reach = reachable_nodes(sc) if reachable is None else reachable
    return build_hop_layout(sc, drones, reach, K, truck_capacity_trucks_h(sc), c, r, n_paths)


# ---------------------------------------------------------------------------- structure
def test_copies_arrivals_and_rows_by_hand():
    lay, rows = _hop(_scenario(), 2, n_paths=3)
    assert isinstance(lay, HopLayout) and lay.max_edges == 2 and lay.n_paths == 3
    np.testing.assert_array_equal(lay.copy_edge, [0, 2, 1])
    np.testing.assert_array_equal(lay.copy_layer, [0, 0, 1])
    np.testing.assert_array_equal(lay.arrival_node, [1, 2, 2])
    np.testing.assert_array_equal(lay.arrival_layer, [1, 1, 2])
    assert lay.n_z == 6 and lay.formulation == "path" and not lay.diagonal_hessian and lay.decomposes
    # conservation at (1, 1), (2, 1), (2, 2): inflow - outflow - arrivals = 0
    np.testing.assert_array_equal(rows.A_eq.toarray(), [[1, 0, -1, -1, 0, 0],
                                                        [0, 1, 0, 0, -1, 0],
                                                        [0, 0, 1, 0, 0, -1]])
    np.testing.assert_array_equal(rows.b_eq, np.zeros(3))
    # with drones: y_1 <= 4, y_2 <= 6 (both layers together), then the budget row
    # (cT - m cD) sum y = -0.3 sum y <= C0 - cD D = 3.5 - 5
    np.testing.assert_allclose(rows.A_ineq.toarray(), [[0, 0, 0, 1, 0, 0],
                                                       [0, 0, 0, 0, 1, 1],
                                                       [0, 0, 0, -0.3, -0.3, -0.3]])
    np.testing.assert_allclose(rows.b_ineq, [4, 6, -1.5])
    np.testing.assert_array_equal(lay.lb, np.zeros(6))
    np.testing.assert_array_equal(lay.ub, np.full(6, np.inf))
    assert lay.y_offset is None


def test_without_drones_the_demand_rows_are_equalities():
    lay, rows = _hop(_scenario(budget_usd_h=100.0), 2, drones=False)
    assert rows.A_ineq is None and rows.b_ineq is None
    assert rows.A_eq.shape == (5, 6)
    np.testing.assert_array_equal(rows.A_eq.toarray()[3:], [[0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 1]])
    np.testing.assert_array_equal(rows.b_eq, [0, 0, 0, 4, 6])


def test_maps_sum_the_layers():
    lay, _ = _hop(_scenario(), 2)
    # x_e = sum over k of the copies (e, k); y_v = sum over k of the arrivals (v, k)
    np.testing.assert_array_equal(lay.x_of_z.toarray(), [[1, 0, 0, 0, 0, 0],
                                                         [0, 0, 1, 0, 0, 0],
                                                         [0, 1, 0, 0, 0, 0],
                                                         [0, 0, 0, 0, 0, 0],
                                                         [0, 0, 0, 0, 0, 0]])
    np.testing.assert_array_equal(lay.y_of_z.toarray(), [[0, 0, 0, 0, 0, 0],
                                                         [0, 0, 0, 1, 0, 0],
                                                         [0, 0, 0, 0, 1, 1],
                                                         [0, 0, 0, 0, 0, 0]])
    x, y = lay.split(np.array([3.0, 5.0, 1.0, 2.0, 5.0, 1.0]))
    np.testing.assert_array_equal(x, [3, 1, 5, 0, 0])
    np.testing.assert_array_equal(y, [0, 2, 6, 0])


def test_one_layer_is_the_direct_edges():
    lay, rows = _hop(_scenario(), 1)
    np.testing.assert_array_equal(lay.copy_edge, [0, 2])
    np.testing.assert_array_equal(lay.copy_layer, [0, 0])
    np.testing.assert_array_equal(lay.arrival_node, [1, 2])
    np.testing.assert_array_equal(lay.arrival_layer, [1, 1])
    assert rows.A_eq.shape == (2, 4)


def test_layers_beyond_the_last_useful_one_are_pruned():
    # from layer 2 on, only e3 (to node 3, no demand) could be taken: K = 5 is K = 2
    a, ra = _hop(_scenario(), 2)
    b, rb = _hop(_scenario(), 5)
    for name in ("copy_edge", "copy_layer", "arrival_node", "arrival_layer"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (ra.A_eq != rb.A_eq).nnz == 0 and b.max_edges == 5


def test_zones_are_not_passed_and_the_hub_not_reentered():
    # node 1 a zone: e1 (1 -> 2) is never copied; node 2 reached by e2 only
    sc = _scenario(through=[True, False, True, True])
    lay, _ = _hop(sc, 3)
    assert 1 not in lay.copy_edge and 4 not in lay.copy_edge and 3 not in lay.copy_edge
    np.testing.assert_array_equal(lay.arrival_node, [1, 2])


@pytest.mark.parametrize("name", ["copy_edge", "copy_layer", "arrival_node", "arrival_layer", "lb", "ub"])
def test_arrays_are_read_only(name):
    lay, _ = _hop(_scenario(), 2)
    with pytest.raises(ValueError, match="read-only"):
        getattr(lay, name)[0] = 0


def test_maps_are_read_only():
    lay, _ = _hop(_scenario(), 2)
    with pytest.raises(ValueError, match="read-only"):
        lay.x_of_z.data[0] = 2.0
    with pytest.raises(ValueError, match="read-only"):
        lay.y_of_z.indices[0] = 0


def test_build_problem_records_P_K_and_the_longest_path_as_K():
    sc = _scenario(formulation="path", max_path_edges=4)
    prob = build_problem(sc, unit_model(), gamma=0.5, path_hessian="hop-layered")
    assert isinstance(prob.layout, HopLayout) and not prob.is_relaxation
    # P_4 to the destinations: 0-1, 0-2, 0-1-2; the longest has 2 edges, so 2 layers
    assert prob.n_paths == prob.layout.n_paths == 3
    assert prob.layout.max_edges == 2


def test_hop_layout_of_k_shortest_paths_is_refused():
    sc = _scenario(formulation="path")
    with pytest.raises(InputError, match="hop-layered"):
        build_problem(sc, unit_model(), gamma=0.5, k_shortest=2, path_hessian="hop-layered")
    with pytest.raises(InputError, match="the hop-layered QP needs the full path set") as info:
        build_problem(sc, unit_model(), gamma=0.5, formulation=KShortestPaths(2), layout=HopLayout)
    assert info.value.parameter == "path_hessian"


# ---------------------------------------------------------------------------- Hypothesis: P_K is covered
@st.composite
def networks(draw):
    n = draw(st.integers(3, 6))
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    edges = draw(st.lists(st.sampled_from(pairs), min_size=1, max_size=12, unique=True))
    demand = [0.0, 2.0] + [draw(st.sampled_from([0.0, 1.0, 3.0])) for _ in range(n - 2)]
    through = [True] + [draw(st.booleans()) for _ in range(n - 1)]
    K = draw(st.integers(1, 4))
    return small_scenario(edges, n_nodes=n, demand=demand, through=through, m=1, truck_usd_h=0.2,
                          budget_usd_h=1e6), K


def _states_kept(sc, K):
    """(edge, layer) copies on some hub-rooted walk of <= K usable edges ending at a destination,
    by a breadth-first search over (node, layer) states: the definition, not the vectorised code."""
    net = sc.network
    usable = net.truck_usable(sc.hub)
    dest = reachable_nodes(sc) & (sc.demand_parcels_h > 0)
    fwd = {(sc.hub, 0)}
    queue = deque(fwd)
    while queue:
        v, k = queue.popleft()
        if k == K:
            continue
        for e in np.flatnonzero(usable & (net.tail == v)):
            s = (int(net.head[e]), k + 1)
            if s not in fwd:
                fwd.add(s)
                queue.append(s)

    good: dict[tuple[int, int], bool] = {}
    for k in range(K, -1, -1):
        for v in range(net.n_nodes):
            ok = k >= 1 and bool(dest[v])
            if k < K:
                outs = np.flatnonzero(usable & (net.tail == v))
                ok = ok or any(good[(int(net.head[e]), k + 1)] for e in outs)
            good[(v, k)] = ok
    copies = {(int(e), k) for k in range(K) for e in np.flatnonzero(usable)
              if (int(net.tail[e]), k) in fwd and good[(int(net.head[e]), k + 1)]}
    arrivals = {(v, k) for (v, k) in fwd if k >= 1 and dest[v]}
    return copies, arrivals


@settings(max_examples=80, deadline=None)
@given(networks())
def test_copies_are_exactly_those_on_a_walk_to_a_destination(case):
    sc, K = case
    lay, rows = _hop(sc, K)
    copies, arrivals = _states_kept(sc, K)
    assert set(zip(lay.copy_edge.tolist(), lay.copy_layer.tolist())) == copies
    assert set(zip(lay.arrival_node.tolist(), lay.arrival_layer.tolist())) == arrivals
    assert lay.n_z == len(copies) + len(arrivals)
    # every path of P_K is a chain of copies ending in an arrival
    ps = enumerate_paths(sc.network, sc.hub, K, destinations=sc.demand_parcels_h > 0)
    for p in range(ps.n_paths):
        edges = ps.edges_of(p)
        assert all((int(e), k) in copies for k, e in enumerate(edges))
        assert (int(ps.end_node[p]), len(edges)) in arrivals


# ---------------------------------------------------------------------------- decomposition
def _cycle_scenario():
    # 0 -> 1 -> 2 -> 1: with K = 3 the walk 0-1-2-1 is a layered path ending at (1, 3)
    return small_scenario([(0, 1), (1, 2), (2, 1)], n_nodes=3, demand=[0, 1, 1], m=1, truck_usd_h=0.2,
                          budget_usd_h=100, drone_km=[0, 1, 1])


def test_cycle_layout_has_the_walk():
    lay, _ = _hop(_cycle_scenario(), 3)
    np.testing.assert_array_equal(lay.copy_edge, [0, 1, 2])
    np.testing.assert_array_equal(lay.copy_layer, [0, 1, 2])
    np.testing.assert_array_equal(lay.arrival_node, [1, 2, 1])
    np.testing.assert_array_equal(lay.arrival_layer, [1, 2, 3])


def test_decomposition_keeps_hop_counts_and_erases_cycles():
    sc = _cycle_scenario()
    lay, _ = _hop(sc, 3)
    # 2 trucks/h end at (1, 1), 1 at (2, 2) and 0.5 walk 0-1-2-1 to end at (1, 3)
    z = np.array([3.5, 1.5, 0.5, 2.0, 1.0, 0.5])
    pf = decompose_hop_flows(lay, sc.network, sc.hub, z)
    got = {tuple(pf.paths.edges_of(p)): f for p, f in enumerate(pf.flow_veh_h)}
    # the walk's cycle 1-2-1 is erased: its flow joins the path 0-1
    assert got == {(0,): pytest.approx(2.5), (0, 1): pytest.approx(1.0)}
    assert pf.cycle_flow_cancelled_veh_h == pytest.approx(0.5)
    assert pf.paths.lengths().max() <= 3
    pf.paths.validate(sc.network)
    # the residual is the erased cycle's edge flow: x has 0.5 more on e1 and e2 than the paths
    assert pf.residual_max == pytest.approx(0.5)
    np.testing.assert_allclose(pf.end_flow(), [0, 2.5, 1.0])


def test_decomposition_without_cycles_reproduces_x():
    sc = _scenario()
    lay, _ = _hop(sc, 2)
    z = np.array([3.0, 5.0, 1.0, 2.0, 5.0, 1.0])
    pf = lay.path_flows(sc.network, sc.hub, z, lay.x_of_z @ z, 1e-5)
    got = {tuple(pf.paths.edges_of(p)): f for p, f in enumerate(pf.flow_veh_h)}
    assert got == {(0,): pytest.approx(2.0), (2,): pytest.approx(5.0), (0, 1): pytest.approx(1.0)}
    assert pf.residual_max == pytest.approx(0.0, abs=1e-12) and pf.cycle_flow_cancelled_veh_h == 0.0


def test_decomposition_merges_equal_paths_from_different_layers():
    # 1 truck ends at 1 directly (layer 1), 1 walks 0-1-2-1 (layer 3): both are the path 0-1
    sc = _cycle_scenario()
    lay, _ = _hop(sc, 3)
    z = np.array([2.0, 1.0, 1.0, 1.0, 0.0, 1.0])
    pf = decompose_hop_flows(lay, sc.network, sc.hub, z)
    assert pf.paths.n_paths == 1 and list(pf.paths.edges_of(0)) == [0]
    assert pf.flow_veh_h[0] == pytest.approx(2.0)


@pytest.mark.parametrize("walk, want", [
    ([], ()),
    ([0], (0,)),
    ([0, 1], (0, 1)),
    ([0, 1, 2], (0,)),          # 0-1-2-1: the loop 1-2-1 goes
    ([0, 1, 2, 1], (0, 1)),     # 0-1-2-1-2
])
def test_erase_cycles(walk, want):
    net = _cycle_scenario().network
    assert _erase_cycles(net, np.array(walk, dtype=np.int64)) == want


# ---------------------------------------------------------------------------- moved from test_problem.py
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("gamma", [0.0, 0.4, 1.0])
@pytest.mark.parametrize("drones", [True, False])
@pytest.mark.parametrize("K", [2, 3, 5])
def test_hop_layered_path_form_equals_path_variables(seed, gamma, drones, K):
    """The hop-expanded form (no path variables) has the optimum of the paper's path form P_K."""
    sc = random_scenario(seed, formulation="path")
    model = unit_model((0.3, 0.2, 0.05))
    try:
        lifted = build_problem(sc, model, gamma=gamma, drones=drones, max_path_edges=K, path_hessian="lifted")
    except InfeasibleError:
        with pytest.raises(InfeasibleError):
            build_problem(sc, model, gamma=gamma, drones=drones, max_path_edges=K, path_hessian="hop-layered")
        return
    hop = build_problem(sc, model, gamma=gamma, drones=drones, max_path_edges=K, path_hessian="hop-layered")
    auto = build_problem(sc, model, gamma=gamma, drones=drones, max_path_edges=K)
    assert auto.is_relaxation and isinstance(hop.layout, HopLayout) and not hop.is_relaxation
    assert hop.n_paths == auto.n_paths == lifted.n_paths
    a, b = solve_problem(lifted), solve_problem(hop)
    assert b.metrics.objective_h == pytest.approx(a.metrics.objective_h, rel=1e-6, abs=1e-9)
    assert b.metrics.parcel_latency_h == pytest.approx(a.metrics.parcel_latency_h, rel=1e-5)
    # the default (link form first, kept only with a certificate) gives the same optimum
    c = solve_problem(auto)
    assert c.metrics.objective_h == pytest.approx(a.metrics.objective_h, rel=1e-6, abs=1e-9)
    assert c.formulation == "path" and c.path_flows.paths.lengths().max(initial=0) <= K
    assert c.strategy.startswith("link-relaxation")
    c.path_flows.paths.validate(sc.network)
    # the recovered paths are simple paths of P_K: at most K edges, from the hub, no zone passed
    pf = b.path_flows
    pf.paths.validate(sc.network)
    assert pf.paths.lengths().max(initial=0) <= K


def test_hop_layered_on_sioux_falls_matches_the_1133_path_variables(networks_dir):
    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    for g in (0.0, 0.5, 1.0):
        hop = build_problem(sc, test_model(), gamma=g, path_hessian="hop-layered")
        lifted = build_problem(sc, test_model(), gamma=g, path_hessian="lifted")
        assert hop.n_paths == lifted.n_paths == 1133
        assert hop.n_variables < lifted.n_variables
        a, b = solve_problem(lifted), solve_problem(hop)
        assert b.metrics.objective_h == pytest.approx(a.metrics.objective_h, rel=1e-6)
        c = solve_problem(build_problem(sc, test_model(), gamma=g))  # certified: its paths have <= 8 edges
        assert c.strategy.startswith("link-relaxation (certified)") and c.formulation == "path"
        assert c.metrics.objective_h == pytest.approx(a.metrics.objective_h, rel=1e-6)
        assert c.path_flows.paths.lengths().max() <= 8
