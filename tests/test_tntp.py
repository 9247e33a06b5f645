"""Tests of the TNTP readers on hand-written files and on every real network file."""

from __future__ import annotations

import os
import re
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from bimodal.errors import InputError
from bimodal.tntp import NET_COLUMNS, TntpNetwork, load_tntp, read_flows, read_net, read_nodes

DATA = Path(__file__).resolve().parent / "data" / "tntp"


def _networks_dir() -> Path:
    env = os.environ.get("BIMODAL_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "networks"


NETWORKS = _networks_dir()
needs_networks = pytest.mark.skipif(not (NETWORKS / "SiouxFalls").is_dir(), reason=f"no networks at {NETWORKS}")

# folder, net, node, flow, nodes, links, zones, first thru node (README table)
REAL = [
    ("SiouxFalls", "SiouxFalls_net.tntp", "SiouxFalls_node.tntp", "SiouxFalls_flow.tntp", 24, 76, 24, 1),
    ("Anaheim", "Anaheim_net.tntp", "anaheim_nodes.geojson", "Anaheim_flow.tntp", 416, 914, 38, 39),
    ("Chicago-Sketch", "ChicagoSketch_net.tntp", "ChicagoSketch_node.tntp", "ChicagoSketch_flow.tntp", 933, 2950, 387, 1),
    ("chicago-regional", "ChicagoRegional_net.tntp", "ChicagoRegional_node.tntp", "ChicagoRegional_flow.tntp",
     12982, 39018, 1790, 1791),
]


# ---------------------------------------------------------------------------- good tiny files
def test_read_net_tiny():
    meta, cols = read_net(DATA / "good_net.tntp.txt")
    assert meta["NUMBER OF ZONES"] == "2" and meta["FIRST THRU NODE"] == "3"
    assert set(cols) == set(NET_COLUMNS)
    np.testing.assert_array_equal(cols["init_node"], [1, 3, 3, 4, 2])
    np.testing.assert_array_equal(cols["term_node"], [3, 1, 4, 2, 4])
    np.testing.assert_allclose(cols["capacity"], [1000, 1000, 2000, 1000, 1000])
    np.testing.assert_allclose(cols["free_flow_time"], [2, 2, 1, 1.5, 1.5])
    np.testing.assert_array_equal(cols["link_type"], [1, 1, 2, 1, 1])
    assert cols["init_node"].dtype == np.int64 and cols["length"].dtype == np.float64


def test_variants_without_semicolons_spaces_crlf_read_the_same():
    meta_a, a = read_net(DATA / "good_net.tntp.txt")
    meta_b, b = read_net(DATA / "good_net_nosemi.tntp.txt")
    for k in NET_COLUMNS:
        np.testing.assert_array_equal(a[k], b[k])
    assert {k: meta_b[k] for k in meta_a} == meta_a


def test_read_nodes_tntp_sorted_with_and_without_semicolons():
    ids, xy = read_nodes(DATA / "good_node.tntp.txt")
    np.testing.assert_array_equal(ids, [1, 2, 3, 4])
    np.testing.assert_allclose(xy[:, 0], [-96.70, -96.71, -96.72, -96.73])  # rows were 1, 3, 2, 4
    ids, xy = read_nodes(DATA / "good_node_nosemi.tntp.txt")
    np.testing.assert_array_equal(ids, [1, 2, 3, 4])
    np.testing.assert_allclose(xy, [[1000, 2000], [1010, 2010], [1020, 2020], [1030, 2030]])


def test_read_nodes_geojson():
    ids, xy = read_nodes(DATA / "good_nodes.geojson.txt")
    np.testing.assert_array_equal(ids, [1, 2, 3, 4])
    np.testing.assert_allclose(xy, [[-117.90, 33.80], [-117.91, 33.81], [-117.92, 33.82], [-117.93, 33.83]])


def test_both_flow_layouts_align_to_links():
    tail, head, vol, cost = read_flows(DATA / "good_flow_bare.tntp.txt")
    np.testing.assert_array_equal(tail, [1, 3, 3, 4, 2])
    np.testing.assert_allclose(vol, [100.5, 110, 220, 130, 140])
    t2, h2, v2, c2 = read_flows(DATA / "good_flow_meta.tntp.txt")
    np.testing.assert_array_equal(t2, [2, 4, 3, 3, 1])  # file order, reversed
    a = load_tntp(DATA / "good_net.tntp.txt", DATA / "good_node.tntp.txt", DATA / "good_flow_bare.tntp.txt")
    b = load_tntp(DATA / "good_net.tntp.txt", DATA / "good_node.tntp.txt", DATA / "good_flow_meta.tntp.txt")
    np.testing.assert_allclose(a.flow, [100.5, 110, 220, 130, 140])
    np.testing.assert_allclose(b.flow, a.flow)
    np.testing.assert_allclose(b.flow_cost, [2.1, 2.2, 1.1, 1.6, 1.7])


def test_load_tntp_fields_and_immutability():
    net = load_tntp(DATA / "good_net.tntp.txt", DATA / "good_nodes.geojson.txt", DATA / "good_flow_bare.tntp.txt")
    assert isinstance(net, TntpNetwork)
    assert net.name == "good" and net.n_links == 5 and net.n_nodes == 4
    assert net.n_zones == 2 and net.first_thru_node == 3
    assert set(net.sources) == {"net", "node", "flow"}
    assert net.sources["node"].endswith("good_nodes.geojson.txt")
    with pytest.raises(ValueError):
        net.capacity[0] = 1.0
    with pytest.raises(TypeError):
        net.metadata["NUMBER OF ZONES"] = "3"  # type: ignore[index]
    assert load_tntp(DATA / "good_net.tntp.txt", name="tiny").name == "tiny"
    bare = load_tntp(DATA / "good_net.tntp.txt")
    assert bare.node_ids is None and bare.node_xy is None and bare.flow is None
    assert bare.n_nodes == 4 and bare.links_without_flow.size == 0


def test_links_without_flow_are_nan_and_reported():
    with pytest.warns(UserWarning, match=r"partial_flow\.tntp\.txt: no flow for 2 of 5 links \(first: 4->2"):
        net = load_tntp(DATA / "good_net.tntp.txt", flows=DATA / "partial_flow.tntp.txt")
    np.testing.assert_array_equal(net.links_without_flow, [3, 4])
    np.testing.assert_allclose(net.flow[:3], [100.5, 110, 220])
    assert np.isnan(net.flow[3:]).all()


# ---------------------------------------------------------------------------- broken files

BROKEN = [
    # (file named in the message, line, phrase, call)
    ("bad_columns_net.tntp.txt", 11, "9 columns", lambda: read_net(DATA / "bad_columns_net.tntp.txt")),
    ("bad_number_net.tntp.txt", 12, "capacity 'lots' is not a finite number", lambda: read_net(DATA / "bad_number_net.tntp.txt")),
    ("bad_integer_net.tntp.txt", 10, "term_node 1.5 is not an integer", lambda: read_net(DATA / "bad_integer_net.tntp.txt")),
    ("no_end_net.tntp.txt", 8, "is not a metadata line", lambda: read_net(DATA / "no_end_net.tntp.txt")),
    ("meta_only_net.tntp.txt", 4, "missing <END OF METADATA>", lambda: read_net(DATA / "meta_only_net.tntp.txt")),
    ("link_count_net.tntp.txt", 4, "<NUMBER OF LINKS> is 5 but the file has 4 link rows",
     lambda: read_net(DATA / "link_count_net.tntp.txt")),
    ("bad_meta_value_net.tntp.txt", 1, "<NUMBER OF ZONES> 'two' is not an integer",
     lambda: read_net(DATA / "bad_meta_value_net.tntp.txt")),
    ("missing_meta_net.tntp.txt", 4, "missing <NUMBER OF NODES>", lambda: read_net(DATA / "missing_meta_net.tntp.txt")),
    ("not_meta_net.tntp.txt", 3, "'FIRST THRU NODE 3' is not a metadata line", lambda: read_net(DATA / "not_meta_net.tntp.txt")),
    ("too_many_nodes_net.tntp.txt", 12, "link 4->2: links use more than the 3 distinct nodes of <NUMBER OF NODES>",
     lambda: read_net(DATA / "too_many_nodes_net.tntp.txt")),
    ("unknown_node_net.tntp.txt", 12, "link 4->5 uses unknown node 5",
     lambda: load_tntp(DATA / "unknown_node_net.tntp.txt", DATA / "good_node.tntp.txt")),
    ("parallel_extra_flow.tntp.txt", 5, "flow row 3 for link 1->3, but ",
     lambda: load_tntp(DATA / "parallel_net.tntp.txt", flows=DATA / "parallel_extra_flow.tntp.txt")),
    ("zero_capacity_net.tntp.txt", 10, "capacity 0.0 is out of range (expected a number > 0)",
     lambda: read_net(DATA / "zero_capacity_net.tntp.txt")),
    ("negative_capacity_net.tntp.txt", 11, "capacity -2000.0 is out of range",
     lambda: load_tntp(DATA / "negative_capacity_net.tntp.txt", DATA / "good_node.tntp.txt")),
    ("negative_length_net.tntp.txt", 12, "length -1.0 is out of range (expected a number >= 0)",
     lambda: read_net(DATA / "negative_length_net.tntp.txt")),
    ("self_loop_net.tntp.txt", 12, "link 4->4 is a self-loop", lambda: read_net(DATA / "self_loop_net.tntp.txt")),
    ("huge_node_net.tntp.txt", 13, "term_node 1000000000000 is out of range (expected a node number from 0 to 2147483647)",
     lambda: read_net(DATA / "huge_node_net.tntp.txt")),
    ("too_many_rows_net.tntp.txt", 14, "link row 6, but <NUMBER OF LINKS> is 5 at line 4",
     lambda: read_net(DATA / "too_many_rows_net.tntp.txt")),
    ("duplicate_node_node.tntp.txt", 5, "duplicate node 2", lambda: read_nodes(DATA / "duplicate_node_node.tntp.txt")),
    ("bad_columns_node.tntp.txt", 3, "2 columns in node row", lambda: read_nodes(DATA / "bad_columns_node.tntp.txt")),
    ("bad_number_node.tntp.txt", 3, "Y 'north' is not a finite number", lambda: read_nodes(DATA / "bad_number_node.tntp.txt")),
    ("unknown_link_flow.tntp.txt", 4, "flow row for link 1->4",
     lambda: load_tntp(DATA / "good_net.tntp.txt", flows=DATA / "unknown_link_flow.tntp.txt")),
    ("duplicate_flow.tntp.txt", 5, "duplicate flow row for link 3->1",
     lambda: load_tntp(DATA / "good_net.tntp.txt", flows=DATA / "duplicate_flow.tntp.txt")),
    ("bad_columns_flow.tntp.txt", 2, "3 columns in flow row", lambda: read_flows(DATA / "bad_columns_flow.tntp.txt")),
    ("negative_flow.tntp.txt", 3, "volume -110.0 is negative", lambda: read_flows(DATA / "negative_flow.tntp.txt")),
    ("count_flow.tntp.txt", 1, "<NUMBER OF LINKS> is 3 but the file has 2 flow rows",
     lambda: read_flows(DATA / "count_flow.tntp.txt")),
    ("bad_id_nodes.geojson.txt", 7, "feature 3 has node id 'x'", lambda: read_nodes(DATA / "bad_id_nodes.geojson.txt")),
    ("bad_geometry_nodes.geojson.txt", 8, "node 4 has geometry", lambda: read_nodes(DATA / "bad_geometry_nodes.geojson.txt")),
    ("bad_json_nodes.geojson.txt", 6, "invalid JSON", lambda: read_nodes(DATA / "bad_json_nodes.geojson.txt")),
    ("duplicate_node_nodes.geojson.txt", 7, "duplicate node 1", lambda: read_nodes(DATA / "duplicate_node_nodes.geojson.txt")),
    ("missing_file_net.tntp.txt", None, "cannot read file", lambda: read_net(DATA / "missing_file_net.tntp.txt")),
]


@pytest.mark.parametrize("fname, line, phrase, call", BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_file_names_file_and_line(fname, line, phrase, call):
    with pytest.raises(InputError) as info:
        call()
    msg = str(info.value)
    assert "\n" not in msg
    prefix = str(DATA / fname) + (f":{line}: " if line is not None else ": ")
    assert msg.startswith(prefix), msg
    assert phrase in msg, msg
    assert re.search(r"\(expected [^)]+\)$", msg), msg


def test_every_broken_file_is_covered():
    """Each hand-written broken file in tests/data/tntp is exercised above."""
    good = {"good_net.tntp.txt", "good_net_nosemi.tntp.txt", "good_node.tntp.txt", "good_node_nosemi.tntp.txt",
            "good_nodes.geojson.txt", "good_flow_bare.tntp.txt", "good_flow_meta.tntp.txt", "partial_flow.tntp.txt",
            "parallel_net.tntp.txt", "parallel_flow.tntp.txt"}
    on_disk = {p.name for p in DATA.iterdir()} - good
    assert on_disk == {b[0] for b in BROKEN} - {"missing_file_net.tntp.txt"}


def test_tntp_network_checks_shapes():
    cols = read_net(DATA / "good_net.tntp.txt")[1]
    kw = {k: cols[k] for k in NET_COLUMNS}
    kw["capacity"] = kw["capacity"][:3]
    with pytest.raises(InputError, match="capacity has shape"):
        TntpNetwork(name="x", metadata={}, n_zones=2, first_thru_node=3, **kw)


# ---------------------------------------------------------------------------- real files
@needs_networks
@pytest.mark.parametrize("folder, net, node, flow, n_nodes, n_links, n_zones, ftn", REAL, ids=[r[0] for r in REAL])
def test_real_network_counts_and_flows(folder, net, node, flow, n_nodes, n_links, n_zones, ftn):
    d = NETWORKS / folder
    elapsed = float("inf")
    for _ in range(2):  # best of two, so that a busy machine does not fail the timing check
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # every link must have a flow: no "no flow" warning
            tn = load_tntp(d / net, d / node, d / flow, name=folder)
        elapsed = min(elapsed, time.perf_counter() - t0)
    assert (tn.n_nodes, tn.n_links, tn.n_zones, tn.first_thru_node) == (n_nodes, n_links, n_zones, ftn)
    assert int(tn.metadata["NUMBER OF NODES"]) == n_nodes
    assert tn.node_ids.size == n_nodes and np.all(np.diff(tn.node_ids) > 0)
    assert tn.node_xy.shape == (n_nodes, 2) and np.isfinite(tn.node_xy).all()
    assert tn.flow.shape == (n_links,) and np.isfinite(tn.flow).all() and (tn.flow >= 0).all()
    assert tn.links_without_flow.size == 0
    # every link end point is a listed node
    assert np.isin(tn.init_node, tn.node_ids).all() and np.isin(tn.term_node, tn.node_ids).all()
    assert (tn.capacity > 0).all()
    assert elapsed < 1.0, f"load_tntp({folder}) took {elapsed:.2f} s"


@needs_networks
def test_real_flows_match_file_rows():
    """Alignment puts each flow row's volume on the link with the same (tail, head)."""
    d = NETWORKS / "chicago-regional"
    tn = load_tntp(d / "ChicagoRegional_net.tntp", flows=d / "ChicagoRegional_flow.tntp")
    tail, head, vol, _ = read_flows(d / "ChicagoRegional_flow.tntp")
    lookup = {(int(t), int(h)): v for t, h, v in zip(tail[::997], head[::997], vol[::997])}
    for e in range(0, tn.n_links, 101):
        key = (int(tn.init_node[e]), int(tn.term_node[e]))
        if key in lookup:
            assert tn.flow[e] == lookup[key]
    assert tn.flow[0] == pytest.approx(1380.42)  # first rows of the file: 1 -> 10293
    assert tn.flow_cost[0] == pytest.approx(0.1125)


@needs_networks
def test_real_flow_layouts():
    t, h, v, c = read_flows(NETWORKS / "SiouxFalls" / "SiouxFalls_flow.tntp")  # bare header
    assert (t[0], h[0]) == (1, 2) and v[0] == pytest.approx(4494.6576464564205) and t.size == 76
    t, h, v, c = read_flows(NETWORKS / "chicago-regional" / "ChicagoRegional_flow.tntp")  # metadata layout
    assert t.size == 39018 and (t[-1], h[-1], v[-1]) == (12982, 12981, 0.0)


@needs_networks
def test_anaheim_geojson_is_lon_lat_near_anaheim():
    ids, xy = read_nodes(NETWORKS / "Anaheim" / "anaheim_nodes.geojson")
    assert ids.size == 416 and ids[0] == 1 and ids[-1] == 416
    lon, lat = xy[:, 0], xy[:, 1]
    assert ((lon > -118.2) & (lon < -117.6)).all()  # Anaheim, CA is at about -117.9, 33.84
    assert ((lat > 33.6) & (lat < 34.1)).all()
    assert xy[0] == pytest.approx([-117.880141713707729, 33.871155530597115])


@needs_networks
def test_node_files_without_semicolon_and_state_plane():
    ids, xy = read_nodes(NETWORKS / "chicago-regional" / "ChicagoRegional_node.tntp")
    assert ids.size == 12982 and tuple(xy[0]) == (712475.0, 1855780.0)
    ids, xy = read_nodes(NETWORKS / "SiouxFalls" / "SiouxFalls_node.tntp")
    assert tuple(xy[0]) == (-96.77041974, 43.61282792)


# ---------------------------------------------------------------------------- parallel links
def test_parallel_links_are_kept_and_flow_rows_map_onto_them_in_file_order():
    net = load_tntp(DATA / "parallel_net.tntp.txt", DATA / "good_node.tntp.txt", DATA / "parallel_flow.tntp.txt")
    assert net.n_links == 5
    np.testing.assert_array_equal(net.init_node, [1, 3, 3, 4, 1])
    np.testing.assert_array_equal(net.term_node, [3, 1, 4, 2, 3])
    np.testing.assert_allclose(net.capacity, [1000, 1000, 2000, 1000, 2000])  # two distinct links 1->3
    # the first flow row 1->3 goes to the first link 1->3, the second to the second
    np.testing.assert_allclose(net.flow, [100.5, 110, 220, 130, 150])
    np.testing.assert_allclose(net.flow_cost, [2.1, 2.2, 1.1, 1.6, 2.5])


def test_parallel_links_with_fewer_flow_rows_leave_the_later_link_without_flow(tmp_path):
    p = tmp_path / "one_row_flow.tntp"
    p.write_text("From To Volume Cost\n1 3 100.5 2.1\n3 1 110 2.2\n3 4 220 1.1\n4 2 130 1.6\n")
    with pytest.warns(UserWarning, match=r"no flow for 1 of 5 links \(first: 1->3, .*parallel_net\.tntp\.txt:13\)"):
        net = load_tntp(DATA / "parallel_net.tntp.txt", flows=p)
    assert net.flow[0] == 100.5 and np.isnan(net.flow[4])


def test_parallel_links_without_flows_load_as_they_are():
    net = load_tntp(DATA / "parallel_net.tntp.txt", DATA / "good_node.tntp.txt")
    assert net.n_links == 5 and net.flow is None


# ---------------------------------------------------------------------------- hostile files
def _net_text(rows: int, declared: int, row: str = "\t1\t3\t1000\t1.5\t2\t0.15\t4\t30\t0\t1\t;\n") -> str:
    head = (DATA / "good_net.tntp.txt").read_text().split("~")[0]
    return head.replace("<NUMBER OF LINKS> 5", f"<NUMBER OF LINKS> {declared}") + row * rows


def _peak_mib(call) -> tuple[float, float, BaseException | None]:
    """(seconds, peak traced MiB, the exception raised) of ``call()``."""
    import tracemalloc

    tracemalloc.start()
    t0 = time.perf_counter()
    err = None
    try:
        call()
    except BaseException as e:  # noqa: BLE001 - returned to the test
        err = e
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return elapsed, peak, err


def test_a_huge_net_file_with_more_rows_than_declared_is_refused_at_once(tmp_path):
    p = tmp_path / "hostile_net.tntp"
    with open(p, "w") as f:  # 20 MB of rows for a network that declares 5 links
        f.write(_net_text(5, 5))
        block = "\t1\t3\t1000\t1.5\t2\t0.15\t4\t30\t0\t1\t;\n" * 10_000
        for _ in range(21_000_000 // len(block)):
            f.write(block)
    assert p.stat().st_size > 20_000_000
    elapsed, peak, err = _peak_mib(lambda: load_tntp(p))
    assert isinstance(err, InputError), err
    assert str(err).startswith(f"{p}:13: link row 6, but <NUMBER OF LINKS> is 5 at line 4")
    assert elapsed < 1.0 and peak < 8, (elapsed, peak)


def test_a_huge_file_stops_at_its_first_bad_value(tmp_path):
    p = tmp_path / "bad_net.tntp"
    with open(p, "w") as f:  # declared right, but row 3 is not a number: the rest is never read
        f.write(_net_text(2, 1_000_000) + "\t1\t3\tlots\t1.5\t2\t0.15\t4\t30\t0\t1\t;\n")
        f.write("\t1\t3\t1000\t1.5\t2\t0.15\t4\t30\t0\t1\t;\n" * 400_000)
    elapsed, peak, err = _peak_mib(lambda: read_net(p))
    assert isinstance(err, InputError) and "capacity 'lots' is not a finite number" in str(err), err
    assert elapsed < 1.0 and peak < 8, (elapsed, peak)


def test_memory_is_a_small_multiple_of_the_rows_kept(tmp_path):
    n = 30_000
    p = tmp_path / "big_net.tntp"
    p.write_text(_net_text(n, n))
    elapsed, peak, err = _peak_mib(lambda: load_tntp(p))
    assert err is None, err
    kept = n * len(NET_COLUMNS) * 8 / 2**20  # the ten columns as 8-byte numbers
    assert peak < 4 * kept + 4, (peak, kept)


def test_a_file_without_line_breaks_is_refused_without_reading_it_whole(tmp_path):
    p = tmp_path / "one_line_net.tntp"
    p.write_bytes(b"<NUMBER OF ZONES> 2" + b" 1" * 3_000_000)
    elapsed, peak, err = _peak_mib(lambda: read_net(p))
    assert isinstance(err, InputError) and str(err).startswith(f"{p}:1: line longer than"), err
    assert peak < 16, peak


def test_endless_metadata_is_refused(tmp_path):
    p = tmp_path / "meta_net.tntp"
    p.write_text("".join(f"<KEY {i}> {i}\n" for i in range(5000)))
    with pytest.raises(InputError, match=r":1001: more than 1000 metadata lines"):
        read_net(p)


def test_a_node_file_longer_than_the_network_is_refused(tmp_path):
    p = tmp_path / "many_node.tntp"
    p.write_text("Node X Y\n" + "".join(f"{i} 0 0\n" for i in range(1, 10_000)))
    with pytest.raises(InputError, match=r"many_node\.tntp:6: node row 5, more than <NUMBER OF NODES> 4 of .*"
                                         r"\(expected at most 4 nodes\)$"):
        load_tntp(DATA / "good_net.tntp.txt", p)
    assert read_nodes(p)[0].size == 9999  # on its own, a node file has no limit


def test_a_flow_file_far_longer_than_the_network_is_refused(tmp_path):
    p = tmp_path / "many_flow.tntp"
    p.write_text("From To Volume Cost\n" + "1 3 10 1\n" * 100_000)
    elapsed, peak, err = _peak_mib(lambda: load_tntp(DATA / "good_net.tntp.txt", flows=p))
    assert isinstance(err, InputError) and re.search(r"many_flow\.tntp:3: duplicate flow row for link 1->3", str(err))
    assert peak < 4 and elapsed < 0.5, (peak, elapsed)  # reading stopped after 6 rows
    p.write_text("From To Volume Cost\n1 3 10 1\n" + "".join(f"{i} {i + 1} 10 1\n" for i in range(5, 100_000)))
    with pytest.raises(InputError, match=r"many_flow\.tntp:3: flow row for link 5->6 and 4 more rows, not a link"):
        load_tntp(DATA / "good_net.tntp.txt", flows=p)


def test_line_ends_and_encodings(tmp_path):
    text = (DATA / "good_net.tntp.txt").read_bytes()
    ref = read_net(DATA / "good_net.tntp.txt")[1]
    for name, data in (("cr", text.replace(b"\n", b"\r")), ("crlf", text.replace(b"\n", b"\r\n")),
                       ("bom", b"\xef\xbb\xbf" + text), ("noend", text.rstrip(b"\n")),
                       ("latin1", text.replace(b"<NUMBER OF ZONES>", b"~ caf\xe9\n<NUMBER OF ZONES>"))):
        p = tmp_path / f"{name}_net.tntp"
        p.write_bytes(data)
        cols = read_net(p)[1]
        for k in NET_COLUMNS:
            np.testing.assert_array_equal(cols[k], ref[k], err_msg=name)
    p = tmp_path / "garbage_net.tntp"
    p.write_bytes(text.replace(b"\t2000\t", b"\t2\xff\xfe0\t"))
    with pytest.raises(InputError, match=r"garbage_net\.tntp:11: capacity '2\xff\xfe0' is not a finite number"):
        read_net(p)
    with pytest.raises(InputError, match=r"cr_net\.tntp:11: link 3->4 uses unknown node 4"):  # the first row
        p = tmp_path / "cr_node.tntp"
        p.write_bytes(b"Node X Y\r1 0 0\r2 0 0\r3 0 0\r")
        load_tntp(tmp_path / "cr_net.tntp", p)


# ---------------------------------------------------------------------------- block fast path
def _rows_file(tmp_path: Path, n: int, extra: dict[int, str] | None = None) -> Path:
    """A _net file of n links 1->2, 2->3, ... with varied spacing, ';' and comments; ``extra``:
    line index -> replacement row."""
    lines = []
    for i in range(n):
        sep = "\t" if i % 3 else " "
        end = ["\t;", ";", "", " ;  "][i % 4]
        lines.append(sep.join(["", str(i + 1), str(i + 2), f"{1000 + i}", f"{0.5 + i / 7:.6g}", "2", "0.15", "4",
                               "30", "0", "1"]) + end)
    for i, row in (extra or {}).items():
        lines[i] = row
    head = (f"<NUMBER OF ZONES> 1\n<NUMBER OF NODES> {n + 1}\n<FIRST THRU NODE> 1\n<NUMBER OF LINKS> {n}\n"
            "<END OF METADATA>\n\n~ init term capacity length fft b power speed toll type ;\n")
    p = tmp_path / "rows_net.tntp"
    p.write_text(head + "\n".join(lines) + "\n")
    return p


def test_blocks_of_rows_read_as_line_by_line(tmp_path, monkeypatch):
    """Blocks converted on whole arrays give the very numbers of the line path, also with
    comments, blank lines and CRLF among the rows (those blocks go line by line)."""
    import bimodal.tntp as tntp

    p = _rows_file(tmp_path, 3000, {1700: "~ a comment among the rows", 2500: ""})
    data = p.read_bytes().replace(b"<NUMBER OF LINKS> 3000", b"<NUMBER OF LINKS> 2998")
    p.write_bytes(data)
    crlf = tmp_path / "crlf_net.tntp"
    crlf.write_bytes(data.replace(b"\n", b"\r\n"))
    monkeypatch.setattr(tntp._Lines, "_BLOCK", 4096)
    monkeypatch.setattr(tntp._Lines, "_ROW_BLOCK", 4096)  # many blocks
    used = []
    real = tntp._parse_block
    monkeypatch.setattr(tntp, "_parse_block", lambda *a: used.append(real(*a)) or used[-1])
    fast, fast_crlf = read_net(p)[1], read_net(crlf)[1]
    assert any(u is not None for u in used) and any(u is None for u in used)  # both paths ran
    monkeypatch.setattr(tntp, "_parse_block", lambda *a: None)
    slow = read_net(p)[1]
    for k in NET_COLUMNS:
        np.testing.assert_array_equal(fast[k], slow[k], err_msg=k)
        np.testing.assert_array_equal(fast_crlf[k], slow[k], err_msg=k)
    assert slow["capacity"].size == 2998 and slow["capacity"][-1] == 1000 + 2999


@pytest.mark.parametrize("row, message", [
    ("\t2500\t2501\t1000\t1e\t2\t0.15\t4\t30\t0\t1\t;", r":2507: length '1e' is not a finite number"),
    ("\t2500\t2501\t1000\t1.5\t2\t0.15\t4\t30\t0\t;", r":2507: 9 columns in link row"),
    ("\t2500\t2501\t1000\t1.5\t2\t0.15;\t4\t30\t0\t1", r":2507: b '0.15;' is not a finite number"),
    ("\t2500\t2501\t1000\t1.5\t2\t0.15\t4\t30\t0\t1\t;;", r":2507: 11 columns in link row"),
    ("\t2500\t2501\t1000\tnan\t2\t0.15\t4\t30\t0\t1", r":2507: length 'nan' is not a finite number"),
    ("\t2500\t2501\t-5\t1.5\t2\t0.15\t4\t30\t0\t1", r":2507: capacity -5.0 is out of range"),
    ("\t2500\t2501\t1000\t1.5\t2\t0.15\t4\t30\t0\t1.5", r":2507: link_type 1.5 is not an integer"),
    (";", r":2507: 0 columns in link row"),
])
def test_a_bad_row_deep_in_a_block_is_named_by_its_line(tmp_path, monkeypatch, row, message):
    import bimodal.tntp as tntp

    monkeypatch.setattr(tntp._Lines, "_BLOCK", 4096)
    monkeypatch.setattr(tntp._Lines, "_ROW_BLOCK", 8192)
    p = _rows_file(tmp_path, 4000, {2499: row})
    with pytest.raises(InputError, match=re.escape(str(p)) + message):
        read_net(p)
