"""Seconds per SUMO calibration point: the obvious pipeline vs the project's runner.

Obvious pipeline, per point: write plain node/edge files, run ``netconvert``, write the
routes, run a fresh ``sumo`` process with tripinfo output, parse the XML with ElementTree.
Project's runner (``bimodal.calibration.road.run_point``): net built once (cached), SUMO
in-process through libsumo, a regex over the tripinfo text, and the early stop: a point is
stopped once a lower bound of its mean latency proves it outside the fit domain (its record
keeps the bound; the fit does not use such points, so the fitted model is unchanged). The
project draws the Poisson departures itself and writes one ``<vehicle>`` each (so the
bound knows every scheduled vehicle); the obvious pipeline writes the natural route file,
SUMO Poisson ``<flow>``s (``period="exp(rate)"``), which SUMO loads faster. Both use the
same road, vehicles, rates and SUMO seed, so their latencies agree in law, not draw by
draw: the ``lat ratio`` column is the median project / obvious mean latency over the
points both ran to the end (expect about 1). Both run the same points on a
pool of ``--workers`` processes (default 2) and compute the same latency definition.

The points are a stratified random sample of the paper grid (10 ratios, flow step 10):
``--per-band`` points per (class, flow band), bands = thirds of the class's maximum flow.
The two pipelines' points run interleaved on one pool (obvious, project, obvious, ...), so
that both see the same machine (its speed drifts). Per band the table shows seconds per
point on the pool (each task's wall time / processes) for both pipelines, and CPU seconds
per point (the obvious pipeline's include its netconvert and
sumo child processes); the paper-grid and default-grid times are estimated as sum over
bands of (points in band x seconds per point), and also from CPU time / workers, which is
what the pool would take with that many free cores (the wall times rise with whatever else
runs on the machine). The out-of-domain share is the share of the project's SUMO time spent
on points whose latency is at or above ``latency_multiple`` x free-flow (SPEC section 6),
from the sample, and exactly from a finished sweep's cache when ``--cache`` is given.

Usage::

    python benchmarks/bench_calibration.py                 # ~3-5 minutes on 2 cores
    python benchmarks/bench_calibration.py --per-band 6    # tighter paper-grid estimate
    python benchmarks/bench_calibration.py --cache DIR    # also the exact share of a finished sweep
    python benchmarks/bench_calibration.py --no-early-stop   # the runner alone, without the early stop
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

import numpy as np

from bimodal.calibration.road import (
    ROADS,
    default_setup,
    netconvert_binary,
    point_seed,
    run_point,
    sumo_binary,
    _stops_xml,
    KMH,
)
from bimodal.calibration.sweep import make_grid

BANDS = ("low", "mid", "high")


def _band(road: str, flow: float) -> str:
    f = flow / ROADS[road].max_total_flow_veh_h
    return BANDS[min(2, int(f * 3 - 1e-9))] if f > 0 else "low"


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def write_flow_routes(setup, ratio: float, total_flow_veh_h: float, path: Path) -> None:
    """The obvious route file: the vehicle types, an explicit route and SUMO Poisson flows."""
    road, st = setup.road, setup.settings
    truck_h = total_flow_veh_h * ratio
    car_h = total_flow_veh_h - truck_h
    T = road.duration_s
    lines = ["<routes>", "    " + setup.car.xml(), "    " + setup.truck.xml(), '    <route id="r" edges="road"/>']
    if car_h > 0:
        for lane in range(road.lanes):
            lines.append(f'    <flow id="car_l{lane}" type="car" route="r" begin="0" end="{T:g}" '
                         f'period="exp({car_h / road.lanes / 3600.0:.12g})" departLane="{lane}" departSpeed="{st.depart_speed}"/>')
    if truck_h > 0:
        for i in range(road.n_stops):
            lines.append(f'    <flow id="truck_s{i}" type="truck" route="r" begin="0" end="{T:g}" '
                         f'period="exp({truck_h / road.n_stops / 3600.0:.12g})" departLane="{st.truck_depart_lane}" '
                         f'departSpeed="{st.depart_speed}"><stop busStop="bs{i}" duration="{st.stop_duration_s:g}"/></flow>')
    lines.append("</routes>")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def obvious_point(args: tuple[str, float, float, int]) -> tuple[float, float, float]:
    """(wall seconds, mean latency s, CPU seconds incl. netconvert and sumo) of one point the obvious way."""
    road_name, ratio, flow, seed = args
    setup = default_setup(road_name)
    road, st = setup.road, setup.settings
    t0 = time.perf_counter()
    c0 = time.process_time() + _children_cpu()
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        (t / "n.nod.xml").write_text(f'<nodes><node id="A" x="0" y="0"/><node id="B" x="{road.length_m:.2f}" y="0"/></nodes>')
        (t / "e.edg.xml").write_text(f'<edges><edge id="road" from="A" to="B" numLanes="{road.lanes}" '
                                     f'speed="{road.speed_limit_kmh * KMH:.4f}"/></edges>')
        subprocess.run([netconvert_binary(), "--node-files", str(t / "n.nod.xml"), "--edge-files", str(t / "e.edg.xml"),
                        "--no-turnarounds", "true", "-o", str(t / "net.xml")], check=True, capture_output=True)
        (t / "stops.add.xml").write_text(_stops_xml(road, st))
        write_flow_routes(setup, ratio, flow, t / "r.rou.xml")
        cap = road.duration_s * (1 + st.drain_factor)
        subprocess.run([sumo_binary(), "-n", str(t / "net.xml"), "-r", str(t / "r.rou.xml"), "-a", str(t / "stops.add.xml"),
                        "--seed", str(point_seed(seed, road_name, ratio, flow)), "--end", f"{cap:g}",
                        "--time-to-teleport", f"{st.time_to_teleport_s:g}",
                        "--tripinfo-output", str(t / "ti.xml"), "--tripinfo-output.write-unfinished", "true",
                        "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true"],
                       check=True, capture_output=True)
        lat = [float(e.get("duration")) + float(e.get("departDelay")) for e in ET.parse(t / "ti.xml").getroot().iter("tripinfo")]
    cpu = time.process_time() + _children_cpu() - c0
    return time.perf_counter() - t0, float(np.mean(lat)) if lat else float("nan"), cpu


def project_point(args: tuple) -> tuple[float, float, float, bool]:
    """(wall s, mean latency s (a lower bound if stopped early), CPU s, stopped early) of one point."""
    road_name, ratio, flow, seed, *limit = args
    t0 = time.perf_counter()
    c0 = time.process_time()
    rec = run_point(default_setup(road_name), ratio, flow, seed, stop_above_s=limit[0] if limit else None)
    lat = rec["latency_s"] if rec["latency_s"] is not None else float("nan")
    return time.perf_counter() - t0, lat, time.process_time() - c0, rec["stopped_early_s"] is not None


def _task(job: tuple) -> tuple:
    kind, args = job
    return (obvious_point if kind == "obvious" else project_point)(args)


def _interleaved(obvious: list, project: list, workers: int) -> tuple[list, list]:
    """Both pipelines' points on one pool, alternating, so that both see the same machine."""
    jobs = [j for pair in zip((("obvious", a) for a in obvious), (("project", b) for b in project)) for j in pair]
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        pool.map(_task, jobs[:2])  # warm the workers up (imports), not timed
        out = pool.map(_task, jobs, chunksize=1)
    return out[0::2], out[1::2]


