"""Tests for bimodal.decomposition: link flows back to hub-rooted paths."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from bimodal import decomposition
from bimodal.decomposition import PathFlows, decompose_flows
from bimodal.errors import InputError
from bimodal.network import RoadNetwork
from bimodal.paths import enumerate_paths


def pytest_generate_tests(metafunc):
    # every test on both walks, but those marked both_walks (they run both themselves)
    if "walks" in metafunc.fixturenames and not metafunc.definition.get_closest_marker("both_walks"):
        metafunc.parametrize("walks", ["compiled", "interpreted"], indirect=True)


@pytest.fixture(autouse=True)
def walks(request, monkeypatch):
    """The walks a test runs on: the compiled module (``bimodal._peel``, Cython), or the list
    code (where it was not built)."""
    which = getattr(request, "param", None)
    if which == "compiled":
        if decomposition._kernel() is None:
            pytest.skip("bimodal._peel was not built (setup.py's optional extension)")
        monkeypatch.setattr(decomposition, "_COMPILED_MIN_EDGES", 0)  # compiled at every size
    if which == "interpreted":
        monkeypatch.setattr(decomposition, "_kernel", lambda: None)
    return which


def make_net(edges, through=None, n=None) -> RoadNetwork:
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    n = int(e.max()) + 1 if n is None else n
    m = e.shape[0]
    thr = np.ones(n, bool) if through is None else np.asarray(through, bool)
    return RoadNetwork("test", np.arange(1, n + 1), e[:, 0], e[:, 1], np.ones(m), np.zeros(m, np.int64),
                       ("road",), np.zeros(m), thr)


def grid_net(rows: int, cols: int, seed: int = 0, zones: int = 0) -> RoadNetwork:
    """Bidirectional grid; the last ``zones`` nodes are zones."""
    edges = []
    idx = lambda r, c: r * cols + c  # noqa: E731
    for r in range(rows):
        for c in range(cols):
            if c + 1 < cols:
                edges += [(idx(r, c), idx(r, c + 1)), (idx(r, c + 1), idx(r, c))]
            if r + 1 < rows:
                edges += [(idx(r, c), idx(r + 1, c)), (idx(r + 1, c), idx(r, c))]
    n = rows * cols
    thr = np.ones(n, bool)
    if zones:
        thr[n - zones:] = False
    return make_net(edges, thr, n)


def check(net: RoadNetwork, hub: int, x: np.ndarray, y: np.ndarray, pf: PathFlows, cycles: bool = False):
    ps = pf.paths
    ps.validate(net)  # from the hub, connected, simple, no zone passed, no return to hub
    assert np.all(pf.flow_veh_h > 0)
    assert np.all(y[ps.end_node] > 0)
    scale = max(x.max(), y.max())
    assert pf.residual_max <= 1e-9 * scale
    total = pf.edge_flow_veh_h() + pf.cycle_edge_flow_veh_h
    np.testing.assert_allclose(total, x, atol=1e-9 * scale, rtol=0)
    end = pf.end_flow()
    keep = np.arange(net.n_nodes) != hub
    np.testing.assert_allclose(end[keep], y[keep], atol=1e-9 * scale, rtol=0)
    if not cycles:
        assert pf.cycle_flow_cancelled_veh_h == 0.0
        np.testing.assert_allclose(pf.edge_flow_veh_h(), x, atol=1e-9 * scale, rtol=0)
    # no duplicate paths
    keys = {tuple(ps.edges_of(p).tolist()) for p in range(ps.n_paths)}
    assert len(keys) == ps.n_paths


def random_flows(net, hub, k, rng, n_paths, acyclic=False):
    """Edge flows and arrivals of random flows on random paths; ``acyclic`` keeps only
    paths that climb a random node order, so that their sum has no cycle."""
    ps = enumerate_paths(net, hub, k)
    ok = np.arange(ps.n_paths)
    if acyclic:
        rank = rng.permutation(net.n_nodes)
        rank[hub] = -1
        ok = np.array([p for p in range(ps.n_paths) if np.all(np.diff(rank[ps.nodes_of(p, net)]) > 0)])
    pick = rng.choice(ok, size=min(n_paths, ok.size), replace=False)
    f = np.zeros(ps.n_paths)
    f[pick] = rng.uniform(0.5, 20.0, pick.size)
    return ps.edge_incidence() @ f, ps.end_incidence() @ f


def test_diamond_exact():
    net = make_net([(0, 1), (0, 2), (1, 3), (2, 3)])
    x = np.array([3.0, 1.0, 3.0, 1.0])
    y = np.array([0.0, 0.0, 0.0, 4.0])
    pf = decompose_flows(net, 0, x, y)
    got = sorted((tuple(pf.paths.nodes_of(p, net).tolist()), pf.flow_veh_h[p]) for p in range(pf.paths.n_paths))
    assert got == [((0, 1, 3), 3.0), ((0, 2, 3), 1.0)]
    check(net, 0, x, y, pf)


def test_delivery_along_the_way():
    # 0 -> 1 -> 2; 2 trucks stop at 1, 5 go on to 2
    net = make_net([(0, 1), (1, 2)])
    pf = decompose_flows(net, 0, np.array([7.0, 5.0]), np.array([0.0, 2.0, 5.0]))
    got = sorted((tuple(pf.paths.nodes_of(p, net).tolist()), pf.flow_veh_h[p]) for p in range(pf.paths.n_paths))
    assert got == [((0, 1), 2.0), ((0, 1, 2), 5.0)]


@pytest.mark.parametrize("seed", range(6))
def test_random_acyclic_path_flows_are_reproduced_exactly(seed):
    rng = np.random.default_rng(seed)
    net = grid_net(4, 5, zones=3)
    hub = int(rng.integers(0, 10))
    x, y = random_flows(net, hub, 7, rng, 60, acyclic=True)
    pf = decompose_flows(net, hub, x, y)
    check(net, hub, x, y, pf)


@pytest.mark.parametrize("seed", range(6))
def test_random_path_flows_with_implicit_cycles(seed):
    # sums of path flows can hold cycles (0-1-2 plus 0-2-1 puts flow on 1-2 and 2-1)
    rng = np.random.default_rng(50 + seed)
    net = grid_net(4, 5, zones=3)
    hub = int(rng.integers(0, 10))
    x, y = random_flows(net, hub, 7, rng, 80)
    pf = decompose_flows(net, hub, x, y)
    check(net, hub, x, y, pf, cycles=True)


@pytest.mark.parametrize("seed", range(6))
def test_injected_cycles_are_cancelled(seed):
    rng = np.random.default_rng(100 + seed)
    net = grid_net(4, 4)
    hub = 0
    x, y = random_flows(net, hub, 6, rng, 30, acyclic=True)
    # a reachable 4-cycle around the square 5-6-10-9 and a far one 10-11-15-14
    eid = {(int(t), int(h)): e for e, (t, h) in enumerate(zip(net.tail, net.head))}
    c1 = [eid[(5, 6)], eid[(6, 10)], eid[(10, 9)], eid[(9, 5)]]
    c2 = [eid[(10, 11)], eid[(11, 15)], eid[(15, 14)], eid[(14, 10)]]
    x = x.copy()
    x[c1] += 2.5
    x[c2] += 1.25
    pf = decompose_flows(net, hub, x, y)
    check(net, hub, x, y, pf, cycles=True)
    # cycle flow removed from x leaves an acyclic flow the paths carry exactly
    assert pf.cycle_flow_cancelled_veh_h >= 1.25 - 1e-12  # which cycles are found is not unique
    np.testing.assert_allclose(pf.edge_flow_veh_h(), x - pf.cycle_edge_flow_veh_h, atol=1e-12)
    assert np.all(pf.cycle_edge_flow_veh_h <= x + 1e-12)


def test_isolated_circulation_only():
    net = make_net([(0, 1), (1, 2), (2, 3), (3, 1)])
    x = np.array([0.0, 4.0, 4.0, 4.0])
    pf = decompose_flows(net, 0, x, np.zeros(4))
    assert pf.paths.n_paths == 0
    assert pf.cycle_flow_cancelled_veh_h == pytest.approx(4.0)
    np.testing.assert_allclose(pf.cycle_edge_flow_veh_h, x)


def test_cycle_through_hub():
    # 0 -> 1 -> 0 loop plus delivery 0 -> 2
    net = make_net([(0, 1), (1, 0), (0, 2)])
    pf = decompose_flows(net, 0, np.array([3.0, 3.0, 2.0]), np.array([0.0, 0.0, 2.0]))
    assert pf.paths.n_paths == 1 and pf.flow_veh_h[0] == 2.0
    assert pf.cycle_flow_cancelled_veh_h == pytest.approx(3.0)


def test_round_off_is_snapped():
    rng = np.random.default_rng(7)
    net = grid_net(3, 4)
    x, y = random_flows(net, 0, 6, rng, 20, acyclic=True)
    noisy_x = x * (1 + 1e-13 * rng.standard_normal(x.size)) + np.where(x == 0, 1e-14, 0.0)
    pf = decompose_flows(net, 0, noisy_x, y)
    assert pf.residual_max <= 1e-9 * x.max()
    assert np.all(y[pf.paths.end_node] > 0)


def test_rejects_bad_input():
    net = make_net([(0, 1), (1, 2), (2, 3)], through=[True, True, False, True])
    with pytest.raises(InputError, match="shape"):
        decompose_flows(net, 0, np.ones(2), np.zeros(4))
    with pytest.raises(InputError, match=">= 0"):
        decompose_flows(net, 0, np.array([-1.0, 0.0, 0.0]), np.zeros(4))
    with pytest.raises(InputError, match="zone"):
        decompose_flows(net, 0, np.array([1.0, 1.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    with pytest.raises(InputError, match="conservation"):
        decompose_flows(net, 0, np.array([2.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0, 0.0]))


def test_zero_flow():
    net = make_net([(0, 1)])
    pf = decompose_flows(net, 0, np.zeros(1), np.zeros(2))
    assert pf.paths.n_paths == 0 and pf.residual_max == 0.0


def test_solver_round_off_within_conservation_tol_is_tolerated():
    # 0 -> 1 -> 2 (zone) -> 3 ; a 1e-8 leak out of the zone and a -1e-8 flow are round-off
    net = make_net([(0, 1), (1, 2), (2, 3), (0, 3)], through=[True, True, False, True])
    x = np.array([5.0, 5.0, 1e-8, -1e-8])
    y = np.array([0.0, 0.0, 5.0, 0.0])
    pf = decompose_flows(net, 0, x, y)
    assert [tuple(pf.paths.nodes_of(p, net).tolist()) for p in range(pf.paths.n_paths)] == [(0, 1, 2)]
    assert pf.flow_veh_h[0] == pytest.approx(5.0)
    assert 0 < pf.residual_max <= 1e-7  # the dropped leak is reported, not hidden
    with pytest.raises(InputError, match=">= 0"):
        decompose_flows(net, 0, x, y, conservation_tol=1e-10)
    with pytest.raises(InputError, match="zone"):
        decompose_flows(net, 0, np.array([5.0, 5.0, 1e-8, 0.0]), y, conservation_tol=1e-10)


def test_an_absolute_tolerance_accepts_round_off_of_the_problems_scale():
    # a plan that sends almost nothing by truck (flows of 3.6e-7 trucks/h) with a solver's
    # round-off of 6e-12 at node 2 (more out than in): the relative tolerance alone (3.6e-13)
    # refuses it, the verification's tolerance in trucks/h (conservation_atol) accepts it
    net = make_net([(0, 1), (1, 2), (2, 3)])
    x = np.array([3.6e-7, 3.6e-7, 3.6e-7 + 6e-12])
    y = np.array([0.0, 0.0, 0.0, 3.6e-7 + 6e-12])
    with pytest.raises(InputError, match="conservation fails at node 3"):
        decompose_flows(net, 0, x, y)
    pf = decompose_flows(net, 0, x, y, conservation_atol=1e-10)
    assert pf.paths.n_paths == 1 and pf.flow_veh_h[0] == pytest.approx(3.6e-7, rel=1e-4)
    assert 0 < pf.residual_max <= 1e-10  # the round-off shows, it is not hidden
    with pytest.raises(InputError, match="conservation fails"):
        decompose_flows(net, 0, x, y, conservation_atol=1e-12)


def test_sioux_falls_sized_random_flows():
    # planner-style call: arrivals taken from x itself
    rng = np.random.default_rng(11)
    net = grid_net(5, 5, zones=4)
    x, _ = random_flows(net, 12, 8, rng, 400)
    y_x = np.maximum(net.incidence @ x, 0.0)
    y_x[12] = 0.0
    pf = decompose_flows(net, 12, x, y_x)
    check(net, 12, x, y_x, pf, cycles=True)


def test_path_flows_copy_the_callers_arrays():
    net = make_net([(0, 1), (1, 2)])
    ps = enumerate_paths(net, 0, 2)
    f = np.array([1.0, 2.0])
    cyc = np.zeros(2)
    pf = PathFlows(ps, f, 0.0, 0.0, cyc)
    assert f.flags.writeable and cyc.flags.writeable  # not frozen in place
    f[:][0] = -5.0  # through a view
    cyc[1] = 3.0
    assert pf.flow_veh_h.tolist() == [1.0, 2.0] and pf.cycle_edge_flow_veh_h.tolist() == [0.0, 0.0]
    with pytest.raises(ValueError):
        pf.flow_veh_h[0] = 0.0


@pytest.mark.parametrize("kw, match", [
    (dict(flow_veh_h=[1.0, -1.0]), r"flow_veh_h must be finite and >= 0"),
    (dict(flow_veh_h=[1.0, np.nan]), r"flow_veh_h must be finite and >= 0"),
    (dict(flow_veh_h=[1.0]), r"flow_veh_h has shape \(1,\), expected \(2,\)"),
    (dict(cycle_edge_flow_veh_h=np.zeros(3)), r"cycle_edge_flow_veh_h has shape \(3,\), expected \(2,\)"),
    (dict(residual_max="0"), r"residual_max is '0', expected a number"),
    (dict(paths="paths"), r"paths is str, expected a PathSet"),
])
def test_path_flows_refuse_bad_values(kw, match):
    net = make_net([(0, 1), (1, 2)])
    args = dict(paths=enumerate_paths(net, 0, 2), flow_veh_h=[1.0, 2.0], cycle_flow_cancelled_veh_h=0.0,
                residual_max=0.0, cycle_edge_flow_veh_h=None)
    args.update(kw)
    with pytest.raises(InputError, match=match):
        PathFlows(**args)


def test_decomposed_path_flows_are_frozen():
    # the decomposition builds its arrays itself and hands them over without copies: they
    # must still be read-only, as the checking constructor makes them
    rng = np.random.default_rng(5)
    net = grid_net(4, 4, zones=2)
    x, _ = random_flows(net, 5, 6, rng, 50)
    y = np.maximum(net.incidence @ x, 0.0)
    y[5] = 0.0
    pf = decompose_flows(net, 5, x, y)
    assert pf.paths.n_paths > 0
    for a in (pf.flow_veh_h, pf.cycle_edge_flow_veh_h, pf.paths.indptr, pf.paths.edges, pf.paths.end_node):
        assert not a.flags.writeable
        with pytest.raises(ValueError):
            a[0] = a[0]
    exact = pf.exact()
    assert exact.residual_max == 0.0 and exact.cycle_edge_flow_veh_h is None
    assert exact.paths is pf.paths and np.array_equal(exact.flow_veh_h, pf.flow_veh_h)
    assert exact.cycle_flow_cancelled_veh_h == pf.cycle_flow_cancelled_veh_h


# ---------------------------------------------------------------- the compiled walks


def decompose_both(monkeypatch, *args, **kw) -> tuple[PathFlows, PathFlows]:
    """The decomposition by the compiled walks (``bimodal._peel``) and by the list code."""
    kernel = pytest.importorskip("bimodal._peel", reason="bimodal._peel was not built (setup.py's optional extension)")
    monkeypatch.setattr(decomposition, "_kernel", lambda: kernel)
    monkeypatch.setattr(decomposition, "_COMPILED_MIN_EDGES", 0)
    compiled = decompose_flows(*args, **kw)
    monkeypatch.setattr(decomposition, "_kernel", lambda: None)
    interpreted = decompose_flows(*args, **kw)
    return compiled, interpreted


def assert_same_bits(a: PathFlows, b: PathFlows) -> None:
    """Same paths in the same order, same flows, same cycles, same residual: to the bit."""
    for name in ("indptr", "edges", "end_node"):
        x, y = getattr(a.paths, name), getattr(b.paths, name)
        assert x.dtype == y.dtype == np.int64 and np.array_equal(x, y), name
    assert a.flow_veh_h.dtype == b.flow_veh_h.dtype and a.flow_veh_h.tobytes() == b.flow_veh_h.tobytes()
    assert a.cycle_edge_flow_veh_h.tobytes() == b.cycle_edge_flow_veh_h.tobytes()
    assert a.cycle_flow_cancelled_veh_h == b.cycle_flow_cancelled_veh_h
    assert a.residual_max == b.residual_max
    assert a.edge_flow_veh_h().tobytes() == b.edge_flow_veh_h().tobytes()


def walk_flows(net: RoadNetwork, hub: int, rng, n_walks: int, max_len: int) -> tuple[np.ndarray, np.ndarray]:
    """Edge flows and arrivals of random self-avoiding walks from the hub (through nodes
    only), without enumerating paths: for networks too big for ``enumerate_paths``."""
    out = [[] for _ in range(net.n_nodes)]
    for e, t in enumerate(net.tail.tolist()):
        out[t].append(e)
    x, y = np.zeros(net.n_edges), np.zeros(net.n_nodes)
    for _ in range(n_walks):
        u, seen, edges = hub, {hub}, []
        for _ in range(int(rng.integers(1, max_len + 1))):
            if u != hub and not net.through[u]:
                break
            nxt = [e for e in out[u] if int(net.head[e]) not in seen]
            if not nxt:
                break
            e = nxt[int(rng.integers(len(nxt)))]
            edges.append(e)
            u = int(net.head[e])
            seen.add(u)
        if edges:
            f = rng.uniform(0.1, 30.0)
            x[edges] += f
            y[u] += f
    return x, y


@pytest.mark.both_walks
@pytest.mark.parametrize("seed", range(8))
def test_compiled_walks_equal_the_list_walks_to_the_bit(seed, monkeypatch):
    # random flows on a grid with zones, their sums full of cycles (two walks crossing an
    # edge both ways), injected circulations (reachable and not) and solver-like noise
    rng = np.random.default_rng(900 + seed)
    net = grid_net(12, 15, zones=12)
    hub = int(rng.integers(0, 100))
    x, y = walk_flows(net, hub, rng, 400, 40)
    eid = {(int(t), int(h)): e for e, (t, h) in enumerate(zip(net.tail, net.head))}
    for r0, c0 in rng.integers(0, 10, (3, 2)).tolist():  # squares of 4 edges
        a, b, c, d = r0 * 15 + c0, r0 * 15 + c0 + 1, (r0 + 1) * 15 + c0 + 1, (r0 + 1) * 15 + c0
        x[[eid[(a, b)], eid[(b, c)], eid[(c, d)], eid[(d, a)]]] += rng.uniform(0.5, 5.0)
    if seed % 2:
        x = x * (1 + 1e-12 * rng.standard_normal(x.size))
    y_x = np.maximum(net.incidence @ x, 0.0)  # planner-style arrivals
    y_x[hub] = 0.0
    compiled, interpreted = decompose_both(monkeypatch, net, hub, x, y_x)
    assert interpreted.paths.n_paths > 50 and interpreted.cycle_flow_cancelled_veh_h > 0
    assert_same_bits(compiled, interpreted)


@pytest.mark.both_walks
def test_compiled_walks_equal_the_list_walks_on_the_small_cases(monkeypatch):
    cases = [
        (make_net([(0, 1), (0, 2), (1, 3), (2, 3)]), 0, [3.0, 1.0, 3.0, 1.0], [0.0, 0.0, 0.0, 4.0]),
        (make_net([(0, 1), (1, 2), (2, 3), (3, 1)]), 0, [0.0, 4.0, 4.0, 4.0], [0.0] * 4),  # circulation only
        (make_net([(0, 1), (1, 0), (0, 2)]), 0, [3.0, 3.0, 2.0], [0.0, 0.0, 2.0]),  # cycle through the hub
        (make_net([(0, 1), (1, 2), (2, 3), (0, 3)], through=[True, True, False, True]), 0,
         [5.0, 5.0, 1e-8, -1e-8], [0.0, 0.0, 5.0, 0.0]),  # round-off out of a zone, dropped
        (make_net([(0, 1), (1, 2), (1, 3)]), 0, [5.0, 3.0, 2.0 + 1e-8], [0.0, 0.0, 3.0, 2.0]),  # phase 2 dead end
        (make_net([(0, 1), (1, 2), (1, 3), (3, 4)]), 0, [5.0, 3.0, 2.0, 2.0 - 1e-8],
         [0.0, 0.0, 3.0, 0.0, 2.0]),  # phase 1 dead ends (round-off at node 3, then at node 1)
    ]
    for net, hub, x, y in cases:
        compiled, interpreted = decompose_both(monkeypatch, net, hub, np.array(x), np.array(y))
        assert_same_bits(compiled, interpreted)


@pytest.mark.both_walks
def test_compiled_edge_flow_sums_as_bincount():
    kernel = pytest.importorskip("bimodal._peel", reason="bimodal._peel was not built (setup.py's optional extension)")
    rng = np.random.default_rng(3)
    lens = rng.integers(1, 60, 500)
    ip = np.zeros(lens.size + 1, np.int64)
    np.cumsum(lens, out=ip[1:])
    edges = rng.integers(0, 300, int(ip[-1]))
    f = rng.uniform(0.0, 1e3, lens.size) * 10.0 ** rng.integers(-8, 3, lens.size)  # magnitudes that round
    got = kernel.edge_flow(ip, edges, f, 301)
    want = np.bincount(edges, weights=np.repeat(f, lens), minlength=301)
    assert got.tobytes() == want.tobytes()


@pytest.mark.both_walks
def test_the_compiled_walks_are_built():
    """``pip install`` builds :mod:`bimodal._peel` (setup.py; optional there, so that a machine
    without a C compiler still installs): here, where the suite runs, it must be."""
    import importlib.machinery

    import bimodal._peel as peel

    assert peel.__file__.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES))
    assert decomposition._kernel() is peel


@pytest.mark.both_walks
def test_the_compiled_walks_are_loaded_by_a_decomposition_that_pays_only():
    # importing the module, or a small decomposition (Sioux Falls' bimodal solve), loads no
    # compiled walks: loading them costs more than the list walks take there; one of
    # _COMPILED_MIN_EDGES edges with flow loads them where they were built; nothing loads Numba
    code = ("import sys, numpy as np; import bimodal.decomposition as d; from bimodal.network import RoadNetwork; "
            "print('numba' in sys.modules, 'bimodal._peel' in sys.modules); "
            "net = RoadNetwork('c', np.arange(1, 4), np.array([0, 1]), np.array([1, 2]), np.ones(2), "
            "np.zeros(2, np.int64), ('road',), np.zeros(2), np.ones(3, bool)); "
            "pf = d.decompose_flows(net, 0, np.array([2.0, 1.0]), np.array([0.0, 1.0, 1.0])); pf.edge_flow_veh_h(); "
            "print('numba' in sys.modules, 'bimodal._peel' in sys.modules); "
            "print(d._compiled(d._COMPILED_MIN_EDGES) is not None, 'bimodal._peel' in sys.modules, 'numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    built = str(importlib.util.find_spec("bimodal._peel") is not None)
    assert out == ["False"] * 4 + [built, built, "False"]


@pytest.mark.both_walks
def test_without_the_compiled_walks_the_list_walks_run_with_the_same_result(monkeypatch):
    import functools

    import bimodal

    rng = np.random.default_rng(11)
    net = grid_net(6, 7, zones=4)
    x, _ = random_flows(net, 3, 8, rng, 60)
    y = np.maximum(net.incidence @ x, 0.0)
    y[3] = 0.0
    monkeypatch.setattr(decomposition, "_COMPILED_MIN_EDGES", 0)  # (whatever the size)
    kernel = decomposition._kernel()
    compiled = decompose_flows(net, 3, x, y) if kernel is not None else None
    monkeypatch.setitem(sys.modules, "bimodal._peel", None)  # import bimodal._peel raises ImportError
    monkeypatch.delattr(bimodal, "_peel", raising=False)
    assert decomposition._kernel.__wrapped__() is None
    monkeypatch.setattr(decomposition, "_kernel", functools.cache(decomposition._kernel.__wrapped__))
    peeled = []
    list_walks = decomposition._peel_paths
    monkeypatch.setattr(decomposition, "_peel_paths", lambda *a: peeled.append(1) or list_walks(*a))
    interpreted = decompose_flows(net, 3, x, y)
    assert peeled == [1] and interpreted.paths.n_paths > 5 and interpreted.cycle_flow_cancelled_veh_h > 0
    if compiled is not None:
        assert_same_bits(compiled, interpreted)
