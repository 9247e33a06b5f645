"""validate on Sioux Falls, links mode, 2 seeds in parallel, short windows (about 30-60 s on 2 cores)."""

from __future__ import annotations

import pytest

from bimodal.validation import validate
from bimodal.validation.run import GridlockRule

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def test_sioux_falls_links_two_seeds(tmp_path, networks_dir):
    # a 3-minute warm-up leaves the network filling (trips take longer than that): judge
    # gridlock by the insertion backlog only here
    res = validate("sioux-falls", gammas=[0.5], drones=True, seeds=2, workers=2, warmup_min=3.0, measure_min=3.0,
                   drain_max_min=3.0, cache_dir=tmp_path / "cache", data_dir=networks_dir, progress=False,
                   gridlock=GridlockRule(filling_share=10.0))
    (plan,) = res.document["plans"]
    assert res.document["background"]["sampled_geh_max"] < 5  # routeSampler matches f0 with routes of >= 2 edges
    assert plan["n_seeds"] == 2
    for s in plan["seeds"]:
        h = s["health"]
        assert s["status"] == "ok" and not h["gridlocked"]
        assert h["share_inserted"] > 0.97
        assert h["teleports"]["jam"] + h["teleports"]["yield"] < 20
        assert s["truck_stops"]["expected"] > 0
        # links mode: a truck teleported after a collision skips that stop (2-3 % of them above)
        assert s["truck_stops"]["made"] >= s["truck_stops"]["expected"] - max(2, 0.05 * s["truck_stops"]["expected"])
    acc = plan["edge_accuracy"]["all classes"]["all"]
    assert acc["n_edges"] >= 70 and acc["mape_pct"] < 40
    assert res.document["drones_comparison"] == []  # one plan: nothing to compare
