"""The gamma = 0 tie-break on the optimal face: the network solver against Clarabel.

Usage::

    BIMODAL_DATA=../shared/networks .venv/bin/python benchmarks/bench_tie_break.py [--repeats 15] [--scenario chicago-regional]

At gamma = 0 the link form's societal optimum comes from shortest paths
(``least_societal_latency``); its tie-break minimises parcel latency over the optimal face
(``face_tie_break``). With ``solver="auto"`` (on at least ``AUTO_MIN_EDGES`` edges) the face's
QP goes to the network solver, with ``"clarabel"`` to Clarabel. Both routes run alternating
in one process on the benchmark model of ``bench_scale`` (drones, the budget binding); per
route the wall and process CPU seconds (min and median of ``--repeats``, CPU read 0.2 s
after each call so that BLAS threads spinning after it count), the solver that answered and
the objective, and their relative difference. Then the whole gamma = 0 solve
(``strategies.solve``, shortest paths and tie-break) with each solver.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_scale import latency_model  # noqa: E402

from bimodal.problem import build_problem  # noqa: E402
from bimodal.scenario import load_scenario  # noqa: E402
from bimodal.strategies import SolveContext, solve  # noqa: E402
from bimodal.strategies.exact_societal import face_tie_break, least_societal_latency  # noqa: E402

ROUTES = (("network", "auto"), ("clarabel", "clarabel"))


def _timed(f):
    t0, c0 = time.perf_counter(), time.process_time()
    out = f()
    wall = time.perf_counter() - t0
    time.sleep(0.2)
    return out, wall, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--scenario", default="chicago-regional")
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    prob = build_problem(sc, latency_model(), gamma=0.0, drones=True, formulation="link")
    opt = least_societal_latency(prob)
    tie = {r: [] for r, _ in ROUTES}
    whole = {r: [] for r, _ in ROUTES}
    for _ in range(a.repeats):
        for route, solver in ROUTES:
            (z, sol), w, c = _timed(lambda: face_tie_break(prob, opt.z, opt, SolveContext(solver=solver)))
            tie[route].append((w, c, sol.solver if sol is not None else "-", sol.objective if sol is not None else None))
            _, w, c = _timed(lambda: solve(prob, SolveContext(solver=solver)))
            whole[route].append((w, c))
    print(f"{a.scenario}, gamma = 0, drones, link form; {prob.layout.edges.size:,} edge variables; "
          f"{a.repeats} alternating repeats")
    print(f"{'route':9} {'tie-break wall s min/median':>28} {'CPU s min/median':>18} {'solver':>9} "
          f"{'objective':>18} {'whole solve wall s':>19} {'CPU s':>7}")
    for route, _ in ROUTES:
        v = tie[route]
        w, c = sorted(x[0] for x in v), sorted(x[1] for x in v)
        ww, wc = statistics.median(x[0] for x in whole[route]), statistics.median(x[1] for x in whole[route])
        print(f"{route:9} {w[0]:13.4f} / {statistics.median(w):.4f} {c[0]:9.4f} / {statistics.median(c):.4f} "
              f"{v[0][2]:>9} {v[0][3]:18.9f} {ww:19.4f} {wc:7.4f}")
    on, oc = tie["network"][0][3], tie["clarabel"][0][3]
    print(f"objective relative difference {abs(on - oc) / abs(oc):.1e}; wall ratio of the tie-break (medians) "
          f"{statistics.median(x[0] for x in tie['network']) / statistics.median(x[0] for x in tie['clarabel']):.2f}x")


if __name__ == "__main__":
    main()
