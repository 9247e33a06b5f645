"""City-scale benchmark: the exact link form on Anaheim, Chicago sketch and Chicago regional.

Usage::

    /work/venv/bin/python benchmarks/bench_city.py [--networks anaheim,chicago-sketch,chicago-regional]
                                                    [--repeats 3] [--data DIR] [--no-cvxpy]

For every network, in one run, at gamma = 0.5 with drones (the scenario's budget):

* ``link``      bimodal: ``build_problem`` + ``solve_problem`` (Clarabel, link form: the
                reduced QP, verification, flow decomposition and metrics included);
* ``clarabel``  the full, unreduced link QP of SPEC section 3 (every edge, every node's y,
                fixed variables as equality rows) handed to Clarabel directly, default
                settings: the "Clarabel on an equivalent link problem" peer;
* ``cvxpy``     the same full link problem written in CVXPY and solved with Clarabel
                (build = the CVXPY expressions, solve = ``Problem.solve`` incl. compilation);
* ``path-k5``   the path form over the k = 5 shortest paths per destination (by free-flow
                latency), the authors' method for large networks, with its objective gap
                to the exact link optimum;
* ``sweep-11``  ``run_grid`` over 11 gammas 0, 0.1, ..., 1 (drones on; Chicago regional),
                reusing the assembled problem, each gamma warm-started from the previous
                one (solved over its edges, optimality proved for all edges), in 2
                threads (the default); ``sweep-1thread`` the same in one thread;
                ``sweep-cold`` one thread, every gamma solved from scratch (the reference).

Each case runs in its own subprocess (``python bench_city.py --case ...``), so that the
peak memory reported is that process's peak resident set size (``resource.getrusage``,
``ru_maxrss``: Python, numpy/scipy and the network included, about 100 MB of it is the
interpreter and libraries). Times are medians over ``--repeats`` runs inside that process
(wall clock, ``time.perf_counter``); the scenario is loaded once, outside the timing.

The latency model is the shipped SUMO calibration (``default_latency_model()``) if the
package has it, else the typed weights of the test-suite (said in the output).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
NETWORKS = ("anaheim", "chicago-sketch", "chicago-regional")
GAMMA = 0.5
AUTHORS_SKETCH_S = 15.7  # the paper: Chicago Sketch, 13,966 paths, Gurobi on 8 threads


def data_dir(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    if os.environ.get("BIMODAL_DATA"):
        return Path(os.environ["BIMODAL_DATA"])
    return REPO.parent / "shared" / "networks"


def latency_model():
    """The shipped model if present, else the test-suite's typed weights; and its label."""
    from bimodal.errors import LatencyModelError
    from bimodal.latency import LatencyModel, default_latency_model

    try:
        m = default_latency_model()
        return m, f"shipped SUMO calibration ({m.source_path or 'bimodal/data/latency-model.json'})"
    except LatencyModelError:
        m = LatencyModel.from_weights(
            {"two-lane": (0.011, 4.4e-5, 9.4e-7), "three-lane": (0.025, 1.0e-5, 8.0e-7)},
            {"two-lane": 0.5, "three-lane": 2.0}, provenance={"source": "benchmark"})
        return m, "typed weights (tests/conftest.py test_model): the shipped model is missing"


# ------------------------------------------------------------------ the full link problem
def full_link_data(problem):
    """The link QP of SPEC section 3 over every edge and node (``plain_link_qp``), as the
    pieces the peers need: P's diagonal, q, constant, rows, bounds, the budget row."""
    from bimodal.problem import plain_link_qp

    qp = plain_link_qp(problem)
    m_e = problem.scenario.network.n_edges
    row = qp.A_ineq.toarray().ravel()
    return dict(p=qp.P.diagonal(), q=qp.q, constant=qp.constant, A_eq=qp.A_eq, n_x=m_e,
                n_y=problem.scenario.network.n_nodes, blocked=qp.ub[:m_e] == 0, ub_y=qp.ub[m_e:],
                budget_coef=float(row[m_e]), budget_rhs=float(qp.b_ineq[0]))


def solve_clarabel_direct(problem):
    """Clarabel's own API on the full link problem, default settings. Returns (objective, n, s_build, s_solve)."""
    import clarabel

    t0 = time.perf_counter()
    d = full_link_data(problem)
    nz = d["n_x"] + d["n_y"]
    fixed = np.concatenate([d["blocked"], d["ub_y"] == 0])
    free_y = np.flatnonzero(d["ub_y"] > 0)
    I = sp.eye(nz, format="csr")
    A = sp.vstack([
        d["A_eq"], I[np.flatnonzero(fixed)],                           # zero cone
        -I[np.flatnonzero(~fixed)],                                    # z >= 0
        I[d["n_x"] + free_y],                                          # y <= d/m
        sp.csr_matrix(np.concatenate([np.zeros(d["n_x"]), np.full(d["n_y"], d["budget_coef"])])),
    ], format="csc")
    b = np.concatenate([np.zeros(d["A_eq"].shape[0] + int(fixed.sum()) + int((~fixed).sum())),
                        d["ub_y"][free_y], [d["budget_rhs"]]])
    n_zero = d["A_eq"].shape[0] + int(fixed.sum())
    cones = [clarabel.ZeroConeT(n_zero), clarabel.NonnegativeConeT(A.shape[0] - n_zero)]
    P = sp.diags(d["p"], format="csc")
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    solver = clarabel.DefaultSolver(P, d["q"], A, b, cones, settings)
    t1 = time.perf_counter()
    sol = solver.solve()
    t2 = time.perf_counter()
    if str(sol.status) != "Solved":
        raise RuntimeError(f"Clarabel: {sol.status}")
    return (sol.obj_val + d["constant"]) / problem.objective_scale, nz, t1 - t0, t2 - t1


