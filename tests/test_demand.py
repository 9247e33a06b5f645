"""Demand from files (bimodal.demand): the per-node CSV, GeoJSON points snapped to the nearest
node, depots as hubs, and one-line errors naming the file, the row or feature and the field.

The files are tests/data/demand/: the GMNS square of tests/data/gmns (UTM 33N metres) with
the same demand given per node (demand.csv) and as WGS 84 points (customers.geojson).
"""

from __future__ import annotations

import json
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from bimodal import demand
from bimodal.cli import main
from bimodal.errors import InputError
from bimodal.network import great_circle_km
from bimodal.scenario import load_scenario

DATA = Path(__file__).resolve().parent / "data" / "demand"
GMNS = Path(__file__).resolve().parent / "data" / "gmns"


@pytest.fixture
def folder(tmp_path) -> Path:
    """A copy of tests/data/demand next to a copy of tests/data/gmns (the scenarios' ../gmns)."""
    shutil.copytree(DATA, tmp_path / "demand")
    shutil.copytree(GMNS, tmp_path / "gmns")
    return tmp_path / "demand"


def _features() -> list[dict]:
    return json.loads((DATA / "customers.geojson").read_text())["features"]


def _write_points(folder: Path, feats: list[dict], **doc) -> None:
    (folder / "customers.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": feats, **doc}))


def _set_demand(folder: Path, toml: str, table: str) -> Path:
    """``toml`` with its [demand] table replaced by ``table``."""
    p = folder / toml
    text = re.sub(r"\[demand\]\n(.*?\n)\n", lambda m: table.strip() + "\n\n", p.read_text(), count=1, flags=re.S)
    p.write_text(text)
    return p


# ------------------------------------------------------------------------------ per-node CSV
def test_per_node_csv_scenario():
    sc = load_scenario(DATA / "per_node.toml")
    assert sc.network.node_ids.tolist() == [1, 2, 3, 4, 5]
    assert sc.demand_parcels_h.tolist() == [0, 40, 40, 30, 10]
    assert sc.assumptions == ("demand per node read from demand.csv (4 node(s), 120 parcels/h)",)


@pytest.mark.parametrize("text", [
    "node,parcels_h\n2,40\n4,30\n",
    "parcels_h,name,node\n40,a,2\n30,b,4\n",  # any order, other columns ignored
    "2,40\n\n4,30\n",  # no header: node,parcels_h; blank lines skipped
    "\ufeffNode,Parcels_h\n2,40.0\n4,3e1\n",  # a byte-order mark, capitals, numbers spelt otherwise
])
def test_node_csv_headers(folder, text):
    (folder / "demand.csv").write_text(text, encoding="utf-8")
    sc = load_scenario(folder / "per_node.toml")
    assert sc.demand_parcels_h.tolist() == [0, 40, 0, 30, 0]


@pytest.mark.parametrize("text, pattern", [
    ("nodes,parcels\n2,40\n", r"demand.csv: line 1: header lacks column\(s\) node, parcels_h \(has: nodes, parcels\)"),
    ("node,parcels_h\n", r"demand.csv: a header and no rows"),
    ("", r"demand.csv: no rows; expected a CSV with columns node,parcels_h"),
    ("node,parcels_h\n2,40\nx,5\n", r"demand.csv: line 3: field 'node' is 'x', expected a node number"),
    ("node,parcels_h\n2,40\n9,5\n", r"demand.csv: line 3: field 'node' is 9, which is not a node of network"),
    ("node,parcels_h\n2,-4\n", r"demand.csv: line 2: field 'parcels_h' of node 2 is '-4', expected a number >= 0"),
    ("node,parcels_h\n2,nan\n", r"demand.csv: line 2: field 'parcels_h' of node 2 is 'nan', expected a number >= 0"),
    ("node,parcels_h\n2,\n", r"demand.csv: line 2: field 'parcels_h' of node 2 is '', expected a number >= 0"),
    ("node,parcels_h\n2,1e13\n", r"line 2: field 'parcels_h' of node 2 is '1e13', expected at most 1e\+12 "
                                 r"parcels/h$"),
    ("node,parcels_h\n2,4\n02,5\n", r"demand.csv: line 3: node 2 is given twice \(lines 2 and 3\)"),
    ("2,4,5\n", r"demand.csv: line 1: 3 column\(s\), expected two columns node,parcels_h"),
    ("node,parcels_h\n2\n", r"demand.csv: line 2: 1 column\(s\), expected 2 columns as the header"),
    ("node,parcels_h\n1,0\n", r"total demand is 0 parcels/h"),  # node 1 is the hub: its demand is dropped
])
def test_node_csv_errors(folder, text, pattern):
    (folder / "demand.csv").write_text(text, encoding="utf-8")
    with pytest.raises(InputError, match=pattern) as info:
        load_scenario(folder / "per_node.toml")
    assert "\n" not in str(info.value)


