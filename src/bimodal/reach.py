"""Where delivering trucks can go: the edges they may use and the nodes they reach.

Both depend on the network, the hub and the demand only (not on weights, prices or
gamma), and every layout, the exact gamma = 0 solve and the warm-started edge subsets use
the same answer.
"""

from __future__ import annotations

import numpy as np

from .scenario import Scenario

__all__ = ["reachable_nodes", "truck_edges", "truck_capacity_trucks_h"]


def reachable_nodes(scenario: Scenario) -> np.ndarray:
    """Boolean mask of nodes trucks can reach from the hub without passing through a zone."""
    # edges usable by trucks: not into the hub, not out of a non-through node other than the hub
    mask = scenario.network.truck_reach(scenario.hub)
    mask[scenario.hub] = False
    return mask


def truck_edges(scenario: Scenario) -> np.ndarray:
    """Boolean mask of the edges some delivering truck can use (the link form's variables).

    An edge is kept iff trucks may drive it (it does not enter the hub and does not leave
    a zone other than the hub), its tail is reachable from the hub along such edges, and
    its head leads, along such edges, to a destination with demand. Every other edge has
    x_e = 0 in every feasible cycle-free flow, so dropping it keeps the problem exact.
    """
    net = scenario.network
    hub = scenario.hub
    usable = net.truck_usable(hub)
    fwd = net.truck_reach(hub)
    kept = usable & fwd[net.tail]  # (then the head is reached too, and it is not the hub)
    has_demand = scenario.demand_parcels_h > 0
    if np.all(has_demand[net.head[kept]]):  # every such head is a destination itself (no search)
        return kept
    bwd = net.truck_reach(hub, np.flatnonzero(has_demand & fwd), reverse=True)
    return kept & bwd[net.head]


def truck_capacity_trucks_h(scenario: Scenario) -> np.ndarray:
    """Trucks/h that deliver each node's whole demand by road: d_v / m."""
    return scenario.demand_parcels_h / scenario.parcels_per_truck
