"""Reproduce the paper: Tables III and IV, its qualitative claims, and its figures.

:func:`reproduce` is ``bimodal reproduce [--out DIR]``. It is three separate steps:

1. :func:`run_studies` solves the paper's two studies (SPEC section 7) with a latency model
   (by default the package's own SUMO calibration): the example network (Table III) and
   Sioux Falls (Table IV) under both edge-length readings, each over a gamma sweep that
   contains the tables' gammas 0, 1/2 and 1, without and with drones.
2. :func:`compare_tables` puts every table cell next to the paper's value and
   :func:`evaluate_claims` decides each of the paper's qualitative claims from the plans'
   metrics and tables alone (pure functions: a test can feed them doctored plans).
3. :func:`write_reproduction` writes ``reproduction.json``, ``table3.csv``, ``table4.csv``
   (and ``table4_length_column.csv``), ``report.md`` and the figures into a temporary
   folder next to DIR and renames it into place, so that a failed run leaves DIR as it was.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .errors import InputError
from .latency import DEFAULT_MODEL_RESOURCE, LatencyModel, default_latency_model
from .report import gamma_label, grid_cells, latency_model_summary, paper_table
from .results import Plan

__all__ = [
    "PAPER_TABLE_III",
    "PAPER_TABLE_IV",
    "TABLE_GAMMAS",
    "MONOTONE_RTOL",
    "STUDIES",
    "Study",
    "StudyResult",
    "TableCell",
    "Claim",
    "Reproduction",
    "run_studies",
    "compare_tables",
    "evaluate_claims",
    "write_reproduction",
    "reproduce",
    "FIGURE_SIZES_PX",
    "readme_section",
    "failure_detail",
    "write_docs",
]

SCHEMA = "bimodal.reproduction/1"

#: Paper Table III (example network): (gamma, drones) -> (societal, parcel) latency, min.
PAPER_TABLE_III: dict[tuple[float, bool], tuple[float, float]] = {
    (0.0, False): (1.98, 2.29),
    (0.0, True): (1.86, 2.02),
    (0.5, False): (1.98, 1.81),
    (0.5, True): (1.89, 1.70),
    (1.0, False): (1.98, 1.63),
    (1.0, True): (1.93, 1.38),
}

#: Paper Table IV (Sioux Falls): (gamma, drones) -> (societal, parcel) latency, min.
PAPER_TABLE_IV: dict[tuple[float, bool], tuple[float, float]] = {
    (0.0, False): (9.33, 10.97),
    (0.0, True): (8.70, 7.79),
    (0.5, False): (9.39, 8.94),
    (0.5, True): (8.82, 7.33),
    (1.0, False): (9.51, 8.29),
    (1.0, True): (9.00, 7.20),
}

TABLE_GAMMAS: tuple[float, ...] = (0.0, 0.5, 1.0)

#: "falls"/"rises" claims allow this relative slack between consecutive gammas, so that
#: equal optima (e.g. without drones, where only the routing can change) are not failures
#: because of solver round-off.
MONOTONE_RTOL = 1e-6

#: The example's nodes and road named by the paper's claims (node ids in example.toml).
EXAMPLE_V2, EXAMPLE_V3 = 2, 3

METRICS = ("societal", "parcel")

#: Pixel size (width, height) of each figure this module draws (copied calibration
#: figures keep their own size).
FIGURE_SIZES_PX: dict[str, tuple[int, int]] = {
    "example_setup": (640, 840),
    "example_solution": (640, 840),
    "sioux_network": (640, 720),
    "sioux_solutions": (1200, 1120),
    "tradeoff": (640, 480),
    "calibration": (640, 480),
}


# ---------------------------------------------------------------------------------- studies
@dataclass(frozen=True)
class Study:
    """One of the paper's studies: a built-in scenario and the paper table it reproduces."""

    id: str
    scenario: str
    table: str                      # "III" or "IV"
    paper: Mapping[tuple[float, bool], tuple[float, float]]
    edge_length_reading: str
    main: bool                      # the main result for its table
    title: str


STUDIES: tuple[Study, ...] = (
    Study("example", "example", "III", PAPER_TABLE_III, "stated lengths (2 km three-lane, 0.5 km two-lane)",
          True, "Example network (paper Table III)"),
    Study("sioux-falls", "sioux-falls", "IV", PAPER_TABLE_IV, "great-circle distance between node coordinates",
          True, "Sioux Falls, great-circle edge lengths (paper Table IV, main reading)"),
    Study("sioux-falls-length-column", "sioux-falls-length-column", "IV", PAPER_TABLE_IV,
          "TNTP length column taken as miles", False,
          "Sioux Falls, TNTP length column as miles (paper Table IV, second reading)"),
)