def test_node_csv_missing_file_and_both_forms(folder):
    (folder / "demand.csv").unlink()
    with pytest.raises(InputError, match=r"per_node.toml: field 'demand.file': cannot read .*demand.csv "
                                         r"\(no such file\)"):
        load_scenario(folder / "per_node.toml")
    (folder / "demand.csv").write_bytes(b"node,parcels_h\n2,\xff\n")
    with pytest.raises(InputError, match=r"demand.csv: not UTF-8 text \(byte 17\)"):
        load_scenario(folder / "per_node.toml")
    p = _set_demand(folder, "per_node.toml", '[demand]\nrule = "per-node"\nfile = "demand.csv"\nparcels_h = {2 = 1}')
    with pytest.raises(InputError, match=r"field 'demand.file' and 'demand.parcels_h' both give"):
        load_scenario(p)
    p = _set_demand(folder, "per_node.toml", '[demand]\nrule = "uniform"\nparcels_h = 1\nfile = "demand.csv"')
    with pytest.raises(InputError, match=r"unknown field 'demand.file'"):
        load_scenario(p)


# ------------------------------------------------------------------------------ GeoJSON points
def test_points_scenario_snaps_adds_up_and_makes_the_depot_the_hub():
    sc = load_scenario(DATA / "points.toml")
    csv = load_scenario(DATA / "per_node.toml")
    # the same demand as the CSV: shop-b and shop-c snap to node 3 and add up (25 + 15)
    np.testing.assert_array_equal(sc.demand_parcels_h, csv.demand_parcels_h)
    assert sc.hub == csv.hub == 0 and sc.is_paper_case  # one depot without limits: the paper's one hub
    (note,) = sc.assumptions
    assert note.startswith("demand from customers.geojson: 5 customer point(s) (120 parcels/h) snapped to 4 "
                           "node(s), 1 depot(s) to hub node(s) 1; snapping distance median ")
    assert "WARNING" not in note


def test_snapping_distances_are_the_transformed_points_distances():
    import pyproj

    sc = load_scenario(DATA / "points.toml")
    pts = demand.read_demand_points(DATA / "customers.geojson", sc.network, system=sc.coord_system,
                                    unit_km=sc.coord_unit_km, epsg=sc.coord_epsg)
    feats = _features()
    lonlat = np.array([f["geometry"]["coordinates"] for f in feats])
    x, y = pyproj.Transformer.from_crs(4326, 32633, always_xy=True).transform(lonlat[:, 0], lonlat[:, 1])
    utm = np.column_stack([x, y])
    brute = np.linalg.norm(utm[:, None, :] - sc.network.xy[None, :, :], axis=2) / 1000.0  # km
    assert pts.feature.tolist() == [1, 2, 3, 4, 5] and [d.feature for d in pts.depots] == [0]
    np.testing.assert_array_equal(pts.node, brute[1:].argmin(axis=1))
    np.testing.assert_allclose(pts.snap_km, brute[1:].min(axis=1), rtol=1e-9)
    assert pts.depots[0].node == 0 and pts.depots[0].snap_km == pytest.approx(brute[0, 0], rel=1e-9)
    assert pts.label == ("shop-a", "shop-b", "shop-c", "office", "zone-5")
    assert 0.02 < pts.snap_km.max() < 0.1  # the points were put tens of metres off their nodes
    km = np.concatenate([pts.snap_km, [pts.depots[0].snap_km]])
    j = int(np.argmax(km))
    assert f"at most {km[j]:.3g} km (feature {j + 1} 'office' to node 4)" in sc.assumptions[0]