def _batch(fn, pts, workers: int) -> tuple[float, list[tuple[float, float]]]:
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        pool.map(fn, [pts[0]])  # warm the workers up (imports), not timed
        t0 = time.perf_counter()
        out = pool.map(fn, pts, chunksize=1)
        return time.perf_counter() - t0, out


def cache_share(cache: Path, multiple: float) -> None:
    for road in ROADS:
        recs = [json.loads(f.read_text())["point"] for f in (cache / "points" / road).glob("*.json")] if (cache / "points" / road).is_dir() else []
        if not recs:
            continue
        flows = [r["total_flow_veh_h"] for r in recs]
        fmin = min(flows)
        free = float(np.median([r["latency_s"] for r in recs if r["total_flow_veh_h"] == fmin and r["latency_s"] is not None]))
        wall = np.array([r["sumo_wall_s"] for r in recs])
        out = np.array([(r["latency_s"] is None) or r["latency_s"] >= multiple * free or r.get("latency_lower_bound", False)
                        or r.get("distorted", False) or r.get("stopped_early_s") is not None for r in recs])
        print(f"  cache {road}: {len(recs)} points, SUMO time {wall.sum():.0f} s, "
              f"outside the fit domain: {out.mean():.0%} of points, {wall[out].sum() / wall.sum():.0%} of time")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-band", type=int, default=2, help="sampled points per (class, flow band)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--latency-multiple", type=float, default=2.0)
    ap.add_argument("--cache", type=Path, default=None, help="a finished sweep's cache: exact out-of-domain time share")
    ap.add_argument("--skip-obvious", action="store_true", help="time only the project's runner")
    ap.add_argument("--no-early-stop", action="store_true", help="the project's runner without the early stop")
    ap.add_argument("--dask", action="store_true", help="also time a Dask LocalCluster with 1 and 2 workers")
    ap.add_argument("--dask-only", action="store_true", help="only the Dask timing")
    a = ap.parse_args(argv)

    if a.dask_only:
        a.per_band, a.dask = 0, True
    grid = make_grid("paper")
    rng = np.random.default_rng(a.seed)
    sample: dict[tuple[str, str], list] = {}
    counts: dict[tuple[str, str], int] = defaultdict(int)
    for road in ROADS:
        cells = [(road, float(r), float(f), 0) for r in grid.ratios() for f in grid.flows(road)]
        for c in cells:
            counts[(road, _band(road, c[2]))] += 1
        for band in BANDS:
            inb = [c for c in cells if _band(road, c[2]) == band]
            idx = rng.choice(len(inb), size=min(a.per_band, len(inb)), replace=False)
            sample[(road, band)] = [inb[i] for i in idx]
    for road in ROADS:  # nets built once, outside the timing (the project's runner caches them)
        from bimodal.calibration.road import build_net

        build_net(default_setup(road))

    print(f"SUMO calibration benchmark: {a.per_band} sampled paper-grid points per (class, flow band), "
          f"{a.workers} processes, {os.cpu_count()} cores; project's runner "
          + ("without the early stop" if a.no_early_stop else "with the early stop"))
    hdr = (f"{'class':<11} {'band':<5} {'points':>6} | {'obvious s/pt':>12} {'project s/pt':>12} {'speed-up':>8} | "
           f"{'obvious CPU':>11} {'project CPU':>11} | {'lat ratio':>9}")
    print(hdr)
    print("-" * len(hdr))
    est = defaultdict(float)
    default_counts: dict[tuple[str, str], int] = defaultdict(int)
    dgrid = make_grid("default")
    for road in ROADS:
        for f in dgrid.flows(road):
            default_counts[(road, _band(road, float(f)))] += len(dgrid.ratios())
    share_num = share_den = 0.0
    n_early = 0
    free = {road: None for road in ROADS}
    limit = {}
    for road in ROADS:  # the free-flow latency as the sweep measures it: every ratio at the lowest flow
        free_pts = [(road, float(r), float(grid.flows(road)[0]), 0) for r in grid.ratios()]
        _, out = _batch(project_point, free_pts, a.workers)
        free[road] = float(np.median([o[1] for o in out]))
        limit[road] = a.latency_multiple * free[road] * (1 + 1e-9)  # the early stop's limit (as in calibrate)
    for (road, band), pts in sample.items():
        if not pts:
            continue
        proj = [p if a.no_early_stop else (*p, limit[road]) for p in pts]
        if a.skip_obvious:
            wp, outp = _batch(project_point, proj, a.workers)
            spp_p = wp / len(pts)
            spp_o, diff, cpu_o = float("nan"), float("nan"), float("nan")
        else:
            outo, outp = _interleaved(pts, proj, a.workers)
            # pool seconds per point: task wall time / processes (the pool is kept full)
            spp_o = float(np.mean([o[0] for o in outo])) / a.workers
            spp_p = float(np.mean([o[0] for o in outp])) / a.workers
            cpu_o = float(np.mean([o[2] for o in outo]))
            # the points the project ran to the end (a stopped point holds a lower bound)
            full = [y[1] / x[1] for x, y in zip(outo, outp) if not y[3] and x[1] > 0]
            diff = float(np.median(full)) if full else float("nan")
        cpu_p = float(np.mean([o[2] for o in outp]))
        n = counts[(road, band)]
        est["obvious"] += n * spp_o
        est["project"] += n * spp_p
        est["obvious_cpu"] += n * cpu_o
        est["project_cpu"] += n * cpu_p
        est["default_cpu"] += default_counts[(road, band)] * cpu_p
        est["default_wall"] += default_counts[(road, band)] * spp_p
        # out-of-domain share of SUMO time in this band, weighted by the band's size
        t_pt = np.array([o[0] for o in outp])
        outside = np.array([o[3] or o[1] >= a.latency_multiple * free[road] for o in outp])
        n_early += sum(o[3] for o in outp)
        share_num += n * t_pt[outside].sum() / len(pts)
        share_den += n * t_pt.sum() / len(pts)
        print(f"{road:<11} {band:<5} {len(pts):>6} | {spp_o:>12.3f} {spp_p:>12.3f} {spp_o / spp_p:>7.2f}x | "
              f"{cpu_o:>11.3f} {cpu_p:>11.3f} | {diff:>9.3f}")
    print("-" * len(hdr))
    npts = sum(counts.values())
    if a.per_band == 0:
        print("(no sampled points)")
    else:
        _summary(a, est, npts, share_num, share_den)
        print(f"{n_early} of {sum(len(v) for v in sample.values())} sampled points were stopped early by the project's "
              f"runner (proven outside the fit domain); 'lat ratio' compares the others")
    if a.cache is not None:
        cache_share(a.cache, a.latency_multiple)
    return _tail(a)


