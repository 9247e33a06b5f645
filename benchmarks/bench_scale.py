"""Scale benchmark: the network solver against Clarabel on seeded grids and Chicago regional.

Usage::

    BIMODAL_DATA=/work/shared/networks .venv/bin/python benchmarks/bench_scale.py \\
        [--sizes 40k,200k[,1m]] [--no-chicago] [--gamma 0.5] [--repeats 1] [--timeout 1800]
        [--no-pipeline | --no-solvers] [--input tntp|gmns] [--format parquet|csv] [--work DIR] [--extras]
        [--pipeline-solver network|clarabel] [--no-decompose-peer] [--no-csv-peer]

For every problem, in one run: the link form at ``--gamma`` with drones (the budget binds:
a minimum truck share), built once per process (``build_problem``, timed), then solved

* ``network``   :func:`bimodal.strategies.network.solve_network` (the network solver);
* ``clarabel``  Clarabel on the same ``problem.qp`` with the link form's settings;
* ``network-sweep``, ``clarabel-sweep`` (asked for in ``--solvers``): the 11-gamma sweep
  0, 0.1, ..., 1 through ``run_grid`` with that solver (``run_sweep``: the sums of the
  plans' build and solve seconds; the ``run_grid`` wall time in the JSON line and in the
  sweeps' table after the main one), each plan's truck paths decomposed (``plan``'s default);
* ``network-curve``, ``clarabel-curve``: the same sweep with the paths left undecomposed
  (``decompose="lazy"``, never asked): what the explorer's trade-off curve computes;

Each (problem, solver) runs in its own subprocess, so that its peak memory is that
process's peak resident set size (``ru_maxrss``; about 100 MB of it is Python, numpy and
scipy). Per case: build and solve seconds (median over ``--repeats``), peak memory, the
certificate of :func:`~bimodal.strategies.network.certificate` recomputed on the solution
(relative primal, dual, gap), and the objective gap of the network solver to Clarabel;
after the table, each case's first build + solve (the new process's first, with whatever it
loads on first use) beside its median.

The grid (``grid_scenario``): an R x C lattice of two-way streets, 0.2 km blocks with a
+-20 % seeded jitter, every 8th row and column a ``three-lane`` arterial (the rest
``two-lane``), nominal flows drawn per edge (seeded), demand at every node but the hub
(the centre), drones at 25 km/h straight to every node, the paper's prices (m 125, c^T 30,
c^D 0.5) and a budget 10 % above the cheapest. Sizes: 40k = 100 x 100 nodes (39,600
links), 200k = 224 x 224 (200,256), 1m = 500 x 500 (998,000).

**The pipeline** (issue 14 item 2; before the solver comparison, ``--no-pipeline`` skips
it, ``--no-solvers`` runs only it): per size, in its own process, the grid written once as
files (``write_grid_files``: TNTP ``--input tntp`` or GMNS ``--input gmns``, a scenario
TOML with uniform demand; kept in ``--work``, not timed), then stage by stage

* ``read``       ``load_scenario`` (the files read, the scenario built and validated);
* ``build``      ``build_problem`` (the link form at ``--gamma`` with drones);
* ``solve``      the strategies with ``--pipeline-solver`` (default ``network``, the fastest:
                 the network solver; ``clarabel`` for Clarabel);
* ``verify``     ``verified_flows(..., decompose="lazy")``: verification, round-off snapped;
* ``decompose``  the decomposition into paths that ``decompose="lazy"`` defers (its compiled
                 walks, ``bimodal._peel``, built at install; the list walks where it was not built);
* ``plan``       ``plan_of``: metrics, limits, the Plan;
* ``write``      ``Plan.write(format=--format)`` (default Parquet).

Per stage its seconds, process CPU seconds and the process's peak resident memory during it
(Linux: the peak is reset before every stage through ``/proc/self/clear_refs``, so each is
that stage's peak with what earlier stages keep), then the end-to-end time (read to written
plan) against the issue's target for 1M links (<= 60 s, <= 6 GB); also the same plan
written as CSV (the peer of Parquet), written without its paths (``--paths none``: that
end-to-end time), the decomposition again by the list walks that run where ``bimodal._peel`` was not built
(the peer of the compiled walks, ``--no-decompose-peer`` skips it; the two must give the same
paths, flows and cycles to the bit), and with ``--extras`` the PNG, GMNS folder and HTML
page that ``bimodal solve --out`` adds. Before the sizes, the compiled walks' first-call
cost: a fresh process decomposing a 3-edge chain twice (the first call loads
``bimodal._peel``; no cache, no compilation).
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


def _grid_arrays(side: int, seed: int = 0) -> dict:
    """The grid's arrays (see the module docstring); ``grid_scenario`` and the files share them."""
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
    f0 = np.where(art, rng.uniform(800, 2500, tail.size), rng.uniform(50, 900, tail.size))
    return dict(R=R, C=C, idx=idx, tail=tail, head=head, xy=xy, length=length, art=art, f0=f0, rng=rng)


