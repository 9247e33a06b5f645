"""Results: a solved plan's metrics, per-edge and per-node tables, paths, exports, plots.

A :class:`Plan` holds a solution; it never re-solves. Its metrics are recomputed from the
edge flows x and truck arrivals y alone (:func:`compute_metrics`), independently of the
QP objective, and the two are cross-checked.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .decomposition import PathFlows
from .fileio import atomic_write_text
from .scenario import Scenario
from .solvers import QPSolution

if TYPE_CHECKING:  # pragma: no cover
    from .planner import Verification
    from .problem import DeliveryProblem

__all__ = ["Metrics", "Plan", "compute_metrics", "atomic_write_text", "edge_latency_h"]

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


def edge_latency_h(weights: np.ndarray, x_veh_h: np.ndarray, f0_veh_h: np.ndarray) -> np.ndarray:
    """l_e(x_e) = w0 + w1 x + w2 (x + f0), hours."""
    return weights[:, 0] + weights[:, 1] * x_veh_h + weights[:, 2] * (x_veh_h + f0_veh_h)


def compute_metrics(scenario: Scenario, weights: np.ndarray, x: np.ndarray, y: np.ndarray, *, gamma: float) -> Metrics:
    """The metrics of SPEC section 4 from edge truck flows x (veh/h) and arrivals y (trucks/h)."""
    net = scenario.network
    m = scenario.parcels_per_truck
    d = scenario.demand_parcels_h
    f0 = net.nominal_flow_veh_h
    lat = edge_latency_h(weights, x, f0)
    dR = m * y
    dA = d - dR
    LR = m * float(x @ lat)
    LA = float(dA @ scenario.drone_latency_h)
    D = float(d.sum())
    L = (LR + LA) / D
    LS = float(f0 @ lat) / scenario.beta_veh_h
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


def _csv_text(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


@dataclass(frozen=True, eq=False)
class Plan:
    """A solved truck/drone plan.

    Attributes
    ----------
    problem
        The instance that was solved (scenario, weights, gamma, drones, formulation).
    x_veh_h
        Truck flow per edge, veh/h.
    y_trucks_h
        Trucks ending (delivering) at each node, trucks/h.
    metrics
        SPEC section 4, recomputed from x and y.
    path_flows
        Truck paths with flows (path form: the used paths; link form: by decomposition).
    solutions
        The backend solutions (two at gamma = 0: the optimum and the tie-break).
    verification
        Constraint violations of (x, y).
    qp_objective_h
        The solver's objective, hours (cross-check of ``metrics.objective_h``).
    """

    problem: "DeliveryProblem"
    x_veh_h: np.ndarray
    y_trucks_h: np.ndarray
    metrics: Metrics
    path_flows: PathFlows
    solver: str
    solutions: tuple[QPSolution, ...]
    verification: "Verification"
    qp_objective_h: float
    build_seconds: float
    solve_seconds: float

    # ------------------------------------------------------------------ convenience
    @property
    def scenario(self) -> Scenario:
        return self.problem.scenario

    @property
    def gamma(self) -> float:
        return self.problem.gamma

    @property
    def drones(self) -> bool:
        return self.problem.drones

    @property
    def status(self) -> str:
        return self.solutions[0].status

    @property
    def truck_parcels_h(self) -> np.ndarray:
        return self.scenario.parcels_per_truck * self.y_trucks_h

    @property
    def drone_parcels_h(self) -> np.ndarray:
        return self.scenario.demand_parcels_h - self.truck_parcels_h

    @property
    def latency_h(self) -> np.ndarray:
        return edge_latency_h(self.problem.weights, self.x_veh_h, self.scenario.network.nominal_flow_veh_h)

    @property
    def free_latency_h(self) -> np.ndarray:
        """Edge latency with no delivery trucks, hours."""
        return edge_latency_h(self.problem.weights, np.zeros_like(self.x_veh_h), self.scenario.network.nominal_flow_veh_h)

    @property
    def latency_increase_pct(self) -> np.ndarray:
        return 100.0 * (self.latency_h / self.free_latency_h - 1.0)

    def out_of_domain_edges(self) -> np.ndarray:
        """Edges whose flows leave the latency fit's domain (the plan extrapolates there)."""
        net = self.scenario.network
        model = self.problem.latency_model
        out = np.zeros(net.n_edges, dtype=bool)
        total = self.x_veh_h + net.nominal_flow_veh_h
        for c, name in enumerate(net.class_names):
            dom = model.classes[name].domain
            if dom is None:
                continue
            sel = net.edge_class == c
            out[sel] = (total[sel] > dom.max_total_flow_veh_h * (1 + 1e-9)) | (
                self.x_veh_h[sel] > dom.max_truck_flow_veh_h * (1 + 1e-9)
            )
        return np.flatnonzero(out)

    # ------------------------------------------------------------------ tables
    def edge_table(self) -> list[dict[str, Any]]:
        """One row per edge: truck flow, nominal flow, latency (min), % latency increase."""
        net = self.scenario.network
        lat = self.latency_h * MIN_PER_H
        inc = self.latency_increase_pct
        ood = np.zeros(net.n_edges, dtype=bool)
        ood[self.out_of_domain_edges()] = True
        ids = net.node_ids
        return [
            {
                "from": int(ids[net.tail[e]]),
                "to": int(ids[net.head[e]]),
                "class": net.class_names[net.edge_class[e]],
                "length_km": float(net.length_km[e]),
                "truck_flow_veh_h": float(self.x_veh_h[e]),
                "nominal_flow_veh_h": float(net.nominal_flow_veh_h[e]),
                "latency_min": float(lat[e]),
                "latency_increase_pct": float(inc[e]),
                "outside_fit_domain": bool(ood[e]),
            }
            for e in range(net.n_edges)
        ]

    def node_table(self) -> list[dict[str, Any]]:
        """One row per node: demand, truck parcels, drone parcels (parcels/h)."""
        sc = self.scenario
        tp, dp = self.truck_parcels_h, self.drone_parcels_h
        return [
            {
                "node": int(sc.network.node_ids[v]),
                "hub": v == sc.hub,
                "demand_parcels_h": float(sc.demand_parcels_h[v]),
                "truck_parcels_h": float(tp[v]),
                "drone_parcels_h": float(dp[v]),
                "drone_latency_min": float(sc.drone_latency_h[v] * MIN_PER_H),
            }
            for v in range(sc.network.n_nodes)
        ]

    def path_table(self) -> list[dict[str, Any]]:
        """Truck paths (original node numbers) with their flows, trucks/h."""
        pf = self.path_flows
        ids = self.scenario.network.node_ids
        net = self.scenario.network
        rows = []
        for p in np.argsort(-pf.flow_veh_h):
            nodes = pf.paths.nodes_of(int(p), net)
            rows.append({"path": [int(ids[v]) for v in nodes], "flow_trucks_h": float(pf.flow_veh_h[p])})
        return rows

    # ------------------------------------------------------------------ reports
    def to_dict(self, *, tables: bool = True) -> dict[str, Any]:
        """The run as a JSON-ready document (units in the key names)."""
        mt = self.metrics
        doc: dict[str, Any] = {
            "gamma": self.gamma,
            "drones": self.drones,
            "formulation": self.problem.formulation,
            "solver": self.solver,
            "status": self.status,
            "societal_latency_min": mt.societal_latency_min,
            "parcel_latency_min": mt.parcel_latency_min,
            "operational_cost_usd_h": mt.operational_cost_usd_h,
            "budget_usd_h": self.scenario.budget_usd_h,
            "drone_share": mt.drone_share,
            "objective": mt.objective_h,
            "n_paths": self.problem.n_paths,
            "build_seconds": self.build_seconds,
            "solve_seconds": self.solve_seconds,
            "edges_outside_fit_domain": len(self.out_of_domain_edges()),
        }
        if tables:
            doc["edges"] = [
                {k: r[k] for k in ("from", "to", "truck_flow_veh_h", "nominal_flow_veh_h", "latency_min")}
                for r in self.edge_table()
            ]
            doc["nodes"] = [
                {k: r[k] for k in ("node", "demand_parcels_h", "truck_parcels_h", "drone_parcels_h")}
                for r in self.node_table()
            ]
        return doc

    def summary(self) -> str:
        """A short human-readable report."""
        mt = self.metrics
        sc = self.scenario
        sol = self.solutions[0]
        lines = [
            f"{sc.name}: gamma={self.gamma:g}, drones={'on' if self.drones else 'off'}, "
            f"{self.problem.formulation} form"
            + (f" ({self.problem.n_paths:,} paths)" if self.problem.n_paths is not None else ""),
            f"  societal latency  {mt.societal_latency_min:8.3f} min",
            f"  parcel latency    {mt.parcel_latency_min:8.3f} min",
            f"  operating cost    {mt.operational_cost_usd_h:12,.2f} $/h (budget {sc.budget_usd_h:,.2f})",
            f"  drone share       {100 * mt.drone_share:8.2f} %  ({mt.drone_parcels_h:,.0f} of "
            f"{sc.total_demand_parcels_h:,.0f} parcels/h)",
            f"  truck paths used  {self.path_flows.paths.n_paths}",
            f"  solver            {self.solver}: {sol.status}, {sol.iterations} iterations, "
            f"build {self.build_seconds * 1e3:.1f} ms, solve {self.solve_seconds * 1e3:.1f} ms",
        ]
        ood = self.out_of_domain_edges()
        if ood.size:
            labels = ", ".join(sc.network.edge_label(int(e)) for e in ood[:8]) + (" ..." if ood.size > 8 else "")
            lines.append(f"  warning: {ood.size} edge(s) outside the latency fit's domain (extrapolated): {labels}")
        return "\n".join(lines)

    def write(self, out_dir: str | Path, *, stem: str | None = None) -> dict[str, Path]:
        """Write ``<stem>.json``, ``<stem>_edges.csv``, ``<stem>_nodes.csv``, ``<stem>_paths.csv`` atomically."""
        out = Path(out_dir)
        stem = stem or f"{self.scenario.name}_g{self.gamma:g}_{'drones' if self.drones else 'nodrones'}"
        paths_rows = [{"path": "-".join(map(str, r["path"])), "flow_trucks_h": r["flow_trucks_h"]}
                      for r in self.path_table()]
        files = {
            "json": atomic_write_text(out / f"{stem}.json", json.dumps(self.to_dict(), indent=2) + "\n"),
            "edges": atomic_write_text(out / f"{stem}_edges.csv", _csv_text(self.edge_table())),
            "nodes": atomic_write_text(out / f"{stem}_nodes.csv", _csv_text(self.node_table())),
            "paths": atomic_write_text(out / f"{stem}_paths.csv", _csv_text(paths_rows)),
        }
        return files

    def plot(self, ax=None, *, title: str | None = None):
        """Network with truck flows (edge width and colour) and drone allocations (node size)."""
        from .plotting import plot_plan

        return plot_plan(self, ax=ax, title=title)

    def metrics_dict(self) -> dict[str, float]:
        return asdict(self.metrics)
