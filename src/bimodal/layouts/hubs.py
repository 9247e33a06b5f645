"""The link form with several hubs, drone edges, fleets and payload shares (SPEC section 8).

``z = [x_E / unit; t_H; y_V; a_D / m]``: truck flows on the edges some truck can use, trucks
leaving each hub (t_h), trucks ending at each destination trucks reach (y_v), and drone
parcels on each drone edge (h, v) in truck-loads (a / m, so that the demand rows read
``y_v + sum_h a_hv / m = d_v / m`` like the conservation rows). It is a single-commodity flow
from a super-source feeding the hubs, so the problem stays one convex QP.

Rows: conservation (at a hub ``out - in - t_h = 0``, trucks may pass through another hub; at
any other touched node ``in - out - y_v = 0``), demand (equalities, with drones), payload
(``sum_h a_hv <= pi_v d_v`` where pi_v < 1), drone fleets (``sum_v a_hv <= A_h``), the budget
(``sum_h c^T_h t_h + sum c^D_h a_hv <= C0``). Truck fleets are bounds on t_h. Without drones
there are no a variables and y = d / m is fixed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from .._arrays import unique
from .._sparse import csr_from_entries
from ..decomposition import PathFlows, _edge_flow, decompose_flows
from ..errors import InfeasibleError, InputError
from ..network import RoadNetwork
from ..operations import Operations
from ..paths import PathSet
from ..scenario import Scenario
from .base import Layout, QPRows, freeze

__all__ = ["OperationsLayout", "HubLinkLayout", "build_hub_link_layout", "hub_truck_edges", "HubRows",
           "check_served", "check_drone_fleets", "drone_rows"]


def _reach(n: int, tail: np.ndarray, head: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Nodes reachable from ``sources`` along the edges (tail -> head): one BFS from a virtual node."""
    t = np.concatenate([tail, np.full(sources.size, n)])
    h = np.concatenate([head, sources])
    G = sp.csr_matrix((np.ones(t.size), (t, h)), shape=(n + 1, n + 1))
    order = csgraph.breadth_first_order(G, n, directed=True, return_predecessors=False)
    mask = np.zeros(n + 1, dtype=bool)
    mask[order] = True
    return mask[:n]


