"""Plans out as GeoJSON (issue 12, item 6), checked against RFC 7946: a FeatureCollection of
Features, each with a geometry of the right type and shape in WGS 84 lon/lat and the
stated properties; strict JSON (no NaN or infinity)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import shapely.geometry

from bimodal import plan
from bimodal.geojson import GEOJSON_SCHEMA, lonlat_of, plan_feature_collection, write_plan_geojson
from bimodal.scenario import load_scenario, scenario_from_dict

DATA = Path(__file__).resolve().parent / "data"

PROPERTIES = {
    "edge": {"kind", "edge", "from", "to", "class", "length_km", "truck_flow_veh_h", "nominal_flow_veh_h",
             "latency_min", "latency_increase_pct", "outside_fit_domain", "parallel_index"},
    "node": {"kind", "node", "hub", "through", "demand_parcels_h", "truck_parcels_h", "drone_parcels_h",
             "truck_share", "drone_share", "drone_latency_min"},
    "hub": {"kind", "hub", "trucks_h", "drone_parcels_h", "cost_usd_h", "truck_fleet_trucks_h",
            "drone_fleet_parcels_h"},
    "drone-edge": {"kind", "hub", "node", "parcels_h", "distance_km", "latency_min"},
}
GEOMETRY = {"edge": "LineString", "node": "Point", "hub": "Point", "drone-edge": "LineString"}


def check_rfc7946(doc: dict, *, wgs84: bool = True) -> dict[str, list[dict]]:
    """Validate a FeatureCollection; return its features by kind."""
    text = json.dumps(doc, allow_nan=False)  # strict JSON: raises on NaN / infinity
    assert json.loads(text) == doc
    assert doc["type"] == "FeatureCollection" and isinstance(doc["features"], list) and doc["features"]
    by_kind: dict[str, list[dict]] = {}
    for ft in doc["features"]:
        assert ft["type"] == "Feature" and set(ft) == {"type", "geometry", "properties"}
        g, props = ft["geometry"], ft["properties"]
        assert isinstance(g, dict) and isinstance(props, dict)
        kind = props["kind"]
        assert g["type"] == GEOMETRY[kind]
        assert PROPERTIES[kind] <= set(props), PROPERTIES[kind] - set(props)
        pts = [g["coordinates"]] if g["type"] == "Point" else g["coordinates"]
        assert g["type"] == "Point" or len(pts) >= 2  # RFC 7946 3.1.4: two or more positions
        for p in pts:
            assert len(p) == 2 and all(isinstance(c, float) and np.isfinite(c) for c in p)
            if wgs84:
                assert -180 <= p[0] <= 180 and -90 <= p[1] <= 90
        shp = shapely.geometry.shape(g)
        assert shp.is_valid and not shp.is_empty
        by_kind.setdefault(kind, []).append(ft)
    if wgs84:
        lon = [p[0] for f in by_kind["node"] for p in [f["geometry"]["coordinates"]]]
        lat = [p[1] for f in by_kind["node"] for p in [f["geometry"]["coordinates"]]]
        assert doc["bbox"] == [min(lon), min(lat), max(lon), max(lat)]
    assert doc["bimodal"]["schema"] == GEOJSON_SCHEMA
    return by_kind


def test_sioux_falls_plan(networks_dir, model, tmp_path):
    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    p = plan(sc, model, gamma=1.0, drones=True, formulation="link")
    doc = plan_feature_collection(p)
    kinds = check_rfc7946(doc)
    assert len(kinds["edge"]) == 76 and len(kinds["node"]) == 24 and len(kinds["hub"]) == 1
    flown = int((p.drone_parcels_h > 1e-9).sum())
    assert flown > 0 and len(kinds.get("drone-edge", [])) == flown
    # the numbers are the plan's
    x = np.array([f["properties"]["truck_flow_veh_h"] for f in kinds["edge"]])
    np.testing.assert_array_equal(x, p.x_veh_h)
    for f in kinds["node"]:
        pr = f["properties"]
        if pr["demand_parcels_h"]:
            assert pr["truck_share"] + pr["drone_share"] == pytest.approx(1.0)
        else:
            assert pr["truck_share"] is None and pr["hub"]
    assert kinds["hub"][0]["properties"]["hub"] == 10
    # node 10's coordinates are the node file's lon/lat
    lonlat = {f["properties"]["node"]: f["geometry"]["coordinates"] for f in kinds["node"]}
    i = sc.network.index_of(10)
    assert lonlat[10] == sc.network.xy[i].tolist()
    assert doc["bimodal"]["coordinates"] == "lonlat" and doc["bimodal"]["gamma"] == 1.0
    out = write_plan_geojson(p, tmp_path / "p.geojson")
    assert json.loads(out.read_text()) == doc


def test_epsg_network_is_transformed_and_parallel_edges_distinct(model):
    sc = load_scenario(DATA / "gmns" / "scenario.toml")  # UTM 33N metres, a parallel pair 1->2
    p = plan(sc, model, gamma=0.5, drones=True)
    kinds = check_rfc7946(plan_feature_collection(p))
    assert plan_feature_collection(p)["bimodal"]["coordinates"] == "EPSG:32633 -> WGS 84"
    lon, lat = kinds["node"][0]["geometry"]["coordinates"]
    assert 14.9 < lon < 15.1 and 52.3 < lat < 52.4  # 500,000 E 5,800,000 N of zone 33
    par = [f["properties"] for f in kinds["edge"] if (f["properties"]["from"], f["properties"]["to"]) == (1, 2)]
    assert [q["parallel_index"] for q in par] == [0, 1] and par[0]["edge"] != par[1]["edge"]
    lines = [f["geometry"]["coordinates"] for f in kinds["edge"] if f["properties"]["edge"] in (0, 1)]
    assert len(lines[0]) == 2 and len(lines[1]) == 3  # the second bends: both seen on a map
    assert lines[1][0] == lines[0][0] and lines[1][-1] == lines[0][-1]
    assert par[0]["latency_min"] != par[1]["latency_min"]


def test_several_hubs_and_their_drone_edges(networks_dir, model):
    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    p = plan(sc, model, gamma=1.0, drones=True)
    kinds = check_rfc7946(plan_feature_collection(p))
    assert len(kinds["hub"]) == sc.ops.hubs.n_hubs
    de = kinds.get("drone-edge", [])
    a = p.drone_flow_parcels_h
    assert len(de) == int((a > 1e-9).sum())
    assert sum(f["properties"]["parcels_h"] for f in de) == pytest.approx(float(a.sum()))
    hubs = {int(sc.network.node_ids[h]) for h in sc.ops.hubs.node}
    assert {f["properties"]["hub"] for f in de} <= hubs
    for f in kinds["hub"]:  # no limit -> null, never Infinity
        assert f["properties"]["truck_fleet_trucks_h"] is None or f["properties"]["truck_fleet_trucks_h"] > 0


def test_planar_without_epsg_only_when_asked(model, tmp_path):
    sc = load_scenario("example")
    p = plan(sc, model, gamma=1.0, drones=True)
    assert plan_feature_collection(p) is None and write_plan_geojson(p, tmp_path / "x.geojson") is None
    assert not (tmp_path / "x.geojson").exists()
    doc = plan_feature_collection(p, allow_planar=True)
    check_rfc7946(doc, wgs84=False)
    assert doc["bimodal"]["coordinates"] == "planar, not WGS 84" and "bbox" not in doc


def test_no_coordinates_no_geojson(model, tmp_path):
    doc = tomllib.loads((DATA / "gmns" / "scenario.toml").read_text())
    doc["network"]["files"] = {"link": str(DATA / "gmns" / "link.csv")}
    del doc["network"]["coordinates"]
    sc = scenario_from_dict(doc, source="x", base_dir=tmp_path)
    p = plan(sc, model, gamma=1.0, drones=False)
    assert lonlat_of(sc) is None and plan_feature_collection(p, allow_planar=True) is None


def test_assumptions_travel_with_the_map(networks_dir, model):
    doc = tomllib.loads((DATA / "gmns" / "scenario.toml").read_text())
    doc["network"]["nominal_flow"] = {"rule": "capacity-share", "share": 0.25}
    sc = scenario_from_dict(doc, source="x", base_dir=DATA / "gmns")
    p = plan(sc, model, gamma=1.0, drones=False)
    got = plan_feature_collection(p)["bimodal"]["assumptions"]
    assert got == list(sc.assumptions) and got[0].startswith("ASSUMPTION:")


def test_solve_out_writes_the_geojson(tmp_path, networks_dir):
    out = tmp_path / "out"
    env = {**os.environ, "BIMODAL_DATA": str(networks_dir)}
    exe = Path(sys.executable).with_name("bimodal")  # the console script of this environment
    r = subprocess.run([str(exe), "solve", "sioux-falls", "-g", "1", "--drones", "--formulation", "link",
                        "--out", str(out)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "sioux-falls_g1_drones.geojson").read_text())
    kinds = check_rfc7946(doc)
    assert len(kinds["edge"]) == 76


def test_solve_out_says_when_there_is_no_geojson(tmp_path, capsys):
    """A planar network without EPSG (the example): --out has no GeoJSON, and says so once."""
    from bimodal.cli import main

    assert main(["solve", "example", "-g", "1", "--drones", "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert err.count("note: no GeoJSON in --out: the network's coordinates are not placed on the earth") == 1
    assert not list((tmp_path / "out").glob("*.geojson"))
    assert main(["solve", str(DATA / "gmns" / "scenario.toml"), "-g", "1", "--out", str(tmp_path / "sq")]) == 0
    assert "no GeoJSON" not in capsys.readouterr().err and list((tmp_path / "sq").glob("*.geojson"))
