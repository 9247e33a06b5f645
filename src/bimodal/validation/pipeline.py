"""One validation run: plans -> SUMO network, demand, seeds (cached, parallel) -> report.

:func:`validate` is ``bimodal validate``. Every argument and the output folder are
checked before anything is simulated.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..errors import InputError
from ..fileio import check_replaceable_dir, check_writable_dir
from .demand import Background, sample_background
from .models import models_to_compare
from .network import JUNCTION_MODES, SumoNet, export_network
from .report import build_document, write_report
from .run import GridlockRule, RunSettings, SeedCache, SeedSetup, Task, run_seeds

__all__ = ["validate", "ValidationResult", "plans_for", "seed_setup"]


@dataclass(frozen=True)
class ValidationResult:
    """What :func:`validate` produced: the document, the plans, where it was written, timings."""

    document: Mapping[str, Any]
    plans: tuple
    out: Path | None
    files: Mapping[str, Path]
    wall_s: float
    n_simulated: int
    n_cached: int


def _is_plan_file(target: Any) -> bool:
    return isinstance(target, (str, Path)) and str(target).lower().endswith(".json")


def plans_for(targets: str | Path | Sequence, *, gammas: Sequence[float] = (0.5,), drones: bool | None = None,
              latency_model=None, data_dir: str | Path | None = None) -> list:
    """The plans to validate: plan JSON files (read, not re-solved) or a scenario planned at
    every gamma with drones, without, or both (``drones=None``)."""
    from ..results import Plan

    items = [targets] if isinstance(targets, (str, Path)) or hasattr(targets, "path_flows") else list(targets)
    if not items:
        raise InputError("target: expected a scenario or plan JSON files", parameter="target")
    plans = []
    for t in items:
        if hasattr(t, "path_flows"):
            plans.append(t)
        elif _is_plan_file(t):
            plans.append(Plan.read(t, data_dir=data_dir))
        else:
            from ..latency import LatencyModel, default_latency_model
            from ..planner import plan
            from ..scenario import load_scenario

            sc = load_scenario(str(t), data_dir=data_dir)
            model = (default_latency_model() if latency_model is None
                     else latency_model if isinstance(latency_model, LatencyModel) else LatencyModel.load(latency_model))
            for g in gammas:
                for d in ([True, False] if drones is None else [bool(drones)]):
                    plans.append(plan(sc, model, gamma=float(g), drones=d))
    return plans


def _check(gammas, seeds, junctions, warmup_min, measure_min, drain_max_min, workers) -> None:
    for g in gammas:
        if not (isinstance(g, (int, float)) and not isinstance(g, bool) and 0 <= g <= 1):
            raise InputError(f"gamma is {g!r}, expected a number in [0, 1]", parameter="gamma", value=g)
    if not (isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1):
        raise InputError(f"seeds: expected an integer >= 1, got {seeds!r}", parameter="seeds", value=seeds)
    if junctions not in JUNCTION_MODES:
        raise InputError(f"junctions: expected one of {', '.join(JUNCTION_MODES)}, got {junctions!r}",
                         parameter="junctions", value=junctions)
    for name, v, lo in (("warmup_min", warmup_min, 0.0), ("drain_max_min", drain_max_min, 0.0)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= lo):
            raise InputError(f"{name}: expected a number of minutes >= 0, got {v!r}", parameter=name, value=v)
    if not (isinstance(measure_min, (int, float)) and math.isfinite(measure_min) and measure_min > 0):
        raise InputError(f"measure_min: expected a number of minutes > 0, got {measure_min!r}",
                         parameter="measure_min", value=measure_min)
    if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
        raise InputError(f"workers: expected an integer >= 1, got {workers!r}", parameter="workers", value=workers)


def _background(scenario, net: SumoNet, folder: Path) -> Background:
    """routeSampler's match of f0 for ``net``, kept next to the net (it depends on nothing else)."""
    import json

    import numpy as np

    from ..fileio import atomic_write_text
    from .demand import BACKGROUND_VERSION

    f0 = np.round(np.asarray(scenario.network.nominal_flow_veh_h, dtype=float))
    import hashlib

    key = hashlib.sha256(json.dumps([net.content_hash, f0.tolist(), BACKGROUND_VERSION]).encode()).hexdigest()[:16]
    path = folder / f"{scenario.name}-{key}.background.json"
    if path.is_file():
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
            return Background(tuple(tuple(r) for r in d["routes"]), np.asarray(d["rate_veh_h"], dtype=float),
                              np.asarray(d["target_veh_h"], dtype=float), np.asarray(d["sampled_veh_h"], dtype=float),
                              int(d["n_candidates"]))
        except (OSError, ValueError, KeyError, TypeError):
            pass  # unreadable: sample again and replace it
    bg = sample_background(scenario.network, net)
    atomic_write_text(path, json.dumps({"routes": [list(r) for r in bg.routes], "rate_veh_h": bg.rate_veh_h.tolist(),
                                        "target_veh_h": bg.target_veh_h.tolist(),
                                        "sampled_veh_h": bg.sampled_veh_h.tolist(),
                                        "n_candidates": bg.n_candidates}), parameter="cache_dir")
    return bg


