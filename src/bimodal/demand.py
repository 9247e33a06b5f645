"""Parcel demand from files: a per-node CSV, or GeoJSON points snapped to the nearest node.

A scenario's ``[demand]`` names the file (``rule = "per-node"`` with ``file``, or
``rule = "points"``); :mod:`bimodal.scenario` calls the readers here and keeps what they
report among its assumptions.

Per-node CSV (:func:`read_node_demand`)
    Columns ``node`` (the network's node number) and ``parcels_h`` (parcels/h, >= 0). A
    header row naming them is accepted (in any order; other columns, a name say, are
    ignored); without one the first two columns are taken as ``node,parcels_h``. Each node
    at most once.

GeoJSON points (:func:`read_demand_points`)
    A FeatureCollection of Point features. Property ``kind`` says what a point is:
    ``"customer"`` (the default) with ``parcels_h``, or ``"depot"`` / ``"hub"`` (a hub of
    the plan; it may carry the hub keys of ``[[hubs]]``, e.g. ``drone_range_km``, as
    properties). Other properties are ignored. Coordinates are WGS 84 lon/lat (RFC 7946)
    unless the file's legacy ``crs`` member names another CRS, or the scenario says the
    points are in the network's own coordinates; pyproj transforms them into the
    network's CRS. Every point goes to its nearest node (a k-d tree over the nodes, all
    points at once: planar distance in the network's unit, or great-circle distance for
    lon/lat networks, through unit vectors on the sphere); customers on one node add up.
    The snapping distance of every point is kept (:class:`PointDemand`), summarised in
    :meth:`PointDemand.describe`, and points farther than ``snap_warning_km`` from their
    node are warned about.

Errors are :class:`~bimodal.errors.InputError` of one line naming the file, the line or
feature (features counted from 0, as in the file's array) and the field.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .errors import InputError
from .network import MAX_RATE_H, RoadNetwork, great_circle_km

__all__ = ["read_node_demand", "read_demand_points", "snap_to_nodes", "PointDemand", "Depot",
           "DEFAULT_SNAP_WARNING_KM", "CUSTOMER_KINDS", "DEPOT_KINDS"]

#: Points farther than this from their node are warned about unless the scenario says otherwise.
DEFAULT_SNAP_WARNING_KM = 0.5
#: A WGS 84 point this far from every node gets a reminder of GeoJSON's [lon, lat] order.
FAR_HINT_KM = 100.0
CUSTOMER_KINDS = ("customer",)
DEPOT_KINDS = ("depot", "hub")
_WGS84 = 4326


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_bytes().decode("utf-8-sig")
    except OSError as err:
        raise InputError(f"{path}: cannot read the {what} ({err.strerror or err})") from err
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not UTF-8 text (byte {err.start}); the {what} must be UTF-8") from err


def _rate(v: Any) -> float | None:
    """A demand value as a float, None if it is not a finite number in [0, MAX_RATE_H]."""
    if isinstance(v, bool):
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) and 0.0 <= x <= MAX_RATE_H else None


def _js(v: Any) -> str:
    """A GeoJSON value as the file spells it (``null``, ``"many"``), shortened."""
    try:
        text = json.dumps(v, allow_nan=True)
    except (TypeError, ValueError):
        text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _expected_rate(v: Any) -> str:
    """What a refused demand value should have been."""
    try:
        big = not isinstance(v, bool) and float(v) > MAX_RATE_H
    except (TypeError, ValueError):
        big = False
    return f"expected at most {MAX_RATE_H:g} parcels/h" if big else "expected a number >= 0"


# ---------------------------------------------------------------------- per-node CSV
def read_node_demand(path: str | os.PathLike[str], network: RoadNetwork) -> np.ndarray:
    """Parcels/h per node from a CSV with columns ``node,parcels_h``.

    Parameters
    ----------
    path
        The CSV file; a header row ``node,parcels_h`` (any order, more columns allowed) is
        optional.
    network
        The network whose node numbers the file uses.

    Returns
    -------
    numpy.ndarray
        Demand per node index, parcels/h, shape ``(network.n_nodes,)`` (0 for nodes not listed).

    Raises
    ------
    InputError
        ``"<file>: line N: ..."``: a missing column, a node that is not a number or not in
        the network or listed twice, a demand that is not a number >= 0.
    """
    p = Path(path)
    try:
        rows = [(i + 1, r) for i, r in enumerate(csv.reader(io.StringIO(_read_text(p, "demand CSV"))))]
    except csv.Error as err:
        raise InputError(f"{p}: not a CSV file ({err})") from err
    rows = [(ln, [c.strip() for c in r]) for ln, r in rows if any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{p}: no rows; expected a CSV with columns node,parcels_h")
    first = rows[0][1]
    try:
        int(first[0])
        header = None
    except ValueError:
        header = [c.lower() for c in first]
    if header is not None:
        missing = [c for c in ("node", "parcels_h") if c not in header]
        if missing:
            raise InputError(f"{p}: line {rows[0][0]}: header lacks column(s) {', '.join(missing)} "
                             f"(has: {', '.join(first)}); expected columns node,parcels_h")
        i_node, i_rate, body = header.index("node"), header.index("parcels_h"), rows[1:]
    else:
        i_node, i_rate, body = 0, 1, rows
    if not body:
        raise InputError(f"{p}: a header and no rows; expected one row per node with demand")
    d = np.zeros(network.n_nodes)
    seen: dict[int, int] = {}
    index = network.node_index
    for ln, r in body:
        if len(r) <= max(i_node, i_rate) or header is None and len(r) != 2:
            want = "two columns node,parcels_h" if header is None else f"{len(header)} columns as the header"
            raise InputError(f"{p}: line {ln}: {len(r)} column(s), expected {want}")
        key, v = r[i_node], r[i_rate]
        try:
            node = int(key)
        except ValueError:
            raise InputError(f"{p}: line {ln}: field 'node' is {key!r}, expected a node number") from None
        if node not in index:
            raise InputError(f"{p}: line {ln}: field 'node' is {node}, which is not a node of network "
                             f"{network.name!r}")
        if node in seen:
            raise InputError(f"{p}: line {ln}: node {node} is given twice (lines {seen[node]} and {ln}); expected "
                             "each node once")
        seen[node] = ln
        x = _rate(v)
        if x is None:
            raise InputError(f"{p}: line {ln}: field 'parcels_h' of node {node} is {v!r}, {_expected_rate(v)}")
        d[index[node]] = x
    return d


# ---------------------------------------------------------------------- snapping
def _unit_vectors(lonlat: np.ndarray) -> np.ndarray:
    lon, lat = np.radians(lonlat[:, 0]), np.radians(lonlat[:, 1])
    return np.column_stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])


def snap_to_nodes(points: np.ndarray, node_xy: np.ndarray, system: str, unit_km: float = 1.0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The nearest node of every point, and the distance to it in km.

    Parameters
    ----------
    points, node_xy
        (k, 2) and (n, 2) coordinates in the same system.
    system
        ``"lonlat"`` (degrees; great-circle distances, the search over unit vectors, where
        the chord is monotone in the arc) or ``"planar"`` (in units of ``unit_km`` km).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Node index (int64) and distance (km) per point.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=float).reshape(-1, 2)
    node_xy = np.asarray(node_xy, dtype=float)
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    if system == "lonlat":
        _, idx = cKDTree(_unit_vectors(node_xy)).query(_unit_vectors(points))
        idx = np.asarray(idx, dtype=np.int64)
        km = great_circle_km(points[:, 0], points[:, 1], node_xy[idx, 0], node_xy[idx, 1])
    else:
        dist, idx = cKDTree(node_xy).query(points)
        idx = np.asarray(idx, dtype=np.int64)
        km = np.asarray(dist, dtype=float) * unit_km
    return idx, km


# ---------------------------------------------------------------------- GeoJSON points
@dataclass(frozen=True)
class Depot:
    """A depot (or hub) point of a demand file: where it is and the hub keys it carries."""

    feature: int
    label: str
    node: int
    snap_km: float
    limits: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class PointDemand:
    """Customers and depots of a GeoJSON file, snapped to the network's nodes.

    Attributes
    ----------
    parcels_h
        Demand per node index, parcels/h (customers on one node added up), (n_nodes,).
    feature, label
        Each customer's feature index in the file and its label (its ``id``, ``name`` or "").
    node, snap_km
        Each customer's node index and its distance to that node, km.
    depots
        The depot points, in file order.
    source
        The file.
    snap_warning_km
        Points farther than this from their node are reported as far.
    """

    parcels_h: np.ndarray
    feature: np.ndarray
    label: tuple[str, ...]
    node: np.ndarray
    snap_km: np.ndarray
    depots: tuple[Depot, ...]
    source: str
    snap_warning_km: float = DEFAULT_SNAP_WARNING_KM

    def __post_init__(self) -> None:
        for nm in ("parcels_h", "feature", "node", "snap_km"):
            a = np.array(getattr(self, nm), copy=True)
            a.setflags(write=False)
            object.__setattr__(self, nm, a)

    def _all(self) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
        """(feature, node, label, km) of customers and depots together."""
        feats = np.concatenate([self.feature, [d.feature for d in self.depots]]).astype(np.int64)
        nodes = np.concatenate([self.node, [d.node for d in self.depots]]).astype(np.int64)
        km = np.concatenate([self.snap_km, [d.snap_km for d in self.depots]]).astype(float)
        return feats, nodes, [*self.label, *(d.label for d in self.depots)], km

    def far(self) -> np.ndarray:
        """Indices (into customers then depots) of the points farther than ``snap_warning_km``."""
        return np.flatnonzero(self._all()[3] > self.snap_warning_km)

    def describe(self, network: RoadNetwork, dropped_parcels_h: float = 0.0) -> str:
        """One sentence: how many points went to how many nodes, the snapping distances, the far ones."""
        feats, nodes, labels, km = self._all()
        ids = network.node_ids
        name = Path(self.source).name

        def point(j: int) -> str:
            lab = f" {labels[j]!r}" if labels[j] else ""
            return f"feature {int(feats[j])}{lab} {km[j]:.3g} km to node {int(ids[nodes[j]])}"

        total = float(self.parcels_h.sum())  # (before the hubs' demand is dropped)
        parts = [f"demand from {name}: {self.feature.size} customer point(s) ({total:,.6g} parcels/h) snapped to "
                 f"{np.unique(self.node).size} node(s)"]
        if self.depots:
            parts.append(f", {len(self.depots)} depot(s) to hub node(s) "
                         + ", ".join(str(int(ids[d.node])) for d in self.depots))
        if km.size:
            j = int(np.argmax(km))
            lab = f" {labels[j]!r}" if labels[j] else ""
            parts.append(f"; snapping distance median {float(np.median(km)):.3g} km, at most {km[j]:.3g} km "
                         f"(feature {int(feats[j])}{lab} to node {int(ids[nodes[j]])})")
        if dropped_parcels_h > 0:
            parts.append(f"; {dropped_parcels_h:,.6g} parcels/h of customers at hub nodes dropped (hubs have no "
                         "demand)")
        far = self.far()
        if far.size:
            worst = far[np.argsort(-km[far], kind="stable")][:3]
            parts.append(f"; WARNING: {far.size} point(s) farther than {self.snap_warning_km:g} km "
                         f"(snap_warning_km) from every node: " + ", ".join(point(int(j)) for j in worst)
                         + (" ..." if far.size > 3 else ""))
        return "".join(parts)


def _crs_of(doc: Mapping[str, Any], path: Path):
    """The legacy ``crs`` member's CRS (pyproj), or None."""
    crs = doc.get("crs")
    if crs is None:
        return None
    name = crs.get("properties", {}).get("name") if isinstance(crs, dict) else None
    try:
        import pyproj

        return pyproj.CRS.from_user_input(name)
    except Exception as err:  # pyproj raises CRSError (and TypeError for a non-string)
        raise InputError(f"{path}: member 'crs' is {_js(crs)}, not a CRS pyproj knows ({err}); RFC 7946 GeoJSON "
                         "has no crs member and is WGS 84 lon/lat") from err


