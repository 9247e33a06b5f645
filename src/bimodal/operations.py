"""Real operations (SPEC section 8): several hubs, drone range and payload, no-fly zones, fleets.

:class:`Operations` is validated once, where a scenario builds it, into frozen numpy arrays:
the hubs with their fleets, ranges, speeds and prices (:class:`Hubs`), the payload share of
every node, the no-fly zones, and the drone edges (:class:`DroneEdges`): every (hub,
destination) pair a drone may fly, within range and clear of every zone, computed
vectorised over all pairs (zone crossing by segment-polygon intersection with Shapely; for
lon/lat coordinates along the great-circle arc).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .network import great_circle_km, planar_distance_km

__all__ = ["Hubs", "DroneEdges", "Operations", "drone_edges", "pair_distance_km", "ARC_POINTS"]

#: Points per drone flight when a lon/lat flight is tested against the zones (the arc is
#: drawn through them; at city scale the chord and the arc differ by centimetres).
ARC_POINTS = 17


def _frozen(a, dtype=float) -> np.ndarray:
    out = np.array(a, dtype=dtype, copy=True)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class Hubs:
    """The hubs and their per-hub limits and prices (one entry per hub, in order).

    Attributes
    ----------
    node
        Node index of each hub.
    truck_fleet_trucks_h
        T_h, trucks/h that may leave the hub (inf: no limit).
    drone_fleet_parcels_h
        A_h, parcels/h its drones may fly (inf: no limit).
    drone_range_km
        R_h, the farthest one-way flight (inf: no limit).
    drone_speed_km_h
        s_h.
    truck_cost_usd_h, drone_cost_usd_h
        c^T_h per truck and c^D_h per drone (one drone = one parcel), $/h.
    """

    node: np.ndarray
    truck_fleet_trucks_h: np.ndarray
    drone_fleet_parcels_h: np.ndarray
    drone_range_km: np.ndarray
    drone_speed_km_h: np.ndarray
    truck_cost_usd_h: np.ndarray
    drone_cost_usd_h: np.ndarray

    def __post_init__(self) -> None:
        node = _frozen(self.node, np.int64)
        object.__setattr__(self, "node", node)
        n = node.size
        if n == 0:
            raise InputError("hubs: at least one hub is needed", parameter="hubs")
        if np.unique(node).size != n:
            raise InputError(f"hubs: hub nodes must differ, got {node.tolist()}", parameter="hubs")
        for name, low, strict in (("truck_fleet_trucks_h", 0.0, False), ("drone_fleet_parcels_h", 0.0, False),
                                  ("drone_range_km", 0.0, True), ("drone_speed_km_h", 0.0, True),
                                  ("truck_cost_usd_h", 0.0, False), ("drone_cost_usd_h", 0.0, False)):
            a = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (n,))
            bad = np.isnan(a) | ((a <= low) if strict else (a < low))
            if name in ("drone_speed_km_h", "truck_cost_usd_h", "drone_cost_usd_h"):
                bad |= ~np.isfinite(a)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                rel = ">" if strict else ">="
                raise InputError(f"hubs[{i}].{name} is {float(a[i])!r}, expected a number {rel} {low:g}",
                                 parameter=f"hubs[{i}].{name}", value=float(a[i]))
            object.__setattr__(self, name, _frozen(a))

    @property
    def n_hubs(self) -> int:
        return int(self.node.size)

    @classmethod
    def single(cls, node: int, *, drone_speed_km_h: float, truck_cost_usd_h: float,
               drone_cost_usd_h: float) -> "Hubs":
        """One hub with no limits: the paper's set-up."""
        inf = np.array([np.inf])
        return cls(node=np.array([node]), truck_fleet_trucks_h=inf, drone_fleet_parcels_h=inf, drone_range_km=inf,
                   drone_speed_km_h=np.array([drone_speed_km_h]), truck_cost_usd_h=np.array([truck_cost_usd_h]),
                   drone_cost_usd_h=np.array([drone_cost_usd_h]))


@dataclass(frozen=True, eq=False)
class DroneEdges:
    """The drone flights allowed: hub index, destination node, distance, latency, cost."""

    hub: np.ndarray
    node: np.ndarray
    distance_km: np.ndarray
    latency_h: np.ndarray
    cost_usd_parcel: np.ndarray

    def __post_init__(self) -> None:
        for name, dt in (("hub", np.int64), ("node", np.int64), ("distance_km", float), ("latency_h", float),
                         ("cost_usd_parcel", float)):
            object.__setattr__(self, name, _frozen(getattr(self, name), dt))

    @property
    def n_edges(self) -> int:
        return int(self.node.size)


@dataclass(frozen=True, eq=False)
class Operations:
    """Hubs, payload shares, zones and the drone edges they allow.

    Attributes
    ----------
    hubs
        :class:`Hubs`.
    payload_share
        pi_v per node, in [0, 1]: the share of v's parcels a drone may carry.
    drone_edges
        :class:`DroneEdges`.
    zones
        The no-fly zones (Shapely polygons, in the network's coordinates).
    out_of_range, behind_zone
        Per destination: no hub's drones reach it within range / every in-range flight to it
        crosses a zone (for naming infeasibility).
    """

    hubs: Hubs
    payload_share: np.ndarray
    drone_edges: DroneEdges
    zones: tuple = ()
    out_of_range: np.ndarray | None = None
    behind_zone: np.ndarray | None = None

    def __post_init__(self) -> None:
        pi = np.asarray(self.payload_share, dtype=float)
        if pi.ndim != 1 or np.any(~np.isfinite(pi)) or np.any((pi < 0) | (pi > 1)):
            bad = np.flatnonzero(~np.isfinite(pi) | (pi < 0) | (pi > 1))
            raise InputError(f"payload_share must be in [0, 1] at every node, got {pi[bad[:3]].tolist()} at "
                             f"node indices {bad[:3].tolist()}", parameter="payload_share")
        object.__setattr__(self, "payload_share", _frozen(pi))
        object.__setattr__(self, "zones", tuple(self.zones))
        for name in ("out_of_range", "behind_zone"):
            v = getattr(self, name)
            object.__setattr__(self, name, _frozen(np.zeros(pi.size, bool) if v is None else v, bool))

    @property
    def is_paper_case(self) -> bool:
        """One hub, no fleet limits, drones reach every destination, every parcel may fly:
        exactly SPEC sections 3-5 (the planner then uses that model's layouts)."""
        h = self.hubs
        return (h.n_hubs == 1 and not np.isfinite(h.truck_fleet_trucks_h).any()
                and not np.isfinite(h.drone_fleet_parcels_h).any() and not np.isfinite(h.drone_range_km).any()
                and not self.zones and bool(np.all(self.payload_share == 1.0)))