def _summary(a, est, npts, share_num, share_den) -> None:
    print(f"paper grid ({npts} points, 10 ratios, flow step 10) estimated on {a.workers} processes: "
          f"obvious {est['obvious'] / 60:.0f} min, project {est['project'] / 60:.0f} min "
          f"(ratio {est['project'] / est['obvious']:.2f}; target <= 0.80)")
    w = a.workers
    print(f"  from CPU time (what {w} free cores would take): obvious {est['obvious_cpu'] / w / 60:.0f} min, "
          f"project {est['project_cpu'] / w / 60:.0f} min (ratio {est['project_cpu'] / est['obvious_cpu']:.2f})")
    print(f"--grid default (1620 points) estimated: {est['default_wall'] / 60:.1f} min measured on {w} processes, "
          f"{est['default_cpu'] / w / 60:.1f} min from CPU time on {w} free cores (target <= 15)")
    print(f"share of the project's SUMO time on points outside the fit domain (latency >= {a.latency_multiple:g} x free-flow), "
          f"paper-grid estimate: {share_num / share_den:.0%}")
    print("'lat ratio': median project / obvious mean latency over the points both ran to the end "
          "(same law, different draws: expect about 1)")


def _tail(a) -> int:
    if a.dask:
        # a balanced batch (scale-out, not the load imbalance of a few heavy points):
        # every default-grid ratio x 4 mid flows on both classes
        g = make_grid("default")
        pts = [(road, float(r), f, a.seed) for road, flows in (("two-lane", (1200.0, 1500.0, 1800.0, 2100.0)),
                                                               ("three-lane", (1000.0, 2000.0)))
               for r in g.ratios() for f in flows]
        dask_speedup(pts)
    if hasattr(os, "getloadavg"):
        print(f"machine load average (1, 5, 15 min) at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
              f"on {os.cpu_count()} cores (other jobs on the machine inflate every time above)")
    return 0


