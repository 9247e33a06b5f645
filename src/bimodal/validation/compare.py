"""Which latency model predicts SUMO best: every candidate on the same simulations.

The simulation of a plan is made once (its records, summarised by
:func:`bimodal.validation.report.plan_report`); each candidate model
(:mod:`bimodal.validation.models`) predicts from the plan's flows its edge times per vehicle
type and its societal and parcel latency, and these are set against the simulated ones:

* per plan and model: the predicted societal and parcel latency, their error against the
  simulated mean over the seeds that are not gridlocked (% of it) and whether the
  prediction lies in the simulated 95 % t-interval; per road class and vehicle type (all,
  car, truck) bias, MAPE and R^2 of the edge times (:func:`~bimodal.validation.stats.accuracy`);
* per model over the plans with a simulated value: the mean absolute error of societal and
  of parcel latency, and the **score**, the mean of the two (the two numbers a plan
  reports); the models are ranked by score (then by the edge MAPE of all vehicles). The
  candidate that reproduces the planner's own metrics (to 1e-9) is marked as the planner's;
* per plan, the parcel latency a link model would predict if it knew SUMO's mean truck
  time on every edge: the part of the simulated trips no edge latency model can give.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from .models import CandidateModel, check_models, predict
from .stats import accuracy

__all__ = ["compare_models", "CRITERION"]

VEHICLE_TYPES = ("all", "car", "truck")

CRITERION = ("score = mean of the mean absolute errors (% of the simulated mean over seeds) of societal and of "
             "parcel latency over the plans with a simulated value; ties: the edge MAPE of all vehicles")


def _err_pct(pred: float, iv: Mapping[str, Any]) -> float | None:
    m = iv.get("mean")
    if m is None or not m or not math.isfinite(pred):
        return None
    return float(100.0 * (pred - m) / m)


def _inside(pred: float, iv: Mapping[str, Any]) -> bool | None:
    if iv.get("low") is None:
        return None
    return bool(iv["low"] <= pred <= iv["high"])


def _sim(report: Mapping[str, Any], vt: str) -> np.ndarray:
    return np.array([np.nan if e[f"simulated_{vt}_s"] is None else float(e[f"simulated_{vt}_s"])
                     for e in report["edges"]], dtype=float)


def _mean(values: Sequence[float | None]) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def _plan_entry(plan, report: Mapping[str, Any], model: CandidateModel) -> dict[str, Any]:
    pr = predict(model, plan)
    net = plan.scenario.network
    classes: dict[str, dict[str, Any]] = {}
    sims = {vt: _sim(report, vt) for vt in VEHICLE_TYPES}
    for c, cname in enumerate(net.class_names):
        sel = np.asarray(net.edge_class) == c
        if sel.any():
            classes[cname] = {vt: accuracy(pr.edge_s[vt][sel], sims[vt][sel]) for vt in VEHICLE_TYPES}
    classes["all classes"] = {vt: accuracy(pr.edge_s[vt], sims[vt]) for vt in VEHICLE_TYPES}
    sim = report["simulated"]
    m = plan.metrics
    reproduces = bool(math.isclose(pr.societal_min, m.societal_latency_min, rel_tol=1e-9, abs_tol=1e-12)
                      and math.isclose(pr.parcel_min, m.parcel_latency_min, rel_tol=1e-9, abs_tol=1e-12))
    return {
        "model": model.key,
        "predicted": {"societal_min": pr.societal_min, "parcel_min": pr.parcel_min},
        "error_pct": {"societal": _err_pct(pr.societal_min, sim["societal_min"]),
                      "parcel": _err_pct(pr.parcel_min, sim["parcel_min"])},
        "inside_interval": {"societal": _inside(pr.societal_min, sim["societal_min"]),
                            "parcel": _inside(pr.parcel_min, sim["parcel_min"])},
        "reproduces_plan_metrics": reproduces,
        "edge_accuracy": classes,
        "predicted_edge_s": {vt: pr.edge_s[vt].tolist() for vt in VEHICLE_TYPES},
    }


def _edge_parcel(plan, report: Mapping[str, Any]) -> float | None:
    """Parcel latency ``(m sum_e x_e t_e + LA) / D`` with t_e the simulated mean edge time of
    the trucks: what a link model that knew SUMO's edge times would predict (the rest of the
    simulated trips is spent off the edges: junctions' internal lanes, waiting to enter).
    None when an edge with trucks has no truck measured."""
    sc = plan.scenario
    x = np.asarray(plan.x_veh_h, dtype=float)
    t_s = _sim(report, "truck")
    used = x > 1e-9
    D = float(sc.total_demand_parcels_h)
    if np.isnan(t_s[used]).any() or D <= 0:
        return None
    lr = sc.parcels_per_truck * float(x[used] @ t_s[used]) / 3600.0
    return float((lr + plan.metrics.drone_latency_total_h) / D * 60.0)


def compare_models(plans: Sequence, reports: Sequence[Mapping[str, Any]],
                   models: Sequence[CandidateModel]) -> dict[str, Any]:
    """The comparison of ``models`` on ``plans`` and their reports (JSON-ready; see the module docstring)."""
    models = check_models(models)
    per_plan = []
    for plan, r in zip(plans, reports):
        per_plan.append({"label": r["label"], "status": r["status"],
                         "simulated": {"societal_min": r["simulated"]["societal_min"],
                                       "parcel_min": r["simulated"]["parcel_min"]},
                         "parcel_from_simulated_edge_times_min": _edge_parcel(plan, r),
                         "models": [_plan_entry(plan, r, m) for m in models]})
    summary = []
    for k, m in enumerate(models):
        rows = [p["models"][k] for p in per_plan]
        soc = [abs(x["error_pct"]["societal"]) for x in rows if x["error_pct"]["societal"] is not None]
        par = [abs(x["error_pct"]["parcel"]) for x in rows if x["error_pct"]["parcel"] is not None]
        ms, mp = _mean(soc), _mean(par)
        score = _mean([v for v in (ms, mp) if v is not None]) if (ms is not None or mp is not None) else None
        mape = {vt: _mean([x["edge_accuracy"]["all classes"][vt]["mape_pct"] for x in rows]) for vt in VEHICLE_TYPES}
        summary.append({
            "model": m.key, "title": m.title, "n_planes": m.n_planes,
            "planner_model": bool(rows) and all(x["reproduces_plan_metrics"] for x in rows),
            "n_plans_societal": len(soc), "n_plans_parcel": len(par),
            "mean_abs_error_pct": {"societal": ms, "parcel": mp},
            "max_abs_error_pct": {"societal": max(soc) if soc else None, "parcel": max(par) if par else None},
            "mean_error_pct": {"societal": _mean([x["error_pct"]["societal"] for x in rows]),
                               "parcel": _mean([x["error_pct"]["parcel"] for x in rows])},
            "edge_mape_pct": mape,
            "score_pct": score,
        })
    big = float("inf")
    order = sorted(range(len(summary)), key=lambda k: (
        big if summary[k]["score_pct"] is None else summary[k]["score_pct"],
        big if summary[k]["edge_mape_pct"]["all"] is None else summary[k]["edge_mape_pct"]["all"], k))
    order = [k for k in order if summary[k]["score_pct"] is not None]  # no simulated value: not ranked
    for k in range(len(summary)):
        summary[k]["rank"] = order.index(k) + 1 if k in order else None
    ranking = [summary[k]["model"] for k in order]
    best = summary[order[0]] if order else None
    planner = next((s for s in summary if s["planner_model"]), None)
    verdict = None
    if best is not None:
        nxt = summary[order[1]] if len(order) > 1 else None
        verdict = {"best": best["model"], "best_score_pct": best["score_pct"],
                   "runner_up": None if nxt is None else nxt["model"],
                   "runner_up_score_pct": None if nxt is None else nxt["score_pct"],
                   "planner_model": None if planner is None else planner["model"],
                   "planner_score_pct": None if planner is None else planner["score_pct"]}
    return {"criterion": CRITERION, "models": summary, "ranking": ranking, "verdict": verdict, "plans": per_plan}
