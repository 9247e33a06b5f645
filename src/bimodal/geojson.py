"""Plans out as GeoJSON (RFC 7946), for QGIS, kepler.gl and any web map.

:func:`plan_feature_collection` turns a :class:`~bimodal.results.Plan` into one
FeatureCollection; :func:`write_plan_geojson` writes it atomically (``bimodal solve --out``
writes ``<stem>.geojson`` next to the plan's other files). Every feature has a geometry and
a ``kind`` property:

``edge`` (LineString tail -> head, one per edge: parallel edges are distinct features,
    told apart by ``edge``, the edge index, and ``parallel_index``; the k-th parallel edge
    bends sideways through a middle vertex so that it is seen on a map)
    ``edge``, ``from``, ``to``, ``class``, ``length_km``, ``truck_flow_veh_h``,
    ``nominal_flow_veh_h``, ``latency_min``, ``latency_increase_pct``,
    ``outside_fit_domain`` (the latency fit is extrapolated there), ``parallel_index``.
``node`` (Point)
    ``node``, ``hub``, ``through``, ``demand_parcels_h``, ``truck_parcels_h``,
    ``drone_parcels_h``, ``truck_share``, ``drone_share`` (mode shares of the node's
    demand; null without demand), ``drone_latency_min``.
``hub`` (Point)
    ``hub`` (node number), ``trucks_h``, ``drone_parcels_h``, ``cost_usd_h``,
    ``truck_fleet_trucks_h``, ``drone_fleet_parcels_h`` (null: no limit).
``drone-edge`` (LineString hub -> node, the flights that carry parcels)
    ``hub``, ``node``, ``parcels_h``, ``distance_km``, ``latency_min``.

Coordinates are WGS 84 longitude/latitude as RFC 7946 requires: lon/lat networks as they
are, networks with an EPSG code (``[network.coordinates] epsg``) transformed by pyproj.
A planar network without an EPSG code cannot be placed on the earth: it gets no GeoJSON
unless asked for with ``allow_planar=True``, and then its features keep the network's own
x/y and the document says so in its ``bimodal`` member (``"coordinates": "planar, not
WGS 84"``; map tools will misplace them). Networks without coordinates have no GeoJSON.
Where there is none, :func:`plan_feature_collection` and :func:`write_plan_geojson` return
None (``bimodal solve --out`` then writes the other files only).

The document's ``bimodal`` member holds the run (gamma, drones, metrics, strategy) and the
scenario's assumptions, so a map of a plan carries what it assumed.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from .fileio import atomic_write_text

__all__ = ["plan_feature_collection", "write_plan_geojson", "lonlat_of", "GEOJSON_SCHEMA"]

GEOJSON_SCHEMA = "bimodal.plan-geojson/1"
_MIN_PER_H = 60.0


def lonlat_of(scenario) -> tuple[np.ndarray, str] | None:
    """The scenario's node coordinates as WGS 84 lon/lat (n_nodes, 2), and how they were
    obtained (``"lonlat"``, ``"EPSG:N -> WGS 84"`` or ``"planar, not WGS 84"``); None
    without coordinates."""
    xy = scenario.network.xy
    if xy is None:
        return None
    epsg = getattr(scenario, "coord_epsg", None)
    if epsg is not None and epsg != 4326:
        import pyproj

        tr = pyproj.Transformer.from_crs(int(epsg), 4326, always_xy=True)
        lon, lat = tr.transform(xy[:, 0], xy[:, 1])
        return np.column_stack([lon, lat]), f"EPSG:{int(epsg)} -> WGS 84"
    if scenario.coord_system == "lonlat":
        return np.asarray(xy, dtype=float), "lonlat"
    return np.asarray(xy, dtype=float), "planar, not WGS 84"


def _num(v: Any) -> Any:
    """JSON-safe number: None for NaN or infinity (RFC 8259 has neither)."""
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    f = float(v)
    return f if math.isfinite(f) else None


def _pt(p: np.ndarray) -> list[float]:
    return [float(p[0]), float(p[1])]


def _bend(a: np.ndarray, b: np.ndarray, k: int, how: str) -> list[float]:
    """The middle vertex of the k-th parallel edge a -> b: bent sideways by 8 % of its length
    per rank, so that parallel edges are told apart on a map (in a local equirectangular
    frame for lon/lat)."""
    sx = math.cos(math.radians(float(a[1] + b[1]) / 2)) if how != "planar, not WGS 84" else 1.0
    dx, dy = (float(b[0] - a[0])) * sx, float(b[1] - a[1])
    mid = (a + b) / 2
    off = 0.08 * k
    return [float(mid[0] - dy * off / max(sx, 1e-12)), float(mid[1] + dx * off)]


def plan_feature_collection(plan, *, allow_planar: bool = False) -> dict[str, Any] | None:
    """The plan as a GeoJSON FeatureCollection (a dict); None for a network without
    coordinates, or with planar ones and no EPSG code (unless ``allow_planar``)."""
    sc = plan.scenario
    net = sc.network
    got = lonlat_of(sc)
    if got is None or got[1] == "planar, not WGS 84" and not allow_planar:
        return None
    ll, how = got
    feats: list[dict[str, Any]] = []
    # parallel edges: the k-th edge of its (tail, head) pair
    key = net.tail.astype(np.int64) * net.n_nodes + net.head
    order = np.argsort(key, kind="stable")
    rank = np.zeros(net.n_edges, dtype=np.int64)
    sk = key[order]
    for i in range(1, sk.size):
        if sk[i] == sk[i - 1]:
            rank[order[i]] = rank[order[i - 1]] + 1
    for e, r in enumerate(plan.edge_table()):
        props = {"kind": "edge", "edge": e, "from": r["from"], "to": r["to"], "class": r["class"],
                 "length_km": _num(r["length_km"]), "truck_flow_veh_h": _num(r["truck_flow_veh_h"]),
                 "nominal_flow_veh_h": _num(r["nominal_flow_veh_h"]), "latency_min": _num(r["latency_min"]),
                 "latency_increase_pct": _num(r["latency_increase_pct"]),
                 "outside_fit_domain": bool(r["outside_fit_domain"]), "parallel_index": int(rank[e])}
        a, b = ll[net.tail[e]], ll[net.head[e]]
        line = [_pt(a), _pt(b)] if rank[e] == 0 else [_pt(a), _bend(a, b, int(rank[e]), how), _pt(b)]
        feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": line},
                      "properties": props})
    for v, r in enumerate(plan.node_table()):
        d = r["demand_parcels_h"]
        props = {"kind": "node", "node": r["node"], "hub": bool(r["hub"]), "through": bool(net.through[v]),
                 "demand_parcels_h": _num(d), "truck_parcels_h": _num(r["truck_parcels_h"]),
                 "drone_parcels_h": _num(r["drone_parcels_h"]),
                 "truck_share": _num(r["truck_parcels_h"] / d) if d > 0 else None,
                 "drone_share": _num(r["drone_parcels_h"] / d) if d > 0 else None,
                 "drone_latency_min": _num(r["drone_latency_min"])}
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": _pt(ll[v])},
                      "properties": props})
    idx = net.node_index
    for r in plan.hub_table():
        props = {"kind": "hub", **{k: (_num(v) if not isinstance(v, str) else v) for k, v in r.items()}}
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": _pt(ll[idx[r["hub"]]])},
                      "properties": props})
    ops = sc.ops
    de = ops.drone_edges
    if plan.drones and de.n_edges:
        a = plan.drone_flow_parcels_h
        if a is None:  # the paper's one hub: every drone parcel of a node flies from it
            a = np.asarray(plan.drone_parcels_h[de.node], dtype=float)
        for i in np.flatnonzero(a > 1e-9):
            h = int(ops.hubs.node[de.hub[i]])
            v = int(de.node[i])
            props = {"kind": "drone-edge", "hub": int(net.node_ids[h]), "node": int(net.node_ids[v]),
                     "parcels_h": _num(a[i]), "distance_km": _num(de.distance_km[i]),
                     "latency_min": _num(de.latency_h[i] * _MIN_PER_H)}
            feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": [
                _pt(ll[h]), _pt(ll[v])]}, "properties": props})
    mt = plan.metrics
    doc = {
        "type": "FeatureCollection",
        "name": plan.default_stem(),
        "bimodal": {
            "schema": GEOJSON_SCHEMA, "scenario": sc.name, "title": sc.title, "coordinates": how,
            "gamma": plan.gamma, "drones": plan.drones, "formulation": plan.formulation, "strategy": plan.strategy,
            "societal_latency_min": _num(mt.societal_latency_min), "parcel_latency_min": _num(mt.parcel_latency_min),
            "operational_cost_usd_h": _num(mt.operational_cost_usd_h), "drone_share": _num(mt.drone_share),
            "edges_outside_fit_domain": int(len(plan.out_of_domain_edges())),
            "assumptions": list(getattr(sc, "assumptions", ())),
        },
        "features": feats,
    }
    if how != "planar, not WGS 84":
        lon, lat = ll[:, 0], ll[:, 1]
        doc["bbox"] = [float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())]
    return doc


def write_plan_geojson(plan, path: str | os.PathLike[str], *, allow_planar: bool = False) -> Path | None:
    """Write :func:`plan_feature_collection` to ``path`` atomically; None (nothing written)
    where there is no GeoJSON of the plan (no coordinates, or planar ones without EPSG)."""
    doc = plan_feature_collection(plan, allow_planar=allow_planar)
    if doc is None:
        return None
    return atomic_write_text(Path(path), json.dumps(doc, allow_nan=False, separators=(",", ":")) + "\n",
                             parameter="out")
