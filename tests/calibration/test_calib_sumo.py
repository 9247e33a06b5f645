"""Real SUMO runs: physics sanity at --grid quick, determinism, the early stop, Dask, dying workers.

Kills of a real ``calibrate`` at many moments, and the resume to the uninterrupted result,
are in tests/test_kill.py.
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from bimodal._processes import pid_alive
from bimodal.calibration import calibrate
from bimodal.calibration.road import ROADS, SimSettings, _simulate, default_setup, draw_schedule, run_point
from bimodal.errors import InputError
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
        stopped = np.array([[next(r["stopped_early_s"] is not None for r in recs if r["ratio"] == a and r["total_flow_veh_h"] == f)
                             for f in flows] for a in ratios])
        # non-decreasing in total flow and in ratio, within noise (10% or 5 s); a point stopped
        # early holds a lower bound, which keeps "earlier <= later" true when it is the
        # earlier point, so only pairs ending in a stopped point are left out
        tol = np.maximum(0.10 * lat, 5.0)
        ok = np.diff(lat, axis=1) >= -tol[:, 1:]
        assert np.all(ok | stopped[:, 1:]), (name, lat)
        ok = np.diff(lat[:, 1:], axis=0) >= -tol[1:, 1:]  # lowest flow: too few vehicles
        assert np.all(ok | stopped[1:, 1:]), (name, lat)
        # a stopped point's bound is past the fit domain's limit (2 x the measured free flow)
        limit = 2.0 * np.median(lat[:, 0])
        assert stopped.any() and np.all(lat[stopped] >= limit)
        assert all(r["stop_above_s"] == pytest.approx(limit, rel=1e-6) for r in recs if r["total_flow_veh_h"] > flows[0])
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


CONGESTED = [("two-lane", 0.1, 3000.0), ("two-lane", 0.03, 2400.0), ("three-lane", 0.1, 4500.0)]


@pytest.mark.parametrize("road,ratio,flow", CONGESTED)
def test_latency_bound_holds_for_every_vehicle_and_early_stop_keeps_it(road, ratio, flow):
    setup = default_setup(road)
    rec, lat, bound = _simulate(setup, ratio, flow, 0, observe=True)  # no stop limit: simulated to the end
    assert rec["stopped_early_s"] is None and lat is not None
    # every vehicle's final latency is at least the bound the runner kept during the run
    assert np.all(lat >= bound.bound_s - 1e-9), float((lat - bound.bound_s).min())
    assert bound.mean_s() > 0.8 * rec["latency_s"]  # and the bound is close once congested
    limit = 2.2 * ROADS[road].free_flow_latency_s
    assert rec["latency_s"] >= 1.5 * limit  # well outside the fit domain ...
    early = run_point(setup, ratio, flow, 0, stop_above_s=limit)
    assert early["stopped_early_s"] is not None and early["stopped_early_s"] < ROADS[road].duration_s
    assert early["latency_lower_bound"] and early["stop_above_s"] == limit
    assert limit <= early["latency_s"] <= rec["latency_s"]  # ... and the stopped record is a true lower bound
    assert early["truck_latency_s"] <= rec["truck_latency_s"] and early["car_latency_s"] <= rec["car_latency_s"]
    assert early["n_scheduled"] == rec["n_scheduled"] and early["n_trucks"] == rec["n_trucks"]
    assert early["end_time_s"] < rec["end_time_s"]


def test_latencies_read_per_step_equal_sumo_tripinfo(tmp_path):
    """The runner's per-step arrivals give SUMO's own tripinfo numbers, unfinished vehicles included."""
    libsumo = pytest.importorskip("libsumo")
    import re

    from bimodal.calibration.road import build_net, point_seed, sumo_args, write_routes

    setup = default_setup("two-lane", SimSettings(drain_factor=0.0))  # stop at the duration: vehicles left over
    ratio, flow = 0.05, 2700.0
    rec, lat, _ = _simulate(setup, ratio, flow, 0)
    assert rec["n_unfinished"] > 0
    net, add = build_net(setup)
    sseed = point_seed(0, "two-lane", ratio, flow)
    rou, ti = tmp_path / "r.rou.xml", tmp_path / "ti.xml"
    sched = write_routes(setup, ratio, flow, rou, sseed)
    libsumo.start(["sumo", *sumo_args(setup, net, add, rou, sseed), "--tripinfo-output", str(ti),
                   "--tripinfo-output.write-unfinished", "true"])
    for _ in range(int(setup.road.duration_s)):
        libsumo.simulationStep()
    pending = {v: libsumo.vehicle.getDepartDelay(v) for v in libsumo.simulation.getPendingVehicles()}
    libsumo.close()
    ref = np.full(sched.n, np.nan)
    for m in re.finditer(r'<tripinfo id="[a-z]+\.(\d+)"[^>]*? departDelay="([^"]+)"[^>]*? duration="([^"]+)"', ti.read_text()):
        ref[int(m.group(1))] = float(m.group(3)) + float(m.group(2))
    for v, d in pending.items():
        ref[int(v.split(".")[1])] = d
    known = ~np.isnan(ref)
    assert known.sum() >= sched.n - 2
    assert np.allclose(lat[known], ref[known], rtol=0, atol=1e-9)


def test_points_inside_the_domain_are_the_same_with_and_without_early_stop():
    setup = default_setup("two-lane")
    full = run_point(setup, 0.03, 1500.0, 5)
    early = run_point(setup, 0.03, 1500.0, 5, stop_above_s=2.2 * ROADS["two-lane"].free_flow_latency_s)
    assert early["stopped_early_s"] is None
    assert {k: v for k, v in _stable(early).items() if k != "stop_above_s"} == \
        {k: v for k, v in _stable(full).items() if k != "stop_above_s"}
    with pytest.raises(InputError, match="early_stop"):
        run_point(default_setup("two-lane", SimSettings(early_stop=False)), 0.03, 1500.0, 5, stop_above_s=90.0)


def test_early_stop_gives_the_same_model_in_less_simulated_time(tmp_path):
    kw = dict(road="two-lane", grid="quick", ratios=2, flow_step_veh_h=750.0, seed=2, progress=False, workers=2)
    full = calibrate(early_stop=False, cache_dir=tmp_path / "full", **kw)
    early = calibrate(early_stop=True, cache_dir=tmp_path / "early", **kw)
    a, b = full.points["two-lane"], early.points["two-lane"]
    stopped = [i for i, r in enumerate(b) if r["stopped_early_s"] is not None]
    assert stopped and not any(r["stopped_early_s"] is not None for r in a)
    for i, (x, y) in enumerate(zip(a, b)):
        if i in stopped:
            assert y["latency_s"] <= x["latency_s"] and y["end_time_s"] < x["end_time_s"]  # fewer simulated seconds
        else:
            assert {k: v for k, v in _stable(x).items() if k != "stop_above_s"} == \
                {k: v for k, v in _stable(y).items() if k != "stop_above_s"}
    fa, fb = full.fits["two-lane"], early.fits["two-lane"]
    assert np.array_equal(fa.in_domain, fb.in_domain) and np.array_equal(fa.plane.w, fb.plane.w)
    assert full.model.classes["two-lane"].w == early.model.classes["two-lane"].w
    assert "--no-early-stop" in full.document["provenance"]["command"]


def test_schedule_is_the_drawn_poisson_departures():
    s = default_setup("three-lane")
    a = draw_schedule(s, 0.05, 3000.0, 7)
    assert np.array_equal(a.depart_s, draw_schedule(s, 0.05, 3000.0, 7).depart_s)
    assert np.all(np.diff(a.depart_s) >= 0) and a.depart_s.min() >= 0 and a.depart_s.max() < s.road.duration_s
    assert np.array_equal(a.depart_s, np.round(a.depart_s, 2))
    n = 3000.0 * s.road.duration_s / 3600
    assert abs(a.n - n) < 4 * n ** 0.5  # Poisson count
    assert abs(a.is_truck.sum() - 0.05 * n) < 4 * (0.05 * n) ** 0.5
    assert set(a.lane[~a.is_truck]) == {0, 1, 2} and set(a.stop[a.is_truck]) <= set(range(s.road.n_stops))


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


def _children() -> list[int]:
    """Live processes whose parent is this one (from /proc)."""
    me, out = os.getpid(), []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            state, ppid = stat[stat.rindex(")") + 2:].split()[:2]
            if int(ppid) == me and state not in ("Z", "X"):
                out.append(int(d))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_an_interrupted_sweep_stops_its_workers_at_once(tmp_path):
    """Ctrl-C (or the CLI's SIGTERM) mid-sweep: the running points are abandoned, the workers
    terminated before the interrupt propagates, and their leftovers removed by the next sweep."""
    import time

    from bimodal.calibration import road as road_mod
    from bimodal.calibration import sweep

    setups = {"three-lane": default_setup("three-lane", SimSettings(early_stop=False))}
    pts = [sweep.SweepPoint("three-lane", 0.1, f, 0) for f in (5000.0, 4900.0, 4800.0)]  # seconds each
    cache = sweep.PointCache(tmp_path, {"three-lane": setups["three-lane"].config_hash()})
    before = set(_children())

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, 2.5)  # the workers have started their first points
    t0 = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            sweep.run_sweep(setups, pts, cache, workers=2, progress=False)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    waited = time.monotonic() - t0
    assert set(_children()) <= before, "worker processes outlived the interrupted sweep"
    assert waited < 5.0, waited  # not the points' time: nothing waited for them to finish
    assert not list((tmp_path / "points").rglob("*.json"))
    # the terminated workers could not remove their route files: the next sweep does
    stale = [d for d in road_mod._scratch_base().glob("bimodal-sumo-*") if not pid_alive(int(d.name[13:]))]
    road_mod.remove_stale_temporaries()
    assert not any(d.exists() for d in stale)


def _dead_pid() -> int:
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_leftovers_of_dead_processes_are_removed(tmp_path):
    """Record temporaries, netconvert work folders and scratch folders of a dead process are
    removed by the next sweep; those of a live process are left alone."""
    from bimodal.calibration import road as road_mod
    from bimodal.calibration import sweep

    dead, live = _dead_pid(), os.getppid()
    cache = sweep.PointCache(tmp_path / "cache", {"two-lane": "a" * 64})
    folder = tmp_path / "cache" / "points" / "two-lane"
    folder.mkdir(parents=True)
    (tmp_path / "cache" / "runs").mkdir()
    gone = [folder / f".r0.1_f10_s0.json.tmp-{dead}-0123abcd", tmp_path / "cache" / "runs" / f".x.json.tmp-{dead}-0123abcd"]
    kept = [folder / f".r0.1_f20_s0.json.tmp-{live}-0123abcd", folder / "r0.1_f10_s0.json", folder / ".notes"]
    for p in gone + kept:
        p.write_text("{")
    cache.remove_debris()
    assert [p.exists() for p in gone] == [False, False] and all(p.exists() for p in kept)

    nets = tmp_path / "nets"
    (nets / f".build-{dead}-0123abcd").mkdir(parents=True)
    (nets / f".build-{live}-0123abcd").mkdir()
    scratch = road_mod._scratch_base() / f"bimodal-sumo-{dead}"
    (scratch / "x.rou.xml").parent.mkdir(exist_ok=True)
    (scratch / "x.rou.xml").write_text("<routes/>")
    net, add = road_mod.build_net(default_setup("two-lane"), net_dir=nets)
    assert sorted(p.name for p in nets.iterdir()) == sorted([f".build-{live}-0123abcd", net.name, add.name])
    road_mod.remove_stale_temporaries(nets)
    assert not scratch.exists()
    # this process's own scratch folder goes when it exits (here: by its exit hook)
    own = road_mod._scratch_dir()
    assert own.name == f"bimodal-sumo-{os.getpid()}"
    road_mod._remove_own_scratch(own, os.getpid())
    assert not own.exists()
