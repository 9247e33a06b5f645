"""What the page shows of a plan, as plain columns and text (no Bokeh, no browser).

Coordinates are drawn to scale in km: lon/lat networks on a local equirectangular
projection around their centre, planar ones in their unit times ``coord_unit_km``.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass

import numpy as np

from ..metrics import MIN_PER_H
from ..results import Plan
from ..scenario import Scenario

__all__ = ["Geometry", "geometry", "edge_columns", "node_columns", "hub_columns", "drone_columns",
           "ood_columns", "metrics_rows", "metrics_html", "warnings_list", "nice_ceiling", "zone_columns",
           "truck_share", "KM_PER_DEG_LAT"]

KM_PER_DEG_LAT = 110.574
KM_PER_DEG_LON_EQUATOR = 111.320


@dataclass(frozen=True)
class Geometry:
    """Node positions in km and the sideways shift that keeps a road's two directions apart."""

    xy_km: np.ndarray          # (n_nodes, 2)
    offset_km: float

    def to_km(self, scenario: Scenario, pts: np.ndarray) -> np.ndarray:
        return _project(scenario, np.asarray(pts, dtype=float), self._centre)

    _centre: tuple[float, float] = (0.0, 0.0)


def _project(sc: Scenario, pts: np.ndarray, centre: tuple[float, float]) -> np.ndarray:
    if sc.coord_system == "lonlat":
        lon0, lat0 = centre
        return np.c_[(pts[:, 0] - lon0) * KM_PER_DEG_LON_EQUATOR * math.cos(math.radians(lat0)),
                     (pts[:, 1] - lat0) * KM_PER_DEG_LAT]
    return pts * sc.coord_unit_km


def geometry(sc: Scenario) -> Geometry:
    net = sc.network
    n = net.n_nodes
    raw = net.xy if net.xy is not None else np.c_[np.arange(n), np.zeros(n)].astype(float)
    centre = (float(np.mean(raw[:, 0])), float(np.mean(raw[:, 1]))) if sc.coord_system == "lonlat" else (0.0, 0.0)
    xy = _project(sc, raw, centre)
    span = float(np.ptp(xy, axis=0).max()) if n else 1.0
    # about a fifth of a typical edge, and never more than 0.4 % of the map
    seg = np.hypot(*(xy[net.head] - xy[net.tail]).T) if net.n_edges else np.ones(1)
    offset = min(0.2 * float(np.median(seg[seg > 0])) if np.any(seg > 0) else 0.0, 0.004 * (span or 1.0))
    return Geometry(xy_km=xy, offset_km=offset, _centre=centre)


def _shifted(xy: np.ndarray, tail: np.ndarray, head: np.ndarray, offset: float) -> tuple[np.ndarray, np.ndarray]:
    a, b = xy[tail], xy[head]
    d = b - a
    norm = np.hypot(d[:, 0], d[:, 1])[:, None]
    nrm = np.divide(np.stack([d[:, 1], -d[:, 0]], axis=1), norm, out=np.zeros_like(d), where=norm > 0)
    return a + offset * nrm, b + offset * nrm


def edge_static_columns(sc: Scenario, geo: Geometry) -> dict[str, list]:
    """The columns of the edge source that do not change with the plan."""
    net = sc.network
    a, b = _shifted(geo.xy_km, net.tail, net.head, geo.offset_km)
    ids = net.node_ids
    return {
        "xs": np.stack([a[:, 0], b[:, 0]], axis=1).tolist(),
        "ys": np.stack([a[:, 1], b[:, 1]], axis=1).tolist(),
        "edge": [f"{int(ids[t])} -> {int(ids[h])}" for t, h in zip(net.tail.tolist(), net.head.tolist())],
        "road_class": [net.class_names[c] for c in net.edge_class.tolist()],
        "length_km": net.length_km.tolist(),
        "nominal_flow_veh_h": net.nominal_flow_veh_h.tolist(),
    }


