"""The link form's variables (SPEC section 3), reduced to the free ones.

``z = [x_E' / unit; y_V']`` where E' are the :func:`~bimodal.reach.truck_edges` and V' the
destinations trucks reach (with drones; without drones y = d / m is fixed and not a
variable). Fixed variables are eliminated rather than handed to the solver as equality
rows: x_e = 0 on every other edge, y_v = 0 at nodes without demand or out of reach.
Conservation rows exist only for the nodes the kept edges touch, and the budget row only
if it can bind.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from .._arrays import dot
from .._sparse import csr_from_entries, selection_csr
from ..decomposition import PathFlows, decompose_flows
from ..network import RoadNetwork
from ..reach import truck_edges
from ..scenario import Scenario
from .base import Layout, QPRows, freeze

__all__ = ["BudgetRow", "LinkLayout", "build_link_layout"]


class BudgetRow(enum.Enum):
    """What the budget row says about the total truck rate sum(y) in the link form."""

    NONE = "none"              # it cannot bind (or there are no drones)
    MIN_TRUCKS = "min-trucks"  # trucks are the cheaper mode: sum(y) >= bound
    MAX_TRUCKS = "max-trucks"  # drones are cheaper: sum(y) <= bound


@dataclass(frozen=True, eq=False)
class LinkLayout(Layout):
    """Link-form variables.

    Attributes
    ----------
    edges
        The edges with a flow variable, in z order.
    destinations
        The nodes with an arrival variable, in z order (empty without drones).
    row_nodes
        The node of each conservation row.
    x_unit_veh_h
        The unit of the edge-flow variables (z_e = x_e / unit).
    budget
        Which budget row the QP has; ``budget_trucks_h`` is its bound on sum(y).
    """

    formulation: ClassVar[str] = "link"
    diagonal_hessian: ClassVar[bool] = True

    edges: np.ndarray
    destinations: np.ndarray
    row_nodes: np.ndarray
    x_unit_veh_h: float
    budget: BudgetRow
    budget_trucks_h: float | None

    def __post_init__(self) -> None:
        super().__post_init__()
        freeze(self.edges, self.destinations, self.row_nodes)

    @property
    def n_edge_variables(self) -> int:
        return int(self.edges.size)

    def z_of(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The z of edge flows x and arrivals y (the inverse of :meth:`split`)."""
        ne = self.edges.size
        z = np.empty(ne + self.destinations.size)
        z[:ne] = x[self.edges] / self.x_unit_veh_h
        z[ne:] = y[self.destinations]
        return z

    def edge_columns(self, edge_mask: np.ndarray) -> np.ndarray:
        """Boolean mask over z: the flow variables of the edges in ``edge_mask``."""
        out = np.zeros(self.n_z, dtype=bool)
        out[: self.edges.size] = edge_mask[self.edges]
        return out

    def arrival_columns(self, node_mask: np.ndarray | None = None) -> np.ndarray:
        """Boolean mask over z: the arrival variables (of the nodes in ``node_mask``)."""
        out = np.zeros(self.n_z, dtype=bool)
        out[self.edges.size:] = True if node_mask is None else node_mask[self.destinations]
        return out

    # The maps are selections (z_e = x_e / unit, then the arrivals): X z, Y z, X' v and Y' v
    # by index, each entry 0.0 plus its one term as scipy's products and transpose_times sum
    # them (a -0.0 becomes 0.0), so the same to the bit without their per-call overhead

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = np.asarray(z)
        if z.shape != (self.n_z,):
            return super().split(z)  # (scipy's products say what is wrong)
        ne, ny = self.edges.size, self.destinations.size
        x = np.zeros(self.x_of_z.shape[0])
        x[self.edges] = self.x_unit_veh_h * z[:ne] + 0.0
        y = np.zeros(self.y_of_z.shape[0])
        y[self.destinations] = z[ne:ne + ny] + 0.0
        return x, y if self.y_offset is None else y + self.y_offset

    def hessian_diagonal(self, p_x: np.ndarray) -> np.ndarray:
        unit, ne = self.x_unit_veh_h, self.edges.size
        d = np.zeros(self.n_z)
        d[:ne] = (unit * unit) * p_x[self.edges] + 0.0
        return d

    def linear_and_constant(self, T, scale: float) -> tuple[np.ndarray, float]:
        ne, ny = self.edges.size, self.destinations.size
        q = np.zeros(self.n_z)
        q[:ne] = self.x_unit_veh_h * (T.q_x * scale)[self.edges] + 0.0
        q[ne:ne + ny] = (T.q_y * scale)[self.destinations] + 0.0
        constant = T.constant * scale
        if self.y_offset is not None:
            constant += dot(T.q_y, self.y_offset) * scale  # fixed arrivals: their term is a constant
        return q, constant

    def path_flows(self, network: RoadNetwork, hub: int, z: np.ndarray, x: np.ndarray,
                   tolerance: float) -> PathFlows:
        # decompose the arrivals implied by x itself, so that solver round-off in y cannot
        # break conservation
        y_x = np.maximum(network.incidence @ x, 0.0)
        y_x[hub] = 0.0
        # (round-off the verification accepted is round-off here too)
        return decompose_flows(network, hub, x, y_x, conservation_atol=tolerance)


