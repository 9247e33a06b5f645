"""Checking a plan's flows against every constraint of its problem (SPEC sections 3-5).

:func:`verify` needs only the scenario, the drone switch and the flows, so a plan read
back from disk is checked the same way as one just solved.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable

import numpy as np

from .scenario import Scenario

__all__ = ["Verification", "verify", "verifier", "tolerance_trucks_h"]


@dataclass(frozen=True)
class Verification:
    """Largest violations of a plan's constraints, in the constraints' own units."""

    min_flow_veh_h: float        # most negative x (before clipping round-off)
    min_truck_arrivals: float    # most negative y
    max_over_demand_parcels_h: float  # largest m*y_v - d_v
    max_drone_shortfall_parcels_h: float  # without drones: largest |d_v - m*y_v|
    max_conservation_trucks_h: float  # largest |inflow - outflow - y_v| at v != hub
    budget_excess_usd_h: float   # C - C0 (<= 0 when within budget)
    blocked_flow_veh_h: float    # flow on edges trucks may not use
    tolerance: float             # trucks/h
    tolerance_parcels_h: float   # the same tolerance in parcels/h (x m)
    tolerance_usd_h: float       # and in $/h (x the dearer of a truck and m drones)
    # several hubs and drone limits (SPEC section 8); 0 in the paper's set-up
    min_departures_trucks_h: float = 0.0        # most negative net outflow at a hub
    truck_fleet_excess_trucks_h: float = 0.0    # largest t_h - T_h
    drone_fleet_excess_parcels_h: float = 0.0   # largest sum_v a_hv - A_h
    payload_excess_parcels_h: float = 0.0       # largest sum_h a_hv - pi_v d_v
    min_drone_flow_parcels_h: float = 0.0       # most negative a_hv

    @property
    def ok(self) -> bool:
        t = self.tolerance
        return (
            self.min_flow_veh_h >= -t
            and self.min_truck_arrivals >= -t
            and self.max_over_demand_parcels_h <= self.tolerance_parcels_h
            and self.max_drone_shortfall_parcels_h <= self.tolerance_parcels_h
            and self.max_conservation_trucks_h <= t
            and self.budget_excess_usd_h <= self.tolerance_usd_h
            and self.blocked_flow_veh_h <= t
            and self.min_departures_trucks_h >= -t
            and self.truck_fleet_excess_trucks_h <= t
            and self.drone_fleet_excess_parcels_h <= self.tolerance_parcels_h
            and self.payload_excess_parcels_h <= self.tolerance_parcels_h
            and self.min_drone_flow_parcels_h >= -self.tolerance_parcels_h
        )

    def worst(self) -> str:
        items = {f.name: getattr(self, f.name) for f in fields(self) if not f.name.startswith("tolerance")}
        return ", ".join(f"{k}={v:.3g}" for k, v in items.items())

    def to_dict(self) -> dict[str, float | bool]:
        return {**{f.name: float(getattr(self, f.name)) for f in fields(self)}, "ok": self.ok}


def tolerance_trucks_h(scenario: Scenario) -> float:
    """Absolute tolerance in trucks/h, relative to the largest possible truck flow."""
    total_trucks = scenario.total_demand_parcels_h / scenario.parcels_per_truck
    return 1e-5 * max(1.0, total_trucks)


def verify(scenario: Scenario, drones: bool, x: np.ndarray, y: np.ndarray,
           drone_parcels_h: np.ndarray | None = None) -> Verification:
    """Check bounds, conservation, demand and budget of edge flows x and arrivals y.

    With several hubs or drone limits, ``drone_parcels_h`` (parcels/h on every drone edge
    of ``scenario.ops``) is checked too: demand, payload shares, fleets, per-hub prices.
    """
    return verifier(scenario)(drones, x, y, drone_parcels_h)


def verifier(scenario: Scenario) -> Callable[..., Verification]:
    """:func:`verify` on ``scenario`` (same arguments after it), with what does not depend on
    the flows worked out once: for checking several flows of one scenario (a plan checks
    its solver's and then its paths')."""
    if not scenario.is_paper_case:
        return lambda drones, x, y, drone_parcels_h=None: _verify_operations(scenario, drones, x, y, drone_parcels_h)
    blocked = ~scenario.network.truck_usable(scenario.hub)
    t = tolerance_trucks_h(scenario)
    return lambda drones, x, y, drone_parcels_h=None: _verify_paper(scenario, drones, x, y, blocked, t)


def _verify_paper(sc: Scenario, drones: bool, x: np.ndarray, y: np.ndarray, blocked: np.ndarray,
                  t: float) -> Verification:
    net = sc.network
    m, d = sc.parcels_per_truck, sc.demand_parcels_h
    cons = net.incidence @ x - y
    cons[sc.hub] = 0.0  # (the hub has no conservation row)
    dR = m * y
    cost = sc.truck_cost_usd_h * y.sum() + sc.drone_cost_usd_h * (d - dR).sum()
    return Verification(
        min_flow_veh_h=float(x.min(initial=0.0)),
        min_truck_arrivals=float(y.min(initial=0.0)),
        max_over_demand_parcels_h=float((dR - d).max(initial=0.0)),
        max_drone_shortfall_parcels_h=0.0 if drones else float(np.abs(d - dR).max(initial=0.0)),
        max_conservation_trucks_h=float(np.abs(cons).max(initial=0.0)),
        budget_excess_usd_h=float(cost - sc.budget_usd_h) if drones else 0.0,
        blocked_flow_veh_h=float(np.abs(x[blocked]).max(initial=0.0)),
        tolerance=t,
        tolerance_parcels_h=t * m,
        tolerance_usd_h=t * max(sc.truck_cost_usd_h, m * sc.drone_cost_usd_h),
    )


def departures_trucks_h(scenario: Scenario, x: np.ndarray) -> np.ndarray:
    """Net trucks/h leaving each hub of ``scenario.ops`` (out - in), from edge flows x."""
    net = scenario.network
    return -(net.incidence @ x)[scenario.ops.hubs.node]


def _verify_operations(scenario: Scenario, drones: bool, x: np.ndarray, y: np.ndarray,
                       a: np.ndarray | None) -> Verification:
    sc = scenario
    net = sc.network
    ops = sc.ops
    H, de = ops.hubs, ops.drone_edges
    m, d = sc.parcels_per_truck, sc.demand_parcels_h
    a = np.zeros(de.n_edges) if a is None else np.asarray(a, dtype=float)
    is_hub = np.zeros(net.n_nodes, dtype=bool)
    is_hub[H.node] = True
    cons = (net.incidence @ x - y)[~is_hub]
    t = departures_trucks_h(sc, x)
    flown = np.bincount(de.node, weights=a, minlength=net.n_nodes).astype(float)
    per_hub = np.bincount(de.hub, weights=a, minlength=H.n_hubs).astype(float)
    cost = float(H.truck_cost_usd_h @ np.maximum(t, 0.0) + de.cost_usd_parcel @ a)
    blocked = ~(net.through[net.tail] | is_hub[net.tail])
    tol = tolerance_trucks_h(sc)
    return Verification(
        min_flow_veh_h=float(x.min(initial=0.0)),
        min_truck_arrivals=float(y.min(initial=0.0)),
        max_over_demand_parcels_h=float((m * y + flown - d).max(initial=0.0)),
        # the demand is an equality: parcels neither trucked nor flown
        max_drone_shortfall_parcels_h=float(np.abs(d - m * y - flown).max(initial=0.0)),
        max_conservation_trucks_h=float(np.abs(cons).max(initial=0.0)),
        budget_excess_usd_h=cost - sc.budget_usd_h,
        blocked_flow_veh_h=float(np.abs(x[blocked]).max(initial=0.0)),
        tolerance=tol,
        tolerance_parcels_h=tol * m,
        tolerance_usd_h=tol * max(float(H.truck_cost_usd_h.max()), m * float(H.drone_cost_usd_h.max())),
        min_departures_trucks_h=float(t.min(initial=0.0)),
        truck_fleet_excess_trucks_h=float(np.max(t - H.truck_fleet_trucks_h, initial=0.0)),
        drone_fleet_excess_parcels_h=float(np.max(per_hub - H.drone_fleet_parcels_h, initial=0.0)),
        payload_excess_parcels_h=float(np.max(flown - ops.payload_share * d, initial=0.0)) if drones
        else float(np.abs(a).max(initial=0.0)),
        min_drone_flow_parcels_h=float(a.min(initial=0.0)),
    )
