"""The explorer's solves: a plan and the trade-off curve with ``solver="auto"`` against Clarabel.

Usage::

    BIMODAL_DATA=../shared/networks .venv/bin/python benchmarks/bench_explorer.py [--scenario chicago-regional] [--repeats 2]

What a session computes for its scenario's own settings (``explorer.session._solve``: one
plan, and ``_curve_points``: the curve's 11 gammas without and with drones, paths left
undecomposed), with the shipped default latency model and the session's time limit, timed in
one process alternating the two solvers (wall seconds; each repeat runs both). Prints a
table with the medians and the ratio auto / clarabel, and the curves' largest relative
difference in parcel latency.
"""

from __future__ import annotations

import argparse
import statistics
import time

from bimodal import default_latency_model, load_scenario
from bimodal.explorer import session as S


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="chicago-regional")
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    model = default_latency_model()
    key = S.Settings.of_scenario(sc)
    times = {s: ([], []) for s in ("auto", "clarabel")}
    curves = {}
    for _ in range(a.repeats):
        for solver in ("auto", "clarabel"):
            t = time.perf_counter()
            S._solve(sc, model, key, solver, S.SOLVE_TIME_LIMIT_S)
            times[solver][0].append(time.perf_counter() - t)
            t = time.perf_counter()
            curves[solver] = S._curve_points(sc, model, key, solver, S.SOLVE_TIME_LIMIT_S, S.CURVE_GAMMAS)
            times[solver][1].append(time.perf_counter() - t)
    m = statistics.median
    print(f"{a.scenario}, default model, the session's own settings; {a.repeats} alternating repeats, wall s (median)")
    print(f"{'solver':10} {'plan':>8} {'curve':>8}")
    for solver, (tp, tc) in times.items():
        print(f"{solver:10} {m(tp):8.3f} {m(tc):8.3f}")
    (pa, ca), (pc, cc) = times["auto"], times["clarabel"]
    worst = max(abs(x[2] - y[2]) / abs(y[2]) for d in (False, True) for x, y in zip(curves["auto"][d], curves["clarabel"][d]))
    print(f"ratio auto / clarabel: plan {m(pa) / m(pc):.2f}x, curve {m(ca) / m(cc):.2f}x; "
          f"curves' parcel latency apart by at most {worst:.1e} relative")


if __name__ == "__main__":
    main()
