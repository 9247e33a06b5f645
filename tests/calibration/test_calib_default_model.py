"""The shipped default latency model is this package's own --grid default calibration."""

from __future__ import annotations

from importlib import resources

import numpy as np

from bimodal.calibration.road import ROADS, setup_description, default_setup
from bimodal.latency import default_latency_model


def test_default_model_is_a_default_grid_calibration():
    m = default_latency_model()
    assert m.is_calibrated
    prov = m.provenance
    g = prov["grid"]
    assert g["name"] == "default"
    assert len(g["ratios"]) >= 10 and min(g["ratios"]) == 0.001 and max(g["ratios"]) == 0.1
    assert max(g["flow_step_veh_h"].values()) <= 50
    assert set(m.classes) == set(ROADS)
    for name, c in m.classes.items():
        assert c.length_km == ROADS[name].length_m / 1000
        assert np.all(np.asarray(c.w) >= 0) and c.w[1] + c.w[2] > 0
        assert c.domain is not None and c.domain.latency_multiple == 2.0
        fit = c.fit
        assert fit["n_points"] >= 100 and 0 < fit["r2"] <= 1
        assert 0 < m.raw["classes"][name]["piecewise"]["r2"] <= 1
        # the recorded set-up is the one the code uses now (else the model is stale); the
        # model's provenance is frozen (tuples, read-only mappings): compare its plain copy
        assert m.to_dict()["provenance"]["setup"][name] == setup_description(default_setup(name))
    assert prov["sumo_version"] and prov["sweep_runs"]


def test_default_model_carries_the_planes_per_vehicle_type():
    from bimodal.latency import LatencyKind

    m = default_latency_model()
    # the planner charges trucks and cars their own planes by default, the trucks' stop once per edge;
    # the per-length per-type planes (SPEC 9) and the paper's stay selectable
    assert m.latency is LatencyKind.PER_TYPE_EDGE_STOP and set(m.kinds()) == set(LatencyKind)
    assert m.with_latency("per-type").latency is LatencyKind.PER_TYPE
    assert m.with_latency("paper").latency is LatencyKind.PAPER
    for name, c in m.classes.items():
        fit = c.fit
        # fitted on the same domain: every domain point has cars, those with trucks the trucks' plane
        assert fit["car"]["n_points"] == fit["n_points"] >= fit["truck"]["n_points"] >= 100
        # a stopping truck spends its stop (60 s), braking and acceleration: slower than the mean
        assert c.w_truck[0] > c.w[0] > c.w_car[0]
        pw = m.raw["classes"][name]["piecewise"]
        assert pw["truck_planes"] and pw["car_planes"] and pw["domain"] == m.raw["classes"][name]["fit"]["domain"]


def test_default_model_figures_are_shipped():
    figs = resources.files("bimodal") / "data" / "figures"
    names = {p.name for p in figs.iterdir()}
    for road in ROADS:
        for kind in ("sumo_latency", "sumo_3d", "residuals"):
            assert f"{kind}_{road}.png" in names
