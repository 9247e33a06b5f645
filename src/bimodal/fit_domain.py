"""The latency fit's domain on a network (SPEC section 6): per-edge truck bounds, edges outside.

A class's planes were fitted on one road of ``length_km`` where every truck stops once
(the calibration, SPEC section 6), on the runs whose latency stayed below a multiple of
the free-flow latency. The domain records the largest flows of those runs. On a network:

* **truck flow, per km**: a truck stops once per edge (SPEC section 10), so an edge of
  length ``len_e`` carrying ``x_e`` trucks/h has the stop density of the calibration road
  at ``x_e / len_e`` trucks/h per km. The bound is ``x_e <= len_e * max_truck_flow_per_km``
  (the domain's ``max_truck_flow_veh_h_per_km``, SPEC's "per unit length"). Measured in
  SUMO (docs/validation.md "In the fit domain"): a 0.37 km three-lane edge out of Sioux
  Falls' hub took 300 trucks/h, within the road's 350 trucks/h but five times its stop
  density, and queued there.
* **total flow, per edge**: ``x_e + f0_e <= max_total_flow_veh_h``, the lanes' flow, which
  does not grow with the edge's length (a stated deviation from SPEC's "per unit length"
  for the total flow: per km, a 0.1 km city link would be outside at 300 veh/h).

:func:`truck_bounds_veh_h` gives the first as a bound the planner can keep
(:class:`~bimodal.latency.FitDomainUse`); :func:`outside_domain` flags edges outside either.
"""

from __future__ import annotations

import numpy as np

from .latency import LatencyModel
from .network import RoadNetwork

__all__ = ["truck_bounds_veh_h", "total_flow_bounds_veh_h", "outside_domain", "DOMAIN_RTOL"]

#: A flow is outside the domain when it exceeds the bound by more than this share.
DOMAIN_RTOL = 1e-9


def _per_class(network: RoadNetwork, values: list[float | None]) -> np.ndarray:
    """Per edge, its class's value (inf for a class without one)."""
    v = np.array([np.inf if x is None else float(x) for x in values], dtype=float)
    return v[network.edge_class] if network.n_edges else np.zeros(0)


def truck_bounds_veh_h(network: RoadNetwork, model: LatencyModel) -> np.ndarray:
    """Each edge's largest truck flow inside its class's fit domain, veh/h (inf: no domain):
    ``len_e`` times the domain's truck flow per km."""
    per_km = [model.classes[name].max_truck_flow_veh_h_per_km for name in network.class_names]
    return _per_class(network, per_km) * network.length_km


def total_flow_bounds_veh_h(network: RoadNetwork, model: LatencyModel) -> np.ndarray:
    """Each edge's largest total flow (trucks and nominal) inside its class's fit domain, veh/h."""
    doms = [model.classes[name].domain for name in network.class_names]
    return _per_class(network, [None if d is None else d.max_total_flow_veh_h for d in doms])


def outside_domain(network: RoadNetwork, model: LatencyModel, x_veh_h: np.ndarray) -> np.ndarray:
    """Boolean mask of the edges whose flows (trucks ``x_veh_h`` and the nominal flow) leave
    the fit domain, where the plan extrapolates the fit."""
    x = np.asarray(x_veh_h, dtype=float)
    trucks = truck_bounds_veh_h(network, model)
    total = total_flow_bounds_veh_h(network, model)
    return (x > trucks * (1.0 + DOMAIN_RTOL)) | (x + network.nominal_flow_veh_h > total * (1.0 + DOMAIN_RTOL))
