"""Scale benchmark: the network solver against Clarabel on seeded grids and Chicago regional.

Usage::

    BIMODAL_DATA=/work/shared/networks .venv/bin/python benchmarks/bench_scale.py \\
        [--sizes 40k,200k[,1m]] [--no-chicago] [--gamma 0.5] [--repeats 1] [--timeout 1800]

For every problem, in one run: the link form at ``--gamma`` with drones (the budget binds:
a minimum truck share), built once per process (``build_problem``, timed), then solved

* ``network``   :func:`bimodal.strategies.network.solve_network` (the network solver);
* ``clarabel``  Clarabel on the same ``problem.qp`` with the link form's settings.

Each (problem, solver) runs in its own subprocess, so that its peak memory is that
process's peak resident set size (``ru_maxrss``; about 100 MB of it is Python, numpy and
scipy). Per case: build and solve seconds (median over ``--repeats``), peak memory, the
certificate of :func:`~bimodal.strategies.network.certificate` recomputed on the solution
(relative primal, dual, gap), and the objective gap of the network solver to Clarabel.

The grid (``grid_scenario``): an R x C lattice of two-way streets, 0.2 km blocks with a
+-20 % seeded jitter, every 8th row and column a ``three-lane`` arterial (the rest
``two-lane``), nominal flows drawn per edge (seeded), demand at every node but the hub
(the centre), drones at 25 km/h straight to every node, the paper's prices (m 125, c^T 30,
c^D 0.5) and a budget 10 % above the cheapest. Sizes: 40k = 100 x 100 nodes (39,600
links), 200k = 224 x 224 (200,256), 1m = 500 x 500 (998,000).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
SIZES = {"40k": 100, "200k": 224, "1m": 500}


def grid_scenario(side: int, seed: int = 0):
    """The seeded side x side grid scenario (see the module docstring)."""
    from bimodal.network import RoadNetwork
    from bimodal.scenario import Scenario

    rng = np.random.default_rng(seed)
    R = C = side
    idx = np.arange(R * C).reshape(R, C)
    h_t, h_h = idx[:, :-1].ravel(), idx[:, 1:].ravel()
    v_t, v_h = idx[:-1, :].ravel(), idx[1:, :].ravel()
    tail = np.concatenate([h_t, h_h, v_t, v_h])
    head = np.concatenate([h_h, h_t, v_h, v_t])
    rows, cols = np.divmod(np.arange(R * C), C)
    xy = np.c_[cols * 0.2, rows * 0.2] + rng.uniform(-0.04, 0.04, (R * C, 2))
    length = np.maximum(np.hypot(*(xy[head] - xy[tail]).T), 0.05)
    # arterials: edges along every 8th row (horizontal) or column (vertical)
    horiz = rows[tail] == rows[head]
    art = np.where(horiz, rows[tail] % 8 == 0, cols[tail] % 8 == 0)
    cls = art.astype(np.int64)  # 0 two-lane, 1 three-lane
    f0 = np.where(art, rng.uniform(800, 2500, tail.size), rng.uniform(50, 900, tail.size))
    n = R * C
    net = RoadNetwork(name=f"grid-{R}x{C}", node_ids=np.arange(1, n + 1), tail=tail, head=head, length_km=length,
                      edge_class=cls, class_names=("two-lane", "three-lane"), nominal_flow_veh_h=f0,
                      through=np.ones(n, dtype=bool), xy=xy)
    hub = int(idx[R // 2, C // 2])
    demand = rng.uniform(5.0, 40.0, n)
    demand[hub] = 0.0
    dist = np.hypot(*(xy - xy[hub]).T)
    m, cT, cD = 125.0, 30.0, 0.5
    cheapest = float(demand.sum()) * min(cT / m, cD)
    return Scenario(name=net.name, title=f"seeded grid {R} x {C}", network=net, hub=hub, demand_parcels_h=demand,
                    drone_distance_km=dist, parcels_per_truck=m, truck_cost_usd_h=cT, drone_cost_usd_h=cD,
                    budget_usd_h=1.1 * cheapest, drone_speed_km_h=25.0, beta_veh_h=float(f0.sum()),
                    formulation="link")


def latency_model():
    from bimodal.latency import default_latency_model

    return default_latency_model()


def run_case(problem_name: str, solver: str, gamma: float, repeats: int) -> dict:
    """One (problem, solver) case, in this process."""
    from bimodal.problem import build_problem
    from bimodal.scenario import load_scenario
    from bimodal.solvers import network_flow_settings, solve_qp
    from bimodal.strategies.network import certificate, solve_network

    if problem_name == "chicago-regional":
        sc = load_scenario("chicago-regional")
    else:
        sc = grid_scenario(SIZES[problem_name])
    model = latency_model()
    builds, solves = [], []
    sol = prob = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        prob = build_problem(sc, model, gamma=gamma, drones=True, formulation="link")
        builds.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        if solver == "network":
            sol = solve_network(prob)
        else:
            sol = solve_qp(prob.qp, "clarabel", settings=network_flow_settings("clarabel"))
        solves.append(time.perf_counter() - t0)
    cert = certificate(prob.qp, sol.z, sol.dual_eq, sol.dual_ineq)
    return {
        "problem": problem_name, "solver": solver, "links": int(sc.network.n_edges), "nodes": int(sc.network.n_nodes),
        "variables": int(prob.qp.n), "build_s": statistics.median(builds), "solve_s": statistics.median(solves),
        "status": sol.status, "iterations": sol.iterations, "objective": sol.objective,
        "cert_rel": list(cert.relative), "cert_ok": bool(cert.ok),
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="40k,200k")
    ap.add_argument("--no-chicago", action="store_true")
    ap.add_argument("--gamma", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=1800.0)
    ap.add_argument("--solvers", default="network,clarabel")
    ap.add_argument("--case", nargs=2, metavar=("PROBLEM", "SOLVER"), help=argparse.SUPPRESS)
    ap.add_argument("--no-pipeline", action="store_true", help="skip the per-stage pipeline runs")
    ap.add_argument("--no-solvers", action="store_true", help="only the pipeline runs (no solver comparison)")
    ap.add_argument("--input", choices=("tntp", "gmns"), default="tntp", help="pipeline: the grid's files")
    ap.add_argument("--format", choices=("csv", "parquet"), default="parquet", help="pipeline: Plan.write format")
    ap.add_argument("--pipeline-solver", default="clarabel", help="pipeline: the solve's --solver")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bimodal_bench_scale"), help="pipeline: files folder")
    ap.add_argument("--pipeline-case", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.pipeline_case:
        print(json.dumps(run_pipeline(a.pipeline_case, a.gamma, fmt=a.input, out_format=a.format,
                                      solver=a.pipeline_solver, work=a.work)))
        return
    if not (a.no_pipeline or a.case):
        pipeline_main(a)
    if a.no_solvers and not a.case:
        return
    if a.case:
        print(json.dumps(run_case(a.case[0], a.case[1], a.gamma, a.repeats)))
        return
    problems = ([] if a.no_chicago else ["chicago-regional"]) + [s for s in a.sizes.split(",") if s]
    rows = []
    for p in problems:
        for s in a.solvers.split(","):
            cmd = [sys.executable, str(Path(__file__).resolve()), "--case", p, s, "--gamma", str(a.gamma),
                   "--repeats", str(a.repeats)]
            t0 = time.perf_counter()
            try:
                out = subprocess.run(cmd, capture_output=True, text=True, timeout=a.timeout, env=os.environ.copy())
                rec = json.loads(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 else \
                    {"problem": p, "solver": s, "error": out.stderr.strip().splitlines()[-1:]}
            except subprocess.TimeoutExpired:
                rec = {"problem": p, "solver": s, "error": f"timeout after {a.timeout:.0f} s"}
            rec["wall_s"] = time.perf_counter() - t0
            rows.append(rec)
            print(json.dumps(rec), file=sys.stderr, flush=True)
    print(f"\ngamma = {a.gamma}, drones, link form; {os.cpu_count()} cores; medians of {a.repeats}\n")
    hdr = (f"{'problem':17} {'links':>9} {'solver':9} {'build s':>8} {'solve s':>8} {'iters':>6} {'peak MB':>8} "
           f"{'certificate (primal, dual, gap)':>34} {'obj gap':>9} {'solve ratio':>11}")
    print(hdr)
    print("-" * len(hdr))
    by = {(r["problem"], r["solver"]): r for r in rows}
    for r in rows:
        if "error" in r:
            print(f"{r['problem']:17} {'':>9} {r['solver']:9} error: {r['error']}")
            continue
        ref = by.get((r["problem"], "clarabel"))
        gap = ratio = ""
        if ref is not None and "error" not in ref and r["solver"] != "clarabel":
            gap = f"{abs(r['objective'] - ref['objective']) / abs(ref['objective']):9.1e}"
            ratio = f"{r['solve_s'] / ref['solve_s']:10.2f}x"
        cert = ", ".join(f"{v:.1e}" for v in r["cert_rel"]) + (" ok" if r["cert_ok"] else " FAIL")
        print(f"{r['problem']:17} {r['links']:>9,} {r['solver']:9} {r['build_s']:8.3f} {r['solve_s']:8.3f} "
              f"{r['iterations'] or 0:>6} {r['peak_mb']:8.0f} {cert:>34} {gap:>9} {ratio:>11}")
    print("\nsolve ratio: network solve seconds / Clarabel solve seconds in this run (< 1: network faster)")


if __name__ == "__main__":
    main()
