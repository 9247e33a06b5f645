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
from ..errors import InputError
from ..results import Plan
from ..scenario import Scenario

__all__ = ["Geometry", "geometry", "edge_columns", "node_columns", "hub_columns", "drone_flights", "metrics_rows",
           "metrics_html", "warnings_list", "warnings_html", "nice_ceiling", "zone_columns", "truck_share", "edge_segments",
           "edge_info_static", "colour_bins", "binned_lines", "nan_lines", "KM_PER_DEG_LAT"]

KM_PER_DEG_LAT = 110.574
KM_PER_DEG_LON_EQUATOR = 111.320


@dataclass(frozen=True)
class Geometry:
    """Node positions as drawn and the sideways shift that keeps a road's two directions apart,
    both in :attr:`unit`: ``"km"`` (to scale: lon/lat on a local equirectangular projection
    around the centre, planar coordinates times ``coord_unit_km``) or ``"m"`` (Web Mercator,
    EPSG:3857, the projection of map tiles; lon/lat networks only)."""

    xy: np.ndarray             # (n_nodes, 2), in `unit`
    offset: float              # in `unit`
    unit: str = "km"
    _centre: tuple[float, float] = (0.0, 0.0)

    @property
    def mercator(self) -> bool:
        return self.unit == "m"

    def project(self, scenario: Scenario, pts: np.ndarray) -> np.ndarray:
        """Points in the network's coordinates -> drawn coordinates."""
        pts = np.asarray(pts, dtype=float)
        return _web_mercator_m(pts) if self.mercator else _project(scenario, pts, self._centre)


def _project(sc: Scenario, pts: np.ndarray, centre: tuple[float, float]) -> np.ndarray:
    if sc.coord_system == "lonlat":
        lon0, lat0 = centre
        return np.c_[(pts[:, 0] - lon0) * KM_PER_DEG_LON_EQUATOR * math.cos(math.radians(lat0)),
                     (pts[:, 1] - lat0) * KM_PER_DEG_LAT]
    return pts * sc.coord_unit_km


def _web_mercator_m(lonlat: np.ndarray) -> np.ndarray:
    """WGS 84 lon/lat (degrees) -> Web Mercator x, y (m), with pyproj."""
    from pyproj import Transformer

    t = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
    x, y = t.transform(lonlat[:, 0], lonlat[:, 1])
    return np.c_[np.asarray(x, dtype=float), np.asarray(y, dtype=float)]


def geometry(sc: Scenario, *, mercator: bool = False) -> Geometry:
    """Where the nodes are drawn: to scale in km, or (``mercator``) in Web Mercator metres
    under map tiles.

    Raises
    ------
    InputError
        ``mercator`` for a network that is not in lon/lat (``parameter="tiles"``).
    """
    net = sc.network
    n = net.n_nodes
    if mercator and (sc.coord_system != "lonlat" or net.xy is None):
        raise InputError(f"tiles: a base map needs a network in lon/lat; {sc.name!r} has "
                         f"{'no node coordinates' if net.xy is None else sc.coord_system + ' coordinates'}",
                         parameter="tiles")
    raw = net.xy if net.xy is not None else np.c_[np.arange(n), np.zeros(n)].astype(float)
    centre = (float(np.mean(raw[:, 0])), float(np.mean(raw[:, 1]))) if sc.coord_system == "lonlat" else (0.0, 0.0)
    xy = _web_mercator_m(raw) if mercator else _project(sc, raw, centre)
    span = float(np.ptp(xy, axis=0).max()) if n else 1.0
    # about a fifth of a typical edge, and never more than 0.4 % of the map
    seg = np.hypot(*(xy[net.head] - xy[net.tail]).T) if net.n_edges else np.ones(1)
    offset = min(0.2 * float(np.median(seg[seg > 0])) if np.any(seg > 0) else 0.0, 0.004 * (span or 1.0))
    return Geometry(xy=xy, offset=offset, unit="m" if mercator else "km", _centre=centre)


def _shifted(xy: np.ndarray, tail: np.ndarray, head: np.ndarray, offset: float) -> tuple[np.ndarray, np.ndarray]:
    a, b = xy[tail], xy[head]
    d = b - a
    norm = np.hypot(d[:, 0], d[:, 1])[:, None]
    nrm = np.divide(np.stack([d[:, 1], -d[:, 0]], axis=1), norm, out=np.zeros_like(d), where=norm > 0)
    return a + offset * nrm, b + offset * nrm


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
        "outside_fit_domain": ood.astype(np.int8),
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
        "x": geo.xy[dest, 0].tolist(), "y": geo.xy[dest, 1].tolist(), "i": dest.astype(int).tolist(),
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
    cols = {"x": geo.xy[nodes, 0].tolist(), "y": geo.xy[nodes, 1].tolist(), "i": nodes.astype(int).tolist(),
            "node": sc.network.node_ids[nodes].astype(int).tolist(),
            "trucks_h": [0.0] * H.n_hubs, "drone_parcels_h": [0.0] * H.n_hubs, "cost_usd_h": [0.0] * H.n_hubs}
    if p is not None:
        rows = p.hub_table()
        cols["trucks_h"] = [r["trucks_h"] for r in rows]
        cols["drone_parcels_h"] = [r["drone_parcels_h"] for r in rows]
        cols["cost_usd_h"] = [r["cost_usd_h"] for r in rows]
    return cols


