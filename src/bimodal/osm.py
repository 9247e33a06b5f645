"""OpenStreetMap -> a scenario network: GMNS ``node.csv`` / ``link.csv`` and a scenario TOML.

:func:`read_osm` reads an OSM XML file (``.osm``, also ``.osm.bz2``), an OSM PBF file
(``.osm.pbf``: its highway ways and their nodes are copied into OSM XML by pyosmium first,
since OSMnx reads no PBF; the ways counted as read are then the highway ways), an OSMnx
GraphML file (``.graphml``) or, with ``place``, fetches the drivable network of a named
place from OSM's servers (OSMnx ``graph_from_place``), and derives the road network's tables by these rules:

* **drivable ways**: a way whose ``highway`` is a key of :data:`HIGHWAY_CLASSES`, that is
  not an area (``area=yes``) and is open to motor vehicles: the most specific of
  ``motorcar``, ``motor_vehicle``, ``access`` that is tagged is not one of
  :data:`NO_ACCESS`. Footways, cycleways, paths, tracks, steps, ``service`` roads (drive
  ways, parking aisles), construction and everything else are dropped.
* **direction**: OSMnx's: ``oneway=yes/true/1`` (and roundabouts) one link in the way's
  direction, ``oneway=-1/reverse`` one link against it, otherwise a link each way.
* **lanes per direction**: a one-way way's ``lanes``; a two-way way's ``lanes:forward`` /
  ``lanes:backward``, else half its ``lanes`` rounded down (at least 1); untagged or
  unreadable: the class default (:data:`HIGHWAY_CLASSES`).
* **free speed**: ``maxspeed`` in km/h (``"30 mph"`` and ``"10 knots"`` converted; of
  several values ``"50;30"`` the lowest); untagged or not a number (``"none"``,
  ``"DE:urban"``, ``"walk"``): the class default.
* **capacity**: lanes x the class's capacity per lane (veh/h).
* **road class** of the latency model: ``three-lane`` (SPEC's 3-lane, 80 km/h road) where
  the link's capacity exceeds :data:`THREE_LANE_ABOVE_VEH_H` = 3,000 veh/h (the largest
  flow the two-lane road is calibrated for), ``two-lane`` otherwise; the scenario states
  it as ``[network.road_class] rule = "capacity-threshold"``.
* **length**: along the way's geometry, OSMnx's great-circle distance (Earth radius
  6,371,009 m) summed over its segments, in metres (``[network.length] unit = "m"``);
  below 1 m raised to 1 m (a link must have a length).
* **topology**: OSMnx's simplification (a link runs from junction to junction; a node is
  kept where the derived lanes, speed, capacity or class change), parallel links kept as
  links of their own, self-loops (a loop back to its junction) dropped, then only the
  largest strongly connected component kept (every node reaches every other; what lies
  outside it is counted in :attr:`OsmNetwork.dropped_nodes` / ``dropped_links``).
* **coordinates**: lon/lat in WGS 84 (EPSG:4326), recorded in ``config.csv`` (GMNS' ``crs``)
  and the scenario's ``[network.coordinates] epsg = 4326``.

:func:`write_scenario` writes the folder (atomically): ``node.csv`` (``node_id`` 1..n,
``osm_node_id``, ``x_coord`` lon, ``y_coord`` lat), ``link.csv`` (``length`` m, ``lanes``,
``capacity`` veh/h per lane, ``free_speed`` km/h, ``vdf_fftt`` min, ``road_class``,
``highway``, ``osm_way_id``, WKT ``geometry``), ``config.csv`` and ``scenario.toml``, which
``bimodal solve`` reads as it is. OSM has no traffic counts and no parcels: the scenario
**assumes** nominal flows of a share of capacity (``capacity-share``, default
:data:`DEFAULT_FLOW_SHARE`) and a uniform demand at every node (default
:data:`DEFAULT_PARCELS_H` parcels/h), both said in the file and, for the flows, in every
plan's assumptions; edit them before drawing conclusions.
"""

from __future__ import annotations

import ast
import contextlib
import csv
import io
import json
import math
import os
import re
import tempfile
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Iterator, NamedTuple
from xml.etree.ElementTree import ParseError

import numpy as np

