"""Scenarios: every validation branch of bimodal.scenario, the built-ins, frozenness.

Broken inputs are the good files of tests/data/scenario/ with one thing changed, written
to ``tmp_path`` as TOML and read with :func:`load_scenario`: each error must be an
InputError whose message names the file, the field and the offending value.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bimodal import tntp
from bimodal.errors import InputError
from bimodal.network import great_circle_km, thaw
from bimodal.scenario import Scenario, builtin_scenarios, load_scenario, scenario_from_dict

from conftest import to_toml

DATA = Path(__file__).resolve().parent / "data" / "scenario"
KNOWN_BUILTINS = ("anaheim", "chicago-regional", "chicago-sketch", "example", "sioux-falls", "sioux-falls-length-column")
BUILTINS = tuple(builtin_scenarios())  # every shipped file is checked, including ones added later


def base(name: str) -> dict:
    return tomllib.loads((DATA / f"{name}.toml").read_text(encoding="utf-8"))


def write(tmp_path: Path, data: dict, name: str = "case") -> Path:
    p = tmp_path / f"{name}.toml"
    text = to_toml(data)
    same = lambda x: json.dumps(x, sort_keys=True)  # noqa: E731 - NaN == NaN, key order aside
    assert same(tomllib.loads(text)) == same(data)  # the writer is faithful
    p.write_text(text, encoding="utf-8")
    return p


def load_broken(tmp_path: Path, data: dict, match: str) -> str:
    """Write ``data`` next to the tiny TNTP files' copies and load it: an InputError naming the file."""
    for f in DATA.glob("tiny_*.tntp.txt"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    p = write(tmp_path, data)
    with pytest.raises(InputError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert re.search(match, msg), f"{match!r} not in {msg!r}"
    assert str(p) in msg, f"the message does not name the file: {msg!r}"
    return msg


# ------------------------------------------------------------------------------ good files
def test_good_inline_file():
    sc = load_scenario(DATA / "good_inline.toml")
    net = sc.network
    assert (sc.name, sc.title) == ("tiny", "A 4-node inline network")
    assert sc.source == str(DATA / "good_inline.toml")
    assert net.node_ids.tolist() == [1, 2, 3, 4] and net.through.tolist() == [True, True, False, True]
    assert net.class_names == ("two-lane", "three-lane")
    assert net.tail.tolist() == [0, 1, 0] and net.head.tolist() == [1, 2, 3]
    assert net.edge_class.tolist() == [0, 1, 0]
    np.testing.assert_array_equal(net.length_km, [5.0, 1.5, 1.0])
    np.testing.assert_array_equal(net.nominal_flow_veh_h, [100.0, 200.0, 300.0])
    np.testing.assert_array_equal(net.xy, [[0, 0], [3, 4], [0, 1], [1, 0]])
    assert sc.hub == 0
    np.testing.assert_array_equal(sc.demand_parcels_h, [0, 10, 20.5, 0])
    np.testing.assert_allclose(sc.drone_distance_km, [0, 5, 1, 1])
    np.testing.assert_allclose(sc.drone_latency_h, [0, 0.2, 0.04, 0.04])
    assert sc.total_demand_parcels_h == 30.5 and sc.destinations.tolist() == [1, 2]
    assert (sc.parcels_per_truck, sc.truck_cost_usd_h, sc.drone_cost_usd_h, sc.budget_usd_h) == (125, 30, 0.5, 1000)
    assert sc.drone_speed_km_h == 25.0 and sc.beta_veh_h == 600.0
    assert sc.gammas == (0.0, 1.0) and sc.formulation == "link" and sc.max_path_edges == 3 and sc.k_shortest is None
    assert thaw(sc.settings) == base("good_inline")


def test_good_tntp_file():
    sc = load_scenario(DATA / "good_tntp.toml")
    net = sc.network
    assert net.node_ids.tolist() == [1, 2, 3, 4] and net.through.tolist() == [False, False, True, True]
    np.testing.assert_allclose(net.length_km, [1, 1, math.sqrt(2), math.sqrt(20), math.sqrt(20)])
    assert net.class_names == ("two-lane", "three-lane") and net.edge_class.tolist() == [0, 0, 1, 0, 0]
    np.testing.assert_array_equal(net.nominal_flow_veh_h, [200, 220, 440, 260, 280])
    np.testing.assert_array_equal(net.capacity_veh_h, [1000, 1000, 4000, 1000, 1000])
    np.testing.assert_array_equal(sc.demand_parcels_h, [50, 50, 0, 0])
    assert sc.hub == 2  # node 3: 1.80 km from the centroid (1.5, 2) km; node 4 is 2.06 km away
    np.testing.assert_allclose(sc.drone_distance_km, [1, math.sqrt(18), 0, math.sqrt(2)])
    assert sc.beta_veh_h == 1400.0
    assert sc.gammas == (0.0, 0.5, 1.0) and sc.formulation == "path" and sc.max_path_edges == 8  # [solve] defaults


def test_tntp_variants(tmp_path):
    for f in DATA.glob("tiny_*.tntp.txt"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    d = base("good_tntp")
    # lengths from the length column, in miles; flows as a share of beta by flow/capacity
    d["network"]["length"] = {"rule": "column", "unit": "mi"}
    d["network"]["nominal_flow"] = {"rule": "flow-capacity-ratio", "beta_veh_h": 1000}
    d["network"]["first_thru_node"] = 1
    d["hub"] = {"node": 4}
    d["demand"] = {"rule": "uniform", "parcels_h": 5, "destinations": "through"}
    d["solve"] = {"beta_veh_h": 123.0, "k_shortest": 2, "gammas": [0.5]}
    sc = load_scenario(write(tmp_path, d))
    net = sc.network
    np.testing.assert_allclose(net.length_km, np.array([1.5, 1.5, 0.5, 2.0, 2.0]) * 1.609344)
    ratio = np.array([100, 110, 220, 130, 140]) / np.array([1000, 1000, 4000, 1000, 1000])
    np.testing.assert_allclose(net.nominal_flow_veh_h, 1000 * ratio / ratio.sum())
    assert net.through.all()
    assert sc.hub == 3 and sc.demand_parcels_h.tolist() == [5, 5, 5, 0]  # the hub gets none
    assert sc.beta_veh_h == 123.0 and sc.k_shortest == 2 and sc.gammas == (0.5,)
    # lon/lat coordinates: great-circle lengths and drone distances; a floor on short links
    d = base("good_tntp")
    d["network"]["files"]["node"] = "tiny_node_lonlat.tntp.txt"
    d["network"]["coordinates"] = {"system": "lonlat"}
    d["network"]["length"] = {"rule": "coordinates", "min_km": 2.0}
    sc = load_scenario(write(tmp_path, d, "lonlat"))
    gc_13 = float(great_circle_km(10.0, 50.0, 10.0, 50.01))
    assert gc_13 < 2.0
    np.testing.assert_allclose(sc.network.length_km[:3], 2.0)  # 1->3, 3->1, 3->4 are under 2 km
    assert sc.network.length_km[3] == pytest.approx(float(great_circle_km(10.01, 50.0, 10.0, 50.1)))
    np.testing.assert_allclose(sc.drone_distance_km[sc.hub], 0.0)
    assert sc.drone_distance_km[0] == pytest.approx(float(great_circle_km(*np.r_[[10.0, 50.0], sc.network.xy[sc.hub]])))


def test_inline_defaults_and_rules(tmp_path):
    d = base("good_inline")
    del d["solve"]
    del d["network"]["classes"]
    d["hub"] = {"rule": "nearest-demand-centroid"}
    d["demand"] = {"rule": "per-node", "parcels_h": {"2": 10, "3": 20.5}}
    sc = load_scenario(write(tmp_path, d))
    assert sc.gammas == (0.0, 0.5, 1.0) and sc.formulation == "path" and sc.max_path_edges == 8
    assert sc.network.class_names == ("two-lane", "three-lane")
    # centroid (10 (3, 4) + 20.5 (0, 1)) / 30.5 = (0.98, 1.98) km: node 4 at (1, 0) is nearest
    assert int(sc.network.node_ids[sc.hub]) == 4
    d["demand"] = {"rule": "uniform", "parcels_h": 7, "destinations": "zones"}
    d["hub"] = {"node": 1}
    sc = load_scenario(write(tmp_path, d))
    assert sc.demand_parcels_h.tolist() == [0, 0, 7, 0]
    d["demand"] = {"rule": "uniform", "parcels_h": 7}  # destinations = "all": every node but the hub
    assert load_scenario(write(tmp_path, d)).demand_parcels_h.tolist() == [0, 7, 7, 7]


# ------------------------------------------------------------------------------ broken files
def _set(path: str, value):
    """A change: set ``a.b[2].c`` to ``value`` (``DELETE`` removes it)."""
    def change(d):
        *head, last = re.findall(r"[^.\[\]]+", path)
        node = d
        for k in head:
            node = node[int(k)] if k.isdigit() else node[k]
        key = int(last) if last.isdigit() else last
        if value is DELETE:
            del node[key]
        elif isinstance(key, int) and key == len(node):
            node.append(copy.deepcopy(value))
        else:
            node[key] = copy.deepcopy(value)
    return change


DELETE = object()
NO_THROUGH = [{"id": i, "x_km": float(i), "y_km": 0.0, "through": False} for i in (1, 2, 3, 4)]

INLINE_CASES = [
    # top level
    ("name", DELETE, r"missing field 'name'"),
    ("name", 5, r"field 'name' is 5, expected str"),
    ("title", 3, r"field 'title' is 3, expected str"),
    ("network", DELETE, r"missing table \[network\]"),
    ("network", 5, r"\[network\] must be a table"),
    ("network.kind", "osm", r"field 'network.kind' is 'osm', expected one of inline, tntp"),
    ("network.kind", DELETE, r"missing field 'network.kind'"),
    # inline network
    ("network.nodes", DELETE, r"missing field 'network.nodes'"),
    ("network.nodes", 5, r"field 'network.nodes' is 5, expected list"),
    ("network.nodes", [], r"field 'network.nodes' is empty; expected at least one node"),
    ("network.edges", DELETE, r"missing field 'network.edges'"),
    ("network.classes", "two-lane", r"field 'network.classes' is 'two-lane', expected list"),
    ("network.classes", [1, 2], r"field 'network.classes' is \[1, 2\], expected a list of distinct class names"),
    ("network.classes", ["a", "a"], r"field 'network.classes' is \['a', 'a'\], expected a list of distinct"),
    ("network.nodes[0]", 5, r"\[network.nodes\[0\]\] must be a table"),
    ("network.nodes[1].id", "2", r"field 'network.nodes\[1\].id' is '2', expected int"),
    ("network.nodes[4]", {"id": 2, "x_km": 9.0, "y_km": 9.0}, r"network 'tiny': node ids must be unique"),
    ("network.nodes[1].x_km", DELETE, r"missing field 'network.nodes\[1\].x_km'"),
    ("network.nodes[1].y_km", True, r"field 'network.nodes\[1\].y_km' is True, expected float"),
    ("network.nodes[1].x_km", math.inf, r"field 'network.nodes\[1\].x_km' is inf, expected a finite number"),
    ("network.nodes[2].through", "no", r"field 'network.nodes\[2\].through' is 'no', expected bool"),
    ("network.edges[0]", [1, 2], r"\[network.edges\[0\]\] must be a table"),
    ("network.edges[0].from", DELETE, r"missing field 'network.edges\[0\].from'"),
    ("network.edges[1].from", 9, r"field 'network.edges\[1\].from' names node 9, which is not in network.nodes"),
    ("network.edges[0].to", 99, r"field 'network.edges\[0\].to' names node 99, which is not in network.nodes"),
    ("network.edges[0].to", 1, r"network 'tiny': edge 1->1 is a self-loop"),
    ("network.edges[1].class", "dirt", r"field 'network.edges\[1\].class' is 'dirt', expected one of two-lane, three"),
    ("network.edges[1].class", 2, r"field 'network.edges\[1\].class' is 2, expected str"),
    ("network.edges[0].length_km", "5", r"field 'network.edges\[0\].length_km' is '5', expected float"),
    ("network.edges[0].length_km", 0, r"network 'tiny': edge 1->2 has length 0.0 km, expected > 0"),
    ("network.edges[2].length_km", math.nan, r"field 'network.edges\[2\].length_km' is nan, expected a finite"),
    ("network.edges[0].nominal_flow_veh_h", -1,
     r"field 'network.edges\[0\].nominal_flow_veh_h' is -1.0, expected >= 0.0"),
    # hub
    ("hub", DELETE, r"missing table \[hub\]"),
    ("hub.node", 7, r"field 'hub.node' is 7, which is not a node of network 'tiny'"),
    ("hub.node", "1", r"field 'hub.node' is '1', expected int"),
    ("hub", {}, r"missing field 'hub.rule'"),
    ("hub", {"rule": "center"}, r"field 'hub.rule' is 'center', expected one of nearest-demand-centroid"),
    # demand
    ("demand", DELETE, r"missing table \[demand\]"),
    ("demand.rule", "poisson", r"field 'demand.rule' is 'poisson', expected one of uniform, per-node"),
    ("demand.parcels_h", 5, r"field 'demand.parcels_h' is 5, expected dict"),
    ("demand.parcels_h", {"x": 1}, r"field 'demand.parcels_h': key 'x' is not a node number"),
    ("demand.parcels_h", {"9": 1}, r"field 'demand.parcels_h': node 9 is not in network 'tiny'"),
    ("demand.parcels_h", {"2": -1}, r"field 'demand.parcels_h': node 2 has demand -1, expected a number >= 0"),
    ("demand.parcels_h", {"2": "ten"}, r"field 'demand.parcels_h': node 2 has demand 'ten', expected a number"),
    ("demand.parcels_h", {"2": True}, r"field 'demand.parcels_h': node 2 has demand True, expected a number"),
    ("demand.parcels_h", {"2": math.nan}, r"field 'demand.parcels_h': node 2 has demand nan, expected a number >= 0"),
    ("demand.parcels_h", {"3": math.inf}, r"field 'demand.parcels_h': node 3 has demand inf, expected a number >= 0"),
    ("demand.parcels_h", {"2": 0}, r"scenario 'tiny': total demand is 0 parcels/h"),
    ("demand.parcels_h", {"2": 1, "02": 2}, r"field 'demand.parcels_h': node 2 is given twice \('2' and '02'\)"),
    ("demand", {"rule": "uniform"}, r"missing field 'demand.parcels_h'"),
    ("demand", {"rule": "uniform", "parcels_h": -1}, r"field 'demand.parcels_h' is -1.0, expected >= 0.0"),
    ("demand", {"rule": "uniform", "parcels_h": 1, "destinations": "some"},
     r"field 'demand.destinations' is 'some', expected one of all, zones, through"),
    ("demand", {"rule": "uniform", "parcels_h": 0}, r"scenario 'tiny': total demand is 0 parcels/h"),
    # costs and drone
    ("costs", DELETE, r"missing table \[costs\]"),
    ("costs.truck_usd_h", DELETE, r"missing field 'costs.truck_usd_h'"),
    ("costs.drone_usd_h", "cheap", r"field 'costs.drone_usd_h' is 'cheap', expected float"),
    ("costs.parcels_per_truck", 0, r"scenario 'tiny': parcels_per_truck is 0.0, expected a number > 0"),
    ("costs.budget_usd_h", -5, r"scenario 'tiny': budget_usd_h is -5.0, expected a number >= 0"),
    ("costs.truck_usd_h", -1, r"scenario 'tiny': truck_cost_usd_h is -1.0, expected a number >= 0"),
    ("drone", DELETE, r"missing table \[drone\]"),
    ("drone.speed_km_h", 0, r"scenario 'tiny': drone_speed_km_h is 0.0, expected a number > 0"),
    # solve
    ("solve", 5, r"\[solve\] must be a table"),
    ("solve.gammas", 0.5, r"field 'solve.gammas' is 0.5, expected list"),
    ("solve.gammas", [0, 2], r"field 'solve.gammas' is \[0, 2\], expected a non-empty list of numbers in \[0, 1\]"),
    ("solve.gammas", [], r"field 'solve.gammas' is \[\], expected a non-empty list"),
    ("solve.gammas", ["a"], r"field 'solve.gammas' is \['a'\], expected a non-empty list"),
    ("solve.gammas", [True], r"field 'solve.gammas' is \[True\], expected a non-empty list"),
    ("solve.formulation", "tree", r"field 'solve.formulation' is 'tree', expected one of link, path"),
    ("solve.max_path_edges", 0, r"scenario 'tiny': max_path_edges is 0, expected an integer >= 1"),
    ("solve.max_path_edges", 2.5, r"field 'solve.max_path_edges' is 2.5, expected int"),
    ("solve.k_shortest", 0, r"scenario 'tiny': k_shortest is 0, expected an integer >= 1"),
    ("solve.beta_veh_h", -1, r"field 'solve.beta_veh_h' is -1.0, expected >= 0.0"),
    ("solve.beta_veh_h", 0, r"scenario 'tiny': beta_veh_h is 0.0, expected a number > 0"),
]


@pytest.mark.parametrize("path, value, match", INLINE_CASES, ids=[f"{c[0]}={c[1]!r:.20}" for c in INLINE_CASES])
def test_broken_inline(tmp_path, path, value, match):
    d = base("good_inline")
    _set(path, value)(d)
    load_broken(tmp_path, d, match)


def test_hub_rule_needs_a_through_node_and_demand(tmp_path):
    d = base("good_inline")
    d["network"]["nodes"] = NO_THROUGH
    d["hub"] = {"rule": "nearest-demand-centroid"}
    load_broken(tmp_path, d, r"field 'hub.rule': network 'tiny' has no through node to put the hub on")
    d = base("good_inline")
    d["hub"] = {"rule": "nearest-demand-centroid"}
    d["demand"]["parcels_h"] = {"2": 0}
    load_broken(tmp_path, d, r"field 'hub.rule': the demand is 0 everywhere, so it has no centroid")


TNTP_CASES = [
    ("network.files", DELETE, r"missing table \[network.files\]"),
    ("network.files.net", DELETE, r"missing field 'network.files.net'"),
    ("network.files.net", 3, r"field 'network.files.net' is 3, expected str"),
    ("network.files.node", DELETE, r"network 'tiny-tntp' needs node coordinates \(a node file\) for drone distances"),
    ("network.files.flow", DELETE, r"network 'tiny-tntp': the nominal-flow rule needs best-known flows for every link"),
    ("network.coordinates", DELETE, r"missing table \[network.coordinates\]"),
    ("network.coordinates.system", "utm", r"field 'network.coordinates.system' is 'utm', expected one of lonlat, planar"),
    ("network.coordinates.unit", "yd", r"field 'network.coordinates.unit' is 'yd', expected one of km, m, mi, ft"),
    ("network.length", DELETE, r"missing table \[network.length\]"),
    ("network.length.rule", "guess", r"field 'network.length.rule' is 'guess', expected one of coordinates, column"),
    ("network.length.min_km", -1, r"field 'network.length.min_km' is -1.0, expected >= 0.0"),
    ("network.length", {"rule": "column"}, r"missing field 'network.length.unit'"),
    ("network.length", {"rule": "column", "unit": "furlong"}, r"field 'network.length.unit' is 'furlong', expected"),
    ("network.road_class", DELETE, r"missing table \[network.road_class\]"),
    ("network.road_class.rule", "lanes", r"field 'network.road_class.rule' is 'lanes', expected one of capacity-thr"),
    ("network.road_class.threshold_veh_h", DELETE, r"missing field 'network.road_class.threshold_veh_h'"),
    ("network.road_class.below", 2, r"field 'network.road_class.below' is 2, expected str"),
    ("network.nominal_flow", DELETE, r"missing table \[network.nominal_flow\]"),
    ("network.nominal_flow.rule", "zero", r"field 'network.nominal_flow.rule' is 'zero', expected one of flow-capa"),
    ("network.nominal_flow.scale", -1, r"field 'network.nominal_flow.scale' is -1.0, expected >= 0.0"),
    ("network.nominal_flow", {"rule": "flow-capacity-ratio"}, r"missing field 'network.nominal_flow.beta_veh_h'"),
    ("network.nominal_flow", {"rule": "flow-capacity-ratio", "beta_veh_h": -3},
     r"field 'network.nominal_flow.beta_veh_h' is -3.0, expected >= 0.0"),
    ("network.first_thru_node", "3", r"field 'network.first_thru_node' is '3', expected int"),
    ("network.dataset", "nowhere", r"field 'network.dataset': unknown dataset 'nowhere' \(expected one of .*sioux"),
    ("network.dataset", 7, r"field 'network.dataset' is 7, expected str"),
]


@pytest.mark.parametrize("path, value, match", TNTP_CASES, ids=[f"{c[0]}={c[1]!r:.20}" for c in TNTP_CASES])
def test_broken_tntp(tmp_path, path, value, match):
    d = base("good_tntp")
    _set(path, value)(d)
    load_broken(tmp_path, d, match)


def test_broken_tntp_flows(tmp_path):
    d = base("good_tntp")
    d["network"]["files"]["flow"] = "tiny_flow_partial.tntp.txt"  # link 2->4 has no flow
    with pytest.warns(UserWarning):
        load_broken(tmp_path, d, r"the nominal-flow rule needs best-known flows for every link")
    d = base("good_tntp")
    d["network"]["files"]["flow"] = "tiny_flow_zero.tntp.txt"
    d["network"]["nominal_flow"] = {"rule": "flow-capacity-ratio", "beta_veh_h": 1000}
    load_broken(tmp_path, d, r"the flow-capacity-ratio rule needs a positive flow on a link of positive capacity")
    # the TNTP readers name the TNTP file that is wrong
    d = base("good_tntp")
    d["network"]["files"]["net"] = "missing_net.tntp"
    for f in DATA.glob("tiny_*.tntp.txt"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    with pytest.raises(InputError, match="missing_net.tntp"):
        load_scenario(write(tmp_path, d))


def test_link_end_missing_from_the_node_file(tmp_path, monkeypatch):
    # load_tntp refuses this itself; the scenario layer checks again for readers that do not
    real = tntp.load_tntp

    def without_node_4(*args, **kwargs):
        raw = real(*args, **kwargs)
        keep = raw.node_ids != 4
        return SimpleNamespace(**{f: getattr(raw, f) for f in ("init_node", "term_node", "length", "capacity",
                                                                 "flow", "first_thru_node")},
                               node_ids=raw.node_ids[keep], node_xy=raw.node_xy[keep])

    monkeypatch.setattr(tntp, "load_tntp", without_node_4)
    load_broken(tmp_path, base("good_tntp"), r"link end node 4 is not in the node file")


# ------------------------------------------------------------------------------ reading files
def test_no_such_scenario(tmp_path):
    with pytest.raises(InputError, match=r"^nonesuch: no such scenario file or built-in scenario \(built-ins: "
                                         r"anaheim, .*chicago-regional-hubs, chicago-regional, .*sioux-falls") as info:
        load_scenario("nonesuch")
    assert "example" in str(info.value)
    for p in (tmp_path / "missing.toml", tmp_path):
        with pytest.raises(InputError, match=f"^{re.escape(str(p))}: no such scenario file"):
            load_scenario(p)


def test_not_toml():
    with pytest.raises(InputError, match=rf"^{re.escape(str(DATA / 'not_toml.toml'))}: not valid TOML \(.*line 2"):
        load_scenario(DATA / "not_toml.toml")


def test_not_utf8(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes('name = "Zürich"\n'.encode("latin-1"))
    with pytest.raises(InputError, match=rf"^{re.escape(str(p))}: not UTF-8 text \(byte 9: "):
        load_scenario(p)


def test_unreadable(tmp_path, monkeypatch):
    p = write(tmp_path, base("good_inline"))

    def refuse(self, *a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "read_text", refuse)
    with pytest.raises(InputError, match=rf"^{re.escape(str(p))}: cannot read scenario \(Permission denied\)"):
        load_scenario(p)


def test_relative_files_resolve_next_to_the_scenario(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the folder of the TNTP files
    assert load_scenario(DATA / "good_tntp.toml").network.n_edges == 5
    d = base("good_tntp")
    for role in ("net", "node", "flow"):
        d["network"]["files"][role] = str(DATA / d["network"]["files"][role])  # absolute paths
    assert load_scenario(write(tmp_path, d)).network.n_edges == 5


def test_scenario_from_dict_names_its_source():
    d = base("good_inline")
    d["costs"]["budget_usd_h"] = -1.0
    with pytest.raises(InputError, match=r"^doc: scenario 'tiny': budget_usd_h is -1.0"):
        scenario_from_dict(d, source="doc")
    with pytest.raises(InputError, match=r"^<scenario>: missing field 'name'"):
        scenario_from_dict({})
    with pytest.raises(InputError, match=r"must be a table"):
        scenario_from_dict([1, 2])


# ------------------------------------------------------------------------------ Scenario itself
@pytest.fixture
def tiny() -> Scenario:
    return load_scenario(DATA / "good_inline.toml")


@pytest.mark.parametrize("changes, match", [
    (dict(demand_parcels_h=np.zeros(3)), r"demand_parcels_h has shape \(3,\), expected \(4,\)"),
    (dict(drone_distance_km=np.zeros((4, 1))), r"drone_distance_km has shape \(4, 1\), expected \(4,\)"),
    (dict(hub=4), r"hub index 4 outside the network's 4 nodes"),
    (dict(hub=-1), r"hub index -1 outside the network's 4 nodes"),
    (dict(demand_parcels_h=np.array([0, 1, -2, 0.0])), r"demand of node 3 is -2.0 parcels/h, expected >= 0"),
    (dict(demand_parcels_h=np.array([0, np.inf, 1, 0])), r"demand of node 2 is inf parcels/h, expected >= 0"),
    (dict(demand_parcels_h=np.array([3, 1, 1, 0.0])), r"the hub \(node 1\) has demand 3, expected 0"),
    (dict(demand_parcels_h=np.zeros(4)), r"total demand is 0 parcels/h; at least one destination needs demand"),
    (dict(drone_distance_km=np.array([0, -1, 1, 1.0])), r"drone distances must be finite and >= 0 km"),
    (dict(drone_distance_km=np.array([0, np.nan, 1, 1.0])), r"drone distances must be finite and >= 0 km"),
    (dict(parcels_per_truck=0.0), r"parcels_per_truck is 0.0, expected a number > 0"),
    (dict(drone_speed_km_h=math.nan), r"drone_speed_km_h is nan, expected a number > 0"),
    (dict(beta_veh_h=np.float64(-1.0)), r"beta_veh_h is -1.0, expected a number > 0"),
    (dict(beta_veh_h="many"), r"beta_veh_h is 'many', expected a number > 0"),
    (dict(truck_cost_usd_h=-1.0), r"truck_cost_usd_h is -1.0, expected a number >= 0"),
    (dict(drone_cost_usd_h=math.inf), r"drone_cost_usd_h is inf, expected a number >= 0"),
    (dict(budget_usd_h=math.nan), r"budget_usd_h is nan, expected a number >= 0"),
    (dict(gammas=(0.0, 1.5)), r"gamma 1.5 outside \[0, 1\]"),
    (dict(gammas=(-0.1,)), r"gamma -0.1 outside \[0, 1\]"),
    (dict(gammas=(math.nan,)), r"gamma nan outside \[0, 1\]"),
    (dict(gammas=("half",)), r"gamma 'half' outside \[0, 1\]"),
    (dict(gammas=()), r"no gammas; expected at least one weight in \[0, 1\]"),
    (dict(formulation="tree"), r"formulation 'tree', expected one of \('link', 'path'\)"),
    (dict(max_path_edges=0), r"max_path_edges is 0, expected an integer >= 1"),
    (dict(k_shortest=0), r"k_shortest is 0, expected an integer >= 1"),
])
def test_scenario_validation(tiny, changes, match):
    with pytest.raises(InputError, match=r"^scenario 'tiny': " + match):
        tiny.replace(**changes)


def test_scenario_is_frozen(tiny):
    with pytest.raises(dataclasses.FrozenInstanceError):
        tiny.hub = 1
    for a in (tiny.demand_parcels_h, tiny.drone_distance_km):
        assert not a.flags.writeable
        with pytest.raises(ValueError):
            a[1] = 5.0
    assert isinstance(tiny.gammas, tuple)


def test_scenario_copies_the_callers_arrays(tiny):
    d = np.array([0.0, 1.0, 2.0, 3.0])
    dist = np.array([0.0, 1.0, 1.0, 1.0])
    sc = tiny.replace(demand_parcels_h=d, drone_distance_km=dist)
    assert d.flags.writeable and dist.flags.writeable
    d[1] = -5.0
    dist[1] = 9.0
    assert sc.demand_parcels_h[1] == 1.0 and sc.drone_distance_km[1] == 1.0


def test_replace_validates_again_and_keeps_the_rest(tiny):
    sc = tiny.replace(budget_usd_h=5.0, gammas=[0, 1 / 2])
    assert sc.budget_usd_h == 5.0 and sc.gammas == (0.0, 0.5)
    assert sc.network is tiny.network and sc.hub == tiny.hub
    assert tiny.budget_usd_h == 1000.0


# ------------------------------------------------------------------------------ built-ins
def test_builtin_names_and_titles():
    names = builtin_scenarios()
    assert set(KNOWN_BUILTINS) <= set(names)
    assert all(names.values())  # every built-in has a title


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_loads(name, networks_dir):
    sc = load_scenario(name, data_dir=networks_dir)
    net = sc.network
    assert sc.name == name and sc.source == f"builtin:{name}" and sc.title == builtin_scenarios()[name]
    assert sc.demand_parcels_h[sc.hub] == 0 and sc.total_demand_parcels_h > 0
    assert net.through[sc.hub] or net.n_nodes == 4
    assert sc.drone_distance_km[sc.hub] == 0 and np.all(sc.drone_distance_km >= 0)
    assert np.all(net.length_km > 0) and np.all(net.nominal_flow_veh_h >= 0)
    assert set(net.class_names) == {"two-lane", "three-lane"}
    assert sc.formulation in ("link", "path") and all(0 <= g <= 1 for g in sc.gammas)
    assert sc.settings["name"] == name
    # frozen all the way down
    for a in (sc.demand_parcels_h, sc.drone_distance_km, net.tail, net.head, net.length_km, net.nominal_flow_veh_h,
              net.edge_class, net.through, net.node_ids, net.xy):
        assert a is None or not a.flags.writeable  # (xy is None for a network without coordinates)


def test_builtin_sizes(networks_dir):
    sizes = {n: (s.network.n_nodes, s.network.n_edges, int(s.destinations.size))
             for n in KNOWN_BUILTINS for s in [load_scenario(n, data_dir=networks_dir)]}
    assert sizes["example"] == (4, 5, 3)
    assert sizes["sioux-falls"][:2] == sizes["sioux-falls-length-column"][:2] == (24, 76)
    assert sizes["anaheim"] == (416, 914, 38)
    assert sizes["chicago-regional"] == (12982, 39018, 1790)


def test_builtin_by_file_path_is_the_same_scenario(networks_dir):
    from importlib import resources

    ref = resources.files("bimodal").joinpath("scenarios", "example.toml")
    with resources.as_file(ref) as p:
        by_path = load_scenario(p, data_dir=networks_dir)
    by_name = load_scenario("example")
    assert by_path.source == str(p) and by_name.source == "builtin:example"
    np.testing.assert_array_equal(by_path.demand_parcels_h, by_name.demand_parcels_h)
    np.testing.assert_array_equal(by_path.network.length_km, by_name.network.length_km)


# ------------------------------------------------------------------------------ operations tables
# [[hubs]], [payload] and [zones] (SPEC section 8; tests/test_operations.py checks what they
# mean): the branches of their reading not exercised there.
def _two_hubs() -> dict:
    d = base("good_inline")
    del d["hub"]
    d["hubs"] = [{"node": 1}, {"node": 4, "drone_range_km": 10.0}]
    return d


def test_two_hubs_read(tmp_path):
    sc = load_scenario(write(tmp_path, _two_hubs()))
    assert sc.hub == 0 and sc.ops.hubs.node.tolist() == [0, 3] and not sc.is_paper_case
    assert sc.demand_parcels_h.tolist() == [0, 10, 20.5, 0]


def test_operations_must_agree_with_the_scenario(tmp_path):
    sc = load_scenario(write(tmp_path, _two_hubs()))
    with pytest.raises(InputError, match=r"^scenario 'tiny': hub is node index 3, but the first of the operations' "
                                         r"hubs is 0"):
        sc.replace(hub=3)
    with pytest.raises(InputError, match=r"^scenario 'tiny': hub node 4 has demand 3, expected 0"):
        sc.replace(demand_parcels_h=np.array([0, 1, 1, 3.0]))
    small = dataclasses.replace(sc.ops, payload_share=np.ones(3))
    with pytest.raises(InputError, match=r"^scenario 'tiny': payload_share has shape \(3,\), expected \(4,\)"):
        sc.replace(operations=small)


def _payload_file(tmp_path, text):
    (tmp_path / "payload.csv").write_text(text, encoding="utf-8")
    return {"file": "payload.csv"}


@pytest.mark.parametrize("csv_text, match", [
    ("id,fraction\n2,0.5\n", r"payload.csv: expected a CSV with columns node,share \(got \['id', 'fraction'\]\)"),
    ("node,share\n2,half\n", r"payload.csv: line 2: node '2' share 'half', expected a node number and a share"),
    ("node,share\n2,0.5\nx,0.5\n", r"payload.csv: line 3: node 'x' share '0.5', expected a node number"),
    ("node,share\n2,0.5\n3,0.5\n2,0.7\n", r"payload.csv: line 4: node 2 has a payload share already "
                                          r"\(.*payload.csv: line 2\); expected each node once"),
    ("node,share\n2,0.5\x00\n", r"payload.csv: line 2: node '2' share '0.5\\x00', expected a node number"),
    ("node,share\n2\n", r"payload.csv: line 2: node '2' share None, expected a node number and a share"),
])
def test_broken_payload_file(tmp_path, csv_text, match):
    d = _two_hubs()
    d["payload"] = _payload_file(tmp_path, csv_text)
    with pytest.raises(InputError, match=match):
        load_scenario(write(tmp_path, d))


def _zones_file(tmp_path, doc) -> dict:
    (tmp_path / "zones.geojson").write_text(doc if isinstance(doc, str) else json.dumps(doc), encoding="utf-8")
    return {"file": "zones.geojson"}


SQUARE = [[[0.2, 0.2], [0.8, 0.2], [0.8, 0.8], [0.2, 0.8], [0.2, 0.2]]]
BOWTIE = [[[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]]


@pytest.mark.parametrize("doc, match", [
    ("{ not json", r"field 'zones.file': cannot read GeoJSON .*zones.geojson"),
    ([1, 2], r"zones.geojson: expected a GeoJSON FeatureCollection, Feature or geometry"),
    ({"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "Point",
                                                                                 "coordinates": [0, 0]}}]},
     r"zones.geojson: feature 0 is not a Polygon or MultiPolygon"),
    ({"type": "Polygon", "coordinates": [[["a", 0]]]}, r"zones.geojson: feature 0: malformed coordinates"),
    ({"type": "Polygon", "coordinates": BOWTIE}, r"zones.geojson: feature 0: not a valid polygon with an area"),
])
def test_broken_zones_file(tmp_path, doc, match):
    d = _two_hubs()
    d["zones"] = _zones_file(tmp_path, doc)
    with pytest.raises(InputError, match=match):
        load_scenario(write(tmp_path, d))


def test_good_zones_file(tmp_path):
    d = _two_hubs()
    d["zones"] = _zones_file(tmp_path, {"type": "Polygon", "coordinates": SQUARE})
    assert len(load_scenario(write(tmp_path, d)).ops.zones) == 1


OPERATION_CASES = [
    ("hub", {"node": 1}, r"both \[hub\] and \[\[hubs\]\]; give one"),
    ("hubs", [], r"field 'hubs' is empty; expected at least one \[\[hubs\]\] table"),
    ("hubs", [{"node": 1}, 4], r"field 'hubs'\[1\] is 4, expected a table"),
    ("hubs", [{"node": 1}, {"node": 9}], r"field 'hubs\[1\].node' is 9, which is not a node of network 'tiny'"),
    ("hubs", [{"node": 1}, {"node": 1}], r"field 'hubs': hub nodes repeat \(\[1, 1\]\)"),
    ("hubs", [{"node": 1}, {"node": 4, "drone_range_km": -1}], r"field 'hubs\[1\].drone_range_km' is -1.0, expected >= 0"),
    ("payload", {"share": 1.5}, r"field 'payload.share' is 1.5, expected a share in \[0, 1\]"),
    ("payload", {"nodes": {"9": 0.5}}, r"field 'payload.nodes': node 9 is not in network 'tiny'"),
    ("payload", {"nodes": {"2": 1.5}}, r"field 'payload.nodes': node 2 has payload share 1.5, expected a number in"),
    ("payload", {"file": "missing.csv"}, r"field 'payload.file': cannot read .*missing.csv"),
    ("zones", {"polygons": [[[0, 0], [1]]]}, r"field 'zones.polygons'\[0\]: expected a list of \[x, y\] points"),
    ("zones", {"polygons": [[[0, 0], [1, 1], [2, 2]]]}, r"field 'zones.polygons'\[0\]: not a valid polygon with an area"),
    ("zones", {"polygons": [BOWTIE[0]]}, r"field 'zones.polygons'\[0\]: not a valid polygon"),
]


@pytest.mark.parametrize("path, value, match", OPERATION_CASES, ids=[f"{c[0]}={c[1]!r:.24}" for c in OPERATION_CASES])
def test_broken_operations(tmp_path, path, value, match):
    d = _two_hubs()
    _set(path, value)(d)
    load_broken(tmp_path, d, match)


# ------------------------------------------------------------------------------ unknown fields
# A field nothing reads is refused (naming the file and the field, with the nearest field of
# its table), never silently ignored with the default used instead.
UNKNOWN_CASES = [
    # (document, change path, value, the message's field and hint)
    ("good_inline", "solve.formulaton", "link", r"unknown field 'solve.formulaton' \(did you mean 'solve.formulation'\?"),
    ("good_inline", "solve.max_path_edge", 20, r"unknown field 'solve.max_path_edge' \(did you mean "
                                               r"'solve.max_path_edges'\?"),
    ("good_inline", "solv", {"gammas": [0.5]}, r"unknown field 'solv' \(did you mean 'solve'\?"),
    ("good_inline", "titel", "x", r"unknown field 'titel' \(did you mean 'title'\?"),
    ("good_inline", "costs.budget", 5.0, r"unknown field 'costs.budget' \(did you mean 'costs.budget_usd_h'\?"),
    ("good_inline", "network.nodes[1].through_", False, r"unknown field 'network.nodes\[1\].through_' \(did you mean "
                                                        r"'network.nodes\[1\].through'\?"),
    ("good_inline", "network.edges[0].lenght_km", 1.0, r"unknown field 'network.edges\[0\].lenght_km'"),
    ("good_inline", "network.dataset", "sioux-falls", r"unknown field 'network.dataset' \(\[network\] has "),
    ("good_inline", "demand.destinations", "zones", r"unknown field 'demand.destinations'"),  # per-node: unused
    ("good_inline", "hub.rule", "nearest-demand-centroid", r"unknown field 'hub.rule'"),  # hub.node given
    ("good_tntp", "network.coordinates.unit", "km", None),  # planar: read
    ("good_tntp", "network.length.unit", "km", r"unknown field 'network.length.unit'"),  # rule coordinates
    ("good_tntp", "network.nominal_flow.beta_veh_h", 100.0, r"unknown field 'network.nominal_flow.beta_veh_h'"),
    ("good_tntp", "network.files.flows", "x.txt", r"unknown field 'network.files.flows' \(did you mean "
                                                  r"'network.files.flow'\?"),
    ("good_tntp", "network.road_class.treshold_veh_h", 5, r"did you mean 'network.road_class.threshold_veh_h'\?"),
]


@pytest.mark.parametrize("doc, path, value, match", UNKNOWN_CASES, ids=[c[1] for c in UNKNOWN_CASES])
def test_unknown_fields_are_refused_with_the_nearest(tmp_path, doc, path, value, match):
    d = base(doc)
    _set(path, value)(d)
    if match is None:
        for f in DATA.glob("tiny_*.tntp.txt"):
            (tmp_path / f.name).write_bytes(f.read_bytes())
        load_scenario(write(tmp_path, d))
        return
    msg = load_broken(tmp_path, d, match)
    assert msg.endswith("); a field this scenario does not read is refused, not ignored")


@pytest.mark.parametrize("path, value, match", [
    ("hubs[1].drone_rang_km", 5.0, r"unknown field 'hubs\[1\].drone_rang_km' \(did you mean 'hubs\[1\].drone_range_km'"),
    ("hubs[0].fleet", 5.0, r"unknown field 'hubs\[0\].fleet'"),
    ("payload", {"shares": 0.5}, r"unknown field 'payload.shares' \(did you mean 'payload.share'\?"),
    ("zones", {"polygon": [[[0, 0], [1, 0], [1, 1]]]}, r"unknown field 'zones.polygon' \(did you mean 'zones.polygons'"),
])
def test_unknown_fields_in_operations_tables(tmp_path, path, value, match):
    d = _two_hubs()
    _set(path, value)(d)
    load_broken(tmp_path, d, match)


def test_a_misspelt_required_field_is_named_in_the_missing_field_error(tmp_path):
    d = base("good_inline")
    d["costs"]["parcels_per_truk"] = d["costs"].pop("parcels_per_truck")
    load_broken(tmp_path, d, r"missing field 'costs.parcels_per_truck' \(is 'costs.parcels_per_truk' a misspelling")
    d = base("good_inline")
    d["drones"] = d.pop("drone")
    load_broken(tmp_path, d, r"missing table \[drone\] \(is 'drones' a misspelling of it\?\)")


def test_a_misspelt_choice_is_named(tmp_path):
    d = base("good_inline")
    d["demand"]["rule"] = "unifrom"
    load_broken(tmp_path, d, r"field 'demand.rule' is 'unifrom', expected one of uniform, .* \(did you mean 'uniform'\?\)$")
    d["demand"]["rule"] = "poisson"  # nothing close: no guess
    load_broken(tmp_path, d, r"field 'demand.rule' is 'poisson', expected one of [a-z, -]*$")


def test_a_misspelt_alternative_is_named_when_a_later_field_is_missing(tmp_path):
    """'files' for 'file' in a per-node [demand]: the rule then wants parcels_h; say the likelier fault."""
    d = base("good_inline")
    d["demand"] = {"rule": "per-node", "files": "demand.csv"}
    load_broken(tmp_path, d, r"missing field 'demand.parcels_h' \(is 'demand.files' a misspelling of 'demand.file'\?\)$")
    d["demand"] = {"rule": "per-node", "pieces": "demand.csv"}  # nothing close: no guess
    load_broken(tmp_path, d, r"missing field 'demand.parcels_h'$")


def test_k_shortest_and_max_path_edges_in_one_scenario_conflict(tmp_path):
    d = base("good_inline")
    d["solve"]["k_shortest"] = 2  # max_path_edges = 3 is there already
    load_broken(tmp_path, d, r"field 'solve.k_shortest' and 'solve.max_path_edges' both choose the path form's paths")


def test_every_builtin_reads_every_field(networks_dir):
    """The built-in files hold no field the reader ignores (they load under the strict check)."""
    for name in BUILTINS:
        assert load_scenario(name, data_dir=networks_dir).name == name


def test_deeply_nested_toml_is_refused(tmp_path):
    p = tmp_path / "deep.toml"
    p.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(InputError, match=r"deep.toml: (not a scenario \(TOML nested too deeply\)|not valid TOML)"):
        load_scenario(p)


# ------------------------------------------------------------------------------ frozen settings
def test_settings_are_frozen_deeply(tmp_path):
    sc = load_scenario(DATA / "good_inline.toml")
    with pytest.raises(TypeError):
        sc.settings["solve"]["formulation"] = "link"  # type: ignore[index]
    with pytest.raises(TypeError):
        sc.settings["network"]["nodes"][0]["id"] = 9  # type: ignore[index]
    with pytest.raises((TypeError, AttributeError)):
        sc.settings["solve"]["gammas"].append(0.25)  # type: ignore[union-attr]
    json.dumps(sc.settings)  # still a JSON document
    assert isinstance(sc.settings, dict) and sc.settings["solve"]["gammas"] == (0.0, 1.0)
    # the caller's document is not frozen or shared
    d = base("good_inline")
    sc = scenario_from_dict(d, source="doc")
    d["solve"]["gammas"].append(0.25)
    assert sc.settings["solve"]["gammas"] == (0.0, 1.0)
    import pickle

    again = pickle.loads(pickle.dumps(sc.settings))
    with pytest.raises(TypeError):
        again["name"] = "x"


@pytest.mark.parametrize("changes, match", [
    (dict(hub=1.5), r"hub is 1.5, expected an integer"),
    (dict(hub=True), r"hub is True, expected an integer"),
    (dict(max_path_edges="8"), r"max_path_edges is '8', expected an integer >= 1"),
    (dict(k_shortest=2.5), r"k_shortest is 2.5, expected an integer >= 1"),
    (dict(gammas=0.5), r"gammas is 0.5, expected a sequence of weights"),
    (dict(gammas=np.array([0.0, 1.0])), None),
    (dict(title=5), r"title is 5, expected a string"),
    (dict(settings=[1]), r"settings is list, expected a mapping"),
    (dict(network="net"), r"network is str, expected a RoadNetwork"),
    (dict(operations="ops"), r"operations is str, expected Operations or None"),
    (dict(coord_system="utm"), r"coord_system is 'utm'"),
    (dict(coord_unit_km=0.0), r"coord_unit_km is 0.0, expected a number > 0"),
])
def test_scenario_refuses_values_of_the_wrong_type(changes, match):
    sc = load_scenario(DATA / "good_inline.toml")
    if match is None:
        assert sc.replace(**changes).gammas == (0.0, 1.0)
        return
    with pytest.raises(InputError, match=r"^scenario 'tiny': " + match):
        sc.replace(**changes)


# ------------------------------------------------------------------------------ parallel links
def test_parallel_links_are_kept_with_their_flows(tmp_path):
    """Two TNTP links 1->3 are two edges (issue 12), each with its own flow row (file order)."""
    tntp_dir = DATA.parent / "tntp"
    d = base("good_tntp")
    d["network"]["files"] = {"net": str(tntp_dir / "parallel_net.tntp.txt"),
                             "node": str(tntp_dir / "good_node.tntp.txt"),
                             "flow": str(tntp_dir / "parallel_flow.tntp.txt")}
    d["network"]["coordinates"] = {"system": "lonlat"}
    d["network"]["road_class"]["threshold_veh_h"] = 1500
    d["network"]["nominal_flow"] = {"rule": "best-known-flow"}
    sc = load_scenario(write(tmp_path, d))
    net = sc.network
    both = np.flatnonzero((net.node_ids[net.tail] == 1) & (net.node_ids[net.head] == 3))
    assert net.n_edges == 5 and both.tolist() == [0, 4]
    assert net.nominal_flow_veh_h[both].tolist() == [100.5, 150.0]
    assert [net.class_names[c] for c in net.edge_class[both]] == ["two-lane", "three-lane"]


@pytest.mark.parametrize("table, name", [("payload", "/dev/zero"), ("zones", "/dev/zero"), ("payload", "."),
                                         ("payload", "")])
def test_referenced_files_must_be_regular_files(tmp_path, table, name):
    """A device (read for ever), a folder or an empty name is refused before it is read."""
    d = _two_hubs()
    d[table] = {"file": name}
    match = (r"is '', expected a file name" if not name else
             rf"field '{table}.file': cannot read .* \(not a regular file\)")
    load_broken(tmp_path, d, match)
