"""One calibration run: plan the sweep, run (or resume) it, fit it, write the model.

:func:`calibrate` is ``bimodal calibrate``. Its steps, each a function here:

1. :func:`_check_arguments`, :func:`_plan_sweep`: the points of the grid per road class,
   their class set-ups and the per-point cache;
2. :func:`_run_sweep`: simulate the points the cache does not hold (with the early stop,
   the lowest-flow points first) and log the run next to the cache;
3. :func:`_fit_classes`: the latency plane per class on its fit domain;
4. :func:`_provenance`, :func:`_write_outputs`: the latency-model document, written (and
   validated) with its figures.

Every argument, and every place the run writes to (``out``, ``plots_dir``, ``cache_dir``),
is checked before anything is simulated (:func:`_check_arguments`, :func:`_check_outputs`).
The model file and the figures folder are each replaced as a whole (the old one or the new
one, complete, whenever the run is killed).
"""

from __future__ import annotations

import json
import os
import platform
import re
import time
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

from ..errors import InputError
from ..fileio import atomic_directory, atomic_write_text, check_replaceable_dir, check_writable_dir
from ..latency import LatencyModel
from .fit import Shape, check_latency_multiple, fit_class, free_flow_latency_h, model_document, write_model
from .road import ROADS, ClassSetup, SimSettings, default_setup, setup_description, sumo_version
from .sweep import Grid, PointCache, SweepPoint, grid_points, make_grid, run_sweep

__all__ = ["calibrate", "CalibrationResult", "ROAD_CHOICES", "GRID_CHOICES"]

ROAD_CHOICES = ("two-lane", "three-lane", "all")
GRID_CHOICES = ("quick", "default", "paper")


@dataclass(frozen=True)
class CalibrationResult:
    """What one calibration produced.

    Attributes
    ----------
    points
        Road class -> list of point records (latencies in seconds), sorted by (ratio, flow).
    fits
        Road class -> :class:`~bimodal.calibration.fit.ClassFit`.
    document
        The latency-model JSON document.
    model
        The validated :class:`~bimodal.latency.LatencyModel`.
    out
        Where the model was written (None if not written).
    figures
        Paths of the PNG figures written.
    wall_s
        Wall time of the call, seconds; ``n_computed`` points were simulated (the rest came
        from the cache).
    """

    points: Mapping[str, list]
    fits: Mapping[str, Any]
    document: Mapping[str, Any]
    model: LatencyModel
    out: Path | None
    figures: tuple[Path, ...]
    wall_s: float
    n_computed: int
    n_cached: int