def seed_setup(plan, net: SumoNet, background: Background, settings: RunSettings) -> SeedSetup:
    """The simulation set-up of one plan."""
    pf = plan.path_flows
    keep = [p for p in range(pf.paths.n_paths) if pf.flow_veh_h[p] > 1e-9]
    from .report import plan_label

    return SeedSetup(
        label=plan_label(plan), net_path=str(net.path), net_hash=net.content_hash, edge_ids=net.edge_ids,
        length_m=net.length_m, bg_routes=background.routes, bg_rate_veh_h=tuple(background.rate_veh_h.tolist()),
        truck_paths=tuple(tuple(int(e) for e in pf.paths.edges_of(p)) for p in keep),
        truck_rate_veh_h=tuple(float(pf.flow_veh_h[p]) for p in keep), settings=settings)


def validate(
    target: str | Path | Sequence,
    *,
    gammas: Sequence[float] = (0.5,),
    drones: bool | None = None,
    seeds: int = 2,
    junctions: str = "links",
    warmup_min: float = 15.0,
    measure_min: float = 60.0,
    drain_max_min: float = 30.0,
    workers: int = 2,
    scheduler: Any = None,
    cache_dir: str | Path | None = None,
    out: str | Path | None = None,
    latency_model=None,
    data_dir: str | Path | None = None,
    progress: bool = True,
    gridlock: GridlockRule | None = None,
    compare_models: Sequence = (),
) -> ValidationResult:
    """Simulate plans in SUMO (SPEC section 10) and compare them with their predictions.

    Parameters
    ----------
    target
        A scenario (built-in name or TOML), a plan JSON file (``Plan.read``), a
        :class:`~bimodal.results.Plan`, or a list of plan files / plans.
    gammas, drones
        For a scenario: the plans to make (``drones=None``: with and without drones).
    seeds
        Seeds per plan (0 .. seeds-1), simulated in parallel and cached one by one.
    junctions
        ``links`` (SUMO unregulated: no junction conflicts) or ``priority``.
    warmup_min, measure_min, drain_max_min
        Warm-up, measured window, and the longest the run continues afterwards for the
        trucks of the window to arrive.
    workers, scheduler
        Local worker processes, or a Dask scheduler address / client.
    cache_dir
        Per-seed cache (resume); default: the user cache's ``validation`` folder.
    out
        Folder for the report (replaced as a whole); None: not written.
    gridlock
        When a run counts as gridlocked (default :class:`~bimodal.validation.run.GridlockRule`).
    compare_models
        Further latency models (or their JSON files) whose candidates are compared on the same
        simulations, after those of the plans' own model
        (:func:`~bimodal.validation.models.models_to_compare`). They do not change the plans.
    """
    t0 = time.perf_counter()
    gridlock = gridlock or GridlockRule()
    gammas = [gammas] if isinstance(gammas, (int, float)) else list(gammas)
    _check(gammas, seeds, junctions, warmup_min, measure_min, drain_max_min, workers)
    if out is not None:
        check_replaceable_dir(out, parameter="out")
    if cache_dir is None:
        from platformdirs import user_cache_dir

        cache_dir = Path(user_cache_dir("bimodal"))
    check_writable_dir(cache_dir, parameter="cache_dir")
    settings = RunSettings(warmup_s=60.0 * warmup_min, measure_s=60.0 * measure_min, drain_max_s=60.0 * drain_max_min)
    plans = plans_for(target, gammas=gammas, drones=drones, latency_model=latency_model, data_dir=data_dir)
    models = models_to_compare(plans[0].latency_model, compare_models)  # refused before anything is simulated
    nets: dict[str, SumoNet] = {}
    bgs: dict[str, Background] = {}
    setups = []
    for p in plans:
        key = p.scenario.name
        if key not in nets:
            nets[key] = export_network(p.scenario, junctions, Path(cache_dir) / "validation-nets")
            bgs[key] = _background(p.scenario, nets[key], Path(cache_dir) / "validation-nets")
        setups.append(seed_setup(p, nets[key], bgs[key], settings))
    cache = SeedCache(cache_dir)
    tasks = [Task(s, k) for s in setups for k in range(seeds)]
    n_cached = sum(1 for t in tasks if cache.read(t.setup.setup_hash(), t.seed) is not None)
    recs = run_seeds(tasks, cache, workers=workers, scheduler=scheduler, progress=progress)
    records = [[recs[(s.setup_hash(), k)] for k in range(seeds)] for s in setups]
    from ..calibration.road import sumo_version

    doc_settings = {"junctions": junctions, "seeds": seeds, "warmup_s": settings.warmup_s,
                    "measure_s": settings.measure_s, "drain_max_s": settings.drain_max_s,
                    "stop_duration_s": settings.stop_duration_s, "gridlock": asdict(gridlock),
                    "depart_lane": settings.depart_lane, "depart_speed": settings.depart_speed,
                    "time_to_teleport_s": settings.time_to_teleport_s, "collision_action": settings.collision_action,
                    "sumo_version": sumo_version()}
    doc = build_document(plans, records, settings=doc_settings, backgrounds=[bgs[p.scenario.name] for p in plans],
                         nets=[nets[p.scenario.name] for p in plans], models=models,
                         extra={"setup_hashes": [s.setup_hash() for s in setups],
                                "latency_model": plans[0].latency_model.source_path if plans else None})
    files: dict[str, Path] = {}
    if out is not None:
        files = write_report(doc, out, plans)
    wall = time.perf_counter() - t0
    return ValidationResult(doc, tuple(plans), Path(out) if out is not None else None, files, wall,
                            len(tasks) - n_cached, n_cached)
