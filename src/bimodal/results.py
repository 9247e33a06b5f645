"""A solved plan: flows, metrics, verification, tables; written to disk and read back.

A :class:`Plan` is thin: the scenario and latency model it came from, the flows and truck
paths, the metrics (recomputed from x and y alone, :mod:`bimodal.metrics`), the
verification and a summary of each backend run. It holds no QP and never re-solves: a
plan written with :meth:`Plan.write` is read back with :meth:`Plan.read`, its metrics and
verification recomputed from its flows and checked against the recorded ones.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from .decomposition import PathFlows
from .errors import InputError
from .fileio import atomic_write_columns, atomic_write_csv, atomic_write_text, csv_cells, csv_cells_text
from .fit_domain import outside_domain
from .latency import LatencyModel
from .limits import LimitValue
from .metrics import MIN_PER_H, Metrics, compute_metrics, edge_latency_h
from .paths import PathSet
from .scenario import Scenario, load_scenario
from .lazy_paths import Decompose, DeferredPathFlows
from .verification import Verification, departures_trucks_h, verify

__all__ = ["Plan", "SolverRun", "PLAN_SCHEMA", "scenario_fingerprint"]

#: Version of the plan JSON written by :meth:`Plan.write` (read back by :meth:`Plan.read`).
PLAN_SCHEMA = "bimodal.plan/1"
#: How :meth:`Plan.write` writes the big tables: CSV (and the flows in the JSON) or Parquet.
WRITE_FORMATS = ("csv", "parquet")
#: A list longer than this is written on one line of the plan JSON (see :func:`_json_text`).
JSON_ONE_LINE_ITEMS = 64
#: The edge and node columns of the JSON's ``edges`` and ``nodes`` records.
_JSON_EDGE_KEYS = ("from", "to", "truck_flow_veh_h", "nominal_flow_veh_h", "latency_min")
_JSON_NODE_KEYS = ("node", "demand_parcels_h", "truck_parcels_h", "drone_parcels_h")
#: JSON's words for what repr writes nan, inf and -inf (json.dumps, allow_nan).
_JSON_NON_FINITE = {"nan": "NaN", "inf": "Infinity", "-inf": "-Infinity"}


@dataclass(frozen=True)
class SolverRun:
    """What one backend run reported (no solution vectors): status, iterations, residuals, times."""

    solver: str
    status: str
    iterations: int | None
    objective: float | None
    primal_residual: float | None
    dual_residual: float | None
    duality_gap: float | None
    setup_seconds: float
    solve_seconds: float
    backend_status: str = ""

    @classmethod
    def of(cls, sol: Any) -> "SolverRun":
        """The summary of a :class:`~bimodal.solvers.QPSolution`."""
        return cls(**{name: getattr(sol, name) for name in _RUN_FIELDS})


_RUN_FIELDS = tuple(f.name for f in fields(SolverRun))


def _finite_or_none(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def scenario_fingerprint(scenario: Scenario) -> str:
    """SHA-256 of everything in a scenario that a plan's numbers depend on."""
    net = scenario.network
    h = hashlib.sha256()
    for a in (net.node_ids, net.tail, net.head, net.length_km, net.edge_class, net.nominal_flow_veh_h, net.through,
              scenario.demand_parcels_h, scenario.drone_distance_km):
        arr = np.ascontiguousarray(a)
        h.update(str(arr.dtype).encode() + str(arr.shape).encode())
        h.update(arr.tobytes())
    h.update(json.dumps([list(net.class_names), int(scenario.hub), scenario.parcels_per_truck,
                         scenario.truck_cost_usd_h, scenario.drone_cost_usd_h, scenario.budget_usd_h,
                         scenario.drone_speed_km_h, scenario.beta_veh_h]).encode())
    if scenario.operations is not None:  # hubs, their limits and prices, payload, zones, drone edges
        ops = scenario.operations
        H, de = ops.hubs, ops.drone_edges
        for a in (H.node, H.truck_fleet_trucks_h, H.drone_fleet_parcels_h, H.drone_range_km, H.drone_speed_km_h,
                  H.truck_cost_usd_h, H.drone_cost_usd_h, ops.payload_share, de.hub, de.node, de.distance_km):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update("|".join(z.wkt for z in ops.zones).encode())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class Plan:
    """A solved truck/drone plan.

    Attributes
    ----------
    scenario, latency_model
        What the plan was made from.
    gamma, drones
        The weight of parcel latency and the drone switch.
    formulation
        ``"link"`` or ``"path"``: the formulation asked for.
    n_paths
        Size of the path form's path set (None for the link form).
    strategy
        How it was solved (:mod:`bimodal.strategies`), outermost first.
    solver
        The backend asked for.
    solver_runs
        Each backend run (two at gamma = 0: the optimum and the tie-break).
    x_veh_h
        Truck flow per edge, veh/h.
    y_trucks_h
        Trucks ending (delivering) at each node, trucks/h.
    metrics
        SPEC section 4, recomputed from x and y.
    path_flows
        Truck paths with flows (path form: the used paths; link form: by decomposition, or
        a :class:`~bimodal.solution.DeferredPathFlows` if solved with ``decompose`` "lazy"
        or "none": decomposed on first use, or refused; see :attr:`paths_decomposed`).
    verification
        Constraint violations of (x, y).
    qp_objective_h
        The solver's objective, hours (cross-check of ``metrics.objective_h``).
    n_variables
        Number of variables of the QP solved last.
    """

    scenario: Scenario
    latency_model: LatencyModel
    gamma: float
    drones: bool
    formulation: str
    n_paths: int | None
    strategy: str
    solver: str
    solver_runs: tuple[SolverRun, ...]
    x_veh_h: np.ndarray
    y_trucks_h: np.ndarray
    metrics: Metrics
    path_flows: PathFlows | DeferredPathFlows
    verification: Verification
    qp_objective_h: float | None
    n_variables: int
    build_seconds: float
    solve_seconds: float
    drone_flow_parcels_h: np.ndarray | None = None
    limits: tuple[LimitValue, ...] = ()

    # ------------------------------------------------------------------ convenience
    @property
    def status(self) -> str:
        return self.solver_runs[0].status if self.solver_runs else "read"

    @property
    def paths_decomposed(self) -> bool:
        """Whether the truck paths are there (decomposed when solved, or lazily since)."""
        pf = self.path_flows
        return not isinstance(pf, DeferredPathFlows) or pf.decomposed

    @property
    def weights(self) -> np.ndarray:
        """Per-edge latency weights (n_edges, 3): w0 [h], w1, w2 [h per veh/h]."""
        net = self.scenario.network
        return self.latency_model.edge_weights(net.class_names, net.edge_class, net.length_km)

    @property
    def truck_parcels_h(self) -> np.ndarray:
        return self.scenario.parcels_per_truck * self.y_trucks_h

    @property
    def drone_parcels_h(self) -> np.ndarray:
        """Parcels/h delivered by drone at each node: d - m y, or, with several hubs or drone
        limits, the sum of the node's drone-edge flows."""
        if self.drone_flow_parcels_h is not None:
            de = self.scenario.ops.drone_edges
            return np.bincount(de.node, weights=self.drone_flow_parcels_h,
                               minlength=self.scenario.network.n_nodes).astype(float)
        return self.scenario.demand_parcels_h - self.truck_parcels_h

    @property
    def latency_h(self) -> np.ndarray:
        return edge_latency_h(self.weights, self.x_veh_h, self.scenario.network.nominal_flow_veh_h)

    @property
    def free_latency_h(self) -> np.ndarray:
        """Edge latency with no delivery trucks, hours."""
        return edge_latency_h(self.weights, np.zeros_like(self.x_veh_h), self.scenario.network.nominal_flow_veh_h)

    @property
    def latency_increase_pct(self) -> np.ndarray:
        return 100.0 * (self.latency_h / self.free_latency_h - 1.0)

    def out_of_domain_edges(self) -> np.ndarray:
        """Edges whose flows leave the latency fit's domain (the plan extrapolates there):
        truck flow above the domain's per km times the edge's length, or total flow above
        the domain's (:func:`bimodal.fit_domain.outside_domain`)."""
        return np.flatnonzero(outside_domain(self.scenario.network, self.latency_model, self.x_veh_h))

    # ------------------------------------------------------------------ tables
    def edge_columns(self) -> dict[str, np.ndarray]:
        """The columns of :meth:`edge_table` as arrays (``class``: str)."""
        net = self.scenario.network
        ood = np.zeros(net.n_edges, dtype=bool)
        ood[self.out_of_domain_edges()] = True
        ids = net.node_ids
        return {
            "from": ids[net.tail], "to": ids[net.head], "class": np.asarray(net.class_names)[net.edge_class],
            "length_km": net.length_km, "truck_flow_veh_h": self.x_veh_h, "nominal_flow_veh_h": net.nominal_flow_veh_h,
            "latency_min": self.latency_h * MIN_PER_H, "latency_increase_pct": self.latency_increase_pct,
            "outside_fit_domain": ood,
        }

    def edge_table(self) -> list[dict[str, Any]]:
        """One row per edge: truck flow, nominal flow, latency (min), % latency increase."""
        cols = self.edge_columns()
        return [dict(zip(cols, row)) for row in zip(*(c.tolist() for c in cols.values()))]

    def node_table(self) -> list[dict[str, Any]]:
        """One row per node: demand, truck parcels, drone parcels (parcels/h).

        With several hubs or drone limits also which hubs serve the node by truck and by
        drone, and the drone latency is the parcel-weighted mean over its flights.
        """
        cols = self.node_columns()
        return [dict(zip(cols, row)) for row in zip(*(_as_list(c) for c in cols.values()))]

    def node_columns(self) -> dict[str, np.ndarray | list[str]]:
        """The columns of :meth:`node_table`: arrays, and lists of str for ``truck_hubs`` and
        ``drone_hubs`` (node numbers separated by spaces; several hubs or drone limits only)."""
        sc = self.scenario
        net = sc.network
        n = net.n_nodes
        ids = net.node_ids
        cols: dict[str, np.ndarray | list[str]] = {
            "node": np.asarray(ids).astype(np.int64),
            "hub": np.arange(n) == sc.hub if sc.is_paper_case else np.isin(np.arange(n), sc.ops.hubs.node),
            "demand_parcels_h": np.asarray(sc.demand_parcels_h, dtype=float),
            "truck_parcels_h": np.asarray(self.truck_parcels_h, dtype=float),
            "drone_parcels_h": np.asarray(self.drone_parcels_h, dtype=float),
        }
        if sc.is_paper_case:
            cols["drone_latency_min"] = np.asarray(sc.drone_latency_h, dtype=float) * MIN_PER_H
            return cols
        de = sc.ops.drone_edges
        a = self.drone_flow_parcels_h if self.drone_flow_parcels_h is not None else np.zeros(de.n_edges)
        flown = cols["drone_parcels_h"]
        lat = np.bincount(de.node, weights=a * de.latency_h, minlength=n).astype(float)
        mean_lat = np.divide(lat, flown, out=np.zeros_like(lat), where=flown > 0)
        cols["drone_latency_min"] = mean_lat * MIN_PER_H
        id_text = list(map(str, np.asarray(ids).astype(np.int64).tolist()))
        for key, served in zip(("truck_hubs", "drone_hubs"), self._served_by()):
            text = [""] * n  # only the nodes served: a dict entry each, not every node
            for v, hs in served.items():
                text[v] = " ".join(id_text[h] for h in sorted(hs))
            cols[key] = text
        return cols

    def _served_by(self) -> tuple[dict[int, set[int]], dict[int, set[int]]]:
        """node -> hubs (node indices) whose trucks / drones deliver there."""
        net = self.scenario.network
        pf = self.path_flows
        by_truck: dict[int, set[int]] = {}
        if not self.paths_decomposed and self.scenario.is_paper_case and not pf.available:
            # one hub, paths not decomposed: every truck delivery comes from it
            by_truck = {int(v): {int(self.scenario.hub)} for v in np.flatnonzero(self.y_trucks_h > 0)}
        elif pf.paths.n_paths:
            starts = pf.paths.start_node(net)
            for s, e in zip(starts.tolist(), pf.paths.end_node.tolist()):
                by_truck.setdefault(e, set()).add(s)
        by_drone: dict[int, set[int]] = {}
        if self.drone_flow_parcels_h is not None:
            de = self.scenario.ops.drone_edges
            hub_nodes = self.scenario.ops.hubs.node
            for i in np.flatnonzero(self.drone_flow_parcels_h > 0):
                by_drone.setdefault(int(de.node[i]), set()).add(int(hub_nodes[de.hub[i]]))
        else:
            for v in np.flatnonzero(self.drone_parcels_h > 1e-9):
                by_drone.setdefault(int(v), set()).add(int(self.scenario.hub))
        return by_truck, by_drone

    def hub_table(self) -> list[dict[str, Any]]:
        """One row per hub: trucks/h leaving it, drone parcels/h, cost $/h, nodes served by each mode."""
        sc = self.scenario
        net = sc.network
        ops = sc.ops
        H, de = ops.hubs, ops.drone_edges
        ids = net.node_ids
        t = departures_trucks_h(sc, self.x_veh_h)
        if self.drone_flow_parcels_h is not None:
            a = self.drone_flow_parcels_h
        else:  # the paper's one hub: every drone parcel flies from it
            a = np.asarray(self.drone_parcels_h[de.node], dtype=float)
        flown = np.bincount(de.hub, weights=a, minlength=H.n_hubs).astype(float)
        cost_d = np.bincount(de.hub, weights=a * de.cost_usd_parcel, minlength=H.n_hubs).astype(float)
        by_truck, by_drone = self._served_by()
        rows = []
        for i, h in enumerate(H.node.tolist()):
            truck_nodes = sorted(v for v, hs in by_truck.items() if h in hs)
            drone_nodes = sorted(v for v, hs in by_drone.items() if h in hs)
            rows.append({
                "hub": int(ids[h]),
                "trucks_h": float(t[i]),
                "drone_parcels_h": float(flown[i]),
                "cost_usd_h": float(H.truck_cost_usd_h[i] * t[i] + cost_d[i]),
                # None: no limit (JSON has no infinity)
                "truck_fleet_trucks_h": _finite_or_none(H.truck_fleet_trucks_h[i]),
                "drone_fleet_parcels_h": _finite_or_none(H.drone_fleet_parcels_h[i]),
                "nodes_by_truck": " ".join(str(int(ids[v])) for v in truck_nodes),
                "nodes_by_drone": " ".join(str(int(ids[v])) for v in drone_nodes),
            })
        return rows

    def limit_table(self) -> list[dict[str, Any]]:
        """Every limit with its use and marginal value (see :mod:`bimodal.limits` for the sign)."""
        return [lv.to_dict() for lv in self.limits]

    def path_columns(self) -> dict[str, list[str] | np.ndarray]:
        """The truck paths as the CSV's columns, largest flow first: ``path`` (original node
        numbers joined by ``-``) and ``flow_trucks_h``; the order of :meth:`path_table`."""
        pf = self.path_flows
        net = self.scenario.network
        ps = pf.paths
        order = np.argsort(-pf.flow_veh_h)
        ids = np.asarray(net.node_ids).astype(np.int64)
        # every path's nodes as text at once; per path only a join of its slice
        heads = list(map(str, ids[net.head[ps.edges]].tolist()))
        ip = ps.indptr.tolist()
        first = ps.indptr[:-1]
        used = ps.indptr[1:] > first  # a path of no edges has no nodes: ""
        start = np.zeros(ps.n_paths, dtype=np.int64)
        start[used] = ids[net.tail[ps.edges[first[used]]]]
        starts = list(map(str, start.tolist()))
        paths = ["-".join([starts[p], *heads[ip[p]:ip[p + 1]]]) if ip[p + 1] > ip[p] else ""
                 for p in order.tolist()]
        return {"path": paths, "flow_trucks_h": np.asarray(pf.flow_veh_h, dtype=float)[order]}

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
            "formulation": self.formulation,
            "solver": self.solver,
            "status": self.status,
            "societal_latency_min": mt.societal_latency_min,
            "parcel_latency_min": mt.parcel_latency_min,
            "operational_cost_usd_h": mt.operational_cost_usd_h,
            "budget_usd_h": self.scenario.budget_usd_h,
            "drone_share": mt.drone_share,
            "objective": mt.objective_h,
            "n_paths": self.n_paths,
            "strategy": self.strategy,
            "build_seconds": self.build_seconds,
            "solve_seconds": self.solve_seconds,
            "edges_outside_fit_domain": len(self.out_of_domain_edges()),
            "limits": self.limit_table(),
            "assumptions": list(self.scenario.assumptions),
        }
        if not self.scenario.is_paper_case:
            doc["hubs"] = self.hub_table()
        if tables:
            doc["edges"] = _records(self.edge_columns(), _JSON_EDGE_KEYS)
            doc["nodes"] = _records(self.node_columns(), _JSON_NODE_KEYS)
        return doc

    def to_document(self, *, arrays: bool = True) -> dict[str, Any]:
        """Everything :meth:`read` needs, in the versioned plan schema (:data:`PLAN_SCHEMA`).

        ``arrays=False``: without the edge and node tables, flows and paths (written as
        Parquet next to it by :meth:`write`); the caller adds where they are.
        """
        if not arrays:
            return {"schema": PLAN_SCHEMA, **self.to_dict(tables=False), **self._document_tail()}
        doc = self.to_dict()
        return self._document(doc.pop("edges"), doc.pop("nodes"), self.x_veh_h.tolist(), doc)

    def _document(self, edges: Any, nodes: Any, x: Any, head: dict[str, Any]) -> dict[str, Any]:
        """:meth:`to_document` with its edge and node records and edge flows given (lists, or
        their JSON text, :class:`_RawJSON`) after ``head`` (``to_dict(tables=False)``)."""
        pf = self.path_flows
        return {
            "schema": PLAN_SCHEMA,
            **head,
            "edges": edges,
            "nodes": nodes,
            **self._document_tail(),
            "x_veh_h": x,
            "y_trucks_h": self.y_trucks_h.tolist(),
            "drone_flow_parcels_h": None if self.drone_flow_parcels_h is None else self.drone_flow_parcels_h.tolist(),
            "paths": None if not (self.paths_decomposed or pf.available) else
            {"edges": [pf.paths.edges_of(p).tolist() for p in range(pf.paths.n_paths)],
             "flow_trucks_h": pf.flow_veh_h.tolist(),
             "cycle_flow_cancelled_veh_h": pf.cycle_flow_cancelled_veh_h,
             "residual_max": pf.residual_max},
        }

    def _document_tail(self) -> dict[str, Any]:
        """The document's scenario, model, metrics, verification and runs."""
        sc = self.scenario
        return {
            "scenario": {"name": sc.name, "source": sc.source, "budget_usd_h": sc.budget_usd_h,
                         "fingerprint_sha256": scenario_fingerprint(sc)},
            "latency_model": self.latency_model.to_dict(),
            "metrics": self.metrics.to_dict(),
            "verification": self.verification.to_dict(),
            "solver_runs": [asdict(r) for r in self.solver_runs],
            "qp_objective_h": self.qp_objective_h,
            "n_variables": self.n_variables,
        }

    def summary(self) -> str:
        """A short human-readable report."""
        mt = self.metrics
        sc = self.scenario
        run = self.solver_runs[0]
        lines = [
            f"{sc.name}: gamma={self.gamma:g}, drones={'on' if self.drones else 'off'}, "
            f"{self.formulation} form"
            + (f" ({self.n_paths:,} paths)" if self.n_paths is not None else ""),
            f"  societal latency  {mt.societal_latency_min:8.3f} min",
            f"  parcel latency    {mt.parcel_latency_min:8.3f} min",
            f"  operating cost    {mt.operational_cost_usd_h:12,.2f} $/h (budget {sc.budget_usd_h:,.2f})",
            f"  drone share       {100 * mt.drone_share:8.2f} %  ({mt.drone_parcels_h:,.0f} of "
            f"{sc.total_demand_parcels_h:,.0f} parcels/h)",
            f"  truck paths used  {self.path_flows.paths.n_paths}" if self.paths_decomposed else
            f"  truck paths used  not decomposed (decompose {self.path_flows.mode.value!r})",
            f"  strategy          {self.strategy}",
            f"  solver            {self.solver}: {run.status}, {run.iterations} iterations, "
            f"build {self.build_seconds * 1e3:.1f} ms, solve {self.solve_seconds * 1e3:.1f} ms",
        ]
        for a in sc.assumptions:
            lines.append(f"  note: {a}")
        ood = self.out_of_domain_edges()
        if ood.size:
            labels = ", ".join(sc.network.edge_label(int(e)) for e in ood[:8]) + (" ..." if ood.size > 8 else "")
            lines.append(f"  warning: {ood.size} edge(s) outside the latency fit's domain (extrapolated): {labels}")
        return "\n".join(lines)

    def write(self, out_dir: str | Path, *, stem: str | None = None, format: str = "csv") -> dict[str, Path]:
        """Write ``<stem>.json`` (readable by :meth:`read`) and ``<stem>_edges.csv``,
        ``<stem>_nodes.csv``, ``<stem>_paths.csv``, each atomically.

        ``format="parquet"`` (pyarrow, ``pip install bimodal[parquet]``): the edge, node and
        path tables as ``<stem>_edges.parquet``, ``_nodes.parquet`` (with the exact arrivals
        ``y_trucks_h``), ``_paths.parquet`` (path id, flow, first and last node, and its
        edges as a list of row numbers of the edge table), and the JSON without the flows
        and tables (it names the files). A plan not decomposed (``decompose="none"``) has
        no path table.
        """
        if format not in WRITE_FORMATS:
            raise InputError(f"format is {format!r}, expected one of {', '.join(WRITE_FORMATS)}", parameter="format",
                             value=format)
        out = Path(out_dir)
        stem = stem or self.default_stem()
        if format == "parquet":
            return self._write_parquet(out, stem)
        have_paths = self.paths_decomposed or self.path_flows.available
        json_text, edges_csv, nodes_csv = self._texts()
        return {
            "json": atomic_write_text(out / f"{stem}.json", json_text),
            "edges": atomic_write_text(out / f"{stem}_edges.csv", edges_csv),
            "nodes": atomic_write_text(out / f"{stem}_nodes.csv", nodes_csv),
            **({"paths": atomic_write_columns(out / f"{stem}_paths.csv", self.path_columns())} if have_paths else {}),
            "hubs": atomic_write_csv(out / f"{stem}_hubs.csv", self.hub_table()),
            **({"limits": atomic_write_csv(out / f"{stem}_limits.csv", self.limit_table())}
               if self.limits else {}),
        }

    def _texts(self) -> tuple[str, str, str]:
        """The texts :meth:`write` writes as ``<stem>.json``, ``_edges.csv`` and ``_nodes.csv``.

        The big tables come from columns, each formatted once: its text is the CSV's and, for
        the numbers, the JSON's (json writes a float's repr too).
        """
        edge_cols, node_cols = self.edge_columns(), self.node_columns()
        edge_cells = {k: csv_cells(v) for k, v in edge_cols.items()}
        node_cells = {k: csv_cells(v) for k, v in node_cols.items()}
        doc = self._document(_records_json(edge_cols, edge_cells, _JSON_EDGE_KEYS),
                             _records_json(node_cols, node_cells, _JSON_NODE_KEYS),
                             _list_json(edge_cols["truck_flow_veh_h"], edge_cells["truck_flow_veh_h"]),
                             self.to_dict(tables=False))
        return _json_text(doc) + "\n", csv_cells_text(edge_cells), csv_cells_text(node_cells)

    def document_text(self) -> str:
        """The plan document as :meth:`write` writes ``<stem>.json`` (readable by :meth:`read`)."""
        return self._texts()[0]

    def edges_csv_text(self) -> str:
        """The edge table as :meth:`write` writes ``<stem>_edges.csv``."""
        cols = self.edge_columns()
        return csv_cells_text({k: csv_cells(v) for k, v in cols.items()})

    def _write_parquet(self, out: Path, stem: str) -> dict[str, Path]:
        """:meth:`write` with ``format="parquet"``."""
        from . import columnar

        columnar.require_pyarrow()
        sc = self.scenario
        files: dict[str, Path] = {}
        net = sc.network
        edges = {**self.edge_columns(), "class": columnar.dictionary_column(net.edge_class, net.class_names)}
        files["edges"] = columnar.write_table(out / f"{stem}_edges.parquet", edges)
        if sc.is_paper_case:
            nodes = {"node": sc.network.node_ids, "hub": np.arange(sc.network.n_nodes) == sc.hub,
                     "demand_parcels_h": sc.demand_parcels_h, "truck_parcels_h": self.truck_parcels_h,
                     "drone_parcels_h": self.drone_parcels_h, "drone_latency_min": sc.drone_latency_h * MIN_PER_H}
        else:
            rows = self.node_table()
            nodes = {k: [r[k] for r in rows] for k in rows[0]}
        files["nodes"] = columnar.write_table(out / f"{stem}_nodes.parquet", {**nodes, "y_trucks_h": self.y_trucks_h})
        pf = self.path_flows
        if self.paths_decomposed or pf.available:
            ps = pf.paths  # edges as rows of the edge table (a 1M-link grid: 66M of them; no node copy)
            files["paths"] = columnar.write_table(out / f"{stem}_paths.parquet", {
                "path": np.arange(ps.n_paths), "flow_trucks_h": pf.flow_veh_h,
                "from": net.node_ids[net.tail[ps.edges[ps.indptr[:-1]]]], "to": net.node_ids[ps.end_node],
                "edges": columnar.list_column(ps.indptr, ps.edges)})
        doc = self.to_document(arrays=False)
        doc["arrays"] = {"format": "parquet", **{k: p.name for k, p in files.items()},
                         "drone_flow_parcels_h": None if self.drone_flow_parcels_h is None
                         else self.drone_flow_parcels_h.tolist()}
        if "paths" in files:
            doc["arrays"]["cycle_flow_cancelled_veh_h"] = pf.cycle_flow_cancelled_veh_h
            doc["arrays"]["residual_max"] = pf.residual_max
        files["json"] = atomic_write_text(out / f"{stem}.json", _json_text(doc) + "\n")
        files["hubs"] = atomic_write_csv(out / f"{stem}_hubs.csv", self.hub_table())
        if self.limits:
            files["limits"] = atomic_write_csv(out / f"{stem}_limits.csv", self.limit_table())
        return files

    def default_stem(self) -> str:
        """``<scenario>_g<gamma>_<drones|nodrones>``."""
        return f"{self.scenario.name}_g{self.gamma:g}_{'drones' if self.drones else 'nodrones'}"

    @classmethod
    def read(cls, path: str | Path, *, scenario: Scenario | None = None,
             data_dir: str | Path | None = None) -> "Plan":
        """A plan written by :meth:`write`, without re-solving.

        The scenario is loaded again from the source recorded in the file (a built-in
        name or a TOML path; catalogue networks from ``data_dir``) unless ``scenario`` is
        given, and must have the recorded fingerprint. Metrics and verification are
        recomputed from the recorded flows and must match the recorded ones.

        Raises
        ------
        InputError
            Not a plan file of this schema, a scenario that differs from the plan's, or
            flows that do not give the recorded metrics. The message names the file.
        """
        p = Path(path)
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise InputError(f"{p}: cannot read plan JSON ({err})", parameter="path", value=str(p)) from err
        if not isinstance(doc, dict) or doc.get("schema") != PLAN_SCHEMA:
            got = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
            raise InputError(f"{p}: schema is {got!r}, expected {PLAN_SCHEMA!r} (a plan written by "
                             "Plan.write or bimodal solve --out)", parameter="path", value=str(p))
        try:
            return _plan_from_document(doc, p, scenario, data_dir)
        except (KeyError, TypeError, ValueError) as err:
            if isinstance(err, InputError):
                raise
            raise InputError(f"{p}: malformed plan file ({type(err).__name__}: {err})", parameter="path",
                             value=str(p)) from err

    def metrics_dict(self) -> dict[str, float]:
        return asdict(self.metrics)


