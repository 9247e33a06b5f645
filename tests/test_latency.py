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
    ({"classes": {}}, "field 'schema' must be 'bimodal.latency-model/1', got None"),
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
    msg = _raises("field 'schema' must be 'bimodal.latency-model/1', got 'bimodal.latency-model/2'",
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
                                                r"--grid default .*or pass --latency-model FILE"):
        default_latency_model()
