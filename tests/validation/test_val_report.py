"""The report's statistics without SUMO: t-intervals, accuracy, the drones comparison, gamma orderings."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from bimodal.validation.report import accuracy, drone_comparisons, gamma_orderings, t_interval


def test_t_interval():
    iv = t_interval([1.0, 3.0])
    assert iv["n"] == 2 and iv["mean"] == 2.0
    assert iv["half_width"] == pytest.approx(12.7062047 * math.sqrt(2) / math.sqrt(2), rel=1e-6)
    assert t_interval([5.0]) == {"n": 1, "mean": 5.0, "half_width": None, "low": None, "high": None}
    assert t_interval([None, None])["mean"] is None  # gridlocked seeds are not averaged


def test_accuracy():
    a = accuracy(np.array([10.0, 20.0, 30.0]), np.array([10.0, 20.0, 30.0]))
    assert a == {"n_edges": 3, "bias_s": 0.0, "bias_pct": 0.0, "mape_pct": 0.0, "r2": 1.0}
    b = accuracy(np.array([11.0, 22.0, np.nan]), np.array([10.0, 20.0, 40.0]))
    assert b["n_edges"] == 2 and b["bias_s"] == pytest.approx(1.5) and b["mape_pct"] == pytest.approx(10.0)
    assert b["bias_pct"] == pytest.approx(10.0) and b["r2"] == pytest.approx(1 - 5 / 50)
    assert accuracy(np.array([1.0]), np.array([np.nan]))["n_edges"] == 0


def _plan(gamma, drones):
    return SimpleNamespace(gamma=gamma, drones=drones, scenario=SimpleNamespace(name="s"))


def _report(pred_s, pred_p, seeds_s, seeds_p=None):
    seeds_p = seeds_p or [None] * len(seeds_s)
    return {"predicted": {"societal_min": pred_s, "parcel_min": pred_p},
            "simulated": {"societal_min": t_interval(seeds_s), "parcel_min": t_interval(seeds_p)},
            "seeds": [{"seed": k, "societal_min": a, "parcel_min": b} for k, (a, b) in enumerate(zip(seeds_s, seeds_p))]}


def test_drone_comparison_pairs_seeds():
    plans = [_plan(0.5, True), _plan(0.5, False)]
    reps = [_report(2.60, 6.0, [2.40, 2.38]), _report(2.65, 6.4, [2.45, 2.44])]
    (c,) = drone_comparisons(plans, reps)
    assert c["predicted_change_min"] == pytest.approx(-0.05)
    assert c["simulated_change_per_seed_min"] == pytest.approx([-0.05, -0.06])
    assert c["drones_lower_societal_simulated"] and c["holds_in_every_seed"]
    reps[0]["seeds"][1]["societal_min"] = None  # a gridlocked seed drops out of the pairs
    (c,) = drone_comparisons(plans, reps)
    assert c["simulated_change_per_seed_min"] == pytest.approx([-0.05])


def test_gamma_orderings():
    plans = [_plan(0.0, True), _plan(0.5, True), _plan(1.0, True)]
    reps = [_report(2.0, 9.0, [1.9, 1.9], [10.0, 10.0]), _report(2.1, 7.0, [2.0, 2.0], [8.0, 8.0]),
            _report(2.5, 6.0, [2.3, 2.3], [8.5, 8.5])]
    (o,) = gamma_orderings(plans, reps)
    assert o["gammas"] == [0.0, 0.5, 1.0]
    assert o["parcel_falls_with_gamma"] == {"predicted": True, "simulated": False}
    assert o["societal_rises_with_gamma"] == {"predicted": True, "simulated": True}
    assert gamma_orderings(plans[:1], reps[:1]) == []