def _as_list(values: np.ndarray | list) -> list:
    """A column's values as Python objects (an array's ``tolist()``)."""
    return values.tolist() if isinstance(values, np.ndarray) else list(values)


def _records(columns: dict[str, np.ndarray | list], keys: tuple[str, ...]) -> list[dict[str, Any]]:
    """One dict per row of ``columns``, with ``keys`` only."""
    return [dict(zip(keys, row)) for row in zip(*(_as_list(columns[k]) for k in keys))]


class _RawJSON(str):
    """JSON text put into a document as it is by :func:`_json_text` (a long list)."""


def _numeric(values: Any) -> bool:
    return isinstance(values, np.ndarray) and values.dtype.kind in "iuf"


def _json_cells(values: np.ndarray, cells: list[str]) -> list[str]:
    """The CSV text of a numeric column (:func:`~bimodal.fileio.csv_cells`) as JSON numbers."""
    if values.dtype.kind == "f" and not np.isfinite(values).all():
        return [_JSON_NON_FINITE.get(c, c) for c in cells]
    return cells


def _list_json(values: np.ndarray, cells: list[str]) -> Any:
    """A numeric column as a JSON list from its CSV text; short ones as a list (laid out as before)."""
    if not _numeric(values) or len(cells) <= JSON_ONE_LINE_ITEMS:
        return values.tolist()
    return _RawJSON("[" + ", ".join(_json_cells(values, cells)) + "]")


