"""bimodal.reproduce: claims computed from results, the full run's outputs, atomic writing."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import test_model

from bimodal import plotting
from bimodal.errors import InputError
from bimodal.latency import LatencyModel
from bimodal.reproduce import (
    FIGURE_SIZES_PX,
    MONOTONE_RTOL,
    PAPER_TABLE_III,
    PAPER_TABLE_IV,
    STUDIES,
    TABLE_GAMMAS,
    StudyResult,
    compare_tables,
    evaluate_claims,
    reproduce,
    run_studies,
    sweep_gammas,
    write_reproduction,
)

EXAMPLE = STUDIES[0]


# ------------------------------------------------------------------------------ helpers
@pytest.fixture(scope="module")
def results():
    """All three studies with the test model, gammas 0, 1/2, 1 only (fast)."""
    return run_studies(test_model(), sweep_points=3)


@pytest.fixture(scope="module")
def example(results) -> StudyResult:
    return results["example"]


def _replace_plan(res: StudyResult, gamma: float, drones: bool, **changes) -> StudyResult:
    """A copy of ``res`` with one plan's fields changed (metrics by name, or x/y arrays)."""
    plans = []
    for p in res.plans:
        if p.drones == drones and p.gamma == gamma:
            metric_changes = {k: v for k, v in changes.items() if k in {f.name for f in dataclasses.fields(p.metrics)}}
            plan_changes = {k: v for k, v in changes.items() if k not in metric_changes}
            if metric_changes:
                plan_changes["metrics"] = dataclasses.replace(p.metrics, **metric_changes)
            p = dataclasses.replace(p, **plan_changes)
        plans.append(p)
    return StudyResult(study=res.study, plans=tuple(plans))


def _claims(res: StudyResult) -> dict[str, object]:
    return {c.id: c for c in evaluate_claims({res.study.id: res})}


def _with_drones_at(res: StudyResult, gamma: float, node: int, *, x23: float | None = None) -> StudyResult:
    """Doctor the with-drones plan at ``gamma``: all drone parcels at ``node`` (ids 1..3 are
    indices 1..3 in example.toml), trucks elsewhere; optionally set the flow on v2 -> v3."""
    p = res.plan(gamma, True)
    sc = p.scenario
    y = sc.demand_parcels_h / sc.parcels_per_truck
    y = y.copy()
    y[sc.network.index_of(node)] = 0.0
    x = p.x_veh_h.copy()
    if x23 is not None:
        net = sc.network
        e = int(np.flatnonzero((net.node_ids[net.tail] == 2) & (net.node_ids[net.head] == 3))[0])
        x[e] = x23
    return _replace_plan(res, gamma, True, y_trucks_h=y, x_veh_h=x)


# ------------------------------------------------------------------------------ claims
def test_claim_ids_per_study(results):
    ids = [c.id for c in evaluate_claims(results)]
    assert len(ids) == len(set(ids)) == 3 * 5 + 2
    assert "example:gamma0-drones-to-v3" in ids and "example:gamma1-drones-to-v2" in ids
    assert not any(i.startswith("sioux-falls:gamma") for i in ids)  # the node claims are the example's


def test_drones_lower_both_fails_when_drones_raise_one_latency(example):
    s_without = example.plan(0.5, False).metrics.societal_latency_h
    bad = _replace_plan(example, 0.5, True, societal_latency_h=s_without * 1.01)
    c = _claims(bad)["example:drones-lower-both-latencies"]
    assert not c.holds
    per = {row["gamma"]: row["holds"] for row in c.evidence["per_gamma"]}
    assert per[0.5] is False
    from bimodal.reproduce import failure_detail

    why = failure_detail(c.to_dict(), {})
    assert why.startswith("gamma = 1/2: societal latency") and f"{s_without * 1.01 * 60:.2f} min with drones" in why
    # equal latencies are not "lower" either
    p_without = example.plan(1.0, False).metrics.parcel_latency_h
    tie = _replace_plan(example, 1.0, True, parcel_latency_h=p_without)
    assert not _claims(tie)["example:drones-lower-both-latencies"].holds


def test_drones_lower_both_holds_when_doctored_lower(example):
    res = example
    for g in TABLE_GAMMAS:
        m0 = res.plan(g, False).metrics
        res = _replace_plan(res, g, True, societal_latency_h=m0.societal_latency_h * 0.9,
                            parcel_latency_h=m0.parcel_latency_h * 0.9)
    assert _claims(res)["example:drones-lower-both-latencies"].holds