def _to_network(xy: np.ndarray, path: Path, src, *, system: str, epsg: int | None, where) -> np.ndarray:
    """Points in CRS ``src`` (pyproj CRS) -> the network's coordinates."""
    import pyproj

    if epsg is None and system != "lonlat":
        raise InputError(f"{path}: the points are in {src.name}, but the network's coordinates are planar "
                         "without an EPSG code, so the two cannot be matched; state [network.coordinates] "
                         "epsg = N, or give the points in the network's coordinates (field "
                         "'demand.coordinates' = \"network\")")
    dst = pyproj.CRS.from_epsg(epsg if epsg is not None else _WGS84)
    if src.equals(dst, ignore_axis_order=True):  # (OGC:CRS84 is EPSG:4326 in lon/lat order)
        out = xy.copy()
    else:
        tr = pyproj.Transformer.from_crs(src, dst, always_xy=True)
        x, y = tr.transform(xy[:, 0], xy[:, 1])
        out = np.column_stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)])
    bad = np.flatnonzero(~np.isfinite(out).all(axis=1))
    if bad.size:
        raise InputError(f"{path}: {where(int(bad[0]))}: coordinates {xy[bad[0]].tolist()} cannot be transformed "
                         f"from {src.name} into EPSG:{dst.to_epsg()} (outside its area?)")
    return out