def test_points_in_the_networks_own_coordinates_or_a_crs_member(folder):
    import pyproj

    want = load_scenario(folder / "points.toml").demand_parcels_h
    tr = pyproj.Transformer.from_crs(4326, 32633, always_xy=True)
    feats = _features()
    for f in feats:
        f["geometry"]["coordinates"] = list(tr.transform(*f["geometry"]["coordinates"]))
    _write_points(folder, feats)
    with pytest.raises(InputError, match=r"feature 0 \('depot'\): coordinates \[50001\d\.\d+, 579996\d\.\d+\] are not lon/lat degrees"):
        load_scenario(folder / "points.toml")
    p = _set_demand(folder, "points.toml", '[demand]\nrule = "points"\nfile = "customers.geojson"\n'
                                           'coordinates = "network"')
    np.testing.assert_array_equal(load_scenario(p).demand_parcels_h, want)
    # the legacy crs member (QGIS writes it) says the same
    _write_points(folder, feats, crs={"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32633"}})
    p = _set_demand(folder, "points.toml", '[demand]\nrule = "points"\nfile = "customers.geojson"')
    np.testing.assert_array_equal(load_scenario(p).demand_parcels_h, want)
    _write_points(folder, feats, crs={"type": "name", "properties": {"name": "EPSG:nope"}})
    with pytest.raises(InputError, match=r"customers.geojson: member 'crs' is .*not a CRS pyproj knows"):
        load_scenario(p)


def test_a_far_point_is_warned_about_and_said_in_the_plan(folder):
    feats = _features()
    feats.append({"type": "Feature", "id": "far", "geometry": {"type": "Point", "coordinates": [15.05, 52.36]},
                  "properties": {"parcels_h": 5}})
    _write_points(folder, feats)
    with pytest.warns(UserWarning, match=r"customers.geojson: 1 point\(s\) farther than 0.2 km \(snap_warning_km\) "
                                         r"from every node; the farthest, feature 6 'far', is 2.4\d km from node 3"):
        sc = load_scenario(folder / "points.toml")
    assert sc.demand_parcels_h.tolist() == [0, 40, 45, 30, 10]  # it still counts, at node 3
    assert re.search(r"; WARNING: 1 point\(s\) farther than 0.2 km \(snap_warning_km\) from every node: feature 6 "
                     r"'far' 2.4\d km to node 3$", sc.assumptions[0])
    p = _set_demand(folder, "points.toml", '[demand]\nrule = "points"\nfile = "customers.geojson"\n'
                                           'snap_warning_km = 5')
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert "WARNING" not in load_scenario(p).assumptions[0]


def test_a_point_hundreds_of_km_off_recalls_the_lon_lat_order(folder):
    feats = _features()
    lon, lat = feats[1]["geometry"]["coordinates"]
    feats[1]["geometry"]["coordinates"] = [lat, lon]  # the usual slip: [lat, lon]
    _write_points(folder, feats)
    with pytest.warns(UserWarning, match=r"feature 1 'shop-a', is \d[\d.e+]* km from node \d \(GeoJSON coordinates "
                                         r"are \[lon, lat\], in that order, WGS 84\)$"):
        load_scenario(folder / "points.toml")
    feats = _features()
    feats[1]["geometry"]["coordinates"] = [15.05, 52.36]  # 2.4 km off: far, but no hint
    _write_points(folder, feats)
    with pytest.warns(UserWarning, match=r"is 2.\d+ km from node 3$"):
        load_scenario(folder / "points.toml")


def test_per_node_rows_at_the_hub_are_dropped_and_said(folder):
    (folder / "demand.csv").write_text("node,parcels_h\n1,7\n2,40\n")
    sc = load_scenario(folder / "per_node.toml")
    assert sc.demand_parcels_h.tolist() == [0, 40, 0, 0, 0]
    assert sc.assumptions == ("demand per node read from demand.csv (2 node(s), 47 parcels/h); its 7 parcels/h at "
                              "hub node(s) 1 are dropped (a hub delivers to itself)",)
    (folder / "demand.csv").write_text("node,parcels_h\n1,7\n")
    with pytest.raises(InputError, match=r"per_node.toml: field 'demand.rule': all 7 parcels/h of the demand are at "
                                         r"the hub node\(s\) 1, which deliver to themselves; no destination has demand"):
        load_scenario(folder / "per_node.toml")


def test_customers_at_a_depot_are_dropped_and_said(folder):
    feats = _features()
    feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [15.0002, 52.35]},
                  "properties": {"name": "at the depot", "parcels_h": 7}})
    _write_points(folder, feats)
    sc = load_scenario(folder / "points.toml")
    assert sc.demand_parcels_h[0] == 0 and sc.total_demand_parcels_h == 120
    assert "(127 parcels/h)" in sc.assumptions[0]
    assert "; 7 parcels/h of customers at hub nodes dropped (hubs have no demand)" in sc.assumptions[0]


