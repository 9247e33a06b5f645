"""Trip-table benchmark (issue 12): nominal flows from a trip table, then a plan.

Usage::

    .venv/bin/python benchmarks/bench_assignment.py [--networks sioux-falls,anaheim,chicago-sketch]
                                                    [--gap 1e-4] [--data DIR] [--json]

AequilibraE is imported once before the timings (its import time is printed). For every
network, in one process, with a fresh (temporary) assignment cache so that the
assignment really runs:

* ``assignment``  the catalogue's ``_trips.tntp`` assigned by :func:`bimodal.assignment.user_equilibrium`
                  (AequilibraE bfw, one thread) to the relative gap ``--gap``: the gap reached,
                  the iterations and the seconds; then the UE flows against the network's
                  best-known flows (``_flow.tntp``): the largest relative difference over the
                  links whose best-known flow is at least 1 % of the largest one, the largest
                  absolute difference (veh/h), and the relative L1 difference
                  sum |ue - best| / sum best;
* ``scenario``    the built-in scenario with ``[network.nominal_flow] rule =
                  "user-equilibrium"`` (the network's own rule applied to the UE flows: ``use
                  = "flow-capacity-ratio"`` for Sioux Falls, ``"flow"`` elsewhere) loaded from
                  the now-filled cache: seconds;
* ``plan``        ``plan(...)`` at gamma = 0.5 with drones, link form (Clarabel) on that
                  scenario, and the same on today's built-in (best-known flows): seconds and
                  the relative difference of the objective J.

"end to end" (the trip-table path) = assignment + scenario + plan.
The latency model is the shipped SUMO calibration.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FOLDERS = {"sioux-falls": ("SiouxFalls", "SiouxFalls"), "anaheim": ("Anaheim", "Anaheim"),
           "chicago-sketch": ("Chicago-Sketch", "ChicagoSketch")}


def bench(name: str, data: Path, gap: float, model) -> dict:
    from bimodal import assignment as A
    from bimodal import plan, tntp
    from bimodal.scenario import load_scenario, scenario_from_dict

    folder, stem = FOLDERS[name]
    raw = tntp.load_tntp(data / folder / f"{stem}_net.tntp", flows=data / folder / f"{stem}_flow.tntp")
    trips = A.read_trips(data / folder / f"{stem}_trips.tntp")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["BIMODAL_CACHE"] = cache
        t0 = time.perf_counter()
        ue = A.user_equilibrium(raw.init_node, raw.term_node, raw.free_flow_time, raw.capacity, raw.b, raw.power,
                                trips, block_through_zones=raw.first_thru_node > 1, relative_gap=gap)
        t_assign = time.perf_counter() - t0
        best = raw.flow
        big = best >= 0.01 * best.max()
        rel_big = float(np.max(np.abs(ue.flow[big] - best[big]) / best[big]))
        doc = tomllib.loads(resources.files("bimodal").joinpath("scenarios", f"{name}.toml").read_text())
        old = doc["network"]["nominal_flow"]
        new = {"rule": "user-equilibrium", "relative_gap": gap}
        if old["rule"] == "flow-capacity-ratio":
            new.update(use="flow-capacity-ratio", beta_veh_h=old["beta_veh_h"])
        doc["network"]["nominal_flow"] = new
        t0 = time.perf_counter()
        sc_ue = scenario_from_dict(doc, source=f"{name}-ue", data_dir=data)
        t_scen = time.perf_counter() - t0
    today = load_scenario(name, data_dir=data)
    t0 = time.perf_counter()
    p_ue = plan(sc_ue, model, gamma=0.5, drones=True, formulation="link")
    t_plan = time.perf_counter() - t0
    p_today = plan(today, model, gamma=0.5, drones=True, formulation="link")
    return {
        "network": name, "links": int(raw.n_links), "zones": int(trips.zones.size), "trips": trips.total,
        "target_gap": gap, "gap_reached": ue.relative_gap, "iterations": ue.iterations,
        "assignment_s": t_assign, "scenario_from_cache_s": t_scen, "plan_s": t_plan,
        "end_to_end_s": t_assign + t_scen + t_plan,
        "max_rel_diff_links_ge_1pct_of_max": rel_big, "n_links_ge_1pct_of_max": int(big.sum()),
        "max_abs_diff_veh_h": float(np.max(np.abs(ue.flow - best))),
        "rel_l1_diff": float(np.abs(ue.flow - best).sum() / best.sum()),
        "objective_ue": p_ue.metrics.objective_h, "objective_best_known": p_today.metrics.objective_h,
        "objective_rel_diff": abs(p_ue.metrics.objective_h / p_today.metrics.objective_h - 1),
        "method": ue.method,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--networks", default="sioux-falls,anaheim,chicago-sketch")
    ap.add_argument("--gap", type=float, default=1e-4)
    ap.add_argument("--data", default=os.environ.get("BIMODAL_DATA") or str(REPO.parent / "shared" / "networks"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from bimodal.latency import default_latency_model

    model = default_latency_model()
    os.environ.setdefault("AEQ_SHOW_PROGRESS", "FALSE")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as bimodal.assignment sets it
    t0 = time.perf_counter()
    import aequilibrae.paths  # noqa: F401  (imported once, outside the timings)

    t_import = time.perf_counter() - t0
    rows = [bench(n.strip(), Path(args.data), args.gap, model) for n in args.networks.split(",") if n.strip()]
    if args.json:
        print(json.dumps({"python": sys.version.split()[0], "machine": platform.machine(),
                          "cpus": os.cpu_count(), "aequilibrae_import_s": t_import, "runs": rows}, indent=1))
        return 0
    print(f"trip table -> user equilibrium (target relative gap {args.gap:g}) -> plan (gamma 0.5, drones, link form)")
    print(f"{'network':15s} {'links':>6s} {'zones':>5s} {'gap':>9s} {'iter':>5s} {'assign s':>9s} {'plan s':>7s} "
          f"{'e2e s':>7s} {'max rel*':>9s} {'max abs':>8s} {'rel L1':>8s} {'J diff':>8s}")
    for r in rows:
        print(f"{r['network']:15s} {r['links']:6d} {r['zones']:5d} {r['gap_reached']:9.2e} {r['iterations']:5d} "
              f"{r['assignment_s']:9.2f} {r['plan_s']:7.2f} {r['end_to_end_s']:7.2f} "
              f"{100 * r['max_rel_diff_links_ge_1pct_of_max']:8.2f}% {r['max_abs_diff_veh_h']:8.1f} "
              f"{100 * r['rel_l1_diff']:7.2f}% {100 * r['objective_rel_diff']:7.3f}%")
    print("* largest relative difference to the best-known flows over links carrying >= 1 % of the largest "
          "best-known flow; J diff: the plan's objective from UE flows vs from best-known flows")
    print(f"{rows[0]['method']}, one thread (imported once before the timings: {t_import:.1f} s); "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}, Python {sys.version.split()[0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
