"""The network solver's factorisations: CHOLMOD (cvxopt) against QDLDL on the solver's own matrices.

    BIMODAL_DATA=../shared/networks .venv/bin/python benchmarks/bench_cholesky.py --sizes 40k,200k,1m

For each problem (Chicago regional unless ``--no-chicago``, then the seeded grids of
``bench_scale.py``: gamma 0.5, drones, link form) one ``solve_network`` runs with its
``SPDFactor`` recorded: the interior point's normal matrices (one pattern, new values each
iteration) and the polish's face Laplacians (each a new pattern, factorised once). Then,
in this process and alternating the two backends ``--repeats`` times, it times in process
CPU seconds (the machine is shared; CPU seconds are the fair measure):

* refactorisation: the numeric factorisation of each of the first ``--matrices`` normal
  matrices after one symbolic analysis (``qdldl.Solver.update`` against
  ``cvxopt.cholmod.numeric`` with the values handed over as ``SPDFactor`` does), and a
  solve;
* face: a fresh ``SPDFactor`` per face, one factorisation and two solves (what the polish
  does), with ``bimodal._cholesky.BACKENDS`` restricted to the one backend and CHOLMOD
  allowed for any matrix.

The ratio column is CHOLMOD / QDLDL (< 1: CHOLMOD faster). ``cycles/row`` is the matrix
graph's independent cycles per row, which ``CHOLMOD_MIN_CYCLES`` compares.

``--solve`` also times whole ``solve_network`` calls, alternating the default (CHOLMOD from
``CHOLMOD_MIN_ROWS``) and QDLDL only (``CHOLMOD_MIN_ROWS`` set above the size), in CPU
seconds, with their iterations and objectives.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_scale import SIZES, grid_scenario, latency_model  # noqa: E402


def record(problem_name: str):
    """The normal matrices (first SPDFactor) and the face matrices (first matrix of each other one)."""
    from bimodal import _cholesky
    from bimodal.problem import build_problem
    from bimodal.scenario import load_scenario
    from bimodal.strategies import network

    sc = load_scenario("chicago-regional") if problem_name == "chicago-regional" else grid_scenario(SIZES[problem_name])
    prob = build_problem(sc, latency_model(), gamma=0.5, drones=True, formulation="link")
    factors: list[list] = []

    class Recording(_cholesky.SPDFactor):
        def __init__(self) -> None:
            super().__init__()
            self.seen: list = []
            factors.append(self.seen)

        def factor(self, M_upper):
            self.seen.append(M_upper.copy())
            return super().factor(M_upper)

    original = network.SPDFactor
    network.SPDFactor = Recording
    try:
        sol = network.solve_network(prob)
    finally:
        network.SPDFactor = original
    normals = [m for m in factors[0] if m.shape == factors[0][-1].shape]
    faces = [f[0] for f in factors[1:] if f]
    return normals, faces, sol


def _cpu(fn) -> float:
    c = time.process_time()
    fn()
    return time.process_time() - c


def time_backends(normals, faces, repeats: int, matrices: int) -> dict:
    import cvxopt
    import qdldl

    from bimodal import _cholesky

    Ms = normals[1:1 + matrices] or normals[:1]
    rhs = np.ones(Ms[0].shape[0])
    out = {k: [] for k in ("q_ref", "c_ref", "c_ref_wall", "q_sol", "c_sol", "q_face", "c_face", "c_sym")}
    qs = qdldl.Solver(Ms[0], upper=True)
    ch = _cholesky._Cholmod(cvxopt, Ms[0])
    saved = (_cholesky.BACKENDS, _cholesky.CHOLMOD_MIN_ROWS, _cholesky.CHOLMOD_MIN_CYCLES)

    def faces_with(backend: str) -> None:
        _cholesky.BACKENDS, _cholesky.CHOLMOD_MIN_ROWS, _cholesky.CHOLMOD_MIN_CYCLES = (backend,), 0, -1.0
        for F in faces:
            f = _cholesky.SPDFactor()
            f.factor(F)
            b = np.ones(F.shape[0])
            f.solve(b)
            f.solve(b)

    try:
        for _ in range(repeats):
            out["q_ref"].append(_cpu(lambda: [qs.update(M, upper=True) for M in Ms]) / len(Ms))
            w = time.perf_counter()
            out["c_ref"].append(_cpu(lambda: [ch.factor(M) for M in Ms]) / len(Ms))
            out["c_ref_wall"].append((time.perf_counter() - w) / len(Ms))
            out["q_sol"].append(_cpu(lambda: [qs.solve(rhs) for _ in Ms]) / len(Ms))
            out["c_sol"].append(_cpu(lambda: [ch.solve(rhs) for _ in Ms]) / len(Ms))
            out["c_sym"].append(_cpu(lambda: _cholesky._Cholmod(cvxopt, Ms[0])))
            if faces:
                out["q_face"].append(_cpu(lambda: faces_with("qdldl")) / len(faces))
                out["c_face"].append(_cpu(lambda: faces_with("cholmod")) / len(faces))
    finally:
        _cholesky.BACKENDS, _cholesky.CHOLMOD_MIN_ROWS, _cholesky.CHOLMOD_MIN_CYCLES = saved
    return {k: statistics.median(v) if v else float("nan") for k, v in out.items()}


def time_solves(problem_name: str, repeats: int) -> None:
    """Whole solves: the default backends against QDLDL only, alternating in this process."""
    from bimodal import _cholesky
    from bimodal.problem import build_problem
    from bimodal.scenario import load_scenario
    from bimodal.strategies.network import solve_network

    sc = load_scenario("chicago-regional") if problem_name == "chicago-regional" else grid_scenario(SIZES[problem_name])
    prob = build_problem(sc, latency_model(), gamma=0.5, drones=True, formulation="link")
    saved = _cholesky.CHOLMOD_MIN_ROWS
    cpu: dict[str, list[float]] = {"default": [], "QDLDL only": []}
    sols = {}
    try:
        for _ in range(repeats):
            for label, rows in (("default", saved), ("QDLDL only", 1 << 62)):
                _cholesky.CHOLMOD_MIN_ROWS = rows
                c = time.process_time()
                sols[label] = solve_network(prob)
                cpu[label].append(time.process_time() - c)
    finally:
        _cholesky.CHOLMOD_MIN_ROWS = saved
    d, q = statistics.median(cpu["default"]), statistics.median(cpu["QDLDL only"])
    for label, t in (("default", d), ("QDLDL only", q)):
        sol = sols[label]
        print(f"  solve {problem_name} {label:<11} CPU s {t:8.3f}  objective {sol.objective!r}  "
              f"{sol.status}; {sol.backend_status.split('; ', 1)[-1]}")
    print(f"  solve {problem_name} ratio default / QDLDL only: {d / q:.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="40k,200k", help=f"grids of bench_scale.py: {','.join(SIZES)}")
    ap.add_argument("--no-chicago", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--matrices", type=int, default=5, help="normal matrices refactorised per repeat")
    ap.add_argument("--solve", action="store_true", help="also whole solves: default against QDLDL only")
    a = ap.parse_args()
    names = ([] if a.no_chicago else ["chicago-regional"]) + [s for s in a.sizes.split(",") if s]
    print(f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')}; CPU ms, medians of {a.repeats}")
    head = (f"{'problem':<18}{'rows':>9}{'nnz':>10}{'cycles/row':>11} | {'refactor QDLDL':>15}{'CHOLMOD':>9}"
            f"{'ratio':>7}{'(wall)':>8} | {'solve QDLDL':>12}{'CHOLMOD':>9} | {'CHOLMOD analysis':>17} | "
            f"{'faces':>6}{'rows':>9}{'face QDLDL':>11}{'CHOLMOD':>9}{'ratio':>7}")
    print(head)
    print("-" * len(head))
    for name in names:
        normals, faces, sol = record(name)
        t = time_backends(normals, faces, a.repeats, a.matrices)
        M = normals[0]
        n = M.shape[0]
        cyc = (M.nnz - 2 * n) / n
        frows = int(statistics.median(F.shape[0] for F in faces)) if faces else 0
        ms = 1e3
        print(f"{name:<18}{n:>9,}{M.nnz:>10,}{cyc:>11.2f} | {t['q_ref'] * ms:>15.1f}{t['c_ref'] * ms:>9.1f}"
              f"{t['c_ref'] / t['q_ref']:>6.2f}x{t['c_ref_wall'] * ms:>8.1f} | {t['q_sol'] * ms:>12.1f}{t['c_sol'] * ms:>9.1f} | "
              f"{t['c_sym'] * ms:>17.1f} | {len(faces):>6}{frows:>9,}{t['q_face'] * ms:>11.1f}{t['c_face'] * ms:>9.1f}"
              f"{t['c_face'] / t['q_face']:>6.2f}x")
        sys.stdout.flush()
        if a.solve:
            time_solves(name, a.repeats)
            sys.stdout.flush()
    print("refactor: numeric factorisation after one analysis ((wall): CHOLMOD's in wall ms, for BLAS threads);"
          " CHOLMOD analysis: spmatrix + cholmod.symbolic once;"
          " face: fresh factorisation + 2 solves per face; ratio CHOLMOD / QDLDL")


if __name__ == "__main__":
    main()
