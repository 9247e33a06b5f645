"""Benchmark of bimodal.paths and bimodal.decomposition against networkx baselines.

Usage::

    python benchmarks/bench_paths.py [--data DIR] [--full]

Prints a table of wall-clock times:

* enumeration of all simple hub paths on Sioux Falls (hub node 10), K = 4..8, against a
  ``networkx.all_simple_paths`` baseline (same counts asserted);
* k shortest paths (k = 5, free-flow time) on Chicago Sketch for every destination, and
  for a sample of destinations against ``networkx.shortest_simple_paths`` (costs asserted);
* k shortest paths on chicago-regional for its zones (``--full``: for every node);
* decomposition of link flows (built from random flows on k-shortest paths) on both
  Chicago networks.

Network files are read from ``--data``, else ``$BIMODAL_DATA``, else ``../shared/networks``.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time
from pathlib import Path

import numpy as np

from bimodal.decomposition import decompose_flows
from bimodal.network import RoadNetwork
from bimodal.paths import count_paths, enumerate_paths, k_shortest_paths
from bimodal.tntp import load_tntp

FILES = {
    "SiouxFalls": "SiouxFalls/SiouxFalls_net.tntp",
    "Chicago-Sketch": "Chicago-Sketch/ChicagoSketch_net.tntp",
    "chicago-regional": "chicago-regional/ChicagoRegional_net.tntp",
}


def load(data: Path, name: str) -> tuple[RoadNetwork, np.ndarray]:
    """Road network (zones below ``<FIRST THRU NODE>`` not passable) and free-flow times."""
    t = load_tntp(data / FILES[name])
    a, b = np.asarray(t.init_node), np.asarray(t.term_node)
    ids = np.unique(np.concatenate([a, b]))
    m = a.size
    length = np.asarray(t.length, dtype=float)
    length = np.where(length > 0, length, 1e-6)  # connectors may have zero length
    net = RoadNetwork(name, ids, np.searchsorted(ids, a), np.searchsorted(ids, b), length,
                      np.zeros(m, np.int64), ("road",), np.zeros(m), ids >= t.first_thru_node)
    return net, np.asarray(t.free_flow_time, dtype=float)


def best_of(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def nx_graph(net: RoadNetwork, hub: int, w: np.ndarray | None = None, multi: bool = False):
    import networkx as nx

    g = nx.MultiDiGraph() if multi else nx.DiGraph()
    g.add_nodes_from(range(net.n_nodes))
    for e, (a, b) in enumerate(zip(net.tail.tolist(), net.head.tolist())):
        if (net.through[a] or a == hub) and b != hub:
            g.add_edge(a, b, weight=1.0 if w is None else float(w[e]))
    return g


def row(task: str, size: str, ours_s: float, base_s: float | None, note: str = "") -> None:
    base = f"{base_s * 1e3:12.1f}" if base_s is not None else f"{'-':>12}"
    speed = f"{base_s / ours_s:8.0f}x" if base_s is not None else f"{'':>9}"
    print(f"{task:<34} {size:<22} {ours_s * 1e3:10.2f} {base} {speed}  {note}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--full", action="store_true", help="k-shortest for every chicago-regional node")
    ap.add_argument("--sample", type=int, default=20, help="destinations for the networkx comparison")
    args = ap.parse_args()
    data = args.data or Path(os.environ.get("BIMODAL_DATA")
                             or Path(__file__).resolve().parents[1].parent / "shared" / "networks")
    import networkx as nx

    print(f"{'task':<34} {'size':<22} {'ours ms':>10} {'networkx ms':>12} {'speed-up':>9}  note")
    print("-" * 110)

    # ---- enumeration on Sioux Falls
    sf, _ = load(data, "SiouxFalls")
    hub = sf.index_of(10)
    g = nx_graph(sf, hub, multi=True)
    for k in range(4, 9):
        t_ours, ps = best_of(lambda: enumerate_paths(sf, hub, k), 20)
        t_base, n_base = best_of(lambda: sum(1 for v in range(sf.n_nodes) if v != hub
                                             for _ in nx.all_simple_paths(g, hub, v, cutoff=k)), 2)
        assert ps.n_paths == n_base, (ps.n_paths, n_base)
        row(f"enumerate_paths K={k}", "SiouxFalls hub 10", t_ours, t_base, f"{ps.n_paths:,} paths")
    t_cnt, c = best_of(lambda: count_paths(sf, hub, 12), 3)
    row("count_paths K=12", "SiouxFalls hub 10", t_cnt, None, f"{int(c):,} paths")

    # ---- k shortest on Chicago Sketch
    cs, w = load(data, "Chicago-Sketch")
    hub = cs.index_of(400)
    t_all, ps = best_of(lambda: k_shortest_paths(cs, hub, 5, w), 1)
    ps.validate(cs)
    row("k_shortest_paths k=5 all dests", f"Chicago-Sketch {cs.n_nodes}n", t_all, None,
        f"{ps.n_paths:,} paths, {np.unique(ps.end_node).size} dests, mean {ps.lengths().mean():.1f} edges")
    rng = np.random.default_rng(0)
    sample = rng.choice(np.setdiff1d(np.arange(cs.n_nodes), [hub]), args.sample, replace=False)
    t_s, ps_s = best_of(lambda: k_shortest_paths(cs, hub, 5, w, destinations=sample), 3)
    gw = nx_graph(cs, hub, w)

    def baseline():
        return {int(t): [nx.path_weight(gw, p, "weight")
                         for p in itertools.islice(nx.shortest_simple_paths(gw, hub, int(t), weight="weight"), 5)]
                for t in sample}

    t_b, ref = best_of(baseline, 1)
    cost = ps_s.costs(w)
    for t, c in ref.items():
        assert np.allclose(np.sort(cost[ps_s.end_node == t]), c), t
    row(f"k_shortest_paths k=5 {args.sample} dests", f"Chicago-Sketch {cs.n_nodes}n", t_s, t_b,
        "costs equal networkx")

    # ---- chicago-regional
    cr, wr = load(data, "chicago-regional")
    hub_r = int(np.flatnonzero(cr.through)[0])
    zones = np.flatnonzero(~cr.through)
    t_z, ps_z = best_of(lambda: k_shortest_paths(cr, hub_r, 5, wr, destinations=zones), 1)
    row("k_shortest_paths k=5 zone dests", f"chicago-regional {cr.n_nodes}n", t_z, None,
        f"{ps_z.n_paths:,} paths, {np.unique(ps_z.end_node).size} dests, mean {ps_z.lengths().mean():.1f} edges")
    sample_r = rng.choice(zones, min(args.sample // 4, zones.size), replace=False)
    gr = nx_graph(cr, hub_r, wr)
    t_sr, ps_sr = best_of(lambda: k_shortest_paths(cr, hub_r, 5, wr, destinations=sample_r), 1)

    def baseline_r():
        return {int(t): [nx.path_weight(gr, p, "weight")
                         for p in itertools.islice(nx.shortest_simple_paths(gr, hub_r, int(t), weight="weight"), 5)]
                for t in sample_r}

    t_br, ref_r = best_of(baseline_r, 1)
    cost_r = ps_sr.costs(wr)
    for t, c in ref_r.items():
        assert np.allclose(np.sort(cost_r[ps_sr.end_node == t]), c), t
    row(f"k_shortest_paths k=5 {sample_r.size} dests", f"chicago-regional {cr.n_nodes}n", t_sr, t_br,
        "costs equal networkx")
    if args.full:
        t_f, ps_f = best_of(lambda: k_shortest_paths(cr, hub_r, 5, wr), 1)
        row("k_shortest_paths k=5 all dests", f"chicago-regional {cr.n_nodes}n", t_f, None,
            f"{ps_f.n_paths:,} paths, {np.unique(ps_f.end_node).size} dests")

    # ---- decomposition
    for net, hb, paths in ((cs, hub, ps), (cr, hub_r, ps_z)):
        f = np.zeros(paths.n_paths)
        pick = rng.choice(paths.n_paths, min(paths.n_paths, 3000), replace=False)
        f[pick] = rng.uniform(0.1, 10.0, pick.size)
        x = paths.edge_incidence() @ f
        y = paths.end_incidence() @ f
        t_d, pf = best_of(lambda: decompose_flows(net, hb, x, y), 3)
        pf.paths.validate(net)
        row("decompose_flows", f"{net.name} {net.n_edges}e", t_d, None,
            f"{pf.paths.n_paths:,} paths from {pick.size:,}, cycles {pf.cycle_flow_cancelled_veh_h:.3g}, "
            f"residual {pf.residual_max:.1e}")


if __name__ == "__main__":
    main()
