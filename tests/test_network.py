"""The road network: validation, frozenness, truck reachability and sparse structure."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bimodal.errors import InputError
from bimodal.network import RoadNetwork, great_circle_km, planar_distance_km

# A hand-made graph (node ids 10..15; node 12 is a zone: trucks may end there, never pass):
#
#   e0  10 -> 11        e5  10 -> 12 (hub to zone)
#   e1  11 -> 12        e6  14 -> 15
#   e2  12 -> 13        e7  15 -> 13
#   e3  11 -> 10        e8  10 -> 11 (parallel to e0)
#   e4  13 -> 14
#
# With hub 10: e2 leaves a zone and e3 enters the hub, so trucks reach 10, 11, 12 only;
# 13, 14, 15 (a cycle entered only through the zone) are out of reach.
EDGES = [(0, 1), (1, 2), (2, 3), (1, 0), (3, 4), (0, 2), (4, 5), (5, 3), (0, 1)]
THROUGH = [True, True, False, True, True, True]


def network(**changes) -> RoadNetwork:
    m = len(EDGES)
    kw = dict(
        name="hand",
        node_ids=np.arange(10, 16),
        tail=np.array([e[0] for e in EDGES]),
        head=np.array([e[1] for e in EDGES]),
        length_km=np.linspace(0.5, 1.3, m),
        edge_class=np.array([0, 1, 0, 0, 1, 0, 0, 1, 0]),
        class_names=["two-lane", "three-lane"],
        nominal_flow_veh_h=np.arange(m, dtype=float) * 100,
        through=np.array(THROUGH),
        capacity_veh_h=np.full(m, 2000.0),
        xy=np.c_[np.arange(6.0), np.arange(6.0) ** 2],
    )
    kw.update(changes)
    return RoadNetwork(**kw)


def mask(nodes, n=6):
    out = np.zeros(n, dtype=bool)
    out[list(nodes)] = True
    return out


# ------------------------------------------------------------------------------ a valid network
def test_valid_network_sizes_and_lookups():
    net = network()
    assert (net.n_nodes, net.n_edges) == (6, 9)
    assert net.class_names == ("two-lane", "three-lane")  # a tuple, whatever was passed
    assert net.node_index == {10: 0, 11: 1, 12: 2, 13: 3, 14: 4, 15: 5}
    assert net.index_of(13) == 3 and net.index_of(np.int64(15)) == 5
    assert net.edge_label(2) == "12->13"
    with pytest.raises(InputError, match="network 'hand': no node 99"):
        net.index_of(99)
    for name, dtype in (("node_ids", np.int64), ("tail", np.int64), ("head", np.int64), ("length_km", np.float64),
                        ("edge_class", np.int64), ("nominal_flow_veh_h", np.float64), ("through", bool),
                        ("capacity_veh_h", np.float64), ("xy", np.float64)):
        assert getattr(net, name).dtype == dtype, name


def test_optional_arrays_may_be_absent():
    net = network(capacity_veh_h=None, xy=None)
    assert net.capacity_veh_h is None and net.xy is None


def test_an_empty_edge_set_is_valid():
    net = network(tail=[], head=[], length_km=[], edge_class=[], nominal_flow_veh_h=[], capacity_veh_h=None)
    assert net.n_edges == 0
    assert net.incidence.shape == (6, 0)
    assert net.truck_reach(0).tolist() == mask([0]).tolist()


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("changes, match", [
    (dict(node_ids=np.array([10, 11, 12, 13, 14, 10])), "node ids must be unique"),
    (dict(node_ids=np.arange(10, 16).reshape(2, 3)), "node ids must be unique"),
    (dict(head=np.array([1, 2, 3])), r"head has shape \(3,\), expected \(9,\)"),
    (dict(length_km=np.ones(8)), r"length_km has shape \(8,\), expected \(9,\)"),
    (dict(edge_class=np.zeros(10, dtype=int)), r"edge_class has shape \(10,\), expected \(9,\)"),
    (dict(nominal_flow_veh_h=np.ones((9, 1))), r"nominal_flow_veh_h has shape \(9, 1\), expected \(9,\)"),
    (dict(through=np.ones(5, bool)), r"through has shape \(5,\), expected \(6,\)"),
    (dict(tail=np.array([0, 1, 2, 1, 3, 0, 4, 5, -1])), r"edge end points must be node indices in \[0, 6\)"),
    (dict(head=np.array([1, 2, 3, 0, 4, 2, 5, 3, 6])), r"edge end points must be node indices in \[0, 6\)"),
    (dict(head=np.array([1, 2, 3, 0, 4, 2, 5, 5, 1])), "edge 15->15 is a self-loop"),
    (dict(length_km=np.r_[np.ones(4), 0.0, np.ones(4)]), r"edge 13->14 has length 0.0 km, expected > 0"),
    (dict(length_km=np.r_[-2.0, np.ones(8)]), r"edge 10->11 has length -2.0 km, expected > 0"),
    (dict(length_km=np.r_[np.ones(8), np.nan]), r"edge 10->11 has length nan km, expected > 0"),
    (dict(length_km=np.r_[np.ones(6), np.inf, np.ones(2)]), r"edge 14->15 has length inf km, expected > 0"),
    (dict(nominal_flow_veh_h=np.r_[np.ones(2), -5.0, np.ones(6)]),
     r"edge 12->13 has nominal flow -5.0 veh/h, expected >= 0"),
    (dict(nominal_flow_veh_h=np.r_[np.nan, np.ones(8)]), r"edge 10->11 has nominal flow nan veh/h, expected >= 0"),
    (dict(edge_class=np.r_[np.zeros(8, int), 2]), r"edge class index outside 0..1"),
    (dict(edge_class=np.r_[-1, np.zeros(8, int)]), r"edge class index outside 0..1"),
    (dict(xy=np.zeros((6, 3))), r"xy has shape \(6, 3\), expected \(6, 2\)"),
    (dict(xy=np.zeros((5, 2))), r"xy has shape \(5, 2\), expected \(6, 2\)"),
])
def test_validation(changes, match):
    with pytest.raises(InputError, match=match) as info:
        network(**changes)
    assert str(info.value).startswith("network 'hand': ")


# ------------------------------------------------------------------------------ frozen
def test_frozen_fields_and_read_only_arrays():
    net = network()
    with pytest.raises(dataclasses.FrozenInstanceError):
        net.tail = np.zeros(9, dtype=np.int64)
    for name in ("node_ids", "tail", "head", "length_km", "edge_class", "nominal_flow_veh_h", "through",
                 "capacity_veh_h", "xy"):
        a = getattr(net, name)
        assert not a.flags.writeable, name
        with pytest.raises(ValueError):
            a[0] = a[0]


def test_the_callers_arrays_stay_theirs():
    """The network copies what it is given: the caller's arrays stay writable, and writing
    to them (or to a view of them) afterwards does not change the validated network."""
    base = np.linspace(0.5, 1.3, 9)
    length = base[:]  # a view, as a caller might pass
    flow = np.arange(9, dtype=float) * 100
    xy = np.c_[np.arange(6.0), np.arange(6.0) ** 2]
    net = network(length_km=length, nominal_flow_veh_h=flow, xy=xy)
    assert length.flags.writeable and flow.flags.writeable and xy.flags.writeable
    base[0] = -1.0  # would be an invalid length
    flow[2] = -5.0
    xy[0, 0] = 99.0
    assert net.length_km[0] == 0.5 and net.nominal_flow_veh_h[2] == 200.0 and net.xy[0, 0] == 0.0


# ------------------------------------------------------------------------------ truck paths
def test_truck_usable_edges():
    net = network()
    #                                  e0    e1    e2     e3     e4    e5    e6    e7    e8
    assert net.truck_usable(0).tolist() == [True, True, False, False, True, True, True, True, True]
    # hub 13: edges into it (e2, e7) are out; leaving the zone 12 is out anyway
    assert net.truck_usable(3).tolist() == [True, True, False, True, True, True, True, False, True]
    # a zone as the hub: trucks leave it (e2), nothing enters it (e1, e5)
    assert net.truck_usable(2).tolist() == [True, False, True, True, True, False, True, True, True]


def test_truck_reach_from_the_hub():
    net = network()
    assert net.truck_reach(0).tolist() == mask([0, 1, 2]).tolist()
    assert net.truck_reach(3).tolist() == mask([3, 4, 5]).tolist()
    assert net.truck_reach(2).tolist() == mask([2, 3, 4, 5]).tolist()
    # backwards: nothing enters the hub, so only the hub reaches it
    assert net.truck_reach(0, reverse=True).tolist() == mask([0]).tolist()
    assert net.truck_reach(3, reverse=True).tolist() == mask([3]).tolist()


def test_truck_reach_from_sources():
    net = network()
    assert net.truck_reach(0, [3]).tolist() == mask([3, 4, 5]).tolist()
    assert net.truck_reach(0, [2]).tolist() == mask([2]).tolist()  # a zone: trucks stop there
    assert net.truck_reach(0, np.array([2, 4, 4])).tolist() == mask([2, 3, 4, 5]).tolist()
    assert net.truck_reach(0, []).tolist() == mask([]).tolist()
    # backwards from sources: who can reach them
    assert net.truck_reach(0, [2], reverse=True).tolist() == mask([0, 1, 2]).tolist()
    assert net.truck_reach(0, [5], reverse=True).tolist() == mask([3, 4, 5]).tolist()
    assert net.truck_reach(0, [1], reverse=True).tolist() == mask([0, 1]).tolist()


def test_truck_reach_returns_fresh_arrays():
    net = network()
    a = net.truck_reach(0)
    assert a.flags.writeable
    a[:] = True
    assert net.truck_reach(0).tolist() == mask([0, 1, 2]).tolist()


# ------------------------------------------------------------------------------ sparse structure
def test_incidence_matrix():
    net = network()
    inc = net.incidence.toarray()
    assert inc.shape == (6, 9)
    expect = np.zeros((6, 9))
    for e, (t, h) in enumerate(EDGES):
        expect[t, e] -= 1.0
        expect[h, e] += 1.0
    np.testing.assert_array_equal(inc, expect)
    # inflow minus outflow: one unit along e0 then e1 leaves node 10 and arrives at 12
    x = np.zeros(9)
    x[[0, 1]] = 1.0
    np.testing.assert_array_equal(net.incidence @ x, [-1, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(inc.sum(axis=0), 0.0)


def test_out_csr_and_adjacency():
    net = network()
    indptr, edges = net.out_csr
    assert indptr.tolist() == [0, 3, 5, 6, 7, 8, 9]
    assert sorted(edges[indptr[0]:indptr[1]].tolist()) == [0, 5, 8]
    assert [int(net.head[e]) for e in edges[indptr[0]:indptr[1]]] == [1, 1, 2]  # sorted by head
    assert edges[indptr[1]:indptr[2]].tolist() == [3, 1]
    adj = net.adjacency(net.length_km).toarray()
    assert adj[0, 1] == pytest.approx(net.length_km[0] + net.length_km[8])  # parallel edges summed
    assert adj[2, 3] == pytest.approx(net.length_km[2])
    assert net.adjacency().toarray().sum() == 9


# ------------------------------------------------------------------------------ distances
def test_great_circle_km():
    one_degree = 2 * math.pi * 6371.0088 / 360
    assert float(great_circle_km(0, 0, 0, 1)) == pytest.approx(one_degree, rel=1e-12)
    assert float(great_circle_km(10, 0, 11, 0)) == pytest.approx(one_degree, rel=1e-12)
    assert float(great_circle_km(0, 60, 1, 60)) == pytest.approx(one_degree / 2, rel=1e-3)
    assert float(great_circle_km(5, 5, 5, 5)) == 0.0
    np.testing.assert_allclose(great_circle_km([0, 0], [0, 0], [0, 180], [1, 0]), [one_degree, 180 * one_degree])


def test_planar_distance_km():
    assert float(planar_distance_km(0, 0, 3, 4, 1.0)) == 5.0
    assert float(planar_distance_km(0, 0, 3000, 4000, 0.0003048)) == pytest.approx(5000 * 0.0003048)


@pytest.mark.parametrize("changes, match", [
    (dict(tail=np.array(["a"] * 9)), r"tail is not an array of integers"),
    (dict(edge_class=np.r_[0.5, np.zeros(8)]), r"edge_class is not an array of integers \(not whole numbers\)"),
    (dict(edge_class=np.zeros(9, bool)), r"edge_class is not an array of integers"),
    (dict(node_ids=np.r_[np.arange(10.0, 15.0), np.nan]), r"node_ids is not an array of integers"),
    (dict(length_km=[object()] * 9), r"length_km is not an array of numbers"),
    (dict(through=np.array(["yes"] * 6)), r"through is not an array of booleans"),
    (dict(tail=np.zeros((9, 1), int)), r"tail has shape \(9, 1\), expected one dimension"),
    (dict(class_names="two-lane"), r"class_names is 'two-lane', expected distinct non-empty class names"),
    (dict(class_names=["a", "a"]), r"class_names is \['a', 'a'\], expected distinct"),
    (dict(class_names=[1, 2]), r"class_names is \[1, 2\]"),
    (dict(capacity_veh_h=np.ones(3)), r"capacity_veh_h has shape \(3,\), expected \(9,\)"),
    (dict(name=5), r"the name must be a string"),
])
def test_values_of_the_wrong_type_are_refused(changes, match):
    with pytest.raises(InputError, match=match):
        network(**changes)


def test_integral_floats_are_accepted_as_ids():
    net = network(node_ids=np.arange(10.0, 16.0), tail=[float(e[0]) for e in EDGES])
    assert net.node_ids.dtype == np.int64 and net.tail.tolist() == [e[0] for e in EDGES]
