"""The default model's bounded (fit-domain) Chicago Regional plan: the network solver against Clarabel.

Since the default latency model keeps plans inside its fit domain (``FitDomainUse.AUTO``),
``build_problem`` puts each edge's truck bound on the edge's z; where a bound binds, the
fit-domain strategy solves that bounded problem after the unbounded one. This script times,
alternating in one process (process CPU seconds, medians, ratios network / Clarabel of the
same run):

* ``solve``: the bounded link QP alone, ``solve_network`` against Clarabel
  (``solve_qp(..., "clarabel")`` with the network-flow settings), with the objective gap and
  the network solver's certificate;
* ``plan``: the whole default plan, ``plan(scenario, default_latency_model(), gamma=...)``
  (``solver="auto"``: the unbounded and the bounded solve, verification, decomposition,
  metrics) against the same with ``solver="clarabel"``, and its ``Plan.strategy``.

Usage::

    BIMODAL_DATA=../shared/networks .venv/bin/python benchmarks/bench_fit_domain_network.py --repeats 5
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from bimodal import default_latency_model, load_scenario, plan
from bimodal.problem import build_problem
from bimodal.solvers import network_flow_settings, solve_qp
from bimodal.strategies.network import solve_network


def _cpu(fn):
    t = time.process_time()
    out = fn()
    return time.process_time() - t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="chicago-regional")
    ap.add_argument("--gamma", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    model = default_latency_model()
    prob = build_problem(sc, model, gamma=a.gamma, formulation="link")
    assert prob.truck_bounds is not None, "no fit-domain bounds on this problem"
    ne = prob.layout.edges.size
    ub = prob.qp.ub_full[:ne]
    print(f"{a.scenario}, gamma {a.gamma}, drones: {np.isfinite(ub).sum()} of {ne} edge variables bounded")
    settings = network_flow_settings("clarabel")
    plan(sc, model, gamma=a.gamma)  # (warm-up: the scenario's memos, imports)
    net_s, cla_s, pnet_s, pcla_s = [], [], [], []
    for _ in range(a.repeats):
        t, sol = _cpu(lambda: solve_network(prob))
        net_s.append(t)
        t, ref = _cpu(lambda: solve_qp(prob.qp, "clarabel", settings=settings))
        cla_s.append(t)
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
    print(f"plan (default, solver auto): {m(pnet_s):.3f} s CPU, solver clarabel {m(pcla_s):.3f} s CPU, "
          f"ratio {m(pnet_s) / m(pcla_s):.2f}x")
    print(f"  strategy: {p.strategy}")
    print(f"  clarabel: {q.strategy}")
    print(f"  per run (network / clarabel): solve {[round(x, 3) for x in net_s]} / {[round(x, 3) for x in cla_s]}, "
          f"plan {[round(x, 3) for x in pnet_s]} / {[round(x, 3) for x in pcla_s]}")


if __name__ == "__main__":
    main()
