"""The page's models and callbacks, driven from Python (no browser), and what it shows of a plan."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

pytest.importorskip("bokeh")

from bokeh.document import Document  # noqa: E402

from bimodal import Plan, default_latency_model, load_scenario, plan  # noqa: E402
from bimodal.explorer import views  # noqa: E402
from bimodal.explorer.app import ExplorerApp  # noqa: E402
from bimodal.explorer.downloads import download_bytes, download_name  # noqa: E402
from bimodal.explorer.session import Settings  # noqa: E402
from bimodal.plotting import plot_plan, save_figure  # noqa: E402


@pytest.fixture(scope="module")
def lm():
    return default_latency_model()


@pytest.fixture(scope="module")
def sioux(networks_dir):
    return load_scenario("sioux-falls", data_dir=networks_dir)


def _view(sc, lm, **kw):
    app = ExplorerApp(sc, lm, Settings.of_scenario(sc), curve=kw.pop("curve", False), **kw)
    v = app.make_document(Document())
    v._later = lambda fn, arg: fn(arg)   # no server loop here: apply results at once (in the worker thread)
    return v


def test_moving_gamma_replans_and_the_metrics_change(sioux, lm):
    v = _view(sioux, lm)
    try:
        before = v.metrics.text
        v.gamma.value = 0.9                      # the slider's on_change callback runs
        out = v.session.wait(timeout=60)
        assert out.plan.gamma == 0.9 and v.plan is out.plan
        want = plan(sioux, lm, gamma=0.9, drones=True)
        assert v.metrics.text != before
        assert f"{want.metrics.parcel_latency_min:.4f} min" in v.metrics.text
        assert v.status.text.startswith(f"plan {out.generation}:")
        assert np.allclose(v.edges.data["truck_flow_veh_h"], np.where(want.x_veh_h > 1e-6, want.x_veh_h, 0), atol=1e-6)
        assert v.point.data["y"] == [out.plan.metrics.parcel_latency_min]
        assert f"?g={out.generation}" in v.downloads.text
    finally:
        v.session.close()


def test_an_infeasible_budget_shows_the_message_and_nothing_else_changes(sioux, lm):
    v = _view(sioux, lm)
    try:
        metrics, flows = v.metrics.text, list(v.edges.data["truck_flow_veh_h"])
        v.budget.value = 0.0
        out = v.session.wait(timeout=60)
        assert out.plan is None
        assert v.message.text == out.error and "cheapest feasible budget" in v.message.text
        assert v.metrics.text == metrics and list(v.edges.data["truck_flow_veh_h"]) == flows
        v.budget.value = sioux.budget_usd_h      # back to a feasible budget: the message goes
        v.session.wait(timeout=60)
        assert v.message.text == ""
    finally:
        v.session.close()


def test_the_drone_switch_formulation_and_colour_switch(sioux, lm):
    v = _view(sioux, lm)
    try:
        v.drones.active = False
        out = v.session.wait(timeout=60)
        assert out.plan.drones is False and out.plan.metrics.drone_share == pytest.approx(0.0, abs=1e-9)
        assert "drone share</td><td class='v' data-metric='drone share'>0.00 %" in v.metrics.text
        assert len(v.flights.data["x"]) == 0 and v.drones.label == "drones off"
        v.form.active = 0
        out = v.session.wait(timeout=60)
        assert out.plan.formulation == "link"
        v.colour_by.active = 1
        assert v.mapfig.mode == "latency_increase_pct"
        used = v.edges.data["truck_flow_veh_h"] > 0
        inc = v.edges.data["latency_increase_pct"]
        lo, hi, _ = v.mapfig.scales["latency_increase_pct"]
        want = views.colour_bins(inc, used, lo, hi, v.mapfig.n_bins, log=False)
        for k, src in enumerate(v.bin_sources):
            assert sorted(set(src.data["e"].tolist())) == np.flatnonzero(want == k - 1).tolist()
        assert v.edge_bar.color_mapper is v.mapfig.mappers["latency_increase_pct"]
        assert "latency increase" in v.edge_bar.title
    finally:
        v.session.close()


def test_two_sessions_keep_their_own_settings(sioux, lm):
    a, b = _view(sioux, lm), _view(sioux, lm)
    try:
        a.gamma.value = 1.0
        a.session.wait(timeout=60)
        assert a.plan.gamma == 1.0 and b.plan.gamma == 0.5 and b.gamma.value == 0.5
        assert a.token != b.token
    finally:
        a.session.close()
        b.session.close()


def test_the_map_draws_every_edge_and_the_destinations(networks_dir, lm):
    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    v = _view(sc, lm)
    try:
        assert len(v.edges.data["from"]) == sc.network.n_edges
        assert sum(len(src.data["e"]) for src in v.bin_sources) == 3 * sc.network.n_edges   # every edge drawn once
        drawn = np.concatenate([src.data["e"][::3] for src in v.bin_sources])
        assert sorted(drawn.tolist()) == list(range(sc.network.n_edges))
        assert len(v.nodes.data["x"]) == sc.destinations.size
        assert len(v.hubs.data["x"]) == sc.ops.hubs.n_hubs == 3
        share = np.asarray(v.nodes.data["truck_share"])
        assert np.all((share >= 0) & (share <= 1))
        assert v.mapfig.mappers["truck_flow_veh_h"].high >= float(np.max(v.plan.x_veh_h))
        assert len(v.flights.data["x"]) == 3 * int(np.sum(v.plan.drone_flow_parcels_h > 1e-9 *
                                                          max(1.0, v.plan.drone_flow_parcels_h.max())))
    finally:
        v.session.close()


def test_the_range_slider_exists_with_operations_only(networks_dir, sioux, lm):
    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    v = _view(sc, lm)
    try:
        assert v.range is not None and v.range.value == 10.0 and "every hub" in v.range.title
        share = v.plan.metrics.drone_share
        v.range.value = 3.0
        out = v.session.wait(timeout=60)
        assert out.plan is not None and out.plan.metrics.drone_share < share
        assert len(v.flights.data["x"]) == 3 * int(np.sum(out.plan.drone_flow_parcels_h > 1e-9 * max(
            1.0, out.plan.drone_flow_parcels_h.max())))
    finally:
        v.session.close()
    w = _view(sioux, lm)
    try:
        assert w.range is None and w.settings().drone_range_km is None
    finally:
        w.session.close()


def test_geometry_is_to_scale(sioux):
    geo = views.geometry(sioux)
    net = sioux.network
    e = int(np.argmax(net.length_km))
    d = float(np.hypot(*(geo.xy[net.head[e]] - geo.xy[net.tail[e]])))
    assert geo.unit == "km"
    from bimodal.network import great_circle_km
    a, b = net.xy[net.tail[e]], net.xy[net.head[e]]
    assert d == pytest.approx(float(great_circle_km(a[0], a[1], b[0], b[1])), rel=0.01)


def test_fit_domain_warnings_are_listed_and_drawn(sioux, lm):
    # extrapolating (the default keeps inside the domain where it can), edges leave the fit's domain
    p = plan(sioux, lm.with_fit_domain("extrapolate"), gamma=0.0, drones=False)
    ood = p.out_of_domain_edges()
    assert ood.size > 0
    lines = views.warnings_list(p)
    assert len(lines) == ood.size and sioux.network.edge_label(int(ood[0])) in lines[0]
    v = _view(sioux, lm)
    try:
        v._apply(v.session.solve_now(Settings.of_scenario(sioux, gamma=0.0, drones=False)).__class__(
            1, Settings.of_scenario(sioux, gamma=0.0, drones=False), p, None, 0.0))
        assert len(v.ood.data["x"]) == 3 * ood.size            # drawn: one dashed segment per edge
        assert sorted(set(v.ood.data["e"].tolist())) == sorted(ood.tolist())
        assert "Outside the latency fit's domain" in v.warnings.text
    finally:
        v.session.close()
    labels = dict(views.metrics_rows(p))
    assert labels["edges outside fit"] == str(ood.size)
    assert labels["parcel latency"] == f"{p.metrics.parcel_latency_min:.4f} min"


def test_downloads_are_the_apis_files(sioux, lm, tmp_path):
    p = plan(sioux, lm, gamma=0.5, drones=True)
    files = p.write(tmp_path)
    assert download_bytes(p, "plan.json") == files["json"].read_bytes()
    assert download_bytes(p, "edges.csv") == files["edges"].read_bytes()
    assert download_name(p, "plan.json") == files["json"].name
    assert download_name(p, "edges.csv") == files["edges"].name
    q = Plan.read(files["json"])
    assert json.loads(download_bytes(q, "plan.json"))["parcel_latency_min"] == p.metrics.parcel_latency_min
    rows = list(csv.DictReader(io.StringIO(download_bytes(p, "edges.csv").decode())))
    assert len(rows) == sioux.network.n_edges
    png = download_bytes(p, "plan.png")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    save_figure(plot_plan(p).figure, tmp_path / "api.png")
    assert abs(len(png) - (tmp_path / "api.png").stat().st_size) < 0.02 * len(png)


def test_colour_bins_follow_the_fixed_scale():
    v = np.array([0.0, 0.05, 1.0, 10.0, 99.0, 100.0, 150.0])
    used = v > 0
    assert views.colour_bins(v, used, 0.1, 100.0, 3, log=True).tolist() == [-1, 0, 1, 2, 2, 2, 3]
    assert views.colour_bins(v, used, 0.0, 100.0, 4, log=False).tolist() == [-1, 0, 0, 0, 3, 3, 4]
    segs = np.arange(16, dtype=float).reshape(4, 2, 2)
    lines = views.binned_lines(segs, np.array([-1, 0, 0, 1]), 1)
    assert [ln["e"][::3].tolist() for ln in lines] == [[0], [1, 2], [3]]   # grey, the one step, above
    assert np.isnan(lines[1]["x"][2]) and lines[1]["x"][:2].tolist() == [4.0, 6.0]


def test_nice_ceiling():
    assert [views.nice_ceiling(v) for v in (0, 0.7, 1, 1.1, 2.2, 3, 7, 10.5, 260)] == \
        [1.0, 1.0, 1.0, 2.0, 2.5, 5.0, 10.0, 20.0, 500.0]


def slow_plan_job(base, model, solver, limit, st):
    """A plan job whose gamma 0.1 solve takes two minutes (run in the session's process, by name)."""
    import time

    from bimodal.explorer import session as session_mod

    if st.gamma == 0.1:
        time.sleep(120)
    return session_mod._plan_job(base, model, solver, limit, st)


def test_a_long_solve_shows_progress_and_a_new_change_stops_it(sioux, lm, monkeypatch):
    import time

    from bimodal.explorer import session as session_mod

    monkeypatch.setattr(session_mod, "_plan_job", slow_plan_job)
    v = _view(sioux, lm)
    try:
        assert v.session.worker is not None                  # pages solve in their own process
        v.gamma.value = 0.1
        end = time.monotonic() + 60
        while not v.session.worker.busy and time.monotonic() < end:
            time.sleep(0.02)
        pid = v.session.worker.pid
        time.sleep(0.6)
        v._tick()                                            # what the page's periodic callback does
        assert v.status.text.startswith("solving\u2026 ") and "gamma 0.1" in v.status.text
        assert v._ticker is not None
        v.gamma.value = 0.3                                  # stops the two-minute solve
        out = v.session.wait(timeout=60)
        assert out.plan.gamma == 0.3 and v.plan is out.plan
        assert v.session.worker.killed_pids == [pid] and v._ticker is None
        assert v.status.text.startswith(f"plan {out.generation}:")
    finally:
        v.session.close()


def test_clicking_nodes_toggles_hubs_and_replans(networks_dir, lm):
    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    v = _view(sc, lm)
    try:
        assert v.hubs.data["i"] == [9, 1, 12] and 14 in v.nodes.data["i"]
        v.nodes.selected.indices = [v.nodes.data["i"].index(14)]     # a click on node index 14
        out = v.session.wait(timeout=60)
        assert out.error is None and v.nodes.selected.indices == []
        assert out.plan.scenario.ops.hubs.node.tolist() == [9, 1, 12, 14]
        want = plan(session_hubs(sc, (9, 1, 12, 14)), lm, gamma=0.5)
        assert out.plan.metrics.parcel_latency_min == pytest.approx(want.metrics.parcel_latency_min, rel=1e-12)
        assert v.hubs.data["i"] == [9, 1, 12, 14] and 14 not in v.nodes.data["i"]   # a hub has no demand
        assert len(v.nodes.data["x"]) == len(v.nodes.data["truck_share"]) == sc.destinations.size - 1
        assert "(4: 10, 2, 13, 15)" in v.ops.help.text and v.ops.reset.disabled is False
        # the new hub takes the first hub's fleets; the others keep their own
        h = out.plan.scenario.ops.hubs
        assert h.truck_fleet_trucks_h.tolist() == [450.0, np.inf, np.inf, 450.0]
        assert h.drone_fleet_parcels_h.tolist() == [np.inf, 4000.0, 4000.0, np.inf]
        v.hubs.selected.indices = [0]                                 # a click on hub 10 removes it
        out = v.session.wait(timeout=60)
        assert out.plan.scenario.ops.hubs.node.tolist() == [1, 12, 14]
        v.ops._reset()                                                # the scenario's hubs again
        out = v.session.wait(timeout=60)
        assert out.plan.scenario.ops.hubs.node.tolist() == [9, 1, 12] and v.settings().hubs is None
        assert out.plan.metrics.parcel_latency_min == pytest.approx(
            plan(sc, lm, gamma=0.5).metrics.parcel_latency_min, rel=1e-12)
    finally:
        v.session.close()


def session_hubs(sc, nodes):
    from bimodal.explorer.session import Settings as S, scenario_for

    return scenario_for(sc, S.of_scenario(sc).replace(hubs=tuple(nodes)))


def test_fleet_controls_set_one_hubs_fleet_and_an_infeasible_one_shows_the_message_beside_it(networks_dir, lm):
    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    v = _view(sc, lm)
    try:
        ops = v.ops
        assert ops.has_fleets and [o[1] for o in ops.hub_select.options] == ["hub 10", "hub 2", "hub 13"]
        assert ops.hub_select.value == "9" and ops.truck.value == 450.0 and ops.unlimited.active == [1]
        ops.truck.value = 300.0                                        # hub 10's truck fleet
        out = v.session.wait(timeout=60)
        assert out.plan.scenario.ops.hubs.truck_fleet_trucks_h.tolist() == [300.0, np.inf, np.inf]
        ops.hub_select.value = "1"                                     # hub 2: no truck limit, 4,000 drones
        assert ops.unlimited.active == [0] and ops.drone.value == 4000.0 and ops.truck.disabled
        g = v.session.generation
        assert v.session.generation == g                              # choosing a hub does not re-plan
        ops.drone.value = 0.0
        out = v.session.wait(timeout=60)
        assert out.plan.scenario.ops.hubs.drone_fleet_parcels_h.tolist() == [np.inf, 0.0, 4000.0]
        ops.hub_select.value = "9"
        ops.truck.value = 0.0
        ops.unlimited.active = []                                      # hub 10: no drones either
        ops.drone.value = 0.0
        for h in ("1", "12"):                                          # every fleet 0
            ops.hub_select.value = h
            ops.unlimited.active = []
            ops.truck.value = 0.0
            ops.drone.value = 0.0
        out = v.session.wait(timeout=60)
        assert out.plan is None and "truck fleets carry at most 0 parcels/h" in out.error
        assert v.message.text == out.error
        kids = list(v.controls.children)
        assert kids[kids.index(ops.drone) + 1] is v.message               # the message is next to the control
        metrics = v.metrics.text
        assert "the last feasible plan is shown" in v.status.text and v.metrics.text == metrics
    finally:
        v.session.close()


def test_no_hub_or_fleet_controls_without_coordinates_or_fleets(networks_dir, lm, sioux):
    wpg = load_scenario("winnipeg", data_dir=networks_dir)            # no node coordinates
    v = ExplorerApp(wpg, lm, Settings.of_scenario(wpg, drones=False), curve=False).make_document(Document())
    try:
        assert v.ops.widgets == [] and v.settings().hubs is None
    finally:
        v.session.close()
    v = _view(sioux, lm)                                               # one hub, no fleets: hubs only
    try:
        assert v.ops.clickable and not v.ops.has_fleets
        assert [w.name for w in v.ops.widgets] == ["hubs_help", "reset_hubs"]
    finally:
        v.session.close()


def test_past_the_most_pages_a_page_says_so_and_starts_no_solver(sioux, lm):
    app = ExplorerApp(sioux, lm, Settings.of_scenario(sioux), curve=False, max_sessions=2)
    views_ = [app.make_document(Document()) for _ in range(2)]
    try:
        doc = Document()
        assert app.make_document(doc) is None and len(app.sessions) == 2
        (div,) = doc.roots
        assert div.name == "message" and div.text.startswith("2 explorer pages are open")
        assert doc.title == "bimodal explore: too many pages"
    finally:
        for v in views_:
            v.session.close()
