"""Real SUMO runs: physics sanity at --grid quick, resume after a real kill, determinism, Dask."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bimodal.calibration import calibrate
from bimodal.calibration.road import ROADS, default_setup, run_point
from bimodal.latency import LatencyModel

pytestmark = pytest.mark.sumo

# fields that legitimately differ between two runs of the same point
VOLATILE = {"sumo_wall_s", "sumo_cpu_s", "api"}


def _stable(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k not in VOLATILE}


def _cached_points(cache: Path) -> dict[str, dict]:
    out = {}
    for f in sorted((cache / "points").rglob("*.json")):
        doc = json.loads(f.read_text())
        k = f"{f.parent.name}/{doc['key']}"
        assert k not in out
        out[k] = _stable(doc["point"])
    return out


@pytest.mark.slow
def test_physics_sanity_quick_grid(tmp_path):
    res = calibrate(road="all", grid="quick", workers=2, cache_dir=tmp_path / "c", out=tmp_path / "m.json",
                    plots_dir=tmp_path / "fig", progress=False)
    model = LatencyModel.load(tmp_path / "m.json")
    assert model.is_calibrated
    for name, recs in res.points.items():
        road = ROADS[name]
        ratios = sorted({r["ratio"] for r in recs})
        flows = sorted({r["total_flow_veh_h"] for r in recs})
        lat = np.array([[next(r["latency_s"] for r in recs if r["ratio"] == a and r["total_flow_veh_h"] == f)
                         for f in flows] for a in ratios])
        # free flow: within 15% of length / speed limit at the lowest flow (cars dominate)
        free = road.free_flow_latency_s
        car_low = [r["car_latency_s"] for r in recs if r["total_flow_veh_h"] == flows[0] and r["car_latency_s"] is not None]
        assert abs(np.median(car_low) / free - 1) < 0.15, (name, car_low, free)
        assert abs(np.median(lat[:, 0]) / free - 1) < 0.15
        # non-decreasing in total flow and in ratio, within noise (10% or 5 s)
        tol = np.maximum(0.10 * lat, 5.0)
        assert np.all(np.diff(lat, axis=1) >= -tol[:, 1:]), (name, lat)
        assert np.all(np.diff(lat[:, 1:], axis=0) >= -tol[1:, 1:]), (name, lat)  # lowest flow: too few vehicles
        # the highest ratio at the class maximum is far slower than free flow
        assert lat[-1, -1] > 2 * free
        c = model.classes[name]
        assert np.all(np.asarray(c.w) >= 0) and c.w[1] + c.w[2] > 0
        assert c.length_km == road.length_m / 1000
        # w0 near the free-flow latency
        assert c.w[0] * 3600 == pytest.approx(free, rel=0.25)
        for r in recs:
            assert r["n_scheduled"] == r["n_arrived"] + r["n_unfinished"]
            assert r["n_scheduled"] == r["n_cars"] + r["n_trucks"]
            assert r["n_inserted"] <= r["n_scheduled"]
    assert len(res.figures) == 6 and all(p.stat().st_size > 10_000 for p in res.figures)
    doc = json.loads((tmp_path / "m.json").read_text())
    prov = doc["provenance"]
    assert prov["sumo_version"] and prov["grid"]["name"] == "quick"
    assert prov["setup"]["two-lane"]["settings"]["stop_duration_s"] == 60.0
    assert "piecewise" in doc["classes"]["two-lane"] and doc["classes"]["two-lane"]["piecewise"]["r2"] <= 1


def test_same_seed_same_result_and_seed_matters():
    s = default_setup("two-lane")
    a = run_point(s, 0.05, 1200.0, seed=3)
    b = run_point(s, 0.05, 1200.0, seed=3)
    c = run_point(s, 0.05, 1200.0, seed=4)
    assert _stable(a) == _stable(b)
    assert a["latency_s"] != c["latency_s"]
    assert a["n_scheduled"] > 1000 and a["n_trucks"] > 30


SWEEP = ["--road", "two-lane", "--grid", "quick", "--ratios", "2", "--flow-step", "300", "--seed", "1", "--no-progress"]


def _sweep_cmd(cache: Path, workers: int) -> list[str]:
    return [sys.executable, "-m", "bimodal.calibration", *SWEEP, "--workers", str(workers), "--cache", str(cache)]


def _wait_group_gone(pgid: int, timeout_s: float = 60.0) -> None:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    raise AssertionError("sweep workers still running after the kill")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_resume_after_real_kill(tmp_path, sig):
    n_expected = 2 * 11  # 2 ratios x flows 10, 300, ..., 3000
    full = tmp_path / "full"
    subprocess.run(_sweep_cmd(full, 1), check=True, capture_output=True, timeout=300)
    reference = _cached_points(full)
    assert len(reference) == n_expected

    part = tmp_path / "part"
    proc = subprocess.Popen(_sweep_cmd(part, 2), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            n = len(list((part / "points").rglob("*.json"))) if part.exists() else 0
            if n >= 3:
                break
            time.sleep(0.05)
        if sig == signal.SIGKILL:
            os.killpg(proc.pid, sig)  # everything at once: main process and its SUMO workers
        else:
            os.kill(proc.pid, sig)  # the sweep's main process, which stops its workers
        proc.wait(timeout=60)
        _wait_group_gone(proc.pid)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0
    partial = _cached_points(part)
    assert 3 <= len(partial) < n_expected
    done = subprocess.run(_sweep_cmd(part, 2), check=True, capture_output=True, text=True, timeout=300)
    assert f"{n_expected - len(partial)} points simulated" in done.stdout or "points simulated" in done.stdout
    resumed = _cached_points(part)
    assert resumed.keys() == reference.keys()
    assert resumed == reference  # no lost, duplicated or changed point
    # a kill leaves no half-written record behind that a reader would take
    assert not [p for p in (part / "points").rglob("*.json") if p.name.startswith(".")]


@pytest.mark.slow
def test_dask_local_cluster_matches_local(tmp_path):
    distributed = pytest.importorskip("distributed")
    kw = dict(road="two-lane", grid="quick", ratios=2, flow_step_veh_h=750.0, seed=5, progress=False)
    local = calibrate(workers=2, cache_dir=tmp_path / "local", **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = calibrate(scheduler=cluster.scheduler_address, cache_dir=tmp_path / "dask", **kw)
        with distributed.Client(cluster) as client:
            workers_used = len(client.scheduler_info()["workers"])
    assert workers_used == 2
    assert dask.n_computed == len(local.points["two-lane"]) == 2 * 5
    assert [_stable(r) for r in dask.points["two-lane"]] == [_stable(r) for r in local.points["two-lane"]]
    assert np.array_equal(dask.fits["two-lane"].plane.w, local.fits["two-lane"].plane.w)
    assert _cached_points(tmp_path / "dask") == _cached_points(tmp_path / "local")


def test_killed_worker_is_a_sumo_error(tmp_path, monkeypatch):
    """A pool worker that dies mid-point (here: it kills itself) surfaces as SumoError, not a traceback."""
    from bimodal.calibration import sweep
    from bimodal.errors import SumoError

    pts = [sweep.SweepPoint("two-lane", 0.01, 10.0, 0), sweep.SweepPoint("two-lane", 0.01, 500.0, 0)]
    setups = {"two-lane": default_setup("two-lane")}
    monkeypatch.setattr(sweep, "_run_one", _suicide)
    with pytest.raises(SumoError, match="worker process died"):
        sweep.run_sweep(setups, pts, None, workers=2, progress=False)


def _suicide(*args):
    os.kill(os.getpid(), signal.SIGKILL)


def test_traci_fallback_gives_the_same_point(monkeypatch):
    """Without libsumo the runner drives a sumo subprocess through traci: same inputs, same record."""
    import traci

    from bimodal.calibration import road as road_mod

    s = default_setup("two-lane")
    a = run_point(s, 0.05, 900.0, seed=2)
    monkeypatch.setattr(road_mod, "_sim_api", lambda: (traci, "traci"))
    b = run_point(s, 0.05, 900.0, seed=2)
    assert b["api"] == "traci" and a["api"] == "libsumo"
    assert _stable(a) == _stable(b)