from .errors import DataError, InputError
from .fileio import atomic_directory, check_replaceable_dir
from .network import freeze

__all__ = ["HighwayClass", "HIGHWAY_CLASSES", "NO_ACCESS", "THREE_LANE_ABOVE_VEH_H", "ROAD_CLASSES",
           "DEFAULT_FLOW_SHARE", "DEFAULT_PARCELS_H", "BUDGET_USD_PER_PARCEL", "MIN_LENGTH_M", "OsmNetwork",
           "read_osm", "write_scenario", "check_assumptions", "check_out_dir", "parse_maxspeed_km_h", "parse_lanes",
           "default_name", "default_folder"]


class HighwayClass(NamedTuple):
    """Defaults of one OSM ``highway`` class."""

    lanes: int  #: lanes per direction where the way has no usable lanes tag
    speed_km_h: float  #: free speed where it has no usable maxspeed tag
    capacity_veh_h_per_lane: float  #: capacity of one lane


#: The drivable ``highway`` classes, most important first, with their defaults: lanes per
#: direction, free speed (km/h) and capacity per lane (veh/h; freeway 2,000 as in the HCM,
#: lower for roads with junctions, driveways and parking).
HIGHWAY_CLASSES: dict[str, HighwayClass] = {
    "motorway": HighwayClass(2, 110.0, 2000.0),
    "trunk": HighwayClass(2, 90.0, 1800.0),
    "primary": HighwayClass(1, 60.0, 1600.0),
    "secondary": HighwayClass(1, 50.0, 1400.0),
    "tertiary": HighwayClass(1, 50.0, 1100.0),
    "motorway_link": HighwayClass(1, 60.0, 1600.0),
    "trunk_link": HighwayClass(1, 50.0, 1500.0),
    "primary_link": HighwayClass(1, 50.0, 1400.0),
    "secondary_link": HighwayClass(1, 40.0, 1200.0),
    "tertiary_link": HighwayClass(1, 40.0, 1000.0),
    "unclassified": HighwayClass(1, 40.0, 900.0),
    "residential": HighwayClass(1, 30.0, 700.0),
    "road": HighwayClass(1, 40.0, 700.0),
    "living_street": HighwayClass(1, 10.0, 300.0),
}
#: Access values that close a way to motor vehicles.
NO_ACCESS = frozenset({"no", "private", "agricultural", "forestry", "emergency"})
#: A link of capacity above this (veh/h) is ``three-lane``, else ``two-lane``.
THREE_LANE_ABOVE_VEH_H = 3000.0
#: The latency model's classes, indexed by the road class code (0, 1).
ROAD_CLASSES = ("two-lane", "three-lane")
#: Nominal flow assumed on every link, as a share of its capacity.
DEFAULT_FLOW_SHARE = 0.3
#: Parcels per hour assumed at every node (the hub's own is zero).
DEFAULT_PARCELS_H = 10.0
#: The operating budget the scenario gets per parcel of demand (the built-in city
#: scenarios' $0.37), USD.
BUDGET_USD_PER_PARCEL = 0.37
#: Shortest link written, metres.
MIN_LENGTH_M = 1.0

_EXTRA_WAY_TAGS = ("lanes:forward", "lanes:backward", "motor_vehicle", "motorcar")
_SPEED_UNITS_KM_H = {"": 1.0, "km/h": 1.0, "kmh": 1.0, "kph": 1.0, "mph": 1.609344, "knots": 1.852}
_SPEED = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(km/h|kmh|kph|mph|knots)?\s*$", re.IGNORECASE)
_MARKER = "# written by `bimodal import osm`"
_SUFFIXES = (".osm.pbf", ".osm.bz2", ".osm", ".graphml", ".pbf", ".xml")


