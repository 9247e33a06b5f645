"""The paper's tables and qualitative claims, judged from the solved studies alone.

:func:`compare_tables` puts every table cell next to the paper's value and
:func:`evaluate_claims` decides each of the paper's qualitative claims from the plans'
metrics and tables; both are pure functions, so a test can feed them doctored plans.
:func:`failure_detail` says in words which numbers make a claim fail.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from ..report import gamma_label
from ..results import Plan
from .studies import METRICS, TABLE_GAMMAS, StudyResult

__all__ = [
    "MONOTONE_RTOL",
    "TableCell",
    "Claim",
    "compare_tables",
    "evaluate_claims",
    "failure_detail",
]


#: "falls"/"rises" claims allow this relative slack between consecutive gammas, so that
#: equal optima (e.g. without drones, where only the routing can change) are not failures
#: because of solver round-off.
MONOTONE_RTOL = 1e-6

#: The example's nodes and road named by the paper's claims (node ids in example.toml).
EXAMPLE_V2, EXAMPLE_V3 = 2, 3


@dataclass(frozen=True)
class TableCell:
    """One number of a paper table, computed here and as printed in the paper."""

    study: str
    gamma: float
    drones: bool
    metric: str            # "societal" or "parcel"
    computed_min: float
    paper_min: float

    @property
    def abs_diff_min(self) -> float:
        """computed - paper, minutes."""
        return self.computed_min - self.paper_min

    @property
    def rel_diff(self) -> float:
        """(computed - paper) / paper."""
        return self.abs_diff_min / self.paper_min

    def to_dict(self) -> dict[str, Any]:
        return {
            "gamma": self.gamma,
            "gamma_label": gamma_label(self.gamma),
            "drones": self.drones,
            "metric": self.metric,
            "computed_min": self.computed_min,
            "paper_min": self.paper_min,
            "abs_diff_min": self.abs_diff_min,
            "rel_diff": self.rel_diff,
        }


def compare_tables(results: Mapping[str, StudyResult]) -> dict[str, tuple[TableCell, ...]]:
    """Study id -> every table cell (gamma x drones x metric) next to the paper's value."""
    out = {}
    for sid, r in results.items():
        cells = r.cells()
        rows = []
        for g in TABLE_GAMMAS:
            for d in (False, True):
                for i, metric in enumerate(METRICS):
                    rows.append(TableCell(sid, g, d, metric, float(cells[(g, d)][i]), float(r.study.paper[(g, d)][i])))
        out[sid] = tuple(rows)
    return out


@dataclass(frozen=True)
class Claim:
    """One of the paper's qualitative claims, decided from the results.

    Attributes
    ----------
    id, text
        Identifier and the claim in words.
    study
        The study it is evaluated on.
    holds
        Whether the results satisfy it.
    evidence
        The numbers that decided it (and the tolerances used).
    """

    id: str
    text: str
    study: str
    holds: bool
    evidence: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "text": self.text, "study": self.study, "holds": bool(self.holds),
                "evidence": _jsonable(self.evidence)}


def _drones_lower_both(r: StudyResult) -> Claim:
    """Drones lower both societal and parcel latency at every table gamma (strictly)."""
    cells = r.cells()
    per_gamma = []
    ok = True
    for g in TABLE_GAMMAS:
        (s0, p0), (s1, p1) = cells[(g, False)], cells[(g, True)]
        holds = s1 < s0 and p1 < p0
        ok &= holds
        per_gamma.append({"gamma": g, "societal_min": {"without": s0, "with": s1},
                          "parcel_min": {"without": p0, "with": p1}, "holds": holds})
    return Claim(f"{r.study.id}:drones-lower-both-latencies",
                 "drones lower both societal and parcel latency at every gamma (0, 1/2, 1)",
                 r.study.id, ok, {"per_gamma": per_gamma, "comparison": "strict: with < without"})


