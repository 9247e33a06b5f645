"""The runs whose results must not change when the solve layer is rearranged.

Every built-in scenario at its gammas, without and with drones, in the link form and, where
it applies, the path form (P_K; k shortest paths on the city networks, as the benchmarks
run it), the path form written each other way it can be written, the other backends, and
the sweeps the benchmarks run. ``tests/data/golden/`` holds their results as recorded
before the solve layer was rearranged (``python tests/golden_cases.py --record``);
``tests/test_golden.py`` re-runs every case and compares to a relative 1e-9.

Each case is a function of (scenarios, model) -> list of plans, written against today's
public API; the recorded values are plain numbers, independent of the API.
"""

from __future__ import annotations

import argparse
import functools
import gzip
import json
import sys
from pathlib import Path
from typing import Callable

import numpy as np

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "data" / "golden"

SCENARIOS = ("example", "sioux-falls", "sioux-falls-length-column", "anaheim", "chicago-sketch",
             "chicago-regional")
PATH_FORM = ("example", "sioux-falls", "sioux-falls-length-column")
CLARABEL = "clarabel"
SWEEP_11 = tuple(float(g) for g in np.round(np.linspace(0.0, 1.0, 11), 10))


def _cases() -> dict[str, Callable]:
    from bimodal import plan, run_grid
    from bimodal.planner import solve_problem
    from bimodal.problem import build_problem

    # the recordings are Clarabel's: every case that names no backend is pinned to it (the
    # default "auto" hands link forms from 5,000 edges to the network solver, equal to 1e-7,
    # which tests/strategies/test_network_solver.py checks)
    plan = functools.partial(plan, solver=CLARABEL)
    run_grid = functools.partial(run_grid, solver=CLARABEL)
    cases: dict[str, Callable] = {}
    for name in SCENARIOS:
        cases[f"{name}/link"] = lambda sc, m: run_grid(sc, m, formulation="link")
        if name in PATH_FORM:
            cases[f"{name}/path"] = lambda sc, m: run_grid(sc, m, formulation="path")
    for name in ("anaheim", "chicago-sketch", "chicago-regional"):
        cases[f"{name}/k5"] = lambda sc, m: run_grid(sc, m, formulation="path", k_shortest=5,
                                                     drones=(True,), gammas=(0.5,))
    cases["sioux-falls/k3-grid"] = lambda sc, m: run_grid(sc, m, formulation="path", k_shortest=3)

    def path_written(how: str) -> Callable:
        def run(sc, m):
            out = []
            for d in (False, True):
                for g in sc.gammas:
                    prob = build_problem(sc, m, gamma=g, drones=d, formulation="path", path_hessian=how)
                    out.append(solve_problem(prob, solver=CLARABEL))
            return out
        return run

    for how in ("lifted", "explicit", "hop-layered"):
        cases[f"sioux-falls/path-{how}"] = path_written(how)
        cases[f"example/path-{how}"] = path_written(how)
    for solver in ("osqp", "highs"):
        cases[f"sioux-falls/link-{solver}"] = (
            lambda s: lambda sc, m: [plan(sc, m, gamma=g, drones=True, formulation="link", solver=s)
                                     for g in (0.0, 0.5, 1.0)])(solver)
        cases[f"sioux-falls/path-{solver}"] = (
            lambda s: lambda sc, m: [plan(sc, m, gamma=0.5, drones=True, formulation="path", solver=s)])(solver)
    cases["sioux-falls/budget"] = lambda sc, m: [plan(sc, m, gamma=0.5, drones=True, budget_usd_h=b)
                                                 for b in (27_600.0, 30_000.0, 35_000.0, 50_000.0)]
    cases["chicago-regional/sweep-11"] = lambda sc, m: run_grid(sc, m, gammas=SWEEP_11, drones=(True,))
    cases["chicago-regional/sweep-cold"] = lambda sc, m: run_grid(
        sc, m, gammas=(0.1, 0.5, 0.9), drones=(True,), warm_start=False, reuse_workspace=False, workers=1)
    cases["sioux-falls/sweep-11-path"] = lambda sc, m: run_grid(sc, m, gammas=SWEEP_11, formulation="path")
    cases["chicago-sketch/sweep-11-workspace"] = lambda sc, m: run_grid(
        sc, m, gammas=SWEEP_11, drones=(True,), warm_start=False)
    return cases


def scenario_of(case: str) -> str:
    return case.split("/")[0]


def record(plans) -> dict:
    """The numbers of a list of plans that must not change."""
    runs = []
    for p in plans:
        mt = p.metrics
        x = np.asarray(p.x_veh_h, dtype=float)
        y = np.asarray(p.y_trucks_h, dtype=float)
        nz_x, nz_y = np.flatnonzero(x), np.flatnonzero(y)
        runs.append({
            "gamma": p.gamma,
            "drones": p.drones,
            "metrics": {k: float(v) for k, v in mt.__dict__.items()},
            "n_edges": int(x.size),
            "n_nodes": int(y.size),
            "x_index": nz_x.tolist(),
            "x_value": x[nz_x].tolist(),
            "y_index": nz_y.tolist(),
            "y_value": y[nz_y].tolist(),
        })
    return {"runs": runs}


def paper_model():
    """The shipped model charging the paper's all-vehicle plane (SPEC section 2), which the
    recordings were made with; the shipped default also carries per-type planes."""
    from bimodal import default_latency_model

    return default_latency_model().with_latency("paper").with_fit_domain("extrapolate")  # the paper extrapolates


def run_case(case: str, scenarios: dict, model):
    return _cases()[case](scenarios[scenario_of(case)], model)


def golden_file(case: str) -> Path:
    return GOLDEN / (case.replace("/", "__") + ".json.gz")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", action="store_true", help="(re)write tests/data/golden/")
    ap.add_argument("--data-dir", default=str(HERE.parents[1] / "shared" / "networks"))
    ap.add_argument("cases", nargs="*")
    a = ap.parse_args(argv)
    from bimodal import load_scenario

    model = paper_model()
    names = a.cases or list(_cases())
    scenarios = {s: load_scenario(s, data_dir=a.data_dir) for s in {scenario_of(c) for c in names}}
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for c in names:
        doc = record(run_case(c, scenarios, model))
        print(c, len(doc["runs"]), "runs", file=sys.stderr)
        if a.record:
            golden_file(c).write_bytes(gzip.compress((json.dumps(doc, separators=(",", ":")) + "\n").encode(), mtime=0))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
