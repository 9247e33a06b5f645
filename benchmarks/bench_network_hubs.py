"""The network solver against Clarabel on several hubs (SPEC section 8), the same problems in one run.

Usage::

    .venv/bin/python benchmarks/bench_network_hubs.py [--repeats 5] [--gammas 0.5,1.0] [--data DIR]

Per case (link form, drones on and off, each gamma): the problem is built once, then
``solve_network`` (``--solver network``) and Clarabel with the link-form settings
(``solve_qp(qp, "clarabel", settings=network_flow_settings("clarabel"))``, what
``direct`` runs) solve it alternately ``--repeats`` times; the table gives the medians of
wall and CPU seconds of the solve alone, their ratio network / Clarabel, the iterations,
the objective gap and the network solver's certificate. Cases:

* ``sioux-falls-hubs``       three hubs, ranges, a zone, binding fleets (76 links);
* ``anaheim-3``, ``chicago-sketch-3``  the built-in network with three hubs
  (``Scenario.with_hubs``: its hub and the nodes at a third and two thirds of the node
  list), no limits: where ``--solver auto`` switches (``AUTO_MIN_EDGES``);
* ``chicago-regional-hubs``  five hubs, 15 km range, a zone around O'Hare, fleets,
  80 % payload share (39,018 links);
* ``grid-100-4``, ``grid-224-4`` (only if asked for with ``--cases``): the seeded grids of
  ``bench_scale.py`` (39,600 and 199,808 links) with four hubs (``Scenario.with_hubs``:
  its hub and three nodes spread over the grid), no limits, drones to every node.

The cases run in one process, one after another (the machine's load is that of the run).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_city import data_dir, latency_model, machine  # noqa: E402

CASES = ("sioux-falls-hubs", "anaheim-3", "chicago-sketch-3", "chicago-regional-hubs")
GRIDS = {"grid-100-4": 100, "grid-224-4": 224}


def scenario_of(case: str, data: Path):
    from bimodal import load_scenario

    if case in GRIDS:
        from bench_scale import grid_scenario

        side = GRIDS[case]
        sc = grid_scenario(side)
        n = sc.network.n_nodes
        return sc.with_hubs(np.array([sc.hub, n // 4 + side // 4, 3 * n // 4 + 3 * side // 4, n // 2 + 10]))
    if case.endswith("-3"):
        sc = load_scenario(case[:-2], data_dir=data)
        n = sc.network.n_nodes
        nodes = [sc.hub] + [v for v in (n // 3, 2 * n // 3) if v != sc.hub]
        return sc.with_hubs(np.array(nodes[:3]))
    return load_scenario(case, data_dir=data)


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def run(case: str, gamma: float, drones: bool, repeats: int, data: Path) -> dict | None:
    from bimodal.errors import InfeasibleError
    from bimodal.problem import build_problem
    from bimodal.solvers import network_flow_settings, solve_qp
    from bimodal.strategies.network import handles, solve_network

    sc = scenario_of(case, data)
    if drones and sc.drones_unavailable:
        return None
    model, _ = latency_model()
    try:
        prob = build_problem(sc, model, gamma=gamma, drones=drones, formulation="link")
    except InfeasibleError:
        return None
    assert handles(prob), case
    settings = network_flow_settings("clarabel")
    net, cla = [], []
    for _ in range(repeats):
        net.append(timed(lambda: solve_network(prob)))
        cla.append(timed(lambda: solve_qp(prob.qp, "clarabel", settings=settings)))
    sol, ref = net[-1][0], cla[-1][0]
    med = lambda rows, k: statistics.median(r[k] for r in rows)  # noqa: E731
    return {"case": case, "gamma": gamma, "drones": drones, "links": int(sc.network.n_edges),
            "variables": int(prob.qp.n), "rows": int(prob.qp.n_eq + prob.qp.n_ineq),
            "net_wall": med(net, 1), "net_cpu": med(net, 2), "cla_wall": med(cla, 1), "cla_cpu": med(cla, 2),
            "net_iter": sol.iterations, "cla_iter": ref.iterations, "status": sol.status,
            "gap": abs(sol.objective - ref.objective) / max(1.0, abs(ref.objective)),
            "cert": sol.backend_status.split("(relative ")[1].split(";")[0] if "(relative " in sol.backend_status
            else sol.backend_status}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--gammas", default="0.5")
    ap.add_argument("--cases", default=",".join(CASES), help=f"of {', '.join(CASES + tuple(GRIDS))}")
    ap.add_argument("--data", default=None)
    args = ap.parse_args(argv)
    data = data_dir(args.data)
    gammas = [float(g) for g in args.gammas.split(",")]
    print(f"bimodal network solver on several hubs, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"machine: {machine()}")
    print(f"latency model: {latency_model()[1]}; link form; medians of {args.repeats} alternating solves\n")
    head = (f"{'case':22s} {'gamma':>5s} {'drones':>6s} {'links':>7s} {'vars':>7s} {'network s wall/CPU':>19s} "
            f"{'Clarabel s wall/CPU':>19s} {'ratio wall/CPU':>15s} {'iter n/C':>9s} {'obj gap':>8s}  certificate")
    print(head)
    print("-" * len(head))
    for case in args.cases.split(","):
        for g in gammas:
            for drones in (True, False):
                r = run(case, g, drones, args.repeats, data)
                if r is None:
                    continue
                print(f"{r['case']:22s} {g:5g} {str(drones):>6s} {r['links']:7,d} {r['variables']:7,d} "
                      f"{r['net_wall']:9.4f}/{r['net_cpu']:<9.4f} {r['cla_wall']:9.4f}/{r['cla_cpu']:<9.4f} "
                      f"{r['net_wall'] / r['cla_wall']:6.2f}x/{r['net_cpu'] / r['cla_cpu']:5.2f}x "
                      f"{r['net_iter']:>4d}/{r['cla_iter']:<4d} {r['gap']:8.1e}  {r['status']}: {r['cert']}",
                      flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
