"""The optional base map under the explorer's map: which tiles, and whether they can be had.

A base map is drawn only where it is asked for (``bimodal explore --tiles``; off by
default) and the network is in lon/lat (the map is then drawn in Web Mercator, EPSG:3857,
see :func:`.views.geometry`). Before the page asks the browser for tiles the server checks,
once, that the tile server answers (:func:`reachable`): offline, the page has no tile layer
and says so, so that no browser request fails and nothing is logged on the page.
"""

from __future__ import annotations

import urllib.error
import urllib.request
from dataclasses import dataclass
from urllib.parse import urlparse

from ..errors import InputError

__all__ = ["TileSpec", "tile_spec", "reachable", "DEFAULT_PROVIDER"]

#: The xyzservices provider of ``--tiles``.
DEFAULT_PROVIDER = "OpenStreetMap.Mapnik"


@dataclass(frozen=True)
class TileSpec:
    """An XYZ tile layer: the URL template (``{z}``, ``{x}``, ``{y}``) and its attribution (HTML)."""

    url: str
    attribution: str
    name: str

    @property
    def host(self) -> str:
        return urlparse(self.url).hostname or self.url


def tile_spec(tiles: bool | str | None) -> TileSpec | None:
    """``None``/``False``: no base map; ``True``: :data:`DEFAULT_PROVIDER`; an xyzservices
    provider name (``"OpenStreetMap.HOT"``); or an ``http(s)`` URL template with ``{z}``,
    ``{x}`` and ``{y}``.

    Raises
    ------
    InputError
        An unknown provider, a provider that needs an API key, or a template that is not one
        (``parameter="tiles"``).
    """
    if tiles is None or tiles is False:
        return None
    if tiles is True:
        tiles = DEFAULT_PROVIDER
    t = str(tiles)
    if "{z}" in t:
        u = urlparse(t)
        if u.scheme not in ("http", "https") or not u.hostname or not all(k in t for k in ("{x}", "{y}")):
            raise InputError(f"tiles is {t!r}, expected an http(s) URL template with {{z}}, {{x}} and {{y}}",
                             parameter="tiles", value=t)
        return TileSpec(url=t, attribution=f"tiles: {u.hostname}", name=u.hostname)
    import xyzservices

    try:
        prov = xyzservices.providers.query_name(t)
    except ValueError:
        raise InputError(f"tiles is {t!r}: no such xyzservices provider (e.g. {DEFAULT_PROVIDER})", parameter="tiles", value=t) from None
    if prov.requires_token():
        raise InputError(f"tiles is {t!r}: that provider needs an API key", parameter="tiles", value=t)
    return TileSpec(url=prov.build_url(scale_factor=None), attribution=prov.html_attribution, name=prov.name)


def reachable(spec: TileSpec, timeout_s: float = 3.0) -> bool:
    """Whether the tile server gives the world tile (z = 0) within ``timeout_s``."""
    url = spec.url.replace("{z}", "0").replace("{x}", "0").replace("{y}", "0").replace("{s}", "a")
    req = urllib.request.Request(url, headers={"User-Agent": "bimodal-explore (https://pypi.org/project/bimodal)"})
    try:
        with urllib.request.urlopen(req, timeout=timeout_s) as r:
            return 200 <= r.status < 300
    except (urllib.error.URLError, OSError, ValueError):
        return False
