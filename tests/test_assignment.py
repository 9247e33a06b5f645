"""Nominal flows from demand (issue 12, item 1): trip-table readers, the user-equilibrium
assignment (AequilibraE) and its cache, and the scenario rules built on it.

The check of the whole approach: Sioux Falls' trips, assigned to the default gap, reproduce
its best-known flows (SiouxFalls_flow.tntp) within 1 % on every link, and the Sioux Falls
plan made from those flows equals today's plan to the same order.
"""

from __future__ import annotations

import copy
import tomllib
from importlib import resources

import numpy as np
import pytest

from bimodal import assignment as A
from bimodal import tntp
from bimodal.errors import InputError
from bimodal.scenario import load_scenario, scenario_from_dict

pytest.importorskip("aequilibrae")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One cache folder for the module, also as BIMODAL_CACHE (scenarios use the default)."""
    d = tmp_path_factory.mktemp("bimodal-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("BIMODAL_CACHE", str(d))
        yield d


@pytest.fixture(scope="module")
def sioux(networks_dir):
    folder = networks_dir / "SiouxFalls"
    raw = tntp.load_tntp(folder / "SiouxFalls_net.tntp", flows=folder / "SiouxFalls_flow.tntp")
    return raw, A.read_trips(folder / "SiouxFalls_trips.tntp")


@pytest.fixture(scope="module")
def sioux_ue(sioux, cache):
    raw, trips = sioux
    return A.user_equilibrium(raw.init_node, raw.term_node, raw.free_flow_time, raw.capacity, raw.b, raw.power,
                              trips, block_through_zones=raw.first_thru_node > 1, cache_dir=cache)


# ------------------------------------------------------------------------------ readers
def test_read_trips_tntp_sioux_falls(sioux):
    _, t = sioux
    assert t.total == pytest.approx(360_600.0)  # <TOTAL OD FLOW>
    assert set(t.zones.tolist()) == set(range(1, 25))
    assert np.all(t.trips > 0) and not np.any(t.origin == t.destination)
    k = np.flatnonzero((t.origin == 1) & (t.destination == 10))
    assert t.trips[k].tolist() == [1300.0]


def test_read_trips_tntp_every_catalogue_table(networks_dir):
    files = {"Anaheim/Anaheim_trips.tntp": 38, "Chicago-Sketch/ChicagoSketch_trips.tntp": 387,
             "Berlin-Friedrichshain/friedrichshain-center_trips.tntp": 23, "Winnipeg/Winnipeg_trips.tntp": 147}
    for rel, zones in files.items():
        t = A.read_trips(networks_dir / rel)
        assert t.zones.max() <= zones and t.total > 0
        # the vectorised reader (used) and the line-by-line one (for messages) agree
        lines = A._lines(networks_dir / rel)
        body = next(i for i, ln in enumerate(lines) if "END OF METADATA" in ln) + 1
        assert A._trips_fast(lines[body:], zones) is not None
        slow = A._trips_slow(str(rel), lines, body, zones)
        for nm in ("origin", "destination", "trips"):
            np.testing.assert_array_equal(getattr(t, nm), getattr(slow, nm))


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


META = "<NUMBER OF ZONES> 3\n<TOTAL OD FLOW> 6\n<END OF METADATA>\n\n"


@pytest.mark.parametrize("body, match", [
    ("  1 : 5;\n", r"case_trips.tntp:5: .*before the first 'Origin' line"),
    ("Origin 1\n 2 : x;\n", r":6: entry '2 : x' of origin 1"),
    ("Origin 1\n 2 : -1;\n", r":6: entry '2 : -1' of origin 1 \(expected 'destination : trips' with trips a number >= 0\)"),
    ("Origin 1\n 4 : 1;\n", r":6: destination 4 outside zones 1..3"),
    ("Origin 9\n", r":5: origin 9 outside zones 1..3"),
    ("Origin 1\n 2 : 1; 2 : 3;\n", r":6: origin 1 destination 2 listed twice"),
    ("Origin 1\n 1 : 5;\n", r"no trips"),
])
def test_read_trips_tntp_errors(tmp_path, body, match):
    p = _write(tmp_path, "case_trips.tntp", META + body)
    with pytest.raises(InputError, match=match):
        A.read_trips(p)


def test_read_trips_tntp_missing_metadata(tmp_path):
    with pytest.raises(InputError, match="missing <NUMBER OF ZONES>"):
        A.read_trips(_write(tmp_path, "a_trips.tntp", "<TOTAL OD FLOW> 1\n<END OF METADATA>\nOrigin 1\n"))
    with pytest.raises(InputError, match="missing <END OF METADATA>"):
        A.read_trips(_write(tmp_path, "b_trips.tntp", "<NUMBER OF ZONES> 1\n"))


def test_read_trips_tntp_layouts(tmp_path):
    """Tabs, no final ';', comments, several entries per line: all as in the catalogue."""
    p = _write(tmp_path, "c_trips.tntp", META + "~ a comment\nOrigin\t1\n2\t:\t1.5;\t3 :\t2\nOrigin 2\n\n 1 : 2.5 ;\n")
    t = A.read_trips(p)
    assert sorted(zip(t.origin.tolist(), t.destination.tolist(), t.trips.tolist())) == \
        [(1, 2, 1.5), (1, 3, 2.0), (2, 1, 2.5)]


def test_read_trips_csv(tmp_path):
    p = _write(tmp_path, "od.csv", "origin,destination,trips,note\n1,2,10,x\n2,1,0,y\n3,3,4,z\n1,3,2.5,w\n")
    t = A.read_trips(p)
    assert t.origin.tolist() == [1, 1] and t.destination.tolist() == [2, 3] and t.trips.tolist() == [10.0, 2.5]
    with pytest.raises(InputError, match="expected a CSV with columns origin,destination,trips"):
        A.read_trips(_write(tmp_path, "bad.csv", "from,to,trips\n1,2,3\n"))
    with pytest.raises(InputError, match=r"bad2.csv:3: origin 'a'"):
        A.read_trips(_write(tmp_path, "bad2.csv", "origin,destination,trips\n1,2,3\na,2,3\n"))
    with pytest.raises(InputError, match=r"bad3.csv:2: trips -3.0"):
        A.read_trips(_write(tmp_path, "bad3.csv", "origin,destination,trips\n1,2,-3\n"))
    with pytest.raises(InputError, match=r"bad4.csv:3: origin 1 destination 2 listed twice"):
        A.read_trips(_write(tmp_path, "bad4.csv", "origin,destination,trips\n1,2,3\n1,2,3\n"))


# ------------------------------------------------------------------------------ assignment
def test_sioux_falls_reproduces_best_known_flows(sioux, sioux_ue):
    raw, _ = sioux
    r = sioux_ue
    assert r.converged and r.relative_gap <= A.DEFAULT_RELATIVE_GAP and r.iterations > 1
    rel = np.abs(r.flow - raw.flow) / raw.flow
    assert rel.max() < 0.01, f"link {int(np.argmax(rel))} off by {100 * rel.max():.2f} %"
    # the congested times are the BPR times at those flows
    t = raw.free_flow_time * (1 + raw.b * (r.flow / raw.capacity) ** raw.power)
    np.testing.assert_allclose(r.cost, t, rtol=1e-9)


def test_cache_is_used_and_keyed_by_every_input(sioux, sioux_ue, cache):
    raw, trips = sioux
    args = (raw.init_node, raw.term_node, raw.free_flow_time, raw.capacity, raw.b, raw.power)
    again = A.user_equilibrium(*args, trips, cache_dir=cache)
    assert again.cached and again.key == sioux_ue.key
    assert again.describe() == sioux_ue.describe()  # what goes into a scenario's assumptions
    np.testing.assert_array_equal(again.flow, sioux_ue.flow)
    assert (cache / "assignments" / f"{sioux_ue.key}.npz").is_file()
    assert not list((cache / "assignments").glob(".*"))  # no temporary files left (atomic writes)
    scaled = A.TripTable(trips.origin, trips.destination, trips.trips * 1.01, source="x")
    assert A._key({"t": scaled.trips}, []) != A._key({"t": trips.trips}, [])
    other = A.user_equilibrium(*args, trips, relative_gap=1e-2, cache_dir=cache)
    assert not other.cached and other.key != sioux_ue.key and other.relative_gap <= 1e-2


def test_assignment_is_deterministic(sioux):
    """One thread: the same flows bit for bit (a plan's scenario fingerprint includes them)."""
    raw, trips = sioux
    args = (raw.init_node, raw.term_node, raw.free_flow_time, raw.capacity, raw.b, raw.power, trips)
    a = A.user_equilibrium(*args, relative_gap=1e-3, cache=False)
    b = A.user_equilibrium(*args, relative_gap=1e-3, cache=False)
    np.testing.assert_array_equal(a.flow, b.flow)
    assert a.iterations == b.iterations and a.relative_gap == b.relative_gap


def test_gap_not_reached_is_said(sioux, tmp_path):
    raw, trips = sioux
    with pytest.warns(UserWarning, match=r"NOT reaching the target 1e-06\) after 3 iterations; raise max_iterations"):
        r = A.user_equilibrium(raw.init_node, raw.term_node, raw.free_flow_time, raw.capacity, raw.b, raw.power,
                               trips, relative_gap=1e-6, max_iterations=3, cache_dir=tmp_path)
    assert not r.converged and r.iterations == 3 and r.relative_gap > 1e-6


def test_damaged_cache_entry_is_replaced(tmp_path):
    trips = A.TripTable(np.array([1]), np.array([2]), np.array([10.0]))
    args = (np.array([1, 1]), np.array([2, 2]), np.array([1.0, 1.0]), np.array([5.0, 5.0]), np.array([0.15, 0.15]),
            np.array([4.0, 4.0]), trips)
    first = A.user_equilibrium(*args, cache_dir=tmp_path)
    (tmp_path / "assignments" / f"{first.key}.npz").write_bytes(b"not a zip")
    second = A.user_equilibrium(*args, cache_dir=tmp_path)
    assert not second.cached
    np.testing.assert_allclose(second.flow, first.flow)


def test_parallel_links_are_distinct_and_split():
    """Two parallel links (same ends) are two links: equal ones share the flow equally, and a
    slower one takes less; no link is merged or refused."""
    trips = A.TripTable(np.array([1]), np.array([3]), np.array([1000.0]))
    tail, head = np.array([1, 1, 2, 2]), np.array([2, 2, 3, 3])
    r = A.user_equilibrium(tail, head, np.array([1.0, 1.0, 1.0, 2.0]), np.full(4, 400.0), np.full(4, 0.15),
                           np.full(4, 4.0), trips, relative_gap=1e-8, cache=False)
    assert r.flow[:2] == pytest.approx([500.0, 500.0], rel=1e-2)
    assert r.flow[2:].sum() == pytest.approx(1000.0) and r.flow[2] > r.flow[3] > 0
    # equal times on the used parallel links (Wardrop)
    assert r.cost[2] == pytest.approx(r.cost[3], rel=1e-2)


def test_blocked_zones_are_not_passed_through():
    """Zone 2 sits on the only short route from 1 to 3; blocked, traffic takes the long road."""
    trips = A.TripTable(np.array([1, 3]), np.array([3, 2]), np.array([10.0, 1.0]))
    tail, head = np.array([1, 2, 1, 4, 3]), np.array([2, 3, 4, 3, 2])
    kw = dict(relative_gap=1e-8, cache=False)
    args = (tail, head, np.array([1.0, 1.0, 5.0, 5.0, 1.0]), np.full(5, 100.0), np.full(5, 0.15), np.full(5, 4.0),
            trips)
    free = A.user_equilibrium(*args, block_through_zones=False, **kw)
    blocked = A.user_equilibrium(*args, block_through_zones=True, **kw)
    assert free.flow[0] == pytest.approx(10.0) and blocked.flow[0] == pytest.approx(0.0)
    assert blocked.flow[2] == pytest.approx(10.0)
    # a zone without trips of its own is not passed through either, once it is named a zone
    only_13 = A.TripTable(np.array([1]), np.array([3]), np.array([10.0]))
    args13 = (*args[:-1], only_13)
    assert A.user_equilibrium(*args13, block_through_zones=True, **kw).flow[0] == pytest.approx(10.0)
    named = A.user_equilibrium(*args13, block_through_zones=True, zones=np.array([1, 2, 3]), **kw)
    assert named.flow[0] == pytest.approx(0.0) and named.flow[2] == pytest.approx(10.0)


def test_user_equilibrium_refuses_bad_input():
    trips = A.TripTable(np.array([1]), np.array([9]), np.array([1.0]), source="od.csv")
    ok = dict(free_flow_time=[1.0], capacity=[1.0], b=[0.15], power=[4.0])
    with pytest.raises(InputError, match=r"od.csv: zone 9 \(origin 1 destination 9: 1 trips\) is not a node of the "
                                         r"network$"):
        A.user_equilibrium([1], [2], trips=trips, **ok)
    t2 = A.TripTable(np.array([1]), np.array([2]), np.array([1.0]))
    with pytest.raises(InputError, match=r"link 1->2 has capacity 0.0, expected > 0"):
        A.user_equilibrium([1], [2], trips=t2, **{**ok, "capacity": [0.0]})
    with pytest.raises(InputError, match=r"link 1->2 has b 0.15 and power 0.5"):
        A.user_equilibrium([1], [2], trips=t2, **{**ok, "power": [0.5]})
    with pytest.raises(InputError, match="relative_gap is 0"):
        A.user_equilibrium([1], [2], trips=t2, relative_gap=0, **ok)
    with pytest.raises(InputError, match="trips must be finite and >= 0"):
        A.TripTable(np.array([1]), np.array([2]), np.array([-1.0]))


# ------------------------------------------------------------------------------ scenarios
def _builtin(name: str) -> dict:
    return tomllib.loads(resources.files("bimodal").joinpath("scenarios", f"{name}.toml").read_text())


def _sioux_ue_doc() -> dict:
    doc = copy.deepcopy(_builtin("sioux-falls"))
    doc["network"]["nominal_flow"] = {"rule": "user-equilibrium", "use": "flow-capacity-ratio", "beta_veh_h": 81000}
    return doc


def test_sioux_falls_scenario_from_trips(networks_dir, cache, sioux_ue):
    today = load_scenario("sioux-falls", data_dir=networks_dir)
    ue = scenario_from_dict(_sioux_ue_doc(), source="sf-ue", data_dir=networks_dir)
    f_today, f_ue = today.network.nominal_flow_veh_h, ue.network.nominal_flow_veh_h
    assert f_ue.sum() == pytest.approx(81000.0)
    assert np.max(np.abs(f_ue / f_today - 1)) < 0.01
    assert len(ue.assumptions) == 1 and "user-equilibrium flows of SiouxFalls_trips.tntp" in ue.assumptions[0]
    assert "relative gap" in ue.assumptions[0] and ue.drones_unavailable == ""


def test_sioux_falls_plan_from_trips_equals_todays(networks_dir, cache, sioux_ue, model):
    from bimodal import plan

    today = load_scenario("sioux-falls", data_dir=networks_dir)
    ue = scenario_from_dict(_sioux_ue_doc(), source="sf-ue", data_dir=networks_dir)
    for gamma, drones in ((0.5, True), (1.0, False)):
        a = plan(today, model, gamma=gamma, drones=drones, formulation="link")
        b = plan(ue, model, gamma=gamma, drones=drones, formulation="link")
        for k in ("objective_h", "societal_latency_h", "parcel_latency_h", "operational_cost_usd_h"):
            va, vb = getattr(a.metrics, k), getattr(b.metrics, k)
            assert vb == pytest.approx(va, rel=0.01), (gamma, drones, k, va, vb)
        assert b.metrics.drone_share == pytest.approx(a.metrics.drone_share, abs=0.01)


def test_user_equilibrium_rule_with_a_csv_trip_table(tmp_path, networks_dir, cache):
    doc = _sioux_ue_doc()
    (tmp_path / "od.csv").write_text("origin,destination,trips\n1,10,5000\n10,1,5000\n")
    doc["network"]["nominal_flow"].update(trips="od.csv", relative_gap=1e-6)
    sc = scenario_from_dict(doc, source="sf-csv", base_dir=tmp_path, data_dir=networks_dir)  # trips relative to it
    assert "od.csv" in sc.assumptions[0] and sc.network.nominal_flow_veh_h.sum() == pytest.approx(81000.0)


def test_user_equilibrium_rule_errors(networks_dir, cache):
    doc = copy.deepcopy(_builtin("anaheim"))
    doc["network"]["nominal_flow"] = {"rule": "user-equilibrium", "trips": "/nonexistent/od.csv"}
    with pytest.raises(InputError, match="cannot read trip table"):
        scenario_from_dict(doc, source="x", data_dir=networks_dir)
    doc = copy.deepcopy(_builtin("chicago-regional"))  # the catalogue has no trip table for it
    doc["network"]["nominal_flow"] = {"rule": "user-equilibrium"}
    with pytest.raises(InputError, match="has no trip table; give one: trips ="):
        scenario_from_dict(doc, source="x", data_dir=networks_dir)


def test_capacity_share_rule_is_stated_as_an_assumption(networks_dir):
    doc = copy.deepcopy(_builtin("anaheim"))
    doc["network"]["nominal_flow"] = {"rule": "capacity-share", "share": {"two-lane": 0.2, "three-lane": 0.5}}
    sc = scenario_from_dict(doc, source="x", data_dir=networks_dir)
    net = sc.network
    share = np.where(net.edge_class == net.class_names.index("three-lane"), 0.5, 0.2)
    np.testing.assert_allclose(net.nominal_flow_veh_h, share * net.capacity_veh_h)
    assert sc.assumptions[0].startswith("ASSUMPTION:") and "20 % of capacity on two-lane roads" in sc.assumptions[0]
    doc["network"]["nominal_flow"] = {"rule": "capacity-share", "share": 0.3}
    sc = scenario_from_dict(doc, source="x", data_dir=networks_dir)
    np.testing.assert_allclose(sc.network.nominal_flow_veh_h, 0.3 * sc.network.capacity_veh_h)
    for bad, match in (({"share": 1.5}, r"expected shares of capacity in \[0, 1\]"),
                       ({"share": {"four-lane": 0.1}}, r"classes \['four-lane'\] not in"),
                       ({}, "missing field 'network.nominal_flow.share'")):
        doc["network"]["nominal_flow"] = {"rule": "capacity-share", **bad}
        with pytest.raises(InputError, match=match):
            scenario_from_dict(doc, source="x", data_dir=networks_dir)


def test_missing_flows_message_names_the_alternatives(networks_dir):
    doc = copy.deepcopy(_builtin("berlin-friedrichshain"))
    doc["network"]["nominal_flow"] = {"rule": "best-known-flow"}
    with pytest.raises(InputError, match=r"needs best-known flows .*user-equilibrium.*capacity-share"):
        scenario_from_dict(doc, source="x", data_dir=networks_dir)


def test_builtin_berlin_states_its_assumptions(networks_dir, cache):
    sc = load_scenario("berlin-friedrichshain", data_dir=networks_dir)
    assert sc.network.n_nodes == 224 and sc.network.n_edges == 523
    assert "friedrichshain-center_trips.tntp" in sc.assumptions[0] and sc.drones_unavailable == ""
    assert np.all(sc.network.nominal_flow_veh_h >= 0) and sc.network.nominal_flow_veh_h.sum() > 0
    assert np.all(sc.network.length_km > 0) and sc.drone_distance_km.max() > 0


@pytest.mark.parametrize("cmd", ["bimodal solve winnipeg -g 0.5", "bimodal solve tests/data/gmns/scenario.toml -g 0.5"])
def test_readme_your_own_network_blocks_are_what_the_command_prints(cmd, networks_dir, cache):
    """README "Your own network": the table and the notes, as `bimodal solve` prints them now."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    text = (repo / "README.md").read_text(encoding="utf-8")
    block = text[text.index(f"$ {cmd}\n") + len(cmd) + 3:].split("```")[0].splitlines()
    env = {**os.environ, "BIMODAL_DATA": str(networks_dir), "BIMODAL_CACHE": str(cache)}
    r = subprocess.run([str(Path(sys.executable).parent / "bimodal"), *cmd.split()[1:]], cwd=repo, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    table = [ln for ln in r.stdout.splitlines() if ln.startswith(("(societal", "---", "gamma"))]
    notes = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.startswith("note: ")]
    assert [ln for ln in block if not ln.startswith("note: ")] == table
    assert sorted(ln for ln in block if ln.startswith("note: ")) == sorted(notes)  # (two streams: any order)