def build_link_layout(scenario: Scenario, drones: bool, reachable: np.ndarray, cap: np.ndarray,
                      budget_coef: float, budget_rhs: float,
                      x_unit: float | None = None) -> tuple[LinkLayout, QPRows]:
    """The link form's layout and rows.

    Parameters
    ----------
    reachable
        Destinations trucks reach (the hub excluded).
    cap
        Trucks/h that deliver each node's whole demand (d / m).
    budget_coef, budget_rhs
        The budget in y: ``budget_coef * sum(y) <= budget_rhs``.
    x_unit
        The unit of the edge-flow variables; default the total truck rate D/m (at least 1).
    """
    net = scenario.network
    n, m_e, hub = net.n_nodes, net.n_edges, scenario.hub
    edges = np.flatnonzero(truck_edges(scenario))
    ne = edges.size
    dest = np.flatnonzero(reachable & (cap > 0))  # reachable excludes the hub
    cap_dest = cap[dest]
    tail, head = net.tail[edges], net.head[edges]
    touched = np.zeros(n, dtype=bool)
    touched[head] = True
    touched[tail] = True
    touched[hub] = False
    rows = np.flatnonzero(touched)
    row_of = np.full(n, -1, dtype=np.int64)
    row_of[rows] = np.arange(rows.size)
    ny = dest.size if drones else 0
    nz = ne + ny
    # x in units of the total truck rate D/m by default (z_e = x_e / unit, a share of all
    # trucks): with flows of O(1) Clarabel needs a quarter fewer iterations on the city
    # networks. Solvers with absolute tolerances (OSQP) want unit 1 (the solvers say which).
    unit = max(1.0, float(cap.sum())) if x_unit is None else float(x_unit)
    x_of_z = selection_csr(edges, m_e, 0, nz, unit)
    y_offset = None
    # conservation: inflow - outflow (- y) = 0 (or = d/m without drones) at the touched
    # nodes, written entry by entry (one sort instead of slicing the incidence matrix);
    # the hub has no row, and no kept edge enters it
    tail_row = row_of[tail]
    at_tail = tail_row >= 0
    cols = np.arange(ne)
    r = [row_of[head], tail_row[at_tail]]
    c = [cols, cols[at_tail]]
    v = [np.full(ne, unit), np.full(int(np.count_nonzero(at_tail)), -unit)]
    if drones:
        y_of_z = selection_csr(dest, n, ne, nz, 1.0)
        r.append(row_of[dest])
        c.append(np.arange(ne, nz))
        v.append(np.full(ny, -1.0))
        b_eq = np.zeros(rows.size)
    else:
        y_of_z = sp.csr_matrix((n, nz))
        y_offset = np.zeros(n)
        y_offset[dest] = cap_dest
        b_eq = y_offset[rows]
    A_eq = csr_from_entries(np.concatenate(r), np.concatenate(c), np.concatenate(v), (rows.size, nz))
    lb = np.zeros(nz)
    ub = np.concatenate([np.full(ne, np.inf), cap_dest if drones else np.zeros(0)])
    A_ineq = b_ineq = None
    budget, bound = BudgetRow.NONE, None
    if drones and ny:
        total = float(cap_dest.sum())
        if budget_coef < 0:  # trucks are the cheaper mode: the budget forces sum y >= y_min
            y_min = budget_rhs / budget_coef
            if y_min > 0:
                A_ineq = selection_csr(np.zeros(ny, dtype=np.int64), 1, ne, nz, -1.0)
                b_ineq = np.array([-y_min])
                budget, bound = BudgetRow.MIN_TRUCKS, float(y_min)
        elif budget_coef > 0:  # drones are cheaper: the budget caps sum y
            y_max = budget_rhs / budget_coef
            if y_max < total:
                A_ineq = selection_csr(np.zeros(ny, dtype=np.int64), 1, ne, nz, 1.0)
                b_ineq = np.array([y_max])
                budget, bound = BudgetRow.MAX_TRUCKS, float(y_max)
    layout = LinkLayout(x_of_z=x_of_z, y_of_z=y_of_z, y_offset=y_offset, lb=lb, ub=ub, edges=edges,
                        destinations=dest if drones else dest[:0], row_nodes=rows, x_unit_veh_h=unit,
                        budget=budget, budget_trucks_h=bound)
    return layout, QPRows(A_eq=A_eq, b_eq=b_eq, A_ineq=A_ineq, b_ineq=b_ineq)