@pytest.mark.parametrize("drones", [False, True])
def test_parcel_latency_must_fall_with_gamma(example, drones):
    tag = "with-drones" if drones else "without-drones"
    cid = f"example:parcel-latency-falls-with-gamma:{tag}"
    lo = example.plan(0.0, drones).metrics.parcel_latency_h
    bad = _replace_plan(example, 1.0, drones, parcel_latency_h=lo * 1.05)
    c = _claims(bad)[cid]
    assert not c.holds and c.evidence["steps_hold"][-1] is False
    # within the stated tolerance a flat step still counts as non-increasing
    mid = example.plan(0.5, drones).metrics.parcel_latency_h
    flat = _replace_plan(example, 1.0, drones, parcel_latency_h=mid * (1 + 0.5 * MONOTONE_RTOL))
    flat = _replace_plan(flat, 0.0, drones, parcel_latency_h=max(lo, mid))
    assert _claims(flat)[cid].holds
    assert _claims(flat)[cid].evidence["rtol"] == MONOTONE_RTOL


@pytest.mark.parametrize("drones", [False, True])
def test_societal_latency_must_rise_with_gamma(example, drones):
    tag = "with-drones" if drones else "without-drones"
    cid = f"example:societal-latency-rises-with-gamma:{tag}"
    s0 = example.plan(0.0, drones).metrics.societal_latency_h
    bad = _replace_plan(example, 0.5, drones, societal_latency_h=s0 * 0.97)
    c = _claims(bad)[cid]
    assert not c.holds and c.evidence["steps_hold"][0] is False


def test_gamma0_drones_to_v3_is_computed(example):
    cid = "example:gamma0-drones-to-v3"
    good = _with_drones_at(example, 0.0, 3, x23=0.0)
    c = _claims(good)[cid]
    assert c.holds, c.evidence
    sc = example.scenario
    assert c.evidence["drone_parcels_h"]["v3"] == pytest.approx(sc.demand_parcels_h[sc.network.index_of(3)])
    # drones at v2 instead
    assert not _claims(_with_drones_at(example, 0.0, 2, x23=0.0))[cid].holds
    # drones at v3 but trucks on v2 -> v3
    c = _claims(_with_drones_at(example, 0.0, 3, x23=5.0))[cid]
    assert not c.holds and c.evidence["checks"] == {"drones_at_v3": True, "no_drones_at_v2": True,
                                                     "no_trucks_on_v2_v3": False}


def test_gamma1_drones_to_v2_is_computed(example):
    cid = "example:gamma1-drones-to-v2"
    assert _claims(_with_drones_at(example, 1.0, 2, x23=40.0))[cid].holds
    assert not _claims(_with_drones_at(example, 1.0, 3, x23=40.0))[cid].holds
    c = _claims(_with_drones_at(example, 1.0, 2, x23=0.0))[cid]
    assert not c.holds and c.evidence["checks"]["trucks_on_v2_v3"] is False


def test_tables_compare_every_cell(results):
    tables = compare_tables(results)
    assert set(tables) == {"example", "sioux-falls", "sioux-falls-length-column"}
    for sid, cells in tables.items():
        assert len(cells) == 3 * 2 * 2
        paper = PAPER_TABLE_III if sid == "example" else PAPER_TABLE_IV
        for c in cells:
            r = results[sid]
            i = 0 if c.metric == "societal" else 1
            m = r.plan(c.gamma, c.drones).metrics
            assert c.computed_min == pytest.approx((m.societal_latency_min, m.parcel_latency_min)[i])
            assert c.paper_min == paper[(c.gamma, c.drones)][i]
            assert c.abs_diff_min == pytest.approx(c.computed_min - c.paper_min)
            assert c.rel_diff == pytest.approx((c.computed_min - c.paper_min) / c.paper_min)


def test_sweep_gammas_contain_table_gammas():
    assert sweep_gammas(4) == (0.0, 1 / 3, 0.5, 2 / 3, 1.0)
    assert sweep_gammas(11)[5] == 0.5 and len(sweep_gammas(11)) == 11
    with pytest.raises(InputError):
        sweep_gammas(1)


