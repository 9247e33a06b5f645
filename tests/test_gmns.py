"""GMNS in and out (issue 12, item 3): read node.csv + link.csv into a scenario network,
write a plan as GMNS with its results as link and node fields, and read it back."""

from __future__ import annotations

import copy
import csv
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from bimodal import gmns, plan
from bimodal.errors import InputError
from bimodal.scenario import load_scenario, scenario_from_dict

DATA = Path(__file__).resolve().parent / "data" / "gmns"


def _read_csv(p: Path) -> list[dict[str, str]]:
    with open(p, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


# ------------------------------------------------------------------------------ reading
def test_read_gmns_tables():
    raw = gmns.read_gmns(DATA / "node.csv", DATA / "link.csv", name="sq")
    # dir_flag 0 rows become two links (the reverse right after), dir_flag -1 is reversed
    pairs = list(zip(raw.init_node.tolist(), raw.term_node.tolist()))
    assert pairs == [(1, 2), (1, 2), (2, 3), (3, 2), (3, 4), (1, 4), (4, 1), (4, 5), (5, 4), (3, 5)]
    # capacity = per-lane capacity x lanes
    assert raw.capacity.tolist() == [3600, 900, 1200, 1200, 5400, 1000, 1000, 900, 900, 900]
    # free-flow time = length / free_speed where no vdf_fftt; defaults alpha 0.15, beta 4
    assert raw.free_flow_time[1] == pytest.approx(1100 / 30)
    assert raw.b[4] == 0.2 and raw.b[1] == 0.15 and raw.power[1] == 4.0
    assert raw.flow.tolist() == [1200, 300, 500, 500, 2000, 400, 400, 50, 50, 50]  # ref_volume
    assert raw.node_ids.tolist() == [1, 2, 3, 4, 5] and raw.node_xy[2].tolist() == [501000.0, 5801000.0]
    assert gmns.centroids(DATA / "node.csv").tolist() == [5]


def test_gmns_scenario_keeps_parallel_links_and_units():
    sc = load_scenario(DATA / "scenario.toml")
    net = sc.network
    assert net.n_edges == 10 and (net.tail[0], net.head[0]) == (net.tail[1], net.head[1])  # parallel, both kept
    np.testing.assert_allclose(net.length_km[:3], [1.0, 1.1, 1.0])
    assert net.edge_class.tolist() == [1, 0, 0, 0, 1, 0, 0, 0, 0, 0]  # 3,600 and 5,400 veh/h > 3,000
    assert net.through.tolist() == [True, True, True, True, False]  # node_type centroid
    assert sc.coord_epsg == 32633 and sc.coord_unit_km == 0.001
    np.testing.assert_allclose(sc.drone_distance_km[[1, 2]], [1.0, 2 ** 0.5])


def test_gmns_parallel_links_through_the_pipeline(model):
    """The parallel pair 1->2 are two edges in the plan: flows, latencies, tables, GMNS out."""
    sc = load_scenario(DATA / "scenario.toml")
    p = plan(sc, model, gamma=1.0, drones=False)
    rows = p.edge_table()
    assert len(rows) == 10 and (rows[0]["from"], rows[0]["to"]) == (rows[1]["from"], rows[1]["to"]) == (1, 2)
    assert rows[0]["latency_min"] != rows[1]["latency_min"]  # different roads, different latencies
    assert p.verification.ok


@pytest.mark.parametrize("table, text, match", [
    ("link", "from_node_id,to_node_id\n1,2\n", r"link.csv:1: GMNS link file lacks column\(s\) length"),
    ("link", "from_node_id,to_node_id,length\n1,x,3\n", r"link.csv:2: to_node_id 'x' is not an integer"),
    ("link", "from_node_id,to_node_id,length\n1,2,-3\n", r"link.csv:2: length -3.0 is negative"),
    ("link", "from_node_id,to_node_id,length,dir_flag\n1,2,3,2\n", r"link.csv:2: dir_flag 2 \(expected 1, -1 or 0\)"),
    ("link", "from_node_id,to_node_id,length\n1,9,3\n", r"link.csv:2: link 1->9 uses node 9, which is not in"),
    ("link", "from_node_id,to_node_id,length\n", r"link.csv: no link rows"),
    ("node", "node_id,x_coord,y_coord\n1,0,0\n2,1,0\n1,2,2\n", r"node.csv:4: duplicate node 1"),
    ("node", "node_id,x_coord\n1,0\n", r"node.csv:1: GMNS node file lacks column\(s\) y_coord"),
    ("node", "node_id,x_coord,y_coord\n1,0,inf\n2,1,0\n", r"node.csv:2: y_coord 'inf' is not a number"),
])
def test_read_gmns_errors(tmp_path, table, text, match):
    (tmp_path / "node.csv").write_text("node_id,x_coord,y_coord\n1,0,0\n2,1,0\n")
    (tmp_path / "link.csv").write_text("from_node_id,to_node_id,length\n1,2,3\n")
    (tmp_path / f"{table}.csv").write_text(text)
    with pytest.raises(InputError, match=match):
        gmns.read_gmns(tmp_path / "node.csv", tmp_path / "link.csv")


def _big_gmns(tmp_path: Path, n: int, special: dict[int, str] | None = None) -> tuple[Path, Path]:
    """A chain of n links with a name and a quoted WKT geometry in every 7th row, empty
    capacities in every 11th, a blank line; ``special``: row index -> replacement row."""
    rows = []
    for i in range(n):
        geometry = f'"LINESTRING ({i} 0, {i + 1} 0)"' if i % 7 == 0 else ""
        cap = "" if i % 11 == 0 else f"{1000 + i}"
        rows.append(f"{i + 1},{i + 2},street {i},{0.1 + i / 9:.6g},{cap},{1 + i % 2},{geometry}")
    for i, r in (special or {}).items():
        rows[i] = r
    rows.insert(n // 3, "")
    link = tmp_path / "link.csv"
    link.write_text("from_node_id,to_node_id,name,length,capacity,lanes,geometry\n" + "\n".join(rows) + "\n")
    node = tmp_path / "node.csv"
    node.write_text("node_id,x_coord,y_coord,node_type\n"
                    + "".join(f"{v},{v * 0.5},0,{'centroid' if v % 5 == 0 else ''}\n" for v in range(1, n + 2)))
    return node, link


def test_blocks_read_as_the_csv_module_reads_them(tmp_path, monkeypatch):
    """Blocks read by numpy give the very tables of the csv path: quotes, empty cells, a
    blank line and CRLF (those blocks go row by row), many blocks."""
    node, link = _big_gmns(tmp_path, 3000)
    monkeypatch.setattr(gmns, "_BLOCK_BYTES", 2048)
    used = []
    real = gmns._fast_block
    monkeypatch.setattr(gmns, "_fast_block", lambda *a: used.append(real(*a)) or used[-1])
    fast, fast_cent = gmns.read_gmns(node, link), gmns.centroids(node)
    link.write_bytes(link.read_bytes().replace(b"\n", b"\r\n"))
    fast_crlf = gmns.read_gmns(node, link)
    assert any(u is not None for u in used) and any(u is None for u in used)  # both paths ran
    monkeypatch.setattr(gmns, "_fast_block", lambda *a: None)
    slow, slow_cent = gmns.read_gmns(node, link), gmns.centroids(node)
    for f in ("init_node", "term_node", "capacity", "length", "free_flow_time", "node_ids", "node_xy"):
        np.testing.assert_array_equal(getattr(fast, f), getattr(slow, f), err_msg=f)
        np.testing.assert_array_equal(getattr(fast_crlf, f), getattr(slow, f), err_msg=f)
    np.testing.assert_array_equal(fast_cent, slow_cent)
    assert slow.init_node.size == 3000 and np.isnan(slow.capacity[0]) and slow.capacity[1] == 2 * 1001
    assert slow_cent.size == 3001 // 5


@pytest.mark.parametrize("row, message", [
    ("2001,2002,x,1e,5,1,", r"link.csv:2002: length '1e' is not a number"),
    ("2001,2002.5,x,1,5,1,", r"link.csv:2002: to_node_id '2002.5' is not an integer"),
    ("2001,2002,x,inf,5,1,", r"link.csv:2002: length 'inf' is not a number"),
    ("2001,2002,x,,5,1,", r"link.csv:2002: length '' is not a number"),
    ("2001,2002,x,-1,5,1,", r"link.csv:2002: length -1.0 is negative"),
])
def test_a_bad_cell_deep_in_a_block_is_named_by_its_line(tmp_path, monkeypatch, row, message):
    node, link = _big_gmns(tmp_path, 3000, {2000: row})
    monkeypatch.setattr(gmns, "_BLOCK_BYTES", 4096)
    with pytest.raises(InputError, match=message):
        gmns.read_gmns(node, link)


def test_gmns_without_node_file(tmp_path):
    doc = tomllib.loads((DATA / "scenario.toml").read_text())
    doc["network"]["files"] = {"link": str(DATA / "link.csv")}
    del doc["network"]["coordinates"]
    sc = scenario_from_dict(doc, source="x", base_dir=tmp_path)
    assert sc.network.xy is None and sc.drones_unavailable and sc.network.n_edges == 10


# ------------------------------------------------------------------------------ writing and reading back
def _sioux_round_trip_doc(folder: Path, written) -> dict:
    doc = tomllib.loads(resources.files("bimodal").joinpath("scenarios", "sioux-falls.toml").read_text())
    nodes = _read_csv(folder / "node.csv")
    doc["network"] = {
        "kind": "gmns", "files": {"node": str(folder / "node.csv"), "link": str(folder / "link.csv")},
        "coordinates": {"system": "lonlat"}, "length": {"rule": "column", "unit": "m"},
        "road_class": doc["network"]["road_class"], "nominal_flow": {"rule": "best-known-flow"},
    }
    doc["demand"] = {"rule": "per-node", "parcels_h": {r["node_id"]: float(r["demand_parcels_h"]) for r in nodes}}
    return doc


def test_plan_as_gmns_round_trip(tmp_path, networks_dir, model):
    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    p = plan(sc, model, gamma=0.5, drones=True, formulation="link")
    folder = gmns.write_gmns(p, tmp_path)
    assert folder == tmp_path / "sioux-falls_g0.5_drones_gmns"
    links, nodes = _read_csv(folder / "link.csv"), _read_csv(folder / "node.csv")
    assert len(links) == 76 and len(nodes) == 24
    assert set(gmns.LINK_RESULT_FIELDS) <= set(links[0]) and set(gmns.NODE_RESULT_FIELDS) <= set(nodes[0])
    x = np.array([float(r["truck_flow_veh_h"]) for r in links])
    np.testing.assert_array_equal(x, p.x_veh_h)
    assert [float(r["drone_parcels_h"]) for r in nodes] == pytest.approx(p.drone_parcels_h.tolist(), abs=0)
    assert [r["hub"] for r in nodes].count("1") == 1 and nodes[9]["hub"] == "1"  # node 10
    # read back as a scenario network: the same network, the same plan
    back = scenario_from_dict(_sioux_round_trip_doc(folder, p), source="back")
    a, b = sc.network, back.network
    np.testing.assert_array_equal(b.node_ids, a.node_ids)
    np.testing.assert_array_equal(b.tail, a.tail)
    np.testing.assert_array_equal(b.head, a.head)
    np.testing.assert_array_equal(b.edge_class, a.edge_class)
    np.testing.assert_array_equal(b.nominal_flow_veh_h, a.nominal_flow_veh_h)
    np.testing.assert_allclose(b.length_km, a.length_km, rtol=1e-15)
    np.testing.assert_array_equal(b.xy, a.xy)
    np.testing.assert_allclose(back.drone_distance_km, sc.drone_distance_km, rtol=1e-15)
    q = plan(back, model, gamma=0.5, drones=True, formulation="link")
    for k in ("objective_h", "societal_latency_h", "parcel_latency_h", "operational_cost_usd_h", "drone_share"):
        assert getattr(q.metrics, k) == pytest.approx(getattr(p.metrics, k), rel=1e-9), k


def test_solve_out_writes_gmns_that_reads_back_as_the_same_network(tmp_path, networks_dir, model):
    """``bimodal solve --out DIR``: every run's ``<stem>_gmns/`` inside DIR, read back with the
    GMNS reader, is the plan's network, with the plan's results as fields."""
    import json

    from bimodal.cli import main
    from bimodal.results import Plan

    mf = tmp_path / "model.json"
    mf.write_text(json.dumps(model.to_dict()))
    out = tmp_path / "out"
    assert main(["solve", "sioux-falls", "--latency-model", str(mf), "-g", "0.5", "--formulation", "link",
                 "--out", str(out), "--data-dir", str(networks_dir)]) == 0
    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    folders = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert folders == ["sioux-falls_g0.5_drones_gmns", "sioux-falls_g0.5_nodrones_gmns"]
    for name in folders:
        folder = out / name
        assert sorted(p.name for p in folder.iterdir()) == ["config.csv", "link.csv", "node.csv"]
        assert _read_csv(folder / "config.csv") == [{"dataset_name": "sioux-falls", "short_length": "m",
                                                     "long_length": "km", "crs": "EPSG:4326", "currency": "USD"}]
        p = Plan.read(out / f"{name.removesuffix('_gmns')}.json", data_dir=networks_dir)
        links, nodes = _read_csv(folder / "link.csv"), _read_csv(folder / "node.csv")
        np.testing.assert_array_equal([float(r["truck_flow_veh_h"]) for r in links], p.x_veh_h)
        np.testing.assert_array_equal([float(r["drone_parcels_h"]) for r in nodes], p.drone_parcels_h)
        raw = gmns.read_gmns(folder / "node.csv", folder / "link.csv")
        np.testing.assert_array_equal(raw.node_ids, sc.network.node_ids)
        np.testing.assert_array_equal(raw.node_xy, sc.network.xy)
        back = scenario_from_dict(_sioux_round_trip_doc(folder, p), source="back").network
        a = sc.network
        for k in ("node_ids", "tail", "head", "edge_class", "nominal_flow_veh_h", "capacity_veh_h", "through"):
            np.testing.assert_array_equal(getattr(back, k), getattr(a, k), err_msg=k)
        np.testing.assert_allclose(back.length_km, a.length_km, rtol=1e-15)
    assert not [p for p in tmp_path.rglob(".*")]  # no staging folders left, inside or next to DIR


def test_write_gmns_replaces_the_folder_whole(tmp_path, networks_dir, model):
    sc = load_scenario("example")
    p = plan(sc, model, gamma=1.0, drones=False)
    folder = gmns.write_gmns(p, tmp_path, folder="out")
    (folder / "stale.txt").write_text("old")
    gmns.write_gmns(p, tmp_path, folder="out")
    assert sorted(f.name for f in folder.iterdir()) == ["config.csv", "link.csv", "node.csv"]
    assert _read_csv(folder / "config.csv")[0]["crs"] == ""  # planar, no EPSG code: not on the earth
    links = _read_csv(folder / "link.csv")
    assert links[0]["capacity"] == "" or float(links[0]["capacity"]) > 0
    assert [r["node_type"] for r in _read_csv(folder / "node.csv")].count("centroid") == int((~sc.network.through).sum())


def test_write_gmns_states_an_epsg_crs(tmp_path, model):
    sc = load_scenario(DATA / "scenario.toml")  # UTM 33N, epsg = 32633
    folder = gmns.write_gmns(plan(sc, model, gamma=1.0, drones=False), tmp_path)
    config = _read_csv(folder / "config.csv")
    assert len(config) == 1 and config[0]["crs"] == "EPSG:32633" and config[0]["short_length"] == "m"


def test_write_gmns_of_a_network_without_coordinates(tmp_path, model):
    doc = tomllib.loads((DATA / "scenario.toml").read_text())
    doc["network"]["files"] = {"link": str(DATA / "link.csv")}
    del doc["network"]["coordinates"]
    sc = scenario_from_dict(doc, source="x", base_dir=tmp_path)
    p = plan(sc, model, gamma=1.0, drones=False)
    folder = gmns.write_gmns(p, tmp_path)
    nodes = _read_csv(folder / "node.csv")
    assert {r["x_coord"] for r in nodes} == {""}
    raw = gmns.read_gmns(folder / "node.csv", folder / "link.csv")
    assert raw.node_xy is None and raw.n_links == 10
    doc2 = copy.deepcopy(doc)
    doc2["network"]["files"] = {"node": str(folder / "node.csv"), "link": str(folder / "link.csv")}
    doc2["network"]["nominal_flow"] = {"rule": "best-known-flow"}
    back = scenario_from_dict(doc2, source="y")
    np.testing.assert_array_equal(back.network.nominal_flow_veh_h, sc.network.nominal_flow_veh_h)


def test_gmns_demand_by_zone(tmp_path, monkeypatch):
    """A GMNS demand.csv (o_zone_id, d_zone_id, volume) onto the zones' nodes by node.zone_id,
    assigned by the user-equilibrium rule."""
    pytest.importorskip("aequilibrae")
    monkeypatch.setenv("BIMODAL_CACHE", str(tmp_path / "cache"))
    nodes = (DATA / "node.csv").read_text().splitlines()
    zone = {"1": "101", "5": "100", "2": "102", "3": "102"}  # zone 102 has two nodes, 3 its centroid
    out = [nodes[0] + ",zone_id"]
    for ln in nodes[1:]:
        nid = ln.split(",")[0]
        if nid == "3":
            ln = ln.replace(",,", ",centroid,", 1)
        out.append(ln + "," + zone.get(nid, ""))
    (tmp_path / "node.csv").write_text("\n".join(out) + "\n")
    (tmp_path / "link.csv").write_text((DATA / "link.csv").read_text())
    (tmp_path / "demand.csv").write_text("o_zone_id,d_zone_id,volume\n101,100,500\n101,102,100\n")
    from bimodal import assignment

    t = assignment.read_trips(tmp_path / "demand.csv")
    assert t.by_zone and gmns.zone_nodes(tmp_path / "node.csv") == {101: 1, 100: 5, 102: 3}
    mapped = gmns.trips_to_nodes(t, tmp_path / "node.csv")
    assert not mapped.by_zone and mapped.origin.tolist() == [1, 1] and mapped.destination.tolist() == [5, 3]
    doc = tomllib.loads((DATA / "scenario.toml").read_text())
    doc["network"]["files"]["trips"] = "demand.csv"
    doc["network"]["nominal_flow"] = {"rule": "user-equilibrium", "relative_gap": 1e-6}
    sc = scenario_from_dict(doc, source="x", base_dir=tmp_path)
    net = sc.network
    out_of_1 = net.nominal_flow_veh_h[net.tail == net.index_of(1)].sum()
    assert out_of_1 == pytest.approx(600.0, rel=1e-6)  # every trip leaves node 1
    into_5 = net.nominal_flow_veh_h[net.head == net.index_of(5)].sum()
    assert into_5 == pytest.approx(500.0, rel=1e-6)
    (tmp_path / "demand.csv").write_text("o_zone_id,d_zone_id,volume\n101,999,5\n")
    with pytest.raises(InputError, match="zone 999 has no node in"):
        scenario_from_dict(doc, source="x", base_dir=tmp_path)
    (tmp_path / "node.csv").write_text("\n".join(x.replace(",centroid,", ",,") for x in out) + "\n")
    with pytest.raises(InputError, match=r"zone 102 has nodes \[2, 3\]; mark the one that stands for it"):
        gmns.zone_nodes(tmp_path / "node.csv")


# ------------------------------------------------------------------------------ the files' bytes
def _old_gmns_texts(p) -> dict[str, str]:
    """node.csv and link.csv as write_gmns wrote them row by row (a dict per row, csv.DictWriter):
    the reference for the column writer."""
    import io

    def dict_csv(rows):
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: (int(v) if isinstance(v, (bool, np.bool_)) else repr(v) if isinstance(v, float) else v)
                        for k, v in r.items()})
        return buf.getvalue()

    net = p.scenario.network
    cap = net.capacity_veh_h
    links = []
    for e, r in enumerate(p.edge_table()):
        row = {"link_id": e + 1, "from_node_id": r["from"], "to_node_id": r["to"], "dir_flag": 1,
               "length": float(net.length_km[e] * 1000.0), "lanes": 1,
               "capacity": float(cap[e]) if cap is not None else "", "link_type": int(net.edge_class[e]) + 1,
               "road_class": r["class"]}
        row.update({k: r[k] for k in gmns.LINK_RESULT_FIELDS if k in r})
        links.append(row)
    nodes = []
    for v, r in enumerate(p.node_table()):
        row = {"node_id": r["node"]}
        if net.xy is not None:
            row["x_coord"], row["y_coord"] = float(net.xy[v, 0]), float(net.xy[v, 1])
        else:
            row["x_coord"] = row["y_coord"] = ""
        row["node_type"] = "" if net.through[v] else "centroid"
        row.update({k: r[k] for k in gmns.NODE_RESULT_FIELDS})
        nodes.append(row)
    return {"link.csv": dict_csv(links), "node.csv": dict_csv(nodes)}


@pytest.mark.parametrize("name", ["example", "sioux-falls", "sioux-falls-hubs", "gmns-utm", "gmns-no-xy"])
def test_write_gmns_writes_the_row_writers_bytes(name, tmp_path, networks_dir, model):
    if name == "gmns-utm":
        sc = load_scenario(DATA / "scenario.toml")
    elif name == "gmns-no-xy":
        doc = tomllib.loads((DATA / "scenario.toml").read_text())
        doc["network"]["files"] = {"link": str(DATA / "link.csv")}
        del doc["network"]["coordinates"]
        sc = scenario_from_dict(doc, source="x", base_dir=tmp_path)
    else:
        sc = load_scenario(name, data_dir=networks_dir)
    p = plan(sc, model, gamma=0.5, drones=not sc.drones_unavailable)
    folder = gmns.write_gmns(p, tmp_path)
    for file, text in _old_gmns_texts(p).items():
        assert (folder / file).read_bytes() == text.encode("utf-8"), file
