"""Build and solve seconds per latency kind (SPEC section 9): the paper's QP, the per-type QP
and the max-of-planes cone program, on the same scenarios in the same run.

Each kind is the shipped model with ``with_latency``; every plan is the link form at
gamma = 1/2 with drones, solved with Clarabel. The table shows the medians of ``--repeat``
runs (build = ``build_problem``, solve = ``solve_problem``), the program's size (variables,
cone blocks) and the ratio of each kind's total to the paper QP's in the same run, with the
plan's parcel and societal latency (minutes).

Usage::

    BIMODAL_DATA=../shared/networks python benchmarks/bench_latency.py
    BIMODAL_DATA=../shared/networks python benchmarks/bench_latency.py --scenarios sioux-falls,chicago-sketch --repeat 5
"""

from __future__ import annotations

import argparse
import statistics
import time

from bimodal import default_latency_model, load_scenario
from bimodal.planner import solve_problem
from bimodal.problem import build_problem

KINDS = ("paper", "per-type", "max-of-planes")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="sioux-falls,anaheim,chicago-sketch")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    base = default_latency_model()
    print(f"{'scenario':16s} {'latency':14s} {'vars':>7s} {'cones':>7s} {'build s':>8s} {'solve s':>8s} "
          f"{'x paper':>8s} {'parcel':>7s} {'societal':>8s}")
    for name in a.scenarios.split(","):
        sc = load_scenario(name)
        paper_total = None
        for kind in KINDS:
            model = base.with_latency(kind)
            builds, solves = [], []
            for _ in range(a.repeat):
                fresh = sc.replace()  # a scenario of its own: its planes are computed again
                t0 = time.perf_counter()
                prob = build_problem(fresh, model, gamma=0.5, drones=True, formulation="link")
                t1 = time.perf_counter()
                p = solve_problem(prob)
                t2 = time.perf_counter()
                builds.append(t1 - t0)
                solves.append(t2 - t1)
            b, s = statistics.median(builds), statistics.median(solves)
            paper_total = paper_total or b + s
            cones = 0 if prob.qp.soc is None else len(prob.qp.soc.dims)
            print(f"{name:16s} {kind:14s} {prob.qp.n:7d} {cones:7d} {b:8.3f} {s:8.3f} {(b + s) / paper_total:8.2f} "
                  f"{p.metrics.parcel_latency_min:7.2f} {p.metrics.societal_latency_min:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