def grid_scenario(side: int, seed: int = 0):
    """The seeded side x side grid scenario (see the module docstring)."""
    from bimodal.network import RoadNetwork
    from bimodal.scenario import Scenario

    g = _grid_arrays(side, seed)
    R, C, idx, tail, head, xy, f0, rng = g["R"], g["C"], g["idx"], g["tail"], g["head"], g["xy"], g["f0"], g["rng"]
    art, length = g["art"], g["length"]
    cls = art.astype(np.int64)  # 0 two-lane, 1 three-lane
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


#: Demand of the file scenario at every node but the hub, parcels/h.
FILE_DEMAND_PARCELS_H = 20.0


def write_grid_files(side: int, folder: Path, fmt: str = "tntp", seed: int = 0) -> Path:
    """The grid as network files and a scenario TOML in ``folder`` (kept: written once per
    size, format and seed); returns the TOML's path.

    ``tntp``: ``grid_net.tntp`` (capacity 1,800 veh/h two-lane, 5,400 three-lane; length in
    km), ``grid_node.tntp`` (x, y in km), ``grid_flow.tntp`` (the nominal flows); ``gmns``:
    ``node.csv`` and ``link.csv`` with the same columns. The scenario derives classes by
    capacity (threshold 3,000 veh/h) and nominal flows from the flow column, puts the hub at
    the centre and :data:`FILE_DEMAND_PARCELS_H` at every other node, with the paper's prices
    and a budget 10 % above the cheapest.
    """
    g = _grid_arrays(side, seed)
    n, m_links = g["R"] * g["C"], g["tail"].size
    folder.mkdir(parents=True, exist_ok=True)
    toml = folder / f"grid-{side}-{fmt}.toml"
    if toml.exists():
        return toml
    ids = np.arange(1, n + 1)
    a, b = ids[g["tail"]], ids[g["head"]]
    cap = np.where(g["art"], 5400.0, 1800.0)
    fft_min = g["length"] / 40.0 * 60.0
    if fmt == "tntp":
        with open(folder / "grid_net.tntp", "w") as fh:
            fh.write(f"<NUMBER OF ZONES> 0\n<NUMBER OF NODES> {n}\n<FIRST THRU NODE> 1\n"
                     f"<NUMBER OF LINKS> {m_links}\n<END OF METADATA>\n\n"
                     "~\tinit_node\tterm_node\tcapacity\tlength\tfree_flow_time\tb\tpower\tspeed\ttoll\tlink_type\t;\n")
            np.savetxt(fh, np.c_[a, b, cap, g["length"], fft_min, np.full(m_links, 0.15), np.full(m_links, 4.0),
                                 np.full(m_links, 40.0), np.zeros(m_links), 1 + g["art"]],
                       fmt="\t%d\t%d\t%.1f\t%.6f\t%.6f\t%.2f\t%.1f\t%.1f\t%.1f\t%d\t;")
        with open(folder / "grid_node.tntp", "w") as fh:
            fh.write("Node\tX\tY\t;\n")
            np.savetxt(fh, np.c_[ids, g["xy"]], fmt="%d\t%.6f\t%.6f\t;")
        with open(folder / "grid_flow.tntp", "w") as fh:
            fh.write("From\tTo\tVolume\tCost\n")
            np.savetxt(fh, np.c_[a, b, g["f0"], fft_min], fmt="%d\t%d\t%.6f\t%.6f")
        files = 'kind = "tntp"\n[network.files]\nnet = "grid_net.tntp"\nnode = "grid_node.tntp"\nflow = "grid_flow.tntp"'
    elif fmt == "gmns":
        with open(folder / "link.csv", "w") as fh:
            fh.write("link_id,from_node_id,to_node_id,dir_flag,length,lanes,capacity,free_speed,link_type,"
                     "nominal_flow_veh_h\n")
            np.savetxt(fh, np.c_[np.arange(1, m_links + 1), a, b, np.ones(m_links), g["length"], np.ones(m_links),
                                 cap, np.full(m_links, 40.0), 1 + g["art"], g["f0"]],
                       fmt="%d,%d,%d,%d,%.6f,%d,%.1f,%.1f,%d,%.6f")
        with open(folder / "node.csv", "w") as fh:
            fh.write("node_id,x_coord,y_coord\n")
            np.savetxt(fh, np.c_[ids, g["xy"]], fmt="%d,%.6f,%.6f")
        files = 'kind = "gmns"\n[network.files]\nnode = "node.csv"\nlink = "link.csv"'
    else:
        raise ValueError(f"fmt is {fmt!r}, expected 'tntp' or 'gmns'")
    hub = int(g["idx"][g["R"] // 2, g["C"] // 2]) + 1
    total = FILE_DEMAND_PARCELS_H * (n - 1)
    budget = 1.1 * total * min(30.0 / 125.0, 0.5)
    toml.write_text(f"""name = "grid-{side}"
title = "seeded grid {side} x {side} ({m_links:,} links), {fmt} files"

[network]
{files}

[network.coordinates]
system = "planar"
unit = "km"

[network.length]
rule = "column"
unit = "km"

[network.road_class]
rule = "capacity-threshold"
threshold_veh_h = 3000
below = "two-lane"
above = "three-lane"

[network.nominal_flow]
rule = "best-known-flow"

[hub]
node = {hub}

[demand]
rule = "uniform"
parcels_h = {FILE_DEMAND_PARCELS_H}

[costs]
truck_usd_h = 30.0
drone_usd_h = 0.5
parcels_per_truck = 125
budget_usd_h = {budget!r}

[drone]
speed_km_h = 25.0

[solve]
gammas = [0.5]
formulation = "link"
""")
    return toml


def latency_model():
    """The default latency model with its fit domain extrapolated (as the paper's reproduction
    and the golden record do): the link QP without edge bounds, the problem the network
    solver solves (it declines edge bounds, and the timings before the fit domain are of
    this problem)."""
    from bimodal.latency import default_latency_model

    return default_latency_model().with_fit_domain("extrapolate")


#: The gammas of the sweep cases (``--solvers ...,network-sweep,clarabel-sweep``).
SWEEP_GAMMAS = tuple(round(0.1 * i, 1) for i in range(11))


def run_sweep(problem_name: str, solver: str, repeats: int, decompose: str = "all") -> dict:
    """An 11-gamma sweep (``SWEEP_GAMMAS``, drones, link form) through ``run_grid``, in this process.

    Seconds: the whole ``run_grid`` (plans verified and decomposed too), and the sums of
    its plans' build and solve seconds; the objective is the sum over the sweep.
    """
    from bimodal.planner import run_grid
    from bimodal.scenario import load_scenario

    sc = load_scenario("chicago-regional") if problem_name == "chicago-regional" else grid_scenario(SIZES[problem_name])
    model = latency_model()
    walls, builds, solves, cpus = [], [], [], []
    plans = []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        plans = run_grid(sc, model, gammas=SWEEP_GAMMAS, drones=(True,), formulation="link", solver=solver,
                         decompose=decompose)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        builds.append(sum(p.build_seconds for p in plans))
        solves.append(sum(p.solve_seconds for p in plans))
    runs = [r for p in plans for r in p.solver_runs if r.solver == "network"]
    rel = [0.0, 0.0, 0.0] if runs else []
    for r in runs:  # the network solver's certificates, worst over the sweep
        for i, v in enumerate(r.backend_status.split("relative ")[1].split(")")[0].split(", ")):
            rel[i] = max(rel[i], float(v))
    return {
        "problem": problem_name, "solver": f"{solver}-{'sweep' if decompose == 'all' else 'curve'}",
        "links": int(sc.network.n_edges),
        "nodes": int(sc.network.n_nodes), "variables": 0, "build_s": statistics.median(builds),
        "solve_s": statistics.median(solves), "wall_s_sweep": statistics.median(walls),
        "solve_cpu_s": statistics.median(cpus), "status": "optimal",
        "iterations": sum(r.iterations or 0 for p in plans for r in p.solver_runs),
        "objective": sum(p.qp_objective_h for p in plans), "cert_rel": rel,
        "cert_ok": all(r.status == "optimal" for r in runs),
        "strategies": sorted({p.strategy for p in plans}),
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def run_case(problem_name: str, solver: str, gamma: float, repeats: int) -> dict:
    """One (problem, solver) case, in this process."""
    if solver.endswith("-sweep"):
        return run_sweep(problem_name, solver[: -len("-sweep")], repeats)
    if solver.endswith("-curve"):
        return run_sweep(problem_name, solver[: -len("-curve")], repeats, decompose="lazy")
    from bimodal.problem import build_problem
    from bimodal.scenario import load_scenario
    from bimodal.solvers import network_flow_settings, solve_qp
    from bimodal.strategies.network import certificate, solve_network

    if problem_name == "chicago-regional":
        sc = load_scenario("chicago-regional")
    else:
        sc = grid_scenario(SIZES[problem_name])
    model = latency_model()
    builds, solves, cpus = [], [], []
    sol = prob = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        prob = build_problem(sc, model, gamma=gamma, drones=True, formulation="link")
        builds.append(time.perf_counter() - t0)
        t0, c0 = time.perf_counter(), time.process_time()
        if solver.startswith("network"):
            sol = solve_network(prob)
        else:
            sol = solve_qp(prob.qp, "clarabel", settings=network_flow_settings("clarabel"))
        solves.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    cert = certificate(prob.qp, sol.z, sol.dual_eq, sol.dual_ineq)
    return {
        "problem": problem_name, "solver": solver, "links": int(sc.network.n_edges), "nodes": int(sc.network.n_nodes),
        "variables": int(prob.qp.n), "build_s": statistics.median(builds), "solve_s": statistics.median(solves),
        "solve_cpu_s": statistics.median(cpus),
        "status": sol.status, "iterations": sol.iterations, "objective": sol.objective,
        "cert_rel": list(cert.relative), "cert_ok": bool(cert.ok),
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "first_s": builds[0] + solves[0],
        "how": sol.backend_status.split("; ", 1)[-1] if solver == "network" else sol.backend_status,
    }


def _peak_reset() -> bool:
    """Reset this process's peak resident set (Linux ``/proc/self/clear_refs``), so that the
    next :func:`_peak_mb` is the peak of one stage; False where that is not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _peak_mb() -> float:
    """Peak resident set since the last reset (``VmHWM``), else of the whole process, MB."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_pipeline(size: str, gamma: float, *, fmt: str, out_format: str, solver: str, work: Path,
                 peer_csv: bool = True, extras: bool = False, decompose_peer: bool = True) -> dict:
    """The whole pipeline on the grid's files, in this process, stage by stage: seconds and
    peak resident memory of each (the peak reset before every stage)."""
    import dataclasses
    import shutil
    import tempfile
    from unittest import mock

    from bimodal import decomposition

    from bimodal.lazy_paths import Decompose, DeferredPathFlows
    from bimodal.planner import _x_unit, plan_of
    from bimodal.problem import build_problem
    from bimodal.scenario import load_scenario
    from bimodal.solution import verified_flows
    from bimodal.strategies import SolveContext, solve

    toml = write_grid_files(SIZES[size], work / f"{size}-{fmt}", fmt)  # not timed: the input
    model = latency_model()
    stages: dict[str, dict] = {}
    exact = _peak_reset()
    state: dict = {}

    def stage(name, fn):
        _peak_reset()
        t0, c0 = time.perf_counter(), time.process_time()
        state[name] = fn()
        stages[name] = {"s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "peak_mb": _peak_mb()}

    out = Path(tempfile.mkdtemp(prefix=f"bench_scale_{size}_", dir=work))
    ctx = SolveContext(solver=solver)
    stage("read", lambda: load_scenario(toml))
    sc = state["read"]
    stage("build", lambda: build_problem(sc, model, gamma=gamma, drones=True, formulation="link",
                                         x_unit_veh_h=_x_unit(sc, solver)))
    prob = state["build"]
    stage("solve", lambda: solve(prob, ctx))
    solved = state["solve"]
    stage("verify", lambda: verified_flows(solved.problem, solved.z, what="bench", solver=solver, decompose="lazy"))
    flows = state["verify"]
    stage("decompose", lambda: flows.path_flows.get())  # what decompose="lazy" defers
    stage("plan", lambda: plan_of(prob, dataclasses.replace(solved, flows=flows), ctx))
    p = state["plan"]
    stage("write", lambda: p.write(out, format=out_format))
    written = sum(f.stat().st_size for f in state["write"].values())
    # --paths none: the same plan without its paths (no decompose stage), written
    bare = dataclasses.replace(p, path_flows=DeferredPathFlows(Decompose.NONE))
    _peak_reset()
    t0 = time.perf_counter()
    bare.write(out / "bare", format=out_format)
    no_paths = {"s": time.perf_counter() - t0, "peak_mb": _peak_mb()}
    peer_dec = None
    if decompose_peer:  # the list walks (no compiled module) on the same flows: the compiled walks' peer
        mine = p.path_flows
        compiled = "bimodal._peel" in sys.modules  # loaded by the decompose stage (where it was built)
        with mock.patch.object(decomposition, "_kernel", lambda: None):
            _peak_reset()
            t0, c0 = time.perf_counter(), time.process_time()
            psc = solved.problem.scenario
            old = solved.problem.layout.path_flows(psc.network, psc.hub, solved.z, flows.x_veh_h,
                                                   flows.verification.tolerance)
            peer_dec = {"s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "peak_mb": _peak_mb(),
                        "compiled": compiled}
        peer_dec["same"] = bool(
            all(np.array_equal(getattr(old.paths, k), getattr(mine.paths, k)) for k in ("indptr", "edges", "end_node"))
            and old.flow_veh_h.tobytes() == mine.flow_veh_h.tobytes()
            and old.cycle_edge_flow_veh_h.tobytes() == mine.cycle_edge_flow_veh_h.tobytes()
            and old.cycle_flow_cancelled_veh_h == mine.cycle_flow_cancelled_veh_h
            and old.residual_max == mine.residual_max)
        del old, mine
    peer = None  # last: its 10 GB at 1M links would stay in the process's resident set
    if out_format == "parquet" and peer_csv:  # the same plan as CSV tables + flows in the JSON: the peer
        _peak_reset()
        t0 = time.perf_counter()
        p.write(out / "csv", format="csv")
        peer = {"s": time.perf_counter() - t0, "peak_mb": _peak_mb()}
    extra = {}
    if extras:  # what bimodal solve --out writes besides Plan.write
        from bimodal.explorer.static import html_available, write_plan_html
        from bimodal.gmns import write_gmns
        from bimodal.plotting import plot_plan, save_figure

        for name, fn in (("png", lambda: save_figure(plot_plan(p).figure, out / "plan.png")),
                         ("gmns", lambda: write_gmns(p, out)),
                         ("html", (lambda: write_plan_html(p, out / "plan.html")) if html_available() else None)):
            if fn is not None:
                t0 = time.perf_counter()
                fn()
                extra[name] = time.perf_counter() - t0
    shutil.rmtree(out, ignore_errors=True)
    run = solved.runs[0]
    return {"problem": size, "links": int(sc.network.n_edges), "nodes": int(sc.network.n_nodes), "input": fmt,
            "format": out_format, "solver": solver, "variables": int(prob.qp.n), "stages": stages,
            "total_s": sum(v["s"] for v in stages.values()), "iterations": run.iterations,
            "status": run.status, "paths": int(p.path_flows.paths.n_paths), "written_mb": written / 2**20,
            "objective": p.metrics.objective_h, "verified": bool(p.verification.ok),
            "peak_mb": max(v["peak_mb"] for v in stages.values()), "per_stage_peak": exact,
            "write_csv": peer, "write_no_paths": no_paths, "decompose_peer": peer_dec, "extras": extra,
            "path_entries": int(p.path_flows.paths.edges.size)}


def kernel_first_call() -> dict:
    """In this fresh process: seconds of a first and a second decomposition of a 3-edge chain
    by the compiled walks (the first loads :mod:`bimodal._peel`, compiled at install)."""
    from bimodal import decomposition
    from bimodal.network import RoadNetwork

    net = RoadNetwork("chain", np.arange(1, 5), np.array([0, 1, 2]), np.array([1, 2, 3]), np.ones(3),
                      np.zeros(3, np.int64), ("road",), np.zeros(3), np.ones(4, bool))
    x, y = np.array([3.0, 2.0, 1.0]), np.array([0.0, 1.0, 1.0, 1.0])
    out = {}
    decomposition._COMPILED_MIN_EDGES = 0  # the compiled walks even on 3 edges
    for k in ("first_s", "second_s"):
        t0 = time.perf_counter()
        decomposition.decompose_flows(net, 0, x, y)
        out[k] = time.perf_counter() - t0
    out["built"] = "bimodal._peel" in sys.modules  # (else the list walks ran)
    return out


def _kernel_cost() -> dict | None:
    """The compiled walks' first-call cost: :func:`kernel_first_call` in a new process."""
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--kernel-case"], capture_output=True,
                         text=True)
    if out.returncode != 0:
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def _growth(rows: list[dict], pick) -> str:
    """``a -> b -> c s (n^k, n^k)``: a quantity over the sizes and its exponents in the links."""
    ok = [r for r in rows if "error" not in r]
    vals = [pick(r) for r in ok]
    exps = [np.log(v1 / v0) / np.log(r1["links"] / r0["links"]) if v0 > 0 and v1 > 0 else float("nan")
            for r0, r1, v0, v1 in zip(ok, ok[1:], vals, vals[1:])]
    return " -> ".join(f"{v:.2f}" for v in vals) + (" (" + ", ".join(f"n^{k:.2f}" for k in exps) + ")" if exps else "")


def _pipeline_table(rows: list[dict], a, kernel: dict | None = None) -> None:
    names = ("read", "build", "solve", "verify", "decompose", "plan", "write")
    print(f"\npipeline per stage: {a.input} files in, link form at gamma {a.gamma} with drones, solve by "
          f"{a.pipeline_solver}, plan written as {a.format}; seconds / peak resident MB of the stage "
          "(process peak reset before each stage); peak MB: the largest stage peak\n")
    hdr = f"{'problem':9} {'links':>9} " + " ".join(f"{n:>14}" for n in names) + f" {'total s':>8} {'peak MB':>8}"
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        if "error" in r:
            print(f"{r['problem']:9} error: {r['error']}")
            continue
        cells = " ".join(f"{r['stages'][n]['s']:7.2f}/{r['stages'][n]['peak_mb']:6.0f}" for n in names)
        print(f"{r['problem']:9} {r['links']:>9,} {cells} {r['total_s']:8.2f} {r['peak_mb']:8.0f}")
    print("\nprocess CPU seconds per stage (the same runs; on a shared machine the steadier measure)\n")
    hdr = f"{'problem':9} {'links':>9} " + " ".join(f"{n:>9}" for n in names) + f" {'total':>8}"
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        if "error" not in r:
            print(f"{r['problem']:9} {r['links']:>9,} " + " ".join(f"{r['stages'][n]['cpu_s']:9.2f}" for n in names)
                  + f" {sum(r['stages'][n]['cpu_s'] for n in names):8.2f}")
    print()
    for r in rows:
        if "error" in r:
            continue
        rest = r["total_s"] - r["stages"]["solve"]["s"]
        print(f"{r['problem']}: {r['variables']:,} variables, {r['iterations']} iterations ({r['status']}), "
              f"{r['paths']:,} paths, {r['written_mb']:.0f} MB written; end to end {r['total_s']:.1f} s "
              f"(all but the solve {rest:.1f} s), peak {r['peak_mb'] / 1024:.2f} GB"
              + (f"; target at 1M links: <= 60 s, <= 6 GB: {'met' if r['total_s'] <= 60 and r['peak_mb'] <= 6144 else 'not met'}"
                 if r["problem"] == "1m" else ""))
        if r.get("write_no_paths"):
            b = r["write_no_paths"]
            st = r["stages"]
            bare = r["total_s"] - st["decompose"]["s"] - st["write"]["s"] + b["s"]
            peak = max([b["peak_mb"]] + [st[n]["peak_mb"] for n in names if n not in ("decompose", "write")])
            print(f"{r['problem']}: with --paths none (no decompose stage; write {b['s']:.2f} s, peak {b['peak_mb']:.0f} MB, "
                  f"no path table): end to end {bare:.1f} s (all but the solve {bare - st['solve']['s']:.1f} s), "
                  f"peak {peak / 1024:.2f} GB")
        if r.get("extras"):
            print(f"{r['problem']}: solve --out's other files: "
                  + ", ".join(f"{k} {v:.2f} s" for k, v in r["extras"].items()))
        if r.get("write_csv"):
            w, c = r["stages"]["write"], r["write_csv"]
            print(f"{r['problem']}: the peer, the same plan written as CSV (flows in the JSON): {c['s']:.2f} s, "
                  f"peak {c['peak_mb']:.0f} MB; Parquet {c['s'] / w['s']:.1f}x faster")
        if r.get("decompose_peer"):
            d, c = r["stages"]["decompose"], r["decompose_peer"]
            print(f"{r['problem']}: decomposition ({r['paths']:,} paths, {r.get('path_entries', 0):,} path entries) "
                  f"by the {'compiled' if c['compiled'] else 'list'} walks {d['s']:.2f} s ({d['cpu_s']:.2f} s CPU), "
                  f"peak {d['peak_mb']:.0f} MB; the peer, the list walks (no compiled module): {c['s']:.2f} s "
                  f"({c['cpu_s']:.2f} s CPU), peak {c['peak_mb']:.0f} MB; {c['s'] / d['s']:.1f}x faster "
                  f"({c['cpu_s'] / d['cpu_s']:.1f}x in CPU); same paths, flows and cycles to the bit: {c['same']}")
    ok = [r for r in rows if "error" not in r]
    if len(ok) > 1:
        print("growth with the links, " + " -> ".join(r["problem"] for r in ok) + ":")
        print("  end to end s " + _growth(ok, lambda r: r["total_s"]))
        print("  all but the solve s " + _growth(ok, lambda r: r["total_s"] - r["stages"]["solve"]["s"]))
        for n in ("solve", "decompose"):
            print(f"  {n} s " + _growth(ok, lambda r: r["stages"][n]["s"])
                  + "; CPU s " + _growth(ok, lambda r: r["stages"][n]["cpu_s"]))
        if all(r.get("decompose_peer") for r in ok):
            print("  decompose by the list walks s " + _growth(ok, lambda r: r["decompose_peer"]["s"]))
        print("  peak MB " + _growth(ok, lambda r: r["peak_mb"]))
    if kernel is not None:
        print(f"compiled walks (bimodal._peel), first call in a new process: {kernel['first_s'] * 1e3:.1f} ms "
              f"(loading the module), second call {kernel['second_s'] * 1e3:.2f} ms" if kernel["built"] else
              "bimodal._peel was not built: the list walks")


def pipeline_main(a) -> None:
    """Each size's pipeline in its own process (a fresh interpreter: its memory is the stage's)."""
    kernel = _kernel_cost()
    print(json.dumps({"kernel_first_call": kernel}), file=sys.stderr, flush=True)
    rows = []
    for size in [s for s in a.sizes.split(",") if s]:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--pipeline-case", size, "--gamma", str(a.gamma),
               "--input", a.input, "--format", a.format, "--pipeline-solver", a.pipeline_solver, "--work", str(a.work)]
        cmd += ["--extras"] if a.extras else []
        cmd += ["--no-decompose-peer"] if a.no_decompose_peer else []
        cmd += ["--no-csv-peer"] if a.no_csv_peer else []
        try:
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=a.timeout, env=os.environ.copy())
            rec = json.loads(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 else \
                {"problem": size, "error": out.stderr.strip().splitlines()[-1:]}
        except subprocess.TimeoutExpired:
            rec = {"problem": size, "error": f"timeout after {a.timeout:.0f} s"}
        rows.append(rec)
        print(json.dumps(rec), file=sys.stderr, flush=True)
    _pipeline_table(rows, a, kernel)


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
    ap.add_argument("--pipeline-solver", default="network", help="pipeline: the solve's --solver (network, clarabel, ...)")
    ap.add_argument("--no-decompose-peer", action="store_true",
                    help="pipeline: skip the decomposition by the list walks (the compiled walks' peer)")
    ap.add_argument("--no-csv-peer", action="store_true", help="pipeline: skip the plan written as CSV (Parquet's peer)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bimodal_bench_scale"), help="pipeline: files folder")
    ap.add_argument("--extras", action="store_true", help="pipeline: also time the PNG, GMNS and HTML of solve --out")
    ap.add_argument("--pipeline-case", help=argparse.SUPPRESS)
    ap.add_argument("--kernel-case", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.kernel_case:
        print(json.dumps(kernel_first_call()))
        return
    if a.pipeline_case:
        print(json.dumps(run_pipeline(a.pipeline_case, a.gamma, fmt=a.input, out_format=a.format,
                                      solver=a.pipeline_solver, work=a.work, extras=a.extras,
                                      decompose_peer=not a.no_decompose_peer, peer_csv=not a.no_csv_peer)))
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
    hdr = (f"{'problem':17} {'links':>9} {'solver':14} {'build s':>8} {'solve s':>8} {'cpu s':>8} {'iters':>6} {'peak MB':>8} "
           f"{'certificate (primal, dual, gap)':>34} {'obj gap':>9} {'solve ratio':>11} {'cpu ratio':>9}")
    print(hdr)
    print("-" * len(hdr))
    by = {(r["problem"], r["solver"]): r for r in rows}
    for r in rows:
        if "error" in r:
            print(f"{r['problem']:17} {'':>9} {r['solver']:14} error: {r['error']}")
            continue
        kind = r["solver"].split("-")[-1] if r["solver"].endswith(("-sweep", "-curve")) else ""
        ref = by.get((r["problem"], f"clarabel-{kind}" if kind else "clarabel"))
        gap = ratio = cratio = ""
        if ref is not None and "error" not in ref and not r["solver"].startswith("clarabel"):
            gap = f"{abs(r['objective'] - ref['objective']) / abs(ref['objective']):9.1e}"
            ratio = f"{r['solve_s'] / ref['solve_s']:10.2f}x"
            if "solve_cpu_s" in r and "solve_cpu_s" in ref:
                cratio = f"{r['solve_cpu_s'] / ref['solve_cpu_s']:8.2f}x"
        cert = (", ".join(f"{v:.1e}" for v in r["cert_rel"]) + (" ok" if r["cert_ok"] else " FAIL")) \
            if r["cert_rel"] else "-"
        print(f"{r['problem']:17} {r['links']:>9,} {r['solver']:14} {r['build_s']:8.3f} {r['solve_s']:8.3f} {r.get('solve_cpu_s', float('nan')):8.3f} "
              f"{r['iterations'] or 0:>6} {r['peak_mb']:8.0f} {cert:>34} {gap:>9} {ratio:>11} {cratio:>9}")
    print("\nsolve ratio: network solve seconds / Clarabel solve seconds in this run (< 1: network faster); "
          "cpu: the same in process CPU seconds (a fairer ratio on a machine shared with other jobs)")
    firsts = [r for r in rows if "error" not in r and "first_s" in r]
    if firsts:  # (a new process's first solve: the Chicago target is build + solve <= 0.1 s)
        print("\nbuild + solve s: the process's first (a new process) and the median of the repeats")
        for r in firsts:
            print(f"  {r['problem']:17} {r['solver']:14} first {r['first_s']:7.3f}  median "
                  f"{r['build_s'] + r['solve_s']:7.3f}  ({r['how']})")
    sweeps = [r for r in rows if "error" not in r and "wall_s_sweep" in r]
    if sweeps:  # the sweep target is the whole run_grid, plans verified and made
        print(f"\n11-gamma sweeps, run_grid wall s (median of {a.repeats}); target <= 0.5 s on Chicago regional")
        for r in sweeps:
            ref = by.get((r["problem"], "clarabel-" + r["solver"].split("-")[-1]))
            vs = (f"  ({r['wall_s_sweep'] / ref['wall_s_sweep']:.2f}x clarabel's {ref['wall_s_sweep']:.3f})"
                  if ref is not None and ref is not r and "error" not in ref else "")
            print(f"  {r['problem']:17} {r['solver']:14} {r['wall_s_sweep']:7.3f}{vs}")


if __name__ == "__main__":
    main()
