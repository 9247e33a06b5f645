"""Per-plan overhead against another commit: the same plan() loop on this checkout and on REV.

    BIMODAL_DATA=../shared/networks .venv/bin/python benchmarks/bench_overhead.py --against 1d0711f
    BIMODAL_DATA=../shared/networks .venv/bin/python benchmarks/bench_overhead.py --against 1d0711f --fresh

Checks REV out into a temporary git worktree, then alternates processes of this checkout's
``src`` and REV's ``src`` (same interpreter and packages), each timing best-of-``--repeats``
loops of ``--plans`` Sioux Falls plans (gamma = 0.5, drones, the paper's all-vehicle plane
extrapolated, so that both commits solve the same problem), and prints the medians and their ratio. The
worktree is removed afterwards. Numbers are wall times; the ratio is the number to quote.

By default every plan is of the same scenario object (what the explorer and repeated
``plan`` calls do); ``--fresh`` plans each on its own copy (``Scenario.replace()``, made
before the clock starts), so that nothing a scenario's earlier plans computed is reused:
the first plan of a scenario, as in one ``bimodal solve``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

LOOP = r"""
import sys, time
from bimodal import load_scenario, plan
from bimodal.latency import default_latency_model
sc = load_scenario("sioux-falls", data_dir=sys.argv[1])
m = default_latency_model()
if hasattr(m, "with_latency"):
    m = m.with_latency("paper")
if hasattr(m, "with_fit_domain"):  # the same problem as older commits: no fit-domain bounds
    m = m.with_fit_domain("extrapolate")
form, n, repeats, fresh = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == "1"
for g in (0.5, 1.0):
    plan(sc, m, gamma=g, formulation=form)
best = float("inf")
for _ in range(repeats):
    scs = [sc.replace() if fresh else sc for _ in range(n)]
    t = time.perf_counter()
    while scs:  # each copy dies after its plan, as after one solve
        plan(scs.pop(), m, gamma=0.5, formulation=form)
    best = min(best, (time.perf_counter() - t) / n)
print(best)
"""


def _time(src: Path, data: str, form: str, plans: int, repeats: int, fresh: bool) -> float:
    env = {**os.environ, "PYTHONPATH": str(src)}
    out = subprocess.run([sys.executable, "-c", LOOP, data, form, str(plans), str(repeats), str(int(fresh))],
                         env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="git revision to compare with, e.g. 1d0711f")
    ap.add_argument("--rounds", type=int, default=3, help="alternating process pairs per form")
    ap.add_argument("--plans", type=int, default=100, help="plans per timed loop")
    ap.add_argument("--repeats", type=int, default=5, help="timed loops per process (best taken)")
    ap.add_argument("--data", default=os.environ.get("BIMODAL_DATA", str(ROOT.parent / "shared" / "networks")))
    ap.add_argument("--fresh", action="store_true", help="each plan on its own copy of the scenario")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bimodal-overhead-") as tmp:
        wt = Path(tmp) / "rev"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(wt), args.against],
                       check=True)
        try:
            rows = []
            for form in ("link", "path"):
                here, there = [], []
                for _ in range(args.rounds):
                    here.append(_time(ROOT / "src", args.data, form, args.plans, args.repeats, args.fresh))
                    there.append(_time(wt / "src", args.data, form, args.plans, args.repeats, args.fresh))
                rows.append((form, statistics.median(here), statistics.median(there)))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], check=False)
    load = os.getloadavg()[0]
    print(f"per-plan wall time, Sioux Falls, gamma = 0.5, drones, paper's plane, "
          f"{'each plan on a fresh scenario copy' if args.fresh else 'one scenario object'}; medians of "
          f"{args.rounds} processes, each the best of {args.repeats} x {args.plans} plans; load average {load:.2f}")
    print(f"{'form':6s} {'this checkout ms':>17s} {args.against + ' ms':>14s} {'ratio':>7s}")
    for form, a, b in rows:
        print(f"{form:6s} {a * 1e3:17.3f} {b * 1e3:14.3f} {a / b:7.3f}")


if __name__ == "__main__":
    main()
