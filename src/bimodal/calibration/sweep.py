"""Sweep grids, the on-disk point cache, and running points locally or on Dask.

The cache holds one JSON file per finished point, ``<cache>/points/<road>/<key>.json``,
written atomically (temporary file + rename) by whoever finished the point. A record
carries the hash of the full class set-up and SUMO version (:meth:`ClassSetup.config_hash`)
and a checksum of its content, so a record from another configuration ("foreign") or a
damaged one is detected and reported with :class:`CalibrationCacheError`, never used. A
sweep killed at any moment therefore resumes: finished points are read back, unfinished
ones rerun, and no point can appear twice (one file per key). The temporary file of a
record whose writer was killed is removed by the next sweep on the cache.

Local worker processes end with the sweep's process, however it ends: an exception or an
interrupt (KeyboardInterrupt, which the CLI makes of SIGTERM) terminates them before it
propagates, and each worker dies with its parent even when the parent is killed with
SIGKILL (Linux: ``prctl(PR_SET_PDEATHSIG)``; everywhere: a thread that polls the parent
process id). Dask workers belong to their cluster and are left running.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
import re
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .._dask import client_for
from .._processes import die_with_parent, stop_pool
from ..errors import CalibrationCacheError, InputError, SumoError
from ..fileio import atomic_write_text
from .road import ROADS, ClassSetup, _remove_dead_entries, build_net, record_is_valid, remove_stale_temporaries, run_point

__all__ = [
    "GRIDS",
    "Grid",
    "SweepPoint",
    "grid_points",
    "make_grid",
    "point_key",
    "PointCache",
    "run_sweep",
]

RECORD_SCHEMA = "bimodal.calibration-point/1"

#: the temporary file of a record being written (bimodal.fileio.atomic_output's name)
_RECORD_TMP = re.compile(r"\..+\.json\.tmp-(\d+)-[0-9a-f]{8}")


@dataclass(frozen=True)
class Grid:
    """A sweep grid: log-spaced truck ratios x total flows per class."""

    name: str
    n_ratios: int
    ratio_min: float
    ratio_max: float
    flow_step_veh_h: Mapping[str, float]
    min_flow_veh_h: float = 10.0

    def ratios(self) -> np.ndarray:
        if self.n_ratios == 1:
            return np.array([self.ratio_min])
        return np.round(np.geomspace(self.ratio_min, self.ratio_max, self.n_ratios), 9)

    def flows(self, road: str) -> np.ndarray:
        """``min_flow``, then multiples of the step up to the class maximum (paper: 10, 20, ...)."""
        step = float(self.flow_step_veh_h[road])
        fmax = ROADS[road].max_total_flow_veh_h
        multiples = np.arange(1, int(math.floor(fmax / step + 1e-9)) + 1) * step
        flows = np.unique(np.concatenate([[self.min_flow_veh_h], multiples]))
        return flows[(flows >= self.min_flow_veh_h) & (flows <= fmax + 1e-9)]

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "n_ratios": self.n_ratios,
            "ratio_min": self.ratio_min,
            "ratio_max": self.ratio_max,
            "ratios": [float(r) for r in self.ratios()],
            "flow_step_veh_h": dict(self.flow_step_veh_h),
            "min_flow_veh_h": self.min_flow_veh_h,
            "max_flow_veh_h": {r: ROADS[r].max_total_flow_veh_h for r in self.flow_step_veh_h},
            "ratio_spacing": "log (geomspace), rounded to 9 decimals",
        }


GRIDS: dict[str, Grid] = {
    # CI: both classes in well under 2 minutes on 2 cores
    "quick": Grid("quick", 4, 0.001, 0.1, {"two-lane": 500.0, "three-lane": 1000.0}),
    "default": Grid("default", 10, 0.001, 0.1, {"two-lane": 50.0, "three-lane": 50.0}),
    "paper": Grid("paper", 10, 0.001, 0.1, {"two-lane": 10.0, "three-lane": 10.0}),
}


def make_grid(grid: str, ratios: int | None = None, flow_step_veh_h: float | None = None) -> Grid:
    """A named grid, optionally with another number of ratios or flow step (all classes)."""
    if grid not in GRIDS:
        raise InputError(f"grid: expected one of {', '.join(sorted(GRIDS))}, got {grid!r}", parameter="grid", value=grid)
    g = GRIDS[grid]
    if ratios is not None:
        if not (isinstance(ratios, (int, np.integer)) and not isinstance(ratios, bool) and ratios >= 1):
            raise InputError(f"ratios: expected an integer >= 1, got {ratios!r}", parameter="ratios", value=ratios)
        g = Grid(g.name, int(ratios), g.ratio_min, g.ratio_max, g.flow_step_veh_h, g.min_flow_veh_h)
    if flow_step_veh_h is not None:
        if not (isinstance(flow_step_veh_h, (int, float)) and not isinstance(flow_step_veh_h, bool)
                and math.isfinite(flow_step_veh_h) and flow_step_veh_h > 0):
            raise InputError(f"flow_step_veh_h: expected a number of veh/h > 0, got {flow_step_veh_h!r}",
                             parameter="flow_step_veh_h", value=flow_step_veh_h)
        g = Grid(g.name, g.n_ratios, g.ratio_min, g.ratio_max,
                 {r: float(flow_step_veh_h) for r in g.flow_step_veh_h}, g.min_flow_veh_h)
    return g


@dataclass(frozen=True)
class SweepPoint:
    """One point to simulate; ``stop_above_s`` is its early-stop limit (not part of its key)."""

    road: str
    ratio: float
    total_flow_veh_h: float
    seed: int
    stop_above_s: float | None = None

    @property
    def key(self) -> str:
        return point_key(self.road, self.ratio, self.total_flow_veh_h, self.seed)

    def cost(self) -> float:
        """Rough relative cost (vehicle-steps) for big-first ordering."""
        road = ROADS[self.road]
        congestion = 1.0 + 20.0 * self.ratio * self.total_flow_veh_h / road.max_total_flow_veh_h
        return self.total_flow_veh_h * road.duration_s * road.length_m * congestion


def point_key(road: str, ratio: float, total_flow_veh_h: float, seed: int) -> str:
    """File-name key of a point: ``r<ratio>_f<flow>_s<seed>``."""
    return f"r{ratio:.9g}_f{total_flow_veh_h:.9g}_s{int(seed)}"


def grid_points(grid: Grid, roads: Sequence[str], seed: int) -> list[SweepPoint]:
    return [
        SweepPoint(road, float(r), float(f), int(seed))
        for road in roads
        for r in grid.ratios()
        for f in grid.flows(road)
    ]


def _checksum(point: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(point, sort_keys=True).encode()).hexdigest()


class PointCache:
    """One atomically written JSON record per finished point under ``<root>/points/<road>/``."""

    def __init__(self, root: str | Path, config_hashes: Mapping[str, str]):
        self.root = Path(root)
        self.config_hashes = dict(config_hashes)

    def path(self, p: SweepPoint) -> Path:
        return self.root / "points" / p.road / f"{p.key}.json"

    def write(self, p: SweepPoint, point: Mapping[str, Any]) -> None:
        write_record(self.path(p), self.config_hashes[p.road], p.key, point)

    def remove_debris(self) -> None:
        """Remove the temporary files of records (and run logs) whose writing process is gone."""
        folders = [self.root / "runs"]
        try:
            folders += [e.path for e in os.scandir(self.root / "points") if e.is_dir(follow_symlinks=False)]
        except OSError:
            pass
        for folder in folders:
            _remove_dead_entries(Path(folder), _RECORD_TMP)

    def read(self, p: SweepPoint) -> dict[str, Any] | None:
        """The cached record of ``p``, None if absent.

        Raises
        ------
        CalibrationCacheError
            If the file is corrupt or from another configuration.
        """
        path = self.path(p)
        if not path.is_file():
            return None
        return read_record(path, self.config_hashes[p.road], p.key)


def write_record(path: Path, config_hash: str, key: str, point: Mapping[str, Any]) -> None:
    doc = {"schema": RECORD_SCHEMA, "config_hash": config_hash, "key": key, "checksum": _checksum(point), "point": point}
    atomic_write_text(path, json.dumps(doc, sort_keys=True), parameter="cache_dir")


def read_record(path: Path, config_hash: str, key: str) -> dict[str, Any]:
    hint = "delete it (or use another cache_dir) to recompute the point"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CalibrationCacheError(f"{path}: corrupt calibration record ({err}); {hint}") from err
    if not isinstance(doc, dict) or doc.get("schema") != RECORD_SCHEMA or not isinstance(doc.get("point"), dict):
        raise CalibrationCacheError(f"{path}: not a calibration point record (schema {RECORD_SCHEMA!r}); {hint}")
    if doc.get("config_hash") != config_hash:
        raise CalibrationCacheError(
            f"{path}: foreign calibration record (made with another road/vehicle set-up or SUMO version: "
            f"config hash {str(doc.get('config_hash'))[:12]}, this sweep {config_hash[:12]}); {hint}"
        )
    if doc.get("key") != key:
        raise CalibrationCacheError(f"{path}: record is for point {doc.get('key')!r}, not {key!r}; {hint}")
    point = doc["point"]
    if doc.get("checksum") != _checksum(point) or not record_is_valid(point):
        raise CalibrationCacheError(f"{path}: corrupt calibration record (checksum mismatch); {hint}")
    return point


# ---------------------------------------------------------------------- execution
def _run_one(setup: ClassSetup, p: SweepPoint, cache_root: str | None, config_hash: str) -> tuple[str, str, dict]:
    """Task body (worker process or Dask worker): run a point, store it if a cache is given."""
    rec = run_point(setup, p.ratio, p.total_flow_veh_h, p.seed, stop_above_s=p.stop_above_s)
    if cache_root is not None:
        write_record(Path(cache_root) / "points" / p.road / f"{p.key}.json", config_hash, p.key, rec)
    return p.road, p.key, rec


def _progress(total: int, done: int, enabled: bool):
    if not enabled:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    class _Rate(TextColumn):
        def render(self, task):  # points per second over the run so far
            from rich.text import Text

            sp = task.finished_speed or task.speed
            return Text(f"{sp:.2f} pt/s" if sp else "-- pt/s")

    prog = Progress(
        TextColumn("[bold]calibrate"), BarColumn(), MofNCompleteColumn(), _Rate(""),
        TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
    )
    return prog


def run_sweep(
    setups: Mapping[str, ClassSetup],
    points: Sequence[SweepPoint],
    cache: PointCache | None,
    workers: int = 2,
    scheduler: str | Any | None = None,
    progress: bool = True,
    on_point: Callable[[SweepPoint, dict], None] | None = None,
) -> dict[str, dict]:
    """Run every point not yet cached; return key -> record for all points (``road/key``).

    Parameters
    ----------
    setups
        Road class -> set-up.
    points
        The points to have.
    cache
        Where finished points are read from and stored (None: in memory only).
    workers
        Local worker processes (ignored with ``scheduler``).
    scheduler
        A Dask scheduler address (``tcp://host:port``) or a ``distributed.Client``.
    progress
        Show a rich progress bar.
    """
    remove_stale_temporaries()
    if cache is not None:
        cache.remove_debris()
    results: dict[str, dict] = {}
    todo: list[SweepPoint] = []
    seen: set[str] = set()
    for p in points:
        k = f"{p.road}/{p.key}"
        if k in seen:
            continue
        seen.add(k)
        rec = cache.read(p) if cache is not None else None
        if rec is not None:
            results[k] = rec
        else:
            todo.append(p)
    todo.sort(key=lambda p: -p.cost())  # big first: better load balance at the end
    if not todo:
        return results
    for s in {p.road for p in todo}:
        build_net(setups[s])  # fail early (missing SUMO) and build each net once
    hashes = {r: s.config_hash() for r, s in setups.items()}
    cache_root = str(cache.root) if cache is not None else None
    prog = _progress(len(seen), len(results), progress)
    task_id = None
    if prog is not None:
        prog.start()
        task_id = prog.add_task("points", total=len(seen), completed=len(results))

    def done(p: SweepPoint, rec: dict) -> None:
        results[f"{p.road}/{p.key}"] = rec
        if on_point is not None:
            on_point(p, rec)
        if prog is not None:
            prog.advance(task_id)

    try:
        if scheduler is not None:
            _run_dask(setups, todo, cache, cache_root, hashes, scheduler, done)
        elif workers <= 1:
            for p in todo:
                _, _, rec = _run_one(setups[p.road], p, cache_root, hashes[p.road])
                done(p, rec)
        else:
            _run_pool(setups, todo, cache_root, hashes, workers, done)
    finally:
        if prog is not None:
            prog.stop()
    return results


def _run_pool(setups, todo, cache_root, hashes, workers, done) -> None:
    # spawn: the parent never touches libsumo, and each child gets its own singleton
    ctx = mp.get_context("spawn")
    by_future = {}
    pool = ProcessPoolExecutor(max_workers=int(workers), mp_context=ctx, initializer=die_with_parent,
                               initargs=(os.getpid(),))
    try:
        it = iter(todo)
        # keep a bounded queue in flight so a kill loses at most the running points
        for p in it:
            by_future[pool.submit(_run_one, setups[p.road], p, cache_root, hashes[p.road])] = p
            if len(by_future) >= 2 * workers:
                break
        while by_future:
            finished, _ = wait(list(by_future), return_when=FIRST_COMPLETED)
            for fut in finished:
                p = by_future.pop(fut)
                try:
                    _, _, rec = fut.result()
                except BrokenProcessPool as err:
                    raise SumoError(
                        f"a SUMO worker process died while running {p.road} ratio={p.ratio:g} flow={p.total_flow_veh_h:g} "
                        "(killed, or SUMO crashed); finished points are cached: rerun to resume"
                    ) from err
                done(p, rec)
                nxt = next(it, None)
                if nxt is not None:
                    by_future[pool.submit(_run_one, setups[nxt.road], nxt, cache_root, hashes[nxt.road])] = nxt
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _run_dask(setups, todo, cache, cache_root, hashes, scheduler, done) -> None:
    with client_for(scheduler) as client:
        from distributed import as_completed

        futs = {}
        for p in todo:
            # workers may not share our disk: they return the record and we store it
            f = client.submit(_run_one, setups[p.road], p, None, hashes[p.road], pure=False, priority=0)
            futs[f] = p
        for f in as_completed(list(futs)):
            p = futs[f]
            try:
                _, _, rec = f.result()
            except SumoError:
                raise
            if cache is not None:
                cache.write(p, rec)
            done(p, rec)