def edge_columns(p: Plan) -> dict[str, list]:
    """The per-plan edge columns: truck flow (veh/h), latency (min), % latency increase,
    outside the fit domain, line width."""
    x = np.maximum(np.asarray(p.x_veh_h, dtype=float), 0.0)
    inc = np.asarray(p.latency_increase_pct, dtype=float)
    ood = np.zeros(x.size, dtype=bool)
    ood[p.out_of_domain_edges()] = True
    used = x > 1e-6
    x = np.where(used, x, 0.0)
    return {
        "truck_flow_veh_h": x,
        "latency_min": np.asarray(p.latency_h * MIN_PER_H, dtype=float),
        "latency_increase_pct": np.where(used, inc, 0.0),
        "width": np.where(used, 2.5, 1.0) + np.where(ood, 1.0, 0.0),
    }


def truck_share(p: Plan) -> np.ndarray:
    """Share of each node's demand delivered by truck, in [0, 1]; NaN where there is no demand."""
    d = p.scenario.demand_parcels_h
    share = np.divide(p.truck_parcels_h, d, out=np.full_like(d, np.nan), where=d > 0)
    return np.clip(share, 0.0, 1.0)


def node_static_columns(sc: Scenario, geo: Geometry) -> dict[str, list]:
    """The destinations (nodes with demand): position, number, demand."""
    dest = sc.destinations
    return {
        "x": geo.xy_km[dest, 0].tolist(), "y": geo.xy_km[dest, 1].tolist(),
        "node": sc.network.node_ids[dest].astype(int).tolist(),
        "demand_parcels_h": sc.demand_parcels_h[dest].tolist(),
    }


def node_columns(p: Plan) -> dict[str, list]:
    dest = p.scenario.destinations
    tp = p.truck_parcels_h[dest]
    return {
        "truck_share": truck_share(p)[dest],
        "truck_parcels_h": np.maximum(tp, 0.0),
        "drone_parcels_h": np.maximum(p.drone_parcels_h[dest], 0.0),
        "drone_latency_min": np.asarray(p.scenario.drone_latency_h[dest] * MIN_PER_H, dtype=float),
    }


def hub_columns(sc: Scenario, geo: Geometry, p: Plan | None = None) -> dict[str, list]:
    H = sc.ops.hubs
    nodes = H.node
    cols = {"x": geo.xy_km[nodes, 0].tolist(), "y": geo.xy_km[nodes, 1].tolist(),
            "node": sc.network.node_ids[nodes].astype(int).tolist(),
            "trucks_h": [0.0] * H.n_hubs, "drone_parcels_h": [0.0] * H.n_hubs, "cost_usd_h": [0.0] * H.n_hubs}
    if p is not None:
        rows = p.hub_table()
        cols["trucks_h"] = [r["trucks_h"] for r in rows]
        cols["drone_parcels_h"] = [r["drone_parcels_h"] for r in rows]
        cols["cost_usd_h"] = [r["cost_usd_h"] for r in rows]
    return cols


def drone_columns(p: Plan, geo: Geometry) -> dict[str, list]:
    """The drone flights in use: hub -> node, parcels/h."""
    sc = p.scenario
    if p.drone_flow_parcels_h is not None:
        de = sc.ops.drone_edges
        a = np.asarray(p.drone_flow_parcels_h, dtype=float)
        used = np.flatnonzero(a > 1e-9 * max(1.0, float(a.max(initial=0.0))))
        hubs, nodes, flow = sc.ops.hubs.node[de.hub[used]], de.node[used], a[used]
    else:
        dp = np.asarray(p.drone_parcels_h, dtype=float)
        nodes = np.flatnonzero(dp > 1e-6)
        hubs, flow = np.full(nodes.size, sc.hub), dp[nodes]
    xy = geo.xy_km
    ids = sc.network.node_ids
    return {"xs": np.stack([xy[hubs, 0], xy[nodes, 0]], axis=1).tolist(),
            "ys": np.stack([xy[hubs, 1], xy[nodes, 1]], axis=1).tolist(),
            "flight": [f"hub {int(ids[h])} -> {int(ids[v])}" for h, v in zip(hubs.tolist(), nodes.tolist())],
            "drone_parcels_h": flow.tolist()}


