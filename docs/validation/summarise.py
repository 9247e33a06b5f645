"""Print the tables of docs/validation.md from the study's reports (docs/validation/study.sh).

    .venv/bin/python docs/validation/summarise.py [REPORTS [STAGE ...]]   # default docs/validation, every stage

Reads REPORTS/<stage>/validation.json and REPORTS/<stage>.log for every stage asked for
that has run (default: one-plan, pair, links, signals, priority).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np

STAGES = ("one-plan", "pair", "links", "signals", "priority")


def _iv(iv: dict) -> str:
    if iv["mean"] is None:
        return "n/a"
    if iv["half_width"] is None:
        return f"{iv['mean']:.3f}"
    return f"{iv['mean']:.3f} ± {iv['half_width']:.3f}"


def _p(v, signed=True, digits=1) -> str:
    if v is None:
        return "n/a"
    return f"{v:+.{digits}f}" if signed else f"{v:.{digits}f}"


def stage_tables(name: str, doc: dict, log: str) -> list[str]:
    st = doc["settings"]
    cmp = doc["model_comparison"]
    out = [f"### {name}: {st['junctions']} mode, {st['seeds']} seed(s), warm-up {st['warmup_s'] / 60:g} min, "
           f"window {st['measure_s'] / 60:g} min, SUMO {st.get('sumo_version')}", ""]
    runs = re.findall(r"(?:== (\S+) load ([\d.]+) [^\n]*\n(?:.*\n)*?)?(\d+) seed\(s\) simulated, (\d+) from the "
                      r"cache, (\d+) s", log)
    for when, load, n, cached, wall in runs:
        out.append(f"Run{' of ' + when if when else ''}{' (load ' + load + ')' if load else ''}: {n} seeds simulated, "
                   f"{cached} from the cache, {wall} s of wall time.")
    cpu = [s["sumo_cpu_s"] for p in doc["plans"] for s in p["seeds"] if s.get("sumo_cpu_s") is not None]
    wall = [s["sumo_wall_s"] for p in doc["plans"] for s in p["seeds"]]
    if wall:
        out.append(f"SUMO per seed: {min(wall):.0f}-{max(wall):.0f} s wall"
                   + (f", {min(cpu):.0f}-{max(cpu):.0f} s CPU" if cpu else "") + ".")
    out.append("")
    keys = [x["model"] for x in cmp["models"]]
    out += ["| plan | status | simulated societal, min (95% t) | " + " | ".join(f"{k}" for k in keys)
            + " | simulated parcel, min (95% t) | " + " | ".join(f"{k}" for k in keys) + " |",
            "|---" * (3 + 2 * len(keys) + 0) + "|---|"]
    for p in cmp["plans"]:
        soc = [f"{e['predicted']['societal_min']:.3f} ({_p(e['error_pct']['societal'])} %)" for e in p["models"]]
        par = [f"{e['predicted']['parcel_min']:.2f} ({_p(e['error_pct']['parcel'])} %)" for e in p["models"]]
        out.append(f"| {p['label']} | {p['status']} | {_iv(p['simulated']['societal_min'])} | " + " | ".join(soc)
                   + f" | {_iv(p['simulated']['parcel_min'])} | " + " | ".join(par) + " |")
    for p in doc["plans"]:
        both = [e for e in p["edges"] if e["simulated_truck_s"] is not None and e["simulated_car_s"] is not None]
        if len(both) >= 3 and p["status"] != "gridlocked":
            km = np.array([e["length_km"] for e in both])
            extra = np.array([e["simulated_truck_s"] - e["simulated_car_s"] for e in both])
            b, a = np.polyfit(km, extra, 1)
            out.append(f"\n{p['label']}: a truck's simulated edge time exceeds a car's by {extra.mean():.0f} s on "
                       f"average over the {len(both)} edges with trucks ({km.min():.2f}-{km.max():.2f} km); least "
                       f"squares {a:.0f} s {b:+.1f} s per km of edge.")
    for p in cmp["plans"]:
        v = p.get("parcel_from_simulated_edge_times_min")
        if v is not None:
            out.append(f"\n{p['label']}: parcel latency from the simulated truck edge times {v:.2f} min.")
    out += ["", "| rank | model | planner's | societal mean abs error % | parcel mean abs error % | "
            "edge MAPE % all / car / truck | score % |", "|---|---|---|---|---|---|---|"]
    for x in sorted(cmp["models"], key=lambda x: (x["rank"] is None, x["rank"] or 0)):
        a, e = x["mean_abs_error_pct"], x["edge_mape_pct"]
        out.append(f"| {x['rank'] or '-'} | {x['model']} | {'yes' if x['planner_model'] else ''} | "
                   f"{_p(a['societal'], False)} | {_p(a['parcel'], False)} | {_p(e['all'], False)} / "
                   f"{_p(e['car'], False)} / {_p(e['truck'], False)} | {_p(x['score_pct'], False)} |")
    out += ["", "| plan | seed | status | f0 inserted | backlog start -> end | on the road start -> end | "
            "filling, % of due | collisions | teleports jam/yield/lane | trucks unfinished | stops made/expected |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in doc["plans"]:
        for s in p["seeds"]:
            h = s["health"]
            t = h["teleports"]
            out.append(f"| {p['label']} | {s['seed']} | {s['status']} | {100 * h['share_inserted']:.1f} % | "
                       f"{h['backlog_at_measure_start']} -> {h['backlog_at_end']} | "
                       f"{h['running_at_measure_start']} -> {h['running_at_end']} | "
                       f"{100 * h['in_system_growth'] / max(h['vehicles_due_in_window'], 1):.1f} | {h['collisions']} | "
                       f"{t['jam']}/{t['yield']}/{t['wrong_lane']} | {h['trucks_unfinished']} of "
                       f"{h['trucks_measured']} | {s['truck_stops']['made']}/{s['truck_stops']['expected']} |")
    for c in doc.get("drones_comparison", []):
        sim = c["simulated_change_min"]
        out.append("")
        out.append(f"Drones at gamma = {c['gamma']:g}: societal latency change predicted "
                   f"{c['predicted_change_min']:+.4f} min, simulated {_iv(sim) if sim['mean'] is not None else 'n/a'}"
                   f" (per seed {', '.join(f'{d:+.4f}' for d in c['simulated_change_per_seed_min'])}); "
                   f"lower in every seed: {c['holds_in_every_seed']}.")
    for o in doc.get("gamma_orderings", []):
        out.append("")
        out.append(f"{'Drones' if o['drones'] else 'No drones'}, gamma {', '.join(f'{g:g}' for g in o['gammas'])}: "
                   f"parcel latency falls with gamma: predicted {o['parcel_falls_with_gamma']['predicted']}, "
                   f"simulated {o['parcel_falls_with_gamma']['simulated']} "
                   f"({', '.join(_p(v, False, 2) for v in o['simulated_mean']['parcel_min'])}); societal rises: "
                   f"predicted {o['societal_rises_with_gamma']['predicted']}, simulated "
                   f"{o['societal_rises_with_gamma']['simulated']} "
                   f"({', '.join(_p(v, False, 3) for v in o['simulated_mean']['societal_min'])}).")
    out.append("")
    return out


def main(argv: list[str]) -> int:
    root = Path(argv[1]) if len(argv) > 1 else Path(__file__).resolve().parent
    lines: list[str] = []
    for name in argv[2:] or STAGES:
        f = root / name / "validation.json"
        if not f.is_file():
            continue
        log = root / f"{name}.log"
        lines += stage_tables(name, json.loads(f.read_text()), log.read_text() if log.is_file() else "")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