def calibrate(
    road: str = "all",
    grid: str = "default",
    ratios: int | None = None,
    flow_step_veh_h: float | None = None,
    seed: int = 0,
    workers: int = 2,
    scheduler: str | Any | None = None,
    cache_dir: str | Path | None = None,
    out: str | Path | None = None,
    plots_dir: str | Path | None = None,
    progress: bool = True,
    latency_multiple: float = 2.0,
    pieces: int = 3,
    early_stop: bool = True,
    shape: Shape | str = Shape.PLANE,
) -> CalibrationResult:
    """Run (or resume) a SUMO sweep, fit it and write the latency model.

    Parameters
    ----------
    road
        ``two-lane``, ``three-lane`` or ``all``.
    grid
        ``quick`` (CI), ``default`` (the shipped model) or ``paper`` (flow step 10 veh/h).
    ratios
        Number of log-spaced truck ratios in [0.001, 0.1] (overrides the grid's).
    flow_step_veh_h
        Total-flow step for every class (overrides the grid's).
    seed
        Sweep seed; each point's SUMO seed is derived from (seed, class, ratio, flow).
    workers
        Local worker processes (one SUMO each).
    scheduler
        Dask scheduler address (or a ``distributed.Client``): run the points there instead.
    cache_dir
        Folder of the per-point cache (resume); default: the user cache folder.
    out
        Latency-model JSON to write (None: not written); an existing file is replaced
        atomically.
    plots_dir
        Folder for the PNG figures (None: none). It is replaced as a whole by a folder of
        this run's figures, so it must be new, empty or a previous run's figures folder.
    progress
        Show a progress bar.
    latency_multiple
        Fit domain: points with latency below this multiple of the free-flow latency.
    pieces
        Planes of the convex piecewise-linear comparison fit.
    early_stop
        Run the lowest-flow points first, then stop every other point's simulation as soon
        as its mean latency is proven to be at least ``latency_multiple`` x their median
        latency (the fit domain's limit): such a point is outside the domain, its record
        keeps the lower bound, and the fitted model is the same as without the stop. False
        simulates every point to the end (full latency curves in the figures).
    shape
        The latency the written model makes the planner charge (SPEC section 9):
        ``plane`` (the trucks' and cars' planes) or ``max-of-planes`` (their maxima of
        ``pieces`` planes, a cone program). Either way the model carries the paper's
        all-vehicle plane, the per-type planes and the maxima of planes with the fit domain.

    Raises
    ------
    InputError
        Bad arguments, or ``out``, ``plots_dir`` or ``cache_dir`` cannot be written (all
        checked before anything is simulated; the messages name the parameter).
    SumoError
        SUMO missing or a simulation failed.
    CalibrationCacheError
        A cache record is corrupt or from another configuration.
    """
    t0 = time.perf_counter()
    _check_arguments(road, workers, seed, early_stop, latency_multiple, pieces)
    shape = Shape.parse(shape)
    g = make_grid(grid, ratios, flow_step_veh_h)
    cache_dir = _check_outputs(road, out, plots_dir, cache_dir)
    plan = _plan_sweep(road, g, seed, early_stop, cache_dir)
    sweep = _run_sweep(plan, workers, scheduler, progress, latency_multiple, early_stop)
    fits = _fit_classes(plan.roads, sweep.by_class, latency_multiple, pieces)
    provenance = _provenance(plan, sweep, road=road, grid=grid, ratios=ratios, flow_step_veh_h=flow_step_veh_h,
                             seed=seed, early_stop=early_stop, latency_multiple=latency_multiple, pieces=pieces,
                             shape=shape)
    doc = model_document(fits, provenance, shape)
    model, figures = _write_outputs(doc, fits, sweep.by_class, out, plots_dir)
    wall = time.perf_counter() - t0
    return CalibrationResult(sweep.by_class, fits, doc, model, Path(out) if out is not None else None,
                             tuple(figures), wall, sweep.n_computed, sweep.n_cached)


# ------------------------------------------------------------------------------ plan
def _check_arguments(road: str, workers: int, seed: int, early_stop: bool, latency_multiple: float,
                     pieces: int) -> None:
    """Refuse bad arguments before anything is simulated (messages name the parameter)."""
    if road not in ROAD_CHOICES:
        raise InputError(f"road: expected one of {', '.join(ROAD_CHOICES)}, got {road!r}", parameter="road", value=road)
    if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
        raise InputError(f"workers: expected an integer >= 1, got {workers!r}", parameter="workers", value=workers)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise InputError(f"seed: expected an integer >= 0, got {seed!r}", parameter="seed", value=seed)
    if not isinstance(early_stop, bool):
        raise InputError(f"early_stop: expected True or False, got {early_stop!r}", parameter="early_stop",
                         value=early_stop)
    check_latency_multiple(latency_multiple)  # before the sweep, not after it
    if not (isinstance(pieces, int) and not isinstance(pieces, bool) and pieces >= 1):
        raise InputError(f"pieces: expected an integer >= 1, got {pieces!r}", parameter="pieces", value=pieces)


#: the names of the figures a run writes into ``plots_dir`` (see :func:`.plots.plot_all`)
_FIGURE = re.compile(r"(sumo_latency|sumo_3d|residuals)_[A-Za-z0-9-]+\.png")
#: an unfinished figure of a killed run (bimodal.fileio.atomic_output's temporary name)
_FIGURE_TMP = re.compile(r"\.(sumo_latency|sumo_3d|residuals)_[A-Za-z0-9-]+\.png\.tmp-\d+-[0-9a-f]{8}")


