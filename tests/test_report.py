"""Reports: gamma labels, the paper's table layout and the ``--json`` document."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

import bimodal
from bimodal.report import gamma_label, grid_cells, latency_model_summary, paper_table, runs_document

from conftest import small_scenario, test_model, unit_model


def _run(gamma, drones, societal_min, parcel_min):
    """What the table reads of a plan: gamma, drones and the two latencies in minutes."""
    return SimpleNamespace(gamma=gamma, drones=drones,
                           metrics=SimpleNamespace(societal_latency_min=societal_min, parcel_latency_min=parcel_min))


@pytest.mark.parametrize("gamma, label", [
    (0.0, "0"), (1.0, "1"), (0.5, "1/2"), (0.25, "1/4"), (1 / 3, "1/3"), (2 / 3, "2/3"), (0.1, "1/10"),
    (1 / 12, "1/12"), (0.123456, "0.123456"), (1 / 7 + 1e-6, "0.142858"), (0.3, "3/10"),
])
def test_gamma_label(gamma, label):
    assert gamma_label(gamma) == label


def test_grid_cells():
    runs = [_run(0.0, False, 1.0, 2.0), _run(0.5, True, 3.0, 4.0)]
    assert grid_cells(runs) == {(0.0, False): (1.0, 2.0), (0.5, True): (3.0, 4.0)}


def test_paper_table_layout():
    runs = [_run(g, d, 10 * g + d + 0.123, 20 * g + d + 0.456) for g in (1.0, 0.0, 0.5) for d in (True, False)]
    text = paper_table(runs, title="Table")
    lines = text.split("\n")
    assert lines[0] == "Table"
    header, rule, *rows = lines[1:]
    assert header.split("  ")[0] == "(societal, parcel) min"
    assert "without drones" in header and "with drones" in header
    assert header.index("without drones") < header.index("with drones")
    assert set(rule.replace(" ", "")) == {"-"}
    # one row per gamma, sorted, in the paper's notation
    assert [r.split("  ")[0] for r in rows] == ["gamma = 0", "gamma = 1/2", "gamma = 1"]
    # cells "societal, parcel" with two decimals, aligned under their column heads
    assert rows[1].index("5.12, 10.46") == header.index("without drones")
    assert rows[1].index("6.12, 11.46") == header.index("with drones")
    assert rows[0][header.index("without drones"):].startswith("0.12, 0.46")
    # the rule is one run of dashes per column, starting where the column starts
    starts = [0] + [i + 3 for i in range(len(rule) - 2) if rule[i:i + 3] == "-  "]
    assert starts == [0, header.index("without drones"), header.index("with drones")]
    assert max(len(r) for r in rows + [header]) <= len(rule)
    assert all(line == line.rstrip() for line in lines)


def test_paper_table_without_title_missing_cells_and_reference():
    runs = [_run(0.0, False, 1.0, 2.0), _run(1.0, False, 3.0, 4.0), _run(1.0, True, 5.0, 6.0)]
    ref = {(0.0, False): (1.1, 2.2), (1.0, True): (5.5, 6.6)}
    lines = paper_table(runs, reference=ref).split("\n")
    assert lines[0].startswith("(societal, parcel) min")
    assert lines[2].split("  ")[0] == "gamma = 0"
    assert "1.00, 2.00  (paper 1.10, 2.20)" in lines[2]
    assert lines[2].rstrip().endswith("-")  # gamma 0 with drones was not run
    assert "3.00, 4.00" in lines[3] and "(paper" not in lines[3].split("5.00")[0]
    assert "5.00, 6.00  (paper 5.50, 6.60)" in lines[3]


def test_paper_table_one_column():
    lines = paper_table([_run(0.5, True, 1.0, 2.0)]).split("\n")
    assert "with drones" in lines[0] and "without drones" not in lines[0]
    assert lines[2] == "gamma = 1/2             1.00, 2.00"


def test_latency_model_summary_units():
    s = latency_model_summary(test_model())
    assert s == {"two-lane": {"length_km": 0.5, "w": [0.011, 4.4e-5, 9.4e-7]},
                 "three-lane": {"length_km": 2.0, "w": [0.025, 1.0e-5, 8.0e-7]}}


def test_runs_document_keys_and_units():
    sc = small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 20, 30], f0=[4, 6], m=10, drone_km=[0, 5, 5])
    model = unit_model((1.0, 0.1, 0.01))
    plans = [bimodal.plan(sc, model, gamma=g, drones=True) for g in (0.0, 1.0)]
    doc = runs_document("small", model, plans)
    assert set(doc) == {"scenario", "latency_model", "runs"}
    assert doc["scenario"] == "small"
    assert doc["latency_model"] == {"road": {"length_km": 1.0, "w": [1.0, 0.1, 0.01]}}
    assert [r["gamma"] for r in doc["runs"]] == [0.0, 1.0]
    for r, p in zip(doc["runs"], plans):
        # units in the key names
        assert r["societal_latency_min"] == pytest.approx(p.metrics.societal_latency_min)
        assert r["parcel_latency_min"] == pytest.approx(p.metrics.parcel_latency_min)
        assert r["operational_cost_usd_h"] == pytest.approx(p.metrics.operational_cost_usd_h)
        assert r["drones"] is True
        assert {"truck_flow_veh_h", "nominal_flow_veh_h", "latency_min"} <= set(r["edges"][0])
        assert {"demand_parcels_h", "truck_parcels_h", "drone_parcels_h"} <= set(r["nodes"][0])
    json.dumps(doc)  # a JSON document as it stands