def pair_distance_km(a: np.ndarray, b: np.ndarray, system: str, unit_km: float) -> np.ndarray:
    """Distances between point arrays a and b (n, 2): great-circle for lon/lat, else planar."""
    if system == "lonlat":
        return great_circle_km(a[:, 0], a[:, 1], b[:, 0], b[:, 1])
    return planar_distance_km(a[:, 0], a[:, 1], b[:, 0], b[:, 1], unit_km)


def _arc_points(a: np.ndarray, b: np.ndarray, k: int) -> np.ndarray:
    """(n, k, 2) lon/lat points along the great-circle arcs from a to b (degrees)."""
    def unit(p):
        lon, lat = np.radians(p[:, 0]), np.radians(p[:, 1])
        return np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], axis=1)

    ua, ub = unit(a), unit(b)
    omega = np.arccos(np.clip(np.sum(ua * ub, axis=1), -1.0, 1.0))[:, None, None]
    t = np.linspace(0.0, 1.0, k)[None, :, None]
    small = omega < 1e-12
    s = np.where(small, 1.0, np.sin(omega))
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * omega) / s)
    wb = np.where(small, t, np.sin(t * omega) / s)
    p = wa * ua[:, None, :] + wb * ub[:, None, :]
    lat = np.degrees(np.arcsin(np.clip(p[..., 2] / np.linalg.norm(p, axis=2), -1.0, 1.0)))
    lon = np.degrees(np.arctan2(p[..., 1], p[..., 0]))
    return np.stack([lon, lat], axis=2)


def drone_edges(xy: np.ndarray | None, system: str, unit_km: float, hubs: Hubs, destinations: np.ndarray,
                zones: tuple = (), *, distance_km: np.ndarray | None = None) -> tuple[DroneEdges, np.ndarray, np.ndarray]:
    """Every (hub, destination) flight within the hub's range that meets no zone.

    Parameters
    ----------
    xy
        Node coordinates (n_nodes, 2), or None when ``distance_km`` is given.
    system, unit_km
        ``"lonlat"`` (degrees) or ``"planar"`` (in units of ``unit_km`` km).
    destinations
        Node indices with demand (hubs are never destinations).
    zones
        Shapely (Multi)Polygons in the same coordinates.
    distance_km
        (n_hubs, n_nodes) flight distances instead of ``xy`` (zones then need ``xy``).

    Returns
    -------
    (DroneEdges, out_of_range, behind_zone)
        The edges, and per node whether no hub reaches it within range / every in-range
        flight to it crosses a zone.
    """
    nh, nd = hubs.n_hubs, destinations.size
    h_idx = np.repeat(np.arange(nh), nd)
    v_idx = np.tile(destinations, nh)
    if distance_km is not None:
        dist = np.asarray(distance_km, dtype=float)[h_idx, v_idx]
    else:
        if xy is None:
            raise InputError("drone edges need node coordinates or drone distances", parameter="xy")
        dist = pair_distance_km(xy[hubs.node[h_idx]], xy[v_idx], system, unit_km)
    in_range = dist <= hubs.drone_range_km[h_idx] * (1 + 1e-12)
    clear = np.ones(dist.size, dtype=bool)
    if zones and in_range.any():
        if xy is None:
            raise InputError("no-fly zones need node coordinates", parameter="zones")
        import shapely

        cand = np.flatnonzero(in_range)
        a, b = xy[hubs.node[h_idx[cand]]], xy[v_idx[cand]]
        pts = _arc_points(a, b, ARC_POINTS) if system == "lonlat" else np.stack([a, b], axis=1)
        lines = shapely.linestrings(pts)
        union = shapely.union_all(list(zones))
        shapely.prepare(union)
        clear[cand] = ~shapely.intersects(union, lines)
    ok = in_range & clear
    n_nodes = int(max(v_idx.max(initial=-1) + 1, hubs.node.max(initial=-1) + 1)) if xy is None else xy.shape[0]
    out_of_range = np.zeros(n_nodes, dtype=bool)
    behind_zone = np.zeros(n_nodes, dtype=bool)
    if nd:
        any_range = np.zeros(n_nodes, dtype=bool)
        np.logical_or.at(any_range, v_idx, in_range)
        any_ok = np.zeros(n_nodes, dtype=bool)
        np.logical_or.at(any_ok, v_idx, ok)
        out_of_range[destinations] = ~any_range[destinations]
        behind_zone[destinations] = any_range[destinations] & ~any_ok[destinations]
    h, v, d = h_idx[ok], v_idx[ok], dist[ok]
    edges = DroneEdges(hub=h, node=v, distance_km=d, latency_h=d / hubs.drone_speed_km_h[h],
                       cost_usd_parcel=hubs.drone_cost_usd_h[h])
    return edges, out_of_range, behind_zone
