"""OpenStreetMap import (bimodal.osm, `bimodal import osm`) on a hand-made extract.

tests/data/osm/grid.osm is a 3 x 3 grid of junctions 1..9 (nodes 1-3 on the south row,
7-9 on the north) with shape nodes 10 (on 1-2) and 11 (on the living street 5-6), and
ways that exercise every rule: see the file's header comment.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bimodal import osm
from bimodal.cli import main
from bimodal.errors import DataError, InputError

from conftest import DATA, REPO, test_model

pytest.importorskip("osmnx")

GRID = DATA / "osm" / "grid.osm"
BIN = Path(sys.executable).parent / "bimodal"
R_OSMNX_M = 6_371_009.0  # OSMnx's Earth radius


@pytest.fixture(scope="module")
def net() -> osm.OsmNetwork:
    return osm.read_osm(GRID)


def links(net: osm.OsmNetwork) -> dict[tuple[int, int], list[int]]:
    """(OSM tail, OSM head) -> link indices."""
    out: dict[tuple[int, int], list[int]] = {}
    for e in range(net.n_links):
        out.setdefault((int(net.osm_node_id[net.tail[e]]), int(net.osm_node_id[net.head[e]])), []).append(e)
    return out


def link(net, a: int, b: int) -> int:
    (e,) = links(net)[(a, b)]
    return e


def haversine_m(lon1, lat1, lon2, lat2, r=R_OSMNX_M) -> float:
    p1, p2, dl = math.radians(lat1), math.radians(lat2), math.radians(lon2 - lon1)
    h = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * r * math.asin(math.sqrt(h))


def node_lonlat() -> dict[int, tuple[float, float]]:
    text = GRID.read_text()
    return {int(i): (float(lon), float(lat))
            for i, lat, lon in re.findall(r'<node id="(\d+)" version="1" lat="([\d.]+)" lon="([\d.]+)"', text)}


# ---------------------------------------------------------------------------- the rules
def test_drivable_ways_only_and_the_counts(net):
    assert set(net.highway) <= set(osm.HIGHWAY_CLASSES)
    nodes = set(net.osm_node_id.tolist())
    assert nodes == set(range(1, 10))  # footway node 12, driveway 13, private 15, motor_vehicle=no 16 gone
    assert net.ways_read == 15 and net.drivable_ways == 10
    assert net.tags_dropped == {"footway": 1, "service": 1, "no highway": 1,
                                "residential (closed to motor vehicles)": 2}


def test_largest_strongly_connected_component_kept_and_drops_counted(net):
    # the island 20-22 (2 nodes, 2 links once simplified) and the one-way spur 9 -> 14
    assert (net.dropped_nodes, net.dropped_links) == (3, 3)
    assert net.self_loops_dropped == 2  # the loop 3-17-18-3, one each way
    assert net.n_nodes == 9 and net.n_links == 22
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    adj = sp.coo_matrix((np.ones(net.n_links), (net.tail, net.head)), shape=(9, 9))
    assert connected_components(adj, directed=True, connection="strong")[0] == 1


def test_oneway_and_parallel_links(net):
    ls = links(net)
    assert (1, 4) in ls and (4, 1) not in ls and (4, 7) in ls and (7, 4) not in ls  # oneway=yes
    assert (3, 6) in ls and (6, 3) not in ls and (6, 9) in ls and (9, 6) not in ls  # oneway=-1 on way 9,6,3
    assert (1, 2) in ls and (2, 1) in ls  # two-way
    par = ls[(5, 6)]
    assert sorted(net.highway[e] for e in par) == ["living_street", "secondary"]  # kept as two links
    assert len(ls[(6, 5)]) == 2


def test_lanes_and_speed_from_tags_and_class_defaults(net):
    sec, liv = osm.HIGHWAY_CLASSES["secondary"], osm.HIGHWAY_CLASSES["living_street"]
    e = link(net, 4, 5)  # secondary, no tags: the class defaults
    assert (net.lanes[e], net.speed_km_h[e], net.capacity_veh_h_per_lane[e]) == \
        (sec.lanes, sec.speed_km_h, sec.capacity_veh_h_per_lane)
    e = next(e for e in links(net)[(5, 6)] if net.highway[e] == "living_street")
    assert (net.lanes[e], net.speed_km_h[e]) == (liv.lanes, liv.speed_km_h)
    e = link(net, 1, 2)  # primary, lanes=4 both ways, maxspeed=50
    assert (net.lanes[e], net.speed_km_h[e]) == (2, 50.0) and net.lanes[link(net, 2, 1)] == 2
    assert net.lanes[link(net, 1, 4)] == 2  # one-way tertiary, lanes=2: all in its direction
    assert net.lanes[link(net, 2, 5)] == 2 and net.lanes[link(net, 5, 2)] == 1  # lanes:forward / backward
    assert net.speed_km_h[link(net, 7, 8)] == pytest.approx(20 * 1.609344)  # "20 mph"
    assert net.speed_km_h[link(net, 3, 6)] == osm.HIGHWAY_CLASSES["unclassified"].speed_km_h  # "RU:urban"


@pytest.mark.parametrize("value, km_h", [("50", 50.0), ("30 mph", 48.28032), ("50;30", 30.0), ("10 knots", 18.52),
                                         ("none", math.nan), ("DE:urban", math.nan), ("walk", math.nan),
                                         (None, math.nan), (["40", "60"], 40.0), ("['40', '60']", 40.0)])
def test_maxspeed_parsing(value, km_h):
    got = osm.parse_maxspeed_km_h(value)
    assert (math.isnan(got) and math.isnan(km_h)) or got == pytest.approx(km_h)


@pytest.mark.parametrize("value, lanes", [("2", 2.0), ("3;2", 2.0), ("1.5", 1.0), ("0", math.nan), ("x", math.nan),
                                          (None, math.nan)])
def test_lanes_parsing(value, lanes):
    got = osm.parse_lanes(value)
    assert (math.isnan(got) and math.isnan(lanes)) or got == lanes


def test_lengths_along_the_geometry_by_hand(net):
    xy = node_lonlat()
    # 1 -> 2 bends through shape node 10: two great-circle segments
    by_hand = haversine_m(*xy[1], *xy[10]) + haversine_m(*xy[10], *xy[2])
    assert net.length_m[link(net, 1, 2)] == pytest.approx(by_hand, rel=1e-12)
    assert by_hand > haversine_m(*xy[1], *xy[2]) * 1.01  # the bend counts (not the straight line)
    assert net.length_m[link(net, 4, 5)] == pytest.approx(haversine_m(*xy[4], *xy[5]), rel=1e-12)
    e = next(e for e in links(net)[(5, 6)] if net.highway[e] == "living_street")
    assert net.length_m[e] == pytest.approx(haversine_m(*xy[5], *xy[11]) + haversine_m(*xy[11], *xy[6]), rel=1e-12)
    assert net.geometry[link(net, 1, 2)] == \
        "LINESTRING (13.4000000 52.5000000, 13.4010000 52.5003000, 13.4020000 52.5000000)"


def test_a_node_is_kept_where_the_lanes_change(tmp_path):
    def street(second_lanes: str) -> osm.OsmNetwork:
        f = tmp_path / f"street{second_lanes}.osm"
        f.write_text('<osm version="0.6">' + "".join(f'<node id="{i}" lat="52.5" lon="{13.4 + 0.001 * i}"/>'
                                                     for i in (1, 2, 3))
                     + '<way id="1"><nd ref="1"/><nd ref="2"/><tag k="highway" v="primary"/><tag k="lanes" v="4"/>'
                     + '</way><way id="2"><nd ref="2"/><nd ref="3"/><tag k="highway" v="primary"/>'
                     + f'<tag k="lanes" v="{second_lanes}"/></way></osm>')
        return osm.read_osm(f)

    same, changed = street("4"), street("2")
    assert (same.n_nodes, same.n_links) == (2, 2)  # node 2 is only a shape node: one link each way
    assert same.length_m[0] == pytest.approx(haversine_m(13.401, 52.5, 13.403, 52.5), rel=1e-9)
    assert (changed.n_nodes, changed.n_links) == (3, 4)
    assert sorted(changed.lanes.tolist()) == [1, 1, 2, 2] and sorted(changed.road_class.tolist()) == [0, 0, 1, 1]


def test_tables_are_read_only_and_checked(net):
    with pytest.raises(ValueError, match="read-only"):
        net.lanes[0] = 9
    with pytest.raises(TypeError):
        net.tags_dropped["footway"] = 0
    import dataclasses

    with pytest.raises(InputError, match="lanes has shape"):
        dataclasses.replace(net, lanes=np.ones(3))


def test_road_class_rule(net):
    cap = net.capacity_veh_h
    np.testing.assert_array_equal(net.road_class, (cap > osm.THREE_LANE_ABOVE_VEH_H).astype(int))
    # the two-lane-each-way primary is the only three-lane road here (2 x 1600 veh/h)
    assert sorted({net.highway[e] for e in np.flatnonzero(net.road_class == 1)}) == ["primary"]
    assert int(net.road_class.sum()) == 4


# --------------------------------------------------------------------- other file kinds
def test_pbf_reads_as_the_xml(tmp_path, net):
    osmium = pytest.importorskip("osmium")
    pbf = tmp_path / "grid.osm.pbf"
    with osmium.SimpleWriter(str(pbf)) as w:
        for obj in osmium.FileProcessor(str(GRID)):
            w.add(obj)
    b = osm.read_osm(pbf)
    assert b.name == "grid"
    for f in ("osm_node_id", "tail", "head", "length_m", "lanes", "speed_km_h", "road_class"):
        np.testing.assert_array_equal(getattr(b, f), getattr(net, f))
    assert b.highway == net.highway and b.drivable_ways == 10


@pytest.mark.parametrize("simplified", [False, True])
def test_graphml_reads_as_the_xml(tmp_path, net, simplified):
    with osm._osmnx() as ox:  # saved with the tags the rules read
        G = ox.graph_from_xml(GRID, simplify=simplified, retain_all=True)
        ox.save_graphml(G, tmp_path / "grid.graphml")
    g = osm.read_osm(tmp_path / "grid.graphml")
    np.testing.assert_array_equal(g.osm_node_id, net.osm_node_id)
    np.testing.assert_array_equal(g.tail, net.tail)
    np.testing.assert_array_equal(g.head, net.head)
    np.testing.assert_allclose(g.length_m, net.length_m, rtol=1e-9)
    np.testing.assert_array_equal(g.lanes, net.lanes)
    assert g.highway == net.highway


def test_projected_graphml_is_read_back_in_lon_lat(tmp_path, net):
    with osm._osmnx() as ox:
        G = ox.project_graph(ox.graph_from_xml(GRID, simplify=False, retain_all=True))  # UTM metres
        assert ox.projection.is_projected(G.graph["crs"])
        ox.save_graphml(G, tmp_path / "utm.graphml")
    g = osm.read_osm(tmp_path / "utm.graphml")
    np.testing.assert_allclose(g.lon, net.lon, atol=1e-9)
    np.testing.assert_allclose(g.lat, net.lat, atol=1e-9)
    np.testing.assert_allclose(g.length_m, net.length_m, rtol=1e-9)


# -------------------------------------------------------------------------------- errors
def test_missing_unreadable_and_empty_files_are_one_line_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        osm.read_osm(tmp_path / "nothere.osm")
    for name, text in (("bad.osm", "<osm><node"), ("bad.osm.pbf", "not a pbf"), ("bad.graphml", "<graphml")):
        (tmp_path / name).write_text(text)
        with pytest.raises(InputError, match="not a readable"):
            osm.read_osm(tmp_path / name)
    walk = tmp_path / "paths.osm"
    walk.write_text('<osm version="0.6"><node id="1" lat="52.5" lon="13.4"/><node id="2" lat="52.501" lon="13.4"/>'
                    '<way id="1"><nd ref="1"/><nd ref="2"/><tag k="highway" v="footway"/></way></osm>')
    with pytest.raises(InputError, match=r"no drivable ways .* 1 ways read: footway x1"):
        osm.read_osm(walk)
    one = tmp_path / "oneway.osm"
    one.write_text(walk.read_text().replace('v="footway"/>', 'v="residential"/><tag k="oneway" v="yes"/>'))
    with pytest.raises(InputError, match="no two drivable nodes reach each other"):
        osm.read_osm(one)
    empty = tmp_path / "empty.osm"
    empty.write_text('<osm version="0.6"></osm>')
    with pytest.raises(InputError, match="no drivable ways"):
        osm.read_osm(empty)
    with pytest.raises(InputError, match="neither"):
        osm.read_osm()
    with pytest.raises(InputError, match="not both"):
        osm.read_osm(GRID, place="Berlin")


def test_cli_errors_are_one_line_with_the_input_status(tmp_path, capsys):
    walk = tmp_path / "walk.osm"
    walk.write_text('<osm version="0.6"><node id="1" lat="52.5" lon="13.4"/><node id="2" lat="52.501" lon="13.4"/>'
                    '<way id="1"><nd ref="1"/><nd ref="2"/><tag k="highway" v="cycleway"/></way></osm>')
    for args, pattern in (([str(walk)], r"no drivable ways .*cycleway x1"),
                          ([str(tmp_path / "no.osm.pbf")], "no such file"),
                          ([str(GRID), "--flow-share", "-0.1"], r"--flow-share is -0\.1"),
                          ([str(GRID), "--parcels-h", "nan"], "--parcels-h is nan"),
                          ([], "neither was given")):
        assert main(["import", "osm", *args, "--out", str(tmp_path / "out")]) == 2, args
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and re.search(pattern, lines[0]), lines
    assert not (tmp_path / "out").exists()


def test_place_without_a_network_connection_is_a_data_error(monkeypatch, capsys, tmp_path):
    import osmnx
    import requests

    seen = []

    def offline(*args, **kwargs):
        seen.append(osmnx.settings.cache_folder)
        raise requests.ConnectionError("Failed to resolve 'nominatim.openstreetmap.org'")

    monkeypatch.setenv("BIMODAL_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(osmnx, "graph_from_place", offline)
    with pytest.raises(DataError, match="cannot be fetched from OpenStreetMap") as err:
        osm.read_osm(place="Friedrichshain, Berlin")
    assert err.value.parameter == "place"
    assert main(["import", "osm", "--place", "Friedrichshain, Berlin", "--out", str(tmp_path / "f")]) == 3
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("error: --place is 'Friedrichshain, Berlin', which cannot be fetched")
    assert not (tmp_path / "f").exists()
    assert seen == [str(tmp_path / "cache" / "osmnx")] * 2  # OSMnx caches there, not in ./cache
    assert osmnx.settings.cache_folder != seen[0]  # and its settings are restored


def test_place_is_fetched_as_osmnx_drive_network_and_read_by_the_same_rules(monkeypatch, net):
    import osmnx

    calls = []

    def fetched(query, **kwargs):  # what OSM's servers would give: here the test extract
        calls.append((query, kwargs))
        return osmnx.graph_from_xml(GRID, simplify=False, retain_all=True)

    monkeypatch.setattr(osmnx, "graph_from_place", fetched)
    p = osm.read_osm(place="Friedrichshain, Berlin, Germany")
    assert calls == [("Friedrichshain, Berlin, Germany", {"network_type": "drive", "simplify": False,
                                                          "retain_all": True})]
    assert p.name == "friedrichshain" and p.source == "place 'Friedrichshain, Berlin, Germany'"
    np.testing.assert_array_equal(p.length_m, net.length_m)
    assert p.highway == net.highway


def test_out_dir_of_other_files_is_refused_and_an_earlier_import_replaced(tmp_path, net):
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(InputError, match="not an earlier `bimodal import osm`"):
        osm.write_scenario(net, other)
    assert (other / "notes.txt").read_text() == "keep me"
    out = tmp_path / "grid"
    osm.write_scenario(net, out)
    (out / "stale.csv").write_text("x")
    osm.write_scenario(net, out, parcels_per_node_h=5)
    assert sorted(p.name for p in out.iterdir()) == ["config.csv", "link.csv", "node.csv", "scenario.toml"]
    with pytest.raises(InputError, match="flow_share is 1.5"):
        osm.write_scenario(net, out, flow_share=1.5)
    with pytest.raises(InputError, match="parcels_per_node_h is -1"):
        osm.write_scenario(net, out, parcels_per_node_h=-1)


# --------------------------------------------------------------------- the written scenario
def test_written_scenario_loads_with_the_derived_fields(tmp_path, net):
    from bimodal.scenario import load_scenario

    out = osm.write_scenario(net, tmp_path / "grid", parcels_per_node_h=12, flow_share=0.25)
    assert (out / "config.csv").read_text().splitlines()[1].split(",")[4] == "EPSG:4326"
    sc = load_scenario(out / "scenario.toml")
    rn = sc.network
    assert rn.n_nodes == net.n_nodes and rn.n_edges == net.n_links
    np.testing.assert_array_equal(rn.tail, net.tail)
    np.testing.assert_array_equal(rn.head, net.head)
    np.testing.assert_allclose(rn.length_km, net.length_m / 1000.0, atol=1e-6)
    np.testing.assert_allclose(rn.capacity_veh_h, net.capacity_veh_h)
    np.testing.assert_array_equal(rn.edge_class, net.road_class)  # the scenario's rule gives the same classes
    assert rn.class_names == osm.ROAD_CLASSES
    np.testing.assert_allclose(rn.nominal_flow_veh_h, 0.25 * net.capacity_veh_h)
    np.testing.assert_allclose(rn.xy, np.column_stack([net.lon, net.lat]), atol=1e-7)
    assert sc.demand_parcels_h.sum() == pytest.approx(12 * (net.n_nodes - 1))
    assert sc.budget_usd_h == pytest.approx(osm.BUDGET_USD_PER_PARCEL * 12 * 8)
    assert any(a.startswith("ASSUMPTION:") and "25 % of capacity" in a for a in sc.assumptions)


def test_readme_states_the_class_table():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    for hw, c in osm.HIGHWAY_CLASSES.items():
        row = re.search(rf"^\| `{hw}` \| (\d+) \| (\d+) \| ([\d,]+) \|", text, re.MULTILINE)
        assert row, hw
        assert (int(row.group(1)), float(row.group(2)), float(row.group(3).replace(",", ""))) == tuple(c), hw
    assert f"{osm.THREE_LANE_ABOVE_VEH_H:,.0f} veh/h" in text


def test_import_then_solve_through_the_cli(tmp_path):
    model = tmp_path / "model.json"
    model.write_text(json.dumps(test_model().to_dict()))
    out = tmp_path / "grid-network"
    r = subprocess.run([str(BIN), "import", "osm", str(GRID), "--out", str(out)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "9 nodes, 22 links" in r.stdout and "dropped 3 nodes and 3 links" in r.stdout
    assert "ASSUMPTION" in r.stdout
    r = subprocess.run([str(BIN), "solve", str(out / "scenario.toml"), "--json", "-g", "0.5", "--latency-model",
                        str(model)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert [run["status"] for run in doc["runs"]] == ["optimal", "optimal"]
    assert len(doc["runs"][0]["edges"]) == 22
    r = subprocess.run([str(BIN), "import", "osm", str(tmp_path / "nothere.osm")], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [f"error: {tmp_path / 'nothere.osm'}: no such file"]


def _readme_block(text: str, cmd: str) -> list[str]:
    """The lines the README shows under ``$ cmd`` (up to the next ``$`` line or the block's end)."""
    return text[text.index(f"$ {cmd}\n") + len(cmd) + 3:].split("```")[0].split("\n$ ")[0].splitlines()


def _printed(r) -> list[str]:
    """The table, the notes and the binding limits as a terminal shows them (stdout's table,
    stderr's notes, then stdout's limits)."""
    out = r.stdout.splitlines()
    return ([ln for ln in out if ln.startswith(("(societal", "---", "gamma"))]
            + [ln for ln in r.stderr.splitlines() if ln.startswith("note: ")]
            + [ln for ln in out if ln.startswith("binding")])


def test_readme_chain_osm_then_demand_points_then_geojson(tmp_path):
    """README "OpenStreetMap": import, solve as imported, then the TOML fragment for GeoJSON
    demand in place of [hub] and [demand] and solve --out: what the README shows, and a
    GeoJSON plan."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    (tmp_path / "tests" / "data" / "osm").mkdir(parents=True)
    (tmp_path / "tests" / "data" / "osm" / "grid.osm").write_bytes(GRID.read_bytes())
    cmd = "bimodal import osm tests/data/osm/grid.osm --out grid-network"
    r = subprocess.run([str(BIN), *cmd.split()[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert _readme_block(text, cmd) == r.stdout.splitlines()
    cmd = "bimodal solve grid-network/scenario.toml -g 0.5"
    r = subprocess.run([str(BIN), *cmd.split()[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert _readme_block(text, cmd) == _printed(r)

    intro = text.index("put in place of the `[hub]` and `[demand]` tables")
    fragment = text[text.index("```toml\n", intro) + 8:].split("```")[0]
    folder = tmp_path / "grid-network"
    (folder / "customers.geojson").write_bytes((DATA / "osm" / "customers.geojson").read_bytes())
    toml = (folder / "scenario.toml").read_text()
    toml, n = re.subn(r"\[hub\]\n[^\[]*\[demand\]\n[^\[]*", fragment + "\n", toml)
    assert n == 1
    (folder / "scenario.toml").write_text(toml)
    cmd = "bimodal solve grid-network/scenario.toml -g 0.5 --out grid-plans"
    r = subprocess.run([str(BIN), *cmd.split()[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert _readme_block(text, cmd) == _printed(r)
    doc = json.loads((tmp_path / "grid-plans" / "grid_g0.5_drones.geojson").read_text())
    kinds = [f["properties"]["kind"] for f in doc["features"]]
    assert kinds.count("edge") == 22 and kinds.count("node") == 9 and kinds.count("hub") == 1
    assert all(f["geometry"]["coordinates"] for f in doc["features"])
    demand = {f["properties"]["node"]: f["properties"]["demand_parcels_h"]
              for f in doc["features"] if f["properties"]["kind"] == "node"}
    assert sum(demand.values()) == pytest.approx(80.0) and demand[1] == 0.0


def test_scenario_header_points_at_demand_files(tmp_path):
    """The written scenario says how to give demand from a file (points or a per-node CSV)."""
    out = tmp_path / "g"
    osm.write_scenario(osm.read_osm(GRID), out)
    head = (out / "scenario.toml").read_text()
    assert 'rule = "points"' in head and 'rule = "per-node", file = "demand.csv"' in head
    assert "parcels_h = {" not in head  # not the inline table that does not scale to a city
