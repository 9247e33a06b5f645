"""Hub-siting benchmark (issue 11 item 5): ``bimodal site`` speed and the heuristic's gap.

Usage::

    .venv/bin/python benchmarks/bench_site.py [--repeats 3] [--anaheim-step 12] [--skip-anaheim] [--data DIR]

In one run, at gamma = 0.5 with drones, every evaluation one link-form QP (no cache):

1. **Sioux Falls, k = 2, exhaustive** (all 276 sets of the 24 nodes; target <= 5 s):

   * ``api``: :func:`bimodal.siting.site_hubs` in this process with ``workers`` 1 and 2,
     interleaved (1, 2, 1, 2, ...) ``--repeats`` times: median wall time and CPU time (this
     process and its worker processes);
   * ``cli``: the command ``bimodal site sioux-falls --candidates all-through --hubs 2
     --workers N --no-progress`` in a fresh process (imports, network, search, report), the
     same interleaving; the number the 5 s target is about.

   The ratio quoted is the median wall time with 2 workers over the one with 1.

2. **Anaheim, k = 3**: the candidates are every ``--anaheim-step``-th through node in
   node order (step 12: 32 nodes, C(32, 3) = 4,960 sets). The heuristic (``exhaustive_limit
   = 0``: greedy then swaps) against the exhaustive optimum over the same candidates (the
   check, with 2 workers): J of greedy alone, of greedy+swaps and of the optimum, the gap
   (heuristic - optimum) / optimum, the heuristic set's rank among all sets, and the QPs
   and time of each.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_city import data_dir, latency_model, machine  # noqa: E402

GAMMA = 0.5
TARGET_S = 5.0


def cpu_s() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def sioux_api(sc, model, repeats: int) -> dict[int, dict]:
    from bimodal.siting import site_hubs

    runs: dict[int, list] = {1: [], 2: []}
    best = {}
    for _ in range(repeats):
        for w in (1, 2):
            c0 = cpu_s()
            r = site_hubs(sc, model, k=2, candidates="all-through", gamma=GAMMA, workers=w, progress=False)
            runs[w].append((r.wall_s, cpu_s() - c0))
            assert r.method == "exhaustive" and r.n_qps == 276
            best[w] = (r.best, r.best_objective_min, [e.objective_min for e in r.evaluations])
    assert best[1] == best[2], "1 and 2 workers disagree"
    return {w: {"wall": statistics.median(t for t, _ in v), "wall_min": min(t for t, _ in v),
                "cpu": statistics.median(c for _, c in v), "best": best[w][0], "j": best[w][1]}
            for w, v in runs.items()}


def sioux_cli(repeats: int, data: Path) -> dict[int, dict]:
    exe = Path(sys.executable).parent / "bimodal"
    env = {**os.environ, "BIMODAL_DATA": str(data)}
    runs: dict[int, list] = {1: [], 2: []}
    for _ in range(repeats):
        for w in (1, 2):
            t = time.perf_counter()
            p = subprocess.run([str(exe), "site", "sioux-falls", "--candidates", "all-through", "--hubs", "2",
                                "--workers", str(w), "--no-progress"], capture_output=True, text=True, env=env)
            runs[w].append(time.perf_counter() - t)
            if p.returncode != 0:
                raise SystemExit(f"bimodal site failed: {p.stderr}")
    return {w: {"wall": statistics.median(v), "wall_min": min(v), "wall_max": max(v)} for w, v in runs.items()}


def anaheim(model, step: int, data: Path) -> dict:
    from bimodal.scenario import load_scenario
    from bimodal.siting import site_hubs

    sc = load_scenario("anaheim", data_dir=data)
    cand = np.flatnonzero(sc.network.through)[::step]
    kw = dict(k=3, candidates=cand, gamma=GAMMA, progress=False)
    heur = site_hubs(sc, model, exhaustive_limit=0, workers=1, **kw)
    exh = site_hubs(sc, model, exhaustive_limit=math.comb(cand.size, 3), workers=2, **kw)
    assert heur.method == "greedy+swaps" and exh.method == "exhaustive"
    ranking = exh.ranking()
    rank = next(i for i, e in enumerate(ranking, 1) if e.hubs == heur.best)
    assert ranking[rank - 1].objective_min == heur.best_objective_min, "the same set, another J"
    return {"n_candidates": int(cand.size), "candidates": heur.candidates, "heur": heur, "exh": exh, "rank": rank,
            "gap": (heur.best_objective_min - exh.best_objective_min) / exh.best_objective_min,
            "greedy_gap": (heur.greedy_objective_min - exh.best_objective_min) / exh.best_objective_min}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--anaheim-step", type=int, default=12)
    ap.add_argument("--skip-anaheim", action="store_true")
    ap.add_argument("--data", default=None)
    a = ap.parse_args()
    data = data_dir(a.data)
    os.environ.setdefault("BIMODAL_DATA", str(data))
    from bimodal.scenario import load_scenario

    print(machine())
    model, label = latency_model()
    print(f"latency model: {label}; gamma = {GAMMA}, drones on, link form, Clarabel; no cache")
    sc = load_scenario("sioux-falls", data_dir=data)
    api = sioux_api(sc, model, a.repeats)
    cli = sioux_cli(a.repeats, data)
    print()
    print(f"Sioux Falls, k = 2, exhaustive (276 sets, one QP each); medians of {a.repeats}, interleaved; "
          f"target <= {TARGET_S:g} s")
    print(f"{'case':34s} {'workers':>7s} {'wall s':>7s} {'min s':>7s} {'CPU s':>7s} {'ms/set':>7s}")
    for w in (1, 2):
        r = api[w]
        print(f"{'site_hubs (in this process)':34s} {w:7d} {r['wall']:7.2f} {r['wall_min']:7.2f} {r['cpu']:7.2f} "
              f"{1e3 * r['wall'] / 276:7.2f}")
    for w in (1, 2):
        r = cli[w]
        print(f"{'bimodal site (fresh process)':34s} {w:7d} {r['wall']:7.2f} {r['wall_min']:7.2f} {'':>7s} "
              f"{1e3 * r['wall'] / 276:7.2f}")
    print(f"2 workers / 1 worker, wall: site_hubs {api[2]['wall'] / api[1]['wall']:.2f}x, "
          f"bimodal site {cli[2]['wall'] / cli[1]['wall']:.2f}x (below 1: faster)")
    print(f"best: hubs {', '.join(map(str, api[1]['best']))}, J = {api[1]['j']:.4f} min (same with 1 and 2 workers); "
          f"target {'met' if max(cli[1]['wall'], cli[2]['wall']) <= TARGET_S else 'MISSED'}")
    if not a.skip_anaheim:
        r = anaheim(model, a.anaheim_step, data)
        h, e = r["heur"], r["exh"]
        print()
        print(f"Anaheim, k = 3, {r['n_candidates']} candidates (every {a.anaheim_step}th through node: "
              f"{', '.join(map(str, r['candidates']))}); C = {e.n_subsets:,} sets")
        print(f"{'search':34s} {'hubs':>14s} {'J min':>8s} {'gap':>8s} {'QPs':>6s} {'wall s':>7s}")
        print(f"{'greedy alone':34s} {' '.join(map(str, h.greedy)):>14s} {h.greedy_objective_min:8.4f} "
              f"{100 * r['greedy_gap']:7.2f}% {'':>6s} {'':>7s}")
        print(f"{'greedy+swaps (%d swaps), 1 worker' % h.n_swaps:34s} {' '.join(map(str, h.best)):>14s} "
              f"{h.best_objective_min:8.4f} {100 * r['gap']:7.2f}% {h.n_qps:6d} {h.wall_s:7.2f}")
        print(f"{'exhaustive, 2 workers':34s} {' '.join(map(str, e.best)):>14s} {e.best_objective_min:8.4f} "
              f"{0.0:7.2f}% {e.n_qps:6d} {e.wall_s:7.2f}")
        print(f"heuristic set's rank among the {e.n_subsets:,} sets: {r['rank']}; infeasible sets: "
              f"{e.n_infeasible} of {e.n_subsets:,}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\nload average {load:.2f} at the end")


if __name__ == "__main__":
    main()