def _records_json(columns: dict[str, Any], cells: dict[str, list[str]], keys: tuple[str, ...]) -> Any:
    """:func:`_records` of ``keys`` as JSON text made from the columns' CSV text (numbers only;
    short or non-numeric tables as the records themselves)."""
    if not all(_numeric(columns[k]) for k in keys) or len(cells[keys[0]]) <= JSON_ONE_LINE_ITEMS:
        return _records(columns, keys)
    # '{"from": {}, "to": {}, ...}' with the braces of the object doubled for str.format
    row = "{{" + ", ".join(f"{json.dumps(k)}: {{}}" for k in keys) + "}}"
    return _RawJSON("[" + ", ".join(map(row.format, *(_json_cells(columns[k], cells[k]) for k in keys))) + "]")


def _json_text(obj: Any, level: int = 0) -> str:
    """``obj`` as ``json.dumps(obj, indent=1)`` lays it out, except that every list of more
    than :data:`JSON_ONE_LINE_ITEMS` items (edges, nodes, flows, paths) is on one line.

    Those lists go through json's C encoder (with ``indent`` CPython encodes in Python,
    about three times slower on a plan of 39,000 edges); the small keys stay one a line.
    ``level`` is the nesting depth of ``obj`` (the indent of its closing bracket).
    """
    if isinstance(obj, _RawJSON):
        return str(obj)
    if _is_long_list(obj):
        return json.dumps(obj)
    if isinstance(obj, dict) and any(map(_holds_long_list, obj.values())):
        pad = " " * (level + 1)
        # json.dumps({k: None})[1:-7] is the key as json writes it ("k")
        items = [f"{pad}{json.dumps({k: None})[1:-7]}: {_json_text(v, level + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * level + "}"
    return json.dumps(obj, indent=1).replace("\n", "\n" + " " * level)  # no raw newline inside a JSON string


