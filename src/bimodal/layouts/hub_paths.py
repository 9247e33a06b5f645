"""The path form with several hubs, drone edges, fleets and payload shares (SPEC section 8).

``z = [f (paths from every hub); x = A f; a / m (drone edges)]``: the paths of every hub in
one set (each path starts at its hub, :meth:`~bimodal.paths.PathSet.start_node`), the lifted
edge flows (a diagonal Hessian, as :class:`~bimodal.layouts.paths.LiftedPathLayout`) and the
drone parcels in truck-loads. Rows: ``x = A f``; demand ``B f + sum_h a_hv / m = d_v / m``
(``B f = d / m`` without drones); payload, drone fleet and budget as in the link form
(:mod:`.hubs`); a truck fleet is the row ``S f <= T_h`` (S: paths by their hub).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .._sparse import csr_from_entries
from ..decomposition import PathFlows
from ..network import RoadNetwork
from ..operations import Operations
from ..paths import PathSet
from ..scenario import Scenario
from .base import QPRows, freeze
from .hubs import HubRows, OperationsLayout, check_drone_fleets, check_served, drone_rows
from .paths import used_path_flows

__all__ = ["HubPathLayout", "build_hub_path_layout", "concat_path_sets"]


def concat_path_sets(network: RoadNetwork, sets: list[PathSet]) -> PathSet:
    """One path set holding the paths of several hubs, in order (its ``hub`` is the first's)."""
    lens = np.concatenate([s.lengths() for s in sets]) if sets else np.zeros(0, np.int64)
    indptr = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
    edges = np.concatenate([s.edges for s in sets]) if sets else np.zeros(0, np.int64)
    end = np.concatenate([s.end_node for s in sets]) if sets else np.zeros(0, np.int64)
    return PathSet(int(sets[0].hub) if sets else 0, network.n_nodes, network.n_edges, indptr, edges, end)


@dataclass(frozen=True, eq=False)
class HubPathLayout(OperationsLayout):
    """Path flows from every hub, lifted edge flows, drone-edge parcels.

    Attributes
    ----------
    paths
        Every hub's paths; ``path_hub`` the hub index (into the operations' hubs) of each.
    f_of_z
        Path flows (trucks/h) from z.
    """

    formulation = "path"
    diagonal_hessian = True
    decomposes = False

    paths: PathSet
    path_hub: np.ndarray
    f_of_z: sp.csr_matrix

    def __post_init__(self) -> None:
        super().__post_init__()
        freeze(self.path_hub, self.f_of_z)

    @property
    def n_paths(self) -> int:
        return self.paths.n_paths

    def departures(self, z: np.ndarray, n_hubs: int) -> np.ndarray:
        return np.bincount(self.path_hub, weights=self.f_of_z @ z, minlength=n_hubs)

    def path_flows(self, network: RoadNetwork, hub: int, z: np.ndarray, x: np.ndarray,
                   tolerance: float) -> PathFlows:
        return used_path_flows(self.paths, self.f_of_z @ z, x, tolerance)


def build_hub_path_layout(scenario: Scenario, operations: Operations, drones: bool, paths: PathSet,
                          path_hub: np.ndarray) -> tuple[HubPathLayout, QPRows]:
    """The several-hub path form's layout and rows over ``paths`` (hub of each in ``path_hub``)."""
    net = scenario.network
    n, m_e = net.n_nodes, net.n_edges
    ops = operations
    H = ops.hubs
    m = scenario.parcels_per_truck
    d = scenario.demand_parcels_h
    cap = d / m
    dests = np.flatnonzero(d > 0)
    reached = np.zeros(n, dtype=bool)
    reached[paths.end_node] = True
    de = ops.drone_edges
    a_ids = (np.flatnonzero((d[de.node] > 0) & (ops.payload_share[de.node] > 0)) if drones
             else np.zeros(0, dtype=np.int64))
    check_served(scenario, ops, dests, reached, a_ids, drones, how="by the paths of any hub")
    if drones:
        check_drone_fleets(scenario, ops, dests[~reached[dests]], a_ids)
    n_p, na = paths.n_paths, a_ids.size
    x0, a0 = n_p, n_p + m_e  # z = [f (0..n_p); x; a]
    nz = a0 + na
    a_cols = a0 + np.arange(na)
    A = paths.edge_incidence().tocsr()
    B = paths.end_incidence().tocsr()
    f_of_z = sp.eye(n_p, nz, format="csr")
    x_of_z = sp.eye(m_e, nz, k=x0, format="csr")
    y_of_z = sp.hstack([B, sp.csr_matrix((n, nz - n_p))], format="csr")
    link = sp.hstack([A, -sp.eye(m_e, format="csr"), sp.csr_matrix((m_e, na))], format="csr")
    S = csr_from_entries(np.asarray(path_hub, dtype=np.int64), np.arange(n_p), np.ones(n_p), (H.n_hubs, nz))
    eq_blocks, eq_rhs = [link], [np.zeros(m_e)]
    y_offset = None
    if drones:
        dest_row = np.full(n, -1, dtype=np.int64)
        dest_row[dests] = np.arange(dests.size)
        A_a = csr_from_entries(dest_row[de.node[a_ids]], a_cols, np.ones(na), (dests.size, nz))
        eq_blocks.append((y_of_z[dests] + A_a).tocsr())
        eq_rhs.append(cap[dests])
    else:
        eq_blocks.append(y_of_z[dests])
        eq_rhs.append(cap[dests])
    # truck fleets: rows S f <= T_h, before the drone rows
    tf = np.flatnonzero(np.isfinite(H.truck_fleet_trucks_h))
    ineq_blocks, ineq_rhs = [], []
    if tf.size:
        ineq_blocks.append(S[tf])
        ineq_rhs.append(H.truck_fleet_trucks_h[tf])
    r0 = int(tf.size)
    blocks, rhs, payload_nodes, fleet_hubs, budget_row = drone_rows(
        scenario, ops, a_ids, a_cols, nz, r0, departures=S, truck_cost=H.truck_cost_usd_h)
    ineq_blocks += blocks
    ineq_rhs += rhs
    A_ineq = sp.vstack(ineq_blocks, format="csr") if ineq_blocks else None
    b_ineq = np.concatenate(ineq_rhs) if ineq_rhs else None
    lb = np.zeros(nz)
    ub = np.full(nz, np.inf)
    ub[a_cols] = cap[de.node[a_ids]]
    rows = HubRows(budget=budget_row, drone_fleet=r0 + payload_nodes.size + np.arange(fleet_hubs.size),
                   drone_fleet_hub=fleet_hubs, payload=r0 + np.arange(payload_nodes.size), payload_node=payload_nodes,
                   truck_fleet_var=np.zeros(0, dtype=np.int64), truck_fleet_hub=tf,
                   truck_fleet_row=np.arange(tf.size))
    D = float(d.sum())
    layout = HubPathLayout(
        x_of_z=x_of_z, y_of_z=y_of_z, y_offset=y_offset, lb=lb, ub=ub, parcels_per_truck=m, hub_nodes=H.node,
        drone_edge_ids=a_ids, a_cols=a_cols, n_drone_edges=de.n_edges, q_a_per_gamma=m * de.latency_h[a_ids] / D,
        rows=rows, paths=paths, path_hub=np.asarray(path_hub, dtype=np.int64), f_of_z=f_of_z,
    )
    return layout, QPRows(A_eq=sp.vstack(eq_blocks, format="csr"), b_eq=np.concatenate(eq_rhs), A_ineq=A_ineq,
                          b_ineq=b_ineq)