def hub_truck_edges(network: RoadNetwork, hubs: np.ndarray, destinations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edges some truck can use, and the nodes trucks reach, with several hubs.

    An edge is usable unless it leaves a zone (non-through node) that is not a hub; it is
    kept if its tail is reachable from a hub and its head leads to a destination.
    """
    net = network
    is_hub = np.zeros(net.n_nodes, dtype=bool)
    is_hub[hubs] = True
    usable = net.through[net.tail] | is_hub[net.tail]
    fwd = _reach(net.n_nodes, net.tail[usable], net.head[usable], hubs)
    bwd = _reach(net.n_nodes, net.head[usable], net.tail[usable], destinations[fwd[destinations]])
    keep = usable & fwd[net.tail] & bwd[net.head]
    reached = fwd & ~is_hub
    return keep, reached


@dataclass(frozen=True, eq=False)
class HubRows:
    """Where each limit's row is, for reading its dual: indices into ``A_ineq`` (or z for bounds)."""

    budget: int | None            # row of the budget
    drone_fleet: np.ndarray       # rows, one per hub with a finite drone fleet
    drone_fleet_hub: np.ndarray   # their hub indices
    payload: np.ndarray           # rows, one per destination with pi_v < 1 and drone edges
    payload_node: np.ndarray      # their nodes
    truck_fleet_var: np.ndarray   # z indices of t_h with a finite truck fleet (a bound), or empty
    truck_fleet_hub: np.ndarray   # their hub indices
    truck_fleet_row: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # or A_ineq rows


@dataclass(frozen=True, eq=False)
class OperationsLayout(Layout):
    """What the several-hub layouts share: drone-edge variables (a / m) and the limit rows.

    Attributes
    ----------
    parcels_per_truck
        m (a = m z on the drone columns).
    hub_nodes
        The hubs' nodes.
    drone_edge_ids, a_cols
        The drone edges (indices into ``operations.drone_edges``) with a variable, and
        their columns.
    n_drone_edges
        Number of drone edges of the operations.
    q_a_per_gamma
        Objective coefficient of each a column divided by gamma (hours per column unit).
    rows
        :class:`HubRows`.
    """

    parcels_per_truck: float
    hub_nodes: np.ndarray
    drone_edge_ids: np.ndarray
    a_cols: np.ndarray
    n_drone_edges: int
    q_a_per_gamma: np.ndarray
    rows: HubRows

    def __post_init__(self) -> None:
        super().__post_init__()
        freeze(self.hub_nodes, self.drone_edge_ids, self.a_cols, self.q_a_per_gamma)

    def drone_flows(self, z: np.ndarray) -> np.ndarray:
        """Parcels/h on every drone edge of the operations (0 where it has no variable)."""
        out = np.zeros(self.n_drone_edges)
        out[self.drone_edge_ids] = self.parcels_per_truck * z[self.a_cols]
        return out

    def departures(self, z: np.ndarray, n_hubs: int) -> np.ndarray:  # pragma: no cover - abstract
        """Trucks/h leaving each hub."""
        raise NotImplementedError

    def linear_and_constant(self, T, scale: float) -> tuple[np.ndarray, float]:
        # no q_y: drone parcels are variables of their own, their latency is on a
        q = np.asarray(self.x_of_z.T @ (T.q_x * scale), dtype=float)
        q[self.a_cols] += T.gamma * self.q_a_per_gamma * scale
        return q, (1.0 - T.gamma) * T.ls_const * scale


@dataclass(frozen=True, eq=False)
class HubLinkLayout(OperationsLayout):
    """Variables of the several-hub link form.

    Attributes
    ----------
    edges
        Edges with a flow variable (z order).
    hubs_with_t
        Hub indices (into ``operations.hubs``) with a departure variable t_h (those with a
        usable outgoing edge), and ``t_cols`` their columns.
    destinations, y_cols
        Nodes with a truck-arrival variable and their columns.
    drone_edge_ids, a_cols
        The drone edges (indices into ``operations.drone_edges``) with a variable, and
        their columns; a = m * z there.
    q_a_per_gamma
        Objective coefficient of each a column divided by gamma (hours per column unit).
    rows
        :class:`HubRows`.
    """

    formulation: ClassVar[str] = "link"
    diagonal_hessian: ClassVar[bool] = True

    edges: np.ndarray = None
    x_unit_veh_h: float = 1.0
    hubs_with_t: np.ndarray = None
    t_cols: np.ndarray = None
    destinations: np.ndarray = None
    y_cols: np.ndarray = None

    def __post_init__(self) -> None:
        super().__post_init__()
        freeze(self.edges, self.hubs_with_t, self.t_cols, self.destinations, self.y_cols)

    def departures(self, z: np.ndarray, n_hubs: int) -> np.ndarray:
        """Trucks/h leaving each hub (t_h)."""
        out = np.zeros(n_hubs)
        out[self.hubs_with_t] = z[self.t_cols]
        return out

    def path_flows(self, network: RoadNetwork, hub: int, z: np.ndarray, x: np.ndarray,
                   tolerance: float) -> PathFlows:
        return decompose_from_hubs(network, self.hub_nodes, x, tolerance)


def decompose_from_hubs(network: RoadNetwork, hub_nodes: np.ndarray, x: np.ndarray,
                        tolerance: float = 0.0) -> PathFlows:
    """Paths from the hubs carrying x: decomposed from a super-source joined to every hub.

    The super-source's edge to hub h carries h's net departures; each path's first edge
    (super-source -> h) is then dropped, so paths start at their hub.

    Parameters
    ----------
    network
        The road network.
    hub_nodes
        Node index of every hub; the path set's ``hub`` is the first.
    x
        Truck flow per edge, shape (n_edges,).
    tolerance
        Round-off accepted in trucks/h (the plan's verification tolerance) where it is more
        than :func:`~bimodal.decomposition.decompose_flows`'s relative one.

    Returns
    -------
    PathFlows
        The paths over ``network``'s edges, their flows, the cycle flow cancelled, and
        ``residual_max = max |A f - x|``.
    """
    net = network
    n = net.n_nodes
    net_out = -(net.incidence @ x)  # outflow - inflow
    t = np.maximum(net_out[hub_nodes], 0.0)
    s = n  # super-source
    tail = np.concatenate([net.tail, np.full(hub_nodes.size, s)])
    head = np.concatenate([net.head, hub_nodes])
    through = np.concatenate([np.ones(n, dtype=bool), [True]])
    big = RoadNetwork(name=f"{net.name} (+ super-source)", node_ids=np.arange(n + 1), tail=tail, head=head,
                      length_km=np.ones(tail.size), edge_class=np.zeros(tail.size, dtype=np.int64),
                      class_names=("road",), nominal_flow_veh_h=np.zeros(tail.size), through=through)
    xa = np.concatenate([x, t])
    y = np.maximum(big.incidence @ xa, 0.0)
    y[s] = 0.0
    pf = decompose_flows(big, s, xa, y, conservation_tol=1e-5, conservation_atol=tolerance)
    # Each path's first edge is super-source -> its hub (ids >= n_edges, only ever first):
    # drop it by slicing the CSR arrays, path p losing one entry, so indptr[p] shifts by p.
    ip, ed = pf.paths.indptr, pf.paths.edges
    keep = np.ones(ed.size, dtype=bool)
    keep[ip[:-1]] = False
    edges = ed[keep]  # a fresh int64 array this function owns
    indptr = ip - np.arange(ip.size, dtype=np.int64)
    if np.any(np.diff(indptr) < 1):  # a path of the hub edge alone; the checking constructor's refusal
        p = int(np.flatnonzero(np.diff(indptr) < 1)[0])
        raise InputError(f"PathSet: path {p} has no edges; every path needs at least one")
    paths = PathSet._owned(int(hub_nodes[0]), n, net.n_edges, indptr, edges, net.head[edges[indptr[1:] - 1]])
    # A f summed path by path, as paths.edge_incidence() @ f does: the same residual to the bit
    resid = float(np.abs(_edge_flow(paths, pf.flow_veh_h) - x).max(initial=0.0))
    return PathFlows._owned(paths, pf.flow_veh_h, pf.cycle_flow_cancelled_veh_h, resid, None)


def build_hub_link_layout(scenario: Scenario, operations: Operations, drones: bool, x_unit: float | None = None,
                          ) -> tuple[HubLinkLayout, QPRows]:
    """The several-hub link form's layout and rows (see the module docstring).

    Raises
    ------
    InfeasibleError
        A destination that no truck reaches and no drone may serve, with the reason.
    """
    net = scenario.network
    n, m_e = net.n_nodes, net.n_edges
    ops = operations
    H = ops.hubs
    nh = H.n_hubs
    m = scenario.parcels_per_truck
    d = scenario.demand_parcels_h
    cap = d / m
    dests = np.flatnonzero(d > 0)
    keep, reached = hub_truck_edges(net, H.node, dests)
    edges = np.flatnonzero(keep)
    ne = edges.size
    unit = max(1.0, float(cap.sum())) if x_unit is None else float(x_unit)
    is_hub = np.zeros(n, dtype=bool)
    is_hub[H.node] = True
    # drone edges with a variable: drones on, a destination with demand, payload share > 0
    de = ops.drone_edges
    if drones:
        a_ids = np.flatnonzero((d[de.node] > 0) & (ops.payload_share[de.node] > 0))
    else:
        a_ids = np.zeros(0, dtype=np.int64)
    check_served(scenario, ops, dests, reached, a_ids, drones)
    if drones:
        check_drone_fleets(scenario, ops, dests[~reached[dests]], a_ids)
    # hubs with a departure variable: those with a kept outgoing edge
    has_out = np.zeros(n, dtype=bool)
    has_out[net.tail[edges]] = True
    hubs_t = np.flatnonzero(has_out[H.node])
    y_nodes = dests[reached[dests]] if drones else np.zeros(0, dtype=np.int64)
    nt, ny, na = hubs_t.size, y_nodes.size, a_ids.size
    t0, y0, a0 = ne, ne + nt, ne + nt + ny
    nz = a0 + na
    t_cols, y_cols, a_cols = t0 + np.arange(nt), y0 + np.arange(ny), a0 + np.arange(na)
    # conservation rows at every node a kept edge touches
    touched = np.zeros(n, dtype=bool)
    touched[net.tail[edges]] = True
    touched[net.head[edges]] = True
    rows_n = np.flatnonzero(touched)
    row_of = np.full(n, -1, dtype=np.int64)
    row_of[rows_n] = np.arange(rows_n.size)
    sign = np.where(is_hub, -1.0, 1.0)  # hub rows: out - in = t; others: in - out = y
    cols = np.arange(ne)
    r = [row_of[net.head[edges]], row_of[net.tail[edges]], row_of[H.node[hubs_t]], row_of[y_nodes]]
    c = [cols, cols, t_cols, y_cols]
    v = [unit * sign[net.head[edges]], -unit * sign[net.tail[edges]], -np.ones(nt), -np.ones(ny)]
    b_cons = np.zeros(rows_n.size)
    y_offset = None
    if not drones:
        y_offset = np.zeros(n)
        y_offset[dests] = cap[dests]
        b_cons = np.where(is_hub[rows_n], 0.0, y_offset[rows_n])
    A_cons = csr_from_entries(np.concatenate(r), np.concatenate(c), np.concatenate(v), (rows_n.size, nz))
    eq_blocks, eq_rhs = [A_cons], [b_cons]
    if drones:
        # demand: y_v + sum_h a_hv / m = d_v / m at every destination
        dest_row = np.full(n, -1, dtype=np.int64)
        dest_row[dests] = np.arange(dests.size)
        A_dem = csr_from_entries(np.concatenate([dest_row[y_nodes], dest_row[de.node[a_ids]]]),
                                 np.concatenate([y_cols, a_cols]), np.ones(ny + na), (dests.size, nz))
        eq_blocks.append(A_dem)
        eq_rhs.append(cap[dests])
    # inequalities: payload, drone fleets, budget
    T_sel = csr_from_entries(hubs_t, t_cols, np.ones(nt), (nh, nz))
    blocks, rhs, pay_nodes, fleet_hubs, budget_row = drone_rows(
        scenario, ops, a_ids, a_cols, nz, 0, departures=T_sel, truck_cost=H.truck_cost_usd_h)
    A_ineq = sp.vstack(blocks, format="csr") if blocks else None
    b_ineq = np.concatenate(rhs) if rhs else None
    lb = np.zeros(nz)
    ub = np.full(nz, np.inf)
    ub[t_cols] = H.truck_fleet_trucks_h[hubs_t]
    ub[y_cols] = cap[y_nodes]
    ub[a_cols] = cap[de.node[a_ids]]  # (the payload share is a row, whose dual is reported)
    tf = np.flatnonzero(np.isfinite(H.truck_fleet_trucks_h[hubs_t]))
    x_of_z = sp.csr_matrix((np.full(ne, unit), (edges, cols)), shape=(m_e, nz))
    y_of_z = sp.csr_matrix((np.ones(ny), (y_nodes, y_cols)), shape=(n, nz))
    D = float(d.sum())
    rows = HubRows(budget=budget_row, drone_fleet=np.arange(fleet_hubs.size) + pay_nodes.size,
                   drone_fleet_hub=fleet_hubs, payload=np.arange(pay_nodes.size), payload_node=pay_nodes,
                   truck_fleet_var=t_cols[tf], truck_fleet_hub=hubs_t[tf])
    layout = HubLinkLayout(
        x_of_z=x_of_z, y_of_z=y_of_z, y_offset=y_offset, lb=lb, ub=ub, parcels_per_truck=m, hub_nodes=H.node,
        drone_edge_ids=a_ids, a_cols=a_cols, n_drone_edges=de.n_edges, q_a_per_gamma=m * de.latency_h[a_ids] / D,
        rows=rows, edges=edges, x_unit_veh_h=unit, hubs_with_t=hubs_t, t_cols=t_cols, destinations=y_nodes,
        y_cols=y_cols,
    )
    qp_rows = QPRows(A_eq=sp.vstack(eq_blocks, format="csr"), b_eq=np.concatenate(eq_rhs), A_ineq=A_ineq,
                     b_ineq=b_ineq)
    return layout, qp_rows


def drone_rows(scenario: Scenario, ops: Operations, a_ids: np.ndarray, a_cols: np.ndarray, nz: int, r0: int, *,
               departures: sp.csr_matrix, truck_cost: np.ndarray):
    """Payload, drone-fleet and budget rows over z (numbered from ``r0``, in that order).

    ``departures`` (n_hubs x nz) gives each hub's trucks/h from z. Returns
    ``(blocks, rhs, payload_nodes, fleet_hubs, budget_row)``.
    """
    H, de = ops.hubs, ops.drone_edges
    m = scenario.parcels_per_truck
    cap = scenario.demand_parcels_h / m
    n, nh, na = scenario.network.n_nodes, H.n_hubs, a_ids.size
    blocks, rhs = [], []
    pay_nodes = fleet_hubs = np.zeros(0, dtype=np.int64)
    if na:
        an, ah = de.node[a_ids], de.hub[a_ids]
        pay_nodes = unique(an[ops.payload_share[an] < 1.0])
        if pay_nodes.size:
            prow = np.full(n, -1, dtype=np.int64)
            prow[pay_nodes] = np.arange(pay_nodes.size)
            sel = prow[an] >= 0
            blocks.append(csr_from_entries(prow[an[sel]], a_cols[sel], np.ones(int(sel.sum())), (pay_nodes.size, nz)))
            rhs.append(ops.payload_share[pay_nodes] * cap[pay_nodes])
        fleet_hubs = unique(ah[np.isfinite(H.drone_fleet_parcels_h[ah])])
        if fleet_hubs.size:
            frow = np.full(nh, -1, dtype=np.int64)
            frow[fleet_hubs] = np.arange(fleet_hubs.size)
            sel = frow[ah] >= 0
            blocks.append(csr_from_entries(frow[ah[sel]], a_cols[sel], np.ones(int(sel.sum())), (fleet_hubs.size, nz)))
            rhs.append(H.drone_fleet_parcels_h[fleet_hubs] / m)
    budget = (sp.csr_matrix(np.asarray(truck_cost, dtype=float)[None, :]) @ departures).tocsr()
    budget = budget + csr_from_entries(np.zeros(na, dtype=np.int64), a_cols, m * de.cost_usd_parcel[a_ids], (1, nz))
    budget_row = None
    if budget.nnz:
        budget_row = r0 + pay_nodes.size + fleet_hubs.size
        blocks.append(budget.tocsr())
        rhs.append(np.array([scenario.budget_usd_h]))
    return blocks, rhs, pay_nodes, fleet_hubs, budget_row


def check_drone_fleets(scenario: Scenario, ops: Operations, drone_only: np.ndarray, a_ids: np.ndarray) -> None:
    """Refuse drone fleets too small for the destinations only drones can serve, with the shortfall."""
    if not drone_only.size:
        return
    H, de = ops.hubs, ops.drone_edges
    d = scenario.demand_parcels_h
    need = float(d[drone_only].sum())
    flies = np.zeros(scenario.network.n_nodes, dtype=bool)
    flies[drone_only] = True
    serving = unique(de.hub[a_ids][flies[de.node[a_ids]]])
    cap = float(H.drone_fleet_parcels_h[serving].sum())
    if need > cap * (1 + 1e-9):
        ids = scenario.network.node_ids
        shown = ", ".join(str(int(ids[v])) for v in drone_only[:10]) + (" ..." if drone_only.size > 10 else "")
        hubs = ", ".join(str(int(ids[H.node[h]])) for h in serving)
        raise InfeasibleError(
            f"infeasible: destinations {shown} have no truck route and need {need:,.0f} parcels/h by drone, but the "
            f"drone fleets of the hubs that reach them ({hubs}) fly at most {cap:,.0f}: short by {need - cap:,.0f} "
            "parcels/h", parameter="drone_fleet_parcels_h", needed_parcels_h=need, capacity_parcels_h=cap)


def check_served(scenario: Scenario, ops: Operations, dests: np.ndarray, reached: np.ndarray,
                 a_ids: np.ndarray, drones: bool, how: str = "from any hub") -> None:
    """Name every destination that no truck reaches and no drone may serve, with the reason."""
    ids = scenario.network.node_ids
    flown = np.zeros(scenario.network.n_nodes, dtype=bool)
    flown[ops.drone_edges.node[a_ids]] = True
    bad = dests[~reached[dests] & (~flown[dests] | (ops.payload_share[dests] < 1.0) | (not drones))]
    if not bad.size:
        return
    why = []
    for v in bad[:10]:
        if not drones:
            why.append(f"{int(ids[v])} (no truck route {how}; drones are off)")
        elif ops.out_of_range[v]:
            why.append(f"{int(ids[v])} (no truck route; out of every hub's drone range)")
        elif ops.behind_zone[v]:
            why.append(f"{int(ids[v])} (no truck route; every flight to it crosses a no-fly zone)")
        elif ops.payload_share[v] < 1.0:
            why.append(f"{int(ids[v])} (no truck route; payload share {ops.payload_share[v]:g} < 1 leaves "
                       f"{(1 - ops.payload_share[v]) * scenario.demand_parcels_h[v]:,.0f} parcels/h for trucks)")
        else:
            why.append(f"{int(ids[v])} (no truck route; no drone edge)")
    more = f" and {bad.size - 10} more" if bad.size > 10 else ""
    raise InfeasibleError(f"infeasible: {bad.size} destination(s) cannot be served: {'; '.join(why)}{more}",
                          parameter="hubs", nodes=[int(ids[v]) for v in bad])
