"""The point cache: corrupt or foreign records are reported, never used; bad arguments; missing SUMO."""

from __future__ import annotations

import json
import sys

import pytest

from bimodal.calibration import calibrate
from bimodal.calibration import road as road_mod
from bimodal.calibration.road import default_setup
from bimodal.calibration.sweep import PointCache, SweepPoint, make_grid, read_record, write_record
from bimodal.errors import CalibrationCacheError, InputError, SumoError

POINT = {"ratio": 0.01, "total_flow_veh_h": 500.0, "seed": 0, "n_scheduled": 480, "latency_s": 41.0,
         "teleports": 0, "collisions": 0}


@pytest.fixture
def cache(tmp_path):
    return PointCache(tmp_path, {"two-lane": "a" * 64})


def test_record_roundtrip(cache):
    p = SweepPoint("two-lane", 0.01, 500.0, 0)
    assert cache.read(p) is None
    cache.write(p, POINT)
    assert cache.read(p) == POINT
    assert not list(cache.path(p).parent.glob("*.tmp"))


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda path: path.write_text(path.read_text()[:40]), "corrupt"),
        (lambda path: path.write_bytes(b"\xff\xfe\x00garbage"), "corrupt"),
        (lambda path: path.write_text(json.dumps({"hello": 1})), "not a calibration point record"),
        (lambda path: _edit(path, lambda d: d["point"].__setitem__("latency_s", 12.0)), "checksum"),
        (lambda path: _edit(path, lambda d: d.__setitem__("config_hash", "b" * 64)), "foreign"),
        (lambda path: _edit(path, lambda d: d.__setitem__("key", "r0.5_f10_s0")), "is for point"),
    ],
)
def test_damaged_record_is_reported(cache, damage, match):
    p = SweepPoint("two-lane", 0.01, 500.0, 0)
    cache.write(p, POINT)
    damage(cache.path(p))
    with pytest.raises(CalibrationCacheError, match=match) as info:
        cache.read(p)
    assert str(cache.path(p)) in str(info.value)


def _edit(path, fn):
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


def test_foreign_setup_changes_config_hash():
    a = default_setup("two-lane")
    b = default_setup("two-lane", road_mod.SimSettings(stop_duration_s=30.0))
    assert a.config_hash() != b.config_hash()
    assert a.config_hash() == default_setup("two-lane").config_hash()


@pytest.mark.sumo
def test_calibrate_reports_corrupt_and_foreign_records(tmp_path):
    kw = dict(road="two-lane", grid="quick", ratios=1, flow_step_veh_h=1500.0, workers=1, cache_dir=tmp_path, progress=False)
    res = calibrate(**kw)
    assert res.n_computed == 3
    files = sorted((tmp_path / "points" / "two-lane").glob("*.json"))
    assert len(files) == 3
    # foreign: a record written by a sweep with another set-up
    d = json.loads(files[0].read_text())
    d["config_hash"] = "0" * 64
    files[0].write_text(json.dumps(d))
    with pytest.raises(CalibrationCacheError, match="foreign"):
        calibrate(**kw)
    files[0].write_text("{ truncated")
    with pytest.raises(CalibrationCacheError, match="corrupt"):
        calibrate(**kw)
    files[0].unlink()
    res2 = calibrate(**kw)
    assert (res2.n_computed, res2.n_cached) == (1, 2)
    assert res2.points == res.points or [p["latency_s"] for p in res2.points["two-lane"]] == [
        p["latency_s"] for p in res.points["two-lane"]
    ]


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"road": "four-lane"}, "--road"),
        ({"grid": "huge"}, "--grid"),
        ({"ratios": 0}, "--ratios"),
        ({"flow_step_veh_h": -5.0}, "--flow-step"),
        ({"workers": 0}, "--workers"),
        ({"seed": -1}, "--seed"),
    ],
)
def test_bad_arguments(tmp_path, kw, match):
    with pytest.raises(InputError, match=match):
        calibrate(**{"cache_dir": tmp_path, "progress": False, **kw})


def test_missing_sumo_gives_install_command(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "sumo", None)  # import sumo -> ImportError
    with pytest.raises(SumoError, match=r"pip install 'bimodal\[sumo\]'"):
        road_mod.netconvert_binary()
    monkeypatch.setitem(sys.modules, "libsumo", None)
    monkeypatch.setitem(sys.modules, "traci", None)
    with pytest.raises(SumoError, match="pip install eclipse-sumo libsumo"):
        road_mod._sim_api()
    with pytest.raises(SumoError, match="pip install"):
        calibrate(road="two-lane", grid="quick", ratios=1, flow_step_veh_h=3000.0, workers=1,
                  cache_dir=tmp_path, progress=False)


def test_grid_definitions():
    q, d, p = make_grid("quick"), make_grid("default"), make_grid("paper")
    for g in (d, p):
        r = g.ratios()
        assert len(r) >= 10 and r.min() == pytest.approx(0.001) and r.max() == pytest.approx(0.1)
        assert max(g.flow_step_veh_h.values()) <= 50
    assert d.flows("two-lane")[:3].tolist() == [10.0, 50.0, 100.0]
    assert d.flows("two-lane")[-1] == 3000.0 and d.flows("three-lane")[-1] == 5000.0
    assert p.flows("two-lane").tolist() == [10.0 * k for k in range(1, 301)]
    assert len(make_grid("quick", ratios=7).ratios()) == 7
    assert make_grid("paper", flow_step_veh_h=250).flows("two-lane")[:2].tolist() == [10.0, 250.0]
