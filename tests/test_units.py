"""Coordinates and units (issue 12, item 2) on a hand-made network.

A 1 km square (nodes 1-4) with a diagonal, written as TNTP files in the test: its
coordinates in 0.01 mi, in metres of UTM zone 33N (EPSG:32633), in US survey feet of the
New York State Plane (EPSG:2263) and in lon/lat (EPSG:4326); capacities per 24 h; no node
file at all (drones off, or drone distances from a CSV).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from bimodal.errors import InputError
from bimodal.scenario import scenario_from_dict

MI_KM = 1.609344
SQUARE = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]  # km
LINKS = [(1, 2), (2, 3), (3, 4), (4, 1), (2, 1), (1, 3)]
CAPACITY_PER_DAY = [48_000, 96_000, 48_000, 96_000, 48_000, 24_000]
FLOW_PER_DAY = [12_000, 24_000, 6_000, 2_400, 4_800, 1_200]


def _net(tmp_path, capacity=CAPACITY_PER_DAY):
    rows = "\n".join(f"{a}\t{b}\t{c}\t1.0\t1.0\t0.15\t4\t0\t0\t1\t;" for (a, b), c in zip(LINKS, capacity))
    (tmp_path / "sq_net.tntp").write_text(
        f"<NUMBER OF ZONES> 4\n<NUMBER OF NODES> 4\n<FIRST THRU NODE> 1\n<NUMBER OF LINKS> {len(LINKS)}\n"
        f"<END OF METADATA>\n~ init term cap len fft b power speed toll type ;\n{rows}\n")
    (tmp_path / "sq_flow.tntp").write_text("From To Volume Cost\n" + "\n".join(
        f"{a} {b} {v} 1" for (a, b), v in zip(LINKS, FLOW_PER_DAY)) + "\n")


def _nodes(tmp_path, xy, name="sq_node.tntp"):
    (tmp_path / name).write_text("Node X Y ;\n" + "\n".join(f"{i + 1} {x!r} {y!r} ;" for i, (x, y) in enumerate(xy))
                                 + "\n")


def _doc(coordinates: dict | None, **network) -> dict:
    files = {"net": "sq_net.tntp", "flow": "sq_flow.tntp", "node": "sq_node.tntp"}
    doc = {
        "name": "square", "title": "1 km square",
        "network": {"kind": "tntp", "files": files, "length": {"rule": "coordinates", "min_km": 0.0},
                    "road_class": {"rule": "capacity-threshold", "threshold_veh_h": 3000},
                    "nominal_flow": {"rule": "best-known-flow"}, **network},
        "hub": {"node": 1}, "demand": {"rule": "uniform", "parcels_h": 100},
        "costs": {"truck_usd_h": 30.0, "drone_usd_h": 0.5, "parcels_per_truck": 125, "budget_usd_h": 1000.0},
        "drone": {"speed_km_h": 25.0}, "solve": {"formulation": "link"},
    }
    if coordinates is not None:
        doc["network"]["coordinates"] = coordinates
    else:
        del files["node"]
    return doc


def _load(tmp_path, doc):
    return scenario_from_dict(doc, source=str(tmp_path / "square.toml"), base_dir=tmp_path)


def _expected_lengths():
    xy = np.array(SQUARE)
    return np.array([math.dist(xy[a - 1], xy[b - 1]) for a, b in LINKS])


# ------------------------------------------------------------------------------ planar units
@pytest.mark.parametrize("coordinates", [
    {"system": "planar", "unit": "0.01 mi"},
    {"system": "planar", "scale_km": 0.01 * MI_KM},
    {"system": "planar", "unit": "10 m", "_factor": 1 / 0.01},  # _factor: node file values per km
])
def test_planar_unit_scale(tmp_path, coordinates):
    coordinates = dict(coordinates)
    per_km = coordinates.pop("_factor", 1 / (0.01 * MI_KM))
    _net(tmp_path)
    _nodes(tmp_path, [(x * per_km, y * per_km) for x, y in SQUARE])
    sc = _load(tmp_path, _doc(coordinates))
    np.testing.assert_allclose(sc.network.length_km, _expected_lengths(), rtol=1e-12)
    np.testing.assert_allclose(sc.drone_distance_km, [0, 1, math.sqrt(2), 1], rtol=1e-12)
    assert sc.coord_system == "planar" and sc.coord_epsg is None
    assert sc.coord_unit_km == pytest.approx(1 / per_km)


@pytest.mark.parametrize("unit, match", [
    ("furlong", "expected one of km, m, mi, ft, optionally after a positive number"),
    ("-1 mi", "expected one of km"), ("0 m", "expected one of km"), ("1 2 m", "expected one of km"),
    ("x mi", "expected one of km"),
])
def test_bad_units(tmp_path, unit, match):
    _net(tmp_path)
    _nodes(tmp_path, SQUARE)
    with pytest.raises(InputError, match=f"field 'network.coordinates.unit' is '{unit}', {match}"):
        _load(tmp_path, _doc({"system": "planar", "unit": unit}))
    with pytest.raises(InputError, match="give either 'unit' or 'scale_km', not both"):
        _load(tmp_path, _doc({"system": "planar", "unit": "km", "scale_km": 1.0}))
    with pytest.raises(InputError, match="scale_km' is 0.0, expected km per unit > 0"):
        _load(tmp_path, _doc({"system": "planar", "scale_km": 0.0}))


def test_length_column_takes_a_scaled_unit(tmp_path):
    _net(tmp_path)
    _nodes(tmp_path, SQUARE)
    doc = _doc({"system": "planar", "unit": "km"})
    doc["network"]["length"] = {"rule": "column", "unit": "0.01 mi"}  # the column is 1.0 everywhere
    np.testing.assert_allclose(_load(tmp_path, doc).network.length_km, 0.01 * MI_KM)


# ------------------------------------------------------------------------------ EPSG
def test_epsg_projected_metres(tmp_path):
    pyproj = pytest.importorskip("pyproj")
    x0, y0 = 500_000.0, 5_800_000.0  # UTM 33N near Berlin
    _net(tmp_path)
    _nodes(tmp_path, [(x0 + 1000 * x, y0 + 1000 * y) for x, y in SQUARE])
    sc = _load(tmp_path, _doc({"epsg": 32633}))
    assert (sc.coord_system, sc.coord_unit_km, sc.coord_epsg) == ("planar", 0.001, 32633)
    np.testing.assert_allclose(sc.network.length_km, _expected_lengths(), rtol=1e-12)
    # lon/lat of the hub by pyproj (what a GeoJSON writer needs)
    lon, lat = pyproj.Transformer.from_crs(32633, 4326, always_xy=True).transform(x0, y0)
    assert 14 < lon < 16 and 52 < lat < 53


def test_epsg_us_survey_feet(tmp_path):
    pytest.importorskip("pyproj")
    us_ft_km = 1200 / 3937 / 1000
    _net(tmp_path)
    _nodes(tmp_path, [(1e6 + x / us_ft_km, 2e5 + y / us_ft_km) for x, y in SQUARE])
    sc = _load(tmp_path, _doc({"epsg": 2263}))  # NAD83 / New York Long Island (ftUS)
    assert sc.coord_unit_km == pytest.approx(us_ft_km, rel=1e-12)
    np.testing.assert_allclose(sc.network.length_km, _expected_lengths(), rtol=1e-9)


def test_epsg_geographic_is_lonlat(tmp_path):
    pytest.importorskip("pyproj")
    deg = 1 / 111.195  # ~1 km of latitude on the great-circle sphere
    _net(tmp_path)
    _nodes(tmp_path, [(13.4 + x * deg / math.cos(math.radians(52.5)), 52.5 + y * deg) for x, y in SQUARE])
    sc = _load(tmp_path, _doc({"epsg": 4326}))
    assert (sc.coord_system, sc.coord_epsg) == ("lonlat", 4326)
    np.testing.assert_allclose(sc.network.length_km[[1, 3]], 1.0, rtol=1e-3)


@pytest.mark.parametrize("coordinates, match", [
    ({"epsg": 999999}, "is 999999, not a known EPSG code"),
    ({"epsg": 32633, "unit": "m"}, "epsg = 32633 fixes the coordinates' system and unit; drop 'unit'"),
    ({"epsg": 32633, "scale_km": 1.0}, "drop 'scale_km'"),
    ({"epsg": 4326, "system": "planar"}, r"system' is 'planar', but EPSG:4326 \(WGS 84\) is lonlat"),
    ({"epsg": "32633"}, "field 'network.coordinates.epsg' is '32633', expected int"),
])
def test_epsg_errors(tmp_path, coordinates, match):
    pytest.importorskip("pyproj")
    _net(tmp_path)
    _nodes(tmp_path, SQUARE)
    with pytest.raises(InputError, match=match):
        _load(tmp_path, _doc(coordinates))


# ------------------------------------------------------------------------------ capacity period
def test_capacity_per_stated_period(tmp_path):
    _net(tmp_path)
    _nodes(tmp_path, SQUARE)
    per_hour = _load(tmp_path, _doc({"system": "planar", "unit": "km"}, capacity_period_h=24))
    np.testing.assert_allclose(per_hour.network.capacity_veh_h, np.array(CAPACITY_PER_DAY) / 24)
    np.testing.assert_allclose(per_hour.network.nominal_flow_veh_h, np.array(FLOW_PER_DAY) / 24)
    # the class threshold (3,000 veh/h) applies to the hourly capacity: only the 4,000 veh/h links
    assert per_hour.network.edge_class.tolist() == [0, 1, 0, 1, 0, 0]
    as_if_hourly = _load(tmp_path, _doc({"system": "planar", "unit": "km"}))
    assert as_if_hourly.network.edge_class.tolist() == [1] * 6
    with pytest.raises(InputError, match="capacity_period_h' is 0.0, expected hours > 0"):
        _load(tmp_path, _doc({"system": "planar", "unit": "km"}, capacity_period_h=0))


def test_capacity_period_applies_to_assigned_trips(tmp_path, monkeypatch):
    pytest.importorskip("aequilibrae")
    monkeypatch.setenv("BIMODAL_CACHE", str(tmp_path / "cache"))
    _net(tmp_path)
    _nodes(tmp_path, SQUARE)
    (tmp_path / "od.csv").write_text("origin,destination,trips\n1,3,2400\n")
    doc = _doc({"system": "planar", "unit": "km"}, capacity_period_h=24)
    doc["network"]["nominal_flow"] = {"rule": "user-equilibrium", "trips": "od.csv", "relative_gap": 1e-6}
    sc = _load(tmp_path, doc)
    # 2,400 trips a day = 100 veh/h in all, from 1 to 3: over the diagonal and 1-2-3
    f = sc.network.nominal_flow_veh_h
    assert f[0] == pytest.approx(f[1]) and f[0] + f[5] == pytest.approx(100.0, rel=1e-6)
    assert "2,400 trips per 24 h" in sc.assumptions[0]


# ------------------------------------------------------------------------------ no coordinates
def test_no_node_file_loads_with_drones_off(tmp_path, model):
    from bimodal import plan

    _net(tmp_path)
    doc = _doc(None)
    doc["network"]["length"] = {"rule": "column", "unit": "km"}
    sc = _load(tmp_path, doc)
    assert sc.network.xy is None and sc.coord_system == "none"
    assert "no node coordinates, so no drone distances: drones are off" in sc.drones_unavailable
    assert sc.drones_unavailable in sc.assumptions
    assert np.all(sc.ops.payload_share == 0)  # no parcel may fly
    from bimodal.errors import InputError

    with pytest.raises(InputError, match="has no drones to plan with") as err:  # refused, saying why
        plan(sc, model, gamma=0.5, drones=True)
    assert err.value.parameter == "drones"
    without = plan(sc, model, gamma=0.5, drones=False)
    assert without.metrics.drone_share == 0.0 and without.verification.ok


@pytest.mark.parametrize("change, match", [
    ({"network.length": {"rule": "coordinates"}}, "is 'coordinates', but network 'square' has no node coordinates"),
    ({"hub": {"rule": "nearest-demand-centroid"}}, "has no node coordinates, so no demand centroid; name the hub"),
    ({"network.coordinates": {"system": "lonlat"}}, r"needs node coordinates \(a node file\) for drone distances"),
    ({"zones": {"polygons": [[[0, 0], [1, 0], [1, 1]]]}}, r"\[\[hubs\]\], \[payload\] and \[zones\] need node "
                                                         "coordinates"),
])
def test_no_node_file_refuses_what_needs_coordinates(tmp_path, change, match):
    _net(tmp_path)
    doc = _doc(None)
    doc["network"]["length"] = {"rule": "column", "unit": "km"}
    for k, v in change.items():
        where = doc
        *parents, last = k.split(".")
        for p in parents:
            where = where[p]
        where[last] = v
    with pytest.raises(InputError, match=match):
        _load(tmp_path, doc)


def test_drone_distances_from_a_csv(tmp_path, model):
    from bimodal import plan

    _net(tmp_path)
    doc = _doc(None)
    doc["network"]["length"] = {"rule": "column", "unit": "km"}
    (tmp_path / "dist.csv").write_text("node,km\n2,1.0\n3,1.5\n4,1.0\n")
    doc["drone"]["distances"] = "dist.csv"
    sc = _load(tmp_path, doc)
    assert sc.drones_unavailable == "" and sc.drone_distance_km.tolist() == [0.0, 1.0, 1.5, 1.0]
    assert any("dist.csv" in a for a in sc.assumptions)
    p = plan(sc, model, gamma=1.0, drones=True)
    assert p.metrics.drone_share > 0
    for text, match in (("node,km\n2,1.0\n", "no distance for node 3 \\(and 1 more\\)"),
                        ("node,km\n2,x\n", "line 2: node '2' km 'x'"),
                        ("node,km\n9,1\n", "line 2: node 9 is not in network"),
                        ("node,km\n2,-1\n", "node 2 has distance -1.0"),
                        ("n,d\n", "expected a CSV with columns node,km")):
        (tmp_path / "dist.csv").write_text(text)
        with pytest.raises(InputError, match=match):
            _load(tmp_path, copy.deepcopy(doc))


def test_drone_distances_file_is_for_one_hub(tmp_path):
    _net(tmp_path)
    _nodes(tmp_path, SQUARE)
    (tmp_path / "dist.csv").write_text("node,km\n2,1.0\n3,1.5\n4,1.0\n")
    doc = _doc({"system": "planar", "unit": "km"})
    doc["drone"]["distances"] = "dist.csv"
    assert _load(tmp_path, copy.deepcopy(doc)).drone_distance_km.tolist() == [0.0, 1.0, 1.5, 1.0]  # over the coordinates
    doc["payload"] = {"share": 0.5}
    with pytest.raises(InputError, match="drone distances from a file are for the one-hub set-up"):
        _load(tmp_path, doc)
