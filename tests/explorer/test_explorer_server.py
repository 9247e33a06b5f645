"""The explorer's server over HTTP (no browser): offline assets, downloads, refusals, the CLI."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import urllib.error
import urllib.request

import pytest

pytest.importorskip("bokeh")

from bimodal import Plan, load_scenario, plan  # noqa: E402
from bimodal.errors import InputError  # noqa: E402
from bimodal.explorer.downloads import download_bytes  # noqa: E402
from bimodal.explorer.server import ExplorerServer, build_app, free_port, load_target  # noqa: E402


@pytest.fixture(scope="module")
def server(networks_dir):
    app = build_app(load_target("sioux-falls", data_dir=networks_dir), curve=False)
    srv = ExplorerServer(app, port=free_port()).start_in_thread()
    yield srv
    srv.stop()


def _get(url: str) -> tuple[int, bytes, dict]:
    try:
        with urllib.request.urlopen(url, timeout=30) as r:
            return r.status, r.read(), dict(r.headers)
    except urllib.error.HTTPError as err:
        return err.code, err.read(), dict(err.headers)


def test_the_page_uses_only_its_own_assets(server):
    assert server.host == "127.0.0.1" and server.url.startswith("http://127.0.0.1:")
    status, body, _ = _get(server.url)
    assert status == 200
    page = body.decode()
    refs = re.findall(r"""(?:src|href)\s*=\s*["']([^"']+)["']""", page)
    assert refs and all(r.startswith("/static/") for r in refs), refs
    assert not re.search(r"https?://(?!127\.0\.0\.1|localhost)", page)
    for r in refs:  # every script is served from the installed package
        st, js, _ = _get(server.url.rstrip("/") + r)
        assert st == 200 and len(js) > 1000


def test_downloads_are_the_sessions_plan_and_nothing_else_is_served(server, networks_dir, tmp_path):
    n0 = len(server.app.sessions)
    assert _get(server.url)[0] == 200               # the page request makes a session (its document)
    views = list(server.app.sessions.values())
    assert len(views) == n0 + 1
    v = views[-1]
    base = server.url + f"download/{v.token}/"
    st, body, headers = _get(base + "plan.json")
    assert st == 200 and headers["Content-Type"].startswith("application/json")
    assert "attachment" in headers["Content-Disposition"]
    assert body == download_bytes(v.plan, "plan.json")
    f = tmp_path / "plan.json"
    f.write_bytes(body)
    q = Plan.read(f, data_dir=networks_dir)             # a real plan file, read back without re-solving
    api = plan(load_scenario("sioux-falls", data_dir=networks_dir), server.app.model, gamma=0.5, drones=True)
    assert q.metrics.parcel_latency_min == pytest.approx(api.metrics.parcel_latency_min, rel=1e-9)
    st, body, _ = _get(base + "edges.csv")
    assert st == 200 and body == download_bytes(v.plan, "edges.csv")
    st, body, headers = _get(base + "plan.geojson")       # Sioux Falls is in lon/lat
    assert st == 200 and headers["Content-Type"] == "application/geo+json"
    from bimodal.geojson import write_plan_geojson
    assert body == write_plan_geojson(v.plan, tmp_path / "api.geojson").read_bytes()
    assert "attachment" in headers["Content-Disposition"] and ".geojson" in headers["Content-Disposition"]
    st, body, headers = _get(base + "plan.png")
    assert st == 200 and body[:8] == b"\x89PNG\r\n\x1a\n" and headers["Content-Type"] == "image/png"
    for bad in (f"download/{v.token}/../../pyproject.toml", f"download/{v.token}/paths.csv",
                "download/not-a-session-token/plan.json", f"download/{v.token}%2F..%2F/plan.json",
                "download/../../etc/passwd", "static/../../../../etc/passwd"):
        assert _get(server.url + bad)[0] in (403, 404), bad


def test_no_geojson_where_the_network_is_not_on_the_earth():
    t = load_target("example")                       # planar coordinates without an EPSG code
    app = build_app(t, curve=False)
    srv = ExplorerServer(app, port=free_port()).start_in_thread()
    try:
        assert _get(srv.url)[0] == 200
        v = list(app.sessions.values())[-1]
        assert "plan.geojson" not in v.downloads.text
        assert _get(srv.url + f"download/{v.token}/plan.geojson")[0] == 404
        assert _get(srv.url + f"download/{v.token}/plan.json")[0] == 200
    finally:
        srv.stop()


def test_load_target_reads_scenarios_and_plans(networks_dir, tmp_path):
    t = load_target("example")
    assert t.scenario.name == "example" and t.plan is None
    p = plan(t.scenario, t.model, gamma=1.0, drones=False)
    files = p.write(tmp_path)
    t2 = load_target(str(files["json"]))
    assert t2.plan is not None and t2.plan.gamma == 1.0 and t2.plan.drones is False
    app = build_app(t2, curve=False)
    assert app.initial.gamma == 1.0 and app.initial.drones is False
    with pytest.raises(InputError, match="latency_model"):
        load_target(str(files["json"]), latency_model=tmp_path / "m.json")
    with pytest.raises(InputError, match="render is 'svg'"):
        build_app(t, render="svg")
    with pytest.raises(InputError, match="no such scenario"):
        load_target("no-such-scenario")


def test_the_cli_prints_its_address_and_binds_localhost(networks_dir):
    port = free_port()
    env = {**os.environ, "BIMODAL_DATA": str(networks_dir)}
    proc = subprocess.Popen([sys.executable, "-m", "bimodal.cli", "explore", "example", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in line and "example" in line
        st, body, _ = _get(f"http://127.0.0.1:{port}/")
        assert st == 200 and b"bokeh" in body
    finally:
        proc.terminate()
        proc.wait(20)


def test_the_cli_refuses_a_bad_port_in_one_line():
    r = subprocess.run([sys.executable, "-m", "bimodal.cli", "explore", "example", "--port", "70000"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["error: --port is 70000, expected 0..65535"]
