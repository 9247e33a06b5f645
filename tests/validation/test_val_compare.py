"""The latency models compared on the same simulations, without SUMO: synthetic records whose
truth is one of the candidates."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bimodal.errors import InputError
from bimodal.latency import LatencyModel, default_latency_model
from bimodal.planner import plan as make_plan
from bimodal.validation.compare import compare_models
from bimodal.validation.models import CandidateModel, candidate_models, models_to_compare, predict, stop_per_edge
from bimodal.validation.report import build_document, write_report

from val_scenarios import write_scenario

LENGTHS = {"two-lane": 0.5, "three-lane": 0.5}
PLANE = {"two-lane": [0.01, 5e-5, 2e-6], "three-lane": [0.02, 4e-5, 2e-6]}
# the "truth": trucks 40 % slower than the plane, cars 10 % faster
TRUTH = CandidateModel("truth", "the synthetic records' truth", LENGTHS,
                       {"car": {c: 0.9 * np.array(w) for c, w in PLANE.items()},
                        "truck": {c: 1.4 * np.array(w) for c, w in PLANE.items()}})


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cmp")
    sc = write_scenario(folder, "square", [(0, 0, 0), (1, 0.5, 0), (2, 0.5, 0.5), (3, 0, 0.5)],
                        [(0, 1, "two-lane", 0.5, 400.0), (1, 2, "three-lane", 0.5, 900.0),
                         (0, 3, "two-lane", 0.5, 300.0), (3, 2, "two-lane", 0.5, 500.0),
                         (2, 0, "three-lane", 0.7, 200.0)], {1: 900, 2: 2000, 3: 700})
    model = LatencyModel.from_weights(PLANE, LENGTHS, provenance={"source": "test"})
    return make_plan(sc, model, gamma=0.5, drones=False)


def _record(plan, truth: CandidateModel, seed: int, scale: float) -> dict:
    """A seed's record as SUMO would give it if ``truth`` held (times scaled by ``scale``)."""
    pr = predict(truth, plan)
    pf = plan.path_flows
    used = [p for p in range(pf.paths.n_paths) if pf.flow_veh_h[p] > 1e-9]
    trips = [float(pr.edge_s["truck"][pf.paths.edges_of(p)].sum()) * scale for p in used]
    n = plan.scenario.network.n_edges
    x = plan.x_veh_h
    edges = {vt: {"traveltime_s": [float(v) * scale if (vt != "truck" or x[e] > 0) else None
                                   for e, v in enumerate(pr.edge_s[vt])],
                  "count": [int(c) for c in plan.scenario.network.nominal_flow_veh_h], "sampled_s": [1.0] * n}
             for vt in ("all", "car", "truck")}
    health = {"background_scheduled": 100, "background_inserted": 100, "share_inserted": 1.0,
              "backlog_at_measure_start": 0, "backlog_at_end": 0, "backlog_growth": 0, "backlog_at_end_by_edge": {},
              "running_at_measure_start": 10, "running_at_end": 10, "in_system_growth": 0,
              "vehicles_due_in_window": 100, "teleports": {"jam": 0, "yield": 0, "wrong_lane": 0, "total": 0},
              "collisions": 0, "trucks_measured": 5, "trucks_unfinished": 0}
    return {"seed": seed, "health": health, "backlog": [], "edges": edges, "truck_stops": {"made": 5, "expected": 5},
            "trucks": {"per_path": [{"n_measured": 1, "n_finished": 1, "mean_trip_s": t, "mean_trip_all_s": t}
                                    for t in trips], "mean_trip_s": float(np.mean(trips))},
            "end_time_s": 100.0, "sumo_wall_s": 1.0, "sumo_cpu_s": 1.0, "api": "test"}


SETTINGS = {"junctions": "links", "seeds": 2, "warmup_s": 60.0, "measure_s": 3600.0, "drain_max_s": 60.0,
            "stop_duration_s": 60.0}


def _document(plan, models):
    # two seeds 3 % either side of the truth: their mean is the truth
    records = [_record(plan, TRUTH, 0, 0.97), _record(plan, TRUTH, 1, 1.03)]
    return build_document([plan], [records], settings=SETTINGS, models=models)


