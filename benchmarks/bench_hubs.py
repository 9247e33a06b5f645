"""Real-operations benchmark (SPEC section 8): several hubs and every drone limit, link form.

Usage::

    .venv/bin/python benchmarks/bench_hubs.py [--repeats 5] [--data DIR]

In one run, at gamma = 0.5 with drones, medians of ``--repeats`` build + solve times
(``bimodal.plan``: scenario -> problem -> strategies -> verified, decomposed plan; the
scenario is loaded once, outside the timing):

* ``chicago-regional-hubs``  five hubs, 15 km range, a zone around O'Hare, drone and truck
  fleets, 80 % payload share (target: build + solve <= 1.0 s);
* ``chicago-regional``       the same network and demand with its one hub and no limits
  (the paper's model), the peer in the same run;
* the same pair on Sioux Falls (``sioux-falls-hubs`` and ``sioux-falls`` in the link form).

Each case runs in its own subprocess, so the peak memory is that case's.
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

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_city import data_dir, latency_model, machine  # noqa: E402

CASES = ("chicago-regional-hubs", "chicago-regional", "sioux-falls-hubs", "sioux-falls")
GAMMA = 0.5
TARGET_S = 1.0


def run_case(name: str, repeats: int, data: Path) -> dict:
    from bimodal import load_scenario, plan

    model, label = latency_model()
    sc = load_scenario(name, data_dir=data)
    rows = []
    p = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        p = plan(sc, model, gamma=GAMMA, drones=True, formulation="link")
        rows.append((time.perf_counter() - t0, p.build_seconds, p.solve_seconds))
        assert p.verification.ok
    binding = sorted({lv.kind for lv in p.limits if lv.binding})
    return {"case": name, "total_s": statistics.median(r[0] for r in rows),
            "build_s": statistics.median(r[1] for r in rows), "solve_s": statistics.median(r[2] for r in rows),
            "hubs": int(sc.ops.hubs.n_hubs), "drone_edges": int(sc.ops.drone_edges.n_edges),
            "variables": p.n_variables, "binding": ", ".join(binding) or "-",
            "parcel_min": p.metrics.parcel_latency_min, "societal_min": p.metrics.societal_latency_min,
            "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "model": label}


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
    results = {}
    for case in CASES:
        r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--case", case, "--repeats",
                            str(args.repeats), "--data", str(data)], capture_output=True, text=True)
        if r.returncode != 0:
            print(f"{case}: error: {(r.stderr.strip().splitlines() or ['?'])[-1]}")
            return 1
        results[case] = json.loads(r.stdout.strip().splitlines()[-1])
    print(f"bimodal real-operations benchmark, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"machine: {machine()}")
    print(f"latency model: {next(iter(results.values()))['model']}")
    print(f"gamma = {GAMMA}, drones on, link form; medians of {args.repeats} runs\n")
    head = (f"{'scenario':22s} {'hubs':>4s} {'drone edges':>11s} {'variables':>9s} {'build s':>8s} {'solve s':>8s} "
            f"{'total s':>8s} {'peak MiB':>8s}  binding limits")
    print(head)
    print("-" * len(head))
    for r in results.values():
        print(f"{r['case']:22s} {r['hubs']:4d} {r['drone_edges']:11,d} {r['variables']:9,d} {r['build_s']:8.3f} "
              f"{r['solve_s']:8.3f} {r['total_s']:8.3f} {r['peak_mib']:8.0f}  {r['binding']}")
    five, one = results["chicago-regional-hubs"], results["chicago-regional"]
    print(f"\nChicago regional, five hubs with every limit: {five['total_s']:.3f} s (target <= {TARGET_S} s); "
          f"the one-hub paper model in the same run: {one['total_s']:.3f} s ({five['total_s'] / one['total_s']:.2f}x).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