def ood_columns(p: Plan, static: dict[str, list]) -> dict[str, list]:
    """The edges whose flows leave the latency fit's domain (drawn on top, dashed)."""
    e = p.out_of_domain_edges().tolist()
    x = p.x_veh_h
    f0 = p.scenario.network.nominal_flow_veh_h
    return {"xs": [static["xs"][i] for i in e], "ys": [static["ys"][i] for i in e],
            "edge": [static["edge"][i] for i in e], "truck_flow_veh_h": [float(x[i]) for i in e],
            "total_flow_veh_h": [float(x[i] + f0[i]) for i in e]}


def zone_columns(sc: Scenario, geo: Geometry) -> dict[str, list]:
    xs, ys = [], []
    for z in sc.ops.zones:
        for poly in getattr(z, "geoms", [z]):
            pts = geo.to_km(sc, np.asarray(poly.exterior.coords))
            xs.append(pts[:, 0].tolist())
            ys.append(pts[:, 1].tolist())
    return {"xs": xs, "ys": ys}


def warnings_list(p: Plan, limit: int = 12) -> list[str]:
    """One line per edge outside the latency fit's domain (the plan extrapolates there)."""
    net = p.scenario.network
    model = p.latency_model
    out = []
    e = p.out_of_domain_edges()
    for i in e[:limit].tolist():
        dom = model.classes[net.class_names[net.edge_class[i]]].domain
        tot = float(p.x_veh_h[i] + net.nominal_flow_veh_h[i])
        out.append(f"{net.edge_label(i)} ({net.class_names[net.edge_class[i]]}): trucks {p.x_veh_h[i]:,.1f} veh/h "
                   f"(fit up to {dom.max_truck_flow_veh_h:,.0f}), total {tot:,.0f} veh/h "
                   f"(fit up to {dom.max_total_flow_veh_h:,.0f})")
    if e.size > limit:
        out.append(f"... and {e.size - limit} more")
    return out


def metrics_rows(p: Plan) -> list[tuple[str, str]]:
    """(label, value with unit) for the metrics panel."""
    mt = p.metrics
    budget = p.scenario.budget_usd_h
    use = 100.0 * mt.operational_cost_usd_h / budget if budget > 0 else float("nan")
    return [
        ("societal latency", f"{mt.societal_latency_min:.4f} min"),
        ("parcel latency", f"{mt.parcel_latency_min:.4f} min"),
        ("operating cost", f"{mt.operational_cost_usd_h:,.2f} $/h"),
        ("budget", f"{budget:,.2f} $/h ({use:.1f} % used)"),
        ("drone share", f"{max(100 * mt.drone_share, 0.0):.2f} % ({max(mt.drone_parcels_h, 0.0):,.0f} of "
                        f"{p.scenario.total_demand_parcels_h:,.0f} parcels/h)"),
        ("objective J", f"{mt.objective_h * MIN_PER_H:.4f} min"),
        ("edges outside fit", f"{len(p.out_of_domain_edges())}"),
        ("strategy", p.strategy),
        ("solve", f"{p.status}, build {p.build_seconds * 1e3:.0f} ms + solve {p.solve_seconds * 1e3:.0f} ms"),
    ]


def metrics_html(p: Plan) -> str:
    head = (f"<b>{html.escape(p.scenario.name)}</b>: gamma = {p.gamma:g}, drones {'on' if p.drones else 'off'}, "
            f"{html.escape(p.formulation)} form")
    rows = "".join(f"<tr><td>{html.escape(k)}</td><td class='v' data-metric='{html.escape(k)}'>"
                   f"{html.escape(v)}</td></tr>" for k, v in metrics_rows(p))
    return f"<div class='bimodal-metrics'>{head}<table>{rows}</table></div>"


def nice_ceiling(v: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k that is >= v (1 for v <= 0)."""
    if not np.isfinite(v) or v <= 0:
        return 1.0
    k = math.floor(math.log10(v))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * 10 ** k >= v * (1 - 1e-12):
            return m * 10 ** k
    return 10.0 ** (k + 1)
