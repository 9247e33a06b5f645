"""Fits and the latency-model document (no SUMO needed)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bimodal.calibration.fit import fit_class, fit_max_of_planes, fit_plane, model_document, write_model
from bimodal.errors import InputError
from bimodal.latency import LatencyModel


def _grid(rng, n=200):
    total = rng.uniform(10, 3000, n)
    ratio = np.exp(rng.uniform(np.log(0.001), np.log(0.1), n))
    return ratio, total, ratio * total


def test_plane_recovers_known_weights():
    rng = np.random.default_rng(1)
    _, total, truck = _grid(rng)
    w = np.array([0.011, 4.4e-5, 9.4e-7])
    y = w[0] + w[1] * truck + w[2] * total + rng.normal(0, 1e-5, total.size)
    f = fit_plane(truck, total, y)
    assert np.allclose(f.w, w, rtol=0.05)
    assert f.r2 > 0.99
    assert f.rmse_h == pytest.approx(1e-5, rel=0.2)
    assert np.allclose(f.residuals_h, y - f.predict(truck, total))


def test_plane_weights_nonnegative_when_data_slopes_down():
    rng = np.random.default_rng(2)
    _, total, truck = _grid(rng)
    y = 0.02 - 1e-6 * total + 3e-5 * truck  # latency falling with total flow
    f = fit_plane(truck, total, y)
    assert np.all(f.w >= 0)
    assert f.w[2] == 0.0


def test_max_of_planes_is_convex_nonnegative_and_beats_plane():
    rng = np.random.default_rng(3)
    _, total, truck = _grid(rng, 300)
    y = np.maximum(0.011 + 1e-6 * total + 4e-5 * truck, -0.02 + 1.2e-5 * total + 4e-5 * truck)
    pw = fit_max_of_planes(truck, total, y, k=3)
    plane = fit_plane(truck, total, y)
    assert np.all(pw.planes >= 0)
    assert pw.r2 >= plane.r2
    assert pw.r2 > 0.98
    # a max of planes is convex along any segment
    a, b = np.array([100.0, 200.0]), np.array([20.0, 2900.0])
    t = np.linspace(0, 1, 11)
    vals = pw.predict(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
    assert np.all(np.diff(vals, 2) >= -1e-12)


def _records(latency_fn, ratios=(0.001, 0.01, 0.1), flows=(10, 500, 1000, 1500, 2000, 2500, 3000)):
    out = []
    for r in ratios:
        for f in flows:
            out.append({"ratio": r, "total_flow_veh_h": float(f), "latency_s": latency_fn(r, f), "seed": 0,
                        "n_scheduled": 10, "teleports": 0, "collisions": 0, "distorted": False, "latency_lower_bound": False})
    return out


def test_fit_class_domain_excludes_congested_distorted_and_lower_bound_points():
    def lat(r, f):
        base = 40 + 0.003 * f + 0.16 * r * f
        return base if r * f < 150 else 1000.0  # congested: far above 2 x free-flow

    recs = _records(lat)
    recs[3]["distorted"] = True
    recs[4]["latency_lower_bound"] = True
    f = fit_class("two-lane", 0.5, recs, latency_multiple=2.0)
    assert not f.in_domain[3] and not f.in_domain[4]
    congested = f.ratio * f.total_flow_veh_h >= 150
    assert not np.any(f.in_domain & congested)
    assert f.domain["max_truck_flow_veh_h"] < 150
    w_s = f.plane.w * 3600
    assert w_s == pytest.approx([40 + 0.0, 0.16, 0.003], rel=0.05, abs=0.5)
    assert f.free_flow_latency_h == pytest.approx((40 + 0.03 + 0.16 * 0.01 * 10) / 3600, rel=0.01)


def test_fit_class_stopped_early_points_are_outside_and_change_nothing():
    def lat(r, f):
        base = 40 + 0.003 * f + 0.16 * r * f
        return base if r * f < 150 else 1000.0

    full = _records(lat)
    stopped = [dict(r) for r in full]
    for r in stopped:
        if r["latency_s"] == 1000.0:  # the runner stopped these at a lower bound above 2 x free-flow
            r.update(latency_s=90.0, latency_lower_bound=True, stopped_early_s=1200.0)
    a = fit_class("two-lane", 0.5, full)
    b = fit_class("two-lane", 0.5, stopped)
    assert np.array_equal(a.in_domain, b.in_domain)
    assert np.array_equal(a.plane.w, b.plane.w) and a.plane.r2 == b.plane.r2
    assert any(s.startswith("stopped early") for s in b.excluded_reason)


def test_fit_class_refuses_a_stop_below_the_domain_limit():
    recs = _records(lambda r, f: 40 + 0.003 * f + 0.16 * r * f)
    recs[-1].update(latency_s=70.0, latency_lower_bound=True, stopped_early_s=600.0)  # < 2 x ~40 s: unknown
    with pytest.raises(InputError, match=r"stopped early .* below the fit domain's limit 2 x free-flow = 8\d\.\d s"):
        fit_class("two-lane", 0.5, recs)
    fit_class("two-lane", 0.5, recs, latency_multiple=1.7)  # 70 s >= 1.7 x ~40 s: proven outside


def test_fit_class_rejects_empty_domain():
    with pytest.raises(InputError, match="fit domain"):
        fit_class("two-lane", 0.5, _records(lambda r, f: 40.0 if f == 10 else 500.0, ratios=(0.001, 0.01)))
    with pytest.raises(InputError, match="latency_multiple"):
        fit_class("two-lane", 0.5, _records(lambda r, f: 40.0), latency_multiple=1.0)


def test_model_document_loads_and_carries_provenance(tmp_path):
    recs = _records(lambda r, f: 40 + 0.003 * f + 0.16 * r * f + (0.5 if f % 1000 else -0.5))
    f = fit_class("two-lane", 0.5, recs)
    doc = model_document({"two-lane": f}, {"sumo_version": "x", "grid": {"name": "test"}})
    path = tmp_path / "m.json"
    write_model(doc, path)
    m = LatencyModel.load(path)
    assert m.is_calibrated
    c = m.classes["two-lane"]
    assert c.length_km == 0.5
    assert np.allclose(c.w, f.plane.w)
    assert c.domain is not None and c.domain.latency_multiple == 2.0
    raw = json.loads(path.read_text())
    cls = raw["classes"]["two-lane"]
    assert len(cls["fit"]["residuals"]["residual_h"]) == cls["fit"]["n_points"]
    assert "r2" in cls["piecewise"] and cls["piecewise"]["planes"]
    assert raw["provenance"]["source"] == "sumo-calibration"
    assert not list(tmp_path.glob("*.tmp"))


# ------------------------------------------------------------------------------ per vehicle type (SPEC 9)
def _typed_records(w_truck_s, w_car_s, ratios=(0.001, 0.003, 0.01, 0.03, 0.1), flows=range(10, 3001, 100)):
    """Noise-free runs whose trucks and cars follow known planes (seconds); the all-vehicle
    mean is their mix by count, as a run's mean over every vehicle is."""
    out = []
    for r in ratios:
        for f in flows:
            t = r * f
            n_trucks, n_cars = int(round(t)), int(round(f - t))
            lt = w_truck_s[0] + w_truck_s[1] * t + w_truck_s[2] * f
            lc = w_car_s[0] + w_car_s[1] * t + w_car_s[2] * f
            n = n_trucks + n_cars
            out.append({"ratio": r, "total_flow_veh_h": float(f), "seed": 0, "n_scheduled": n,
                        "n_trucks": n_trucks, "n_cars": n_cars,
                        "latency_s": (n_trucks * lt + n_cars * lc) / n,
                        "truck_latency_s": lt if n_trucks else None, "car_latency_s": lc if n_cars else None,
                        "teleports": 0, "collisions": 0, "distorted": False, "latency_lower_bound": False})
    return out