@dataclass(frozen=True, eq=False)
class StudyResult:
    """The solved plans of one study: every gamma of the sweep, without and with drones."""

    study: Study
    plans: tuple[Plan, ...]
    seconds: float = 0.0

    @property
    def scenario(self):
        return self.plans[0].scenario

    @property
    def gammas(self) -> tuple[float, ...]:
        return tuple(sorted({p.gamma for p in self.plans}))

    def plan(self, gamma: float, drones: bool) -> Plan:
        """The plan at ``gamma`` (to 1e-12) with or without drones."""
        for p in self.plans:
            if p.drones == drones and abs(p.gamma - gamma) <= 1e-12:
                return p
        raise KeyError(f"study {self.study.id!r}: no plan at gamma={gamma:g}, drones={drones}")

    def table_plans(self) -> list[Plan]:
        return [self.plan(g, d) for g in TABLE_GAMMAS for d in (False, True)]

    def cells(self) -> dict[tuple[float, bool], tuple[float, float]]:
        """(gamma, drones) -> (societal, parcel) latency in minutes at the table gammas."""
        return grid_cells(self.table_plans())


def sweep_gammas(points: int) -> tuple[float, ...]:
    """``points`` gammas evenly spaced over [0, 1], plus the tables' 0, 1/2 and 1."""
    if not isinstance(points, int) or isinstance(points, bool) or points < 2:
        raise InputError(f"sweep_points is {points!r}, expected an integer >= 2")
    gs = {i / (points - 1) for i in range(points)} | set(TABLE_GAMMAS)
    return tuple(sorted(gs))


def run_studies(
    latency_model: LatencyModel,
    *,
    data_dir: str | Path | None = None,
    solver: str = "clarabel",
    sweep_points: int = 11,
    progress: Callable[[str], Any] | None = None,
    studies: Sequence[Study] = STUDIES,
) -> dict[str, StudyResult]:
    """Solve every study over the gamma sweep, without and with drones.

    Parameters
    ----------
    latency_model
        The edge latency weights.
    data_dir
        Folder laid out like the TransportationNetworks repository (default: ``BIMODAL_DATA``,
        the cache, download).
    solver
        QP backend.
    sweep_points
        Gammas evenly spaced over [0, 1] for the trade-off curves (0, 1/2, 1 always added).
    progress
        Called with one line per study.
    """
    from .planner import run_grid
    from .scenario import load_scenario

    gammas = sweep_gammas(sweep_points)
    out: dict[str, StudyResult] = {}
    for st in studies:
        t0 = time.perf_counter()
        sc = load_scenario(st.scenario, data_dir=data_dir)
        plans = run_grid(sc, latency_model, gammas=gammas, drones=(False, True), solver=solver)
        res = StudyResult(study=st, plans=tuple(plans), seconds=time.perf_counter() - t0)
        out[st.id] = res
        if progress is not None:
            n_paths = plans[0].problem.n_paths
            progress(
                f"{st.id}: solved {len(plans)} plans ({len(gammas)} gammas x without/with drones"
                + (f", {n_paths:,} paths" if n_paths is not None else "")
                + f") in {res.seconds:.1f} s"
            )
    return out


# ---------------------------------------------------------------------------------- tables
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


# ---------------------------------------------------------------------------------- claims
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
    nodes = {row["node"]: row for row in plan.node_table()}
    edge = next((row for row in plan.edge_table() if row["from"] == node_a and row["to"] == node_b), None)
    if edge is None:
        raise InputError(f"study example: the scenario has no road v{node_a} -> v{node_b}, which the paper's claims name")
    return nodes[node_a], nodes[node_b], edge


def _example_claim(r: StudyResult, gamma: float) -> Claim:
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


# ---------------------------------------------------------------------------------- output
@dataclass(frozen=True, eq=False)
class Reproduction:
    """What :func:`reproduce` computed and wrote.

    Attributes
    ----------
    out_dir
        The folder written.
    tables
        Study id -> the table cells next to the paper's.
    claims
        The paper's claims with ``holds``.
    files
        Output name (``reproduction.json``, ``table3.csv``, figure names ...) -> path.
    results
        The solved studies.
    document
        The ``reproduction.json`` document.
    """

    out_dir: Path
    tables: Mapping[str, tuple[TableCell, ...]]
    claims: tuple[Claim, ...]
    files: Mapping[str, Path]
    results: Mapping[str, StudyResult] = field(repr=False)
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @property
    def all_claims_hold(self) -> bool:
        return all(c.holds for c in self.claims)

    def summary(self) -> str:
        """The tables side by side with the paper's, and the claims (what the CLI prints)."""
        return summary_text(self.results, self.claims)


