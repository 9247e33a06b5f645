"""Latency models: the JSON document, its validation, and per-edge weights."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from bimodal.errors import InputError, LatencyModelError
from bimodal.latency import SCHEMA, ClassLatency, FitDomain, LatencyModel, default_latency_model

from conftest import test_model, unit_model

DATA = Path(__file__).resolve().parent / "data" / "latency"


def _doc(**classes):
    return {"schema": SCHEMA, "classes": classes or {"road": {"length_km": 1.0, "w": [1.0, 0.1, 0.01]}}}


def _raises(match: str, fn, *args, **kwargs):
    with pytest.raises(LatencyModelError, match=match) as info:
        fn(*args, **kwargs)
    assert isinstance(info.value, InputError)  # exit code 2: bad input
    return str(info.value)


# ------------------------------------------------------------------------------ round trip
def test_file_round_trip_keeps_the_document(tmp_path):
    m = LatencyModel.load(DATA / "good_model.json")
    assert m.source_path == str(DATA / "good_model.json")
    assert m.class_names() == ("two-lane", "three-lane")
    two = m.classes["two-lane"]
    assert two.length_km == 0.5 and two.w == (0.011, 4.4e-05, 9.4e-07)
    assert two.domain == FitDomain(3000.0, 140.0, 2.0, 0.0114)
    assert two.fit["r2"] == 0.98
    assert m.classes["three-lane"].domain is None
    assert m.provenance == {"source": "test", "note": "typed in for tests/test_latency.py"}
    assert not m.is_calibrated
    # to_dict gives back the document read, and the written copy reads back equal
    assert m.to_dict() == json.loads((DATA / "good_model.json").read_text())
    out = tmp_path / "copy.json"
    out.write_text(json.dumps(m.to_dict()))
    m2 = LatencyModel.load(out)
    assert m2.classes == m.classes and m2.provenance == m.provenance


def test_built_model_round_trip():
    m = test_model()
    doc = m.to_dict()
    assert doc["schema"] == SCHEMA and set(doc["units"]) == {"length_km", "w0", "w1", "w2"}
    assert doc["classes"]["two-lane"] == {"length_km": 0.5, "w": [0.011, 4.4e-5, 9.4e-7]}
    back = LatencyModel.from_dict(json.loads(json.dumps(doc)))
    assert back.classes == m.classes
    assert back.provenance == {"source": "test"}


def test_fit_is_kept_in_a_rebuilt_document():
    c = ClassLatency("road", 1.0, (1.0, 0.1, 0.01), fit={"r2": 0.5})
    doc = LatencyModel(classes={"road": c}).to_dict()
    assert doc["classes"]["road"]["fit"] == {"r2": 0.5}
    assert LatencyModel.from_dict(doc).classes["road"].fit == {"r2": 0.5}


def test_calibrated_only_from_a_sumo_calibration():
    assert not unit_model().is_calibrated
    assert LatencyModel.from_weights({"r": (1, 1, 1)}, {"r": 1.0}, {"source": "sumo-calibration"}).is_calibrated
    assert LatencyModel.from_weights({"r": (1, 1, 1)}, {"r": 1.0}).provenance == {"source": "user"}


# ------------------------------------------------------------------------------ schema errors
def test_unreadable_and_not_json(tmp_path):
    msg = _raises("cannot read latency model", LatencyModel.load, tmp_path / "missing.json")
    assert str(tmp_path / "missing.json") in msg
    msg = _raises("line 3: not valid JSON", LatencyModel.load, DATA / "not_json.json")
    assert "not_json.json" in msg


@pytest.mark.parametrize("data, match", [
    ([1, 2, 3], "expected a JSON object"),
    ({"classes": {}}, "field 'schema' must be 'bimodal.latency-model/2' \\(or 'bimodal.latency-model/1'\\), got None"),
    ({"schema": SCHEMA}, "field 'classes' must be a non-empty object"),
    ({"schema": SCHEMA, "classes": {}}, "field 'classes' must be a non-empty object"),
    ({"schema": SCHEMA, "classes": [1]}, "field 'classes' must be a non-empty object"),
    (_doc(road=[1.0, 0.1, 0.01]), r"classes.road must be an object"),
    (_doc(road={"w": [1.0, 0.1, 0.01]}), r"classes.road: missing field 'length_km'"),
    (_doc(road={"length_km": 1.0}), r"classes.road: missing field 'w'"),
    (_doc(road={"length_km": "one", "w": [1.0, 0.1, 0.01]}), r"classes.road: 'length_km' must be a number.*'one'"),
    (_doc(road={"length_km": 1.0, "w": 5}), r"classes.road: .*'w' a list of numbers.*w=5"),
    (_doc(road={"length_km": 1.0, "w": [1.0, "x", 0.0]}), r"classes.road: .*'w' a list of numbers"),
    (_doc(road={"length_km": 1.0, "w": [True, 0.1, 0.1]}), r"classes.road: .*'w' a list of numbers"),
    (_doc(road={"length_km": 1.0, "w": [1.0, 0.1]}), r"classes.road.w must have 3 numbers \[w0, w1, w2\], got 2"),
    (_doc(road={"length_km": 1.0, "w": [1.0, 0.1, 0.1], "fit": {"domain": 5}}),
     r"classes.road.fit.domain must be an object, got 5"),
    (_doc(road={"length_km": 1.0, "w": [1.0, 0.1, 0.1], "fit": {"domain": {"max_total_flow_veh_h": 1}}}),
     r"classes.road.fit.domain needs numbers max_total_flow_veh_h and max_truck_flow_veh_h"),
    (_doc(road={"length_km": 1.0, "w": [1.0, 0.1, 0.1],
                "fit": {"domain": {"max_total_flow_veh_h": 1, "max_truck_flow_veh_h": "lots"}}}),
     r"classes.road.fit.domain needs numbers"),
    ({**_doc(), "provenance": "me"}, "field 'provenance' must be an object"),
])
def test_schema_errors(data, match):
    msg = _raises(match, LatencyModel.from_dict, data, source_path="model.json")
    assert msg.startswith("model.json: ")


def test_schema_errors_in_files_name_the_file():
    msg = _raises("field 'schema' must be 'bimodal.latency-model/2' \\(or 'bimodal.latency-model/1'\\), got "
                  "'bimodal.latency-model/9'",
                  LatencyModel.load, DATA / "wrong_schema.json")
    assert msg.startswith(str(DATA / "wrong_schema.json"))
    # a string is not three weights (it used to read "123" as [1, 2, 3])
    _raises(r"'w' a list of numbers, got length_km=1.0, w='123'", LatencyModel.load, DATA / "string_weights.json")
    # a fit that is not an object is refused, not a TypeError
    _raises(r"classes.road.fit must be an object, got \[1, 2\]", LatencyModel.load, DATA / "fit_not_object.json")


def test_unnamed_source():
    assert _raises("expected a JSON object", LatencyModel.from_dict, []).startswith("latency model: ")


# ------------------------------------------------------------------------------ convexity
def test_negative_weight_is_refused():
    msg = _raises(r"class 'road': weights must be >= 0 \(latency cannot fall with flow\), got w=\[1.0, -0.1, 0.01\]",
                  LatencyModel.load, DATA / "negative_weight.json")
    assert "negative_weight.json" in msg


def test_flat_latency_is_refused():
    _raises(r"class 'road': w1 \+ w2 must be > 0 for a convex problem, got w=\[1.0, 0.0, 0.0\]",
            LatencyModel.load, DATA / "not_convex.json")
    # one of the two flow weights is enough
    unit_model((1.0, 0.0, 0.01))
    unit_model((0.0, 0.1, 0.0))


@pytest.mark.parametrize("w", [(1.0, math.nan, 0.1), (math.inf, 0.1, 0.1), (1.0, 0.1)])
def test_non_finite_or_short_weights_are_refused(w):
    with pytest.raises(LatencyModelError, match=r"class 'road': w must be 3 finite numbers"):
        LatencyModel(classes={"road": ClassLatency("road", 1.0, w)})


def test_nan_weight_in_a_document_is_refused():
    data = json.loads('{"schema": "%s", "classes": {"road": {"length_km": 1.0, "w": [NaN, 0.1, 0.1]}}}' % SCHEMA)
    _raises("w must be 3 finite numbers", LatencyModel.from_dict, data)


@pytest.mark.parametrize("length", [0.0, -1.0, math.nan, math.inf])
def test_length_must_be_positive_and_finite(length):
    _raises(r"class 'road': length_km must be > 0", LatencyModel.from_weights, {"road": (1, 1, 1)}, {"road": length})


def test_no_classes():
    with pytest.raises(LatencyModelError, match="latency model: no road classes"):
        LatencyModel(classes={})


# ------------------------------------------------------------------------------ edge weights
def test_edge_weights_scale_with_length():
    m = test_model()  # two-lane w on 0.5 km, three-lane w on 2 km
    classes = ("three-lane", "two-lane")  # the network's order, not the model's
    edge_class = np.array([1, 0, 1, 0])
    length = np.array([0.5, 2.0, 1.25, 0.1])
    w = m.edge_weights(classes, edge_class, length)
    two = np.array(m.classes["two-lane"].w)
    three = np.array(m.classes["three-lane"].w)
    np.testing.assert_allclose(w, [two, three, 2.5 * two, 0.05 * three], rtol=1e-15)
    assert w.shape == (4, 3)
    np.testing.assert_allclose(m.classes["two-lane"].w_per_km, two / 0.5)


def test_edge_weights_need_every_class():
    with pytest.raises(LatencyModelError, match=r"no weights for road class\(es\) \['dirt'\]; the model has "
                                                r"\['three-lane', 'two-lane'\]"):
        test_model().edge_weights(("two-lane", "dirt"), np.array([0, 1]), np.array([1.0, 1.0]))


def test_edge_weights_of_no_edges():
    w = unit_model().edge_weights(("road",), np.zeros(0, dtype=np.int64), np.zeros(0))
    assert w.shape == (0, 3)


# ------------------------------------------------------------------------------ the shipped model
def test_default_model_loads():
    m = default_latency_model()
    assert m.is_calibrated
    assert m.source_path is not None and m.source_path.endswith("latency-model.json")
    assert set(m.class_names()) == {"two-lane", "three-lane"}
    for c in m.classes.values():
        w = np.asarray(c.w)
        assert np.all(w >= 0) and w[1] + w[2] > 0 and c.length_km > 0
        assert c.domain is not None and c.domain.max_total_flow_veh_h > c.domain.max_truck_flow_veh_h > 0
        # a free-flow latency of seconds to a minute per simulated road: hours are hours
        assert 1.0 < w[0] * 3600.0 < 120.0
    assert m.to_dict()["schema"] == SCHEMA


def test_missing_default_model_says_how_to_make_it(monkeypatch):
    import bimodal.latency as latency

    monkeypatch.setattr(latency, "DEFAULT_MODEL_RESOURCE", "no-such-model.json")
    with pytest.raises(LatencyModelError, match=r"default latency model .* is missing; run 'bimodal calibrate "
                                                r"--grid default .*or pass latency_model$"):
        default_latency_model()


# ------------------------------------------------------------------------------ strict schema
def _road(**extra):
    return {"length_km": 1.0, "w": [1.0, 0.1, 0.01], **extra}


@pytest.mark.parametrize("data, match", [
    ({**_doc(), "clases": {}}, r"unknown field 'clases' \(did you mean 'classes'\? expected schema, units, planner_latency, planner_fit_domain, classes"),
    ({**_doc(), "comment": "x"}, r"unknown field 'comment' \(expected schema, units, planner_latency, planner_fit_domain, classes, provenance\)"),
    (_doc(road={"lenght_km": 1.0, "w": [1.0, 0.1, 0.01]}),
     r"unknown field 'classes.road.lenght_km' \(did you mean 'length_km'\?"),
    (_doc(road=_road(fit={"domain": {"max_total_flow_veh_h": 1, "max_truck_flow_veh_h": 1, "max_trucks": 3}})),
     r"unknown field 'classes.road.fit.domain.max_trucks'"),
    ({**_doc(), "units": {"w0": "s"}}, r"field 'units.w0' is 's', expected 'h'"),
    ({**_doc(), "units": {"w3": "h"}}, r"unknown field 'units.w3'"),
    ({**_doc(), "units": [1]}, r"field 'units' must be an object"),
    (_doc(road=_road(w_s={"w0_s": 3600.0, "w1_s_per_veh_h": 360.0, "w2_s_per_veh_h": 99.0})),
     r"field 'classes.road.w_s.w2_s_per_veh_h' is 99.0 s but w gives 36.0 s"),
    (_doc(road=_road(w_s=[1, 2, 3])), r"field 'classes.road.w_s' must be an object"),
    (_doc(road=_road(piecewise={"planes": [[1, 2]]})), r"field 'classes.road.piecewise.planes' must be a non-empty list"),
    (_doc(road=_road(piecewise=[1])), r"field 'classes.road.piecewise' must be an object"),
    (_doc(road=_road(fit={"r2": "good"})), r"field 'classes.road.fit.r2' is 'good', expected a finite number"),
    (_doc(road=_road(fit={"rmse_h": -1})), r"field 'classes.road.fit.rmse_h' is -1, expected a finite number >= 0"),
    (_doc(road=_road(fit={"n_points": 2.5})), r"field 'classes.road.fit.n_points' is 2.5, expected an integer"),
    (_doc(road=_road(fit={"domain": {"max_total_flow_veh_h": -1, "max_truck_flow_veh_h": 1}})),
     r"field 'classes.road.fit.domain.max_total_flow_veh_h' is -1, expected a finite number > 0"),
    (_doc(road=_road(fit={"domain": {"max_total_flow_veh_h": 1, "max_truck_flow_veh_h": 1,
                                     "latency_multiple": math.nan}})),
     r"field 'classes.road.fit.domain.latency_multiple' is nan"),
    (_doc(road=_road(fit={"domain": {"max_total_flow_veh_h": True, "max_truck_flow_veh_h": 1}})),
     r"classes.road.fit.domain needs numbers max_total_flow_veh_h and max_truck_flow_veh_h, got True"),
    ({"schema": SCHEMA, "classes": {"": _road()}}, r"class name '' must be a non-empty string"),
    (_doc(road=_road(fit=[1, 2])), r"classes.road.fit must be an object, got \[1, 2\]"),
])
def test_strict_schema(data, match):
    msg = _raises(match, LatencyModel.from_dict, data, source_path="model.json")
    assert msg.startswith("model.json: ") and "\n" not in msg


def test_w_s_that_agrees_with_w_is_accepted():
    m = LatencyModel.from_dict(_doc(road=_road(w_s={"w0_s": 3600.0, "w1_s_per_veh_h": 360.0,
                                                    "w2_s_per_veh_h": 36.0})))
    assert m.classes["road"].w == (1.0, 0.1, 0.01)


def test_binary_file_is_refused(tmp_path):
    p = tmp_path / "model.json"
    p.write_bytes(b"\xff\xfe\x00{")
    _raises(r"model.json: not UTF-8 text \(byte 0", LatencyModel.load, p)


# ------------------------------------------------------------------------------ frozen
def test_a_loaded_model_is_frozen_deeply():
    m = LatencyModel.load(DATA / "good_model.json")
    bad = ClassLatency.__new__(ClassLatency)  # a class that skipped its checks
    with pytest.raises(TypeError):
        m.classes["road"] = bad  # type: ignore[index]
    with pytest.raises(TypeError):
        del m.classes["two-lane"]  # type: ignore[attr-defined]
    with pytest.raises(TypeError):
        m.provenance["source"] = "sumo-calibration"  # type: ignore[index]
    with pytest.raises(TypeError):
        m.classes["two-lane"].fit["domain"]["max_total_flow_veh_h"] = 1e9  # type: ignore[index]
    with pytest.raises(TypeError):
        m.raw["classes"]["two-lane"]["w"][0] = -1.0  # a tuple
    assert not m.is_calibrated and m.classes["two-lane"].w == (0.011, 4.4e-05, 9.4e-07)
    # to_dict is a plain copy: changing it changes nothing in the model
    doc = m.to_dict()
    doc["classes"]["two-lane"]["w"][1] = -5.0
    doc["provenance"]["source"] = "sumo-calibration"
    assert m.to_dict()["classes"]["two-lane"]["w"][1] == 4.4e-05 and not m.is_calibrated
    json.dumps(m.provenance)  # still JSON
    assert isinstance(m.provenance, dict) and dict(m.provenance) == m.provenance


def test_a_class_with_negative_weights_cannot_be_made_or_slipped_in():
    with pytest.raises(LatencyModelError, match=r"class 'road': weights must be >= 0"):
        ClassLatency("road", 1.0, (1.0, -0.1, 0.1))
    bad = ClassLatency.__new__(ClassLatency)
    for k, v in (("name", "road"), ("length_km", 1.0), ("w", (1.0, -0.1, 0.1)), ("domain", None), ("fit", {})):
        object.__setattr__(bad, k, v)
    with pytest.raises(LatencyModelError, match=r"^latency model: class 'road': weights must be >= 0"):
        LatencyModel(classes={"road": bad})
    with pytest.raises(LatencyModelError, match=r"class 'road' holds the weights of class 'other'"):
        LatencyModel(classes={"road": ClassLatency("other", 1.0, (1.0, 0.1, 0.1))})
    with pytest.raises(LatencyModelError, match=r"class 'road' is tuple, expected a ClassLatency"):
        LatencyModel(classes={"road": (1.0, 0.1, 0.1)})
    with pytest.raises(LatencyModelError, match=r"w must be 3 finite numbers, got '123'"):
        LatencyModel.from_weights({"road": "123"}, {"road": 1.0})
    with pytest.raises(LatencyModelError, match=r"no length_km for class\(es\) \['road'\]"):
        LatencyModel.from_weights({"road": (1, 1, 1)}, {})
    with pytest.raises(LatencyModelError, match=r"fit domain: max_truck_flow_veh_h is -1"):
        FitDomain(1.0, -1)


def test_a_model_survives_pickle_and_deepcopy_frozen():
    import copy
    import pickle

    m = LatencyModel.load(DATA / "good_model.json")
    for m2 in (pickle.loads(pickle.dumps(m)), copy.deepcopy(m)):
        assert m2.classes == m.classes and m2.to_dict() == m.to_dict()
        with pytest.raises(TypeError):
            m2.provenance["x"] = 1  # type: ignore[index]


# ------------------------------------------------------------------------------ latency kinds (SPEC 9)
def test_per_type_planes_select_and_round_trip():
    from bimodal.latency import LatencyKind

    doc = _doc(road={"length_km": 1.0, "w": [1.0, 0.1, 0.01], "w_truck": [2.0, 0.2, 0.02],
                     "w_car": [0.9, 0.1, 0.01]})
    m = LatencyModel.from_dict(doc)
    assert m.latency is LatencyKind.PER_TYPE
    assert m.kinds() == (LatencyKind.PAPER, LatencyKind.PER_TYPE, LatencyKind.PER_TYPE_EDGE_STOP,
                         LatencyKind.PER_TYPE_EDGE_STOP_FLOW)
    lat = m.edge_latency(("road",), np.zeros(2, dtype=np.int64), np.array([1.0, 2.0]))
    np.testing.assert_allclose(lat.truck_plane, [[2.0, 0.2, 0.02], [4.0, 0.4, 0.04]])
    np.testing.assert_allclose(lat.car_plane, [[0.9, 0.1, 0.01], [1.8, 0.2, 0.02]])
    paper = m.with_latency("paper")
    assert paper.latency is LatencyKind.PAPER and paper != m
    # the selection is written with the document, and read back
    back = LatencyModel.from_dict(json.loads(json.dumps(paper.to_dict())))
    assert back.latency is LatencyKind.PAPER and back.classes == m.classes
    assert m.with_latency("per-type").to_dict() == doc  # the default: the document unchanged
    _raises(r"latency is 'max-of-planes', whose planes class\(es\) \['road'\] do not carry \(the model carries "
            r"paper, per-type, per-type-edge-stop, per-type-edge-stop-flow\)", m.with_latency, "max-of-planes")
    _raises(r"latency: expected one of paper, per-type, max-of-planes, per-type-edge-stop, max-of-planes-edge-stop, "
            r"per-type-edge-stop-flow, got 'typed'",
            m.with_latency, "typed")


def test_edge_stop_charges_the_trucks_stop_once_per_edge():
    from bimodal.latency import LatencyKind

    # d = w0T - w0C = 1.1 h: on the 1 km calibration length per-type's plane, on 2 km
    # (w0T - d) * 2 + d = 0.9 * 2 + 1.1, on 0.5 km 0.9 * 0.5 + 1.1; w1, w2 and the cars scale
    doc = _doc(road={"length_km": 1.0, "w": [1.0, 0.1, 0.01], "w_truck": [2.0, 0.2, 0.02],
                     "w_car": [0.9, 0.1, 0.01]})
    m = LatencyModel.from_dict(doc).with_latency("per-type-edge-stop")
    assert m.latency is LatencyKind.PER_TYPE_EDGE_STOP
    assert m.classes["road"].stop_h(LatencyKind.PER_TYPE_EDGE_STOP) == pytest.approx(1.1)
    lat = m.edge_latency(("road",), np.zeros(3, dtype=np.int64), np.array([1.0, 2.0, 0.5]))
    assert lat.kind is LatencyKind.PER_TYPE_EDGE_STOP and lat.is_affine
    np.testing.assert_allclose(lat.truck_plane, [[2.0, 0.2, 0.02], [2.9, 0.4, 0.04], [1.55, 0.1, 0.01]])
    np.testing.assert_allclose(lat.car_plane, [[0.9, 0.1, 0.01], [1.8, 0.2, 0.02], [0.45, 0.05, 0.005]])
    back = LatencyModel.from_dict(json.loads(json.dumps(m.to_dict())))
    assert back.latency is LatencyKind.PER_TYPE_EDGE_STOP


def test_edge_stop_flow_charges_the_stopping_trucks_delay_once_per_edge_too():
    from bimodal.latency import LatencyKind

    # as above, and w1 (0.2 trucks, 0.1 cars, per veh/h of trucks) not scaled: on 2 km
    # [0.9 * 2 + 1.1, 0.2, 0.02 * 2], on 0.5 km [0.9 * 0.5 + 1.1, 0.2, 0.01]; cars [0.9 L, 0.1, 0.01 L]
    doc = _doc(road={"length_km": 1.0, "w": [1.0, 0.1, 0.01], "w_truck": [2.0, 0.2, 0.02],
                     "w_car": [0.9, 0.1, 0.01]})
    m = LatencyModel.from_dict(doc).with_latency("per-type-edge-stop-flow")
    kind = m.latency
    assert kind is LatencyKind.PER_TYPE_EDGE_STOP_FLOW and kind.stop_per_edge and kind.truck_flow_per_edge
    assert not kind.is_cone and m.classes["road"].stop_h(kind) == pytest.approx(1.1)
    lat = m.edge_latency(("road",), np.zeros(3, dtype=np.int64), np.array([1.0, 2.0, 0.5]))
    assert lat.kind is kind and lat.is_affine
    np.testing.assert_allclose(lat.truck_plane, [[2.0, 0.2, 0.02], [2.9, 0.2, 0.04], [1.55, 0.2, 0.01]])
    np.testing.assert_allclose(lat.car_plane, [[0.9, 0.1, 0.01], [1.8, 0.1, 0.02], [0.45, 0.1, 0.005]])
    assert LatencyModel.from_dict(json.loads(json.dumps(m.to_dict()))).latency is kind
    # on the calibration length it is per-type's plane
    one = m.with_latency("per-type").edge_latency(("road",), np.zeros(1, dtype=np.int64), np.array([1.0]))
    np.testing.assert_array_equal(lat.truck[:1], one.truck)


def test_edge_stop_without_a_stop_is_per_type():
    from bimodal.latency import LatencyKind

    # a cars' intercept at least the trucks': no stop to move (d = 0), the per-type planes
    doc = _doc(road={"length_km": 0.5, "w": [1.0, 0.1, 0.01], "w_truck": [1.0, 0.2, 0.02],
                     "w_car": [1.5, 0.1, 0.01]})
    m = LatencyModel.from_dict(doc)
    assert m.classes["road"].stop_h(LatencyKind.PER_TYPE_EDGE_STOP) == 0.0
    args = (("road",), np.zeros(2, dtype=np.int64), np.array([0.3, 4.0]))
    a, b = m.with_latency("per-type").edge_latency(*args), m.with_latency("per-type-edge-stop").edge_latency(*args)
    np.testing.assert_array_equal(a.truck, b.truck)
    np.testing.assert_array_equal(a.car, b.car)


@pytest.mark.parametrize("road, match", [
    ({"w_truck": [1.0, 0.1, 0.0]}, "w_truck and w_car come together"),
    ({"w_truck": [1.0, 0.0, 0.0], "w_car": [1.0, 0.1, 0.0]}, r"w1 \+ w2 must be > 0 for a convex problem, got w_truck"),
    ({"w_truck": [1.0, -0.1, 0.2], "w_car": [1.0, 0.1, 0.0]}, r"weights must be >= 0 .*got w_truck"),
    ({"w_truck": "fast", "w_car": [1.0, 0.1, 0.0]}, r"classes.road.w_truck must be 3 numbers"),
    ({"piecewise": {"planes": [[1.0, 0.0, 0.0]]}}, r"w1 \+ w2 must be > 0 for a convex problem, got planes\[0\]"),
    ({"piecewise": {"truck_planes": [[1.0, 0.1, 0.0]]}}, "truck_planes' and .*car_planes' come together"),
])
def test_typed_planes_are_checked(road, match):
    _raises(match, LatencyModel.from_dict, _doc(road={"length_km": 1.0, "w": [1.0, 0.1, 0.01], **road}))


def test_schema_1_is_read_without_the_new_fields():
    from bimodal.latency import LatencyKind

    v1 = {"schema": "bimodal.latency-model/1", "classes": {"road": {"length_km": 1.0, "w": [1.0, 0.1, 0.01]}}}
    assert LatencyModel.from_dict(v1).latency is LatencyKind.PAPER
    _raises(r"field 'classes.road.w_truck' needs schema 'bimodal.latency-model/2'", LatencyModel.from_dict,
            {**v1, "classes": {"road": {"length_km": 1.0, "w": [1.0, 0.1, 0.01], "w_truck": [1, 1, 1],
                                        "w_car": [1, 1, 1]}}})
    _raises(r"field 'planner_latency' needs schema", LatencyModel.from_dict, {**v1, "planner_latency": "paper"})


def test_max_of_planes_edge_latency_is_the_maximum():
    doc = _doc(road={"length_km": 2.0, "w": [1.0, 0.1, 0.01],
                     "piecewise": {"planes": [[1.0, 0.1, 0.0], [0.0, 0.5, 0.1]]}})
    m = LatencyModel.from_dict(doc).with_latency("max-of-planes")
    lat = m.edge_latency(("road",), np.zeros(1, dtype=np.int64), np.array([1.0]))
    assert not lat.is_affine and lat.truck.shape == (1, 2, 3)
    x, f0 = np.array([4.0]), np.array([10.0])
    # per km: max(1 + 0.4, 0 + 2 + 1.4) / 2 = 1.7
    np.testing.assert_allclose(lat.truck_h(x, f0), [max(1 + 0.4, 2 + 1.4) / 2])
    np.testing.assert_allclose(lat.car_h(x, f0), lat.truck_h(x, f0))


def test_truck_and_car_h_are_the_planes_of_each_type_one_plane_without_a_maximum():
    doc = _doc(road={"length_km": 2.0, "w": [1.0, 0.1, 0.01], "w_truck": [2.0, 0.2, 0.02], "w_car": [0.5, 0.1, 0.01]})
    m = LatencyModel.from_dict(doc)
    x, f0 = np.array([4.0, 0.0, 3.0]), np.array([10.0, 5.0, 0.0])
    length = np.array([1.0, 2.0, 0.5])
    for kind in ("paper", "per-type"):
        lat = m.with_latency(kind).edge_latency(("road",), np.zeros(3, dtype=np.int64), length)
        truck, car = lat.truck_and_car_h(x, f0)
        # one plane per edge: w0 + w1 x + w2 (x + f0), scaled by len / L, bit for bit
        for got, w in ((truck, lat.truck[:, 0]), (car, lat.car[:, 0])):
            np.testing.assert_array_equal(got, w[:, 0] + w[:, 1] * x + w[:, 2] * (x + f0))
        np.testing.assert_array_equal(truck, lat.truck_h(x, f0))
        np.testing.assert_array_equal(car, lat.car_h(x, f0))
        assert (truck is car) == (kind == "paper")  # the paper's shared plane is charged once
    np.testing.assert_allclose(lat.truck_h(x, f0), (2.0 + 0.2 * x + 0.02 * (x + f0)) * length / 2.0)
    np.testing.assert_allclose(lat.car_h(x, f0), (0.5 + 0.1 * x + 0.01 * (x + f0)) * length / 2.0)


def test_max_of_planes_edge_stop_moves_the_zero_flow_difference_to_once_per_edge():
    from bimodal.latency import LatencyKind

    # trucks' maximum: planes (2, 0.2, 0.02) and (1, 0.5, 0.05); cars' (0.5, 0.1, 0.01) and (0.4, 0.2, 0.02):
    # d = max w0T - max w0C = 2 - 0.5 = 1.5 h; on 2 km (L = 1) each truck plane's w0 is 2 w0 - 1.5
    doc = _doc(road={"length_km": 1.0, "w": [1.0, 0.1, 0.01], "w_truck": [2.0, 0.2, 0.02], "w_car": [0.5, 0.1, 0.01],
                     "piecewise": {"truck_planes": [[2.0, 0.2, 0.02], [1.0, 0.5, 0.05]],
                                   "car_planes": [[0.5, 0.1, 0.01], [0.4, 0.2, 0.02]]}})
    m = LatencyModel.from_dict(doc).with_latency("max-of-planes-edge-stop")
    assert m.latency is LatencyKind.MAX_OF_PLANES_EDGE_STOP and m.latency.is_cone and m.latency.stop_per_edge
    assert m.classes["road"].stop_h(m.latency) == pytest.approx(1.5)
    lat = m.edge_latency(("road",), np.zeros(2, dtype=np.int64), np.array([1.0, 2.0]))
    assert not lat.is_affine
    np.testing.assert_allclose(lat.truck[0], [[2.0, 0.2, 0.02], [1.0, 0.5, 0.05]])
    np.testing.assert_allclose(lat.truck[1], [[2.5, 0.4, 0.04], [0.5, 1.0, 0.1]])
    plain = m.with_latency("max-of-planes").edge_latency(("road",), np.zeros(2, dtype=np.int64), np.array([1.0, 2.0]))
    np.testing.assert_array_equal(lat.car, plain.car)
    # at zero flow the 2 km edge charges its travel twice and the stop once: 2 * 0.5 + 1.5
    assert lat.truck_h(np.zeros(2), np.zeros(2))[1] == pytest.approx(2.5)
