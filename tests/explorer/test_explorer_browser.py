"""The explorer in a real browser: headless Chromium driven by Playwright.

The browser is the system's Chromium where there is one (``chromium``, ``chromium-browser`` or
``google-chrome`` on PATH; ``.ci/run`` installs Debian's ``chromium``), else Playwright's own
build, which ``python -m playwright install chromium`` downloads once (nothing is downloaded at
test time). Without either, the tests skip and say so. A screenshot of each state is kept as
a PNG in $BIMODAL_TEST_ARTIFACTS if set, else in the test's tmp_path (the path is printed).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest

pytest.importorskip("bokeh")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")

from bimodal import default_latency_model, load_scenario, plan  # noqa: E402
from bimodal.errors import BimodalError  # noqa: E402
from bimodal.explorer.server import ExplorerServer, build_app, free_port, load_target  # noqa: E402
from tile_server import tile_server  # noqa: E402,F401  (the fixture)

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-default-apps", "--disable-extensions"]

DOC = "Bokeh.documents[0]"

# what each page logged since it was last opened: console errors, uncaught exceptions, hosts asked
_LOGS: dict[int, dict] = {}


def _watch(page):
    """Record the page's console errors, uncaught exceptions and the hosts it sends requests to."""
    log = _LOGS[id(page)] = {"errors": [], "hosts": set()}

    def host(url: str) -> None:
        u = urlparse(url)
        if u.scheme in ("http", "https", "ws", "wss"):
            log["hosts"].add(u.hostname)

    page.on("console", lambda m: m.type == "error" and log["errors"].append(f"console: {m.text} ({m.location})"))
    page.on("pageerror", lambda e: log["errors"].append(f"pageerror: {e}"))
    page.on("request", lambda r: host(r.url))
    page.on("websocket", lambda w: host(w.url))
    page.set_default_timeout(60_000)
    page.set_default_navigation_timeout(120_000)
    return page


@pytest.fixture(scope="module")
def browser():
    pw = sync_api.sync_playwright().start()
    try:
        if CHROMIUM is None and not Path(pw.chromium.executable_path).exists():
            pytest.skip("browser tests need Chromium: none on PATH (chromium, chromium-browser, google-chrome; "
                        "apt-get install chromium) and Playwright's own is not installed "
                        "(python -m playwright install chromium)")
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        print(f"\nbrowser: {CHROMIUM or pw.chromium.executable_path} (Chromium {chromium.version})")
        context = chromium.new_context(viewport={"width": 1400, "height": 1000}, accept_downloads=True)
        yield _watch(context.new_page())
        context.close()
        chromium.close()
    finally:
        pw.stop()


def _serve(name, networks_dir, **kw):
    app = build_app(load_target(name, data_dir=networks_dir), **kw)
    return ExplorerServer(app, port=free_port()).start_in_thread()


def _js(page, expr):
    return page.evaluate(f"() => ({expr})")


def _run(page, statements: str) -> None:
    page.evaluate(f"() => {{ {statements}; }}")


def _wait(page, expr, timeout=90.0, what=""):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            v = _js(page, expr)
        except sync_api.Error:       # the page is navigating: its old context is gone
            v = None
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what or expr}")


def _model(name, attr="text"):
    return f"{DOC}.get_model_by_name('{name}').{attr}"


def _open(page, url):
    page.goto("about:blank")
    _LOGS[id(page)]["errors"].clear()
    _LOGS[id(page)]["hosts"].clear()
    page.goto(url)
    _wait(page, f"window.Bokeh && Bokeh.documents.length > 0 && {DOC}.get_model_by_name('metrics') != null",
          what="the page's Bokeh document")
    # rendered: the map's canvas exists in the page (inside Bokeh's shadow roots)
    _wait(page, "(() => { const walk = (r) => { for (const el of r.querySelectorAll('*')) { "
                "if (el.tagName === 'CANVAS' && el.width > 100) return true; "
                "if (el.shadowRoot && walk(el.shadowRoot)) return true; } return false; }; return walk(document); })()",
          what="a drawn canvas")


def _page_text(page) -> str:
    """The visible text of the page, through Bokeh's shadow roots."""
    return _js(page, "(() => { let out = []; const walk = (r) => { for (const el of r.querySelectorAll('*')) { "
                     "if (el.shadowRoot) walk(el.shadowRoot); if (el.children.length === 0 && el.textContent) "
                     "out.push(el.textContent); } }; walk(document); return out.join('\\n'); })()")