def _monotone(r: StudyResult, metric: str, drones: bool) -> Claim:
    """Parcel latency falls, or societal latency rises, over the table gammas (within :data:`MONOTONE_RTOL`)."""
    cells = r.cells()
    i = METRICS.index(metric)
    vals = [cells[(g, drones)][i] for g in TABLE_GAMMAS]
    if metric == "parcel":  # non-increasing in gamma
        steps = [b <= a * (1 + MONOTONE_RTOL) for a, b in zip(vals, vals[1:])]
        verb, rule = "falls", "L(next gamma) <= L(gamma) * (1 + rtol)"
    else:                   # non-decreasing in gamma
        steps = [b >= a * (1 - MONOTONE_RTOL) for a, b in zip(vals, vals[1:])]
        verb, rule = "rises", "LS(next gamma) >= LS(gamma) * (1 - rtol)"
    # the same test over the whole sweep, reported but not deciding (the tables are the claim)
    sweep = sorted((p for p in r.plans if p.drones == drones), key=lambda p: p.gamma)
    sv = [getattr(p.metrics, f"{metric}_latency_min") for p in sweep]
    if metric == "parcel":
        sweep_ok = all(b <= a * (1 + MONOTONE_RTOL) for a, b in zip(sv, sv[1:]))
    else:
        sweep_ok = all(b >= a * (1 - MONOTONE_RTOL) for a, b in zip(sv, sv[1:]))
    tag = "with-drones" if drones else "without-drones"
    return Claim(
        f"{r.study.id}:{metric}-latency-{verb}-with-gamma:{tag}",
        f"{metric} latency {verb} as gamma grows (0, 1/2, 1), {'with' if drones else 'without'} drones",
        r.study.id, all(steps),
        {"gammas": list(TABLE_GAMMAS), f"{metric}_min": vals, "rule": rule, "rtol": MONOTONE_RTOL,
         "steps_hold": steps, "over_whole_sweep": {"gammas": [p.gamma for p in sweep], f"{metric}_min": sv,
                                                   "holds": sweep_ok}},
    )


def _example_node_edge(plan: Plan, node_a: int, node_b: int) -> tuple[dict, dict, dict]:
    """The node-table rows of ``node_a`` and ``node_b`` and the edge-table row of the road between them."""
    nodes = {row["node"]: row for row in plan.node_table()}
    edge = next((row for row in plan.edge_table() if row["from"] == node_a and row["to"] == node_b), None)
    if edge is None:
        raise InputError(f"study example: the scenario has no road v{node_a} -> v{node_b}, which the paper's claims name")
    return nodes[node_a], nodes[node_b], edge


def _example_claim(r: StudyResult, gamma: float) -> Claim:
    """The example's claim at gamma 0 (drones to v3, no trucks on v2 -> v3) or 1 (drones to v2, trucks on v2 -> v3)."""
    plan = r.plan(gamma, True)
    v2, v3, e23 = _example_node_edge(plan, EXAMPLE_V2, EXAMPLE_V3)
    # "zero" is the planner's verification tolerance (trucks/h; times m in parcels/h)
    tol_trucks = float(plan.verification.tolerance)
    tol_parcels = tol_trucks * plan.scenario.parcels_per_truck
    d2, d3, x23 = v2["drone_parcels_h"], v3["drone_parcels_h"], e23["truck_flow_veh_h"]
    if gamma == 0.0:
        cid, text = "example:gamma0-drones-to-v3", ("with drones, gamma = 0 sends the drones to v3 (the farthest node) "
                                                   "and keeps trucks off the road v2 -> v3")
        checks = {"drones_at_v3": d3 > tol_parcels, "no_drones_at_v2": d2 <= tol_parcels,
                  "no_trucks_on_v2_v3": x23 <= tol_trucks}
    else:
        cid, text = "example:gamma1-drones-to-v2", ("with drones, gamma = 1 sends the drones to v2 and lets trucks "
                                                   "deliver to v3 over the road v2 -> v3")
        checks = {"drones_at_v2": d2 > tol_parcels, "no_drones_at_v3": d3 <= tol_parcels,
                  "trucks_on_v2_v3": x23 > tol_trucks}
    return Claim(cid, text, r.study.id, all(checks.values()), {
        "gamma": gamma, "drone_parcels_h": {"v1": _drones_at(plan, 1), "v2": d2, "v3": d3},
        "truck_flow_v2_v3_veh_h": x23, "checks": checks,
        "zero_tolerance": {"parcels_h": tol_parcels, "trucks_h": tol_trucks},
    })


