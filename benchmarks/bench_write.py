"""The output writers of ``bimodal solve --out`` on this checkout against another commit.

    BIMODAL_DATA=../shared/networks .venv/bin/python benchmarks/bench_write.py --against 8c912ad
    BIMODAL_DATA=../shared/networks .venv/bin/python benchmarks/bench_write.py --against 8c912ad --rounds 1 --skip-cli

Checks REV out into a temporary git worktree, then alternates processes of this checkout's
``src`` and REV's ``src`` (same interpreter and packages). Each process loads a scenario,
plans it once (gamma = 0.5, drones, the default latency model) and times each writer on
that plan: ``Plan.write`` (JSON and CSV tables), the PNG (``plot_plan`` + ``save_figure``),
``write_gmns`` and the HTML page (``explorer.static.write_plan_html``). ``first`` is the
writer's first call in the process (with the imports it pulls in, as one ``bimodal solve``
pays them), ``warm`` the best of ``--repeats`` calls after it. Then the whole
``bimodal solve chicago-regional --gamma 0.5 --out DIR`` (two plans, every output) is timed
as a command, alternating the two sources. Medians over ``--rounds`` processes; the worktree
is removed afterwards. Numbers are wall times on a shared machine: the ratio is the number
to quote.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WRITERS = ("Plan.write", "png", "gmns", "html")

TIMER = r"""
import json, sys, tempfile, time
from pathlib import Path
from bimodal.scenario import load_scenario
from bimodal.latency import default_latency_model
from bimodal.planner import plan
name, data, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
p = plan(load_scenario(name, data_dir=data), default_latency_model(), gamma=0.5, drones=True)


def png(d):
    from bimodal.plotting import plot_plan, save_figure
    save_figure(plot_plan(p).figure, d / "plan.png")


def gmns(d):
    from bimodal.gmns import write_gmns
    write_gmns(p, d)


def html(d):
    from bimodal.explorer.static import write_plan_html
    write_plan_html(p, d / "plan.html")


out = {}
with tempfile.TemporaryDirectory(prefix="bench-write-") as tmp:
    d = Path(tmp)
    for key, f in (("Plan.write", p.write), ("png", png), ("gmns", gmns), ("html", html)):
        times = []
        for _ in range(1 + repeats):
            t = time.perf_counter()
            f(d)
            times.append(time.perf_counter() - t)
        out[key] = {"first": times[0], "warm": min(times[1:])}
print(json.dumps(out))
"""


def _writers(src: Path, name: str, data: str, repeats: int) -> dict[str, dict[str, float]]:
    env = {**os.environ, "PYTHONPATH": str(src), "BIMODAL_DATA": data}
    out = subprocess.run([sys.executable, "-c", TIMER, name, data, str(repeats)], env=env, capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _solve_wall(src: Path, data: str, out_dir: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(src), "BIMODAL_DATA": data}
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "bimodal.cli", "solve", "chicago-regional", "--gamma", "0.5", "--out",
                    str(out_dir)], env=env, capture_output=True, text=True, check=True)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", required=True, help="git revision to compare with, e.g. 8c912ad")
    ap.add_argument("--scenarios", nargs="+", default=["chicago-regional", "sioux-falls"])
    ap.add_argument("--rounds", type=int, default=3, help="alternating process pairs per scenario")
    ap.add_argument("--repeats", type=int, default=3, help="warm calls per writer and process (best taken)")
    ap.add_argument("--skip-cli", action="store_true", help="do not time the whole bimodal solve command")
    ap.add_argument("--data", default=os.environ.get("BIMODAL_DATA", str(ROOT.parent / "shared" / "networks")))
    args = ap.parse_args()
    data = str(Path(args.data).resolve())
    with tempfile.TemporaryDirectory(prefix="bimodal-bench-write-") as tmp:
        wt = Path(tmp) / "rev"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(wt), args.against],
                       check=True)
        try:
            sources = {"here": ROOT / "src", "there": wt / "src"}
            runs: dict[str, dict[str, list]] = {}
            for name in args.scenarios:
                runs[name] = {"here": [], "there": []}
                for _ in range(args.rounds):
                    for side, src in sources.items():
                        runs[name][side].append(_writers(src, name, data, args.repeats))
            walls: dict[str, list[float]] = {"here": [], "there": []}
            if not args.skip_cli:
                for _ in range(args.rounds):
                    for side, src in sources.items():
                        walls[side].append(_solve_wall(src, data, Path(tmp) / f"out-{side}"))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], check=False)
    load = os.getloadavg()[0]
    rev = args.against
    print(f"writers of one plan (gamma = 0.5, drones, default model), seconds; medians of {args.rounds} processes; "
          f"first = first call in the process (with its imports), warm = best of {args.repeats} later calls; "
          f"load average {load:.2f}")
    print(f"{'scenario':18s} {'writer':11s} {'first':>8s} {rev + ' first':>15s} {'ratio':>6s} "
          f"{'warm':>8s} {rev + ' warm':>14s} {'ratio':>6s}")
    for name, sides in runs.items():
        total = {"here": {"first": 0.0, "warm": 0.0}, "there": {"first": 0.0, "warm": 0.0}}
        for w in WRITERS:
            med = {side: {k: statistics.median(r[w][k] for r in sides[side]) for k in ("first", "warm")}
                   for side in sides}
            for side in med:
                for k in med[side]:
                    total[side][k] += med[side][k]
            _row(name, w, med)
        _row(name, "all four", total)
    if walls["here"]:
        a, b = statistics.median(walls["here"]), statistics.median(walls["there"])
        print(f"\nbimodal solve chicago-regional --gamma 0.5 --out DIR (two plans, every output), wall seconds, "
              f"median of {args.rounds}: this checkout {a:.2f}, {rev} {b:.2f}, ratio {a / b:.3f}")


def _row(name: str, writer: str, med: dict[str, dict[str, float]]) -> None:
    h, t = med["here"], med["there"]
    print(f"{name:18s} {writer:11s} {h['first']:8.3f} {t['first']:15.3f} {h['first'] / t['first']:6.2f} "
          f"{h['warm']:8.3f} {t['warm']:14.3f} {h['warm'] / t['warm']:6.2f}")


if __name__ == "__main__":
    main()