@dataclass(frozen=True)
class OsmNetwork:
    """The road network read from OSM, as tables (one row per node / directed link).

    Node arrays are indexed 0..n-1 (``node_id`` n+1 in the files); ``tail`` and ``head``
    index them. Counts say what the rules kept and dropped.
    """

    name: str
    source: str
    osm_node_id: np.ndarray
    lon: np.ndarray
    lat: np.ndarray
    tail: np.ndarray
    head: np.ndarray
    length_m: np.ndarray
    lanes: np.ndarray
    speed_km_h: np.ndarray
    capacity_veh_h_per_lane: np.ndarray
    road_class: np.ndarray  #: index into :data:`ROAD_CLASSES`
    highway: tuple[str, ...]
    osm_way_id: np.ndarray
    geometry: tuple[str, ...]  #: WKT LINESTRING per link, lon lat
    ways_read: int
    drivable_ways: int
    self_loops_dropped: int
    dropped_nodes: int
    dropped_links: int
    tags_dropped: Mapping[str, int] = field(default_factory=dict)  #: highway value (or "no highway") -> ways

    def __post_init__(self) -> None:
        n, m = self.osm_node_id.size, self.tail.size
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray) and v.shape != ((n,) if f.name in ("osm_node_id", "lon", "lat") else (m,)):
                raise InputError(f"{f.name} has shape {v.shape}, expected one entry per "
                                 f"{'node' if f.name in ('osm_node_id', 'lon', 'lat') else 'link'}")
            if isinstance(v, (np.ndarray, dict)):
                object.__setattr__(self, f.name, freeze(v))  # read-only, like every table of the package

    @property
    def n_nodes(self) -> int:
        return int(self.osm_node_id.size)

    @property
    def n_links(self) -> int:
        return int(self.tail.size)

    @property
    def capacity_veh_h(self) -> np.ndarray:
        """The link's capacity: lanes x capacity per lane."""
        return self.lanes * self.capacity_veh_h_per_lane


# ------------------------------------------------------------------------------- tags
def _values(value: Any) -> list[str]:
    """A tag's values: OSMnx keeps several as a list (merged edges; in GraphML as its repr);
    OSM separates them with ``;``."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return []
    if isinstance(value, str) and value.startswith("["):
        with contextlib.suppress(ValueError, SyntaxError):
            value = ast.literal_eval(value)
    items = value if isinstance(value, (list, tuple, set)) else [value]
    return [p.strip() for v in items for p in str(v).split(";") if p.strip()]


def parse_maxspeed_km_h(value: Any) -> float:
    """A ``maxspeed`` tag in km/h (the lowest of several), NaN where it is not a number.

    >>> parse_maxspeed_km_h("30 mph")
    48.28032
    >>> parse_maxspeed_km_h("DE:urban")
    nan
    """
    speeds = []
    for v in _values(value):
        m = _SPEED.match(v)
        if m:
            speeds.append(float(m.group(1)) * _SPEED_UNITS_KM_H[(m.group(2) or "").lower()])
    speeds = [s for s in speeds if s > 0]
    return min(speeds) if speeds else math.nan


def parse_lanes(value: Any) -> float:
    """A ``lanes`` tag as a whole number of lanes (the lowest of several), NaN where none."""
    lanes = []
    for v in _values(value):
        with contextlib.suppress(ValueError):
            x = float(v)
            if math.isfinite(x) and x >= 1:
                lanes.append(math.floor(x))
    return float(min(lanes)) if lanes else math.nan


def _highway(value: Any) -> str | None:
    """The most important drivable class among a link's ``highway`` values, else None."""
    found = [v for v in _values(value) if v in HIGHWAY_CLASSES]
    return min(found, key=list(HIGHWAY_CLASSES).index) if found else None


def _open_to_cars(d: dict) -> bool:
    if "yes" in _values(d.get("area")):
        return False
    for key in ("motorcar", "motor_vehicle", "access"):  # the most specific tag given decides
        vals = _values(d.get(key))
        if vals:
            return not any(v in NO_ACCESS for v in vals)
    return True


# ------------------------------------------------------------------------------ reading
@contextlib.contextmanager
def _osmnx() -> Iterator[Any]:
    """OSMnx with the extra way tags these rules read; its settings restored after."""
    try:
        import osmnx as ox
    except ImportError as err:
        raise InputError("reading OpenStreetMap needs OSMnx: pip install 'bimodal[osm]'", parameter="path") from err
    old, old_cache = list(ox.settings.useful_tags_way), ox.settings.cache_folder
    ox.settings.useful_tags_way = old + [t for t in _EXTRA_WAY_TAGS if t not in old]
    # a place's server answers are cached with the package's other downloads, not in ./cache
    ox.settings.cache_folder = str(_cache_root() / "osmnx")
    try:
        yield ox
    finally:
        ox.settings.useful_tags_way, ox.settings.cache_folder = old, old_cache


