"""The default model's bounded (fit-domain) Chicago Regional plan: the network solver against Clarabel.

Since the default latency model keeps plans inside its fit domain (``FitDomainUse.AUTO``),
``build_problem`` puts each edge's truck bound on the edge's z; where a bound binds, the
fit-domain strategy solves that bounded problem after the unbounded one. This script times,
alternating in one process (process CPU seconds, medians, ratios network / Clarabel of the
same run):

* ``solve``: the bounded link QP alone, ``solve_network`` (the one-hub operator, cold)
  against Clarabel (``solve_qp(..., "clarabel")`` with the network-flow settings) and against
  the several-hub operator that solved it before (``network._solve_hubs``), with the
  objective gap and the network solver's certificate; and ``solve_network`` from the face of
  the bounded problem at the neighbouring gamma (``--gamma`` - 0.1), as a sweep starts it;
* ``plan``: the whole default plan, ``plan(scenario, default_latency_model(), gamma=...)``
  (``solver="auto"``: the unbounded and the bounded solve, verification, decomposition,
  metrics) against the same with ``solver="clarabel"``, and its ``Plan.strategy``;
* ``sweep`` (``--sweep``): the default model's 11-gamma sweep 0, 0.1, ..., 1 (``run_grid``,
  drones, link form, paths left undecomposed as the explorer's curve; wall seconds, one run
  each after a warm-up) with ``solver="auto"`` against ``solver="clarabel"``, the
  objectives summed over the sweep;
* ``grids`` (``--grids 40k,200k``): the default plan of ``bench_scale``'s seeded grids
  (gamma ``--gamma``, drones, link form), where the fit domain leaves the trucks no room
  (the hub's streets): ``solver="auto"`` against ``solver="clarabel"``, wall seconds of one
  run each, and the plans' strategies.

Usage::

    BIMODAL_DATA=../shared/networks .venv/bin/python benchmarks/bench_fit_domain_network.py --repeats 5 [--sweep] [--grids 40k,200k]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from bimodal import default_latency_model, load_scenario, plan
from bimodal.problem import build_problem
from bimodal.solvers import network_flow_settings, solve_qp
from bimodal.planner import run_grid
from bimodal.strategies import network
from bimodal.strategies.network import CERTIFICATE_TOL, solve_network


def _cpu(fn):
    t = time.process_time()
    out = fn()
    return time.process_time() - t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="chicago-regional")
    ap.add_argument("--gamma", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sweep", action="store_true", help="also time the default model's 11-gamma sweep")
    ap.add_argument("--grids", default="", help="also the default plan of these bench_scale grids (40k,200k)")
    a = ap.parse_args()
    if a.grids:
        _grids([g for g in a.grids.split(",") if g], a.gamma)
    sc = load_scenario(a.scenario)
    model = default_latency_model()
    prob = build_problem(sc, model, gamma=a.gamma, formulation="link")
    assert prob.truck_bounds is not None, "no fit-domain bounds on this problem"
    ne = prob.layout.edges.size
    ub = prob.qp.ub_full[:ne]
    print(f"{a.scenario}, gamma {a.gamma}, drones: {np.isfinite(ub).sum()} of {ne} edge variables bounded")
    settings = network_flow_settings("clarabel")
    plan(sc, model, gamma=a.gamma)  # (warm-up: the scenario's memos, imports)
    near = prob.with_gamma(round(a.gamma - 0.1, 10))
    hint = near.layout.x_of_z @ solve_network(near).z  # (the neighbouring gamma's bounded optimum)
    net_s, cla_s, hub_s, warm_s, pnet_s, pcla_s = [], [], [], [], [], []
    for _ in range(a.repeats):
        t, sol = _cpu(lambda: solve_network(prob))
        net_s.append(t)
        t, ref = _cpu(lambda: solve_qp(prob.qp, "clarabel", settings=settings))
        cla_s.append(t)
        t, hub = _cpu(lambda: network._solve_hubs(prob, CERTIFICATE_TOL, False))
        hub_s.append(t)
        t, warm = _cpu(lambda: solve_network(prob, edge_hint=hint))
        warm_s.append(t)
        t, p = _cpu(lambda: plan(sc, model, gamma=a.gamma))
        pnet_s.append(t)
        t, q = _cpu(lambda: plan(sc, model, gamma=a.gamma, solver="clarabel"))
        pcla_s.append(t)
    at = int(np.sum(np.isfinite(ub) & (ub - sol.z[:ne] <= 1e-9 * ub)))
    gap = abs(sol.objective - ref.objective) / max(1.0, abs(ref.objective))
    m = statistics.median
    print(f"solve, bounded QP: network {m(net_s):.3f} s CPU, Clarabel {m(cla_s):.3f} s CPU, "
          f"ratio {m(net_s) / m(cla_s):.2f}x; objective gap {gap:.1e}; {at} edges at their bound")
    print(f"  network: {sol.status}, {sol.backend_status}")
    print(f"  several-hub operator (before): {m(hub_s):.3f} s CPU, one-hub / several-hub {m(net_s) / m(hub_s):.2f}x; "
          f"{hub.status}, objective gap to the one-hub {abs(hub.objective - sol.objective) / max(1.0, abs(sol.objective)):.1e}")
    print(f"  from gamma {near.gamma:g}'s face: {m(warm_s):.3f} s CPU ({m(warm_s) / m(net_s):.2f}x the cold solve); "
          f"{warm.status}, objective gap {abs(warm.objective - sol.objective) / max(1.0, abs(sol.objective)):.1e}; "
          f"{warm.backend_status.split('; ', 1)[1]}")
    print(f"plan (default, solver auto): {m(pnet_s):.3f} s CPU, solver clarabel {m(pcla_s):.3f} s CPU, "
          f"ratio {m(pnet_s) / m(pcla_s):.2f}x")
    print(f"  strategy: {p.strategy}")
    print(f"  clarabel: {q.strategy}")
    print(f"  per run (network / clarabel): solve {[round(x, 3) for x in net_s]} / {[round(x, 3) for x in cla_s]}, "
          f"plan {[round(x, 3) for x in pnet_s]} / {[round(x, 3) for x in pcla_s]}")
    if a.sweep:
        _sweep(sc, model)


def _grids(sizes: list[str], gamma: float) -> None:
    """The default model's plan of the seeded grids, auto against clarabel (wall seconds, one run each)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_scale

    for size in sizes:
        sc = bench_scale.grid_scenario(bench_scale.SIZES[size])
        row = {}
        for solver in ("auto", "clarabel"):
            t = time.perf_counter()
            p = plan(sc, default_latency_model(), gamma=gamma, drones=True, formulation="link", solver=solver)
            row[solver] = (time.perf_counter() - t, p)
        (ta, pa), (tc, pc) = row["auto"], row["clarabel"]
        print(f"grid {size}: default plan auto {ta:.2f} s, clarabel {tc:.2f} s, ratio {ta / tc:.2f}x; "
              f"objectives {pa.qp_objective_h:.9g} / {pc.qp_objective_h:.9g}")
        print(f"  auto: {pa.strategy}")
        print(f"  clarabel: {pc.strategy}")


def _sweep(sc, model) -> None:
    """The default model's 11-gamma sweep, solver auto against clarabel (wall seconds)."""
    gammas = tuple(round(0.1 * i, 1) for i in range(11))
    rows = {}
    for solver in ("auto", "clarabel", "auto", "clarabel"):  # (the first of each: warm-up)
        t = time.perf_counter()
        plans = run_grid(sc, model, gammas=gammas, drones=(True,), formulation="link", solver=solver, decompose="lazy")
        rows[solver] = (time.perf_counter() - t, sum(p.qp_objective_h for p in plans), plans)
    (ta, ja, pa), (tc, jc, _) = rows["auto"], rows["clarabel"]
    print(f"sweep, 11 gammas, default model: auto {ta:.3f} s wall, clarabel {tc:.3f} s, ratio {ta / tc:.2f}x; "
          f"objectives summed {ja:.9f} / {jc:.9f} (relative gap {abs(ja - jc) / abs(jc):.1e})")
    for p in pa:
        print(f"  gamma {p.gamma:g}: {p.solve_seconds:.3f} s  {p.strategy}")


if __name__ == "__main__":
    main()
