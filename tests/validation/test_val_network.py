"""The exported SUMO network: edge count, lengths, lanes, speeds, junction types, projection."""

from __future__ import annotations

import numpy as np
import pytest
import sumolib

from bimodal.calibration.road import KMH, ROADS
from bimodal.errors import InputError
from bimodal.network import great_circle_km
from bimodal.scenario import load_scenario
from bimodal.validation.network import export_network, plain_xml, project_xy_m

pytestmark = pytest.mark.sumo


def _check_net(sc, net):
    n = sumolib.net.readNet(str(net.path), withInternal=False)
    edges = {e.getID(): e for e in n.getEdges()}
    assert len(edges) == sc.network.n_edges
    for k in range(sc.network.n_edges):
        e = edges[f"e{k}"]
        road = ROADS[sc.network.class_names[int(sc.network.edge_class[k])]]
        assert e.getLength() == pytest.approx(1000 * sc.network.length_km[k], abs=0.01)
        assert e.getLaneNumber() == road.lanes
        assert e.getSpeed() == pytest.approx(road.speed_limit_kmh * KMH, abs=0.01)
        assert e.getFromNode().getID() == f"n{int(sc.network.node_ids[sc.network.tail[k]])}"
    return n


@pytest.mark.parametrize("junctions,ntype", [("links", "unregulated"), ("priority", "priority"),
                                             ("signals", "traffic_light")])
def test_example_net(tmp_path, junctions, ntype):
    sc = load_scenario("example")
    net = export_network(sc, junctions, tmp_path)
    n = _check_net(sc, net)
    # nodes with roads in and out get the mode; sources and sinks are dead ends
    assert {nd.getType() for nd in n.getNodes() if nd.getIncoming() and nd.getOutgoing()} == {ntype}
    assert net.describe()["sumo_node_type"] == ntype
    again = export_network(sc, junctions, tmp_path)  # cached: same file, same hash
    assert again.path == net.path and again.content_hash == net.content_hash


def test_sioux_falls_net(tmp_path, networks_dir):
    sc = load_scenario("sioux-falls", data_dir=networks_dir)
    net = export_network(sc, "links", tmp_path)
    _check_net(sc, net)
    # equirectangular projection: node distances within 0.5 % of the great-circle ones
    xy = project_xy_m(sc)
    lonlat = sc.network.xy
    t, h = sc.network.tail, sc.network.head
    gc = great_circle_km(lonlat[t, 0], lonlat[t, 1], lonlat[h, 0], lonlat[h, 1])
    proj = np.hypot(*(xy[h] - xy[t]).T) / 1000
    np.testing.assert_allclose(proj, gc, rtol=5e-3)


def test_planar_unit(tmp_path):
    sc = load_scenario("example")
    np.testing.assert_allclose(project_xy_m(sc), sc.network.xy * 1000)


def test_bad_junction_mode():
    with pytest.raises(InputError, match="junctions: expected one of links, priority, signals, got 'roundabouts'"):
        plain_xml(load_scenario("example"), "roundabouts")