def test_per_type_fit_recovers_known_planes_and_writes_them():
    from bimodal.calibration.fit import Shape
    from bimodal.latency import LatencyKind

    w_truck, w_car = (55.0, 0.3, 0.004), (38.0, 0.05, 0.003)
    recs = _typed_records(w_truck, w_car)
    f = fit_class("two-lane", 0.5, recs)
    assert set(f.types) == {"truck", "car"}
    np.testing.assert_allclose(f.types["truck"].plane.w * 3600, w_truck, rtol=1e-6)
    np.testing.assert_allclose(f.types["car"].plane.w * 3600, w_car, rtol=1e-6)
    # runs without trucks carry no trucks' latency: not fitted on
    assert f.types["truck"].in_fit.sum() < f.in_domain.sum() == f.types["car"].in_fit.sum()
    doc = model_document({"two-lane": f}, {"note": "test"})
    assert doc["planner_latency"] == "per-type-edge-stop"
    m = LatencyModel.from_dict(json.loads(json.dumps(doc)))
    c = m.classes["two-lane"]
    np.testing.assert_allclose(np.array(c.w_truck) * 3600, w_truck, rtol=1e-6)
    np.testing.assert_allclose(np.array(c.w_car) * 3600, w_car, rtol=1e-6)
    assert m.latency is LatencyKind.PER_TYPE_EDGE_STOP and set(m.kinds()) == set(LatencyKind)
    # the shape max-of-planes writes the planes per vehicle type and their domain
    doc = model_document({"two-lane": f}, {"note": "test"}, Shape.MAX_OF_PLANES)
    assert doc["planner_latency"] == "max-of-planes-edge-stop"
    pw = doc["classes"]["two-lane"]["piecewise"]
    assert pw["domain"] == f.domain and pw["truck_planes"] and pw["car_planes"]
    m = LatencyModel.from_dict(json.loads(json.dumps(doc)))
    assert m.latency is LatencyKind.MAX_OF_PLANES_EDGE_STOP
    # one true plane: the max of planes predicts it
    tp = np.array(m.classes["two-lane"].truck_planes) * 3600
    flows = np.array([10.0, 1000.0, 3000.0])
    got = (tp[:, 0][None] + tp[:, 1][None] * 0.05 * flows[:, None] + tp[:, 2][None] * flows[:, None]).max(axis=1)
    np.testing.assert_allclose(got, w_truck[0] + w_truck[1] * 0.05 * flows + w_truck[2] * flows, rtol=1e-5)


def test_weighted_plane_follows_the_runs_with_more_vehicles():
    truck = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    total = 10 * truck
    y = 1.0 + 0.5 * truck
    y_bad = y.copy()
    y_bad[0] += 5.0  # a run with one truck, far off
    w = np.array([1.0, 1000, 1000, 1000, 1000, 1000])
    assert np.abs(fit_plane(truck, total, y_bad, weights=w).predict(truck, total) - y)[1:].max() < 0.01
    assert np.abs(fit_plane(truck, total, y_bad).predict(truck, total) - y)[1:].max() > 0.1
    with pytest.raises(InputError, match="weights"):
        fit_plane(truck, total, y, weights=-w)
