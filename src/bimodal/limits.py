"""The marginal value of every limit of a plan: the budget, each fleet, each payload share,
each fit-domain bound on an edge's trucks that binds.

Read off the duals of the solve that produced the plan (SPEC section 8). **Sign
convention**: ``value_min_per_unit`` is the decrease of J, in minutes, for one more unit
of the limit (one more $/h of budget, truck/h of fleet, parcel/h of drone fleet or of
payload); it is >= 0, and 0 (to the solver's tolerance) where the limit does not bind.
Only solves over the full QP have duals: where the plan came from the exact gamma = 0
solve or an edge subset, no values are reported.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from .layouts import BudgetRow, HopLayout, LinkLayout, PathLayout
from .layouts.hubs import OperationsLayout

if TYPE_CHECKING:  # annotations only: reading a plan back must not load the solvers
    from .problem import DeliveryProblem
    from .solvers import QPSolution

__all__ = ["LimitValue", "limit_values", "BINDING_RTOL"]

#: A limit binds when its slack is below this share of the limit (or of 1).
BINDING_RTOL = 1e-6


@dataclass(frozen=True)
class LimitValue:
    """One limit: what it is, its value, how much of it the plan uses, and its marginal value."""

    kind: str                 # "budget", "truck-fleet", "drone-fleet", "payload", "fit-domain"
    node: int | None          # the hub (fleets), destination (payload) or edge's tail (fit-domain), original number
    limit: float
    used: float
    unit: str                 # "usd_h", "trucks_h", "parcels_h"
    binding: bool
    value_min_per_unit: float
    to_node: int | None = None  # the edge's head (fit-domain)

    @property
    def label(self) -> str:
        """The kind and where: ``budget``, ``truck-fleet 10``, ``fit-domain 10->9``."""
        where = "" if self.node is None else f" {self.node}" + ("" if self.to_node is None else f"->{self.to_node}")
        return self.kind + where

    def to_dict(self) -> dict:
        return asdict(self)


def _binding(limit: float, used: float) -> bool:
    return bool(limit - used <= BINDING_RTOL * max(1.0, abs(limit)))


def limit_values(problem: "DeliveryProblem", solution: "QPSolution", cost_usd_h: float) -> tuple[LimitValue, ...]:
    """The limits of ``problem`` with their marginal values from ``solution``'s duals.

    ``cost_usd_h`` is the plan's operating cost (the budget's use). Empty when the solution
    has no duals.
    """
    lam = solution.dual_ineq
    if solution.z is None or (lam is None and solution.dual_bounds is None):
        return ()
    per_s = 1.0 / 60.0  # the QP objective is J in seconds; values are in minutes of J
    sc = problem.scenario
    lay = problem.layout
    out: list[LimitValue] = []
    row, db_dC0 = _budget_row(problem)
    if row is not None and lam is not None:
        out.append(LimitValue("budget", None, sc.budget_usd_h, cost_usd_h, "usd_h",
                              _binding(sc.budget_usd_h, cost_usd_h), float(lam[row]) * db_dC0 * per_s))
    if isinstance(lay, OperationsLayout):
        out += _hub_limits(problem, lay, solution, per_s)
    out += _fit_domain_limits(problem, solution, per_s)
    return tuple(out)


def _fit_domain_limits(problem: "DeliveryProblem", sol: "QPSolution", per_s: float) -> list[LimitValue]:
    """The fit domain's truck bounds that bind (only those: a city has thousands of edges)."""
    tb = problem.truck_bounds
    if tb is None:
        return []
    x = problem.split(sol.z)[0][tb.edges]
    b = tb.bound_veh_h[tb.edges]
    tight = np.flatnonzero(b - x <= BINDING_RTOL * np.maximum(1.0, b))
    if tight.size == 0:
        return []
    if tb.n_rows:  # rows x_e <= b_e (veh/h) after the layout's own
        if sol.dual_ineq is None:
            return []
        start = problem.qp.n_ineq - tb.n_rows
        value = np.maximum(np.asarray(sol.dual_ineq)[start + tight], 0.0)
    else:  # z_c <= b_e / a_e where x_e = a_e z_c
        if sol.dual_bounds is None:
            return []
        X = problem.layout.x_of_z.tocsr()[tb.edges[tight]]
        value = np.maximum(np.asarray(sol.dual_bounds)[X.indices], 0.0) / X.data
    net = problem.scenario.network
    ids = net.node_ids
    e = tb.edges[tight]
    return [LimitValue("fit-domain", int(ids[net.tail[k]]), float(bk), float(xk), "trucks_h", True, float(v) * per_s,
                       to_node=int(ids[net.head[k]]))
            for k, bk, xk, v in zip(e, b[tight], x[tight], value)]


