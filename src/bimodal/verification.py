"""Checking a plan's flows against every constraint of its problem (SPEC sections 3-5).

:func:`verify` needs only the scenario, the drone switch and the flows, so a plan read
back from disk is checked the same way as one just solved.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .scenario import Scenario

__all__ = ["Verification", "verify", "tolerance_trucks_h"]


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


def verify(scenario: Scenario, drones: bool, x: np.ndarray, y: np.ndarray) -> Verification:
    """Check bounds, conservation, demand and budget of edge flows x and arrivals y."""
    sc = scenario
    net = sc.network
    m, d = sc.parcels_per_truck, sc.demand_parcels_h
    keep = np.ones(net.n_nodes, dtype=bool)
    keep[sc.hub] = False
    cons = (net.incidence @ x - y)[keep]
    dR = m * y
    cost = sc.truck_cost_usd_h * y.sum() + sc.drone_cost_usd_h * (d - dR).sum()
    blocked = ~net.truck_usable(sc.hub)
    t = tolerance_trucks_h(sc)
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