def solve_cvxpy(problem):
    """The full link problem in CVXPY, solved with Clarabel. Returns (objective, n, s_build, s_solve)."""
    import cvxpy as cp

    t0 = time.perf_counter()
    d = full_link_data(problem)
    x = cp.Variable(d["n_x"], nonneg=True)
    y = cp.Variable(d["n_y"], nonneg=True)
    n_x = d["n_x"]
    p, q = d["p"], d["q"]
    obj = 0.5 * cp.sum(cp.multiply(p[:n_x], cp.square(x))) + q[:n_x] @ x + q[n_x:] @ y + d["constant"]
    A_x = d["A_eq"][:, :n_x]
    keep = np.arange(d["n_y"]) != problem.scenario.hub
    cons = [A_x @ x == y[keep], y <= d["ub_y"], x[np.flatnonzero(d["blocked"])] == 0,
            d["budget_coef"] * cp.sum(y) <= d["budget_rhs"]]
    prob = cp.Problem(cp.Minimize(obj), cons)
    t1 = time.perf_counter()
    value, t_solve = cvxpy_solve(prob)
    return value / problem.objective_scale, d["n_x"] + d["n_y"], t1 - t0, t_solve


def cvxpy_solve(prob) -> tuple[float, float]:
    """Solve a CVXPY problem with Clarabel: (optimal value, seconds)."""
    import cvxpy as cp

    t = time.perf_counter()
    prob.solve(solver=cp.CLARABEL)
    t = time.perf_counter() - t
    if prob.status != "optimal":
        raise RuntimeError(f"CVXPY: {prob.status}")
    return float(prob.value), t


# ------------------------------------------------------------------ one case, in-process
def run_case(case: str, network: str, repeats: int, data: Path) -> dict:
    from bimodal.planner import run_grid, solve_problem
    from bimodal.problem import build_problem
    from bimodal.scenario import load_scenario

    model, model_label = latency_model()
    sc = load_scenario(network, data_dir=data)
    rows = []
    extra: dict = {}
    for _ in range(repeats):
        if case == "link":
            fresh = sc.replace()  # a scenario of its own: nothing of the last repeat's build reused
            t0 = time.perf_counter()
            prob = build_problem(fresh, model, gamma=GAMMA)
            t1 = time.perf_counter()
            p = solve_problem(prob)
            t2 = time.perf_counter()
            assert p.verification.ok
            rows.append((t1 - t0, t2 - t1, p.metrics.objective_h))
            extra = {"variables": prob.n_variables, "iterations": p.solver_runs[0].iterations,
                     "paths_used": p.path_flows.paths.n_paths}
        elif case in ("clarabel", "cvxpy"):
            prob = build_problem(sc, model, gamma=GAMMA)  # only for the terms; not timed
            obj, n, tb, ts = (solve_clarabel_direct if case == "clarabel" else solve_cvxpy)(prob)
            rows.append((tb, ts, obj))
            extra = {"variables": n}
        elif case == "path-k5":
            t0 = time.perf_counter()
            prob = build_problem(sc, model, gamma=GAMMA, formulation="path", k_shortest=5)
            t1 = time.perf_counter()
            p = solve_problem(prob)
            t2 = time.perf_counter()
            assert p.verification.ok
            rows.append((t1 - t0, t2 - t1, p.metrics.objective_h))
            extra = {"variables": prob.n_variables, "paths": prob.n_paths}
        elif case.startswith("sweep"):
            gs = tuple(i / 10 for i in range(11))
            kw = {"sweep-11": {}, "sweep-1thread": {"workers": 1},
                  "sweep-cold": {"workers": 1, "warm_start": False, "reuse_workspace": False}}[case]
            t0 = time.perf_counter()
            plans = run_grid(sc, model, gammas=gs, drones=(True,), **kw)
            t1 = time.perf_counter()
            assert all(p.verification.ok for p in plans)
            rows.append((0.0, t1 - t0, plans[5].metrics.objective_h))
            extra = {"variables": plans[0].n_variables, "gammas": len(gs)}
        else:
            raise SystemExit(f"unknown case {case!r}")
    build = statistics.median(r[0] for r in rows)
    solve = statistics.median(r[1] for r in rows)
    total = statistics.median(r[0] + r[1] for r in rows)
    return {"case": case, "network": network, "edges": sc.network.n_edges, "nodes": sc.network.n_nodes,
            "build_s": build, "solve_s": solve, "total_s": total, "objective_h": rows[-1][2],
            "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "repeats": repeats,
            "model": model_label, **extra}