def read_demand_points(
    path: str | os.PathLike[str],
    network: RoadNetwork,
    *,
    system: str,
    unit_km: float = 1.0,
    epsg: int | None = None,
    coordinates: str = "wgs84",
    snap_warning_km: float = DEFAULT_SNAP_WARNING_KM,
    hub_keys: tuple[str, ...] = (),
    warn: bool = True,
) -> PointDemand:
    """Customers and depots from a GeoJSON FeatureCollection of Points, snapped to the nearest node.

    Parameters
    ----------
    path
        The GeoJSON file.
    network
        The network (with node coordinates).
    system, unit_km, epsg
        How the network's coordinates are read (``"lonlat"`` or ``"planar"`` in units of
        ``unit_km`` km; their EPSG code if stated).
    coordinates
        ``"wgs84"``: the points are WGS 84 lon/lat (RFC 7946; a legacy ``crs`` member in
        the file overrides it), transformed into the network's CRS; ``"network"``: they
        are in the network's own coordinates.
    snap_warning_km
        Points farther than this from their node are warned about (and said so in
        :meth:`PointDemand.describe`).
    hub_keys
        Properties of a depot taken as its hub keys (numbers >= 0; null: not given).
    warn
        Issue a :class:`UserWarning` for far points.

    Raises
    ------
    InputError
        ``"<file>: feature N ('label'): ..."``: not JSON or no FeatureCollection, a feature
        without a Point geometry or with bad coordinates, a ``kind`` not known, a missing
        or negative ``parcels_h``, a bad hub key, two depots on one node; or a network
        without coordinates, or one whose CRS cannot be matched with the points'.
    """
    p = Path(path)
    if coordinates not in ("wgs84", "network"):
        raise InputError(f"coordinates is {coordinates!r}, expected wgs84 or network", parameter="coordinates")
    if not (math.isfinite(snap_warning_km) and snap_warning_km >= 0):
        raise InputError(f"snap_warning_km is {snap_warning_km!r}, expected km >= 0", parameter="snap_warning_km")
    if network.xy is None:
        raise InputError(f"{p}: network {network.name!r} has no node coordinates to snap points to; give the "
                         "demand per node instead (rule = \"per-node\" with a CSV file node,parcels_h)")
    try:
        doc = json.loads(_read_text(p, "GeoJSON demand file"))
    except (json.JSONDecodeError, RecursionError) as err:
        raise InputError(f"{p}: not JSON ({err})") from err
    feats = doc.get("features") if isinstance(doc, dict) and doc.get("type") == "FeatureCollection" else None
    if not isinstance(feats, list):
        raise InputError(f"{p}: expected a GeoJSON FeatureCollection of Point features (member 'features')")
    if not feats:
        raise InputError(f"{p}: the FeatureCollection has no features; expected customer and depot points")
    labels: list[str] = []

    def where(i: int) -> str:
        return f"feature {i}" + (f" ({labels[i]!r})" if i < len(labels) and labels[i] else "")

    xy = np.empty((len(feats), 2))
    is_depot = np.zeros(len(feats), dtype=bool)
    rate = np.zeros(len(feats))
    limits: list[dict[str, float]] = []
    for i, ft in enumerate(feats):
        if not isinstance(ft, dict) or ft.get("type") != "Feature":
            labels.append("")
            raise InputError(f"{p}: {where(i)} is not a GeoJSON Feature")
        props = ft.get("properties")
        props = {} if props is None else props
        if not isinstance(props, dict):
            labels.append("")
            raise InputError(f"{p}: {where(i)}: member 'properties' is {_js(props)}, expected an object")
        lab = ft.get("id", props.get("id", props.get("name", "")))
        labels.append("" if lab is None else str(lab))
        geom = ft.get("geometry")
        if not isinstance(geom, dict):
            what = f"member 'geometry' is {_js(geom)}" if "geometry" in ft else "no member 'geometry'"
            raise InputError(f"{p}: {where(i)}: no geometry ({what}), expected a Point")
        if geom.get("type") != "Point":
            raise InputError(f"{p}: {where(i)}: geometry type is {_js(geom.get('type'))}, expected a Point")
        c = geom.get("coordinates")
        ok = isinstance(c, list) and len(c) in (2, 3) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in c)
        if not ok:
            raise InputError(f"{p}: {where(i)}: member 'coordinates' is {_js(c)}, expected [x, y] numbers")
        xy[i] = c[0], c[1]
        kind = props.get("kind", "customer")
        if kind not in CUSTOMER_KINDS + DEPOT_KINDS:
            raise InputError(f"{p}: {where(i)}: property 'kind' is {_js(kind)}, expected one of "
                             f"{', '.join(CUSTOMER_KINDS + DEPOT_KINDS)}")
        if kind in DEPOT_KINDS:
            is_depot[i] = True
            v = props.get("parcels_h")
            if v not in (None, 0):
                raise InputError(f"{p}: {where(i)}: property 'parcels_h' is {_js(v)}, but a {kind} has no demand "
                                 "(make the customer a point of its own)")
            lim = {}
            for k in hub_keys:
                v = props.get(k)
                if v is None:
                    continue
                x = None if isinstance(v, bool) or not isinstance(v, (int, float)) else float(v)
                if x is None or not (x >= 0) or math.isnan(x):
                    raise InputError(f"{p}: {where(i)}: property {k!r} is {_js(v)}, expected a number >= 0")
                lim[k] = x
            limits.append(lim)
        else:
            if "parcels_h" not in props:
                raise InputError(f"{p}: {where(i)}: no property 'parcels_h' (parcels/h of this customer); a depot "
                                 "says kind = \"depot\"")
            x = _rate(props["parcels_h"])
            if x is None:
                raise InputError(f"{p}: {where(i)}: property 'parcels_h' is {_js(props['parcels_h'])}, "
                                 f"{_expected_rate(props['parcels_h'])}")
            rate[i] = x

    if coordinates == "network":
        pts = xy
    else:
        src = _crs_of(doc, p)
        if src is None or src.is_geographic:
            bad = np.flatnonzero((np.abs(xy[:, 1]) > 90) | (np.abs(xy[:, 0]) > 360))
            if bad.size:
                raise InputError(f"{p}: {where(int(bad[0]))}: coordinates {xy[bad[0]].tolist()} are not lon/lat "
                                 "degrees (RFC 7946 GeoJSON is WGS 84 lon/lat; points in the network's own "
                                 "coordinates need field 'demand.coordinates' = \"network\")")
        if src is None:
            import pyproj

            src = pyproj.CRS.from_epsg(_WGS84)
        pts = _to_network(xy, p, src, system=system, epsg=epsg, where=where)
    node, km = snap_to_nodes(pts, network.xy, system, unit_km)

    cust = np.flatnonzero(~is_depot)
    dep = np.flatnonzero(is_depot)
    depots = tuple(Depot(feature=int(i), label=labels[i], node=int(node[i]), snap_km=float(km[i]), limits=lim)
                   for i, lim in zip(dep, limits))
    first: dict[int, int] = {}
    for d in depots:
        if d.node in first:
            raise InputError(f"{p}: {where(d.feature)} and {where(first[d.node])} are depots on the same node "
                             f"{int(network.node_ids[d.node])}; expected one hub per node")
        first[d.node] = d.feature
    parcels = np.bincount(node[cust], weights=rate[cust], minlength=network.n_nodes)
    out = PointDemand(parcels_h=parcels, feature=cust, label=tuple(labels[i] for i in cust), node=node[cust],
                      snap_km=km[cust], depots=depots, source=str(p), snap_warning_km=float(snap_warning_km))
    if warn and out.far().size:
        far = out.far()
        feats_all, nodes_all, labels_all, km_all = out._all()
        j = int(far[np.argmax(km_all[far])])
        lab = f" {labels_all[j]!r}" if labels_all[j] else ""
        # hundreds of km off is most often [lat, lon] for RFC 7946's [lon, lat], or another CRS
        hint = (" (GeoJSON coordinates are [lon, lat], in that order, WGS 84)"
                if coordinates == "wgs84" and km_all[j] > FAR_HINT_KM else "")
        warnings.warn(f"{p}: {far.size} point(s) farther than {snap_warning_km:g} km (snap_warning_km) from every "
                      f"node; the farthest, feature {int(feats_all[j])}{lab}, is {km_all[j]:.3g} km from node "
                      f"{int(network.node_ids[nodes_all[j]])}{hint}", UserWarning, stacklevel=2)
    return out