def test_several_depots_become_hubs_with_their_limits(folder):
    feats = _features()
    feats[0]["properties"]["drone_range_km"] = 5.0
    feats[0]["properties"]["truck_fleet_trucks_h"] = None  # null: no limit
    feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [15.0072, 52.3633]},
                  "properties": {"kind": "hub", "drone_fleet_parcels_h": 12, "other": "ignored"}})
    _write_points(folder, feats)
    sc = load_scenario(folder / "points.toml")
    hubs = sc.ops.hubs
    assert not sc.is_paper_case
    assert sc.network.node_ids[hubs.node].tolist() == [1, 5] and sc.hub == 0
    assert hubs.drone_range_km.tolist() == [5.0, np.inf]
    assert hubs.drone_fleet_parcels_h.tolist() == [np.inf, 12.0]
    assert hubs.truck_fleet_trucks_h.tolist() == [np.inf, np.inf]
    assert sc.demand_parcels_h.tolist() == [0, 40, 40, 30, 0]  # zone-5 is at the second hub
    assert "2 depot(s) to hub node(s) 1, 5" in sc.assumptions[0]
    assert "10 parcels/h of customers at hub nodes dropped" in sc.assumptions[0]


def test_depots_and_a_hub_table_conflict(folder):
    p = folder / "points.toml"
    p.write_text(p.read_text() + "\n[hub]\nnode = 2\n")
    with pytest.raises(InputError, match=r"points.toml: field 'demand.file': its 1 depot point\(s\) are the hubs, and the "
                                         r"scenario has \[hub\] too"):
        load_scenario(p)


def test_points_without_a_depot_take_the_scenarios_hub(folder):
    feats = [f for f in _features() if f["properties"].get("kind") != "depot"]
    _write_points(folder, feats)
    p = folder / "points.toml"
    with pytest.raises(InputError, match=r"points.toml: field 'demand.file': no depot point \(kind = \"depot\"\) and no "
                                         r"\[hub\] table; give the hub as a depot point of the file or as \[hub\] node"):
        load_scenario(p)
    p.write_text(p.read_text() + "\n[hub]\nnode = 2\n")
    sc = load_scenario(p)
    assert sc.hub == 1 and sc.demand_parcels_h.tolist() == [0, 0, 40, 30, 10]


POINT = {"type": "Point", "coordinates": [15.015, 52.35]}


