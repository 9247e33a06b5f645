"""Every run of ``tests/golden_cases.py`` agrees with its recorded result to a relative 1e-9.

The records were made before the solve layer was rearranged into layouts and strategies;
this test keeps any later change from moving an optimum, a metric or an edge flow.
"""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

import golden_cases as gc
from bimodal import load_scenario

RTOL = 1e-9


@pytest.fixture(scope="module")
def scenarios(networks_dir):
    return {s: load_scenario(s, data_dir=networks_dir) for s in gc.SCENARIOS}


def _dense(run: dict, what: str, n: int) -> np.ndarray:
    out = np.zeros(n)
    out[np.asarray(run[f"{what}_index"], dtype=np.int64)] = run[f"{what}_value"]
    return out


@pytest.mark.parametrize("case", list(gc._cases()))
def test_same_results_as_recorded(case, scenarios):
    want = json.loads(gzip.decompress(gc.golden_file(case).read_bytes()))["runs"]
    got = gc.record(gc.run_case(case, scenarios, gc.paper_model()))["runs"]
    assert [(r["gamma"], r["drones"]) for r in got] == [(r["gamma"], r["drones"]) for r in want]
    for g, w in zip(got, want):
        where = f"{case} gamma={w['gamma']} drones={w['drones']}"
        for k, v in w["metrics"].items():
            assert g["metrics"][k] == pytest.approx(v, rel=RTOL, abs=1e-12), f"{where}: {k}"
        for what, n in (("x", w["n_edges"]), ("y", w["n_nodes"])):
            a, b = _dense(g, what, n), _dense(w, what, n)
            scale = max(1.0, float(np.abs(b).max(initial=0.0)))
            np.testing.assert_allclose(a, b, rtol=0, atol=RTOL * scale, err_msg=f"{where}: {what}")
