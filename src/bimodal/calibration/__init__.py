"""SUMO calibration of the latency model (SPEC section 6).

``calibrate(...)`` sweeps truck ratio x total flow on each simulated road class, fits the
latency plane per class on its fit domain, and writes the latency-model JSON the planner
reads (plus figures). Its parameters mirror ``bimodal calibrate``'s flags.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..errors import InputError
from ..latency import LatencyModel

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
        Latency-model JSON to write (None: not written).
    plots_dir
        Folder for the PNG figures (None: none).
    progress
        Show a progress bar.
    latency_multiple
        Fit domain: points with latency below this multiple of the free-flow latency.
    pieces
        Planes of the convex piecewise-linear comparison fit.

    Raises
    ------
    InputError
        Bad arguments.
    SumoError
        SUMO missing or a simulation failed.
    CalibrationCacheError
        A cache record is corrupt or from another configuration.
    """
    from .fit import fit_class, model_document, write_model
    from .road import ROADS, default_setup, setup_description, sumo_version
    from .sweep import PointCache, grid_points, make_grid, run_sweep

    t0 = time.perf_counter()
    if road not in ROAD_CHOICES:
        raise InputError(f"--road {road!r}: expected one of {', '.join(ROAD_CHOICES)}")
    if not (isinstance(workers, int) and workers >= 1):
        raise InputError(f"--workers {workers!r}: expected an integer >= 1")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise InputError(f"--seed {seed!r}: expected an integer >= 0")
    g = make_grid(grid, ratios, flow_step_veh_h)
    roads = list(ROADS) if road == "all" else [road]
    setups = {r: default_setup(r) for r in roads}
    if cache_dir is None:
        from platformdirs import user_cache_dir

        cache_dir = Path(user_cache_dir("bimodal")) / "calibration"
    cache = PointCache(cache_dir, {r: s.config_hash() for r, s in setups.items()})
    points = grid_points(g, roads, seed)
    n_total = len(points)
    n_cached = sum(1 for p in points if cache.read(p) is not None)
    recs = run_sweep(setups, points, cache, workers=workers, scheduler=scheduler, progress=progress)
    by_class = {r: sorted((recs[f"{p.road}/{p.key}"] for p in points if p.road == r),
                          key=lambda d: (d["ratio"], d["total_flow_veh_h"])) for r in roads}
    fits = {r: fit_class(r, ROADS[r].length_m / 1000.0, by_class[r], latency_multiple, pieces) for r in roads}
    sim_wall = {r: float(sum(d["sumo_wall_s"] for d in by_class[r])) for r in roads}
    flags = {
        r: {
            "points": len(by_class[r]),
            "with_teleports": sum(1 for d in by_class[r] if d["teleports"] > 0),
            "with_collisions": sum(1 for d in by_class[r] if d["collisions"] > 0),
            "distorted": sum(1 for d in by_class[r] if d["distorted"]),
            "latency_lower_bound": sum(1 for d in by_class[r] if d["latency_lower_bound"]),
        }
        for r in roads
    }
    apis = sorted({d.get("api", "?") for r in roads for d in by_class[r]})
    provenance = {
        "tool": "bimodal.calibration.calibrate",
        "command": f"bimodal calibrate --road {road} --grid {grid}"
        + (f" --ratios {ratios}" if ratios is not None else "")
        + (f" --flow-step {flow_step_veh_h:g}" if flow_step_veh_h is not None else "")
        + f" --seed {seed}",
        "sumo_version": sumo_version(),
        "sumo_api": apis,
        "python": platform.python_version(),
        "grid": g.describe(),
        "seed": seed,
        "point_seed": "sha256('seed|class|ratio|flow')[:4] & 0x7fffffff (bimodal.calibration.road.point_seed)",
        "fit": {
            "latency_multiple": latency_multiple,
            "free_flow_latency": "median measured latency over ratios at the lowest total flow",
            "excluded": "points distorted by teleports/collisions (> settings.distortion_share of vehicles), "
                        "points with unfinished vehicles at the cap, points >= latency_multiple x free-flow",
            "piecewise_pieces": pieces,
        },
        "setup": {r: setup_description(s) for r, s in setups.items()},
        "point_flags": flags,
        "simulated_seconds_of_sumo_wall_time": sim_wall,
    }
    doc = model_document(fits, provenance)
    if out is not None:
        model = write_model(doc, out)
    else:
        model = LatencyModel.from_dict(doc)
    figures: list[Path] = []
    if plots_dir is not None:
        from .plots import plot_all

        figures = plot_all(fits, by_class, plots_dir)
    wall = time.perf_counter() - t0
    return CalibrationResult(by_class, fits, doc, model, Path(out) if out is not None else None, tuple(figures),
                             wall, n_total - n_cached, n_cached)