def summary_text(results: Mapping[str, StudyResult], claims: Sequence[Claim]) -> str:
    parts = []
    for sid, r in results.items():
        parts.append(paper_table(r.table_plans(), reference=dict(r.study.paper),
                                 title=f"Table {r.study.table}: {r.study.title}"))
    lines = [f"  [{'holds' if c.holds else 'FAILS'}] {c.study}: {c.text}" for c in claims]
    n_ok = sum(c.holds for c in claims)
    parts.append(f"Claims: {n_ok} of {len(claims)} hold\n" + "\n".join(lines))
    return "\n\n".join(parts)


def _jsonable(obj: Any) -> Any:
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


def _git_commit() -> str | None:
    """Short commit of the checkout the package runs from, if it is one (else None)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=10, check=False)
        if out.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10, check=False)
        return out.stdout.strip() + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def _model_info(model: LatencyModel, is_default: bool) -> dict[str, Any]:
    return {
        "source_path": model.source_path,
        "is_package_default": is_default,
        "calibrated": model.is_calibrated,
        "classes": latency_model_summary(model),
        "classes_s": {n: {"length_km": c.length_km, "w0_s": c.w[0] * 3600, "w1_s_per_veh_h": c.w[1] * 3600,
                          "w2_s_per_veh_h": c.w[2] * 3600,
                          "r2": c.fit.get("r2"), "rmse_s": None if c.fit.get("rmse_h") is None else c.fit["rmse_h"] * 3600}
                      for n, c in model.classes.items()},
        "fit_domain": {n: None if c.domain is None else dataclasses.asdict(c.domain) for n, c in model.classes.items()},
        "provenance": dict(model.provenance),
    }


def _table_csv(result: StudyResult) -> str:
    """The paper's layout: one row per gamma; without / with drones x societal / parcel, and
    the paper's values in the same order."""
    cells = result.cells()
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = [f"{'with' if d else 'without'}_drones_{m}_min" for d in (False, True) for m in METRICS]
    w.writerow(["gamma"] + cols + [f"paper_{c}" for c in cols])
    for g in TABLE_GAMMAS:
        here = [f"{cells[(g, d)][i]:.6f}" for d in (False, True) for i in range(2)]
        paper = [f"{result.study.paper[(g, d)][i]:.2f}" for d in (False, True) for i in range(2)]
        w.writerow([gamma_label(g)] + here + paper)
    return buf.getvalue()


def _md_table(cells: Sequence[Mapping[str, Any]]) -> str:
    """Markdown: the table as computed next to the paper's, then the differences. ``cells``
    are the ``reproduction.json`` cell entries (gamma, drones, metric, computed_min, paper_min)."""
    by = {(float(c["gamma"]), bool(c["drones"]), c["metric"]): c for c in cells}
    head = ("| gamma | without drones (here) | without drones (paper) | with drones (here) | with drones (paper) |\n"
            "|---|---|---|---|---|")
    rows = []
    for g in TABLE_GAMMAS:
        c = [f"gamma = {gamma_label(g)}"]
        for d in (False, True):
            s_, p_ = by[(g, d, "societal")], by[(g, d, "parcel")]
            c += [f"{s_['computed_min']:.2f}, {p_['computed_min']:.2f}", f"{s_['paper_min']:.2f}, {p_['paper_min']:.2f}"]
        rows.append("| " + " | ".join(c) + " |")
    diff_head = ("| gamma | without drones: societal | parcel | with drones: societal | parcel |\n"
                 "|---|---|---|---|---|")
    drows = []
    for g in TABLE_GAMMAS:
        c = [f"gamma = {gamma_label(g)}"]
        for d in (False, True):
            for m in METRICS:
                x = by[(g, d, m)]
                a = x["computed_min"] - x["paper_min"]
                c.append(f"{a:+.2f} ({100 * a / x['paper_min']:+.0f} %)")
        drows.append("| " + " | ".join(c) + " |")
    return ("(societal, parcel) latency in minutes\n\n" + head + "\n" + "\n".join(rows)
            + "\n\nDifference here - paper, minutes (relative)\n\n" + diff_head + "\n" + "\n".join(drows))


DIFFERENCES_MD = """\
- **Latency weights.** The paper's fitted weights are not published; these numbers use the
  package's own SUMO calibration (provenance above), so absolute latencies differ. The
  claims (orderings) are what is reproduced; every cell's distance to the paper is listed.
- **Q is not diagonal in path space.** The paper states that Q is diagonal over paths; it is
  diagonal over edges only (paths that share an edge couple). The exact QP is solved here
  (SPEC section 5), so results are the true optima of the stated model.
- **Edge lengths of Sioux Falls are ambiguous.** "The physical distances between the nodes
  each edge connects" is read as the great-circle distance between node coordinates (main
  result); the TNTP length column taken as miles is reported as the second reading.
- **The example network is designed here.** Its figure is not in the paper's source; the
  design (nodes, coordinates, classes, nominal flows, demands, budget) and its reasons are
  documented in `src/bimodal/scenarios/example.toml`.
- **Ties at gamma = 0.** The societal optimum can be a face; the least parcel latency on it
  is reported (SPEC section 5). The paper does not say which point it reports.
"""


def _ood_note(tables: Mapping[str, Any], study: str, fit_domain: Mapping[str, Any] | None = None) -> str:
    """One line naming the table runs whose flows leave the latency fit's domain, or ''."""
    if fit_domain is not None and not any(fit_domain.values()):
        return "The latency model records no fit domain, so extrapolation is not checked."
    entry = next((t for t in tables.values() if t["study"] == study), None)
    if entry is None:
        return ""
    bad = {k: v for k, v in entry.get("edges_outside_fit_domain", {}).items() if v}
    if not bad:
        return "All edge flows of these runs are inside the latency fit's domain."
    runs = ", ".join(f"{k.replace(',', ' ')}: {v}" for k, v in bad.items())
    return f"Edges whose flows leave the latency fit's domain (the plan extrapolates the fit there): {runs}."


def _report_md(doc: Mapping[str, Any], results: Mapping[str, StudyResult], claims: Sequence[Claim],
               figures: Sequence[Mapping[str, Any]]) -> str:
    lm = doc["latency_model"]
    prov = lm["provenance"]
    out = [
        "# Reproduction of the paper's Tables III and IV",
        "",
        f"- created: {doc['created_utc']}, bimodal {doc['bimodal_version']}, commit {doc['git_commit'] or 'unknown'}",
        f"- latency model: {lm['source_path'] or 'in memory'} (source: {prov.get('source', 'unknown')}"
        + (f", {prov.get('command')}" if prov.get("command") else "")
        + (f", created {prov.get('created_utc')}" if prov.get("created_utc") else "") + ")"
        + ("" if lm["calibrated"] else " -- **not a SUMO calibration**"),
        f"- solver: {doc['solver']}; gamma sweep: {len(doc['sweep_gammas'])} values over [0, 1]",
        "",
        "Latency weights (seconds, per the class's reference road):",
        "",
        "| class | road km | w0 s | w1 s per truck/h | w2 s per veh/h | R^2 | RMSE s |",
        "|---|---|---|---|---|---|---|",
    ]
    for n, c in lm["classes_s"].items():
        r2 = "-" if c["r2"] is None else f"{c['r2']:.3f}"
        rm = "-" if c["rmse_s"] is None else f"{c['rmse_s']:.2f}"
        out.append(f"| {n} | {c['length_km']:g} | {c['w0_s']:.3f} | {c['w1_s_per_veh_h']:.4g} | "
                   f"{c['w2_s_per_veh_h']:.4g} | {r2} | {rm} |")
    sp = _speeds_line(doc)
    if sp:
        out += ["", sp]
    for sid, r in results.items():
        out += ["", f"## Table {r.study.table}: {r.study.title}", "",
                f"Edge lengths: {r.study.edge_length_reading}." + ("" if r.study.main else " (Second reading.)"), "",
                _md_table([c.to_dict() for c in compare_tables({sid: r})[sid]])]
        ood = _ood_note(doc["tables"], sid, lm.get("fit_domain"))
        if ood:
            out += ["", ood]
    n_ok = sum(c.holds for c in claims)
    out += ["", f"## The paper's claims: {n_ok} of {len(claims)} hold", ""]
    for c in claims:
        out.append(f"- {'**holds**' if c.holds else '**does not hold**'} ({c.study}) {c.text} `{c.id}`")
        if not c.holds:
            out.append(f"  ({failure_detail(_jsonable(c.to_dict()), doc)})")
    out += ["", "## What differs from the paper, and why", "", DIFFERENCES_MD, "## Figures", ""]
    for f in figures:
        out += [f"### {f['caption']}", "", f"![{f['caption']}]({f['file']})", ""]
    return "\n".join(out) + "\n"


def _package_figures() -> list[Any]:
    """The calibration figures shipped next to the default model (``bimodal/data/figures``)."""
    ref = resources.files("bimodal") / "data" / "figures"
    if not ref.is_dir():
        return []
    return sorted((f for f in ref.iterdir() if f.name.endswith(".png")), key=lambda f: f.name)


def _calibration_figures(model: LatencyModel, is_default: bool, out: Path) -> tuple[list[dict[str, Any]], str]:
    """Copy the shipped calibration figures (default model) or redraw them from the model's
    stored fit points; returns the figure entries and how they were made."""
    from .plotting import figure_size_px, plot_calibration_points, save_figure_exact

    entries: list[dict[str, Any]] = []
    shipped = _package_figures() if is_default else []
    if shipped:
        for ref in shipped:
            dest = out / "calibration" / ref.name
            dest.parent.mkdir(parents=True, exist_ok=True)
            with resources.as_file(ref) as src:
                shutil.copyfile(src, dest)
            entries.append({"file": f"calibration/{ref.name}", "kind": "calibration",
                            "caption": f"SUMO calibration of the default model: {ref.name[:-4].replace('_', ' ')}",
                            "width_px": None, "height_px": None})
        return entries, "copied from bimodal/data/figures (made by the calibration run)"
    doc = model.to_dict().get("classes", {})
    redrawn = False
    for name, c in doc.items():
        res = (c.get("fit") or {}).get("residuals") if isinstance(c, Mapping) else None
        if not (isinstance(res, Mapping) and res.get("residual_h")):
            continue
        for kind, cap in (("latency", "SUMO latency vs total flow per truck ratio, with the fitted plane"),
                          ("residuals", "residuals of the fitted plane")):
            fig = plot_calibration_points(name, c, kind=kind)
            fn = f"calibration_{kind}_{name}.png"
            save_figure_exact(fig, out / fn)
            w, h = figure_size_px(fig)
            entries.append({"file": fn, "kind": "calibration", "caption": f"{name}: {cap}", "width_px": w,
                            "height_px": h})
            redrawn = True
    if redrawn:
        return entries, "redrawn from the fit points stored in the latency model"
    return entries, "none: the latency model carries no calibration figures or fit points"


def _draw_figures(results: Mapping[str, StudyResult], out: Path) -> list[dict[str, Any]]:
    from . import plotting as pl

    entries: list[dict[str, Any]] = []

    def save(fig, name: str, caption: str, kind: str) -> None:
        pl.save_figure_exact(fig, out / name)
        w, h = pl.figure_size_px(fig)
        entries.append({"file": name, "kind": kind, "caption": caption, "width_px": w, "height_px": h})

    if "example" in results:
        r = results["example"]
        save(pl.plot_example_setup(r.scenario), "example_setup.png",
             "Example network set-up (paper Fig. toy_setup): demands on the aerial edges, nominal flows on the "
             "road edges, road class by line width", "example_setup")
        for g in (0.0, 1.0):
            save(pl.plot_example_solution(r.plan(g, True)), f"example_solution_gamma{g:g}.png",
                 f"Example network solution at gamma = {g:g}, with drones (paper Fig. toy_sol): drone flows on "
                 "the aerial edges, truck flows on the road edges", "example_solution")
    for sid in ("sioux-falls", "sioux-falls-length-column"):
        if sid not in results:
            continue
        r = results[sid]
        if sid == "sioux-falls":
            save(pl.plot_hub_network(r.scenario), "sioux_falls_network.png",
                 "The Sioux Falls network with its hub, node 10 (paper Fig. sioux)", "sioux_network")
        plans = [r.plan(g, d) for g in (0.0, 1.0) for d in (False, True)]
        save(pl.plot_plan_grid(plans, title=r.study.title), f"{sid}_solutions.png",
             f"{r.study.title}: solutions without and with drones at gamma = 0 and 1 (edge colour: % latency "
             "increase over no trucks; node colour: share delivered by truck)", "sioux_solutions")
    for sid, r in results.items():
        save(pl.plot_tradeoff(r.plans, title=r.study.title),
             f"tradeoff_{sid}.png", f"{r.study.title}: trade-off curve over gamma, without and with drones",
             "tradeoff")
    return entries


def _is_default_model(model: LatencyModel) -> bool:
    ref = resources.files("bimodal") / "data" / DEFAULT_MODEL_RESOURCE
    if not ref.is_file() or model.source_path is None:
        return False
    with resources.as_file(ref) as p:
        return Path(model.source_path).resolve() == Path(p).resolve()


def _build_document(results, tables, claims, model, solver, is_default) -> dict[str, Any]:
    from . import __version__

    def table_entry(sid: str) -> dict[str, Any]:
        r = results[sid]
        cells = tables[sid]
        return {
            "paper_table": r.study.table,
            "study": sid,
            "title": r.study.title,
            "scenario": r.scenario.name,
            "scenario_source": r.scenario.source,
            "edge_length_reading": r.study.edge_length_reading,
            "main": r.study.main,
            "n_paths": r.plans[0].problem.n_paths,
            "cells": [c.to_dict() for c in cells],
            "max_abs_diff_min": max(abs(c.abs_diff_min) for c in cells),
            "max_rel_diff": max(abs(c.rel_diff) for c in cells),
            "edges_outside_fit_domain": {f"gamma={gamma_label(p.gamma)},drones={p.drones}": int(len(p.out_of_domain_edges()))
                                         for p in r.table_plans()},
        }

    tab = {}
    names = {"example": "table3", "sioux-falls": "table4", "sioux-falls-length-column": "table4_length_column"}
    for sid in results:
        tab[names.get(sid, sid)] = table_entry(sid)
    return {
        "schema": SCHEMA,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "bimodal_version": __version__,
        "git_commit": _git_commit(),
        "solver": solver,
        "sweep_gammas": list(next(iter(results.values())).gammas) if results else [],
        "drone_speed_km_h": {sid: r.scenario.drone_speed_km_h for sid, r in results.items()},
        "units": {"latency": "minutes", "rel_diff": "(computed - paper) / paper"},
        "latency_model": _model_info(model, is_default),
        "tables": tab,
        "claims": [c.to_dict() for c in claims],
        "claim_tolerances": {
            "monotone_rtol": MONOTONE_RTOL,
            "drones_lower": "strict inequality",
            "example_zero": "the planner's verification tolerance (trucks/h, times m for parcels/h), "
                            "given per claim in evidence.zero_tolerance",
        },
        "all_claims_hold": all(c.holds for c in claims),
        "tradeoff": {sid: [{"gamma": p.gamma, "drones": p.drones, "societal_min": p.metrics.societal_latency_min,
                            "parcel_min": p.metrics.parcel_latency_min, "drone_share": p.metrics.drone_share}
                           for p in sorted(r.plans, key=lambda p: (p.drones, p.gamma))]
                     for sid, r in results.items()},
    }


def _prepare_target(out: Path) -> None:
    """Refuse to replace anything that is not a previous reproduction (or empty)."""
    if out.exists() or out.is_symlink():
        if not out.is_dir() or out.is_symlink():
            raise InputError(f"{out}: exists and is not a folder; choose another --out")
        if any(out.iterdir()) and not (out / "reproduction.json").is_file():
            raise InputError(f"{out}: folder exists, is not empty and holds no reproduction.json; "
                             "refusing to replace it (choose another --out)")


def _publish_permissions(folder: Path) -> None:
    """Temporary files and folders are private (0600/0700); give the output the usual
    permissions under the process umask."""
    umask = os.umask(0)
    os.umask(umask)
    folder.chmod(0o777 & ~umask)
    for p in folder.rglob("*"):
        p.chmod((0o777 if p.is_dir() else 0o666) & ~umask)


def _swap_into_place(tmp: Path, out: Path) -> None:
    """Rename the finished folder ``tmp`` to ``out``, replacing an existing ``out``."""
    if not out.exists():
        os.replace(tmp, out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    old.rmdir()
    os.replace(out, old)
    try:
        os.replace(tmp, out)
    except BaseException:
        os.replace(old, out)  # put the previous reproduction back
        raise
    shutil.rmtree(old, ignore_errors=True)


def write_reproduction(
    results: Mapping[str, StudyResult],
    claims: Sequence[Claim],
    out_dir: str | Path,
    *,
    latency_model: LatencyModel,
    solver: str = "clarabel",
    is_default_model: bool | None = None,
) -> Reproduction:
    """Write every output into a temporary folder next to ``out_dir``, then rename it into place.

    A failure at any point removes the temporary folder and leaves ``out_dir`` as it was.
    An existing ``out_dir`` is replaced only if it is empty or holds a previous reproduction.
    """
    out = Path(out_dir).absolute()
    _prepare_target(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    is_default = _is_default_model(latency_model) if is_default_model is None else is_default_model
    tables = compare_tables(results)
    doc = _build_document(results, tables, claims, latency_model, solver, is_default)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        figures = _draw_figures(results, tmp)
        cal, how = _calibration_figures(latency_model, is_default, tmp)
        figures += cal
        doc["figures"] = figures
        doc["calibration_figures"] = how
        names = {"example": "table3.csv", "sioux-falls": "table4.csv",
                 "sioux-falls-length-column": "table4_length_column.csv"}
        files = {}
        for sid, r in results.items():
            fn = names.get(sid, f"table_{sid}.csv")
            (tmp / fn).write_text(_table_csv(r), encoding="utf-8")
            files[fn] = fn
        (tmp / "report.md").write_text(_report_md(doc, results, claims, figures), encoding="utf-8")
        files["report.md"] = "report.md"
        for f in figures:
            files[f["file"]] = f["file"]
        doc["files"] = sorted(files) + ["reproduction.json"]
        (tmp / "reproduction.json").write_text(json.dumps(_jsonable(doc), indent=2) + "\n", encoding="utf-8")
        files["reproduction.json"] = "reproduction.json"
        _publish_permissions(tmp)
        _swap_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return Reproduction(out_dir=out, tables=tables, claims=tuple(claims),
                        files={k: out / v for k, v in files.items()}, results=dict(results), document=doc)


def reproduce(
    out_dir: str | Path,
    *,
    latency_model: LatencyModel | None = None,
    data_dir: str | Path | None = None,
    solver: str = "clarabel",
    sweep_points: int = 11,
    progress: Callable[[str], Any] | None = print,
) -> Reproduction:
    """Run the paper's two studies and write the reproduction into ``out_dir`` (atomically).

    Parameters
    ----------
    out_dir
        Output folder; replaced as a whole if it holds a previous reproduction.
    latency_model
        Default: the package's SUMO-calibrated model (:func:`~bimodal.latency.default_latency_model`).
    data_dir
        Folder laid out like the TransportationNetworks repository.
    solver
        QP backend.
    sweep_points
        Gammas over [0, 1] for the trade-off curves.
    progress
        Called with a line per study and, at the end, the tables side by side with the
        paper's and the claims (None: silent).

    Raises
    ------
    LatencyModelError
        No model passed and the package's default model is missing.
    InputError
        ``out_dir`` exists and is neither empty nor a previous reproduction.
    """
    out = Path(out_dir)
    _prepare_target(out.absolute())  # fail before solving, not after
    is_default = latency_model is None
    model = default_latency_model() if latency_model is None else latency_model
    if not is_default:
        is_default = _is_default_model(model)
    results = run_studies(model, data_dir=data_dir, solver=solver, sweep_points=sweep_points, progress=progress)
    claims = evaluate_claims(results)
    rep = write_reproduction(results, claims, out, latency_model=model, solver=solver, is_default_model=is_default)
    if progress is not None:
        progress(rep.summary())
        progress(f"wrote {len(rep.files)} files into {rep.out_dir}")
    return rep


# ---------------------------------------------------------------------------------- README
def _range_pct(cells: Sequence[Mapping[str, Any]], metric: str) -> str:
    r = [100 * c["rel_diff"] for c in cells if c["metric"] == metric]
    return f"{min(r):+.0f} % to {max(r):+.0f} %"


def _speeds_line(doc: Mapping[str, Any]) -> str:
    """Empty-road speeds implied by each class's w0, next to the drone speed (or '')."""
    lm = doc["latency_model"]
    speeds = ", ".join(f"{n} {c['length_km'] / (c['w0_s'] / 3600):.0f} km/h" for n, c in lm["classes_s"].items()
                       if c["w0_s"] > 0)
    if not speeds:
        return ""
    ds = sorted(set((doc.get("drone_speed_km_h") or {}).values()))
    drones = "" if not ds else f"; drones fly at {' / '.join(f'{v:g}' for v in ds)} km/h"
    return (f"Road speeds implied by w0 alone (empty road): {speeds}{drones}. Where trucks are faster than "
            "drones, drones lower parcel latency only when the plan weighs it (gamma > 0).")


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


def readme_section(doc: Mapping[str, Any], *, figures_dir: str = "docs/reproduction") -> str:
    """The README's "Reproducing the paper" section, from a ``reproduction.json`` document.

    Parameters
    ----------
    doc
        The parsed ``reproduction.json`` of a real run.
    figures_dir
        Where the run's figures are, relative to the markdown file that embeds them.
    """
    lm = doc["latency_model"]
    prov = lm.get("provenance") or {}
    tabs = doc["tables"]
    claims = doc["claims"]
    n_ok = sum(1 for c in claims if c["holds"])
    model_line = (
        f"the {'package default ' if lm.get('is_package_default') else ''}latency model "
        f"`{Path(lm['source_path']).name if lm.get('source_path') else 'in memory'}` "
        f"(source: {prov.get('source', 'unknown')}"
        + (f"; `{prov['command']}`" if prov.get("command") else "")
        + (f"; SUMO {prov['sumo_version']}" if prov.get("sumo_version") else "")
        + (f"; created {prov['created_utc']}" if prov.get("created_utc") else "")
        + ")"
        + ("" if lm.get("calibrated") else " -- **not a SUMO calibration: these are not the project's results**")
    )
    out = [
        "## Reproducing the paper",
        "",
        "```",
        "bimodal reproduce --out reproduction",
        "```",
        "",
        "solves the paper's two studies (SPEC section 7) with the package's default latency model, the "
        "project's own SUMO calibration: the example network (Table III) and Sioux Falls (Table IV) under both "
        "edge-length readings, for gamma from 0 to 1 without and with drones. It writes, atomically, "
        "`reproduction.json` (every table cell next to the paper's with the absolute and relative difference, "
        "and each of the paper's claims with `holds: true|false` computed from the results), `table3.csv`, "
        "`table4.csv`, `table4_length_column.csv`, `report.md` and the figures below, and prints the tables "
        "side by side with the paper's.",
        "",
        f"The numbers below are pasted from a run at commit `{doc.get('git_commit') or 'unknown'}` "
        f"(bimodal {doc.get('bimodal_version')}, solver {doc.get('solver')}, {doc.get('created_utc')}) with "
        + model_line + ".",
        "",
        "| class | reference road km | w0 s | w1 s per truck/h | w2 s per veh/h | R^2 | RMSE s |",
        "|---|---|---|---|---|---|---|",
    ]
    for n, c in lm["classes_s"].items():
        r2 = "-" if c.get("r2") is None else f"{c['r2']:.3f}"
        rm = "-" if c.get("rmse_s") is None else f"{c['rmse_s']:.2f}"
        out.append(f"| {n} | {c['length_km']:g} | {c['w0_s']:.3f} | {c['w1_s_per_veh_h']:.4g} | "
                   f"{c['w2_s_per_veh_h']:.4g} | {r2} | {rm} |")
    sp = _speeds_line(doc)
    if sp:
        out += ["", sp]
    titles = {"table3": "Table III: example network",
              "table4": "Table IV: Sioux Falls, great-circle edge lengths (main result)",
              "table4_length_column": "Table IV: Sioux Falls, TNTP length column as miles (second reading)"}
    for key, t in tabs.items():
        out += ["", f"### {titles.get(key, key)}", "", _md_table(t["cells"])]
        ood = _ood_note(tabs, t["study"], lm.get("fit_domain"))
        if ood:
            out += ["", ood]
    out += ["", f"### The paper's claims: {n_ok} of {len(claims)} hold", ""]
    for c in claims:
        out.append(f"- {'holds' if c['holds'] else '**does not hold**'}: {c['study']}, {c['text']}")
        if not c["holds"]:
            out.append(f"  ({failure_detail(c, doc)})")
    out += ["", "### What differs from the paper, and why", ""]
    for key, t in tabs.items():
        out.append(f"- {titles.get(key, key)}: societal latency {_range_pct(t['cells'], 'societal')}, "
                   f"parcel latency {_range_pct(t['cells'], 'parcel')} relative to the paper.")
    out += ["", DIFFERENCES_MD.rstrip(), "", "### Figures", ""]
    for f in doc.get("figures", []):
        out += [f"![{f['caption']}]({figures_dir}/{f['file']})", "", f"*{f['caption']}*", ""]
    return "\n".join(out).rstrip() + "\n"


def write_docs(reproduction_dir: str | Path, md_path: str | Path, *, figures_dir: str | Path | None = None) -> Path:
    """Write :func:`readme_section` of a finished reproduction to ``md_path`` and copy its
    figures next to it (into ``figures_dir``, default: ``<md_path without .md>/``)."""
    from .fileio import atomic_write_text

    src = Path(reproduction_dir)
    doc = json.loads((src / "reproduction.json").read_text(encoding="utf-8"))
    md = Path(md_path)
    figs = Path(figures_dir) if figures_dir is not None else md.with_suffix("")
    for f in doc.get("figures", []):
        dest = figs / f["file"]
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src / f["file"], dest)
    rel = os.path.relpath(figs.absolute(), md.absolute().parent)
    atomic_write_text(md, readme_section(doc, figures_dir=Path(rel).as_posix()))
    return md