# ------------------------------------------------------------------------------ outputs
def _check_outputs(out: Path, expect_calibration: bool) -> dict:
    """Every listed file exists and parses; figures are non-blank images of their stated size."""
    import matplotlib.image as mpimg

    doc = json.loads((out / "reproduction.json").read_text(encoding="utf-8"))
    for name in doc["files"]:
        assert (out / name).is_file(), name
    for name in ("table3.csv", "table4.csv", "table4_length_column.csv", "report.md"):
        assert name in doc["files"]
    assert set(doc["tables"]) == {"table3", "table4", "table4_length_column"}
    assert doc["tables"]["table4"]["main"] and not doc["tables"]["table4_length_column"]["main"]
    for key in doc["tables"]:
        cells = doc["tables"][key]["cells"]
        assert len(cells) == 12
        for c in cells:
            assert c["abs_diff_min"] == pytest.approx(c["computed_min"] - c["paper_min"])
    for name in ("table3.csv", "table4.csv", "table4_length_column.csv"):
        with open(out / name, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        assert len(rows) == 4 and all(len(r) == 9 for r in rows)
        assert [r[0] for r in rows[1:]] == ["0", "1/2", "1"]
        float(rows[1][1])
    key = {"table3.csv": "table3", "table4.csv": "table4"}
    for name, k in key.items():
        with open(out / name, newline="", encoding="utf-8") as fh:
            row = list(csv.DictReader(fh))[0]
        cell = next(c for c in doc["tables"][k]["cells"] if c["gamma"] == 0 and c["drones"] and c["metric"] == "parcel")
        assert float(row["with_drones_parcel_min"]) == pytest.approx(cell["computed_min"], abs=1e-5)
    report = (out / "report.md").read_text(encoding="utf-8")
    kinds = set()
    for f in doc["figures"]:
        assert f["file"].endswith(".png") and f["file"] in report
        img = mpimg.imread(out / f["file"])
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
        if f["width_px"] is not None:
            assert (img.shape[1], img.shape[0]) == (f["width_px"], f["height_px"]) == FIGURE_SIZES_PX[f["kind"]]
        rgb = img[..., :3]
        assert float(rgb.std()) > 0.02, f"{f['file']} looks blank"
        assert float((rgb.min(axis=2) < 0.9).mean()) > 0.005, f"{f['file']} is almost all white"
        kinds.add(f["kind"])
    want = {"example_setup", "example_solution", "sioux_network", "sioux_solutions", "tradeoff"}
    assert want <= kinds
    assert ("calibration" in kinds) == expect_calibration
    assert sum(f["kind"] == "example_solution" for f in doc["figures"]) == 2
    assert sum(f["kind"] == "tradeoff" for f in doc["figures"]) == 3
    for c in doc["claims"]:
        assert c["id"] in report or c["text"] in report
    return doc


def test_write_with_test_model(results, tmp_path):
    model = test_model()
    claims = evaluate_claims(results)
    rep = write_reproduction(results, claims, tmp_path / "out", latency_model=model)
    doc = _check_outputs(tmp_path / "out", expect_calibration=False)
    assert doc["calibration_figures"].startswith("none")
    assert doc["latency_model"]["calibrated"] is False
    assert doc["all_claims_hold"] == rep.all_claims_hold == all(c.holds for c in claims)
    assert [c["holds"] for c in doc["claims"]] == [c.holds for c in claims]
    assert "Table III" in rep.summary() and "(paper 1.86, 2.02)" in rep.summary()
    assert not list(tmp_path.glob(".out.*"))  # no temporary folders left
    # the README section is made from the run's JSON and embeds every figure
    from bimodal.reproduce import write_docs

    md = write_docs(tmp_path / "out", tmp_path / "docs" / "reproduction.md")
    text = md.read_text(encoding="utf-8")
    assert "## Reproducing the paper" in text and "not a SUMO calibration" in text
    for f in doc["figures"]:
        assert f"(reproduction/{f['file']})" in text and (tmp_path / "docs" / "reproduction" / f["file"]).is_file()
    cell = doc["tables"]["table4"]["cells"][0]
    assert f"{cell['computed_min']:.2f}" in text


def test_failed_write_leaves_previous_reproduction(results, tmp_path, monkeypatch):
    model = test_model()
    claims = evaluate_claims(results)
    out = tmp_path / "out"
    write_reproduction(results, claims, out, latency_model=model)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def boom(*a, **k):
        raise RuntimeError("simulated failure while drawing")

    # fails after the example and Sioux Falls figures are already written
    monkeypatch.setattr(plotting, "plot_tradeoff", boom)
    with pytest.raises(RuntimeError, match="simulated"):
        write_reproduction(results, claims, out, latency_model=model)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]

    fresh = tmp_path / "fresh"
    with pytest.raises(RuntimeError):
        write_reproduction(results, claims, fresh, latency_model=model)
    assert not fresh.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_refuses_to_replace_a_foreign_folder(results, tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(InputError, match="refusing"):
        write_reproduction(results, evaluate_claims(results), foreign, latency_model=test_model())
    with pytest.raises(InputError, match="refusing"):
        reproduce(foreign, latency_model=test_model(), progress=None)  # before any solving
    assert (foreign / "notes.txt").read_text() == "keep me"
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        write_reproduction(results, evaluate_claims(results), a_file, latency_model=test_model())


def test_unwritable_targets_are_refused_before_solving(tmp_path, monkeypatch):
    import bimodal.reproduce.pipeline as pipeline

    def no_solving(*a, **k):
        raise AssertionError("solved before checking out_dir")

    monkeypatch.setattr(pipeline, "run_studies", no_solving)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(InputError, match=r"^out_dir: cannot create .*file/out: .*file is not a folder"):
        reproduce(a_file / "out", latency_model=test_model(), progress=None)
    with pytest.raises(InputError, match=r"^out_dir: .*file exists and is not a folder"):
        reproduce(a_file, latency_model=test_model(), progress=None)
    if Path("/proc/self").is_dir():
        with pytest.raises(InputError, match=r"^out_dir: cannot create /proc/bimodal-x/out"):
            reproduce("/proc/bimodal-x/out", latency_model=test_model(), progress=None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_outputs_get_the_umask_modes(example, tmp_path):
    import os
    import stat

    saved = os.umask(0o027)
    try:
        write_reproduction({"example": example}, evaluate_claims({"example": example}), tmp_path / "o",
                           latency_model=test_model(), is_default_model=False)
    finally:
        os.umask(saved)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in [tmp_path / "o", *(tmp_path / "o").rglob("*")]}
    assert modes.pop("o") == 0o750
    assert modes and set(modes.values()) == {0o640}, modes


def test_calibration_figures_redrawn_from_fit_points(example, tmp_path):
    base = test_model().to_dict()
    two = base["classes"]["two-lane"]
    ratio = [0.001, 0.001, 0.01, 0.01, 0.1, 0.1]
    total = [100.0, 1000.0, 100.0, 1000.0, 100.0, 1000.0]
    two["fit"] = {"r2": 0.9, "rmse_h": 0.001,
                  "residuals": {"ratio": ratio, "total_flow_veh_h": total, "residual_h": [1e-3, -1e-3, 2e-3, 0, -2e-3, 1e-3]}}
    model = LatencyModel.from_dict(base)
    rep = write_reproduction({"example": example}, evaluate_claims({"example": example}), tmp_path / "o",
                             latency_model=model, is_default_model=False)
    doc = rep.document
    assert doc["calibration_figures"].startswith("redrawn")
    cal = [f for f in doc["figures"] if f["kind"] == "calibration"]
    assert [f["file"] for f in cal] == ["calibration_latency_two-lane.png", "calibration_residuals_two-lane.png"]
    import matplotlib.image as mpimg

    for f in cal:
        img = mpimg.imread(tmp_path / "o" / f["file"])
        assert (img.shape[1], img.shape[0]) == FIGURE_SIZES_PX["calibration"]


# ------------------------------------------------------------------------------ shipped model
def test_full_reproduce_with_shipped_model(tmp_path):
    """`bimodal reproduce` end to end with the package's default (SUMO-calibrated) model."""
    from bimodal.latency import default_latency_model

    try:
        model = default_latency_model()
    except Exception as err:  # the shipped model is part of the package: its absence is a failure
        pytest.fail(f"the shipped latency model is missing: {err}")
    assert model.is_calibrated
    lines: list[str] = []
    rep = reproduce(tmp_path / "repro", progress=lines.append)
    assert [ln.split(":")[0] for ln in lines[:3]] == [s.id for s in STUDIES]
    assert "Table IV" in lines[-2]
    doc = _check_outputs(tmp_path / "repro", expect_calibration=True)
    assert doc["latency_model"]["is_package_default"] and doc["latency_model"]["calibrated"]
    assert doc["tables"]["table4"]["n_paths"] == doc["tables"]["table4_length_column"]["n_paths"] == 1133
    from bimodal.reproduce import failure_detail

    failing = {c["id"]: c for c in doc["claims"] if not c["holds"]}
    unexpected = [f"{cid}: {failure_detail(c, doc)}" for cid, c in failing.items() if cid not in KNOWN_DIFFERENCES]
    assert not unexpected, "claims that do not hold with the shipped model:\n" + "\n".join(unexpected)
    # Every example claim and every claim under the length-column reading holds; the one
    # documented difference (README, "Reproducing the paper") must fail exactly where the
    # README says, so that a change of model or planner that moves it is noticed.
    assert set(failing) == set(KNOWN_DIFFERENCES), "README's known differences are out of date"
    ev = failing["sioux-falls:drones-lower-both-latencies"]["evidence"]["per_gamma"]
    assert [g["gamma"] for g in ev if not g["holds"]] == [0.0]
    g0 = ev[0]
    assert g0["societal_min"]["with"] < g0["societal_min"]["without"]  # societal: drones do lower it
    assert g0["parcel_min"]["with"] > g0["parcel_min"]["without"]  # parcel: the budget's drones are slow
    assert rep.all_claims_hold == (not failing)


# Claims that the shipped SUMO calibration does not reproduce, with the reason (README).
KNOWN_DIFFERENCES = {
    "sioux-falls:drones-lower-both-latencies": (
        "great-circle reading, gamma = 0 only: the societal optimum sends drones up to the budget "
        "(75% of parcels); at 25 km/h they are slower than trucks on roads whose calibrated free "
        "speed is 48-83 km/h, so parcel latency rises by 0.16 min while societal latency falls"
    ),
}


@pytest.mark.parametrize("cls", ["two-lane", "three-lane", "both"])
@pytest.mark.parametrize("weight, factor", [(1, 1.2), (1, 0.8), (2, 1.2), (2, 0.8)])
def test_example_design_survives_a_recalibration(cls, weight, factor):
    """Every example claim holds with the shipped model's w1 (or w2) 20% higher or lower, in one
    class or both: the design (scenarios/example.toml) does not hang on the last digit of a fit."""
    from bimodal.latency import default_latency_model

    doc = json.loads(json.dumps(default_latency_model().raw))
    for name in (("two-lane", "three-lane") if cls == "both" else (cls,)):
        doc["classes"][name]["w"][weight] *= factor
        doc["classes"][name].pop("w_s", None)  # the seconds copy of w would no longer agree with it
    model = LatencyModel.from_dict(doc).with_latency("paper")  # the reproduction charges the plane perturbed
    claims = evaluate_claims(run_studies(model, sweep_points=3, studies=(EXAMPLE,)))
    assert len(claims) == 7
    assert [c.id for c in claims if not c.holds] == []


def test_calibration_figures_copied_for_the_default_model(example, tmp_path, monkeypatch):
    """With the package's model, the calibration run's figures (bimodal/data/figures) are copied."""
    import bimodal.reproduce.figures as rp

    shipped = tmp_path / "figures"
    shipped.mkdir()
    fig, _ = plotting.figure_grid(1, 1, figsize=(3.0, 2.0))
    fig.axes[0].plot([0, 1], [0, 1])
    plotting.save_figure_exact(fig, shipped / "sumo_3d_two-lane.png")
    monkeypatch.setattr(rp, "_package_figures", lambda: sorted(shipped.iterdir()))
    rep = write_reproduction({"example": example}, evaluate_claims({"example": example}), tmp_path / "o",
                             latency_model=test_model(), is_default_model=True)
    assert rep.document["calibration_figures"].startswith("copied")
    copied = tmp_path / "o" / "calibration" / "sumo_3d_two-lane.png"
    assert copied.read_bytes() == (shipped / "sumo_3d_two-lane.png").read_bytes()
    assert "calibration/sumo_3d_two-lane.png" in (tmp_path / "o" / "report.md").read_text()
    # not the package's model: its figures are not the model's, so they are not copied
    rep2 = write_reproduction({"example": example}, evaluate_claims({"example": example}), tmp_path / "o2",
                              latency_model=test_model(), is_default_model=False)
    assert not (tmp_path / "o2" / "calibration").exists()
    assert rep2.document["calibration_figures"].startswith("none")