def _is_long_list(obj: Any) -> bool:
    return isinstance(obj, _RawJSON) or (isinstance(obj, (list, tuple)) and len(obj) > JSON_ONE_LINE_ITEMS)


def _holds_long_list(obj: Any) -> bool:
    """Whether ``obj`` is a long list or a dict with one somewhere in its values."""
    return _is_long_list(obj) or (isinstance(obj, dict) and any(map(_holds_long_list, obj.values())))


def _parquet_arrays(arrays: dict[str, Any], folder: Path, net, hub: int) -> dict[str, Any]:
    """The flows and paths of a plan written with ``format="parquet"``, as the JSON form has them
    (the paths' edges as a :class:`~bimodal.paths.PathSet`)."""
    from . import columnar

    edges = columnar.read_table(folder / arrays["edges"], ("truck_flow_veh_h",))
    nodes = columnar.read_table(folder / arrays["nodes"], ("y_trucks_h",))
    out: dict[str, Any] = {"x_veh_h": edges["truck_flow_veh_h"], "y_trucks_h": nodes["y_trucks_h"],
                           "drone_flow_parcels_h": arrays.get("drone_flow_parcels_h"), "paths": None}
    if arrays.get("paths"):
        t = columnar.read_table(folder / arrays["paths"], ("flow_trucks_h", "edges"))
        indptr, e = t["edges"]
        end = net.head[e[indptr[1:] - 1]] if indptr.size > 1 else np.zeros(0, np.int64)
        out["paths"] = {"edges": PathSet(int(hub), net.n_nodes, net.n_edges, indptr, e, end),
                        "flow_trucks_h": t["flow_trucks_h"],
                        "cycle_flow_cancelled_veh_h": arrays["cycle_flow_cancelled_veh_h"],
                        "residual_max": arrays["residual_max"]}
    return out