def _check_outputs(road: str, out: str | Path | None, plots_dir: str | Path | None,
                   cache_dir: str | Path | None) -> Path:
    """Refuse, before anything is simulated, an ``out``, ``plots_dir`` or ``cache_dir`` that
    cannot be written; return the cache folder (default: the user cache's ``calibration``).

    ``out`` must be a file that can be created or replaced; ``plots_dir`` a folder that can
    be replaced as a whole and holds nothing but figures of a previous run; ``cache_dir``
    (and the folders the cache keeps in it) a folder that can be written into. Neither
    ``out`` nor ``cache_dir`` may lie inside ``plots_dir`` (it is replaced).
    """
    if cache_dir is None:
        from platformdirs import user_cache_dir

        cache_dir = Path(user_cache_dir("bimodal")) / "calibration"
    cache = Path(cache_dir)
    if out is not None:
        _check_file_target(out, "out")
    if plots_dir is not None:
        _check_plots_dir(plots_dir)
        plots = Path(plots_dir).absolute()
        for value, name in ((out, "out"), (cache, "cache_dir")):
            if value is not None and _inside(Path(value).absolute(), plots):
                raise InputError(f"{name}: {Path(value).absolute()} lies inside plots_dir {plots}, which is replaced "
                                 "as a whole by the figures; expected a path outside it", parameter=name,
                                 value=str(value))
    check_writable_dir(cache, parameter="cache_dir")
    roads = list(ROADS) if road == "all" else [road]
    for sub in (cache / "points", *(cache / "points" / r for r in roads), cache / "runs"):
        if os.path.lexists(sub):
            check_writable_dir(sub, parameter="cache_dir")
    return cache


def _check_file_target(path: str | Path, parameter: str) -> None:
    """Refuse a file path that is a folder or whose folder cannot be created or written."""
    target = Path(path).absolute()
    if target.is_dir():
        raise InputError(f"{parameter}: {target} is a folder; expected the path of a file", parameter=parameter,
                         value=str(path))
    try:
        check_writable_dir(target.parent, parameter=parameter)
    except InputError as err:
        reason = str(err).removeprefix(f"{parameter}: ")
        raise InputError(f"{parameter}: {target}: {reason}", parameter=parameter,
                         value=str(path)) from err


