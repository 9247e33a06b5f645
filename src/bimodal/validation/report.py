"""The validation report: predicted vs simulated, intervals over seeds, run health (SPEC section 10).

Per plan, from its seeds' records:

* per edge: the predicted latency (``Plan.latency_h``, the model's plane; the predicted
  truck latency is the same plane) next to the simulated mean edge time of all vehicles,
  of cars and of trucks, averaged over the seeds that are not gridlocked;
* per road class and vehicle type (all, car, truck): bias (predicted - simulated, seconds
  and % of simulated), MAPE and R^2 (1 - SS_res / SS_tot around the simulated mean) over
  the edges with a measurement;
* societal latency simulated = sum_e f0_e t_e(cars) / beta (the nominal traffic is the
  cars; an edge with f0 > 0 but no car measured makes it unknown), parcel latency simulated
  = (m sum_p f_p T_p + LA) / D with T_p the mean trip (scheduled departure to arrival) of
  the path's trucks scheduled in the measured window and LA the plan's drone latency
  (drones are not simulated); each with a 95 % t-interval over the seeds that are not
  gridlocked (a gridlocked seed is listed, never averaged);
* the drones comparison: for a drones and a no-drones plan of the same scenario and gamma,
  whether the simulated societal latency is lower with drones, as predicted (the per-seed
  differences with their t-interval);
* the latency models compared on the same records (:mod:`bimodal.validation.compare`):
  every candidate's predictions, errors and rank.

:func:`write_report` writes ``validation.json``, ``edges.csv``, ``seeds.csv``,
``report.md``, ``scatter.png``, ``models.png`` (every model's societal and parcel latency
against the simulated intervals) and a map of edge errors per plan (``map_<k>.png``) into a
folder replaced as a whole
(:func:`bimodal.fileio.atomic_directory`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..fileio import atomic_directory, atomic_write_csv, atomic_write_text
from ..metrics import MIN_PER_H
from .compare import compare_models
from .demand import geh
from .models import candidate_models
from .run import GridlockRule
from .stats import accuracy, t_interval

__all__ = ["t_interval", "accuracy", "plan_report", "drone_comparisons", "gamma_orderings", "build_document",
           "write_report",
           "VEHICLE_TYPES"]

VEHICLE_TYPES = ("all", "car", "truck")

#: an edge is marked on the error map when at least this many vehicles wait to enter it at the end
MAP_BACKLOG = 10


def _arr(values: Sequence[float | None]) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


def _seed_latencies(plan, rec: Mapping[str, Any], measure_h: float, stop_s: float) -> dict[str, Any]:
    sc = plan.scenario
    net = sc.network
    f0 = np.asarray(net.nominal_flow_veh_h, dtype=float)
    car = _arr(rec["edges"]["car"]["traveltime_s"])
    alltt = _arr(rec["edges"]["all"]["traveltime_s"])
    need = f0 > 0
    societal = None if np.isnan(car[need]).any() else float((f0[need] * car[need]).sum() / sc.beta_veh_h / 60.0)
    societal_all = None if np.isnan(alltt[need]).any() else float((f0[need] * alltt[need]).sum() / sc.beta_veh_h / 60.0)
    pf = plan.path_flows
    used = [p for p in range(pf.paths.n_paths) if pf.flow_veh_h[p] > 1e-9]  # the simulated paths, in order
    truck_tt = _arr(rec["edges"]["truck"]["traveltime_s"])
    trips = []
    n_estimated = 0
    for p, row in zip(used, rec["trucks"]["per_path"]):
        t = row["mean_trip_s"] if row["mean_trip_s"] is not None else row["mean_trip_all_s"]
        if t is None:
            # no truck of this (small) path in the run: its edges' simulated truck times,
            # else all vehicles' time plus the stop
            edges = pf.paths.edges_of(p)
            per = np.where(np.isnan(truck_tt[edges]), alltt[edges] + stop_s, truck_tt[edges])
            t = float(per.sum())
            n_estimated += 1
        trips.append(t)
    trips = np.asarray(trips, dtype=float)
    flows = pf.flow_veh_h[used]
    D = sc.total_demand_parcels_h
    la = plan.metrics.drone_latency_total_h
    if trips.size and np.isnan(trips).any():
        parcel = None
    else:
        lr = sc.parcels_per_truck * float((flows * trips).sum()) / 3600.0
        parcel = float((lr + la) / D * MIN_PER_H) if D > 0 else None
    counts = np.asarray(rec["edges"]["car"]["count"], dtype=float) / measure_h
    g = geh(counts, f0)
    return {"societal_min": societal, "societal_all_vehicles_min": societal_all, "parcel_min": parcel,
            "paths_estimated_from_edges": n_estimated,
            "realised_count_veh_h": counts, "realised_geh": g}


def plan_report(plan, records: Sequence[Mapping[str, Any]], measure_h: float, background=None,
                stop_s: float = 60.0, rule: GridlockRule | None = None) -> dict[str, Any]:
    """One plan's part of the document (see the module docstring); ``rule`` judges gridlock."""
    rule = rule or GridlockRule()
    sc = plan.scenario
    net = sc.network
    pred_s = np.asarray(plan.latency_h, dtype=float) * 3600.0
    seeds = []
    ok_recs = []
    for rec in sorted(records, key=lambda r: r["seed"]):
        lat = _seed_latencies(plan, rec, measure_h, stop_s)
        gl, why = rule.judge(rec["health"])
        h = {**rec["health"], "gridlocked": gl, "gridlock_reasons": why}
        g = lat["realised_geh"]
        seeds.append({
            "seed": rec["seed"], "status": "gridlocked" if h["gridlocked"] else "ok", "health": h,
            "truck_stops": rec["truck_stops"],
            "societal_min": None if h["gridlocked"] else lat["societal_min"],
            "parcel_min": None if h["gridlocked"] else lat["parcel_min"],
            "parcel_lower_bound": bool(h["trucks_unfinished"] > 0),
            "societal_if_averaged_min": lat["societal_min"],
            "societal_all_vehicles_min": lat["societal_all_vehicles_min"],
            "parcel_paths_estimated_from_edges": lat["paths_estimated_from_edges"],
            "realised_geh_max": float(g.max()) if g.size else 0.0,
            "realised_geh_share_below_5": float((g < 5).mean()) if g.size else 1.0,
            "sumo_wall_s": rec["sumo_wall_s"], "sumo_cpu_s": rec.get("sumo_cpu_s"), "api": rec.get("api"),
            "_counts": lat["realised_count_veh_h"], "_geh": g,
        })
        if not gl:
            ok_recs.append(rec)
    sim = {}
    for vt in VEHICLE_TYPES:
        if ok_recs:
            stack = np.vstack([_arr(r["edges"][vt]["traveltime_s"]) for r in ok_recs])
            import warnings

            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                sim[vt] = np.where(np.isnan(stack).all(axis=0), np.nan, np.nanmean(stack, axis=0))
        else:
            sim[vt] = np.full(net.n_edges, np.nan)
    classes = {}
    for c, cname in enumerate(net.class_names):
        sel = net.edge_class == c
        if sel.any():
            classes[cname] = {vt: accuracy(pred_s[sel], sim[vt][sel]) for vt in VEHICLE_TYPES}
    classes["all classes"] = {vt: accuracy(pred_s, sim[vt]) for vt in VEHICLE_TYPES}
    counts = np.mean([s["_counts"] for s in seeds], axis=0) if seeds else np.zeros(net.n_edges)
    # every seed's edge times, gridlocked ones included (the seeds' status says which)
    per_seed = [_arr(r["edges"]["all"]["traveltime_s"]) for r in sorted(records, key=lambda r: r["seed"])]
    ids = net.node_ids
    edges = []
    for e in range(net.n_edges):
        edges.append({
            "edge": f"e{e}", "from": int(ids[net.tail[e]]), "to": int(ids[net.head[e]]),
            "class": net.class_names[int(net.edge_class[e])], "length_km": float(net.length_km[e]),
            "nominal_flow_veh_h": float(net.nominal_flow_veh_h[e]), "truck_flow_veh_h": float(plan.x_veh_h[e]),
            "predicted_s": float(pred_s[e]),
            **{f"simulated_{vt}_s": (None if np.isnan(sim[vt][e]) else float(sim[vt][e])) for vt in VEHICLE_TYPES},
            "simulated_all_s_per_seed": [None if np.isnan(v[e]) else float(v[e]) for v in per_seed],
            "sampled_count_veh_h": None if background is None else float(background.sampled_veh_h[e]),
            "realised_count_veh_h": float(counts[e]),
            "realised_geh": float(geh(np.array([counts[e]]), np.array([net.nominal_flow_veh_h[e]]))[0]),
        })
    for s in seeds:
        s.pop("_counts")
        s.pop("_geh")
    n_grid = sum(1 for s in seeds if s["status"] == "gridlocked")
    return {
        "label": plan_label(plan), "scenario": sc.name, "gamma": plan.gamma, "drones": plan.drones,
        "status": "gridlocked" if seeds and n_grid == len(seeds) else ("partly gridlocked" if n_grid else "ok"),
        "n_seeds": len(seeds), "n_gridlocked": n_grid,
        "predicted": {"societal_min": plan.metrics.societal_latency_min, "parcel_min": plan.metrics.parcel_latency_min},
        "simulated": {"societal_min": t_interval([s["societal_min"] for s in seeds]),
                      "parcel_min": t_interval([s["parcel_min"] for s in seeds])},
        "edge_accuracy": classes,
        "seeds": seeds,
        "edges": edges,
    }


