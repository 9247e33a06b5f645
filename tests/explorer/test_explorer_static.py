"""The static plan page (``bimodal solve --out`` writes ``<stem>.html``), without a browser.

The same page in headless Chromium (loads from disk, no console errors, every edge drawn)
is in test_explorer_browser.py.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("bokeh")

from bimodal import Plan, default_latency_model, load_scenario, plan  # noqa: E402
from bimodal.explorer import views  # noqa: E402
from bimodal.explorer.static import plan_document, plan_html, write_plan_html  # noqa: E402


def _models(layout) -> dict:
    """The named models under ``layout``."""
    from bokeh.document import Document

    doc = Document()
    doc.add_root(layout)
    return {m.name: m for m in doc.models if getattr(m, "name", None)}


def test_solve_out_writes_a_self_contained_page_per_plan(networks_dir, tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "BIMODAL_DATA": str(networks_dir)}
    r = subprocess.run([sys.executable, "-m", "bimodal.cli", "solve", "sioux-falls-hubs", "--gamma", "0.5",
                        "--drones", "--out", str(out)], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    pages = sorted(out.glob("*.html"))
    assert [p.name for p in pages] == ["sioux-falls-hubs_g0.5_drones.html"]
    text = pages[0].read_text(encoding="utf-8")
    # Bokeh's JavaScript is in the file: no script or style sheet from a server (BokehJS's own
    # code mentions a MathJax CDN, loaded only for LaTeX labels; the browser test sees no request)
    tags = re.findall(r"<(?:script|link)\b[^>]*>", text, flags=re.I)
    assert tags and not [t for t in tags if re.search(r"\s(?:src|href)\s*=", t)], tags
    assert "Bokeh" in text and len(text) > 500_000
    assert not list(out.glob(".*"))                      # nothing half-written left beside it
    # the page's map is the plan's as read back from its JSON (no re-solving)
    p = Plan.read(out / "sioux-falls-hubs_g0.5_drones.json", data_dir=networks_dir)
    n_edges = p.scenario.network.n_edges
    docs = re.findall(r'<script type="application/json"[^>]*>(.*?)</script>', text, flags=re.S)
    assert len(docs) == 1 and json.loads(docs[0])        # the document is embedded, not fetched
    assert f"{n_edges:,} roads" in text
    m = _models(plan_document(p))
    assert len(m["edges"].data["from"]) == n_edges
    drawn = [e for k in range(-1, 8) for e in m[f"edges_bin_{k}"].data["e"][::3].tolist()]
    assert sorted(drawn) == list(range(n_edges))           # every edge in exactly one colour step
    assert f"{p.metrics.parcel_latency_min:.4f} min" in m["metrics"].text


def test_the_page_is_the_plans_map_with_hubs_flights_and_legend(networks_dir, tmp_path):
    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    p = plan(sc, default_latency_model(), gamma=0.5)
    m = _models(plan_document(p))
    assert m["hubs"].data["node"] == sc.network.node_ids[sc.ops.hubs.node].astype(int).tolist()
    assert len(m["flights"].data["x"]) == 3 * views.drone_flights(p)["node"].size > 0
    np.testing.assert_allclose(m["edges"].data["truck_flow_veh_h"], views.edge_columns(p)["truck_flow_veh_h"])
    assert m["edge_colour_bar"].title.startswith("truck flow, veh/h")
    assert m["colour_by"].labels == ["colour: truck flow", "colour: % latency increase"]
    assert m["colour_by"].js_property_callbacks            # the switch works without a server
    items = [it.label.value for it in m["map"].legend[0].items]
    assert {"no trucks", "drone flights in use", "hubs"} <= set(items)
    # hovers name their units
    tips = [t for tool in m["map"].tools if hasattr(tool, "tooltips") and tool.tooltips for t in tool.tooltips]
    assert ("demand", "@demand_parcels_h{0,0.0} parcels/h") in tips and ("cost", "@cost_usd_h{0,0.00} $/h") in tips
    path = write_plan_html(p, tmp_path / "p.html")
    assert path.read_text(encoding="utf-8") .startswith("<!DOCTYPE html>")


def test_a_plan_without_coordinates_still_has_a_page():
    sc = load_scenario("example")
    p = plan(sc, default_latency_model(), gamma=1.0, drones=False)
    text = plan_html(p)
    assert f"{sc.network.n_edges:,} roads" in text


def test_the_colour_switch_carries_the_other_colouring_only_once(networks_dir):
    """The first colouring is the lines' own data (kept aside in the page on the first switch),
    not written a second time: the switch's sources are the other mode's colour steps."""
    from bokeh.models import ColumnDataSource

    from bimodal.explorer.figures import EDGE_MODES, plan_map

    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    p = plan(sc, default_latency_model(), gamma=0.5)
    layout = plan_document(p)
    m = _models(layout)
    args = m["colour_by"].js_property_callbacks["change:active"][0].args
    lines = [m[f"edges_bin_{k}"] for k in range(-1, 8)]
    assert list(args["targets"]) == lines and len(args["alts"]) == len(EDGE_MODES) - 1
    ref = plan_map(p)
    for mode, sources in zip(EDGE_MODES[1:], args["alts"]):
        for src, cols in zip(sources, ref.binned(p, mode)):
            assert set(src.data) == set(cols)
            for key in cols:
                np.testing.assert_array_equal(src.data[key], cols[key])
    for src, cols in zip(lines, ref.binned(p, EDGE_MODES[0])):  # the page opens on the first mode
        np.testing.assert_array_equal(src.data["e"], cols["e"])
    with_lines = [s for s in layout.document.models if isinstance(s, ColumnDataSource) and "e" in s.data and "x" in s.data]
    assert len(with_lines) == len(lines) * len(EDGE_MODES) + 1  # + the edges outside the fit domain
    assert "bimodal_first" in m["colour_by"].js_property_callbacks["change:active"][0].code
