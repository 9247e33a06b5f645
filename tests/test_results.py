"""Results: metrics recomputed independently, tables, exports, plots."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bimodal.planner import plan
from bimodal.metrics import compute_metrics, edge_latency_h
from bimodal.scenario import load_scenario

from conftest import test_model


@pytest.fixture(scope="module")
def sioux_plans():
    sc = load_scenario("sioux-falls")
    return {(g, d): plan(sc, test_model(), gamma=g, drones=d) for g in (0.0, 1.0) for d in (False, True)}


@pytest.mark.parametrize("key", [(0.0, False), (0.0, True), (1.0, False), (1.0, True)])
def test_metrics_recomputed_from_path_flows(sioux_plans, key):
    """LR = m sum_p f_p sum_{e in p} l_e, LA, LS and C written out independently of compute_metrics."""
    p = sioux_plans[key]
    sc = p.scenario
    net = sc.network
    lat = p.weights[:, 0] + p.weights[:, 1] * p.x_veh_h + p.weights[:, 2] * (
        p.x_veh_h + net.nominal_flow_veh_h)
    pf = p.path_flows
    LR = sc.parcels_per_truck * sum(f * lat[pf.paths.edges_of(i)].sum() for i, f in enumerate(pf.flow_veh_h))
    d = sc.demand_parcels_h
    truck_parcels = np.zeros(net.n_nodes)
    np.add.at(truck_parcels, pf.paths.end_node, sc.parcels_per_truck * pf.flow_veh_h)
    LA = sum((d[v] - truck_parcels[v]) * sc.drone_distance_km[v] / sc.drone_speed_km_h for v in range(net.n_nodes))
    L = (LR + LA) / d.sum()
    LS = sum(net.nominal_flow_veh_h[e] * lat[e] for e in range(net.n_edges)) / 81000.0
    cost = 30.0 * truck_parcels.sum() / 125 + 0.5 * (d.sum() - truck_parcels.sum())
    mt = p.metrics
    assert mt.parcel_latency_h == pytest.approx(L, rel=1e-6)
    assert mt.societal_latency_h == pytest.approx(LS, rel=1e-9)
    assert mt.operational_cost_usd_h == pytest.approx(cost, rel=1e-6)
    assert cost <= 50000 * (1 + 1e-6)
    # and the solver's own objective agrees with J recomputed from x and y
    assert p.qp_objective_h == pytest.approx(mt.objective_h, rel=1e-6)
    if not key[1]:
        np.testing.assert_allclose(truck_parcels[d > 0], d[d > 0], rtol=1e-6)


def test_metrics_change_when_flows_change(sioux_plans):
    p = sioux_plans[(1.0, True)]
    x2 = p.x_veh_h * 1.1
    m2 = compute_metrics(p.scenario, p.weights, x2, p.y_trucks_h, gamma=1.0)
    assert m2.societal_latency_h > p.metrics.societal_latency_h


def test_tables_and_exports(sioux_plans, tmp_path):
    p = sioux_plans[(1.0, True)]
    edges = p.edge_table()
    assert len(edges) == 76
    e0 = edges[0]
    assert {"from", "to", "truck_flow_veh_h", "nominal_flow_veh_h", "latency_min", "latency_increase_pct"} <= set(e0)
    lat = edge_latency_h(p.weights, p.x_veh_h, p.scenario.network.nominal_flow_veh_h) * 60
    np.testing.assert_allclose([r["latency_min"] for r in edges], lat)
    assert all(r["latency_increase_pct"] >= -1e-9 for r in edges)
    nodes = p.node_table()
    assert sum(r["truck_parcels_h"] + r["drone_parcels_h"] for r in nodes) == pytest.approx(115000)
    files = p.write(tmp_path)
    doc = json.loads(files["json"].read_text())
    assert doc["parcel_latency_min"] == pytest.approx(p.metrics.parcel_latency_min)
    assert files["edges"].read_text().count("\n") == 77
    paths = p.path_table()
    assert sum(r["flow_trucks_h"] for r in paths) == pytest.approx(p.y_trucks_h.sum(), rel=1e-6)
    assert all(r["path"][0] == 10 for r in paths)
    text = p.summary()
    assert "societal latency" in text and "parcel latency" in text


def test_plot_is_a_real_image(sioux_plans, tmp_path):
    from bimodal.plotting import plot_plan, save_figure

    ax = plot_plan(sioux_plans[(0.0, True)])
    out = save_figure(ax.figure, tmp_path / "plan.png")
    import matplotlib.image as mpimg

    img = mpimg.imread(out)
    assert img.shape[0] > 200 and img.shape[1] > 200
    assert img[..., :3].std() > 0.05  # not a blank canvas


# ---------------------------------------------------------------------- written and read back
def _same_plan(a, b):
    assert a.gamma == b.gamma and a.drones == b.drones and a.formulation == b.formulation
    assert a.n_paths == b.n_paths and a.strategy == b.strategy and a.solver == b.solver
    np.testing.assert_array_equal(a.x_veh_h, b.x_veh_h)
    np.testing.assert_array_equal(a.y_trucks_h, b.y_trucks_h)
    for k, v in a.metrics.to_dict().items():
        assert getattr(b.metrics, k) == pytest.approx(v, rel=1e-12, abs=1e-15), k
    assert a.edge_table() == b.edge_table()
    assert a.node_table() == b.node_table()
    assert a.path_table() == b.path_table()
    assert b.verification.ok and a.solver_runs == b.solver_runs


@pytest.mark.parametrize("key", [(0.0, False), (1.0, True)])
def test_plan_written_is_read_back_without_solving(sioux_plans, key, tmp_path):
    from bimodal.results import PLAN_SCHEMA, Plan

    p = sioux_plans[key]
    files = p.write(tmp_path)
    doc = json.loads(files["json"].read_text())
    assert doc["schema"] == PLAN_SCHEMA == "bimodal.plan/1"
    back = Plan.read(files["json"])
    _same_plan(p, back)
    assert back.summary().splitlines()[:6] == p.summary().splitlines()[:6]


def test_link_plan_with_budget_override_round_trips(tmp_path):
    from bimodal.results import Plan

    sc = load_scenario("example")
    p = plan(sc, test_model(), gamma=0.5, drones=True, formulation="link", budget_usd_h=sc.budget_usd_h * 2)
    back = Plan.read(p.write(tmp_path)["json"])
    _same_plan(p, back)
    assert back.scenario.budget_usd_h == sc.budget_usd_h * 2


def test_plan_read_refuses_other_files_and_other_scenarios(sioux_plans, tmp_path):
    from bimodal.errors import InputError
    from bimodal.results import Plan

    path = sioux_plans[(1.0, True)].write(tmp_path)["json"]
    doc = json.loads(path.read_text())
    bad = tmp_path / "bad.json"
    for broken, words in [
        ({**doc, "schema": "bimodal.plan/0"}, "schema"),
        ({**doc, "metrics": {**doc["metrics"], "parcel_latency_h": 1.0}}, "parcel_latency_h"),
        ({**doc, "x_veh_h": doc["x_veh_h"][:-1]}, "edge flows"),
        ({k: v for k, v in doc.items() if k != "paths"}, "malformed"),
    ]:
        bad.write_text(json.dumps(broken))
        with pytest.raises(InputError, match=words):
            Plan.read(bad)
    bad.write_text("{not json")
    with pytest.raises(InputError, match="cannot read plan JSON"):
        Plan.read(bad)
    with pytest.raises(InputError, match="fingerprint"):
        Plan.read(path, scenario=load_scenario("sioux-falls-length-column"))


def test_written_files_get_the_umask(sioux_plans, tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        files = sioux_plans[(1.0, True)].write(tmp_path / "out")
    finally:
        os.umask(old)
    assert {stat.S_IMODE(f.stat().st_mode) for f in files.values()} == {0o644}


def test_reading_a_plan_loads_no_solver(sioux_plans, tmp_path):
    """A fresh process reads a plan and uses its tables without importing a solver or strategy."""
    import subprocess
    import sys

    path = sioux_plans[(1.0, True)].write(tmp_path)["json"]
    code = ("import sys; from bimodal.results import Plan; p = Plan.read(sys.argv[1]); p.edge_table(); "
            "p.summary(); bad = [m for m in sys.modules if m.startswith(('bimodal.solvers', 'bimodal.strategies', "
            "'bimodal.planner', 'clarabel', 'osqp', 'highspy'))]; assert not bad, bad; print(p.verification.ok)")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"


def test_hub_plan_without_any_drone_edge_has_tables(networks_dir):
    """Both hubs inside the no-fly zone: no drone edge at all, the tables still build."""
    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir).with_hubs([9, 15])  # nodes 10 and 16
    assert sc.ops.drone_edges.n_edges == 0
    p = plan(sc, test_model(), gamma=0.5)
    assert {r["drone_parcels_h"] for r in p.node_table()} == {0.0}
    assert [r["hub"] for r in p.hub_table()] == [10, 16] and p.hub_table()[0]["drone_parcels_h"] == 0.0


def test_fingerprint_sees_the_operations(networks_dir):
    from bimodal.results import scenario_fingerprint

    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    assert scenario_fingerprint(sc) != scenario_fingerprint(sc.with_hubs([9, 1, 12]))
    assert scenario_fingerprint(sc) == scenario_fingerprint(load_scenario("sioux-falls-hubs", data_dir=networks_dir))


# ---------------------------------------------------------------------------- Parquet, paths not decomposed
def test_edge_table_rows_are_the_edge_columns_as_python_values(sioux_plans):
    p = sioux_plans[(1.0, True)]
    cols, rows = p.edge_columns(), p.edge_table()
    net = p.scenario.network
    assert list(rows[0]) == ["from", "to", "class", "length_km", "truck_flow_veh_h", "nominal_flow_veh_h",
                             "latency_min", "latency_increase_pct", "outside_fit_domain"]
    e = int(np.argmax(p.x_veh_h))
    r = rows[e]
    assert (r["from"], r["to"]) == (int(net.node_ids[net.tail[e]]), int(net.node_ids[net.head[e]]))
    assert type(r["from"]) is int and type(r["class"]) is str and type(r["outside_fit_domain"]) is bool
    assert r["truck_flow_veh_h"] == float(p.x_veh_h[e]) and r["class"] == net.class_names[net.edge_class[e]]
    np.testing.assert_array_equal([x["latency_min"] for x in rows], cols["latency_min"])


@pytest.mark.parametrize("key", [(0.0, False), (1.0, True)])
def test_parquet_plan_is_read_back_exactly(sioux_plans, key, tmp_path):
    from bimodal.results import Plan
    from bimodal import columnar

    p = sioux_plans[key]
    files = p.write(tmp_path, format="parquet")
    assert {files["edges"].suffix, files["nodes"].suffix, files["paths"].suffix} == {".parquet"}
    assert not list(tmp_path.glob("*_edges.csv"))
    doc = json.loads(files["json"].read_text())
    assert "x_veh_h" not in doc and "edges" not in doc and doc["arrays"]["edges"] == files["edges"].name
    back = Plan.read(files["json"])
    _same_plan(p, back)
    t = columnar.read_table(files["paths"], ("flow_trucks_h", "from", "to", "edges"))
    indptr, e = t["edges"]
    net = p.scenario.network
    top = p.path_table()[0]["path"]  # node numbers of the busiest path, from the edge rows
    k = int(np.argmax(t["flow_trucks_h"]))
    assert [int(net.node_ids[net.tail[e[indptr[k]]]])] + net.node_ids[net.head[e[indptr[k]:indptr[k + 1]]]].tolist() \
        == top and (t["from"][k], t["to"][k]) == (top[0], top[-1])
    assert columnar.read_table(files["edges"], ("class",))["class"].tolist() == [r["class"] for r in p.edge_table()]


def test_a_bad_format_is_refused_naming_the_parameter(sioux_plans, tmp_path):
    from bimodal.errors import InputError

    with pytest.raises(InputError, match="format is 'xlsx', expected one of csv, parquet") as err:
        sioux_plans[(1.0, True)].write(tmp_path, format="xlsx")
    assert err.value.parameter == "format" and not list(tmp_path.iterdir())


def test_a_plan_without_paths_says_so_and_writes_and_reads_without_them(tmp_path):
    from bimodal.errors import InputError
    from bimodal.results import Plan

    sc = load_scenario("sioux-falls")
    full = plan(sc, test_model(), gamma=0.5, drones=True, formulation="link")
    none = plan(sc, test_model(), gamma=0.5, drones=True, formulation="link", decompose="none")
    lazy = plan(sc, test_model(), gamma=0.5, drones=True, formulation="link", decompose="lazy")
    assert full.paths_decomposed and not none.paths_decomposed and not lazy.paths_decomposed
    assert none.metrics.objective_h == pytest.approx(full.metrics.objective_h, rel=1e-7)
    assert "truck paths used  not decomposed (decompose 'none')" in none.summary()
    with pytest.raises(InputError, match="truck paths were not decomposed") as err:
        none.path_table()
    assert err.value.parameter == "decompose"
    # one hub: the hubs table's served nodes come from the arrivals
    served = {int(v) for v in none.hub_table()[0]["nodes_by_truck"].split()}
    ids = sc.network.node_ids
    assert served == {int(ids[v]) for v in np.flatnonzero(none.y_trucks_h > 0)}
    for fmt in ("csv", "parquet"):
        files = none.write(tmp_path / fmt, format=fmt)
        assert "paths" not in files and not list((tmp_path / fmt).glob("*_paths.*"))
        back = Plan.read(files["json"])
        np.testing.assert_array_equal(back.x_veh_h, none.x_veh_h)
        assert not back.paths_decomposed and back.metrics.objective_h == none.metrics.objective_h
        with pytest.raises(InputError, match="not decomposed"):
            back.path_table()
    assert lazy.path_table() and lazy.paths_decomposed  # decomposed on that first use
    assert sum(r["flow_trucks_h"] for r in lazy.path_table()) == pytest.approx(lazy.y_trucks_h.sum(), rel=1e-6)


def test_several_hubs_without_paths_refuse_the_served_by_lists(networks_dir):
    from bimodal.errors import InputError

    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    p = plan(sc, test_model(), gamma=0.5, decompose="none")
    assert p.verification.ok and not p.paths_decomposed
    with pytest.raises(InputError, match="not decomposed"):
        p.node_table()
    lazy, full = plan(sc, test_model(), gamma=0.5, decompose="lazy"), plan(sc, test_model(), gamma=0.5)
    hubs = [(r["truck_hubs"], r["drone_hubs"]) for r in full.node_table()]
    assert [(r["truck_hubs"], r["drone_hubs"]) for r in lazy.node_table()] == hubs and lazy.paths_decomposed


@pytest.mark.parametrize("latency", ["per-type", "paper", "max-of-planes", "per-type-edge-stop",
                                     "max-of-planes-edge-stop"])
def test_plans_keep_the_latency_they_charged(latency, tmp_path):
    # a model carrying every kind; the plan read back recomputes its metrics with the same planes
    import dataclasses

    from bimodal.latency import LatencyModel
    from bimodal.results import Plan

    base = test_model()
    classes = {n: dataclasses.replace(c, w_truck=tuple(1.5 * v for v in c.w), w_car=c.w,
                                      planes=(c.w, (0.0, 2 * c.w[1], 2 * c.w[2])))
               for n, c in base.classes.items()}
    model = LatencyModel(classes=classes, provenance={"source": "test"}).with_latency(latency)
    p = plan(load_scenario("example"), model, gamma=0.5, drones=True, formulation="link")
    back = Plan.read(p.write(tmp_path)["json"])  # refuses metrics its flows do not give
    assert back.latency_model.latency.value == latency
    assert back.metrics == p.metrics


def test_a_plan_with_several_hubs_round_trips_through_parquet(networks_dir, tmp_path):
    from bimodal.results import Plan

    p = plan(load_scenario("sioux-falls-hubs", data_dir=networks_dir), test_model(), gamma=0.5)
    back = Plan.read(p.write(tmp_path, format="parquet")["json"], data_dir=networks_dir)
    np.testing.assert_array_equal(back.drone_flow_parcels_h, p.drone_flow_parcels_h)
    assert back.hub_table() == p.hub_table() and back.node_table() == p.node_table()
    assert back.path_table() == p.path_table() and back.verification.ok


# ---------------------------------------------------------------------------- the files' bytes: columns vs rows
def _old_node_rows(p):
    """The node table as Plan.node_table built it before the columns (kept here as the reference)."""
    from bimodal.metrics import MIN_PER_H

    sc = p.scenario
    tp, dp = p.truck_parcels_h, p.drone_parcels_h
    if sc.is_paper_case:
        lat = sc.drone_latency_h
        return [{"node": int(sc.network.node_ids[v]), "hub": v == sc.hub,
                 "demand_parcels_h": float(sc.demand_parcels_h[v]), "truck_parcels_h": float(tp[v]), "drone_parcels_h": float(dp[v]),
                 "drone_latency_min": float(lat[v] * MIN_PER_H)} for v in range(sc.network.n_nodes)]
    ids = sc.network.node_ids
    by_truck, by_drone = p._served_by()
    hubs = set(sc.ops.hubs.node.tolist())
    de = sc.ops.drone_edges
    a = p.drone_flow_parcels_h if p.drone_flow_parcels_h is not None else np.zeros(de.n_edges)
    lat = np.bincount(de.node, weights=a * de.latency_h, minlength=sc.network.n_nodes).astype(float)
    mean_lat = np.divide(lat, dp, out=np.zeros_like(lat), where=dp > 0)
    return [{"node": int(ids[v]), "hub": v in hubs, "demand_parcels_h": float(sc.demand_parcels_h[v]),
             "truck_parcels_h": float(tp[v]), "drone_parcels_h": float(dp[v]),
             "drone_latency_min": float(mean_lat[v] * MIN_PER_H),
             "truck_hubs": " ".join(str(int(ids[h])) for h in sorted(by_truck.get(v, ()))),
             "drone_hubs": " ".join(str(int(ids[h])) for h in sorted(by_drone.get(v, ())))}
            for v in range(sc.network.n_nodes)]


def _old_files(p) -> dict[str, bytes]:
    """The CSV files and the JSON document as Plan.write wrote them row by row (csv.DictWriter, indent=1)."""
    import csv
    import io

    def dict_csv(rows):
        buf = io.StringIO()
        if rows:
            w = csv.DictWriter(buf, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        return buf.getvalue().encode("utf-8")

    cols = p.edge_columns()
    edges = [dict(zip(cols, row)) for row in zip(*(c.tolist() for c in cols.values()))]
    nodes = _old_node_rows(p)
    doc = p.to_document()
    doc["edges"] = [{k: r[k] for k in ("from", "to", "truck_flow_veh_h", "nominal_flow_veh_h", "latency_min")}
                    for r in edges]
    doc["nodes"] = [{k: r[k] for k in ("node", "demand_parcels_h", "truck_parcels_h", "drone_parcels_h")}
                    for r in nodes]
    paths = [{"path": "-".join(map(str, r["path"])), "flow_trucks_h": r["flow_trucks_h"]} for r in p.path_table()]
    return {"edges": dict_csv(edges), "nodes": dict_csv(nodes), "paths": dict_csv(paths),
            "json": (json.dumps(doc, indent=1) + "\n").encode("utf-8")}


@pytest.mark.parametrize("name", ["example", "sioux-falls", "sioux-falls-hubs"])
def test_written_tables_are_the_row_writers_bytes(name, networks_dir, tmp_path):
    from bimodal.results import Plan

    p = plan(load_scenario(name, data_dir=networks_dir), test_model(), gamma=0.5)
    old = _old_files(p)
    files = p.write(tmp_path)
    for key in ("edges", "nodes", "paths"):
        assert files[key].read_bytes() == old[key], key
    assert p.node_table() == json.loads(json.dumps(_old_node_rows(p)))  # the same Python values
    # the same document (its text re-dumped alike: NaN != NaN as floats)
    new_doc = json.loads(files["json"].read_text())
    assert json.dumps(new_doc, indent=1) + "\n" == old["json"].decode()
    back = Plan.read(files["json"], data_dir=networks_dir)
    assert back.node_table() == p.node_table() and back.path_table() == p.path_table()


def test_json_keeps_small_keys_one_a_line_and_each_big_array_on_one(tmp_path):
    from bimodal.results import JSON_ONE_LINE_ITEMS

    p = plan(load_scenario("sioux-falls"), test_model(), gamma=0.5)
    text = p.write(tmp_path)["json"].read_text()
    lines = text.splitlines()
    assert lines[0] == "{" and lines[1] == ' "schema": "bimodal.plan/1",' and lines[-1] == "}"
    assert ' "gamma": 0.5,' in lines and '  "societal_latency_h": ' in text  # metrics indented as before
    for key in ("edges", "x_veh_h"):  # 76 edges
        (line,) = [ln for ln in lines if ln.startswith(f' "{key}": [')]
        assert len(json.loads(line.split(": ", 1)[1].rstrip(","))) > JSON_ONE_LINE_ITEMS
    assert ' "y_trucks_h": [' in lines  # 24 nodes: one a line, as before
    assert json.loads(text) == json.loads(json.dumps(p.to_document()))


def test_plan_read_reads_the_old_indented_json_and_the_new(tmp_path):
    from bimodal.results import Plan

    p = plan(load_scenario("sioux-falls"), test_model(), gamma=0.5)
    new = p.write(tmp_path / "new")["json"]
    old = tmp_path / "old" / new.name
    old.parent.mkdir()
    old.write_text(json.dumps(p.to_document(), indent=1) + "\n")  # as written before
    assert new.read_text() != old.read_text()
    for path in (old, new):
        back = Plan.read(path)
        np.testing.assert_array_equal(back.x_veh_h, p.x_veh_h)
        assert back.metrics == p.metrics and back.path_table() == p.path_table()


def test_json_text_puts_long_lists_on_one_line_at_any_depth():
    from bimodal.results import JSON_ONE_LINE_ITEMS, _json_text

    long = list(range(JSON_ONE_LINE_ITEMS + 1))
    doc = {"a": 1, "paths": {"edges": [long, [1]], "flow": [0.5] * len(long), "r": float("nan")},
           "short": [1, 2], "k\"ey": {"x": None}}
    text = _json_text(doc)
    assert text.splitlines() == [
        "{", ' "a": 1,', ' "paths": {', '  "edges": [', "   [", *[f"    {v}," for v in long[:-1]], f"    {long[-1]}",
        "   ],", "   [", "    1", "   ]", "  ],", '  "flow": ' + json.dumps([0.5] * len(long)) + ",", '  "r": NaN',
        " },", ' "short": [', "  1,", "  2", " ],", ' "k\\"ey": {', '  "x": null', " }", "}"]
    assert json.dumps(json.loads(text)) == json.dumps(doc)
    assert _json_text({"x": [1, 2]}) == json.dumps({"x": [1, 2]}, indent=1)  # nothing long: as before


def test_json_of_columns_from_their_csv_text_is_jsons():
    from bimodal.fileio import csv_cells
    from bimodal.results import JSON_ONE_LINE_ITEMS, _list_json, _records, _records_json

    n = JSON_ONE_LINE_ITEMS + 3
    rng = np.random.default_rng(5)
    cols = {"a": np.arange(n, dtype=np.int64) - 5, "b": rng.random(n) * 1e3,
            "c": np.r_[np.nan, np.inf, -np.inf, -0.0, 1e-300, 0.1, 1e22, rng.random(n - 7)]}
    cells = {k: csv_cells(v) for k, v in cols.items()}
    text = _records_json(cols, cells, ("a", "c", "b"))
    assert isinstance(text, str) and text == json.dumps(_records(cols, ("a", "c", "b")))
    for k in cols:
        assert _list_json(cols[k], cells[k]) == json.dumps(cols[k].tolist())
    short = {k: v[:JSON_ONE_LINE_ITEMS] for k, v in cols.items()}  # short: the records (laid out one a line)
    assert _records_json(short, {k: c[:JSON_ONE_LINE_ITEMS] for k, c in cells.items()}, ("a",)) == \
        _records(short, ("a",))


def test_a_larger_network_writes_the_row_writers_bytes(networks_dir, tmp_path):
    """Anaheim (416 nodes, 914 edges): the node records too come from the CSV's text."""
    p = plan(load_scenario("anaheim", data_dir=networks_dir), test_model(), gamma=0.5)
    old = _old_files(p)
    files = p.write(tmp_path)
    for key in ("edges", "nodes", "paths"):
        assert files[key].read_bytes() == old[key], key
    text = files["json"].read_text()
    assert json.dumps(json.loads(text), indent=1) + "\n" == old["json"].decode()
    assert ' "nodes": [{"node": ' in text and ' "edges": [{"from": ' in text
