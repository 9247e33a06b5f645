"""One seed of one plan in SUMO, the per-seed cache, and seeds in parallel (SPEC section 10).

One seed = one SUMO run (libsumo in this process, else traci) of the exported network
with the background demand and the plan's trucks drawn for that seed:

* everything is scheduled over ``[0, warmup + measure + drain_max)``; edge times are
  measured over the measured window ``[warmup, warmup + measure)`` by three SUMO
  ``edgeData`` outputs (all vehicles, ``vTypes="car"``, ``vTypes="truck"``): SUMO's
  ``traveltime`` = edge length / mean speed, where the mean speed counts the time a
  vehicle stands (so a truck's stop is in it);
* after the measured window the run continues (traffic still arriving) until every truck
  scheduled in the window has arrived, or until ``drain_max``: those trucks' trips
  (arrival - scheduled departure, insertion delay included) give the simulated parcel
  latency; trucks not arrived by then are "unfinished" (counted with their time so far);
* health: the share of the background scheduled before the window's end that SUMO
  inserted by then, the insertion backlog (vehicles waiting to enter, sampled every
  ``backlog_sample_s``) at the window's start and end, teleports by kind (jam, yield,
  wrong lane) and collisions, trucks unfinished, truck stops made, the vehicles on the
  road at the window's start and end. Whether a run is **gridlocked** is judged from these
  by a :class:`GridlockRule` when it is reported (not part of the record: the rule can
  change without simulating again): its insertion backlog grows over the window by more
  than ``backlog_share`` of the vehicles due in it, or the vehicles in the system (waiting
  + on the road: queues inside the network, as at priority junctions) grow by more than
  ``filling_share`` of them, either by at least ``min_vehicles``. A gridlocked run's edge
  times are reported, never averaged as a latency.

Cache: one JSON record per (set-up, seed), ``<cache>/validation/<setup hash[:16]>/seed-<k>.json``,
written atomically with the full set-up hash and a checksum; a killed run resumes without
re-simulating finished seeds, and a foreign or damaged record is refused with
:class:`ValidationCacheError`. Seeds run in local worker processes (spawned, each one SUMO,
dying with their parent; the calibration's helpers) or on Dask.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
import threading
import time
import xml.etree.ElementTree as ET
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .._dask import client_for
from .._processes import die_with_parent, stop_pool
from ..calibration.road import (CAR, TRUCK, VehicleType, _scratch_dir, _sim_api, _SIM_LOCK, _remove_dead_entries,
                                remove_stale_temporaries, sumo_binary, sumo_version)
from ..calibration.sweep import _RECORD_TMP
from ..errors import InputError, SumoError, ValidationCacheError
from ..fileio import atomic_write_text
from .demand import draw_departures, draw_truck_stops

__all__ = ["RunSettings", "GridlockRule", "SeedSetup", "simulate_seed", "SeedCache", "ValidationCacheError", "run_seeds",
           "RECORD_SCHEMA"]

RECORD_SCHEMA = "bimodal.validation-seed/1"
RUNNER_VERSION = 3  # 2: vehicles on the road sampled; 3: gridlock judged at report time


@dataclass(frozen=True)
class GridlockRule:
    """When a run counts as gridlocked (see the module docstring)."""

    backlog_share: float = 0.01
    # a 10-minute warm-up leaves Sioux Falls in links mode still filling by 3-7 % of the
    # window's vehicles over a 20-minute window; priority junctions grow it by ~65 %
    filling_share: float = 0.10
    min_vehicles: int = 25

    def judge(self, health: Mapping[str, Any]) -> tuple[bool, list[str]]:
        """(gridlocked, the reasons) of one run's health."""
        due = max(int(health["vehicles_due_in_window"]), 1)
        grow, fill = int(health["backlog_growth"]), int(health["in_system_growth"])
        reasons = []
        if grow > max(self.backlog_share * due, self.min_vehicles):
            reasons.append(f"insertion backlog grew by {grow} ({100 * grow / due:.1f}% of the {due} vehicles due in "
                           f"the window; limit {100 * self.backlog_share:g}%, at least {self.min_vehicles})")
        if fill > max(self.filling_share * due, self.min_vehicles):
            reasons.append(f"vehicles in the system grew by {fill} ({100 * fill / due:.1f}% of the {due} due; "
                           f"limit {100 * self.filling_share:g}%, at least {self.min_vehicles})")
        return bool(reasons), reasons