def _cache_root() -> Path:
    """``BIMODAL_CACHE``, else the platform's user cache folder (as the dataset catalogue's)."""
    if os.environ.get("BIMODAL_CACHE"):
        return Path(os.environ["BIMODAL_CACHE"]).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("bimodal"))


def _kind(path: Path) -> str:
    name = path.name.lower()
    if name.endswith(".graphml"):
        return "graphml"
    if name.endswith(".pbf"):
        return "pbf"
    return "xml"


def _pbf_to_xml(path: Path, xml: Path) -> None:
    """Copy the highway ways of an OSM PBF file, with the nodes they use, into OSM XML."""
    try:
        import osmium
    except ImportError as err:
        raise InputError(f"{path}: reading OSM PBF needs pyosmium: pip install 'bimodal[osm]'",
                         parameter="path") from err
    try:
        with osmium.BackReferenceWriter(str(xml), ref_src=str(path), overwrite=True, remove_tags=False) as w:
            for way in osmium.FileProcessor(str(path), osmium.osm.WAY).with_filter(osmium.filter.KeyFilter("highway")):
                w.add(way)
    except RuntimeError as err:  # libosmium's errors (bad header, truncated blob) arrive as RuntimeError
        raise InputError(f"{path}: not a readable OSM PBF file ({err})", parameter="path", path=str(path)) from err


def _load_graph(ox, path: Path | None, place: str | None):
    """The unsimplified (or, from GraphML, as saved) MultiDiGraph in lon/lat."""
    if place is not None:
        import requests

        try:
            return ox.graph_from_place(place, network_type="drive", simplify=False, retain_all=True)
        except (requests.RequestException, OSError, ox._errors.ResponseStatusCodeError) as err:
            raise DataError(f"place is {place!r}, which cannot be fetched from OpenStreetMap (no network "
                            f"connection? {type(err).__name__}); download an extract and give its file instead",
                            parameter="place", place=place) from err
        except (ox._errors.InsufficientResponseError, TypeError, ValueError) as err:
            raise InputError(f"place is {place!r}, for which OpenStreetMap has no drivable network ({err})",
                             parameter="place", place=place) from err
    assert path is not None
    kind = _kind(path)
    try:
        if kind == "graphml":
            G = ox.load_graphml(path)
            if ox.projection.is_projected(G.graph.get("crs", "epsg:4326")):
                G = ox.project_graph(G, to_latlong=True)
            return G
        if kind == "pbf":
            with tempfile.TemporaryDirectory(prefix="bimodal-osm-") as tmp:
                xml = Path(tmp) / "highways.osm"
                _pbf_to_xml(path, xml)
                return ox.graph_from_xml(xml, simplify=False, retain_all=True)
        return ox.graph_from_xml(path, simplify=False, retain_all=True)
    except InputError:
        raise
    except ox._errors.InsufficientResponseError as err:  # an OSM file with no node and no way
        raise InputError(f"{path}: no drivable ways (the file has no OSM ways at all)", parameter="path",
                         path=str(path)) from err
    except (ValueError, KeyError, TypeError, AttributeError, IndexError, OSError, EOFError, UnicodeDecodeError,
            ParseError) as err:
        what = {"graphml": "OSMnx GraphML", "pbf": "OSM PBF", "xml": "OSM XML"}[kind]
        detail = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise InputError(f"{path}: not a readable {what} file ({detail})", parameter="path",
                         path=str(path)) from err


def _way_ids(d: dict) -> list[int]:
    osmid = d.get("osmid")
    if isinstance(osmid, (int, np.integer)):  # the common case, without parsing
        return [int(osmid)]
    out = []
    for v in _values(osmid):
        with contextlib.suppress(ValueError):
            out.append(int(v))
    return out


#: The tags the link rules read, in the order of :func:`_link_fields`' key.
_RULE_TAGS = ("highway", "area", "motorcar", "motor_vehicle", "access", "oneway", "reversed", "lanes",
              "lanes:forward", "lanes:backward", "maxspeed")