def dask_speedup(pts: list) -> None:
    """Wall time of the same points through run_sweep on a LocalCluster of 1 and of 2 workers."""
    from distributed import LocalCluster

    from bimodal.calibration.sweep import SweepPoint, run_sweep

    setups = {r: default_setup(r) for r in ROADS}
    points = [SweepPoint(r, ratio, f, s) for r, ratio, f, s in pts]
    walls, busy, sumo = {}, {}, {}
    for n in (1, 2):
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
            run_sweep(setups, points[:2 * n], None, scheduler=cl.scheduler_address, progress=False)  # warm-up
            t0 = time.perf_counter()
            res = run_sweep(setups, points, None, scheduler=cl.scheduler_address, progress=False)
            walls[n] = time.perf_counter() - t0
            sumo[n] = sum(r["sumo_wall_s"] for r in res.values())
            busy[n] = sumo[n] / (n * walls[n])
    print(f"Dask LocalCluster, {len(points)} balanced points: 1 worker {walls[1]:.1f} s, 2 workers {walls[2]:.1f} s, "
          f"speed-up {walls[1] / walls[2]:.2f}x (target >= 1.7x)")
    print(f"  workers busy in SUMO {busy[1]:.0%} / {busy[2]:.0%} of the wall time; SUMO seconds for the same points "
          f"{sumo[1]:.1f} (1 worker) vs {sumo[2]:.1f} (2 workers): the ratio {sumo[2] / sumo[1]:.2f} is the per-point "
          f"slow-down from sharing the cores (1.00 on an idle machine with >= 2 free cores)")


if __name__ == "__main__":
    sys.exit(main())