def _budget_row(problem: "DeliveryProblem") -> tuple[int | None, float]:
    """The budget's row in A_ineq and d(b_row)/d(C0)."""
    lay, sc = problem.layout, problem.scenario
    if isinstance(lay, OperationsLayout):
        return lay.rows.budget, 1.0
    if not problem.drones:
        return None, 0.0
    coef = sc.truck_cost_usd_h - sc.parcels_per_truck * sc.drone_cost_usd_h
    if isinstance(lay, LinkLayout):
        if lay.budget is BudgetRow.NONE or coef == 0:
            return None, 0.0
        # MAX: sum y <= (C0 - cD D) / coef; MIN: -sum y <= -(C0 - cD D) / coef
        return 0, (1.0 / coef) if lay.budget is BudgetRow.MAX_TRUCKS else (-1.0 / coef)
    if isinstance(lay, (PathLayout, HopLayout)) and lay.budget_row is not None:
        return lay.budget_row, 1.0  # coef * sum y <= C0 - cD D
    return None, 0.0


def _hub_limits(problem: "DeliveryProblem", lay: OperationsLayout, sol: "QPSolution", per_s: float) -> list[LimitValue]:
    sc = problem.scenario
    ops = sc.ops
    H = ops.hubs
    ids = sc.network.node_ids
    m = sc.parcels_per_truck
    z = sol.z
    lam = sol.dual_ineq
    mu = sol.dual_bounds
    out: list[LimitValue] = []
    a = lay.drone_flows(z)
    t = lay.departures(z, H.n_hubs)
    if lay.rows.truck_fleet_row.size:  # fleets as rows (path form)
        duals = [] if lam is None else [float(lam[r]) for r in lay.rows.truck_fleet_row]
    else:  # fleets as bounds on t_h (link form)
        duals = [] if mu is None else [max(float(mu[c]), 0.0) for c in lay.rows.truck_fleet_var]
    for value, h in zip(duals, lay.rows.truck_fleet_hub):
        lim, used = float(H.truck_fleet_trucks_h[h]), float(t[h])
        out.append(LimitValue("truck-fleet", int(ids[H.node[h]]), lim, used, "trucks_h", _binding(lim, used),
                              value * per_s))
    if lam is not None:
        per_hub = np.bincount(ops.drone_edges.hub, weights=a, minlength=H.n_hubs).astype(float)
        for r, h in zip(lay.rows.drone_fleet, lay.rows.drone_fleet_hub):
            lim, used = float(H.drone_fleet_parcels_h[h]), float(per_hub[h])
            out.append(LimitValue("drone-fleet", int(ids[H.node[h]]), lim, used, "parcels_h", _binding(lim, used),
                                  float(lam[r]) / m * per_s))
        flown = np.bincount(ops.drone_edges.node, weights=a, minlength=sc.network.n_nodes).astype(float)
        d = sc.demand_parcels_h
        for r, v in zip(lay.rows.payload, lay.rows.payload_node):
            lim, used = float(ops.payload_share[v] * d[v]), float(flown[v])
            out.append(LimitValue("payload", int(ids[v]), lim, used, "parcels_h", _binding(lim, used),
                                  float(lam[r]) / m * per_s))
    return out