def test_the_truth_ranks_first(plan):
    plane = candidate_models(plan.latency_model)[0]
    assert plane.key == "plane"
    doc = _document(plan, [plane, TRUTH])
    cmp = doc["model_comparison"]
    assert cmp["ranking"] == ["truth", "plane"]
    by = {m["model"]: m for m in cmp["models"]}
    assert by["truth"]["score_pct"] == pytest.approx(0.0, abs=1e-9)
    assert by["truth"]["mean_abs_error_pct"]["parcel"] == pytest.approx(0.0, abs=1e-9)
    assert by["plane"]["score_pct"] > 5.0
    # the plane under-predicts the trucks (1 / 1.4) and over-predicts the cars (1 / 0.9)
    assert by["plane"]["mean_error_pct"]["parcel"] < -20 and by["plane"]["mean_error_pct"]["societal"] > 5
    assert by["plane"]["planner_model"] and not by["truth"]["planner_model"]
    assert cmp["verdict"]["best"] == "truth" and cmp["verdict"]["planner_model"] == "plane"
    (p,) = cmp["plans"]
    truth = p["models"][1]
    assert truth["inside_interval"] == {"societal": True, "parcel": True}
    # edge times are averaged over the seeds (the truth); the plane's trucks are 1 / 1.4 of it
    assert truth["edge_accuracy"]["all classes"]["truck"]["mape_pct"] == pytest.approx(0.0, abs=1e-9)
    assert p["models"][0]["edge_accuracy"]["all classes"]["truck"]["mape_pct"] == pytest.approx(100 * 0.4 / 1.4)
    # the order of the list does not decide
    assert compare_models([plan], doc["plans"], [TRUTH, plane])["ranking"] == ["truth", "plane"]


def test_plane_reproduces_the_planner(plan):
    pr = predict(candidate_models(plan.latency_model)[0], plan)
    assert pr.societal_min == pytest.approx(plan.metrics.societal_latency_min, rel=1e-12)
    assert pr.parcel_min == pytest.approx(plan.metrics.parcel_latency_min, rel=1e-12)
    assert np.allclose(pr.edge_s["all"], plan.latency_h * 3600.0, rtol=1e-12)


def test_max_of_planes_by_hand(plan):
    planes = {c: [w, [0.0, 1e-4, 0.0]] for c, w in PLANE.items()}
    m = CandidateModel("max", "t", LENGTHS, {"car": planes, "truck": planes})
    net = plan.scenario.network
    x = np.array([0.0, 50.0, 100.0, 0.0, 10.0])
    lat = m.edge_latency_h(net, x)
    f0 = net.nominal_flow_veh_h
    for e in range(net.n_edges):
        c = net.class_names[int(net.edge_class[e])]
        w = PLANE[c]
        hand = max(w[0] + w[1] * x[e] + w[2] * (x[e] + f0[e]), 1e-4 * x[e]) * net.length_km[e] / 0.5
        assert lat["car"][e] == pytest.approx(hand, rel=1e-12) and lat["truck"][e] == pytest.approx(hand, rel=1e-12)


def test_shipped_candidates():
    keys = [m.key for m in candidate_models(default_latency_model())]
    assert keys[0] == "plane" and "max-of-planes" in keys


def test_refusals():
    with pytest.raises(InputError, match="w1 \\+ w2 > 0"):
        CandidateModel("bad", "t", LENGTHS, {"car": {"two-lane": [1.0, 0.0, 0.0]}, "truck": {}})
    with pytest.raises(InputError, match="no planes for truck"):
        CandidateModel("bad", "t", LENGTHS, {"car": {}})
    with pytest.raises(InputError, match="distinct"):
        compare_models([], [], [TRUTH, TRUTH])


def test_json_round_trip(plan, tmp_path):
    doc = _document(plan, [candidate_models(plan.latency_model)[0], TRUTH])
    files = write_report(doc, tmp_path / "out", [plan])
    assert json.loads(files["json"].read_text()) == doc
    text = files["markdown"].read_text()
    assert "## Latency models compared" in text and "**truth** predicts SUMO best (score 0.0 %; next plane (the planner's)" in text
    assert files["models"].stat().st_size > 0


def test_further_models_join_the_list(plan):
    own = [m.key for m in candidate_models(plan.latency_model)]
    assert [m.key for m in models_to_compare(plan.latency_model, [plan.latency_model])] == own  # no duplicates
    shipped = default_latency_model()
    keys = [m.key for m in models_to_compare(plan.latency_model, [shipped])]
    stem = Path(shipped.source_path).stem
    assert keys[:len(own)] == own and f"{stem}: plane" in keys and f"{stem}: max-of-planes" in keys


def test_parcel_from_simulated_edge_times(plan):
    """Records whose trips are the sum of their edges' truck times: the edge-time parcel
    latency equals the simulated one (and the truth's prediction)."""
    doc = _document(plan, [TRUTH])
    (p,) = doc["model_comparison"]["plans"]
    assert p["parcel_from_simulated_edge_times_min"] == pytest.approx(p["simulated"]["parcel_min"]["mean"], rel=1e-12)
    assert p["parcel_from_simulated_edge_times_min"] == pytest.approx(predict(TRUTH, plan).parcel_min, rel=1e-12)


