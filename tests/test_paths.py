"""Tests for bimodal.paths: enumeration, counting, limits and k shortest paths."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from bimodal.errors import InputError
from bimodal.network import RoadNetwork
from bimodal.paths import PathLimitError, PathSet, count_paths, enumerate_paths, k_shortest_paths

DATA = Path(os.environ.get("BIMODAL_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "networks")
SIOUX = DATA / "SiouxFalls" / "SiouxFalls_net.tntp"


def make_net(edges, through=None, n=None, weights=None) -> RoadNetwork:
    """Small network from (tail, head) pairs of node indices."""
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    n = int(e.max()) + 1 if n is None else n
    m = e.shape[0]
    thr = np.ones(n, bool) if through is None else np.asarray(through, bool)
    length = np.ones(m) if weights is None else np.asarray(weights, float)
    return RoadNetwork("test", np.arange(1, n + 1), e[:, 0], e[:, 1], length, np.zeros(m, np.int64),
                       ("road",), np.zeros(m), thr)


def load_sioux_falls() -> RoadNetwork:
    """Sioux Falls road graph (through the TNTP reader when present, else a tiny parser)."""
    if not SIOUX.exists():
        pytest.skip(f"network data not found at {SIOUX}")
    try:
        from bimodal.tntp import load_tntp  # written concurrently; use it once it exists

        t = load_tntp(SIOUX)
        tails, heads = np.asarray(t.init_node), np.asarray(t.term_node)
    except ImportError:
        rows, meta = [], True
        for line in SIOUX.read_text().splitlines():
            if meta:
                meta = "<END OF METADATA>" not in line
                continue
            line = line.strip().rstrip(";").strip()
            if line and not line.startswith("~"):
                rows.append(line.split()[:2])
        a = np.array(rows, dtype=np.int64)
        tails, heads = a[:, 0], a[:, 1]
    ids = np.unique(np.concatenate([tails, heads]))
    net = RoadNetwork("SiouxFalls", ids, np.searchsorted(ids, tails), np.searchsorted(ids, heads),
                      np.ones(tails.size), np.zeros(tails.size, np.int64), ("road",),
                      np.zeros(tails.size), np.ones(ids.size, bool))
    return net


def node_lists(ps: PathSet, net: RoadNetwork) -> list[tuple[int, ...]]:
    return sorted(tuple(int(v) for v in ps.nodes_of(p, net)) for p in range(ps.n_paths))


# ---------------------------------------------------------------------- hand networks
def test_diamond_exact_paths():
    # 0 -> 1 -> 3, 0 -> 2 -> 3, 3 -> 4
    net = make_net([(0, 1), (0, 2), (1, 3), (2, 3), (3, 4)])
    ps = enumerate_paths(net, 0, 3)
    assert node_lists(ps, net) == sorted([(0, 1), (0, 2), (0, 1, 3), (0, 2, 3), (0, 1, 3, 4), (0, 2, 3, 4)])
    assert list(ps.lengths()) == sorted(ps.lengths())  # length-sorted
    ps.validate(net)
    assert node_lists(enumerate_paths(net, 0, 2), net) == sorted([(0, 1), (0, 2), (0, 1, 3), (0, 2, 3)])


def test_zone_is_end_only_and_hub_zone_starts():
    # node 1 is a zone: 0 -> 1 ends there, 0 -> 1 -> 2 is forbidden; hub 0 is a zone too
    net = make_net([(0, 1), (1, 2), (0, 3), (3, 2), (2, 1)], through=[False, False, True, True])
    ps = enumerate_paths(net, 0, 4)
    assert node_lists(ps, net) == sorted([(0, 1), (0, 3), (0, 3, 2), (0, 3, 2, 1)])
    ps.validate(net)


def test_cycle_and_no_return_to_hub():
    # 0 <-> 1 <-> 2 <-> 0: paths never return to 0 nor revisit nodes
    net = make_net([(0, 1), (1, 0), (1, 2), (2, 1), (2, 0), (0, 2)])
    ps = enumerate_paths(net, 0, 5)
    assert node_lists(ps, net) == sorted([(0, 1), (0, 2), (0, 1, 2), (0, 2, 1)])


def test_parallel_edges_are_distinct_paths():
    net = make_net([(0, 1), (0, 1), (1, 2)])
    ps = enumerate_paths(net, 0, 2)
    assert ps.n_paths == 4
    assert sorted(map(tuple, (ps.edges_of(p).tolist() for p in range(4)))) == [(0,), (0, 2), (1,), (1, 2)]


def test_destinations_filter():
    net = make_net([(0, 1), (0, 2), (1, 3), (2, 3), (3, 4)])
    ps = enumerate_paths(net, 0, 3, destinations=np.array([3]))
    assert node_lists(ps, net) == sorted([(0, 1, 3), (0, 2, 3)])
    mask = np.zeros(5, bool)
    mask[[1, 4]] = True
    assert node_lists(enumerate_paths(net, 0, 3, destinations=mask), net) == sorted(
        [(0, 1), (0, 1, 3, 4), (0, 2, 3, 4)])
    assert count_paths(net, 0, 3, destinations=mask) == 3


def test_incidences():
    net = make_net([(0, 1), (0, 2), (1, 3), (2, 3), (3, 4)])
    ps = enumerate_paths(net, 0, 3)
    a, b = ps.edge_incidence(), ps.end_incidence()
    assert a.shape == (5, ps.n_paths) and b.shape == (5, ps.n_paths)
    dense = a.toarray()
    for p in range(ps.n_paths):
        assert set(np.flatnonzero(dense[:, p])) == set(ps.edges_of(p).tolist())
        assert np.flatnonzero(b.toarray()[:, p]).tolist() == [ps.nodes_of(p, net)[-1]]
    assert np.allclose(b.sum(axis=0), 1)
    f = np.arange(1.0, ps.n_paths + 1)
    # conservation: inflow - outflow at v != hub equals the flow ending at v
    assert np.allclose((net.incidence @ (a @ f))[1:], (b @ f)[1:])


def test_subset_and_from_edge_lists():
    net = make_net([(0, 1), (0, 2), (1, 3), (2, 3), (3, 4)])
    ps = enumerate_paths(net, 0, 3)
    sub = ps.subset(ps.end_node == 3)
    assert node_lists(sub, net) == [(0, 1, 3), (0, 2, 3)]
    again = PathSet.from_edge_lists(net, 0, [ps.edges_of(p) for p in range(ps.n_paths)])
    assert np.array_equal(again.edges, ps.edges) and np.array_equal(again.end_node, ps.end_node)


def test_validate_rejects_bad_paths():
    net = make_net([(0, 1), (1, 2), (2, 1)])
    with pytest.raises(InputError, match="not connected"):
        PathSet.from_edge_lists(net, 0, [[0, 2]]).validate(net)
    with pytest.raises(InputError, match="twice"):
        PathSet.from_edge_lists(net, 0, [[0, 1, 2]]).validate(net)
    with pytest.raises(InputError, match="no edges"):
        PathSet(0, 3, 3, np.array([0, 0]), np.zeros(0), np.array([1]))


def test_bad_arguments():
    net = make_net([(0, 1)])
    with pytest.raises(InputError):
        enumerate_paths(net, 5, 3)
    with pytest.raises(InputError):
        enumerate_paths(net, 0, 0)


# ---------------------------------------------------------------------- Sioux Falls
def test_sioux_falls_k8_has_1133_paths_to_all_23_nodes():
    net = load_sioux_falls()
    hub = net.index_of(10)
    ps = enumerate_paths(net, hub, 8)
    assert ps.n_paths == 1133
    assert set(ps.end_node.tolist()) == set(range(24)) - {hub}
    assert ps.lengths().max() == 8
    ps.validate(net)
    assert count_paths(net, hub, 8) == 1133 and count_paths(net, hub, 8).exact


@pytest.mark.parametrize("k", [1, 3, 6, 9])
def test_sioux_falls_matches_networkx(k):
    nx = pytest.importorskip("networkx")
    net = load_sioux_falls()
    g = nx.DiGraph()
    g.add_edges_from(zip(net.tail.tolist(), net.head.tolist()))
    hub = net.index_of(10)
    expect = sorted(tuple(p) for v in range(24) if v != hub for p in nx.all_simple_paths(g, hub, v, cutoff=k))
    ps = enumerate_paths(net, hub, k)
    assert node_lists(ps, net) == expect
    assert count_paths(net, hub, k) == len(expect)


def test_chunked_expansion_finds_the_same_paths():
    import bimodal.paths as paths

    net = load_sioux_falls()
    hub = net.index_of(10)
    full = enumerate_paths(net, hub, 9)
    # tiny chunks force the stack through many partial batches
    chunked = list(paths._expand(net, hub, 9, None, chunk_rows=7))
    assert sum(b[1].shape[0] for b in chunked) == full.n_paths
    got = sorted(tuple(b.tolist()) for _, _, e in chunked for b in e)
    assert got == sorted(tuple(full.edges_of(p).tolist()) for p in range(full.n_paths))


def test_limit_refusal():
    net = load_sioux_falls()
    hub = net.index_of(10)
    with pytest.raises(PathLimitError) as info:
        enumerate_paths(net, hub, 8, max_paths=1000)
    err = info.value
    assert isinstance(err, InputError)
    assert err.limit == 1000 and err.count_at_least > 1000
    assert "more than 1,000 paths from hub 10 with at most 8 edges" in str(err)
    assert "formulation='link'" in str(err) and "k_shortest" in str(err) and "--" not in str(err)
    c = count_paths(net, hub, 8, limit=1000)
    assert not c.exact and c > 1000
    assert count_paths(net, hub, 8, limit=1133).exact


# ---------------------------------------------------------------------- k shortest paths
def random_net(n: int, m: int, rng: np.random.Generator, zones: int = 0) -> RoadNetwork:
    pairs: set[tuple[int, int]] = set()
    while len(pairs) < m:
        a, b = (int(v) for v in rng.integers(0, n, 2))
        if a != b:
            pairs.add((a, b))
    through = np.ones(n, bool)
    through[rng.choice(n, zones, replace=False)] = False
    return make_net(sorted(pairs), through, n)


def networkx_k_shortest(net, hub, k, w):
    """Reference: networkx.shortest_simple_paths on the graph without zones' out-edges
    (so zones can only end paths) and without edges into the hub."""
    import itertools

    nx = pytest.importorskip("networkx")
    g = nx.DiGraph()
    g.add_nodes_from(range(net.n_nodes))
    for e, (a, b) in enumerate(zip(net.tail.tolist(), net.head.tolist())):
        if (net.through[a] or a == hub) and b != hub:
            g.add_edge(a, b, weight=float(w[e]))
    out = {}
    for t in range(net.n_nodes):
        if t == hub or not nx.has_path(g, hub, t):
            continue
        paths = list(itertools.islice(nx.shortest_simple_paths(g, hub, t, weight="weight"), k))
        out[t] = [(nx.path_weight(g, p, "weight"), tuple(p)) for p in paths]
    return out


@pytest.mark.parametrize("seed", range(40))
def test_k_shortest_matches_networkx(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 16))
    net = random_net(n, int(rng.integers(n, 4 * n)), rng, zones=int(rng.integers(0, 4)))
    w = rng.uniform(0.1, 5.0, net.n_edges)  # continuous weights: no ties, paths unique
    hub, k = int(rng.integers(0, n)), int(rng.integers(1, 8))
    ps = k_shortest_paths(net, hub, k, w)
    ps.validate(net)
    ref = networkx_k_shortest(net, hub, k, w)
    assert set(ps.end_node.tolist()) == set(ref)
    cost = ps.costs(w)
    for t, expect in ref.items():
        sel = np.flatnonzero(ps.end_node == t)
        got = [(cost[p], tuple(ps.nodes_of(p, net).tolist())) for p in sel]
        assert [g[1] for g in got] == [e[1] for e in expect]
        np.testing.assert_allclose([g[0] for g in got], [e[0] for e in expect])


@pytest.mark.parametrize("seed", range(20))
def test_k_shortest_costs_match_networkx_with_ties_and_zero_weights(seed):
    rng = np.random.default_rng(1000 + seed)
    n = int(rng.integers(6, 14))
    net = random_net(n, int(rng.integers(n, 4 * n)), rng, zones=int(rng.integers(0, 3)))
    w = np.round(rng.uniform(0.0, 3.0, net.n_edges))  # many ties and zeros
    hub, k = int(rng.integers(0, n)), int(rng.integers(2, 9))
    ps = k_shortest_paths(net, hub, k, w)
    ps.validate(net)
    cost = ps.costs(w)
    for t, expect in networkx_k_shortest(net, hub, k, w).items():
        np.testing.assert_allclose(cost[ps.end_node == t], [e[0] for e in expect])
    keys = [tuple(ps.edges_of(p).tolist()) for p in range(ps.n_paths)]
    assert len(set(keys)) == len(keys)


def test_k_shortest_equals_sorted_enumeration_on_sioux_falls():
    # with k large enough and K unbounded the k shortest are a prefix of all paths by cost
    net = load_sioux_falls()
    hub = net.index_of(10)
    rng = np.random.default_rng(3)
    w = rng.uniform(1.0, 2.0, net.n_edges)
    ps = k_shortest_paths(net, hub, 6, w, destinations=np.array([0, 12, 19]))
    allp = enumerate_paths(net, hub, 23, destinations=np.array([0, 12, 19]))
    c_all = allp.costs(w)
    cost = ps.costs(w)
    for t in (0, 12, 19):
        np.testing.assert_allclose(cost[ps.end_node == t], np.sort(c_all[allp.end_node == t])[:6])


def test_k_shortest_parallel_edges_and_zones():
    # two parallel 0->1 edges; node 1 is a zone, so 0->1->2 is forbidden; 2 via 3
    net = make_net([(0, 1), (0, 1), (1, 2), (0, 3), (3, 2)], through=[False, False, True, True])  # hub 0 a zone too
    w = np.array([1.0, 2.0, 0.1, 1.0, 1.0])
    ps = k_shortest_paths(net, 0, 3, w)
    got = {int(t): [ps.edges_of(p).tolist() for p in np.flatnonzero(ps.end_node == t)] for t in (1, 2, 3)}
    assert got == {1: [[0], [1]], 2: [[3, 4]], 3: [[3]]}


def test_k_shortest_bad_input():
    net = make_net([(0, 1)])
    with pytest.raises(InputError):
        k_shortest_paths(net, 0, 0, np.ones(1))
    with pytest.raises(InputError):
        k_shortest_paths(net, 0, 2, -np.ones(1))
    with pytest.raises(InputError):
        k_shortest_paths(net, 0, 2, np.ones(3))


@pytest.mark.parametrize("seed", range(8))
def test_k_shortest_on_grids_with_many_detours(seed):
    # two-way grids make many deviations loop back through the path (the repair search)
    rng = np.random.default_rng(2000 + seed)
    rows, cols = (int(v) for v in rng.integers(3, 6, 2))
    edges = []
    for r in range(rows):
        for c in range(cols):
            u = r * cols + c
            if c + 1 < cols:
                edges += [(u, u + 1), (u + 1, u)]
            if r + 1 < rows:
                edges += [(u, u + cols), (u + cols, u)]
    n = rows * cols
    through = np.ones(n, bool)
    through[rng.choice(n, 2, replace=False)] = False
    net = make_net(edges, through, n)
    w = rng.uniform(0.5, 2.0, net.n_edges)
    hub, k = int(rng.integers(0, n)), 8
    ps = k_shortest_paths(net, hub, k, w)
    ps.validate(net)
    cost = ps.costs(w)
    for t, expect in networkx_k_shortest(net, hub, k, w).items():
        sel = np.flatnonzero(ps.end_node == t)
        assert [tuple(ps.nodes_of(p, net).tolist()) for p in sel] == [e[1] for e in expect]
        np.testing.assert_allclose(cost[sel], [e[0] for e in expect])


# ---------------------------------------------------------------------- frozen copies
def test_path_set_copies_the_callers_arrays():
    net = make_net([(0, 1), (1, 2), (0, 2)])
    indptr, edges, end = np.array([0, 1, 3]), np.array([2, 0, 1]), np.array([2, 2])
    ps = PathSet(0, 3, 3, indptr, edges, end)
    assert indptr.flags.writeable and edges.flags.writeable  # the caller's arrays are not frozen in place
    view = edges[:]
    view[0] = 1  # writing through a view of the caller's array
    edges[1] = 2
    assert ps.edges.tolist() == [2, 0, 1] and ps.edges_of(0).tolist() == [2]
    with pytest.raises(ValueError):
        ps.edges[0] = 0
    ps.validate(net)


@pytest.mark.parametrize("change, match", [
    (dict(edges=np.array([2.5, 0, 1])), r"edges has dtype float64 \(or values that are not whole numbers\)"),
    (dict(end_node=np.array([True, True])), r"end_node has dtype bool"),
    (dict(indptr=np.array([[0, 1, 3]])), r"indptr has shape \(1, 3\), expected one dimension"),
    (dict(hub=1.0), r"hub is 1.0, expected an integer"),
    (dict(n_nodes=True), r"n_nodes is True, expected an integer"),
    (dict(n_edges=-1), r"must be >= 0"),
])
def test_path_set_refuses_what_is_not_integers(change, match):
    args = dict(hub=0, n_nodes=3, n_edges=3, indptr=np.array([0, 1, 3]), edges=np.array([2, 0, 1]),
                end_node=np.array([2, 2]))
    args.update(change)
    with pytest.raises(InputError, match=match):
        PathSet(**args)


def test_path_limit_error_names_parameters_not_flags():
    net = load_sioux_falls()
    with pytest.raises(PathLimitError) as info:
        enumerate_paths(net, net.index_of(10), 8, max_paths=10)
    msg = str(info.value)
    assert "max_path_edges" in msg and "k_shortest" in msg and "formulation='link'" in msg
    assert "--" not in msg and info.value.parameter == "max_path_edges"