def drone_flights(p: Plan) -> dict[str, np.ndarray]:
    """The drone flights in use: hub and node indices, parcels/h, flight minutes."""
    sc = p.scenario
    if p.drone_flow_parcels_h is not None:
        de = sc.ops.drone_edges
        a = np.asarray(p.drone_flow_parcels_h, dtype=float)
        used = np.flatnonzero(a > 1e-9 * max(1.0, float(a.max(initial=0.0))))
        return {"hub": sc.ops.hubs.node[de.hub[used]], "node": de.node[used], "drone_parcels_h": a[used],
                "flight_min": de.latency_h[used] * MIN_PER_H}
    dp = np.asarray(p.drone_parcels_h, dtype=float)
    # the solver's round-off (a few 1e-5 parcels/h of 5,000) is not a flight
    nodes = np.flatnonzero(dp > 1e-6 * np.maximum(sc.demand_parcels_h, 1.0)) if p.drones else np.zeros(0, np.int64)
    return {"hub": np.full(nodes.size, sc.hub), "node": nodes, "drone_parcels_h": dp[nodes],
            "flight_min": sc.drone_latency_h[nodes] * MIN_PER_H}


def zone_columns(sc: Scenario, geo: Geometry) -> dict[str, list]:
    xs, ys = [], []
    for z in sc.ops.zones:
        for poly in getattr(z, "geoms", [z]):
            pts = geo.project(sc, np.asarray(poly.exterior.coords))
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


def warnings_html(p: Plan) -> str:
    """The fit-domain warnings as an HTML list (escaped)."""
    lines = warnings_list(p)
    if not lines:
        return "<div class='bimodal-warnings'>All edge flows are inside the latency fit's domain.</div>"
    items = "".join(f"<li>{html.escape(x)}</li>" for x in lines)
    return (f"<div class='bimodal-warnings'><b>Outside the latency fit's domain</b> (the plan extrapolates "
            f"the fit there; dashed blue on the map):<ul style='margin:2px 0 0 14px;padding:0'>{items}</ul></div>")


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


# ---------------------------------------------------------------------------------------
# Edges as a few NaN-separated lines (one WebGL draw call each) instead of one line per edge

def edge_segments(sc: Scenario, geo: Geometry) -> np.ndarray:
    """(n_edges, 2, 2): each edge's two end points (in ``geo.unit``), shifted sideways off the road's axis."""
    net = sc.network
    a, b = _shifted(geo.xy, net.tail, net.head, geo.offset)
    return np.stack([a, b], axis=1)


def edge_info_static(sc: Scenario) -> dict[str, np.ndarray]:
    """Per edge, what the hover shows that the plan does not change."""
    net = sc.network
    ids = net.node_ids
    return {"from": ids[net.tail].astype(np.int64), "to": ids[net.head].astype(np.int64),
            "road_class": net.edge_class.astype(np.int32), "length_km": np.asarray(net.length_km, dtype=float),
            "nominal_flow_veh_h": np.asarray(net.nominal_flow_veh_h, dtype=float)}


def colour_bins(values: np.ndarray, used: np.ndarray, low: float, high: float, n: int, *, log: bool) -> np.ndarray:
    """The colour of each edge on a fixed scale: -1 unused (grey), 0..n-1 the palette's n
    equal steps from ``low`` to ``high`` (in log space if ``log``; below ``low`` -> 0),
    n above ``high``. The same steps as Bokeh's linear / log colour mappers."""
    v = np.asarray(values, dtype=float)
    if log:
        t = (np.log(np.maximum(v, low)) - math.log(low)) / (math.log(high) - math.log(low))
    else:
        t = (v - low) / (high - low)
    k = np.clip(np.floor(t * n), 0, n - 1).astype(np.int64)
    k[v > high * (1 + 1e-12)] = n
    return np.where(used, k, -1)


def binned_lines(segs: np.ndarray, bins: np.ndarray, n_bins: int) -> list[dict[str, np.ndarray]]:
    """For each bin -1..n_bins, the columns of one line glyph: x, y with a NaN row after every
    edge (a gap), and ``e``, the edge index of each row (for the hover)."""
    out = []
    for b in range(-1, n_bins + 1):
        e = np.flatnonzero(bins == b)
        pts = np.full((e.size, 3, 2), np.nan)
        pts[:, :2, :] = segs[e]
        out.append({"x": pts[:, :, 0].ravel(), "y": pts[:, :, 1].ravel(), "e": np.repeat(e, 3).astype(np.int32)})
    return out


def nan_lines(a: np.ndarray, b: np.ndarray, **columns: np.ndarray) -> dict[str, np.ndarray]:
    """Segments a[i] -> b[i] as one NaN-separated line; ``columns`` repeated per row (for the hover)."""
    pts = np.full((len(a), 3, 2), np.nan)
    if len(a):
        pts[:, 0, :], pts[:, 1, :] = a, b
    cols = {"x": pts[:, :, 0].ravel(), "y": pts[:, :, 1].ravel()}
    for k, v in columns.items():
        cols[k] = np.repeat(np.asarray(v), 3)
    return cols
