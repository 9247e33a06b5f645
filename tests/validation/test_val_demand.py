"""Background routes: candidates of >= 2 edges, routeSampler matching counts (GEH), departures, stops."""

from __future__ import annotations

import numpy as np
import pytest

from bimodal.scenario import load_scenario
from bimodal.validation.demand import (candidate_routes, draw_departures, draw_truck_stops, geh,
                                       sample_background)
from bimodal.validation.network import export_network

from val_scenarios import write_scenario


def test_geh_values():
    np.testing.assert_allclose(geh([100, 0, 150], [100, 0, 50]), [0.0, 0.0, 10.0])


def _grid(tmp_path, n=3):
    """An n x n grid of two-way two-lane streets; f0 from known routes (so counts can be matched)."""
    nodes = [(i * n + j, 0.5 * j, 0.5 * i) for i in range(n) for j in range(n)]
    pairs = []
    for i in range(n):
        for j in range(n):
            v = i * n + j
            if j + 1 < n:
                pairs += [(v, v + 1), (v + 1, v)]
            if i + 1 < n:
                pairs += [(v, v + n), (v + n, v)]
    edges = [(a, b, "two-lane", 0.5, 1.0) for a, b in pairs]
    sc = write_scenario(tmp_path, "grid0", nodes, edges, {n * n - 1: 100})
    return sc, pairs


def test_routesampler_matches_grid_counts(tmp_path):
    sc0, pairs = _grid(tmp_path)
    net0 = export_network(sc0, "links", tmp_path / "nets")
    cands = candidate_routes(sc0.network, net0.speed_m_s)
    assert cands and all(len(r) >= 2 for r in cands)
    # no U-turns, consecutive edges connected
    t, h = sc0.network.tail, sc0.network.head
    for r in cands:
        for a, b in zip(r, r[1:]):
            assert h[a] == t[b] and h[b] != t[a]
    # counts made by known routes (a random subset of candidates at random rates)
    rng = np.random.default_rng(3)
    pick = rng.choice(len(cands), 12, replace=False)
    f0 = np.zeros(len(pairs))
    for i in pick:
        for e in cands[i]:
            f0[e] += rng.integers(50, 400)
    nodes = [(int(v), float(x), float(y)) for v, (x, y) in zip(sc0.network.node_ids, sc0.network.xy)]
    edges = [(a, b, "two-lane", 0.5, float(f)) for (a, b), f in zip(pairs, f0)]
    sc = write_scenario(tmp_path, "grid", nodes, edges, {8: 100})
    net = export_network(sc, "links", tmp_path / "nets")
    bg = sample_background(sc.network, net)
    assert all(len(r) >= 2 for r in bg.routes)
    assert bg.geh.max() < 5
    assert bg.geh.mean() < 1
    assert bg.sampled_veh_h.sum() == pytest.approx(np.round(f0).sum(), rel=0.02)


def test_example_background_reports_mismatch(tmp_path):
    # the example's one-way streets cannot be matched by routes of >= 2 edges everywhere:
    # the report says so (GEH), it does not fall back to single-edge routes
    sc = load_scenario("example")
    net = export_network(sc, "links", tmp_path)
    bg = sample_background(sc.network, net)
    assert all(len(r) >= 2 for r in bg.routes)
    assert bg.geh.max() > 5
    assert bg.describe()["n_routes"] == len(bg.routes)


def test_departures_poisson_and_sorted():
    rng = np.random.default_rng(0)
    dep, stream = draw_departures(np.array([3600.0, 0.0, 360.0]), 3600.0, rng)
    assert np.all(np.diff(dep) >= 0) and np.all((dep >= 0) & (dep < 3600))
    counts = np.bincount(stream, minlength=3)
    assert counts[1] == 0 and abs(counts[0] - 3600) < 4 * 60 and abs(counts[2] - 360) < 4 * 19


def test_truck_stops_uniform_within_edge():
    rng = np.random.default_rng(1)
    x = np.array([draw_truck_stops(np.array([500.0, 2000.0]), 17.82, rng) for _ in range(4000)])
    assert (x[:, 0] >= 17.82).all() and (x[:, 0] <= 500).all() and (x[:, 1] <= 2000).all()
    assert x[:, 1].mean() == pytest.approx((17.82 + 2000) / 2, rel=0.03)