def test_per_type_candidate_reproduces_a_per_type_plan(plan):
    """A model document with trucks' and cars' planes lists the per-type candidate, and on a
    plan made with that latency it reproduces the planner's metrics."""
    doc = {"schema": "bimodal.latency-model/2", "planner_latency": "per-type",
           "classes": {c: {"length_km": LENGTHS[c], "w": w, "w_truck": list(1.4 * np.array(w)),
                           "w_car": list(0.9 * np.array(w))} for c, w in PLANE.items()},
           "provenance": {"source": "test"}}
    model = LatencyModel.from_dict(doc)
    keys = [m.key for m in candidate_models(model)]
    assert keys == ["plane", "per-type", "per-type-edge-stop", "per-type-edge-stop-flow"]
    typed = make_plan(plan.scenario, model, gamma=0.5, drones=False)
    cmp = compare_models([typed], [_document(typed, [TRUTH])["plans"][0]], candidate_models(model))
    by = {m["model"]: m for m in cmp["models"]}
    assert by["per-type"]["planner_model"] and not by["plane"]["planner_model"]
    # the per-type planes are the records' truth: it ranks first
    assert cmp["ranking"][0] == "per-type" and by["per-type"]["score_pct"] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("kind, rel", [("per-type-edge-stop", 1e-9), ("per-type-edge-stop-flow", 1e-9),
                                       ("max-of-planes-edge-stop", 1e-6)])
def test_edge_stop_candidates_reproduce_their_plans(plan, kind, rel):
    """The per-type-edge-stop candidate predicts what the planner charges under that latency,
    and max-of-planes-edge-stop what its cone program charges (to its solver's accuracy)."""
    def pieces(w):
        return [list(w), list(w * [0.5, 3.0, 3.0])]

    classes = {}
    for c, w in PLANE.items():
        truck, car = np.array(w) + [0.02, 1e-5, 0.0], 0.9 * np.array(w)
        classes[c] = {"length_km": LENGTHS[c], "w": w, "w_truck": list(truck), "w_car": list(car)}
        if kind == "max-of-planes-edge-stop":
            classes[c]["piecewise"] = {"truck_planes": pieces(truck), "car_planes": pieces(car)}
    doc = {"schema": "bimodal.latency-model/2", "planner_latency": kind, "classes": classes,
           "provenance": {"source": "test"}}
    model = LatencyModel.from_dict(doc)
    p = make_plan(plan.scenario, model, gamma=0.5, drones=False)
    (cand,) = [m for m in candidate_models(model) if m.key == kind]
    got = predict(cand, p)
    assert got.parcel_min == pytest.approx(p.metrics.parcel_latency_min, rel=rel)
    assert got.societal_min == pytest.approx(p.metrics.societal_latency_min, rel=rel)


def test_no_simulated_value_no_ranking(plan):
    """Every seed gridlocked: no model is ranked and the report says so."""
    records = [_record(plan, TRUTH, 0, 1.0), _record(plan, TRUTH, 1, 1.0)]
    for r in records:
        r["health"]["backlog_growth"] = 90  # > 1 % of the 100 due and > 25
    doc = build_document([plan], [records], settings=SETTINGS, models=[TRUTH])
    cmp = doc["model_comparison"]
    assert cmp["ranking"] == [] and cmp["verdict"] is None and cmp["models"][0]["rank"] is None
    from bimodal.validation.report import markdown

    assert "no model is ranked" in markdown(doc)


def test_stop_per_edge_by_hand(plan):
    """The diagnostic candidate: the trucks' w0T - w0C once per edge, the rest per km."""
    car = {c: np.array(w) for c, w in PLANE.items()}
    truck = {c: np.array(w) + np.array([0.02, 1e-5, 0.0]) for c, w in PLANE.items()}
    pt = CandidateModel("per-type", "t", LENGTHS, {"car": car, "truck": truck})
    m = stop_per_edge(pt)
    net = plan.scenario.network
    x = np.full(net.n_edges, 40.0)
    got = m.edge_latency_h(net, x)
    f0 = net.nominal_flow_veh_h
    for e in range(net.n_edges):
        c = net.class_names[int(net.edge_class[e])]
        w0, w1, w2 = truck[c]
        hand = ((w0 - 0.02) + w1 * x[e] + w2 * (x[e] + f0[e])) * net.length_km[e] / 0.5 + 0.02
        assert got["truck"][e] == pytest.approx(hand, rel=1e-12)
    assert np.allclose(got["car"], pt.edge_latency_h(net, x)["car"], rtol=1e-15)
    with pytest.raises(InputError, match="per_edge_h"):
        CandidateModel("bad", "t", LENGTHS, {"car": car, "truck": truck}, {"truck": {"two-lane": -1.0}})
