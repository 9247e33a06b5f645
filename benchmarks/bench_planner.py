"""Planner benchmark (issue 2): Sioux Falls, path form (K = 8) and link form, against CVXPY.

Usage::

    /work/venv/bin/python benchmarks/bench_planner.py [--repeats 5] [--data DIR]

In one run, at gamma = 0.5 with drones (the paper's Sioux Falls case study, SPEC section 7):

* ``path``        bimodal: ``build_problem`` (enumerates the 1,133 paths) + ``solve_problem``
                  (Clarabel, verification and metrics included);
* ``path-cvxpy``  the same path-form problem written in CVXPY (f >= 0, x = A f as an
                  expression, the exact objective of SPEC section 5) and solved with
                  Clarabel; the path set is enumerated outside the timing, so this peer is
                  timed on building and solving the QP only;
* ``link``        bimodal's link form;
* ``link-cvxpy``  the full link problem in CVXPY + Clarabel (as in ``bench_city.py``).

Target: path form build + solve at least 10x faster than the CVXPY version.
Each case runs in its own subprocess; peak memory is that process's maximum resident set
size (``resource.getrusage``; the interpreter and libraries are about 100 MB of it). Times
are medians of ``--repeats`` runs (wall clock).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_city import GAMMA, cvxpy_solve, data_dir, latency_model, machine, solve_cvxpy  # noqa: E402

CASES = ("path", "path-cvxpy", "link", "link-cvxpy")


def path_cvxpy(problem):
    """The path form in CVXPY + Clarabel. Returns (objective_h, n_variables, s_build, s_solve)."""
    import cvxpy as cp

    t0 = time.perf_counter()
    sc = problem.scenario
    T = problem.terms
    s = problem.objective_scale
    A = problem.paths.edge_incidence().tocsr()
    B = problem.paths.end_incidence().tocsr()
    f = cp.Variable(problem.paths.n_paths, nonneg=True)
    x = A @ f
    y = B @ f
    obj = (0.5 * cp.sum(cp.multiply(T.p_x * s, cp.square(x))) + (T.q_x * s) @ x + (T.q_y * s) @ y
           + T.constant * s)
    cap = sc.demand_parcels_h / sc.parcels_per_truck
    dest = np.flatnonzero(problem.reachable)
    coef = sc.truck_cost_usd_h - sc.parcels_per_truck * sc.drone_cost_usd_h
    rhs = sc.budget_usd_h - sc.drone_cost_usd_h * sc.total_demand_parcels_h
    cons = [y[dest] <= cap[dest], coef * cp.sum(y) <= rhs]
    prob = cp.Problem(cp.Minimize(obj), cons)
    t1 = time.perf_counter()
    value, t_solve = cvxpy_solve(prob)
    return value / s, problem.paths.n_paths, t1 - t0, t_solve


def run_case(case: str, repeats: int, data: Path) -> dict:
    from bimodal.planner import solve_problem
    from bimodal.problem import build_problem
    from bimodal.scenario import load_scenario

    model, label = latency_model()
    sc = load_scenario("sioux-falls", data_dir=data)
    rows, extra = [], {}
    paths = None
    for _ in range(repeats):
        if case in ("path", "link"):
            fresh = sc.replace()  # a scenario of its own: its first build enumerates the paths again
            t0 = time.perf_counter()
            prob = build_problem(fresh, model, gamma=GAMMA, formulation=case)
            t1 = time.perf_counter()
            p = solve_problem(prob)
            t2 = time.perf_counter()
            assert p.verification.ok
            rows.append((t1 - t0, t2 - t1, p.metrics.objective_h))
            extra = {"variables": prob.n_variables, "paths": prob.n_paths}
        else:
            form = case.split("-")[0]
            prob = build_problem(sc, model, gamma=GAMMA, formulation=form, paths=paths)  # not timed
            paths = prob.paths
            obj, n, tb, ts = (path_cvxpy if form == "path" else solve_cvxpy)(prob)
            rows.append((tb, ts, obj))
            extra = {"variables": n, "paths": prob.n_paths}
    return {"case": case, "build_s": statistics.median(r[0] for r in rows),
            "solve_s": statistics.median(r[1] for r in rows),
            "total_s": statistics.median(r[0] + r[1] for r in rows), "objective_h": rows[-1][2],
            "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "model": label, **extra}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--data", default=None)
    ap.add_argument("--case", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    data = data_dir(args.data)
    if args.case:
        print(json.dumps(run_case(args.case, args.repeats, data)))
        return 0
    results = []
    for case in CASES:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--case", case, "--repeats", str(args.repeats),
               "--data", str(data)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            results.append({"case": case, "error": (r.stderr.strip().splitlines() or ["?"])[-1]})
        else:
            results.append(json.loads(r.stdout.strip().splitlines()[-1]))
    print(f"bimodal planner benchmark (Sioux Falls), {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"machine: {machine()}")
    print(f"latency model: {next((r['model'] for r in results if 'model' in r), '?')}")
    print(f"gamma = {GAMMA}, drones on; medians of {args.repeats} runs; peak memory = max RSS of the case's process\n")
    head = f"{'case':11s} {'variables':>9s} {'build s':>8s} {'solve s':>8s} {'total s':>8s} {'peak MiB':>8s} {'objective h':>13s}"
    print(head)
    print("-" * len(head))
    by = {r["case"]: r for r in results}
    for r in results:
        if "error" in r:
            print(f"{r['case']:11s} error: {r['error']}")
            continue
        print(f"{r['case']:11s} {r['variables']:9,d} {r['build_s']:8.4f} {r['solve_s']:8.4f} {r['total_s']:8.4f} "
              f"{r['peak_mib']:8.0f} {r['objective_h']:13.9f}")
    print()
    for form in ("path", "link"):
        a, b = by.get(form), by.get(f"{form}-cvxpy")
        if a and b and "error" not in a and "error" not in b:
            print(f"{form} form: bimodal {a['total_s']:.4f} s vs CVXPY + Clarabel {b['total_s']:.4f} s: "
                  f"{b['total_s'] / a['total_s']:.1f}x faster (objectives differ by "
                  f"{abs(a['objective_h'] - b['objective_h']) / b['objective_h']:.1e} relative)"
                  + (f"; {a['paths']:,} paths" if form == "path" else ""))
    print("target: path form build + solve at least 10x faster than the CVXPY version")
    return 0


if __name__ == "__main__":
    sys.exit(main())