def _plan_from_document(doc: dict[str, Any], p: Path, scenario: Scenario | None,
                        data_dir: str | Path | None) -> Plan:
    rec = doc["scenario"]
    if scenario is None:
        src = str(rec["source"])
        if not src or src.startswith("<"):
            raise InputError(f"{p}: the plan's scenario was not read from a file ({src!r}); pass scenario=",
                             parameter="scenario")
        scenario = load_scenario(src.removeprefix("builtin:"), data_dir=data_dir)
        scenario = scenario.replace(budget_usd_h=float(rec["budget_usd_h"]))
    if scenario_fingerprint(scenario) != rec["fingerprint_sha256"]:
        raise InputError(f"{p}: scenario {scenario.name!r} ({scenario.source}) differs from the one the plan was "
                         "made from (fingerprint mismatch)", parameter="scenario")
    net = scenario.network
    model = LatencyModel.from_dict(doc["latency_model"], source_path=str(p))
    if "arrays" in doc:  # written with format="parquet": the flows and paths are in the tables
        doc = {**doc, **_parquet_arrays(doc["arrays"], p.parent, net, scenario.hub)}
    x = np.asarray(doc["x_veh_h"], dtype=float)
    y = np.asarray(doc["y_trucks_h"], dtype=float)
    if x.shape != (net.n_edges,) or y.shape != (net.n_nodes,):
        raise InputError(f"{p}: {x.size} edge flows and {y.size} node arrivals, expected {net.n_edges} and "
                         f"{net.n_nodes}", parameter="path")
    if doc["paths"] is None:  # solved with decompose="none"
        pf = DeferredPathFlows(Decompose.NONE)
    else:
        e = doc["paths"]["edges"]
        paths = e if isinstance(e, PathSet) else \
            PathSet.from_edge_lists(net, scenario.hub, [list(map(int, r)) for r in e])
        pf = PathFlows(paths=paths, flow_veh_h=np.asarray(doc["paths"]["flow_trucks_h"], dtype=float),
                       cycle_flow_cancelled_veh_h=float(doc["paths"]["cycle_flow_cancelled_veh_h"]),
                       residual_max=float(doc["paths"]["residual_max"]))
    gamma, drones = float(doc["gamma"]), bool(doc["drones"])
    a = doc.get("drone_flow_parcels_h")
    a = None if a is None else np.asarray(a, dtype=float)
    if a is not None and a.shape != (scenario.ops.drone_edges.n_edges,):
        raise InputError(f"{p}: {a.size} drone-edge flows, expected {scenario.ops.drone_edges.n_edges}",
                         parameter="path")
    metrics = compute_metrics(scenario, model.edge_latency(net.class_names, net.edge_class, net.length_km), x, y,
                              gamma=gamma, drone_parcels_h=a)
    for k, v in doc["metrics"].items():
        got = getattr(metrics, k)
        if not np.isclose(got, v, rtol=1e-9, atol=1e-12):
            raise InputError(f"{p}: metric {k} is {v!r} in the file but {got!r} from its flows", parameter="path")
    xs = np.frombuffer(x.tobytes()).copy()
    ys = np.frombuffer(y.tobytes()).copy()
    xs.flags.writeable = ys.flags.writeable = False
    return Plan(
        scenario=scenario, latency_model=model, gamma=gamma, drones=drones, formulation=str(doc["formulation"]),
        n_paths=doc["n_paths"], strategy=str(doc["strategy"]), solver=str(doc["solver"]),
        solver_runs=tuple(SolverRun(**r) for r in doc["solver_runs"]), x_veh_h=xs, y_trucks_h=ys, metrics=metrics,
        path_flows=pf, verification=verify(scenario, drones, x, y, a), qp_objective_h=doc["qp_objective_h"],
        drone_flow_parcels_h=a, limits=tuple(LimitValue(**lv) for lv in doc.get("limits", [])),
        n_variables=int(doc["n_variables"]), build_seconds=float(doc["build_seconds"]),
        solve_seconds=float(doc["solve_seconds"]),
    )
