"""The optional base map: only when asked for, only for lon/lat networks, dropped when offline.

A local tile server (conftest's ``tile_server``: one PNG for every tile) stands in for
OpenStreetMap; the browser side is in test_explorer_browser.py.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("bokeh")

from bimodal import default_latency_model, load_scenario, plan  # noqa: E402
from bimodal.errors import InputError  # noqa: E402
from bimodal.explorer import views  # noqa: E402
from bimodal.explorer.figures import plan_map  # noqa: E402
from bimodal.explorer.server import build_app, free_port, load_target  # noqa: E402
from bimodal.explorer.tiles import TileSpec, reachable, tile_spec  # noqa: E402
from tile_server import tile_server  # noqa: E402,F401  (the fixture)


@pytest.fixture(scope="module")
def sioux(networks_dir):
    return load_scenario("sioux-falls", data_dir=networks_dir)


def _tile_renderers(fig):
    from bokeh.models import TileRenderer

    return [r for r in fig.renderers if isinstance(r, TileRenderer)]


def test_tile_specs():
    osm = tile_spec(True)
    assert osm.url == "https://tile.openstreetmap.org/{z}/{x}/{y}.png" and "OpenStreetMap" in osm.attribution
    assert tile_spec(None) is None and tile_spec(False) is None
    own = tile_spec("http://127.0.0.1:9/{z}/{x}/{y}.png")
    assert own.host == "127.0.0.1"
    for bad, why in (("ftp://x/{z}/{x}/{y}", "URL template"), ("http://x/{z}/{x}.png", "URL template"),
                     ("No.Such.Provider", "no such xyzservices provider")):
        with pytest.raises(InputError, match=why) as err:
            tile_spec(bad)
        assert err.value.parameter == "tiles"


def test_the_tile_layer_is_there_only_when_asked_for_and_the_map_is_the_networks_lon_lat(sioux):
    from pyproj import Transformer

    p = plan(sioux, default_latency_model(), gamma=0.5)
    plain = plan_map(p)
    assert _tile_renderers(plain.figure) == [] and plain.geo.unit == "km"
    spec = TileSpec(url="http://127.0.0.1:9/{z}/{x}/{y}.png", attribution="test tiles", name="test")
    m = plan_map(p, tiles=spec)
    (tr,) = _tile_renderers(m.figure)
    assert tr.name == "base_map" and tr.tile_source.url == spec.url and tr.tile_source.attribution == "test tiles"
    assert m.figure.renderers[0] is tr                                   # under the roads
    assert m.geo.unit == "m" and m.figure.xaxis[0].axis_label == "longitude"
    # drawn in Web Mercator: back through pyproj they are the network's lon/lat
    back = Transformer.from_crs("EPSG:3857", "EPSG:4326", always_xy=True)
    lon, lat = back.transform(m.geo.xy[:, 0], m.geo.xy[:, 1])
    assert sioux.coord_system == "lonlat"
    np.testing.assert_allclose(np.c_[lon, lat], sioux.network.xy, atol=1e-9)
    dest = sioux.destinations
    np.testing.assert_allclose(m.nodes.data["x"], m.geo.xy[dest, 0])
    # the same plan in both: the edges drawn are the same edges
    assert sorted(np.concatenate([s.data["e"] for s in m.bin_sources]).tolist()) == \
        sorted(np.concatenate([s.data["e"] for s in plain.bin_sources]).tolist())
    with pytest.raises(InputError, match="needs a network in lon/lat; 'example' has planar coordinates"):
        views.geometry(load_scenario("example"), mercator=True)


def test_build_app_keeps_the_tiles_when_the_server_answers_and_drops_them_offline(networks_dir, tile_server):
    tgt = load_target("sioux-falls", data_dir=networks_dir)
    assert reachable(tile_spec(tile_server.url)) and tile_server.hits == ["/0/0/0.png"]
    app = build_app(tgt, curve=False, tiles=tile_server.url)
    assert app.tiles.url == tile_server.url and app.tiles_note == ""
    down = f"http://127.0.0.1:{free_port()}/{{z}}/{{x}}/{{y}}.png"   # nothing listens there: "offline"
    app = build_app(tgt, curve=False, tiles=down)
    assert app.tiles is None and app.tiles_note.startswith("no base map: 127.0.0.1 did not answer")
    assert build_app(tgt, curve=False).tiles is None                 # off by default
    with pytest.raises(InputError, match="planar coordinates"):
        build_app(load_target("example"), curve=False, tiles=tile_server.url)