def plan_label(plan) -> str:
    return f"{plan.scenario.name} gamma={plan.gamma:g} {'drones' if plan.drones else 'no drones'}"


def drone_comparisons(plans: Sequence, reports: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """For every drones / no-drones pair of the same scenario and gamma: do drones lower
    societal latency in simulation as predicted?"""
    out = []
    for i, (p, r) in enumerate(zip(plans, reports)):
        if not p.drones:
            continue
        for q, s in zip(plans, reports):
            if q.drones or q.scenario.name != p.scenario.name or q.gamma != p.gamma:
                continue
            pred = r["predicted"]["societal_min"] - s["predicted"]["societal_min"]
            a = {x["seed"]: x["societal_min"] for x in r["seeds"]}
            b = {x["seed"]: x["societal_min"] for x in s["seeds"]}
            diffs = [a[k] - b[k] for k in sorted(set(a) & set(b)) if a[k] is not None and b[k] is not None]
            iv = t_interval(diffs)
            holds = None if not diffs else bool(all(d < 0 for d in diffs) if pred < 0 else all(d >= 0 for d in diffs))
            out.append({"scenario": p.scenario.name, "gamma": p.gamma,
                        "predicted_change_min": pred, "simulated_change_min": iv,
                        "simulated_change_per_seed_min": diffs,
                        "drones_lower_societal_predicted": bool(pred < 0),
                        "drones_lower_societal_simulated": None if not diffs else bool(all(d < 0 for d in diffs)),
                        "holds_in_every_seed": holds})
    return out


def gamma_orderings(plans: Sequence, reports: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """For plans of one scenario and drone switch at several gammas: does parcel latency fall
    and societal latency rise with gamma, predicted and in simulation (seed means; None
    where a plan has no seed that is not gridlocked)?"""
    groups: dict[tuple[str, bool], list[tuple[float, Mapping[str, Any]]]] = {}
    for p, r in zip(plans, reports):
        groups.setdefault((p.scenario.name, bool(p.drones)), []).append((float(p.gamma), r))
    out = []
    for (name, drones), items in sorted(groups.items()):
        items = sorted({g: r for g, r in items}.items())
        if len(items) < 2:
            continue

        def monotone(v: list, rising: bool, tol: float = 0.0):
            if any(x is None for x in v):
                return None
            d = np.diff(np.asarray(v, dtype=float))
            return bool(np.all(d >= -tol) if rising else np.all(d <= tol))

        pred_p = [r["predicted"]["parcel_min"] for _, r in items]
        pred_s = [r["predicted"]["societal_min"] for _, r in items]
        sim_p = [r["simulated"]["parcel_min"]["mean"] for _, r in items]
        sim_s = [r["simulated"]["societal_min"]["mean"] for _, r in items]
        out.append({"scenario": name, "drones": drones, "gammas": [g for g, _ in items],
                    "predicted": {"parcel_min": pred_p, "societal_min": pred_s},
                    "simulated_mean": {"parcel_min": sim_p, "societal_min": sim_s},
                    "parcel_falls_with_gamma": {"predicted": monotone(pred_p, False, 1e-9),
                                                "simulated": monotone(sim_p, False)},
                    "societal_rises_with_gamma": {"predicted": monotone(pred_s, True, 1e-9),
                                                  "simulated": monotone(sim_s, True)}})
    return out


def build_document(plans: Sequence, records: Sequence[Sequence[Mapping[str, Any]]], *, settings: Mapping[str, Any],
                   backgrounds: Sequence = (), nets: Sequence = (), extra: Mapping[str, Any] | None = None,
                   models: Sequence | None = None) -> dict:
    """The whole validation document (JSON-ready).

    ``models`` (:class:`~bimodal.validation.models.CandidateModel`) are compared on the same
    records (:func:`~bimodal.validation.compare.compare_models`); default: every candidate
    the first plan's latency model carries (:func:`~bimodal.validation.models.candidate_models`).
    """
    measure_h = float(settings["measure_s"]) / 3600.0
    bgs = list(backgrounds) or [None] * len(plans)
    stop_s = float(settings.get("stop_duration_s", 60.0))
    g = settings.get("gridlock") or {}
    rule = GridlockRule(**g)
    reports = [plan_report(p, recs, measure_h, bg, stop_s, rule) for p, recs, bg in zip(plans, records, bgs)]
    doc = {
        "schema": "bimodal.validation/1",
        "settings": dict(settings),
        "network": [n.describe() for n in nets][:1][0] if nets else None,
        "background": [b.describe() for b in bgs if b is not None][:1][0] if any(b is not None for b in bgs) else None,
        "plans": reports,
        "drones_comparison": drone_comparisons(plans, reports),
        "gamma_orderings": gamma_orderings(plans, reports),
        "model_comparison": (compare_models(plans, reports, candidate_models(plans[0].latency_model)
                                            if models is None else models) if plans else None),
        **(dict(extra) if extra else {}),
    }
    return json.loads(json.dumps(doc, allow_nan=False, default=_jsonable))


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


# ------------------------------------------------------------------------------ writing
def _fmt(iv: Mapping[str, Any]) -> str:
    if iv["mean"] is None:
        return "n/a (no seed that is not gridlocked)"
    if iv["half_width"] is None:
        return f"{iv['mean']:.3f} (1 seed)"
    return f"{iv['mean']:.3f} +/- {iv['half_width']:.3f} (95% t, {iv['n']} seeds)"


def markdown(doc: Mapping[str, Any]) -> str:
    st = doc["settings"]
    lines = ["# Validation in SUMO", "",
             f"Junction mode **{st['junctions']}** (SUMO `{(doc.get('network') or {}).get('sumo_node_type', '?')}`), "
             f"warm-up {st['warmup_s'] / 60:g} min, measured {st['measure_s'] / 60:g} min, {st['seeds']} seed(s), "
             f"SUMO {st.get('sumo_version', '?')}.", ""]
    for r in doc["plans"]:
        lines += [f"## {r['label']}: {r['status']}", "",
                  "| latency, min | predicted | simulated |", "|---|---|---|",
                  f"| societal | {r['predicted']['societal_min']:.3f} | {_fmt(r['simulated']['societal_min'])} |",
                  f"| parcel | {r['predicted']['parcel_min']:.3f} | {_fmt(r['simulated']['parcel_min'])} |", "",
                  "| class | vehicles | edges | bias s | bias % | MAPE % | R^2 |", "|---|---|---|---|---|---|---|"]
        for c, per in r["edge_accuracy"].items():
            for vt, a in per.items():
                if a["n_edges"]:
                    r2 = "n/a" if a["r2"] is None else f"{a['r2']:.3f}"
                    lines.append(f"| {c} | {vt} | {a['n_edges']} | {a['bias_s']:+.1f} | {a['bias_pct']:+.1f} | "
                                 f"{a['mape_pct']:.1f} | {r2} |")
        lines += ["", "| seed | status | f0 inserted | backlog start -> end | teleports jam/yield/lane | collisions | "
                  "on the road start -> end | trucks unfinished | stops made/expected | GEH<5 | SUMO wall / CPU s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for s in r["seeds"]:
            h = s["health"]
            tp = h["teleports"]
            lines.append(f"| {s['seed']} | {s['status']} | {100 * h['share_inserted']:.1f}% | "
                         f"{h['backlog_at_measure_start']} -> {h['backlog_at_end']} | {tp['jam']}/{tp['yield']}/"
                         f"{tp['wrong_lane']} | {h['collisions']} | {h.get('running_at_measure_start', '?')} -> "
                         f"{h.get('running_at_end', '?')} | {h['trucks_unfinished']} of {h['trucks_measured']} | "
                         f"{s['truck_stops']['made']}/{s['truck_stops']['expected']} | "
                         f"{100 * s['realised_geh_share_below_5']:.0f}% | {s['sumo_wall_s']:.1f} / "
                         f"{'n/a' if s.get('sumo_cpu_s') is None else format(s['sumo_cpu_s'], '.1f')} |")
        lines.append("")
        for s in r["seeds"]:
            for why in s["health"].get("gridlock_reasons", []):
                lines.append(f"Seed {s['seed']} gridlocked: {why}.")
            if s["parcel_lower_bound"] and s["parcel_min"] is not None:
                lines.append(f"Seed {s['seed']}: {s['health']['trucks_unfinished']} trucks of the window had not "
                             "arrived at the end; their trips count with their time so far (parcel latency is a "
                             "lower bound).")
        lines.append("")
    for c in doc["drones_comparison"]:
        sim = c["simulated_change_min"]
        lines.append(f"Drones, {c['scenario']} gamma={c['gamma']:g}: societal latency change predicted "
                     f"{c['predicted_change_min']:+.4f} min, simulated {_fmt(sim) if sim['mean'] is not None else 'n/a'}"
                     f"; holds in every seed: {c['holds_in_every_seed']}.")
    for o in doc.get("gamma_orderings", []):
        pf, sr = o["parcel_falls_with_gamma"], o["societal_rises_with_gamma"]
        lines.append(f"Gamma {', '.join(f'{g:g}' for g in o['gammas'])}, {o['scenario']}, "
                     f"{'drones' if o['drones'] else 'no drones'}: parcel latency falls with gamma: predicted "
                     f"{pf['predicted']}, simulated {pf['simulated']}; societal latency rises: predicted "
                     f"{sr['predicted']}, simulated {sr['simulated']}.")
    lines += _comparison_markdown(doc.get("model_comparison"))
    return "\n".join(lines) + "\n"


def _pct(v: float | None, signed: bool = True) -> str:
    return "n/a" if v is None else (f"{v:+.1f}" if signed else f"{v:.1f}")


def _comparison_markdown(cmp: Mapping[str, Any] | None) -> list[str]:
    """The report's section on the latency models compared on the same simulations."""
    if not cmp or not cmp["models"]:
        return []
    lines = ["", "## Latency models compared on the same simulations", "",
             f"Each model predicts from every plan's flows; {cmp['criterion']}.", "",
             "| rank | model | planes | planner's | societal: mean abs error % (max) | parcel: mean abs error % (max) "
             "| edge MAPE % all / car / truck | score % |", "|---|---|---|---|---|---|---|---|"]
    for m in sorted(cmp["models"], key=lambda m: (m["rank"] is None, m["rank"] or 0)):
        a, mx, mp = m["mean_abs_error_pct"], m["max_abs_error_pct"], m["edge_mape_pct"]
        lines.append(f"| {m['rank'] or '-'} | {m['model']} | {m['n_planes']} | {'yes' if m['planner_model'] else ''} | "
                     f"{_pct(a['societal'], False)} ({_pct(mx['societal'], False)}) | "
                     f"{_pct(a['parcel'], False)} ({_pct(mx['parcel'], False)}) | "
                     f"{_pct(mp['all'], False)} / {_pct(mp['car'], False)} / {_pct(mp['truck'], False)} | "
                     f"{_pct(m['score_pct'], False)} |")
    v = cmp.get("verdict")
    lines.append("")
    if v is None:
        lines.append("No plan has a simulated value (every seed gridlocked): no model is ranked.")
    else:
        s = f"**{v['best']}** predicts SUMO best (score {v['best_score_pct']:.1f} %"
        planner = v["planner_model"]
        if v["runner_up"] is not None and v["runner_up_score_pct"] is not None:
            mine = " (the planner's)" if v["runner_up"] == planner else ""
            s += f"; next {v['runner_up']}{mine}, {v['runner_up_score_pct']:.1f} %"
        if planner is not None and planner not in (v["best"], v["runner_up"]) and v["planner_score_pct"] is not None:
            s += f"; the planner's {planner}, {v['planner_score_pct']:.1f} %"
        elif planner == v["best"]:
            s += "; it is the planner's"
        lines.append(s + ").")
    lines += ["", "| plan | model | societal, min (error %) | parcel, min (error %) | in the 95% interval: "
              "societal / parcel | truck edge MAPE % |", "|---|---|---|---|---|---|"]
    for p in cmp["plans"]:
        sim = p["simulated"]
        lines.append(f"| {p['label']} | simulated | {_fmt(sim['societal_min'])} | {_fmt(sim['parcel_min'])} | | |")
        for e in p["models"]:
            pr, er, ins = e["predicted"], e["error_pct"], e["inside_interval"]
            lines.append(f"| | {e['model']} | {pr['societal_min']:.3f} ({_pct(er['societal'])}) | "
                         f"{pr['parcel_min']:.3f} ({_pct(er['parcel'])}) | {ins['societal']} / {ins['parcel']} | "
                         f"{_pct(e['edge_accuracy']['all classes']['truck']['mape_pct'], False)} |")
    lines.append("")
    for p in cmp["plans"]:
        v = p.get("parcel_from_simulated_edge_times_min")
        if v is not None and p["simulated"]["parcel_min"]["mean"] is not None:
            lines.append(f"{p['label']}: with the simulated mean truck time of every edge a link model would predict "
                         f"parcel latency {v:.3f} min (simulated trips: {p['simulated']['parcel_min']['mean']:.3f}); "
                         "the rest is spent off the edges (junctions, waiting to enter).")
    return lines


def models_figure(doc: Mapping[str, Any]):
    """Societal and parcel latency per plan: simulated (mean, 95 % interval over seeds) and every
    model's prediction."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cmp = doc.get("model_comparison") or {"plans": [], "models": []}
    plans = cmp["plans"]
    keys = [m["model"] for m in cmp["models"]]
    fig = Figure(figsize=(max(6.0, 1.3 * len(plans) + 3), 7.0), dpi=100)
    FigureCanvasAgg(fig)
    markers = ["o", "s", "^", "D", "v", "P"]
    for i, (what, title) in enumerate((("societal_min", "societal latency, min"), ("parcel_min", "parcel latency, min"))):
        ax = fig.add_subplot(2, 1, i + 1)
        xs = np.arange(len(plans), dtype=float)
        for j, p in enumerate(plans):
            iv = p["simulated"][what]
            if iv["mean"] is not None:
                hw = iv["half_width"] or 0.0
                ax.errorbar([xs[j]], [iv["mean"]], yerr=[[hw], [hw]], fmt="_", color="k", ms=14, capsize=4,
                            label="simulated, 95% interval" if j == 0 else None)
        width = 0.5 / max(len(keys), 1)
        for k, key in enumerate(keys):
            off = (k - (len(keys) - 1) / 2) * width
            ys = [p["models"][k]["predicted"][what] for p in plans]
            ax.scatter(xs + off, ys, marker=markers[k % len(markers)], s=30, label=key, zorder=3)
        ax.set_xticks(xs)
        ax.set_xlim(-0.6, len(plans) - 0.4)
        ax.set_xticklabels([p["label"].replace(" gamma", "\ngamma") for p in plans], fontsize=7)
        ax.set_ylabel(title)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    if handles:  # one legend below both panels, clear of the points
        fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=7)
    fig.suptitle("Latency models against SUMO, same simulations", fontsize=10)
    fig.tight_layout(rect=(0, 0.03 + 0.025 * math.ceil(len(handles) / 3), 1, 0.97))
    return fig


def scatter_figure(doc: Mapping[str, Any]):
    """Predicted vs simulated edge time per plan (one panel each), markers per class, colours per vehicle type."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    plans = doc["plans"]
    n = max(1, len(plans))
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(5.5 * cols, 5.0 * rows), dpi=100)
    FigureCanvasAgg(fig)
    colours = {"all": "tab:blue", "car": "tab:green", "truck": "tab:red"}
    markers = ["o", "s", "^", "D"]
    for i, r in enumerate(plans):
        ax = fig.add_subplot(rows, cols, i + 1)
        classes = sorted({e["class"] for e in r["edges"]})
        hi = 1.0
        for vt in VEHICLE_TYPES:
            for k, c in enumerate(classes):
                pts = [(e["predicted_s"], e[f"simulated_{vt}_s"]) for e in r["edges"]
                       if e["class"] == c and e[f"simulated_{vt}_s"] is not None]
                if pts:
                    x, y = np.array(pts).T
                    hi = max(hi, float(x.max()), float(y.max()))
                    ax.scatter(x, y, s=18, c=colours[vt], marker=markers[k % 4], alpha=0.7, label=f"{vt}, {c}")
        ax.plot([0, hi * 1.05], [0, hi * 1.05], color="0.5", lw=0.8, ls="--")
        ax.set_xlabel("predicted edge latency, s")
        ax.set_ylabel("simulated mean edge time, s")
        ax.set_title(f"{r['label']} ({r['status']})", fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no edge measured\n(every seed gridlocked)", ha="center", va="center",
                    transform=ax.transAxes)
    return fig


def error_map(plan, r: Mapping[str, Any]):
    """The plan's network, each edge coloured by (predicted - simulated) / simulated edge time
    of all vehicles, %; the edges where vehicles wait to be inserted at the end are marked.

    Seeds that are not gridlocked are averaged; when every seed is gridlocked, seed 0's
    times are drawn and the title says so.
    """
    from ..plotting import plot_network

    pred = np.array([e["predicted_s"] for e in r["edges"]])
    sim = _arr([e["simulated_all_s"] for e in r["edges"]])
    note = ""
    if np.isnan(sim).all() and r["edges"] and r["edges"][0]["simulated_all_s_per_seed"]:
        sim = _arr([e["simulated_all_s_per_seed"][0] for e in r["edges"]])
        note = ", seed 0 (gridlocked)"
    with np.errstate(all="ignore"):
        err = 100.0 * (pred - sim) / sim
    waiting = set()
    for s in r["seeds"]:
        waiting |= {int(e[1:]) for e, n in s["health"]["backlog_at_end_by_edge"].items() if n >= MAP_BACKLOG}
    ax = plot_network(plan.scenario, edge_values=np.where(np.isfinite(err), err, 0.0),
                      edge_label="(predicted - simulated) / simulated edge time, %", cmap="coolwarm",
                      edge_range=(-50.0, 50.0), marked_edges=np.array(sorted(waiting), dtype=np.int64),
                      marked_label=f"{MAP_BACKLOG} or more vehicles waiting to enter at the end (a seed)",
                      title=f"{r['label']}: edge errors ({r['status']}{note})")
    return ax.figure


def write_report(doc: Mapping[str, Any], out: str | Path, plans: Sequence = ()) -> dict[str, Path]:
    """Write the document, its tables, ``report.md`` and the figures into ``out`` (replaced as a whole).

    With ``plans`` (the document's, in order) also ``map_<k>.png``: each plan's edge errors
    on its network (:func:`error_map`)."""
    from ..plotting import save_figure

    out = Path(out)
    edge_rows = [{"plan": r["label"], **e} for r in doc["plans"] for e in r["edges"]]
    seed_rows = []
    for r in doc["plans"]:
        for s in r["seeds"]:
            h = s["health"]
            seed_rows.append({"plan": r["label"], "seed": s["seed"], "status": s["status"],
                              "societal_min": s["societal_min"], "parcel_min": s["parcel_min"],
                              "share_inserted": h["share_inserted"], "backlog_at_measure_start": h["backlog_at_measure_start"],
                              "backlog_at_end": h["backlog_at_end"], "teleports_jam": h["teleports"]["jam"],
                              "teleports_yield": h["teleports"]["yield"],
                              "teleports_wrong_lane": h["teleports"]["wrong_lane"], "collisions": h["collisions"],
                              "trucks_measured": h["trucks_measured"], "trucks_unfinished": h["trucks_unfinished"],
                              "stops_made": s["truck_stops"]["made"], "stops_expected": s["truck_stops"]["expected"],
                              "realised_geh_share_below_5": s["realised_geh_share_below_5"],
                              "sumo_wall_s": s["sumo_wall_s"], "sumo_cpu_s": s.get("sumo_cpu_s")})
    with atomic_directory(out, parameter="out") as stage:
        atomic_write_text(stage / "validation.json", json.dumps(doc, indent=1) + "\n")
        atomic_write_csv(stage / "edges.csv", edge_rows)
        atomic_write_csv(stage / "seeds.csv", seed_rows)
        atomic_write_text(stage / "report.md", markdown(doc))
        save_figure(scatter_figure(doc), stage / "scatter.png")
        save_figure(models_figure(doc), stage / "models.png")
        maps = []
        for k, (plan, r) in enumerate(zip(plans, doc["plans"])):
            save_figure(error_map(plan, r), stage / f"map_{k}.png")
            maps.append((f"map_{k}", f"map_{k}.png"))
    return {k: out / f for k, f in (("json", "validation.json"), ("edges", "edges.csv"), ("seeds", "seeds.csv"),
                                     ("markdown", "report.md"), ("scatter", "scatter.png"),
                                     ("models", "models.png"), *maps)}