def _link_fields(tags: tuple) -> tuple[str | None, str, float, float]:
    """One link's rules from its :data:`_RULE_TAGS` values: (class or None if not drivable,
    the label it is dropped under, lanes per direction, free speed km/h)."""
    d = dict(zip(_RULE_TAGS, tags, strict=True))
    hw = _highway(d["highway"])
    if hw is None or not _open_to_cars(d):
        label = "/".join(_values(d["highway"])) or "no highway"
        return None, label + (" (closed to motor vehicles)" if hw is not None else ""), math.nan, math.nan
    cls = HIGHWAY_CLASSES[hw]
    if d["oneway"] in (True, "True", "true"):
        lanes = parse_lanes(d["lanes"])
    else:
        lanes = parse_lanes(d["lanes:backward" if d["reversed"] in (True, "True", "true") else "lanes:forward"])
        if math.isnan(lanes):
            total = parse_lanes(d["lanes"])
            lanes = max(1.0, float(total // 2)) if not math.isnan(total) else math.nan
    speed = parse_maxspeed_km_h(d["maxspeed"])
    return (hw, hw, float(cls.lanes) if math.isnan(lanes) else lanes,
            cls.speed_km_h if math.isnan(speed) else speed)


def _derive(G) -> tuple[Counter, int, int]:
    """Drop the links that are not drivable and set each kept link's derived fields
    (``bm_lanes``, ``bm_speed``, ``bm_cap``, ``bm_class``, ``bm_highway``) in place;
    returns (dropped highway values -> ways, ways read, drivable ways)."""
    dropped_ways: dict[int, str] = {}
    kept_ways: set[int] = set()
    drop = []
    memo: dict[tuple, tuple] = {}  # the links of a way share their tags: the rules run once per way and direction
    for u, v, k, d in G.edges(keys=True, data=True):
        key = tuple(tuple(x) if isinstance(x, list) else x for x in map(d.get, _RULE_TAGS))
        fields = memo.get(key)
        if fields is None:
            fields = memo[key] = _link_fields(key)
        hw, label, lanes, speed = fields
        ids = _way_ids(d)
        if hw is None:
            drop.append((u, v, k))
            dropped_ways.update(dict.fromkeys(ids, label))
            continue
        kept_ways.update(ids)
        cap = HIGHWAY_CLASSES[hw].capacity_veh_h_per_lane
        d.update(bm_highway=hw, bm_lanes=lanes, bm_speed=speed, bm_cap=cap,
                 bm_class=int(lanes * cap > THREE_LANE_ABOVE_VEH_H))
    G.remove_edges_from(drop)
    return Counter(lbl for i, lbl in dropped_ways.items() if i not in kept_ways), \
        len(kept_ways | set(dropped_ways)), len(kept_ways)


def _wkt(coords: np.ndarray) -> str:
    return "LINESTRING (" + ", ".join(f"{x:.7f} {y:.7f}" for x, y in coords) + ")"


def read_osm(path: str | os.PathLike[str] | None = None, *, place: str | None = None,
             name: str | None = None) -> OsmNetwork:
    """Read an OSM XML / PBF or OSMnx GraphML file, or fetch ``place``, into road tables by
    the rules of this module's docstring.

    Parameters
    ----------
    path
        ``.osm`` (or ``.osm.bz2``), ``.osm.pbf`` or ``.graphml``; None with ``place``.
    place
        A place name OSM's geocoder knows ("Friedrichshain, Berlin, Germany"); needs a
        network connection.
    name
        The network's name (default: the file's stem or the place's first part).

    Raises
    ------
    InputError
        No file or both file and place, a missing or unreadable file, a file with no drivable
        way, or no strongly connected part with a link.
    DataError
        ``place`` without a network connection.
    """
    if (path is None) == (place is None):
        raise InputError("give an OSM file or a place to fetch, not both" if path is not None else
                         "give an OSM file or a place to fetch; neither was given", parameter="path")
    p = None
    if path is not None:
        p = Path(path)
        if not p.exists():
            raise InputError(f"{p}: no such file", parameter="path", path=str(p))
        if not p.is_file():
            raise InputError(f"{p}: not a regular file", parameter="path", path=str(p))
    source = str(p) if p is not None else f"place {place!r}"
    with _osmnx() as ox:
        G = _load_graph(ox, p, place)
        dropped_tags, ways_read, drivable = _derive(G)
        G.remove_nodes_from([v for v in list(G.nodes) if G.degree(v) == 0])
        if G.number_of_edges() == 0:
            found = ", ".join(f"{k} x{n}" for k, n in dropped_tags.most_common(6))
            raise InputError(f"{source}: no drivable ways (highway = {', '.join(HIGHWAY_CLASSES)}, open to motor "
                             f"vehicles); {ways_read} ways read" + (f": {found}" if found else ""),
                             parameter="path", path=source)
        if not G.graph.get("simplified"):
            G = ox.simplify_graph(G, edge_attrs_differ=["bm_highway", "bm_lanes", "bm_speed", "bm_class"])
        loops = list(_self_loops(G))
        G.remove_edges_from(loops)
        before_nodes, before_links = G.number_of_nodes(), G.number_of_edges()
        G = ox.truncate.largest_component(G, strongly=True)
        if G.number_of_edges() == 0:
            raise InputError(f"{source}: no two drivable nodes reach each other both ways (every strongly connected "
                             "part is a single node)", parameter="path", path=source)
        return _tables(G, name or default_name(p, place), source, ways_read, drivable, len(loops),
                       before_nodes - G.number_of_nodes(), before_links - G.number_of_edges(), dict(dropped_tags))


def _self_loops(G) -> Iterator[tuple]:
    """The (u, v, key) of every self-loop of a MultiDiGraph."""
    return ((u, v, k) for u, v, k in G.edges(keys=True) if u == v)


def _scalar(value: Any, how=min) -> Any:
    """One value of an attribute OSMnx may have merged into a list (their min by default)."""
    return how(value) if isinstance(value, list) else value


def _tables(G, name: str, source: str, ways_read: int, drivable: int, loops: int, dropped_nodes: int,
            dropped_links: int, tags_dropped: dict[str, int]) -> OsmNetwork:
    nodes = sorted(G.nodes)
    index = {v: i for i, v in enumerate(nodes)}
    lon = np.array([float(G.nodes[v]["x"]) for v in nodes])
    lat = np.array([float(G.nodes[v]["y"]) for v in nodes])
    rows = sorted(G.edges(keys=True, data=True), key=lambda e: (index[e[0]], index[e[1]], e[2]))
    tail = np.array([index[u] for u, _, _, _ in rows], dtype=np.int64)
    head = np.array([index[v] for _, v, _, _ in rows], dtype=np.int64)
    length = np.maximum(np.array([float(_scalar(d.get("length"), sum)) for *_, d in rows]), MIN_LENGTH_M)
    lanes = np.array([float(_scalar(d["bm_lanes"])) for *_, d in rows])
    speed = np.array([float(_scalar(d["bm_speed"])) for *_, d in rows])
    cap = np.array([float(_scalar(d["bm_cap"])) for *_, d in rows])
    highway = tuple(str(_scalar(d["bm_highway"], lambda v: min(v, key=list(HIGHWAY_CLASSES).index)))
                    for *_, d in rows)
    way = np.array([min(_way_ids(d), default=0) for *_, d in rows], dtype=np.int64)
    geometry = []
    for u, v, _, d in rows:
        g = d.get("geometry")
        coords = np.asarray(g.coords) if g is not None and hasattr(g, "coords") else \
            np.array([[lon[index[u]], lat[index[u]]], [lon[index[v]], lat[index[v]]]])
        geometry.append(_wkt(coords))
    return OsmNetwork(
        name=name, source=source, osm_node_id=np.array([int(v) for v in nodes], dtype=np.int64), lon=lon, lat=lat,
        tail=tail, head=head, length_m=length, lanes=lanes, speed_km_h=speed, capacity_veh_h_per_lane=cap,
        road_class=(lanes * cap > THREE_LANE_ABOVE_VEH_H).astype(np.int64), highway=highway, osm_way_id=way,
        geometry=tuple(geometry), ways_read=ways_read, drivable_ways=drivable, self_loops_dropped=loops,
        dropped_nodes=dropped_nodes, dropped_links=dropped_links, tags_dropped=tags_dropped)


def default_name(path: Path | None, place: str | None) -> str:
    """A network name from a file's stem (``berlin.osm.pbf`` -> ``berlin``) or a place's first part."""
    if path is not None:
        stem = path.name
        for suffix in _SUFFIXES:
            if stem.lower().endswith(suffix):
                stem = stem[: -len(suffix)]
                break
    else:
        stem = (place or "").split(",")[0]
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", stem.strip()).strip("-").lower() or "osm"


def default_folder(path: str | os.PathLike[str] | None, place: str | None) -> Path:
    """The folder an import writes by default: ``<name>-network`` in the working folder."""
    return Path(f"{default_name(None if path is None else Path(path), place)}-network")


# ------------------------------------------------------------------------------ writing
def _csv(header: list[str], columns: list) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(zip(*columns, strict=True))
    return buf.getvalue()


def _num(a: np.ndarray, digits: int = 3) -> list[str]:
    return [f"{x:.{digits}f}".rstrip("0").rstrip(".") for x in a]


def _scenario_toml(net: OsmNetwork, parcels_h: float, flow_share: float) -> str:
    n2, n3 = int((net.road_class == 0).sum()), int((net.road_class == 1).sum())
    total = parcels_h * (net.n_nodes - 1)
    budget = round(BUDGET_USD_PER_PARCEL * total, 2)
    q = json.dumps  # a TOML basic string
    return f"""{_MARKER} from {net.source}
# What this scenario assumes (none of it is in OpenStreetMap):
#   * network: the drivable ways' largest strongly connected component, {net.n_nodes} nodes,
#     {net.n_links} links (bimodal.osm: lanes, speed and capacity per lane from tags, with
#     defaults per highway class; lengths along the ways, in metres; lon/lat, EPSG:4326).
#   * road class: capacity (lanes x capacity per lane) above {THREE_LANE_ABOVE_VEH_H:.0f} veh/h
#     is three-lane ({n3} links), else two-lane ({n2} links).
#   * nominal flow: OSM has no traffic counts; every link is ASSUMED to carry
#     {100 * flow_share:g} % of its capacity (rule capacity-share). Replace with measured flows
#     (a flow column and rule = "best-known-flow") or a trip table (rule = "user-equilibrium").
#   * demand: ASSUMED {parcels_h:g} parcels/h at every node ({total:,.0f} parcels/h in all); replace
#     [demand] with your own, from a file (README "Demand from files"): customers and depots
#     as GeoJSON points, snapped to the nearest node (rule = "points", file =
#     "customers.geojson"; a depot point is the hub, so delete [hub] then), or a CSV
#     node,parcels_h (rule = "per-node", file = "demand.csv"; node as node_id in node.csv,
#     whose osm_node_id column gives the OSM node).
#   * hub: the node nearest to the demand-weighted centroid. Budget: $0.37 per parcel
#     (budget_usd_h: scale it with your demand). Prices and drone speed: the paper's.
name = {q(net.name)}
title = {q(f"{net.name} from OpenStreetMap ({net.n_nodes:,} nodes, {net.n_links:,} links): ASSUMED flows "
           f"{100 * flow_share:g} % of capacity, {parcels_h:g} parcels/h at every node")}

[network]
kind = "gmns"

[network.files]
node = "node.csv"
link = "link.csv"

[network.coordinates]
epsg = 4326

[network.length]
rule = "column"
unit = "m"

[network.road_class]
rule = "capacity-threshold"
threshold_veh_h = {THREE_LANE_ABOVE_VEH_H:g}
below = "two-lane"
above = "three-lane"

[network.nominal_flow]
rule = "capacity-share"          # an ASSUMPTION: OSM has no flows
share = {flow_share!r}

[hub]
rule = "nearest-demand-centroid"

[demand]
rule = "uniform"                 # an ASSUMPTION: replace with your parcels
parcels_h = {parcels_h!r}
destinations = "all"

[costs]
truck_usd_h = 30.0
drone_usd_h = 0.5
parcels_per_truck = 125
budget_usd_h = {budget!r}

[drone]
speed_km_h = 25.0

[solve]
gammas = [0.0, 0.5, 1.0]
formulation = "link"
"""


def check_assumptions(parcels_per_node_h: float, flow_share: float) -> None:
    """Refuse a demand below 0 or a flow share outside [0, 1] (:func:`write_scenario`'s)."""
    if not (math.isfinite(parcels_per_node_h) and parcels_per_node_h >= 0):
        raise InputError(f"parcels_per_node_h is {parcels_per_node_h!r}, expected parcels per hour >= 0",
                         parameter="parcels_per_node_h", parcels_per_node_h=parcels_per_node_h)
    if not (math.isfinite(flow_share) and 0 <= flow_share <= 1):
        raise InputError(f"flow_share is {flow_share!r}, expected a share of capacity in [0, 1]",
                         parameter="flow_share", flow_share=flow_share)


def check_out_dir(out_dir: str | os.PathLike[str]) -> Path:
    """Refuse an ``out_dir`` that cannot be replaced, or that holds files other than an
    earlier import (the import replaces its folder whole: a folder of other files is not
    deleted)."""
    target = Path(out_dir)
    check_replaceable_dir(target, "out_dir")
    if target.is_dir() and any(target.iterdir()):
        toml = target / "scenario.toml"
        ours = toml.is_file() and toml.read_text(encoding="utf-8", errors="replace").startswith(_MARKER)
        if not ours:
            raise InputError(f"out_dir: {target} holds files that are not an earlier `bimodal import osm`; "
                             "the import replaces its folder whole, so give a new or empty folder",
                             parameter="out_dir", out_dir=str(target))
    return target


def write_scenario(net: OsmNetwork, out_dir: str | os.PathLike[str], *,
                   parcels_per_node_h: float = DEFAULT_PARCELS_H, flow_share: float = DEFAULT_FLOW_SHARE) -> Path:
    """Write ``net`` as GMNS ``node.csv``, ``link.csv``, ``config.csv`` and ``scenario.toml``
    into the folder ``out_dir``, replaced whole and atomically; returns the folder.

    The scenario assumes ``parcels_per_node_h`` parcels/h at every node and nominal flows
    of ``flow_share`` x capacity on every link (see the module docstring).

    Raises
    ------
    InputError
        ``parcels_per_node_h`` < 0, ``flow_share`` outside [0, 1] (:func:`check_assumptions`),
        or an ``out_dir`` that holds something else or cannot be written (:func:`check_out_dir`).
    """
    check_assumptions(parcels_per_node_h, flow_share)
    target = check_out_dir(out_dir)
    ids = np.arange(1, net.n_nodes + 1)
    node_csv = _csv(["node_id", "osm_node_id", "x_coord", "y_coord"],
                    [ids, net.osm_node_id, _num(net.lon, 7), _num(net.lat, 7)])
    fftt_min = net.length_m / 1000.0 / net.speed_km_h * 60.0
    link_csv = _csv(
        ["link_id", "from_node_id", "to_node_id", "dir_flag", "length", "lanes", "capacity", "free_speed",
         "link_type", "road_class", "highway", "osm_way_id", "vdf_fftt", "vdf_alpha", "vdf_beta", "geometry"],
        [np.arange(1, net.n_links + 1), ids[net.tail], ids[net.head], [1] * net.n_links, _num(net.length_m),
         _num(net.lanes), _num(net.capacity_veh_h_per_lane), _num(net.speed_km_h), net.road_class + 1,
         [ROAD_CLASSES[c] for c in net.road_class], net.highway, net.osm_way_id, _num(fftt_min, 6),
         [0.15] * net.n_links, [4] * net.n_links, net.geometry])
    config_csv = _csv(["dataset_name", "short_length", "long_length", "speed", "crs", "geometry_field_format",
                       "currency"], [[net.name], ["m"], ["km"], ["kph"], ["EPSG:4326"], ["WKT"], ["USD"]])
    with atomic_directory(target, parameter="out_dir") as tmp:
        (tmp / "node.csv").write_text(node_csv, encoding="utf-8")
        (tmp / "link.csv").write_text(link_csv, encoding="utf-8")
        (tmp / "config.csv").write_text(config_csv, encoding="utf-8")
        (tmp / "scenario.toml").write_text(_scenario_toml(net, parcels_per_node_h, flow_share), encoding="utf-8")
    return target
