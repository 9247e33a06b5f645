"""Several-hub path decomposition: ``decompose_from_hubs`` against itself before it sliced the CSR arrays.

Usage::

    nice .venv/bin/python benchmarks/bench_hub_decomposition.py [--sides 224,500] [--repeats 3] [--before cdb4e02^]

Per grid (``bench_scale.grid_scenario(side)``: 224 -> 199,808 links, 500 -> 998,000) with
four hubs placed as ``bench_network_hubs.py``'s ``grid-<side>-4`` cases (its hub and three
nodes spread over the grid), the link form at gamma 0.5 with drones is solved once by the
network solver (not timed) and its verified x decomposed alternately by the peer,
``bimodal.layouts.hubs`` at commit ``--before`` (per-path lists, ``PathSet.from_edge_lists``,
the residual through ``edge_incidence()``) loaded from git into this process, and by the
current ``decompose_from_hubs``, ``--repeats`` times each after one untimed call of each
(which loads the compiled walks, bimodal._peel). Prints the medians of wall and process CPU seconds,
their ratios, and whether the two give the same paths, order, flows, cancelled cycle flow
and residual to the bit.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

from bench_city import machine  # noqa: E402
from bench_scale import grid_scenario, latency_model  # noqa: E402


def old_hubs(commit: str):
    """``bimodal.layouts.hubs`` as it was at ``commit``."""
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:src/bimodal/layouts/hubs.py"],
                         capture_output=True, text=True, check=True).stdout
    name = "bimodal.layouts._hubs_before"
    mod = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader=None))
    mod.__package__ = "bimodal.layouts"
    sys.modules[name] = mod
    exec(compile(src, name, "exec"), mod.__dict__)
    return mod


def hub_flows(side: int) -> tuple[object, np.ndarray, np.ndarray]:
    """The grid's network, hub nodes and verified x of the network solver's plan."""
    from bimodal.problem import build_problem
    from bimodal.solution import verified_flows
    from bimodal.strategies import SolveContext, solve

    sc = grid_scenario(side)
    n = sc.network.n_nodes
    sc = sc.with_hubs(np.array([sc.hub, n // 4 + side // 4, 3 * n // 4 + 3 * side // 4, n // 2 + 10]))
    prob = build_problem(sc, latency_model(), gamma=0.5, drones=True, formulation="link")
    solved = solve(prob, SolveContext(solver="network"))
    flows = verified_flows(solved.problem, solved.z, what="bench", solver="network", decompose="lazy")
    return sc.network, np.asarray(solved.problem.layout.hub_nodes), flows.x_veh_h


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def same_bits(a, b) -> bool:
    return bool(all(np.array_equal(getattr(a.paths, k), getattr(b.paths, k)) and getattr(a.paths, k).dtype
                    == getattr(b.paths, k).dtype for k in ("indptr", "edges", "end_node"))
                and a.paths.hub == b.paths.hub and a.flow_veh_h.tobytes() == b.flow_veh_h.tobytes()
                and a.cycle_flow_cancelled_veh_h == b.cycle_flow_cancelled_veh_h and a.residual_max == b.residual_max
                and a.cycle_edge_flow_veh_h is None and b.cycle_edge_flow_veh_h is None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sides", default="224,500")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--before", default="cdb4e02^")
    a = ap.parse_args()
    from bimodal.layouts.hubs import decompose_from_hubs

    before = old_hubs(a.before).decompose_from_hubs
    print(f"several-hub decomposition, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; {machine()}")
    for side in (int(s) for s in a.sides.split(",")):
        net, hubs, x = hub_flows(side)
        ref, new = before(net, hubs, x), decompose_from_hubs(net, hubs, x)  # untimed: the compiled walks loaded
        same = same_bits(ref, new)
        del ref, new
        olds, news = [], []
        for _ in range(a.repeats):
            olds.append(timed(lambda: before(net, hubs, x))[1:])
            news.append(timed(lambda: decompose_from_hubs(net, hubs, x))[1:])
        pf = decompose_from_hubs(net, hubs, x)
        ow, oc = (statistics.median(r[k] for r in olds) for k in (0, 1))
        nw, nc = (statistics.median(r[k] for r in news) for k in (0, 1))
        print(f"grid {side} x {side}, {net.n_edges:,} links, {hubs.size} hubs: {pf.paths.n_paths:,} paths, "
              f"{pf.paths.edges.size:,} path entries; before ({a.before}) {ow:.2f} s ({oc:.2f} s CPU), "
              f"now {nw:.2f} s ({nc:.2f} s CPU): {ow / nw:.1f}x faster ({oc / nc:.1f}x in CPU); medians of "
              f"{a.repeats}; same paths, order, flows, cycles and residual to the bit: {same}", flush=True)


if __name__ == "__main__":
    main()
