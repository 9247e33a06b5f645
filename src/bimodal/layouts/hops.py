"""The path form P_K over the hop-expanded network: exact, without path variables.

The paper's path set P_K is every simple road path from the hub with at most K edges. Its
optimum can be found on a layered copy of the network instead of over |P_K| path flows:
node ``(v, k)`` is "at v after k edges"; edge copy ``(e, k)`` runs from ``(tail_e, k)`` to
``(head_e, k + 1)``; trucks may end (deliver) at any ``(v, k)`` with k >= 1. Its flows are
the flows of hub-rooted *walks* of at most K edges that never re-enter the hub nor leave a
zone node.

Why this is the same optimum. Every simple path of P_K is such a walk, so the layered
optimum is at most the path optimum. Conversely, removing the cycles of a walk gives a
simple path of fewer edges, to the same end node, through a subset of its nodes (so still
zone-free) that is in P_K; it lowers every edge flow and leaves y unchanged. The objective
J(x, y) is non-decreasing in every x_e >= 0 (its Hessian and linear term in x are >= 0,
SPEC section 5), so the shortcut flows are at least as good: both optima are equal, and
the optimal layered flows decompose into simple paths of P_K (cycles, if any, carry zero
cost and are cancelled by the decomposition).

Size: at most K |E| edge copies and K |N| arrival variables, instead of |P_K|, which grows
faster than exponentially in K. Copies that cannot be reached from the hub in k edges, or
from which no destination can be reached within the edges left, are pruned.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from ..decomposition import PathFlows, decompose_flows
from ..network import RoadNetwork
from ..paths import PathSet
from ..scenario import Scenario
from .base import Layout, QPRows, freeze

__all__ = ["HopLayout", "build_hop_layout"]


@dataclass(frozen=True, eq=False)
class HopLayout(Layout):
    """Hop-layered variables: z = [edge copies (e, k); arrivals (v, k)].

    Attributes
    ----------
    max_edges
        K, the number of layers.
    copy_edge, copy_layer
        The road edge e and hop k of each edge copy (edge e taken as the k+1-th edge).
    arrival_node, arrival_layer
        The node v and hop k >= 1 of each arrival variable.
    n_paths_pk
        |P_K|, the size of the path set this QP stands for.
    budget_row
        The budget's row among the layout's inequality rows (None without drones); rows a
        problem adds follow the layout's.
    """

    formulation: ClassVar[str] = "path"
    diagonal_hessian: ClassVar[bool] = False

    max_edges: int
    copy_edge: np.ndarray
    copy_layer: np.ndarray
    arrival_node: np.ndarray
    arrival_layer: np.ndarray
    n_paths_pk: int
    budget_row: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        freeze(self.copy_edge, self.copy_layer, self.arrival_node, self.arrival_layer)

    @property
    def n_paths(self) -> int:
        return self.n_paths_pk

    def path_flows(self, network: RoadNetwork, hub: int, z: np.ndarray, x: np.ndarray,
                   tolerance: float) -> PathFlows:
        return decompose_hop_flows(self, network, hub, z)


def build_hop_layout(
    scenario: Scenario,
    drones: bool,
    reachable: np.ndarray,
    max_edges: int,
    cap: np.ndarray,
    budget_coef: float,
    budget_rhs: float,
    n_paths: int,
) -> tuple[HopLayout, QPRows]:
    """Variables and constraints of the hop-expanded path formulation.

    Parameters
    ----------
    scenario
        The scenario (network, hub, demand).
    drones
        With drones (demand rows are ``<=``) or without (``=``).
    reachable
        Destinations trucks can reach within ``max_edges`` edges.
    max_edges
        K.
    cap
        Trucks/h that deliver each node's whole demand (d / m).
    budget_coef, budget_rhs
        The budget row in y: ``budget_coef * sum(y) <= budget_rhs``.
    n_paths
        |P_K| (recorded in the layout).
    """
    net = scenario.network
    n, m_e, hub, K = net.n_nodes, net.n_edges, scenario.hub, int(max_edges)
    tail, head = net.tail, net.head
    usable = net.truck_usable(hub)
    dest = reachable & (scenario.demand_parcels_h > 0)

    # at[k, v]: some walk of exactly k usable edges ends at v
    at = np.zeros((K + 1, n), dtype=bool)
    at[0, hub] = True
    for k in range(K):  # one vectorised step per layer
        at[k + 1, head[usable & at[k, tail]]] = True
    # ahead[k, v]: from (v, k) a destination can be reached, or v ended at, in the edges left
    ahead = np.zeros((K + 1, n), dtype=bool)
    ahead[K] = dest
    for k in range(K - 1, -1, -1):
        ahead[k, tail[usable & ahead[k + 1, head]]] = True
        if k >= 1:
            ahead[k] |= dest

    xk, xe = np.nonzero(usable[None, :] & at[:-1, tail] & ahead[1:, head])  # edge copy (e, k)
    yk, yv = np.nonzero(at[1:] & dest[None, :])  # arrival (v, k + 1)
    yk = yk + 1
    n_x, n_y = xe.size, yv.size
    n_z = n_x + n_y

    # conservation at every (v, k), k >= 1: inflow - outflow - arrivals = 0 (layer 0 is the hub)
    node_row = np.concatenate([(xk + 1) * n + head[xe], xk * n + tail[xe], yk * n + yv])
    col = np.concatenate([np.arange(n_x), np.arange(n_x), n_x + np.arange(n_y)])
    val = np.concatenate([np.ones(n_x), -np.ones(n_x), -np.ones(n_y)])
    keep = node_row >= n  # outflow of (hub, 0) has no row
    rows, row_idx = np.unique(node_row[keep], return_inverse=True)
    A_cons = sp.csr_matrix((val[keep], (row_idx, col[keep])), shape=(rows.size, n_z))

    x_of_z = sp.csr_matrix((np.ones(n_x), (xe, np.arange(n_x))), shape=(m_e, n_z))
    y_of_z = sp.csr_matrix((np.ones(n_y), (yv, n_x + np.arange(n_y))), shape=(n, n_z))
    dnodes = np.flatnonzero(dest)
    ends = y_of_z[dnodes]
    eq_rows, eq_rhs = [A_cons], [np.zeros(rows.size)]
    ineq_rows, ineq_rhs = [], []
    if drones:
        ineq_rows += [ends, sp.csr_matrix(budget_coef * np.asarray(y_of_z.sum(axis=0)).reshape(1, -1))]
        ineq_rhs += [cap[dnodes], np.array([budget_rhs])]
    else:
        eq_rows.append(ends)
        eq_rhs.append(cap[dnodes])
    A_eq = sp.vstack(eq_rows, format="csr")
    b_eq = np.concatenate(eq_rhs)
    A_ineq = sp.vstack(ineq_rows, format="csr") if ineq_rows else None
    b_ineq = np.concatenate(ineq_rhs) if ineq_rows else None
    lb, ub = np.zeros(n_z), np.full(n_z, np.inf)
    layout = HopLayout(x_of_z=x_of_z, y_of_z=y_of_z, y_offset=None, lb=lb, ub=ub, max_edges=K, copy_edge=xe,
                       copy_layer=xk, arrival_node=yv, arrival_layer=yk, n_paths_pk=int(n_paths),
                       budget_row=A_ineq.shape[0] - 1 if drones else None)
    return layout, QPRows(A_eq=A_eq, b_eq=b_eq, A_ineq=A_ineq, b_ineq=b_ineq)


def decompose_hop_flows(layout: HopLayout, net: RoadNetwork, hub: int, z: np.ndarray, *,
                        tol: float = 1e-9) -> PathFlows:
    """Paths of P_K with flows from a hop-layered solution z.

    The layered flows are decomposed on the layered network itself, so every walk keeps
    its hop count (<= K); each walk's cycles, if any, are then erased (a shorter simple
    path to the same node, still in P_K) and equal paths are merged. Decomposing the
    aggregated edge flows instead could produce paths longer than K.
    """
    n = net.n_nodes
    xe, xk = layout.copy_edge, layout.copy_layer
    yv, yk = layout.arrival_node, layout.arrival_layer
    n_x = xe.size
    zx = np.maximum(z[:n_x], 0.0)
    zy = np.maximum(z[n_x:], 0.0)
    # layered nodes: (v, k) -> k * n + v, compressed to those in use
    ids = np.concatenate([xk * n + net.tail[xe], (xk + 1) * n + net.head[xe], yk * n + yv, [hub]])
    nodes, inv = np.unique(ids, return_inverse=True)
    t, h = inv[:n_x], inv[n_x:2 * n_x]
    yl = np.zeros(nodes.size)
    np.add.at(yl, inv[2 * n_x:2 * n_x + yv.size], zy)
    layered = RoadNetwork(
        name=f"{net.name} (hop-expanded)", node_ids=nodes, tail=t, head=h, length_km=np.ones(n_x),
        edge_class=np.zeros(n_x, dtype=np.int64), class_names=("copy",), nominal_flow_veh_h=np.zeros(n_x),
        through=np.ones(nodes.size, dtype=bool),
    )
    hub_l = int(inv[-1])
    pf = decompose_flows(layered, hub_l, zx, np.where(np.arange(nodes.size) == hub_l, 0.0, yl), tol=tol,
                         conservation_tol=1e-5)
    merged: dict[tuple[int, ...], float] = {}
    erased = 0.0
    for p in range(pf.paths.n_paths):  # one entry per used walk (hundreds), not per edge
        walk = xe[pf.paths.edges_of(p)]
        path = _erase_cycles(net, walk)
        if len(path) < len(walk):
            erased += float(pf.flow_veh_h[p])
        merged[path] = merged.get(path, 0.0) + float(pf.flow_veh_h[p])
    paths = PathSet.from_edge_lists(net, hub, [list(k) for k in merged])
    flows = np.fromiter(merged.values(), dtype=float, count=len(merged))
    x = layout.x_of_z @ z
    resid = float(np.abs(paths.edge_incidence() @ flows - x).max(initial=0.0))
    return PathFlows(paths=paths, flow_veh_h=flows, cycle_flow_cancelled_veh_h=erased + pf.cycle_flow_cancelled_veh_h,
                     residual_max=resid)


def _erase_cycles(net: RoadNetwork, walk: np.ndarray) -> tuple[int, ...]:
    """The walk with its cycles erased: a simple path from its start to its end node."""
    out: list[int] = []
    pos = {int(net.tail[walk[0]]): 0} if walk.size else {}
    for e in walk:
        v = int(net.head[e])
        if v in pos:  # back at v: drop the loop since v was first reached
            del_from = pos[v]
            for dropped in out[del_from:]:
                pos.pop(int(net.head[dropped]), None)
            out = out[:del_from]
        else:
            out.append(int(e))
            pos[v] = len(out)
    return tuple(out)