def _drones_at(plan: Plan, node: int) -> float | None:
    """Drone parcels/h delivered at ``node`` (None if the node is not in the table)."""
    for row in plan.node_table():
        if row["node"] == node:
            return row["drone_parcels_h"]
    return None


def evaluate_claims(results: Mapping[str, StudyResult]) -> list[Claim]:
    """The paper's qualitative claims, each decided from the plans' metrics and tables.

    Per study: drones lower both latencies at every gamma; parcel latency falls and
    societal latency rises as gamma grows (per drone setting, within :data:`MONOTONE_RTOL`).
    For the example (study id ``example``): gamma = 0 sends the drones to v3 and keeps trucks
    off v2 -> v3; gamma = 1 sends them to v2 and uses v2 -> v3.
    """
    claims: list[Claim] = []
    for sid, r in results.items():
        claims.append(_drones_lower_both(r))
        for drones in (False, True):
            claims.append(_monotone(r, "parcel", drones))
            claims.append(_monotone(r, "societal", drones))
        if sid == "example":
            claims.append(_example_claim(r, 0.0))
            claims.append(_example_claim(r, 1.0))
    return claims


def failure_detail(claim: Mapping[str, Any], doc: Mapping[str, Any]) -> str:
    """The numbers that make a claim fail, in words (from its ``evidence``)."""
    ev = claim["evidence"]
    cid = claim["id"]
    if "drones-lower-both" in cid:
        share = {(t["gamma"], t["drones"]): t["drone_share"] for t in doc.get("tradeoff", {}).get(claim["study"], [])}
        bits = []
        for row in ev["per_gamma"]:
            if row["holds"]:
                continue
            for m in METRICS:
                w, wo = row[f"{m}_min"]["with"], row[f"{m}_min"]["without"]
                if not w < wo:
                    sh = share.get((row["gamma"], True))
                    why = ""
                    if row["gamma"] == 0.0 and m == "parcel":
                        why = ("; at gamma = 0 only societal latency is minimised, so drones go wherever they "
                               "relieve the roads most, however long their flights")
                    elif row["gamma"] == 1.0 and m == "societal":
                        why = "; at gamma = 1 only parcel latency is minimised"
                    bits.append(f"gamma = {gamma_label(row['gamma'])}: {m} latency {w:.2f} min with drones vs "
                                f"{wo:.2f} without" + ("" if sh is None else f", drones carrying {100 * sh:.0f} %")
                                + why)
        return "; ".join(bits)
    if "-with-gamma" in cid:
        key = next(k for k in ev if k.endswith("_min") and k != "over_whole_sweep")
        vals = ", ".join(f"{gamma_label(g)}: {v:.4f}" for g, v in zip(ev["gammas"], ev[key]))
        return f"{key.replace('_min', ' latency').replace('_', ' ')} by gamma, min: {vals}"
    if cid.startswith("example:gamma"):
        dp = ev["drone_parcels_h"]
        drones = ", ".join(f"{k} {v:,.0f}" for k, v in dp.items() if v is not None)
        return (f"drone parcels/h at {drones}; trucks on v2 -> v3 {ev['truck_flow_v2_v3_veh_h']:.2f} veh/h; "
                f"checks {', '.join(k for k, v in ev['checks'].items() if not v)} fail")
    return ""


def _jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars, tuples and paths made JSON types (non-finite floats -> None)."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj
