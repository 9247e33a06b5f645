"""The reproduction's documents: ``reproduction.json``, the table CSVs, ``report.md``, the
figures, and the README's "Reproducing the paper" section.

:func:`write_reproduction` writes them all into a staging folder that
:func:`bimodal.fileio.atomic_directory` swaps in, so that a failed run leaves the output
folder as it was.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import subprocess
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..errors import InputError
from ..fileio import atomic_directory, atomic_write_bytes, atomic_write_text, check_replaceable_dir
from ..latency import DEFAULT_MODEL_RESOURCE, LatencyModel
from ..report import gamma_label, latency_model_summary, paper_table
from .claims import MONOTONE_RTOL, Claim, TableCell, _jsonable, compare_tables, failure_detail
from .figures import calibration_figures, draw_figures
from .studies import METRICS, TABLE_GAMMAS, StudyResult

__all__ = [
    "Reproduction",
    "summary_text",
    "write_reproduction",
    "readme_section",
    "write_docs",
]

SCHEMA = "bimodal.reproduction/1"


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
    """The tables side by side with the paper's, then every claim with holds / FAILS."""
    parts = []
    for sid, r in results.items():
        parts.append(paper_table(r.table_plans(), reference=dict(r.study.paper),
                                 title=f"Table {r.study.table}: {r.study.title}"))
    lines = [f"  [{'holds' if c.holds else 'FAILS'}] {c.study}: {c.text}" for c in claims]
    n_ok = sum(c.holds for c in claims)
    parts.append(f"Claims: {n_ok} of {len(claims)} hold\n" + "\n".join(lines))
    return "\n\n".join(parts)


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
    """The latency model as ``reproduction.json`` records it: source, weights in seconds,
    fit quality and domain, provenance."""
    return {
        "source_path": model.source_path,
        "is_package_default": is_default,
        "calibrated": model.is_calibrated,
        "latency": model.latency.value,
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
    """``report.md``: the run, the latency weights, every table next to the paper's, the
    claims, the differences and the figures."""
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


def _is_default_model(model: LatencyModel) -> bool:
    """Whether ``model`` was loaded from the package's shipped model file."""
    ref = resources.files("bimodal") / "data" / DEFAULT_MODEL_RESOURCE
    if not ref.is_file() or model.source_path is None:
        return False
    with resources.as_file(ref) as p:
        return Path(model.source_path).resolve() == Path(p).resolve()


def _build_document(results, tables, claims, model, solver, is_default) -> dict[str, Any]:
    """The ``reproduction.json`` document (figures and files are added while writing)."""
    from .. import __version__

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
            "n_paths": r.plans[0].n_paths,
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
    """Refuse, before any work, a target that cannot be replaced by a folder, or a folder
    that is neither empty nor a previous reproduction."""
    check_replaceable_dir(out, "out_dir")
    if out.is_dir() and any(out.iterdir()) and not (out / "reproduction.json").is_file():
        raise InputError(f"out_dir: {out} exists, is not empty and holds no reproduction.json; refusing to "
                         "replace it (expected an empty folder, a previous reproduction or a new path)")


_TABLE_FILES = {"example": "table3.csv", "sioux-falls": "table4.csv",
               "sioux-falls-length-column": "table4_length_column.csv"}


def write_reproduction(
    results: Mapping[str, StudyResult],
    claims: Sequence[Claim],
    out_dir: str | Path,
    *,
    latency_model: LatencyModel,
    solver: str = "clarabel",
    is_default_model: bool | None = None,
) -> Reproduction:
    """Write every output into a staging folder next to ``out_dir`` that then replaces it
    (:func:`bimodal.fileio.atomic_directory`).

    A failure at any point removes the staging folder and leaves ``out_dir`` as it was.
    An existing ``out_dir`` is replaced only if it is empty or holds a previous reproduction.
    """
    out = Path(out_dir).absolute()
    _prepare_target(out)
    is_default = _is_default_model(latency_model) if is_default_model is None else is_default_model
    tables = compare_tables(results)
    doc = _build_document(results, tables, claims, latency_model, solver, is_default)
    with atomic_directory(out, parameter="out_dir") as staging:
        files = _write_files(staging, doc, results, claims, latency_model, is_default)
    return Reproduction(out_dir=out, tables=tables, claims=tuple(claims),
                        files={k: out / v for k, v in files.items()}, results=dict(results), document=doc)


def _write_files(folder: Path, doc: dict[str, Any], results: Mapping[str, StudyResult], claims: Sequence[Claim],
                 model: LatencyModel, is_default: bool) -> dict[str, str]:
    """Draw the figures, then write the tables, ``report.md`` and ``reproduction.json`` into
    ``folder``; completes ``doc`` (figures, files) and returns output name -> file name."""
    figures = draw_figures(results, folder)
    cal, how = calibration_figures(model, is_default, folder)
    figures += cal
    doc["figures"] = figures
    doc["calibration_figures"] = how
    files = {}
    for sid, r in results.items():
        fn = _TABLE_FILES.get(sid, f"table_{sid}.csv")
        (folder / fn).write_text(_table_csv(r), encoding="utf-8")
        files[fn] = fn
    (folder / "report.md").write_text(_report_md(doc, results, claims, figures), encoding="utf-8")
    files["report.md"] = "report.md"
    for f in figures:
        files[f["file"]] = f["file"]
    doc["files"] = sorted(files) + ["reproduction.json"]
    (folder / "reproduction.json").write_text(json.dumps(_jsonable(doc), indent=2) + "\n", encoding="utf-8")
    files["reproduction.json"] = "reproduction.json"
    return files


def _range_pct(cells: Sequence[Mapping[str, Any]], metric: str) -> str:
    """The range of a metric's relative differences to the paper, in percent."""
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
        "project's own SUMO calibration, charging its all-vehicle plane, the paper's model (`--latency paper`; "
        "the reproduction always charges it, whatever the model's default): the example network (Table III) and Sioux Falls (Table IV) under both "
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
    figures next to it (into ``figures_dir``, default: ``<md_path without .md>/``), each
    file atomically."""
    src = Path(reproduction_dir)
    doc = json.loads((src / "reproduction.json").read_text(encoding="utf-8"))
    md = Path(md_path)
    figs = Path(figures_dir) if figures_dir is not None else md.with_suffix("")
    for f in doc.get("figures", []):
        atomic_write_bytes(figs / f["file"], (src / f["file"]).read_bytes(), parameter="figures_dir")
    rel = os.path.relpath(figs.absolute(), md.absolute().parent)
    atomic_write_text(md, readme_section(doc, figures_dir=Path(rel).as_posix()), parameter="md_path")
    return md