def in_subprocess(case: str, network: str, repeats: int, data: Path) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--case", case, "--networks", network,
           "--repeats", str(repeats), "--data", str(data)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        return {"case": case, "network": network, "error": (r.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores ({cpu}), Python "
            f"{platform.python_version()}, load average {load:.2f} at start")


def table(results: list[dict]) -> str:
    head = (f"{'network':17s} {'case':13s} {'edges':>6s} {'nodes':>6s} {'variables':>9s} {'build s':>8s} "
            f"{'solve s':>8s} {'total s':>8s} {'peak MiB':>8s} {'objective h':>13s}  note")
    lines = [head, "-" * len(head)]
    exact = {r["network"]: r["objective_h"] for r in results if r.get("case") == "link" and "error" not in r}
    link_t = {r["network"]: r["total_s"] for r in results if r.get("case") == "link" and "error" not in r}
    for r in results:
        if "error" in r:
            lines.append(f"{r['network']:17s} {r['case']:13s} error: {r['error']}")
            continue
        note = ""
        ref = exact.get(r["network"])
        if r["case"] == "path-k5" and ref:
            note = f"{r['paths']:,} paths; gap to exact {100 * (r['objective_h'] - ref) / ref:+.4f} %"
        elif r["case"] in ("clarabel", "cvxpy") and ref:
            note = (f"objective diff {100 * (r['objective_h'] - ref) / ref:+.1e} %; "
                    f"link form {r['total_s'] / link_t[r['network']]:.1f}x faster")
        elif r["case"].startswith("sweep"):
            how = {"sweep-11": "2 threads, warm-started", "sweep-1thread": "1 thread, warm-started",
                   "sweep-cold": "1 thread, each gamma from scratch"}[r["case"]]
            note = f"{r['gammas']} gammas ({how}), {r['total_s'] / r['gammas']:.3f} s per gamma"
        elif r["case"] == "link":
            note = f"{r['iterations']} iterations, {r['paths_used']:,} paths recovered"
        lines.append(f"{r['network']:17s} {r['case']:13s} {r['edges']:6d} {r['nodes']:6d} {r['variables']:9,d} "
                     f"{r['build_s']:8.3f} {r['solve_s']:8.3f} {r['total_s']:8.3f} {r['peak_mib']:8.0f} "
                     f"{r['objective_h']:13.9f}  {note}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--networks", default=",".join(NETWORKS))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--data", default=None)
    ap.add_argument("--no-cvxpy", action="store_true", help="skip the CVXPY peer")
    ap.add_argument("--case", default=None, help=argparse.SUPPRESS)  # internal: one case, JSON out
    args = ap.parse_args(argv)
    data = data_dir(args.data)
    nets = [n for n in args.networks.split(",") if n]
    if args.case:
        print(json.dumps(run_case(args.case, nets[0], args.repeats, data)))
        return 0
    print(f"bimodal city-scale benchmark, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"machine: {machine()}")
    print(f"gamma = {GAMMA}, drones on; medians of {args.repeats} runs; peak memory = max RSS of the case's process")
    cases = ["link", "clarabel"] + ([] if args.no_cvxpy else ["cvxpy"]) + ["path-k5"]
    results = []
    for net in nets:
        for case in cases + (["sweep-11", "sweep-1thread", "sweep-cold"] if net == "chicago-regional" else []):
            r = in_subprocess(case, net, args.repeats, data)
            results.append(r)
            print(f"  done {net} {case}: {r.get('total_s', float('nan')):.3f} s", file=sys.stderr, flush=True)
    model = next((r["model"] for r in results if "model" in r), "?")
    print(f"latency model: {model}\n")
    print(table(results))
    link = {r["network"]: r for r in results if r.get("case") == "link" and "error" not in r}
    print()
    if "chicago-sketch" in link:
        t = link["chicago-sketch"]["total_s"]
        print(f"Chicago sketch, link form build + solve {t:.3f} s (target <= 0.1 s); the authors report "
              f"{AUTHORS_SKETCH_S} s (Gurobi, 8 threads, 13,966 paths): {AUTHORS_SKETCH_S / t:,.0f}x less time.")
    if "chicago-regional" in link:
        r = link["chicago-regional"]
        print(f"Chicago regional, link form build + solve {r['total_s']:.3f} s (target <= 1.0 s), "
              f"peak {r['peak_mib']:.0f} MiB (target <= 1024 MiB).")
        sw = next((x for x in results if x.get("case") == "sweep-11" and "error" not in x), None)
        if sw:
            print(f"Chicago regional, sweep of 11 gammas {sw['total_s']:.3f} s (target <= 5 s).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
