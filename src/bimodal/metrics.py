"""The metrics of SPEC section 4, computed from edge flows x and truck arrivals y alone.

Independent of any QP objective, so that a plan's numbers can be cross-checked against its
solver's, and recomputed for a plan read back from disk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._arrays import dot
from .latency import EdgeLatency
from .scenario import Scenario
from .verification import departures_trucks_h

__all__ = ["Metrics", "compute_metrics", "edge_latency_h", "MIN_PER_H"]

MIN_PER_H = 60.0


@dataclass(frozen=True)
class Metrics:
    """SPEC section 4, all computed from x and y. Latencies in hours, cost in $/h."""

    societal_latency_h: float
    parcel_latency_h: float
    truck_latency_total_h: float   # LR, parcel-hours per hour by road
    drone_latency_total_h: float   # LA, parcel-hours per hour by air
    operational_cost_usd_h: float
    truck_parcels_h: float
    drone_parcels_h: float
    drone_share: float
    objective_h: float             # J = gamma L + (1 - gamma) LS

    @property
    def societal_latency_min(self) -> float:
        return self.societal_latency_h * MIN_PER_H

    @property
    def parcel_latency_min(self) -> float:
        return self.parcel_latency_h * MIN_PER_H

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.__dict__.items()}


def edge_latency_h(weights: np.ndarray, x_veh_h: np.ndarray, f0_veh_h: np.ndarray) -> np.ndarray:
    """l_e(x_e) = w0 + w1 x + w2 (x + f0), hours."""
    return weights[:, 0] + weights[:, 1] * x_veh_h + weights[:, 2] * (x_veh_h + f0_veh_h)


def compute_metrics(scenario: Scenario, latency: EdgeLatency | np.ndarray, x: np.ndarray, y: np.ndarray, *,
                    gamma: float, drone_parcels_h: np.ndarray | None = None) -> Metrics:
    """The metrics of SPEC section 4 from edge truck flows x (veh/h) and arrivals y (trucks/h).

    ``latency`` is the problem's :class:`~bimodal.latency.EdgeLatency`: delivering trucks are
    charged its trucks' latency in LR and nominal traffic its cars' latency in LS (SPEC
    section 9); per-edge weights (n_edges, 3) are the paper's single plane for both.

    With several hubs or drone limits (SPEC section 8), ``drone_parcels_h`` gives the parcels
    on every drone edge of ``scenario.ops``: LA and the cost are then summed over the drone
    edges and hubs with their own latencies and prices.
    """
    lat = latency if isinstance(latency, EdgeLatency) else EdgeLatency.of_weights(latency)
    if not scenario.is_paper_case:
        return _operations_metrics(scenario, lat, x, y, gamma, drone_parcels_h)
    net = scenario.network
    m = scenario.parcels_per_truck
    d = scenario.demand_parcels_h
    f0 = net.nominal_flow_veh_h
    dR = m * y
    dA = d - dR
    truck_h, car_h = lat.truck_and_car_h(x, f0)
    LR = m * dot(x, truck_h)
    LA = dot(dA, scenario.drone_latency_h)
    D = float(d.sum())
    L = (LR + LA) / D
    LS = dot(f0, car_h) / scenario.beta_veh_h
    cost = scenario.truck_cost_usd_h * float(y.sum()) + scenario.drone_cost_usd_h * float(dA.sum())
    return Metrics(
        societal_latency_h=LS,
        parcel_latency_h=L,
        truck_latency_total_h=LR,
        drone_latency_total_h=LA,
        operational_cost_usd_h=cost,
        truck_parcels_h=float(dR.sum()),
        drone_parcels_h=float(dA.sum()),
        drone_share=float(dA.sum()) / D,
        objective_h=gamma * L + (1.0 - gamma) * LS,
    )


def _operations_metrics(scenario: Scenario, lat: EdgeLatency, x: np.ndarray, y: np.ndarray, gamma: float,
                        a: np.ndarray | None) -> Metrics:
    net = scenario.network
    ops = scenario.ops
    H, de = ops.hubs, ops.drone_edges
    m = scenario.parcels_per_truck
    d = scenario.demand_parcels_h
    a = np.zeros(de.n_edges) if a is None else np.asarray(a, dtype=float)
    f0 = net.nominal_flow_veh_h
    LR = m * dot(x, lat.truck_h(x, f0))
    LA = dot(a, de.latency_h)
    D = float(d.sum())
    L = (LR + LA) / D
    LS = dot(f0, lat.car_h(x, f0)) / scenario.beta_veh_h
    t = departures_trucks_h(scenario, x)
    cost = float(H.truck_cost_usd_h @ t) + dot(de.cost_usd_parcel, a)
    flown = float(a.sum())
    return Metrics(
        societal_latency_h=LS,
        parcel_latency_h=L,
        truck_latency_total_h=LR,
        drone_latency_total_h=LA,
        operational_cost_usd_h=cost,
        truck_parcels_h=float(m * y.sum()),
        drone_parcels_h=flown,
        drone_share=flown / D,
        objective_h=gamma * L + (1.0 - gamma) * LS,
    )