@pytest.mark.parametrize("feature, pattern", [
    ({"type": "Feature", "properties": {"parcels_h": 1}},
     r"feature 6: no geometry \(no member 'geometry'\), expected a Point"),
    ({"type": "Feature", "geometry": None, "properties": {"name": "x", "parcels_h": 1}},
     r"feature 6 \('x'\): no geometry \(member 'geometry' is null\), expected a Point"),
    ({"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 1]]}, "properties": {}},
     r"feature 6: geometry type is \"LineString\", expected a Point"),
    ({"type": "Feature", "geometry": {"type": "Point", "coordinates": [15.0]}, "properties": {}},
     r"feature 6: member 'coordinates' is \[15.0\], expected \[x, y\] numbers"),
    ({"type": "Feature", "geometry": {"type": "Point", "coordinates": ["15", 52]}, "properties": {}},
     r"feature 6: member 'coordinates' is \[\"15\", 52\]"),
    ({"type": "Feature", "geometry": {"type": "Point", "coordinates": [15, 95]}, "properties": {"parcels_h": 1}},
     r"feature 6: coordinates \[15.0, 95.0\] are not lon/lat degrees"),
    ({"type": "Feature", "id": 7, "geometry": POINT, "properties": {}},
     r"feature 6 \('7'\): no property 'parcels_h'"),
    ({"type": "Feature", "geometry": POINT, "properties": {"parcels_h": -2}},
     r"feature 6: property 'parcels_h' is -2, expected a number >= 0"),
    ({"type": "Feature", "geometry": POINT, "properties": {"parcels_h": "many"}},
     r"feature 6: property 'parcels_h' is \"many\", expected a number >= 0"),
    ({"type": "Feature", "geometry": POINT, "properties": {"parcels_h": True}},
     r"feature 6: property 'parcels_h' is true, expected a number >= 0"),
    ({"type": "Feature", "geometry": POINT, "properties": {"parcels_h": 2e12}},
     r"feature 6: property 'parcels_h' is 2000000000000.0, expected at most 1e\+12 parcels/h$"),
    ({"type": "Feature", "geometry": POINT, "properties": {"kind": "warehouse"}},
     r"feature 6: property 'kind' is \"warehouse\", expected one of customer, depot, hub"),
    ({"type": "Feature", "geometry": POINT, "properties": {"kind": "depot", "parcels_h": 3}},
     r"feature 6: property 'parcels_h' is 3, but a depot has no demand"),
    ({"type": "Feature", "geometry": POINT, "properties": {"kind": "depot", "drone_range_km": -1}},
     r"feature 6: property 'drone_range_km' is -1, expected a number >= 0"),
    ({"type": "Feature", "geometry": {"type": "Point", "coordinates": [15.0003, 52.35]}, "properties": {"kind": "hub"}},
     r"feature 6 and feature 0 \('depot'\) are depots on the same node 1"),
    ({"type": "Feature", "geometry": POINT, "properties": []}, r"feature 6: member 'properties' is \[\]"),
    ([1, 2], r"feature 6 is not a GeoJSON Feature"),
])
def test_point_errors_name_the_file_feature_and_field(folder, feature, pattern):
    _write_points(folder, _features() + [feature])
    with pytest.raises(InputError, match=r"customers.geojson: " + pattern) as info:
        load_scenario(folder / "points.toml")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("text, pattern", [
    ("{", r"customers.geojson: not JSON"),
    ('{"type": "Feature", "geometry": null}', r"expected a GeoJSON FeatureCollection of Point features"),
    ('{"type": "FeatureCollection", "features": []}', r"the FeatureCollection has no features"),
    ("[" * 100000, r"customers.geojson: not JSON"),
])
def test_points_file_errors(folder, text, pattern):
    (folder / "customers.geojson").write_text(text)
    with pytest.raises(InputError, match=pattern):
        load_scenario(folder / "points.toml")


def test_points_need_coordinates_that_can_be_matched(folder):
    p = folder / "points.toml"
    text = p.read_text()
    p.write_text(text.replace("\nepsg = 32633\n", '\nsystem = "planar"\nunit = "m"\n'))
    with pytest.raises(InputError, match=r"the points are in WGS 84, but the network's coordinates are planar "
                                         r"without an EPSG code"):
        load_scenario(p)
    (folder.parent / "gmns" / "node.csv").write_text("node_id,x_coord,y_coord\n" + "".join(
        f"{i},,\n" for i in range(1, 6)))
    p.write_text(text.replace("[network.coordinates]\nepsg = 32633\n", ""))
    with pytest.raises(InputError, match=r"has no node coordinates to snap points to; give the demand per node"):
        load_scenario(p)


def test_scenario_fields_of_the_points_rule(folder):
    for extra, pattern in (('coordinates = "utm"', r"field 'demand.coordinates' is 'utm', expected one of wgs84, "
                                                   r"network"),
                           ("snap_warning_km = -1", r"field 'demand.snap_warning_km' is -1.0, expected >= 0.0"),
                           ("snap_km = 1", r"unknown field 'demand.snap_km'")):
        p = _set_demand(folder, "points.toml", f'[demand]\nrule = "points"\nfile = "customers.geojson"\n{extra}')
        with pytest.raises(InputError, match=pattern):
            load_scenario(p)
    p = _set_demand(folder, "points.toml", '[demand]\nrule = "points"')
    with pytest.raises(InputError, match=r"missing field 'demand.file'"):
        load_scenario(p)


def test_a_far_point_is_one_warning_line_in_the_cli(folder, capsys):
    feats = _features() + [{"type": "Feature", "id": "far", "properties": {"parcels_h": 5},
                            "geometry": {"type": "Point", "coordinates": [15.05, 52.36]}}]
    _write_points(folder, feats)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert main(["solve", str(folder / "points.toml"), "-g", "0.5", "--no-drones"]) == 0
    err = capsys.readouterr().err.splitlines()
    lines = [ln for ln in err if "farther than" in ln]
    assert len(lines) == 2, err  # the warning as the scenario loads, and the note after the table
    assert re.match(r"warning: .*customers.geojson: 1 point\(s\) farther than 0.2 km .* feature 6 'far', is 2.4\d km "
                    r"from node 3$", lines[0])
    assert lines[1].startswith("note: demand from customers.geojson: ") and "; WARNING: 1 point(s)" in lines[1]


def test_bad_demand_file_is_one_line_and_exit_status_2(folder, capsys):
    (folder / "demand.csv").write_text("node,parcels_h\n2,-1\n")
    assert main(["solve", str(folder / "per_node.toml"), "-g", "0.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(r"^error: .*demand.csv: line 2: field 'parcels_h' of node 2 is '-1'", err[0])


# ------------------------------------------------------------------------------ snapping
@pytest.mark.parametrize("system", ["lonlat", "planar"])
def test_snap_to_nodes_is_the_brute_force_nearest(system):
    rng = np.random.default_rng(7)
    if system == "lonlat":  # a city-sized cloud and one across the antimeridian
        nodes = np.column_stack([rng.uniform(179.9, 180.1, 300), rng.uniform(-60.05, -59.95, 300)])
        pts = np.column_stack([rng.uniform(179.85, 180.15, 500), rng.uniform(-60.1, -59.9, 500)])
        brute = great_circle_km(pts[:, None, 0], pts[:, None, 1], nodes[None, :, 0], nodes[None, :, 1])
    else:
        nodes, pts = rng.uniform(0, 5000, (300, 2)), rng.uniform(-100, 5100, (500, 2))
        brute = np.linalg.norm(pts[:, None, :] - nodes[None, :, :], axis=2) * 0.3048e-3
    idx, km = demand.snap_to_nodes(pts, nodes, system, unit_km=0.3048e-3)
    np.testing.assert_array_equal(idx, brute.argmin(axis=1))
    np.testing.assert_allclose(km, brute.min(axis=1), rtol=1e-9, atol=1e-12)
    idx, km = demand.snap_to_nodes(np.zeros((0, 2)), nodes, system)
    assert idx.shape == km.shape == (0,)


def test_read_demand_points_parameters(folder):
    net = load_scenario(folder / "points.toml").network
    with pytest.raises(InputError, match=r"coordinates is 'utm', expected wgs84 or network") as info:
        demand.read_demand_points(folder / "customers.geojson", net, system="planar", epsg=32633, coordinates="utm")
    assert info.value.parameter == "coordinates"
    with pytest.raises(InputError, match=r"snap_warning_km is -1"):
        demand.read_demand_points(folder / "customers.geojson", net, system="planar", epsg=32633,
                                  snap_warning_km=-1)


# ------------------------------------------------------------------------------ the README's example
@pytest.mark.parametrize("scenario", ["points", "per_node"])
def test_readme_example_is_what_the_command_prints(scenario):
    """README "Demand from files": the table and the note, as `bimodal solve` prints them."""
    import subprocess
    import sys

    repo = DATA.parents[2]
    cmd = f"bimodal solve tests/data/demand/{scenario}.toml -g 0.5"
    text = (repo / "README.md").read_text(encoding="utf-8")
    block = text[text.index(f"$ {cmd}\n") + len(cmd) + 3:].split("\n$ ")[0].split("```")[0].splitlines()
    r = subprocess.run([str(Path(sys.executable).parent / "bimodal"), *cmd.split()[1:]], cwd=repo,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    table = [ln for ln in r.stdout.splitlines() if ln.startswith(("(societal", "---", "gamma"))]
    notes = [ln for ln in r.stderr.splitlines() if ln.startswith("note: ")]
    assert block == table + notes


def test_points_on_a_lonlat_network(tmp_path, networks_dir):
    """Sioux Falls (lon/lat degrees, no EPSG code): WGS 84 points snap by great-circle distance."""
    import tomllib
    from importlib import resources

    from bimodal.scenario import scenario_from_dict

    doc = tomllib.loads(resources.files("bimodal").joinpath("scenarios", "sioux-falls.toml").read_text())
    base = load_scenario("sioux-falls", data_dir=networks_dir)
    xy = base.network.xy
    rng = np.random.default_rng(3)
    pts = xy[[2, 5, 5, 20]] + rng.uniform(-1e-3, 1e-3, (4, 2))  # within ~100 m of nodes 3, 6, 6 and 21
    feats = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": p.tolist()},
              "properties": {"parcels_h": r}} for p, r in zip(pts, (10, 20, 5, 7))]
    (tmp_path / "pts.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    doc["demand"] = {"rule": "points", "file": "pts.geojson"}
    sc = scenario_from_dict(doc, source="sf", base_dir=tmp_path, data_dir=networks_dir)
    want = np.zeros(24)
    want[[2, 5, 20]] = 10, 25, 7
    np.testing.assert_array_equal(sc.demand_parcels_h, want)
    km = great_circle_km(pts[:, None, 0], pts[:, None, 1], xy[None, :, 0], xy[None, :, 1]).min(axis=1)
    assert f"at most {km.max():.3g} km" in sc.assumptions[-1] and km.max() < 0.2