@dataclass(frozen=True)
class RunSettings:
    """How one seed is simulated (every value recorded in the set-up hash)."""

    warmup_s: float = 15 * 60.0
    measure_s: float = 60 * 60.0
    drain_max_s: float = 30 * 60.0
    stop_duration_s: float = 60.0  # as on the calibration road
    stop_length_m: float = 10.0
    step_length_s: float = 1.0
    time_to_teleport_s: float = 300.0  # SUMO's default
    collision_action: str = "teleport"  # SUMO's default
    depart_lane: str = "best"
    depart_speed: str = "max"
    backlog_sample_s: float = 60.0

    def __post_init__(self) -> None:
        for name in ("warmup_s", "drain_max_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InputError(f"{name}: expected a number of seconds >= 0, got {v!r}", parameter=name, value=v)
        for name in ("measure_s", "stop_duration_s", "stop_length_m", "step_length_s", "backlog_sample_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"{name}: expected a number > 0, got {v!r}", parameter=name, value=v)

    @property
    def horizon_s(self) -> float:
        return self.warmup_s + self.measure_s + self.drain_max_s


@dataclass(frozen=True)
class SeedSetup:
    """Everything one plan's simulation depends on (hashed into the cache key).

    Routes are edge-index tuples into ``edge_ids``; rates are vehicles per hour.
    """

    label: str
    net_path: str
    net_hash: str
    edge_ids: tuple[str, ...]
    length_m: tuple[float, ...]
    bg_routes: tuple[tuple[int, ...], ...]
    bg_rate_veh_h: tuple[float, ...]
    truck_paths: tuple[tuple[int, ...], ...]
    truck_rate_veh_h: tuple[float, ...]
    settings: RunSettings = field(default_factory=RunSettings)
    car: VehicleType = CAR
    truck: VehicleType = TRUCK

    def describe(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("net_path")
        d.pop("label")
        return d

    def setup_hash(self) -> str:
        doc = {"setup": self.describe(), "sumo_version": sumo_version(), "runner": RUNNER_VERSION}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def sumo_seed(setup_hash: str, seed: int) -> int:
    """SUMO's (and numpy's) seed for one seed of one set-up."""
    return int.from_bytes(hashlib.sha256(f"{setup_hash}|{int(seed)}".encode()).digest()[:4], "big") & 0x7FFFFFFF


# ------------------------------------------------------------------------------ files
def write_inputs(setup: SeedSetup, seed_value: int, folder: Path) -> dict[str, Any]:
    """Write the seed's routes and edgeData files into ``folder``; return the schedule."""
    st = setup.settings
    rng = np.random.default_rng(seed_value)
    H = st.horizon_s
    bg_dep, bg_route = draw_departures(np.asarray(setup.bg_rate_veh_h, dtype=float), H, rng)
    tr_dep, tr_path = draw_departures(np.asarray(setup.truck_rate_veh_h, dtype=float), H, rng)
    L = np.asarray(setup.length_m)
    min_end = st.stop_length_m + setup.truck.length_m
    ids = setup.edge_ids
    lines = ["<routes>", "    " + setup.car.xml(), "    " + setup.truck.xml()]
    for i, r in enumerate(setup.bg_routes):
        lines.append(f'    <route id="b{i}" edges="{" ".join(ids[e] for e in r)}"/>')
    for i, p in enumerate(setup.truck_paths):
        lines.append(f'    <route id="p{i}" edges="{" ".join(ids[e] for e in p)}"/>')
    # merge the two sorted schedules
    dep = np.concatenate([bg_dep, tr_dep])
    is_truck = np.concatenate([np.zeros(bg_dep.size, bool), np.ones(tr_dep.size, bool)])
    idx = np.concatenate([np.arange(bg_dep.size), np.arange(tr_dep.size)])
    order = np.lexsort((idx, is_truck, dep))
    common = f'departLane="{st.depart_lane}" departSpeed="{st.depart_speed}"'
    half = st.stop_length_m
    for j in order.tolist():
        d = dep[j]
        i = int(idx[j])
        if not is_truck[j]:
            lines.append(f'    <vehicle id="bg.{i}" type="car" route="b{int(bg_route[i])}" depart="{d:.2f}" {common}/>')
            continue
        p = int(tr_path[i])
        edges = setup.truck_paths[p]
        ends = draw_truck_stops(L[list(edges)], min_end, rng)
        stops = "".join(f'<stop lane="{ids[e]}_0" startPos="{max(0.0, x - half):.2f}" endPos="{x:.2f}" '
                        f'duration="{st.stop_duration_s:g}"/>' for e, x in zip(edges, ends.tolist()))
        lines.append(f'    <vehicle id="truck.{i}" type="truck" route="p{p}" depart="{d:.2f}" {common}>{stops}</vehicle>')
    lines.append("</routes>")
    (folder / "v.rou.xml").write_text("\n".join(lines) + "\n", encoding="utf-8")
    W, M = st.warmup_s, st.measure_s
    add = ["<additional>"]
    for name, types in (("all", None), ("car", setup.car.id), ("truck", setup.truck.id)):
        vt = f' vTypes="{types}"' if types else ""
        add.append(f'    <edgeData id="{name}" file="{folder / f"ed_{name}.xml"}" begin="{W:g}" end="{W + M:g}" '
                   f'excludeEmpty="false" withInternal="false"{vt}/>')
    add.append("</additional>")
    (folder / "v.add.xml").write_text("\n".join(add) + "\n", encoding="utf-8")
    return {"bg_depart_s": bg_dep, "bg_route": bg_route, "truck_depart_s": tr_dep, "truck_path": tr_path}


def read_edge_data(path: Path, edge_ids: Sequence[str]) -> dict[str, list]:
    """Per edge (in ``edge_ids`` order): SUMO's traveltime (None without vehicles), counts, sampled seconds."""
    index = {s: k for k, s in enumerate(edge_ids)}
    n = len(edge_ids)
    tt: list[float | None] = [None] * n
    count = [0] * n
    sampled = [0.0] * n
    for iv in ET.parse(path).getroot().iter("interval"):
        for e in iv.iter("edge"):
            k = index.get(e.get("id"))
            if k is None:
                continue
            s = float(e.get("sampledSeconds", 0.0))
            sampled[k] = s
            count[k] = int(float(e.get("entered", 0))) + int(float(e.get("departed", 0)))
            t = e.get("traveltime")
            tt[k] = float(t) if t is not None and s > 0 else None
    return {"traveltime_s": tt, "count": count, "sampled_s": sampled}


# ------------------------------------------------------------------------------ one seed
def simulate_seed(setup: SeedSetup, seed: int, *, stop_output: bool = False) -> dict[str, Any]:
    """Run one seed of ``setup`` in this process and return its record (see the module docstring).

    ``stop_output`` adds every truck's completed stops (``stops``: vehicle id -> edge ids).

    Raises
    ------
    SumoError
        SUMO is missing or the simulation fails.
    """
    st = setup.settings
    h = setup.setup_hash()
    sseed = sumo_seed(h, seed)
    api, api_name = _sim_api()
    folder = _scratch_dir() / f"val-{h[:12]}-{int(seed)}-{threading.get_ident()}"
    folder.mkdir(parents=True, exist_ok=True)
    try:
        sched = write_inputs(setup, sseed, folder)
        args = [sumo_binary() if api_name == "traci" else "sumo", "-n", setup.net_path, "-r", str(folder / "v.rou.xml"),
                "-a", str(folder / "v.add.xml"), "--seed", str(sseed), "--step-length", f"{st.step_length_s:g}",
                "--time-to-teleport", f"{st.time_to_teleport_s:g}", "--collision.action", st.collision_action,
                "--stop-output", str(folder / "stops.xml"),
                "--no-step-log", "true", "--duration-log.disable", "true", "--no-warnings", "true"]
        with _SIM_LOCK:
            rec = _step(api, api_name, args, setup, sched, folder)
        rec.update({"seed": int(seed), "sumo_seed": sseed, "label": setup.label, "api": api_name})
        rec.update(_read_outputs(setup, sched, folder, rec, stop_output))
        return rec
    finally:
        import shutil

        shutil.rmtree(folder, ignore_errors=True)


def _stat(sim, name: str) -> int:
    try:
        return int(float(sim.getParameter("", name)))
    except Exception:  # a statistic this SUMO does not have
        return 0


def _step(api, api_name: str, args: list[str], setup: SeedSetup, sched: dict, folder: Path) -> dict[str, Any]:
    st = setup.settings
    W, M = st.warmup_s, st.measure_s
    end_measure = W + M
    cap = st.horizon_s
    dt = st.step_length_s
    tr_dep = sched["truck_depart_s"]
    measured = (tr_dep >= W) & (tr_dep < end_measure)
    n_measured = int(measured.sum())
    arrival = np.full(tr_dep.size, np.nan)
    sample_every = max(1, int(round(st.backlog_sample_s / dt)))
    backlog: list[tuple[float, int, int]] = []  # (time, waiting to enter, on the road)
    trucks_inserted_by_end = 0
    inserted_by_end = None
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        api.start(args)
    except Exception as err:
        raise SumoError(f"SUMO failed to start for {setup.label}: {err}") from err
    try:
        sim, step = api.simulation, api.simulationStep
        k, t = 0, 0.0
        trucks_departed = 0
        left = n_measured
        while t < end_measure or (t < cap and left > 0):
            step()
            k += 1
            t = k * dt
            for v in sim.getDepartedIDList():
                if v.startswith("truck."):
                    trucks_departed += 1
            for v in sim.getArrivedIDList():
                if v.startswith("truck."):
                    i = int(v[6:])
                    arrival[i] = t - dt
                    if measured[i]:
                        left -= 1
            if k % sample_every == 0:
                backlog.append((t, len(sim.getPendingVehicles()), api.vehicle.getIDCount()))
            if inserted_by_end is None and t >= end_measure:
                inserted_by_end = _stat(sim, "stats.vehicles.inserted")
                trucks_inserted_by_end = trucks_departed
                pending = sim.getPendingVehicles()
                backlog_end = len(pending)
                running_end = api.vehicle.getIDCount()
                backlog_by_edge = _first_edges(pending, setup, sched)
        if inserted_by_end is None:  # cannot happen: the loop runs to end_measure
            inserted_by_end, trucks_inserted_by_end, backlog_end = _stat(sim, "stats.vehicles.inserted"), trucks_departed, 0
            running_end = 0
            backlog_by_edge = {}
        tele = {kind: _stat(sim, f"stats.teleports.{kind}") for kind in ("total", "jam", "yield", "wrongLane")}
        collisions = _stat(sim, "stats.safety.collisions")
        end_time = float(sim.getTime())
    except BaseException as err:
        try:
            api.close()
        except Exception:
            pass
        if not isinstance(err, Exception):
            raise
        raise SumoError(f"SUMO failed for {setup.label}: {err}") from err
    try:
        api.close()
    except Exception as err:
        raise SumoError(f"SUMO failed to close for {setup.label}: {err}") from err
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0 if api_name == "libsumo" else None
    bg_dep = sched["bg_depart_s"]
    bg_sched = int((bg_dep < end_measure).sum())
    bg_in_window = int(((bg_dep >= W) & (bg_dep < end_measure)).sum())
    bg_inserted = inserted_by_end - trucks_inserted_by_end
    backlog_start, running_start = _backlog_at(backlog, W)
    growth = backlog_end - backlog_start
    filling = (backlog_end + running_end) - (backlog_start + running_start)
    scheduled_in_window = bg_in_window + n_measured
    done = ~np.isnan(arrival)
    sched["truck_done"] = done
    trip = np.where(done, arrival, end_time) - tr_dep
    paths = sched["truck_path"]
    per_path = []
    for p in range(len(setup.truck_paths)):
        sel = measured & (paths == p)
        fin = sel & done
        per_path.append({"n_measured": int(sel.sum()), "n_finished": int(fin.sum()),
                         "mean_trip_s": float(trip[sel].mean()) if sel.any() else None,
                         "mean_trip_all_s": float(trip[(paths == p) & done].mean()) if ((paths == p) & done).any()
                         else None})
    return {
        "health": {
            "background_scheduled": bg_sched,
            "background_inserted": int(bg_inserted),
            "share_inserted": float(bg_inserted / bg_sched) if bg_sched else 1.0,
            "backlog_at_measure_start": int(backlog_start),
            "backlog_at_end": int(backlog_end),
            "backlog_growth": int(growth),
            "backlog_at_end_by_edge": backlog_by_edge,
            "running_at_measure_start": int(running_start),
            "running_at_end": int(running_end),
            "in_system_growth": int(filling),
            "vehicles_due_in_window": int(scheduled_in_window),
            "teleports": {"jam": tele["jam"], "yield": tele["yield"], "wrong_lane": tele["wrongLane"],
                          "total": tele["total"]},
            "collisions": collisions,
            "trucks_measured": n_measured,
            "trucks_unfinished": int((measured & ~done).sum()),
        },
        "backlog": backlog,
        "trucks": {"per_path": per_path,
                   "mean_trip_s": float(trip[measured].mean()) if n_measured else None},
        "end_time_s": end_time,
        "sumo_wall_s": wall,
        "sumo_cpu_s": cpu,
    }


def _first_edges(pending: Sequence[str], setup: SeedSetup, sched: dict) -> dict[str, int]:
    """Vehicles waiting to be inserted, per the SUMO id of the edge they are to enter on."""
    out: dict[str, int] = {}
    for v in pending:
        kind, _, i = v.partition(".")
        if kind == "bg":
            e = setup.bg_routes[int(sched["bg_route"][int(i)])][0]
        elif kind == "truck":
            e = setup.truck_paths[int(sched["truck_path"][int(i)])][0]
        else:
            continue
        out[setup.edge_ids[e]] = out.get(setup.edge_ids[e], 0) + 1
    return dict(sorted(out.items()))


def _backlog_at(samples: list[tuple[float, int, int]], t: float) -> tuple[int, int]:
    """(waiting to enter, on the road) at the last sample at or before ``t``; (0, 0) before any."""
    before = [(n, r) for s, n, r in samples if s <= t + 1e-9]
    return before[-1] if before else (0, 0)


def _read_outputs(setup: SeedSetup, sched: dict, folder: Path, rec: dict, stop_output: bool) -> dict[str, Any]:
    ids = setup.edge_ids
    edges = {name: read_edge_data(folder / f"ed_{name}.xml", ids) for name in ("all", "car", "truck")}
    stops: dict[str, list[str]] = {}
    root = ET.parse(folder / "stops.xml").getroot()
    for s in root.iter("stopinfo"):
        stops.setdefault(s.get("id"), []).append(s.get("lane", "").rsplit("_", 1)[0])
    # completed stops of the measured trucks that arrived: one per edge of their path
    tr_dep = sched["truck_depart_s"]
    W, E = setup.settings.warmup_s, setup.settings.warmup_s + setup.settings.measure_s
    made = expected = 0
    for i in np.flatnonzero((tr_dep >= W) & (tr_dep < E) & sched["truck_done"]).tolist():
        path = setup.truck_paths[int(sched["truck_path"][i])]
        on_path = {ids[x] for x in path}
        expected += len(path)
        made += sum(1 for e in stops.get(f"truck.{i}", []) if e in on_path)
    out: dict[str, Any] = {"edges": edges, "truck_stops": {"made": made, "expected": expected}}
    if stop_output:
        out["stops"] = stops
    return out


# ------------------------------------------------------------------------------ cache
def _checksum(rec: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(rec, sort_keys=True).encode()).hexdigest()


class SeedCache:
    """One atomically written JSON record per (set-up, seed) under ``<root>/validation/<hash[:16]>/``."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def path(self, setup_hash: str, seed: int) -> Path:
        return self.root / "validation" / setup_hash[:16] / f"seed-{int(seed)}.json"

    def write(self, setup_hash: str, seed: int, rec: Mapping[str, Any]) -> None:
        doc = {"schema": RECORD_SCHEMA, "setup_hash": setup_hash, "seed": int(seed), "checksum": _checksum(rec),
               "record": rec}
        atomic_write_text(self.path(setup_hash, seed), json.dumps(doc, sort_keys=True), parameter="cache_dir")

    def read(self, setup_hash: str, seed: int) -> dict[str, Any] | None:
        p = self.path(setup_hash, seed)
        if not p.is_file():
            return None
        hint = "delete it (or use another cache_dir) to simulate the seed again"
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValidationCacheError(f"{p}: corrupt validation record ({err}); {hint}") from err
        if not isinstance(doc, dict) or doc.get("schema") != RECORD_SCHEMA or not isinstance(doc.get("record"), dict):
            raise ValidationCacheError(f"{p}: not a validation seed record (schema {RECORD_SCHEMA!r}); {hint}")
        if doc.get("setup_hash") != setup_hash or doc.get("seed") != int(seed):
            raise ValidationCacheError(f"{p}: foreign validation record (set-up {str(doc.get('setup_hash'))[:12]}, "
                                       f"seed {doc.get('seed')!r}; expected {setup_hash[:12]}, seed {seed}); {hint}")
        if doc.get("checksum") != _checksum(doc["record"]):
            raise ValidationCacheError(f"{p}: corrupt validation record (checksum mismatch); {hint}")
        return doc["record"]

    def remove_debris(self) -> None:
        base = self.root / "validation"
        try:
            folders = [e.path for e in os.scandir(base) if e.is_dir(follow_symlinks=False)]
        except OSError:
            return
        for f in folders:
            _remove_dead_entries(Path(f), _RECORD_TMP)


# ------------------------------------------------------------------------------ parallel
@dataclass(frozen=True)
class Task:
    setup: SeedSetup
    seed: int


def _run_task(setup: SeedSetup, seed: int, cache_root: str | None, setup_hash: str) -> dict[str, Any]:
    rec = simulate_seed(setup, seed)
    if cache_root is not None:
        SeedCache(cache_root).write(setup_hash, seed, rec)
    return rec


def run_seeds(tasks: Sequence[Task], cache: SeedCache | None, workers: int = 2, scheduler: Any = None,
              progress: bool = True, on_done: Callable[[Task, dict], None] | None = None) -> dict[tuple[str, int], dict]:
    """Run every (set-up, seed) the cache does not hold; return (setup hash, seed) -> record."""
    remove_stale_temporaries()
    if cache is not None:
        cache.remove_debris()
    out: dict[tuple[str, int], dict] = {}
    todo: list[tuple[Task, str]] = []
    for t in tasks:
        h = t.setup.setup_hash()
        if (h, t.seed) in out:
            continue
        rec = cache.read(h, t.seed) if cache is not None else None
        if rec is not None:
            out[(h, t.seed)] = rec
        else:
            todo.append((t, h))
    if not todo:
        return out
    cache_root = str(cache.root) if cache is not None else None
    prog = tid = None
    if progress:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        prog = Progress(TextColumn("[bold]validate"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        console=Console(stderr=True))
        prog.start()
        tid = prog.add_task("seeds", total=len(out) + len(todo), completed=len(out))

    def done(t: Task, h: str, rec: dict) -> None:
        out[(h, t.seed)] = rec
        if on_done is not None:
            on_done(t, rec)
        if prog is not None:
            prog.advance(tid)

    try:
        if scheduler is not None:
            _run_dask(todo, cache, scheduler, done)
        elif workers <= 1 or len(todo) == 1:
            for t, h in todo:
                done(t, h, _run_task(t.setup, t.seed, cache_root, h))
        else:
            _run_pool(todo, cache_root, workers, done)
    finally:
        if prog is not None:
            prog.stop()
    return out


def _run_pool(todo, cache_root, workers, done) -> None:
    ctx = mp.get_context("spawn")  # each child its own libsumo; the parent may have one too
    pool = ProcessPoolExecutor(max_workers=int(min(workers, len(todo))), mp_context=ctx,
                               initializer=die_with_parent, initargs=(os.getpid(),))
    try:
        futs = {pool.submit(_run_task, t.setup, t.seed, cache_root, h): (t, h) for t, h in todo}
        pending = set(futs)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                t, h = futs[f]
                try:
                    rec = f.result()
                except BrokenProcessPool as err:
                    raise SumoError(f"a SUMO worker process died while running {t.setup.label} seed {t.seed} "
                                    "(killed, or SUMO crashed); finished seeds are cached: rerun to resume") from err
                done(t, h, rec)
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _run_dask(todo, cache, scheduler, done) -> None:
    with client_for(scheduler) as client:
        from distributed import as_completed

        futs = {client.submit(_run_task, t.setup, t.seed, None, h, pure=False): (t, h) for t, h in todo}
        for f in as_completed(list(futs)):
            t, h = futs[f]
            rec = f.result()
            if cache is not None:
                cache.write(h, t.seed, rec)
            done(t, h, rec)