def _check_plots_dir(plots_dir: str | Path) -> None:
    """Refuse a ``plots_dir`` that cannot be replaced, or that holds anything but figures."""
    check_replaceable_dir(plots_dir, parameter="plots_dir")
    p = Path(plots_dir).absolute()
    if not p.is_dir():
        return
    foreign = sorted(e.name for e in os.scandir(p)
                     if not ((_FIGURE.fullmatch(e.name) or _FIGURE_TMP.fullmatch(e.name)) and e.is_file(follow_symlinks=False)))
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise InputError(f"plots_dir: {p} holds {foreign[0]!r}{more}, which is not a calibration figure; refusing to "
                         "replace it (expected a new path, an empty folder or a previous run's figures folder)",
                         parameter="plots_dir", value=str(plots_dir))


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` is ``folder`` or lies under it (compared after resolving symbolic links)."""
    a, b = path.resolve(), folder.resolve()
    return a == b or b in a.parents


@dataclass(frozen=True)
class _SweepPlan:
    """The sweep to run: grid, road classes, their set-ups, the cache and every point."""

    grid: Grid
    roads: list[str]
    setups: dict[str, ClassSetup]
    cache_dir: Path
    cache: PointCache
    points: list[SweepPoint]


def _plan_sweep(road: str, g: Grid, seed: int, early_stop: bool, cache_dir: Path) -> _SweepPlan:
    """The grid's points per road class, the class set-ups and the cache they are kept in."""
    roads = list(ROADS) if road == "all" else [road]
    settings = SimSettings(early_stop=early_stop)
    setups = {r: default_setup(r, settings) for r in roads}
    cache = PointCache(cache_dir, {r: s.config_hash() for r, s in setups.items()})
    return _SweepPlan(g, roads, setups, Path(cache_dir), cache, grid_points(g, roads, seed))


# ------------------------------------------------------------------------------ run
@dataclass(frozen=True)
class _SweepOutcome:
    """The sweep's records per class, sorted by (ratio, flow), and how they were obtained."""

    by_class: dict[str, list]
    n_computed: int
    n_cached: int


def _run_sweep(plan: _SweepPlan, workers: int, scheduler: str | Any | None, progress: bool,
               latency_multiple: float, early_stop: bool) -> _SweepOutcome:
    """Simulate every point the cache does not hold; log the run if it simulated any.

    With ``early_stop`` the lowest-flow points run first: they give the free-flow latency,
    hence the fit domain's limit, at which every other point may stop (a hair above it, so
    that the fit's test agrees).
    """
    points, roads, cache = plan.points, plan.roads, plan.cache
    n_total = len(points)
    n_cached = sum(1 for p in points if cache.read(p) is not None)
    started = datetime.now(timezone.utc)
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    t_sweep = time.perf_counter()
    if early_stop:
        lowest = {r: min(p.total_flow_veh_h for p in points if p.road == r) for r in roads}
        first = [p for p in points if p.total_flow_veh_h == lowest[p.road]]
        recs = run_sweep(plan.setups, first, cache, workers=workers, scheduler=scheduler, progress=False)
        limit_s = {r: latency_multiple * free_flow_latency_h([recs[f"{p.road}/{p.key}"] for p in first if p.road == r])
                   * 3600.0 * (1 + 1e-9) for r in roads}
        points = [p if p.total_flow_veh_h == lowest[p.road] else replace(p, stop_above_s=limit_s[p.road]) for p in points]
    recs = run_sweep(plan.setups, points, cache, workers=workers, scheduler=scheduler, progress=progress)
    sweep_wall = time.perf_counter() - t_sweep
    n_computed = n_total - n_cached
    if n_computed:
        _log_run(plan.cache_dir, {
            "started_utc": started.isoformat(timespec="seconds"),
            "wall_s": round(sweep_wall, 1),
            "points_computed": n_computed,
            "points_cached": n_cached,
            "grid": plan.grid.name,
            "roads": roads,
            "workers": None if scheduler is not None else workers,
            "scheduler": None if scheduler is None else str(getattr(scheduler, "scheduler_address", scheduler))[:80],
            "cpu_count": os.cpu_count(),
            "load_avg_1min_at_start": None if load_before is None else round(load_before, 2),
            "load_avg_1min_at_end": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        })
    by_class = {r: sorted((recs[f"{p.road}/{p.key}"] for p in points if p.road == r),
                          key=lambda d: (d["ratio"], d["total_flow_veh_h"])) for r in roads}
    return _SweepOutcome(by_class, n_computed, n_cached)


def _log_run(cache_dir: Path, entry: dict) -> None:
    """Record a sweep run (one file per run, atomic) so the model's provenance can say how long it took."""
    name = entry["started_utc"].replace(":", "").replace("+0000", "Z")
    atomic_write_text(cache_dir / "runs" / f"{name}-{os.getpid()}.json", json.dumps(entry, sort_keys=True),
                      parameter="cache_dir")


def _read_runs(cache_dir: Path, grid: str) -> list[dict]:
    """The logged runs of this cache for ``grid`` (unreadable entries are skipped: they are only a log)."""
    out = []
    for f in sorted((cache_dir / "runs").glob("*.json")):
        try:
            e = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(e, dict) and e.get("grid") == grid:
            out.append(e)
    return out


# ------------------------------------------------------------------------------ fit
def _fit_classes(roads: list[str], by_class: Mapping[str, list], latency_multiple: float,
                 pieces: int) -> dict[str, Any]:
    """Road class -> its :class:`~bimodal.calibration.fit.ClassFit` on its fit domain."""
    return {r: fit_class(r, ROADS[r].length_m / 1000.0, by_class[r], latency_multiple, pieces) for r in roads}


def _point_flags(records: list) -> dict[str, int]:
    """How many of a class's points carry each flag the fit looks at."""
    return {
        "points": len(records),
        "with_teleports": sum(1 for d in records if d["teleports"] > 0),
        "with_collisions": sum(1 for d in records if d["collisions"] > 0),
        "distorted": sum(1 for d in records if d["distorted"]),
        "latency_lower_bound": sum(1 for d in records if d["latency_lower_bound"]),
        "stopped_early": sum(1 for d in records if d.get("stopped_early_s") is not None),
    }


def _provenance(plan: _SweepPlan, sweep: _SweepOutcome, *, road: str, grid: str, ratios: int | None,
                flow_step_veh_h: float | None, seed: int, early_stop: bool, latency_multiple: float,
                pieces: int, shape: Shape = Shape.PLANE) -> dict[str, Any]:
    """The model's provenance: the command, SUMO, the grid, the fit's rules, the set-ups,
    the points' flags, SUMO's wall time and the logged sweep runs of this cache."""
    roads, by_class = plan.roads, sweep.by_class
    sim_wall = {r: float(sum(d["sumo_wall_s"] for d in by_class[r])) for r in roads}
    flags = {r: _point_flags(by_class[r]) for r in roads}
    apis = sorted({d.get("api", "?") for r in roads for d in by_class[r]})
    return {
        "tool": "bimodal.calibration.calibrate",
        "command": f"bimodal calibrate --road {road} --grid {grid}"
        + (f" --ratios {ratios}" if ratios is not None else "")
        + (f" --flow-step {flow_step_veh_h:g}" if flow_step_veh_h is not None else "")
        + f" --seed {seed}"
        + ("" if early_stop else " --no-early-stop")
        + ("" if shape is Shape.PLANE else f" --shape {shape.value}"),
        "sumo_version": sumo_version(),
        "sumo_api": apis,
        "python": platform.python_version(),
        "grid": plan.grid.describe(),
        "seed": seed,
        "point_seed": "sha256('seed|class|ratio|flow')[:4] & 0x7fffffff (bimodal.calibration.road.point_seed)",
        "fit": {
            "latency_multiple": latency_multiple,
            "free_flow_latency": "median measured latency over ratios at the lowest total flow",
            "excluded": "points distorted by teleports/collisions (> settings.distortion_share of vehicles), "
                        "points with unfinished vehicles at the cap, points >= latency_multiple x free-flow "
                        "(measured, or proven by an early stop)",
            "piecewise_pieces": pieces,
            "per_type": "trucks' and cars' planes (and maxima of planes) on the same points, fitted to the runs' "
                        "trucks-only and cars-only mean latencies, weighted by the run's trucks (cars)",
            "shape": shape.value,
        },
        "setup": {r: setup_description(s) for r, s in plan.setups.items()},
        "point_flags": flags,
        "simulated_seconds_of_sumo_wall_time": sim_wall,
        "sweep_runs": _read_runs(plan.cache_dir, plan.grid.name),
    }


# ------------------------------------------------------------------------------ write
def _write_outputs(doc: Mapping[str, Any], fits: Mapping[str, Any], by_class: Mapping[str, list],
                   out: str | Path | None, plots_dir: str | Path | None) -> tuple[LatencyModel, list[Path]]:
    """Validate the document as a latency model, write it to ``out`` (if given, atomically)
    and the figures as the new ``plots_dir`` (if given, replacing the folder as a whole)."""
    if out is not None:
        model = write_model(doc, out)
    else:
        model = LatencyModel.from_dict(doc)
    figures: list[Path] = []
    if plots_dir is not None:
        from .plots import plot_all

        _check_plots_dir(plots_dir)  # again: the folder may have changed during the sweep
        with atomic_directory(plots_dir, parameter="plots_dir") as stage:
            figures = [Path(plots_dir) / p.name for p in plot_all(fits, by_class, stage)]
    return model, figures
