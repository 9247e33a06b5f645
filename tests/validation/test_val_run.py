"""One seed in SUMO: free flow on an empty road, one stop per edge, health, gridlock, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from bimodal.calibration.road import KMH, ROADS
from bimodal.errors import InputError
from bimodal.latency import default_latency_model
from bimodal.validation.run import GridlockRule, RunSettings, simulate_seed

from val_scenarios import line_setup

pytestmark = pytest.mark.sumo

SHORT = RunSettings(warmup_s=60.0, measure_s=600.0, drain_max_s=300.0)


@pytest.mark.parametrize("cls", ["two-lane", "three-lane"])
def test_empty_road_free_flow(tmp_path, cls):
    # 150 cars/h on a two-edge road, each edge as long as the class's calibration road
    # (0.5 km two-lane, 2 km three-lane): each edge's simulated mean time is the
    # class's free-flow time length / limit, within 10 % and never below it by more than
    # 1 % (SUMO's driver imperfection sigma = 0.5 makes cars 5-8 % slower than the limit;
    # the calibrated w0 carries the same), and within 10 % of the shipped model's latency
    road = ROADS[cls]
    su = line_setup(tmp_path, car_veh_h=150.0, truck_veh_h=0.0, settings=SHORT, cls=cls,
                    length_km=road.length_m / 1000)
    rec = simulate_seed(su, 0)
    free = road.length_m / (road.speed_limit_kmh * KMH)
    model = default_latency_model()
    w = np.asarray(model.classes[cls].w) * 3600
    predicted = w[0] + w[2] * 150.0
    for t in rec["edges"]["car"]["traveltime_s"]:
        assert free * 0.99 <= t <= free * 1.10
        assert t == pytest.approx(predicted, rel=0.10)
    h = rec["health"]
    assert h["share_inserted"] == 1.0 and not GridlockRule().judge(h)[0] and h["backlog_at_end"] == 0
    assert rec["edges"]["truck"]["traveltime_s"] == [None, None]


def test_trucks_stop_once_per_edge(tmp_path):
    su = line_setup(tmp_path, car_veh_h=200.0, truck_veh_h=120.0, settings=SHORT)
    rec = simulate_seed(su, 1, stop_output=True)
    trucks = {v: e for v, e in rec["stops"].items() if v.startswith("truck.")}
    assert len(trucks) > 10
    for v, edges in trucks.items():  # one stop on each edge of the path, in order (the last trucks are
        assert edges in (["e0"], ["e0", "e1"]), v  # still on their way when the run ends)
    assert sum(e == ["e0", "e1"] for e in trucks.values()) >= 10
    assert not any(v.startswith("bg.") for v in rec["stops"])
    ts = rec["truck_stops"]
    assert ts["expected"] > 0 and ts["made"] == ts["expected"]
    # a stopping truck spends its 60 s stop on every edge
    free = 500.0 / (ROADS["two-lane"].speed_limit_kmh * KMH)
    for t in rec["edges"]["truck"]["traveltime_s"]:
        assert t > free + 50
    trip = rec["trucks"]["per_path"][0]
    assert trip["n_measured"] > 0 and trip["mean_trip_s"] > 2 * (free + 60) - 10


def test_health_fields(tmp_path):
    su = line_setup(tmp_path, car_veh_h=300.0, truck_veh_h=20.0, settings=SHORT)
    rec = simulate_seed(su, 0)
    h = rec["health"]
    for k in ("background_scheduled", "background_inserted", "share_inserted", "backlog_at_measure_start",
              "backlog_at_end", "backlog_growth", "backlog_at_end_by_edge", "running_at_measure_start",
              "running_at_end", "in_system_growth", "vehicles_due_in_window",
              "teleports", "collisions",
              "trucks_measured", "trucks_unfinished"):
        assert k in h, k
    assert set(h["teleports"]) == {"jam", "yield", "wrong_lane", "total"}
    assert 0.99 <= h["share_inserted"] <= 1.0 and h["trucks_unfinished"] == 0
    assert rec["backlog"] and all(n >= 0 and r >= 0 for _, n, r in rec["backlog"])
    assert GridlockRule().judge(h) == (False, []) and h["running_at_end"] > 0
    assert rec["sumo_wall_s"] > 0 and rec["api"] in ("libsumo", "traci")


def test_gridlock_detected(tmp_path):
    # 6,000 cars/h onto a two-lane road (its calibration maximum is 3,000): the insertion
    # backlog grows through the measured window and the run says so
    st = RunSettings(warmup_s=60.0, measure_s=300.0, drain_max_s=0.0)
    su = line_setup(tmp_path, car_veh_h=6000.0, truck_veh_h=60.0, settings=st)
    h = simulate_seed(su, 0)["health"]
    gridlocked, why = GridlockRule().judge(h)
    assert gridlocked
    assert h["backlog_at_end"] > h["backlog_at_measure_start"] + 100
    assert h["share_inserted"] < 0.9
    assert h["backlog_at_end_by_edge"].get("e0", 0) > 100
    assert any("insertion backlog grew" in r for r in why)


def test_seeds_change_results_same_seed_does_not(tmp_path):
    su = line_setup(tmp_path, car_veh_h=600.0, truck_veh_h=30.0, settings=SHORT)
    a, b, c = simulate_seed(su, 0), simulate_seed(su, 0), simulate_seed(su, 1)
    vol = {"sumo_wall_s", "sumo_cpu_s"}
    strip = lambda r: {k: v for k, v in r.items() if k not in vol}  # noqa: E731
    assert strip(a) == strip(b)
    assert a["edges"]["all"]["traveltime_s"] != c["edges"]["all"]["traveltime_s"]
    assert a["sumo_seed"] != c["sumo_seed"]


def test_settings_refused():
    with pytest.raises(InputError, match="measure_s: expected a number > 0"):
        RunSettings(measure_s=0)
    with pytest.raises(InputError, match="warmup_s"):
        RunSettings(warmup_s=-1)


def test_gridlock_rule():
    h = {"vehicles_due_in_window": 1000, "backlog_growth": 5, "in_system_growth": 90}
    assert GridlockRule().judge(h) == (False, [])
    assert GridlockRule().judge({**h, "backlog_growth": 30})[0]  # > 1 % of 1000 and >= 25
    gl, why = GridlockRule().judge({**h, "in_system_growth": 150})
    assert gl and why == ["vehicles in the system grew by 150 (15.0% of the 1000 due; limit 10%, at least 25)"]
    assert not GridlockRule().judge({"vehicles_due_in_window": 100, "backlog_growth": 20, "in_system_growth": 20})[0]