def _hover(page, x: float, y: float) -> str:
    """Move the mouse to the map's data point (x, y) (km) and return the page's text there after."""
    pos = page.evaluate("""([x, y]) => {
      const idx = Bokeh.index; const roots = idx instanceof Map ? [...idx.values()] : Object.values(idx);
      const find = (w) => { if (w.model && w.model.name === 'map') return w;
                            for (const c of (w.child_views || [])) { const r = find(c); if (r) return r; } return null; };
      let pv = null; for (const r of roots) { pv = find(r); if (pv) break; }
      const b = pv.canvas_view.el.getBoundingClientRect();
      return [b.left + pv.frame.x_scale.compute(x), b.top + pv.frame.y_scale.compute(y)];
    }""", [float(x), float(y)])
    page.mouse.move(0, 0)
    page.mouse.move(pos[0], pos[1])
    time.sleep(0.5)
    return _page_text(page)


def _shot(page, path: Path) -> Path:
    keep = os.environ.get("BIMODAL_TEST_ARTIFACTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        path = Path(keep) / path.name
    page.screenshot(path=str(path))
    print(f"screenshot: {path}")
    return path


def _assert_png_not_blank(path: Path) -> None:
    from PIL import Image

    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.shape[0] >= 500 and img.shape[1] >= 800
    colours = np.unique(img.reshape(-1, 3)[::7], axis=0)
    assert len(colours) > 50, f"{path} looks blank ({len(colours)} colours)"
    assert (img.std(axis=(0, 1)) > 10).all()


def _console_errors(page) -> list[str]:
    return list(_LOGS[id(page)]["errors"])


def _requested_hosts(page) -> set[str]:
    return set(_LOGS[id(page)]["hosts"])


def test_sioux_falls_replans_in_the_browser(browser, networks_dir, tmp_path):
    srv = _serve("sioux-falls", networks_dir)
    try:
        sc = load_scenario("sioux-falls", data_dir=networks_dir)
        model = srv.app.model
        _open(browser, srv.url)
        _wait(browser, f"{_model('tradeoff', 'title.text')}.startsWith('trade-off over gamma (0 to 1')",
              what="the trade-off curve")
        assert _js(browser, f"{_model('edges', 'data')}['from'].length") == sc.network.n_edges
        drawn = _js(browser, f"[...Array({srv.app.scenario.network.n_edges and 9}).keys()].reduce((a, k) => a + "
                             f"({DOC}.get_model_by_name('edges_bin_' + (k - 1)).data.e.length), 0)")
        assert drawn == 3 * sc.network.n_edges                 # every edge in exactly one colour step
        # the hover's formatter (BokehJS runs it) gives an edge's numbers with units
        row = srv.app.first_plan.edge_table()[3]
        hover = _js(browser, f"(() => {{ for (const m of {DOC}.all_models) if (m.type === 'CustomJSHover') return "
                             "['road', 'flow', 'nominal', 'latency', 'increase', 'domain'].map(f => m.format(3, f, {}));"
                             " })()")
        assert hover == [f"{row['from']} -> {row['to']} ({row['class']}, {row['length_km']:.3f} km)",
                         f"{row['truck_flow_veh_h']:,.1f} veh/h", f"{row['nominal_flow_veh_h']:,.0f} veh/h",
                         f"{row['latency_min']:.3f} min",
                         f"{(row['latency_increase_pct'] if row['truck_flow_veh_h'] > 1e-6 else 0.0):.2f} %",
                         "outside the latency fit (extrapolated)" if row["outside_fit_domain"]
                         else "inside the latency fit"]
        # real mouse hovers: a destination, then the middle of the busiest road
        v = srv.app.sessions[next(iter(srv.app.sessions))]
        text = _hover(browser, v.nodes.data["x"][0], v.nodes.data["y"][0])
        assert f"{v.nodes.data['demand_parcels_h'][0]:,.1f} parcels/h" in text and "share by truck" in text
        e = int(np.argmax(srv.app.first_plan.x_veh_h))
        mid = v.segs[e].mean(axis=0)
        text = _hover(browser, mid[0], mid[1])
        assert f"{srv.app.first_plan.x_veh_h[e]:,.1f} veh/h" in text and " km)" in text
        _shot(browser, tmp_path / "explore_sioux_falls_hover.png")
        body = browser.locator("body").bounding_box()            # off the map, as before: no hover tool shown
        browser.mouse.move(body["x"] + body["width"] / 2 - 600, body["y"] + body["height"] / 2 - 400)
        before = _js(browser, _model("metrics"))
        p05 = plan(sc, model, gamma=0.5, drones=True)
        assert f"{p05.metrics.parcel_latency_min:.4f} min" in before
        _assert_png_not_blank(_shot(browser, tmp_path / "explore_sioux_falls_start.png"))

        # drag the gamma slider with the mouse: it re-plans as it moves and ends on the last position
        handle = browser.evaluate_handle("() => { const out = []; const walk = (r) => { for (const el of "
                                         "r.querySelectorAll('*')) { if (el.classList && el.classList.contains("
                                         "'noUi-handle')) out.push(el); if (el.shadowRoot) walk(el.shadowRoot); } }; "
                                         "walk(document); return out[0]; }").as_element()
        box = handle.bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        browser.mouse.move(cx, cy)
        browser.mouse.down()
        for dx in (25, 50, 70):
            browser.mouse.move(cx + dx, cy)
        browser.mouse.up()
        dragged = _js(browser, _model("gamma", "value"))
        assert 0.6 <= dragged <= 0.8
        want = plan(sc, model, gamma=dragged, drones=True)
        _wait(browser, f"{_model('metrics')}.includes('gamma = {dragged:g},')", what="the dragged gamma's plan")
        assert f"{want.metrics.parcel_latency_min:.4f} min" in _js(browser, _model("metrics"))
        _shot(browser, tmp_path / "explore_sioux_falls_dragged.png")
        before = _js(browser, _model("metrics"))

        # set the gamma slider: the readout becomes exactly what the API gives for that gamma
        want = plan(sc, model, gamma=0.9, drones=True)
        t0 = time.perf_counter()
        _run(browser, f"{_model('gamma', 'value')} = 0.9")
        _wait(browser, f"{_model('metrics')} !== {json.dumps(before)}", what="new metrics")
        seconds = time.perf_counter() - t0
        after = _js(browser, _model("metrics"))
        assert f"{want.metrics.parcel_latency_min:.4f} min" in after
        assert f"{want.metrics.societal_latency_min:.4f} min" in after and "gamma = 0.9" in after
        _wait(browser, f"{_model('current_point', 'data')}.y[0] === {want.metrics.parcel_latency_min!r}",
              what="the current point on the trade-off curve")
        assert f"{want.metrics.parcel_latency_min:.4f} min" in _page_text(browser)   # drawn, not only synced
        print(f"sioux-falls: slider to new readout in the browser {seconds:.3f} s")
        assert seconds < 5.0
        _assert_png_not_blank(_shot(browser, tmp_path / "explore_sioux_falls_gamma09.png"))

        # a download gives the API's plan for the current settings
        href = _js(browser, f"{_model('downloads')}.match(/href='([^']+plan.json[^']*)'/)[1]")
        doc = json.loads(browser.evaluate("(url) => fetch(url).then(r => r.text())", href))
        assert doc["schema"] == "bimodal.plan/1" and doc["gamma"] == 0.9
        assert doc["parcel_latency_min"] == want.metrics.parcel_latency_min
        np.testing.assert_allclose(doc["x_veh_h"], want.x_veh_h, rtol=1e-9, atol=1e-9)

        # an infeasible budget shows the planner's message next to the controls; the plan stays
        with pytest.raises(BimodalError) as err:
            plan(sc, model, gamma=0.9, drones=True, budget_usd_h=0.0)
        _run(browser, f"{_model('budget', 'value')} = 0")
        msg = _wait(browser, f"{_model('message')}", what="the planner's message")
        assert msg == " ".join(str(err.value).split())
        assert _js(browser, _model("metrics")) == after
        assert "cheapest feasible budget" in _page_text(browser)
        _assert_png_not_blank(_shot(browser, tmp_path / "explore_sioux_falls_infeasible.png"))

        # the colour switch and the drone switch
        _run(browser, f"{_model('colour_by', 'active')} = 1")
        _wait(browser, f"{_model('edge_colour_bar', 'title')}.startsWith('latency increase')", what="recolour")
        _run(browser, f"{_model('budget', 'value')} = {sc.budget_usd_h}; {_model('drones', 'active')} = false")
        _wait(browser, f"{_model('metrics')}.includes('drones off')", what="the plan without drones")
        assert _js(browser, _model("message")) == ""
        _assert_png_not_blank(_shot(browser, tmp_path / "explore_sioux_falls_nodrones_latency.png"))

        assert _console_errors(browser) == []
        hosts = _requested_hosts(browser)
        assert hosts and hosts <= {"127.0.0.1"}, hosts        # nothing fetched from anywhere else

        # a second browser session starts from the scenario's settings, not from the first one's
        mine = _js(browser, _model("metrics"))
        tab = _watch(browser.context.new_page())
        try:
            _open(tab, srv.url)
            assert _js(tab, _model("gamma", "value")) == 0.5
            assert _js(tab, _model("drones", "active")) is True
            assert f"{p05.metrics.parcel_latency_min:.4f} min" in _js(tab, _model("metrics"))
            _run(tab, f"{_model('gamma', 'value')} = 0.2")
            _wait(tab, f"{_model('metrics')}.includes('gamma = 0.2,')", what="the second session's plan")
            assert _console_errors(tab) == []
        finally:
            tab.close()
            _LOGS.pop(id(tab), None)
        assert _js(browser, _model("metrics")) == mine      # the first session did not move
        assert len(srv.app.sessions) >= 2
    finally:
        srv.stop()


SPEED = {}  # scenario -> seconds from the slider's change to the new readout in the browser


@pytest.mark.parametrize("name,render", [("example", "canvas"), ("sioux-falls", "webgl"), ("sioux-falls-hubs", "canvas"),
                                         ("anaheim", "canvas"), ("chicago-sketch", "canvas"),
                                         ("chicago-regional", "canvas"), ("chicago-regional-hubs", "canvas")])
def test_each_scenario_loads_draws_every_edge_and_replans(browser, networks_dir, tmp_path, name, render):
    srv = _serve(name, networks_dir, curve=False, render=render)
    try:
        sc = srv.app.scenario
        _open(browser, srv.url)
        assert _js(browser, f"{_model('map', 'output_backend')}") == render
        n_steps = len(srv.app.sessions[next(iter(srv.app.sessions))].bin_sources)
        drawn = _js(browser, f"[...Array({n_steps}).keys()].reduce((a, k) => a + "
                             f"({DOC}.get_model_by_name('edges_bin_' + (k - 1)).data.e.length), 0)")
        assert drawn == 3 * sc.network.n_edges
        want = plan(sc, srv.app.model, gamma=0.8, drones=True,
                    formulation=None if srv.app.initial.formulation == sc.formulation else srv.app.initial.formulation)
        before = _js(browser, _model("metrics"))
        t0 = time.perf_counter()
        # as a release of the slider does (large networks re-plan on release, small ones as it moves)
        _run(browser, f"{_model('gamma', 'value')} = 0.8; {_model('gamma', 'value_throttled')} = 0.8")
        _wait(browser, f"{_model('metrics')} !== {json.dumps(before)}", what="new metrics")
        SPEED[name] = seconds = time.perf_counter() - t0
        assert f"{want.metrics.parcel_latency_min:.4f} min" in _js(browser, _model("metrics"))
        print(f"{name} ({render}): slider to new readout in the browser {seconds:.3f} s "
              f"(the plan's build + solve {want.build_seconds + want.solve_seconds:.3f} s)")
        assert seconds < 15.0
        live = srv.app.first_plan.build_seconds + srv.app.first_plan.solve_seconds < 0.25
        assert ("while a slider moves" if live else "when a slider is released") in _js(browser, _model("header"))
        _assert_png_not_blank(_shot(browser, tmp_path / f"explore_{name}_{render}.png"))
        assert _console_errors(browser) == []
    finally:
        srv.stop()


def test_the_static_plan_page_loads_from_disk_with_no_network(browser, networks_dir, tmp_path):
    from bimodal.explorer.static import write_plan_html

    sc = load_scenario("sioux-falls-hubs", data_dir=networks_dir)
    p = plan(sc, default_latency_model(), gamma=0.5)
    path = write_plan_html(p, tmp_path / "plan.html")
    _open(browser, path.as_uri())
    assert _js(browser, f"{_model('edges', 'data')}['from'].length") == sc.network.n_edges
    drawn = _js(browser, f"[...Array(9).keys()].reduce((a, k) => a + "
                         f"({DOC}.get_model_by_name('edges_bin_' + (k - 1)).data.e.length), 0)")
    assert drawn == 3 * sc.network.n_edges
    assert f"{p.metrics.parcel_latency_min:.4f} min" in _page_text(browser)
    # the colour switch runs in the page (no server)
    _run(browser, f"{_model('colour_by', 'active')} = 1")
    _wait(browser, f"{_model('edge_colour_bar', 'title')}.startsWith('latency increase')", what="recolour")
    _assert_png_not_blank(_shot(browser, tmp_path / "static_sioux_falls_hubs.png"))
    assert _console_errors(browser) == []
    assert _requested_hosts(browser) == set()             # nothing fetched over the network


def _click(page, x: float, y: float) -> None:
    """Click the map at its data point (x, y) (km)."""
    _hover(page, x, y)
    page.mouse.down()
    page.mouse.up()


def test_clicking_a_node_makes_it_a_hub_and_fleets_replan(browser, networks_dir, tmp_path):
    srv = _serve("sioux-falls-hubs", networks_dir, curve=False)
    try:
        sc = srv.app.scenario
        _open(browser, srv.url)
        v = srv.app.sessions[next(iter(srv.app.sessions))]
        k = v.nodes.data["i"].index(14)
        _click(browser, v.nodes.data["x"][k], v.nodes.data["y"][k])
        _wait(browser, f"{_model('hubs', 'data')}.i.length === 4", what="a fourth hub")
        want = plan(session_for(sc, hubs=(9, 1, 12, 14)), srv.app.model, gamma=0.5)
        _wait(browser, f"{_model('metrics')}.includes('{want.metrics.parcel_latency_min:.4f} min')",
              what="the plan with four hubs")
        assert "(4: 10, 2, 13, 15)" in _js(browser, _model("hubs_help"))
        _shot(browser, tmp_path / "explore_hubs_clicked.png")
        # every fleet 0: the planner's message appears under the fleet control
        for h in (9, 1, 12, 14):     # one hub at a time, each step seen by the server before the next
            _run(browser, f"{_model('fleet_hub', 'value')} = '{h}'")
            want_active = [j for j, f in enumerate(v.ops.fleets[h]) if not np.isfinite(f)]
            _wait(browser, f"JSON.stringify({_model('fleet_unlimited', 'active')}) === '{json.dumps(want_active)}'",
                  what=f"hub {h}'s fleets in the controls")
            _run(browser, f"{_model('fleet_unlimited', 'active')} = []")
            _wait_py(lambda: all(np.isfinite(v.ops.fleets[h])), what="the limits on")
            _run(browser, f"{_model('truck_fleet', 'value')} = 0; {_model('drone_fleet', 'value')} = 0")
            _wait_py(lambda: v.ops.fleets[h] == [0.0, 0.0], what=f"hub {h}'s fleets at 0")
        msg = _wait(browser, f"{_model('message')}.includes('truck fleets carry at most 0 parcels/h') && "
                             f"{_model('message')}", what="the planner's message")
        assert msg == v.session.latest.error
        kids = list(v.controls.children)
        assert kids[kids.index(v.message) - 1] in (v.ops.truck, v.ops.drone)   # next to the fleet control
        assert "the last feasible plan is shown" in _js(browser, _model("status"))
        _assert_png_not_blank(_shot(browser, tmp_path / "explore_fleets_infeasible.png"))
        assert _console_errors(browser) == []
    finally:
        srv.stop()


def _wait_py(cond, timeout=60.0, what=""):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def session_for(sc, **changes):
    from bimodal.explorer.session import Settings, scenario_for

    return scenario_for(sc, Settings.of_scenario(sc).replace(**changes))


def test_a_served_folder_switches_files_on_the_page_and_shows_refusals(browser, tmp_path):
    from importlib import resources

    from bimodal.explorer.folder import FolderApp, ServedFolder

    root = tmp_path / "root"
    root.mkdir()
    (root / "example.toml").write_text((resources.files("bimodal") / "scenarios" / "example.toml").read_text(
        encoding="utf-8"), encoding="utf-8")
    sc = load_scenario(str(root / "example.toml"))
    want = plan(sc, default_latency_model(), gamma=1.0, drones=False)
    rel = want.write(root / "plans")["json"].relative_to(root).as_posix()
    srv = ExplorerServer(FolderApp(ServedFolder(root), curve=False), port=free_port()).start_in_thread()
    try:
        _open(browser, srv.url)
        assert _js(browser, _model("file", "options")) == ["example.toml", rel]
        assert _js(browser, _model("file", "value")) == "example.toml"
        _run(browser, f"{_model('file', 'value')} = {json.dumps(rel)}")
        _wait(browser, f"window.location.search.includes('plans') && window.Bokeh && Bokeh.documents.length > 0 && "
                       f"{DOC}.get_model_by_name('metrics') != null && {_model('metrics')}.includes('drones off')",
              what="the plan's page")
        assert f"{want.metrics.parcel_latency_min:.4f} min" in _js(browser, _model("metrics"))
        assert _console_errors(browser) == []
        browser.goto(srv.url + "?file=../../etc/passwd.toml")
        msg = _wait(browser, f"window.Bokeh && Bokeh.documents.length > 0 && {_model('message')}", what="the refusal")
        assert "refused: " in msg and "in the name; only files inside the served folder" in msg
        assert _js(browser, _model("file", "value")) == ""
        _shot(browser, tmp_path / "explore_folder_refused.png")
    finally:
        srv.stop()


def test_a_base_map_loads_its_tiles_and_offline_the_page_has_none(browser, networks_dir, tile_server, tmp_path):
    srv = _serve("sioux-falls", networks_dir, curve=False, tiles=tile_server.url)
    try:
        _open(browser, srv.url)
        kinds = _js(browser, f"{_model('map', 'renderers')}.map(r => r.type)")
        assert kinds[0] == "TileRenderer"
        assert _js(browser, f"{_model('base_map', 'tile_source')}.url").lower() == tile_server.url.lower()
        end = time.monotonic() + 30
        while len(tile_server.hits) < 3 and time.monotonic() < end:   # the browser fetched tiles
            time.sleep(0.1)
        assert len(tile_server.hits) >= 3
        assert f"{srv.app.first_plan.metrics.parcel_latency_min:.4f} min" in _js(browser, _model("metrics"))
        _assert_png_not_blank(_shot(browser, tmp_path / "explore_tiles.png"))
        assert _console_errors(browser) == []
        assert _requested_hosts(browser) <= {"127.0.0.1"}
    finally:
        srv.stop()
    # offline: the tile server does not answer, so the page asks for no tile and says why
    down = f"http://127.0.0.1:{free_port()}/{{z}}/{{x}}/{{y}}.png"
    srv = _serve("sioux-falls", networks_dir, curve=False, tiles=down)
    try:
        _open(browser, srv.url)
        assert "TileRenderer" not in _js(browser, f"{_model('map', 'renderers')}.map(r => r.type)")
        assert "no base map: 127.0.0.1 did not answer" in _js(browser, _model("header"))
        assert _console_errors(browser) == []
    finally:
        srv.stop()


def test_the_installed_command_serves_a_page_that_replans_in_its_solver_process(browser, networks_dir, tmp_path):
    import subprocess
    import sys

    exe = Path(sys.executable).with_name("bimodal")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "bimodal.cli"]
    port = free_port()
    proc = subprocess.Popen(cmd + ["explore", "sioux-falls", "--port", str(port)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "BIMODAL_DATA": str(networks_dir)})
    try:
        assert f"http://127.0.0.1:{port}/" in proc.stdout.readline()
        _open(browser, f"http://127.0.0.1:{port}/")
        want = plan(load_scenario("sioux-falls", data_dir=networks_dir), default_latency_model(), gamma=0.3)
        _run(browser, f"{_model('gamma', 'value')} = 0.3")
        _wait(browser, f"{_model('metrics')}.includes('gamma = 0.3,')", what="the plan at gamma 0.3")
        assert f"{want.metrics.parcel_latency_min:.4f} min" in _js(browser, _model("metrics"))
        assert _console_errors(browser) == []
    finally:
        proc.terminate()
        proc.wait(20)
    assert proc.returncode is not None
