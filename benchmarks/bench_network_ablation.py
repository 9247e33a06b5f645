"""The network solver's cold solve with each of its start and polish rules switched off, in one run.

Usage::

    BIMODAL_DATA=/work/shared/networks .venv/bin/python benchmarks/bench_network_ablation.py \\
        [--problems chicago-regional,40k] [--gammas 0.1,0.5,1.0] [--repeats 3]

For every problem (Chicago regional, the seeded 40k grid of ``bench_scale.py``; the link
form with drones, the default latency model with its fit domain extrapolated) and gamma,
:func:`bimodal.strategies.network.solve_network` without a hint (a cold solve: the interior
point, then the polish), once per variant, alternating, medians of ``--repeats``:

* ``current``        the solver as it is;
* ``ones-start``     the interior point's bound multipliers start at one, not from the
                     start's reduced costs (``reduced_cost_start=False``);
* ``face-ratio-1``   an edge is on the interior point's face where its flow exceeds its
                     multiplier (``FACE_RATIO = 1``), not 1e-4 times it;
* ``give-up-off``    a polish from the interior point is not given up when its first
                     face is far off or a step makes it worse (``give_up=False``);
* ``ground-always``  the undetermined nodes are priced by road after every failed face,
                     not only below ``GROUND_BELOW`` (``GROUND_BELOW = inf``);
* ``all-off``        all four at once (the rules of commit 8b169c6; the array work and the
                     pricing by road are the current ones);
* ``warm-start``     the current solver with the bush warm start (``warm_start=True``:
                     the polish from the face of :mod:`bimodal.strategies._warm_flows`' flows
                     first, the interior point only if that is not certified). The other
                     variants are solved with ``warm_start=False`` (the cold solve as it was
                     before it; by default a cold solve now starts from it).

Per case: process CPU seconds (``time.process_time``), interior-point iterations and
polish steps (from ``backend_status``; for ``warm-start`` also its Algorithm B passes), whether the certificate passed, and the objective's
relative difference to ``current``; the ratio is the variant's CPU over ``current``'s in
this run. Run with ``OPENBLAS_NUM_THREADS=1`` for CPU seconds without OpenBLAS's waiting
threads (the solver itself makes no BLAS call; the problem's build does).
"""

from __future__ import annotations

import argparse
import functools
import re
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

VARIANTS = ("current", "ones-start", "face-ratio-1", "give-up-off", "ground-always", "all-off", "warm-start")


def _problem(name: str, gamma: float):
    from bench_scale import SIZES, grid_scenario, latency_model

    from bimodal.problem import build_problem
    from bimodal.scenario import load_scenario

    sc = load_scenario(name) if name == "chicago-regional" else grid_scenario(SIZES[name])
    return build_problem(sc, latency_model(), gamma=gamma, drones=True, formulation="link")


def _forcing(fn, **forced):
    """``fn`` with keyword arguments ``forced`` whatever the caller passes."""

    @functools.wraps(fn)
    def call(*args, **kw):
        return fn(*args, **{**kw, **forced})

    return call


def _solve(prob, variant: str):
    """One cold solve with ``variant``'s rules; the module is restored afterwards."""
    import numpy as np

    import bimodal.strategies.network as nw

    saved = {k: getattr(nw, k) for k in ("_interior_point", "_polish", "FACE_RATIO", "GROUND_BELOW")}
    off = {variant} if variant != "all-off" else {"ones-start", "face-ratio-1", "give-up-off", "ground-always"}
    try:
        if "ones-start" in off:
            nw._interior_point = _forcing(saved["_interior_point"], reduced_cost_start=False)
        if "give-up-off" in off:
            nw._polish = _forcing(saved["_polish"], give_up=False)
        if "face-ratio-1" in off:
            nw.FACE_RATIO = 1.0
        if "ground-always" in off:
            nw.GROUND_BELOW = np.inf
        c0 = time.process_time()
        sol = nw.solve_network(prob, warm_start=variant == "warm-start")
        return time.process_time() - c0, sol
    finally:
        for k, v in saved.items():
            setattr(nw, k, v)


def _counts(status: str) -> tuple[int, int, int]:
    """(interior-point iterations, polish steps, warm-start passes) from ``backend_status``."""
    m = re.search(r"interior point: (\d+) iterations, polish: (\d+) steps", status)
    ipm, pol = (int(m.group(1)), int(m.group(2))) if m else (0, 0)
    w = re.search(r"warm start: (\d+) passes, polish: (\d+) steps", status)
    return ipm, pol + (int(w.group(2)) if w else 0), int(w.group(1)) if w else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", default="chicago-regional,40k")
    ap.add_argument("--gammas", default="0.1,0.5,1.0")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    print(f"{'problem':18s} {'gamma':>5s} {'variant':20s} {'cpu s':>7s} {'ratio':>6s} {'ipm':>4s} {'polish':>6s} "
          f"{'bush':>5s} {'cert':>4s} {'obj vs current':>14s}")
    for name in a.problems.split(","):
        for g in (float(v) for v in a.gammas.split(",")):
            prob = _problem(name, g)
            _solve(prob, "current")  # (first-call costs out of the timings)
            _solve(prob, "warm-start")
            cpu = {v: [] for v in VARIANTS}
            sols = {}
            for _ in range(a.repeats):
                for v in VARIANTS:
                    t, sols[v] = _solve(prob, v)
                    cpu[v].append(t)
            ref = statistics.median(cpu["current"])
            for v in VARIANTS:
                s = sols[v]
                ipm, pol, bush = _counts(s.backend_status)
                rel = abs(s.objective - sols["current"].objective) / max(1.0, abs(sols["current"].objective))
                med = statistics.median(cpu[v])
                print(f"{name:18s} {g:5.2f} {v:20s} {med:7.3f} {med / ref:5.2f}x {ipm:4d} {pol:6d} {bush:5d} "
                      f"{'ok' if s.status == 'optimal' else 'FAIL':>4s} {rel:14.1e}")


if __name__ == "__main__":
    main()
