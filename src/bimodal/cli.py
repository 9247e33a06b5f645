"""The ``bimodal`` command line: a thin layer over the Python API with the same names.

Errors the package raises on purpose (:class:`~bimodal.errors.BimodalError`) are printed
as one line on stderr with a non-zero exit status; anything else is a bug and shows a
traceback.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
from enum import Enum
from pathlib import Path
from typing import List, Optional

import click
import typer
from rich.console import Console

from .errors import BimodalError, InputError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Congestion-aware truck and drone parcel delivery planning.",
    pretty_exceptions_enable=False,
)
networks_app = typer.Typer(no_args_is_help=True, help="The dataset catalogue of road networks.")
app.add_typer(networks_app, name="networks")
import_app = typer.Typer(no_args_is_help=True, help="Build a scenario network from other data (OpenStreetMap).")
app.add_typer(import_app, name="import")
import_app = typer.Typer(no_args_is_help=True, help="Build a scenario network from other data (OpenStreetMap).")
app.add_typer(import_app, name="import")

err_console = Console(stderr=True)


def _interrupted(err: BaseException) -> bool:
    """Whether ``err`` is an interrupt (Ctrl-C, or SIGTERM as the long commands map it), or an
    error raised while one was handled. An interrupt that arrives while ``threading`` re-takes a
    condition's lock (the worker pools' waits) leaves that lock released, and the ``with``
    then raises "release unlocked lock" with the interrupt as its context: still an interrupt."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return True
        seen.add(id(err))
        err = err.__context__
    return False


@contextlib.contextmanager
def _interruptible(message: str):
    """A long command's work (worker pools): SIGTERM taken as Ctrl-C, so that the pools shut
    down cleanly, and an interrupt (:func:`_interrupted`) told as ``message`` with status 130."""

    def _term(signum, frame):  # SIGTERM -> KeyboardInterrupt
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _term)
    try:
        yield
    except BaseException as err:
        if not _interrupted(err):
            raise
        err_console.print(message)
        raise typer.Exit(130) from None
    finally:
        signal.signal(signal.SIGTERM, previous)


class FormulationOpt(str, Enum):
    path = "path"
    link = "link"


class PathsOpt(str, Enum):
    all = "all"
    lazy = "lazy"
    none = "none"


class FormatOpt(str, Enum):
    csv = "csv"
    parquet = "parquet"


class LatencyOpt(str, Enum):
    paper = "paper"
    per_type = "per-type"
    max_of_planes = "max-of-planes"
    per_type_edge_stop = "per-type-edge-stop"
    per_type_edge_stop_flow = "per-type-edge-stop-flow"
    max_of_planes_edge_stop = "max-of-planes-edge-stop"


class FitDomainOpt(str, Enum):
    auto = "auto"
    stay = "stay"
    extrapolate = "extrapolate"


#: the --fit-domain option of the commands that plan
FIT_DOMAIN_HELP = ("How plans treat the latency fit's domain: stay (every edge's truck flow within the domain's "
                   "trucks per km times the edge's length; an error where the network leaves no room), extrapolate "
                   "(plan anywhere; the edges outside are flagged: the paper's) or auto (stay where possible, else "
                   "extrapolate; the plan's strategy says which). Default: the model's (auto).")

#: the --latency option of the commands that plan
LATENCY_HELP = ("Latency charged (SPEC section 9): paper (one all-vehicle plane), per-type (trucks' and cars' planes), "
                "max-of-planes (a cone program), per-type-edge-stop (per-type, the trucks' stop once per edge), "
                "per-type-edge-stop-flow (that, and the delay stopping trucks cause, w1 x, once per edge too) or "
                "max-of-planes-edge-stop (max-of-planes, the stop once per edge). "
                "Default: the model's (the shipped model: per-type-edge-stop).")


def _load_model(latency_model: Optional[Path], latency: Optional["LatencyOpt"] = None,
                fit_domain: Optional[FitDomainOpt] = None):
    from .latency import LatencyModel, default_latency_model

    model = default_latency_model() if latency_model is None else LatencyModel.load(latency_model)
    model = model.with_latency(None if latency is None else latency.value)
    return model.with_fit_domain(None if fit_domain is None else fit_domain.value)


def _model_label(model) -> str:
    prov = model.provenance
    if model.is_calibrated:
        grid = prov.get("grid")
        grid = grid.get("name") if isinstance(grid, dict) else grid
        bits = [f"grid {grid}" if grid else "", f"SUMO {prov['sumo_version']}" if "sumo_version" in prov else "",
                str(prov.get("created_utc", ""))[:10]]
        what = "SUMO calibration" + (f" ({', '.join(b for b in bits if b)})" if any(bits) else "")
    else:
        what = f"source {prov.get('source', 'unknown')!r}, not a SUMO calibration"
    return f"{model.source_path or 'in memory'} [{what}; latency {model.latency.value}; fit domain {model.fit_domain.value}]"


@app.command()
def solve(
    scenario: str = typer.Argument("example", help="Built-in scenario name or scenario TOML file."),
    gamma: Optional[List[float]] = typer.Option(None, "--gamma", "-g", help="Gamma in [0, 1]; repeat for several. Default: the scenario's (0, 1/2, 1)."),
    sweep: Optional[int] = typer.Option(None, "--sweep", help="Run N gammas evenly spaced over [0, 1] instead."),
    drones: Optional[bool] = typer.Option(None, "--drones/--no-drones", help="Only with / only without drones. Default: both."),
    budget: Optional[float] = typer.Option(None, "--budget", help="Operating budget C0, USD per hour."),
    budgets: Optional[str] = typer.Option(None, "--budgets", help="Sweep the budget: A:B:N, N budgets from A to B USD per hour (drones on), at each gamma; the trade-off of latency against money and where each limit binds."),
    formulation: Optional[FormulationOpt] = typer.Option(None, "--formulation", help="path (the paper's) or link (exact)."),
    max_path_edges: Optional[int] = typer.Option(None, "--max-path-edges", "-K", help="Path form: longest path in edges."),
    k_shortest: Optional[int] = typer.Option(None, "--k-shortest", help="Path form: the N shortest paths per destination."),
    solver: str = typer.Option("auto", "--solver", help="QP backend: clarabel, osqp, highs, network (the structured link-form solver; Clarabel elsewhere), or auto (the default: network where it is faster: link form, gamma > 0, >= 5,000 edges; else Clarabel)."),
    latency_model: Optional[Path] = typer.Option(None, "--latency-model", help="Latency model JSON (default: the shipped SUMO calibration)."),
    latency: Optional[LatencyOpt] = typer.Option(None, "--latency", help=LATENCY_HELP),
    fit_domain: Optional[FitDomainOpt] = typer.Option(None, "--fit-domain", help=FIT_DOMAIN_HELP),
    data_dir: Optional[Path] = typer.Option(None, "--data-dir", help="Folder laid out like the TransportationNetworks repository (default: $BIMODAL_DATA, cache, download)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON document on stdout."),
    out: Optional[Path] = typer.Option(None, "--out", help="Write per-run JSON and CSV tables, a plot, GeoJSON and a GMNS folder (node.csv, link.csv) per run into DIR."),
    paths: PathsOpt = typer.Option(PathsOpt.all, "--paths", help="Link form's truck paths: all (decomposed when solved), lazy (when a table needs them), none (never: no path table; for huge networks)."),
    table_format: FormatOpt = typer.Option(FormatOpt.csv, "--format", help="The big tables in --out (edges, nodes, paths): csv, or parquet (binary, columnar, with the flows; needs pyarrow: pip install 'bimodal[parquet]')."),
) -> None:
    """Solve a scenario; by default the paper's grid (gamma 0, 1/2, 1; without and with drones)."""
    from .planner import run_grid
    from .report import gamma_label, paper_table, runs_document
    from .scenario import load_scenario

    _check_solve_options(gamma, sweep, budget, budgets, formulation, max_path_edges, k_shortest, drones)
    if out is not None:  # before the work: a bad --out fails now, not after the solve
        from .fileio import check_replaceable_dir

        check_replaceable_dir(out, parameter="out")
        if table_format is FormatOpt.parquet:
            from .columnar import require_pyarrow

            require_pyarrow()
    sc = load_scenario(scenario, data_dir=data_dir)
    model = _load_model(latency_model, latency, fit_domain)
    if sweep is not None:
        if sweep < 2:
            raise InputError(f"sweep is {sweep}, expected at least 2 gammas", parameter="sweep", value=sweep)
        gammas = tuple(i / (sweep - 1) for i in range(sweep))
    else:
        gammas = tuple(gamma) if gamma else None
    drone_opts = (False, True) if drones is None else (drones,)
    notes = [f"note: {a}" for a in sc.assumptions]
    if drones is None and sc.drones_unavailable:  # the default grid: only what the scenario can do
        drone_opts = (False,)
        notes = [n for n in notes if n != f"note: {sc.drones_unavailable}"]  # said once, here
        notes.insert(0, f"note: drones are off for {sc.name}: {sc.drones_unavailable}")
    elif drones and sc.drones_unavailable:
        raise InputError(f"scenario {sc.name!r} has no drones to plan with ({sc.drones_unavailable}); "
                         "use --no-drones")
    def say_solved(p):
        err_console.print(
            f"[dim]solved gamma={p.gamma:g} drones={'on' if p.drones else 'off'}"
            + (f" budget={p.scenario.budget_usd_h:,.0f}" if budgets else "")
            + f": {p.status} in {p.solve_seconds * 1e3:.0f} ms[/dim]"
        )

    progress = None if as_json else say_solved
    if budgets is not None:
        _solve_budgets(sc, model, _parse_budgets(budgets), gammas or sc.gammas, formulation, max_path_edges,
                       k_shortest, solver, progress, as_json, out, decompose=paths.value,
                       table_format=table_format.value)
        return
    plans = run_grid(
        sc, model, gammas=gammas, drones=drone_opts,
        formulation=None if formulation is None else formulation.value,
        max_path_edges=max_path_edges, k_shortest=k_shortest, budget_usd_h=budget, solver=solver,
        progress=progress, decompose=paths.value,
    )
    if out is not None and not _write_plans(plans, out, table_format.value):
        notes.append("note: no GeoJSON in --out: the network's coordinates are not placed on the earth (none, or "
                     "planar without [network.coordinates] epsg)")
    if as_json:
        sys.stdout.write(json.dumps(runs_document(sc.name, model, plans), indent=2) + "\n")
        return
    title = f"{sc.title or sc.name}\nlatency model: {_model_label(model)}"
    print(paper_table(plans, title=title))
    for note in notes:  # after the work: an error stays one line
        err_console.print(note, highlight=False, markup=False, soft_wrap=True)
    units = {"usd_h": "$/h", "trucks_h": "truck/h", "parcels_h": "parcel/h"}
    for p in plans:
        bind = [lv for lv in p.limits if lv.binding]
        if bind:
            shown = ", ".join(f"{lv.label} "
                              f"({lv.value_min_per_unit:.3g} min per {units[lv.unit]})" for lv in bind[:6])
            more = f" and {len(bind) - 6} more" if len(bind) > 6 else ""
            print(f"binding at gamma={gamma_label(p.gamma)} drones={'on' if p.drones else 'off'}: {shown}{more}")
    ood = sum(len(p.out_of_domain_edges()) > 0 for p in plans)
    if ood:
        print(f"note: {ood} run(s) put flows outside the latency fit's domain; see the per-edge tables (--out).")
    stuck = sum("no plan within the domain" in p.strategy for p in plans)
    if stuck:
        print(f"note: {stuck} run(s) found no plan keeping the trucks within the fit domain and extrapolate "
              "(--fit-domain auto); --fit-domain stay makes that an error.")


def _check_solve_options(gamma, sweep, budget, budgets, formulation, max_path_edges, k_shortest, drones) -> None:
    """Refuse options that contradict each other (instead of silently preferring one)."""
    if sweep is not None and gamma:
        raise InputError("--sweep and --gamma both choose the gammas; give one")
    if budgets is not None and budget is not None:
        raise InputError("--budgets sweeps the budget that --budget sets; give one")
    if budgets is not None and sweep is not None:
        raise InputError("--budgets and --sweep both sweep; give one (--budgets runs at each --gamma)")
    if budgets is not None and drones is False:
        raise InputError("--budgets needs drones (without drones every parcel goes by truck and the cost is fixed)")
    if formulation is not None and formulation.value == "link" and (max_path_edges is not None or k_shortest is not None):
        flag = "--max-path-edges" if max_path_edges is not None else "--k-shortest"
        raise InputError(f"{flag} sets the path form's paths, but --formulation link has none; drop one")
    if k_shortest is not None and k_shortest < 1:
        raise InputError(f"--k-shortest is {k_shortest}, expected at least 1 (all paths: --max-path-edges)")
    if max_path_edges is not None and max_path_edges < 1:
        raise InputError(f"--max-path-edges is {max_path_edges}, expected at least 1")
    if k_shortest is not None and max_path_edges is not None:
        raise InputError("--k-shortest and --max-path-edges choose different path sets; give one")


def _parse_budgets(text: str) -> tuple[float, ...]:
    """``A:B:N`` -> N budgets from A to B ($/h)."""
    import numpy as np

    parts = text.split(":")
    try:
        a, b, n = float(parts[0]), float(parts[1]), int(parts[2])
        if len(parts) != 3:
            raise ValueError
    except (ValueError, IndexError):
        raise InputError(f"--budgets is {text!r}, expected A:B:N (from A to B USD/h in N steps, e.g. 30000:50000:11)") from None
    if not (np.isfinite(a) and np.isfinite(b) and 0 <= a < b and n >= 2):
        raise InputError(f"--budgets is {text!r}, expected 0 <= A < B and N >= 2")
    return tuple(float(v) for v in np.linspace(a, b, n))


def _solve_budgets(sc, model, budgets, gammas, formulation, max_path_edges, k_shortest, solver, progress, as_json,
                   out, *, decompose: str = "all", table_format: str = "csv") -> None:
    """``solve --budgets``: one budget sweep per gamma; a table, JSON, or files with a trade-off figure."""
    from .planner import run_budgets
    from .report import budget_table, budget_document

    sweeps = [run_budgets(sc, model, gamma=g, budgets_usd_h=budgets,
                          formulation=None if formulation is None else formulation.value,
                          max_path_edges=max_path_edges, k_shortest=k_shortest, solver=solver, progress=progress,
                          decompose=decompose)
              for g in gammas]
    if out is not None:
        from .fileio import atomic_directory, atomic_write_csv
        from .plotting import plot_budget_tradeoff, save_figure

        with atomic_directory(out, parameter="out") as stage:
            for plans in sweeps:
                for p in plans:
                    p.write(stage, stem=f"{p.default_stem()}_b{p.scenario.budget_usd_h:.0f}", format=table_format)
            rows = [r for plans in sweeps for r in budget_document(plans)["runs"]]
            atomic_write_csv(stage / f"{sc.name}_budgets.csv", rows)
            save_figure(plot_budget_tradeoff(sweeps).figure, stage / f"{sc.name}_budgets.png")
    if as_json:
        doc = {"scenario": sc.name, "budget_sweeps": [budget_document(plans) for plans in sweeps]}
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
        return
    for plans in sweeps:
        print(budget_table(plans))
        print()


def _write_plans(plans, out: Path, table_format: str = "csv") -> bool:
    """Each plan's JSON, CSV tables, PNG, GeoJSON and GMNS folder into ``out``, replaced as a whole (old or new,
    never mixed); False where a plan has no GeoJSON (its network is not placed on the earth)."""
    from .fileio import atomic_directory
    from .geojson import write_plan_geojson
    from .gmns import write_gmns
    from .plotting import plot_plan, save_figure

    mapped = True
    with atomic_directory(out, parameter="out") as stage:
        for p in plans:
            p.write(stage, format=table_format)
            save_figure(plot_plan(p).figure, stage / f"{p.default_stem()}.png")
            # only where located on the earth
            mapped &= write_plan_geojson(p, stage / f"{p.default_stem()}.geojson") is not None
            write_gmns(p, stage)  # <stem>_gmns/node.csv, link.csv: the network with the plan's results as fields
            _write_plan_html(p, stage)
    return mapped


def _write_plan_html(p, stage: Path) -> None:
    """The plan's static, offline map page ``<stem>.html`` (the explorer's map), where Bokeh is installed."""
    from .explorer.static import html_available, write_plan_html

    if html_available():
        write_plan_html(p, stage / f"{p.default_stem()}.html")


class RoadOpt(str, Enum):
    two_lane = "two-lane"
    three_lane = "three-lane"
    all = "all"


class ShapeOpt(str, Enum):
    plane = "plane"
    max_of_planes = "max-of-planes"


class GridOpt(str, Enum):
    quick = "quick"
    default = "default"
    paper = "paper"


@app.command()
def calibrate(
    road: RoadOpt = typer.Option(RoadOpt.all, "--road", help="Which simulated road class(es)."),
    grid: GridOpt = typer.Option(GridOpt.default, "--grid", help="quick (CI), default (the shipped model) or paper (flow step 10 veh/h)."),
    ratios: Optional[int] = typer.Option(None, "--ratios", help="Number of log-spaced truck ratios in [0.001, 0.1]."),
    flow_step: Optional[float] = typer.Option(None, "--flow-step", help="Total-flow step, veh/h."),
    seed: int = typer.Option(0, "--seed", help="Sweep seed (each point's SUMO seed derives from it)."),
    workers: int = typer.Option(2, "--workers", help="Local worker processes, one SUMO each."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler ADDRESS (tcp://host:port) to run the points on."),
    cache: Optional[Path] = typer.Option(None, "--cache", help="Point cache folder (resume): one JSON record per point."),
    out: Optional[Path] = typer.Option(None, "--out", help="Latency-model JSON to write (replaced atomically)."),
    plots: Optional[Path] = typer.Option(None, "--plots", help="Folder for the PNG figures, replaced as a whole (new, empty or a previous --plots folder)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar on stderr."),
    shape: ShapeOpt = typer.Option(ShapeOpt.plane, "--shape", help="Latency the model makes the planner charge: plane (trucks' and cars' planes: per-type-edge-stop) or max-of-planes (their maxima of planes, a cone program: max-of-planes-edge-stop); the trucks' stop once per edge either way; the model carries all of them and the paper's all-vehicle plane."),
    early_stop: bool = typer.Option(True, "--early-stop/--no-early-stop", help="Stop a point once its latency is proven outside the fit domain (same model, less time); --no-early-stop simulates every point to the end (full latency curves)."),
) -> None:
    """Run (or resume) the SUMO sweep of SPEC section 6, fit the latency planes, write the model.

    Finished points are cached as they finish; an interrupted run (Ctrl-C, SIGTERM, a killed
    session) resumes from --cache without recomputing them. --out, --plots and --cache are
    checked before anything is simulated; the worker processes end with this one.
    """
    from .calibration import calibrate as run_calibration

    with _interruptible("interrupted; finished points are cached, rerun the same command to resume"):
        res = run_calibration(
            road=road.value, grid=grid.value, ratios=ratios, flow_step_veh_h=flow_step, seed=seed,
            workers=workers, scheduler=scheduler, cache_dir=cache, out=out, plots_dir=plots,
            progress=progress, early_stop=early_stop, shape=shape.value,
        )
    for name, c in res.model.classes.items():
        for label, w, fit in (("", c.w, c.fit), (" trucks", c.w_truck, c.fit.get("truck")),
                              (" cars", c.w_car, c.fit.get("car"))):
            if w is None:
                continue
            w0, w1, w2 = (v * 3600 for v in w)
            r2 = fit.get("r2") if fit else None
            print(f"{name + label:18s} L={c.length_km:g} km  w0={w0:.2f} s  w1={w1:.4f} s/(veh/h)  w2={w2:.5f} s/(veh/h)"
                  + (f"  R^2={r2:.3f}" if r2 is not None else ""))
    print(f"planner latency: {res.model.latency.value}")
    print(f"{res.n_computed} points simulated, {res.n_cached} from the cache, {res.wall_s:.0f} s"
          + (f"; model written to {res.out}" if res.out else ""))


@app.command()
def site(
    scenario: str = typer.Argument(..., help="Built-in scenario name or scenario TOML file."),
    candidates: str = typer.Option(..., "--candidates", help="Candidate hub nodes: comma-separated node numbers, or all-through (every through node; zone centroids are never hubs)."),
    hubs: int = typer.Option(..., "--hubs", help="k, the number of hubs to place."),
    gamma: float = typer.Option(0.5, "--gamma", "-g", help="Gamma in [0, 1] of J = gamma L + (1 - gamma) LS."),
    drones: bool = typer.Option(True, "--drones/--no-drones", help="With drones (default) or trucks only."),
    exhaustive_limit: int = typer.Option(5000, "--exhaustive-limit", help="Evaluate every k-subset when there are at most N of them, else greedy then swaps (a heuristic)."),
    workers: Optional[int] = typer.Option(None, "--workers", help="Local processes solving the sets (default: one per CPU; 1: this process)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler ADDRESS (tcp://host:port) to solve the sets on."),
    cache: Optional[Path] = typer.Option(None, "--cache", help="Cache folder (resume): one JSON record per evaluated set."),
    latency_model: Optional[Path] = typer.Option(None, "--latency-model", help="Latency model JSON (default: the shipped SUMO calibration)."),
    latency: Optional[LatencyOpt] = typer.Option(None, "--latency", help=LATENCY_HELP),
    fit_domain: Optional[FitDomainOpt] = typer.Option(None, "--fit-domain", help=FIT_DOMAIN_HELP),
    data_dir: Optional[Path] = typer.Option(None, "--data-dir", help="Folder laid out like the TransportationNetworks repository (default: $BIMODAL_DATA, cache, download)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON document on stdout."),
    out: Optional[Path] = typer.Option(None, "--out", help="Write the ranking CSV, the search's JSON, and the best set's plan (JSON, CSV tables, PNG) into DIR (replaced as a whole)."),
    top: int = typer.Option(10, "--top", help="How many evaluated sets to print, best first."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar on stderr."),
) -> None:
    """Site k hubs (SPEC section 8): the set of candidates with the least J, one QP per set.

    Exhaustive when C(candidates, k) <= --exhaustive-limit, else greedy (one hub at a time)
    then single swaps until none improves; the output says which. Every new hub takes the
    limits and prices of the scenario's first hub. Evaluated sets are cached as they finish
    (--cache): an interrupted run resumes without solving them again.
    """
    from .scenario import load_scenario
    from .siting import parse_candidates, site_hubs

    if top < 0:
        raise InputError(f"--top is {top}, expected at least 0")
    if out is not None:  # before the work: a bad --out fails now, not after the search
        from .fileio import check_replaceable_dir

        check_replaceable_dir(out, parameter="out")
    sc = load_scenario(scenario, data_dir=data_dir)
    model = _load_model(latency_model, latency, fit_domain)
    cand = parse_candidates(sc, candidates)

    with _interruptible("interrupted; " + ("evaluated sets are cached, rerun the same command to resume"
                                           if cache is not None else "nothing kept (no --cache)")):
        res = site_hubs(sc, model, k=hubs, candidates=cand, gamma=gamma, drones=drones,
                        exhaustive_limit=exhaustive_limit, workers=workers, scheduler=scheduler, cache_dir=cache,
                        progress=progress)
    if out is not None:
        _write_site(res, out)
    if as_json:
        sys.stdout.write(json.dumps(res.to_dict(), indent=2, allow_nan=False) + "\n")
        return
    print(_site_report(res, top))


def _site_report(res, top: int) -> str:
    """``bimodal site``'s text: the search, the best set and J, the top evaluated sets."""
    hubs = lambda h: ", ".join(map(str, h))  # noqa: E731
    sc = res.scenario
    lines = [f"{sc.title or sc.name}",
             f"{res.k} hub(s) among {len(res.candidates)} candidates, gamma = {res.gamma:g}, "
             f"drones {'on' if res.drones else 'off'}, link form; J in minutes"]
    if res.method == "exhaustive":
        lines.append(f"method: exhaustive, all {res.n_subsets:,} sets (limit {res.exhaustive_limit:,}): the optimum")
    else:
        gj = res.greedy_objective_min
        lines.append(f"method: greedy+swaps, a heuristic ({res.n_subsets:,} sets > limit {res.exhaustive_limit:,}): "
                     f"greedy chose {hubs(res.greedy)} (J = "
                     + (f"{gj:.4f}" if gj != float("inf") else "inf, infeasible")
                     + f"), then {res.n_swaps} improving swap(s)")
    m = res.best_metrics
    lines.append(f"best: hubs {hubs(res.best)}  J = {res.best_objective_min:.4f} min  (societal "
                 f"{m.societal_latency_min:.4f} min, parcel {m.parcel_latency_min:.4f} min)")
    where = f"on {res.scheduler}" if res.scheduler else f"{res.workers} process(es)"
    lines.append(f"{len(res.evaluations):,} sets evaluated: {res.n_qps:,} QPs solved, {res.n_cached:,} from the cache, "
                 f"{res.n_infeasible:,} infeasible (J = inf), {res.wall_s:.2f} s, {where}")
    if res.n_failed:
        lines.append(f"warning: {res.n_failed} set(s) failed to solve (counted as J = inf, not cached)")
    ranked = res.ranking()[:top]
    if ranked:
        w = max(len("hubs"), *(len(hubs(e.hubs)) for e in ranked))
        lines.append(f"{'rank':>4}  {'hubs':<{w}}  {'J':>8}  {'societal':>8}  {'parcel':>8}  {'drones':>6}")
        for i, e in enumerate(ranked, 1):
            if e.feasible:
                em = e.metrics
                lines.append(f"{i:>4}  {hubs(e.hubs):<{w}}  {e.objective_min:8.4f}  {em.societal_latency_min:8.4f}  "
                             f"{em.parcel_latency_min:8.4f}  {100 * em.drone_share:5.1f}%")
            else:
                lines.append(f"{i:>4}  {hubs(e.hubs):<{w}}  {e.status:>8}  {e.reason or ''}")
    return "\n".join(lines)


def _write_site(res, out: Path) -> None:
    """The ranking CSV, the search's JSON and the best set's plan with its plot, into ``out`` as a whole."""
    from .fileio import atomic_directory, atomic_write_csv, atomic_write_text
    from .plotting import plot_plan, save_figure

    stem = f"{res.scenario.name}_site_k{res.k}_g{res.gamma:g}"
    best = res.best_plan()
    with atomic_directory(out, parameter="out") as stage:
        atomic_write_csv(stage / f"{stem}.csv", res.ranking_rows())
        atomic_write_text(stage / f"{stem}.json", json.dumps(res.to_dict(), indent=1, allow_nan=False) + "\n")
        best.write(stage, stem=f"{stem}_best")
        save_figure(plot_plan(best).figure, stage / f"{stem}_best.png")


@app.command()
def explore(
    target: str = typer.Argument("example", help="Built-in scenario name, scenario TOML file, or plan JSON (written by solve --out)."),
    port: int = typer.Option(5006, "--port", help="TCP port (0: a free one)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on; 127.0.0.1 (this machine only) unless you say otherwise."),
    data_dir: Optional[Path] = typer.Option(None, "--data-dir", help="Folder laid out like the TransportationNetworks repository (default: $BIMODAL_DATA, cache, download)."),
    latency_model: Optional[Path] = typer.Option(None, "--latency-model", help="Latency model JSON (default: the shipped SUMO calibration; a plan JSON carries its own)."),
    render: str = typer.Option("canvas", "--render", help="How the browser draws the map: canvas (fast everywhere) or webgl (for a browser with a GPU)."),
    root: Optional[Path] = typer.Option(None, "--root", help="Serve the scenario TOML and plan JSON files under DIR instead (chosen on the page; nothing outside DIR)."),
    tiles: bool = typer.Option(False, "--tiles/--no-tiles", help="An OpenStreetMap base map under lon/lat networks (needs a connection; off by default)."),
) -> None:
    """Explore a plan in the browser: the map, the metrics and the trade-off, re-planned as
    gamma, the budget, the drone speed, the drone switch or the formulation change.

    Serves only the scenario or plan given (or the files under --root); prints its address
    and runs until Ctrl+C. Offline: Bokeh serves its own JavaScript from the installed package.
    """
    try:
        import bokeh  # noqa: F401

        from .explorer.server import ExplorerServer, build_app, load_target
    except ImportError as err:  # bokeh is the optional extra "explore"
        raise InputError(f"explore needs Bokeh ({err}); install it with pip install 'bimodal[explore]'") from err

    if not 0 <= port <= 65535:
        raise InputError(f"port is {port}, expected 0..65535", parameter="port", value=port)
    if root is not None:
        from .explorer.folder import FolderApp, ServedFolder

        if target != "example":
            raise InputError(f"--root serves the files under {root}; drop TARGET {target!r} (choose it on the page)")
        folder = ServedFolder(root)
        what = f"{len(folder.files())} files under {folder.root}"
        server = ExplorerServer(FolderApp(folder, data_dir=data_dir, latency_model=latency_model, render=render,
                                          tiles=tiles or None), host=host, port=port).bind()
    else:
        tgt = load_target(target, data_dir=data_dir, latency_model=latency_model)
        what = f"{tgt.scenario.name} ({tgt.scenario.network.n_edges:,} roads)"
        explorer = build_app(tgt, render=render, tiles=tiles or None)
        if explorer.tiles_note:
            err_console.print(f"note: {explorer.tiles_note}", highlight=False, markup=False)
        server = ExplorerServer(explorer, host=host, port=port).bind()
    print(f"bimodal explore: {what} at {server.url}"
          + ("" if host in ("127.0.0.1", "localhost", "::1") else f" (listening on {host}: reachable from other machines)")
          + "; Ctrl+C stops", flush=True)
    try:
        server.run()
    except BaseException as err:  # (Ctrl+C; see _interrupted)
        if not _interrupted(err):
            raise
        err_console.print("stopped")


@app.command()
def reproduce(
    out: Path = typer.Option(Path("reproduction"), "--out", help="Output folder (replaced atomically)."),
    latency_model: Optional[Path] = typer.Option(None, "--latency-model", help="Latency model JSON (default: the shipped SUMO calibration)."),
    data_dir: Optional[Path] = typer.Option(None, "--data-dir", help="Folder laid out like the TransportationNetworks repository."),
    solver: str = typer.Option("clarabel", "--solver", help="QP backend."),
    sweep_points: int = typer.Option(11, "--sweep-points", help="Gammas over [0, 1] for the trade-off curves."),
) -> None:
    """Reproduce the paper: Tables III and IV, its claims and figures, into --out."""
    from .reproduce import reproduce as run_reproduction

    model = None if latency_model is None else _load_model(latency_model)
    run_reproduction(out, latency_model=model, data_dir=data_dir, solver=solver, sweep_points=sweep_points,
                     progress=print)


class JunctionOpt(str, Enum):
    links = "links"
    priority = "priority"
    signals = "signals"


@app.command()
def validate(
    target: List[str] = typer.Argument(..., help="A scenario (built-in name or TOML file), or plan JSON files (bimodal solve --out)."),
    gamma: Optional[List[float]] = typer.Option(None, "--gamma", "-g", help="Gamma of the plans to make for a scenario (repeat for several; default 0.5)."),
    drones: Optional[bool] = typer.Option(None, "--drones/--no-drones", help="Plans with drones or trucks only (default for a scenario: both, and whether drones lower societal latency in simulation)."),
    seeds: int = typer.Option(2, "--seeds", help="Seeds per plan, simulated in parallel."),
    junctions: JunctionOpt = typer.Option(JunctionOpt.links, "--junctions", help="links (SUMO unregulated: no junction conflicts, the link model's world), priority (priority junctions, no signals) or signals (traffic lights, netconvert's static programmes)."),
    warmup_min: float = typer.Option(15.0, "--warmup-min", help="Warm-up before the measured window, minutes."),
    measure_min: float = typer.Option(60.0, "--measure-min", help="Measured window, minutes."),
    drain_max_min: float = typer.Option(30.0, "--drain-max-min", help="After the window, simulate at most this long for its trucks to arrive, minutes."),
    workers: int = typer.Option(2, "--workers", help="Local worker processes, one SUMO each."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler ADDRESS (tcp://host:port) to run the seeds on (its workers must see --cache's nets)."),
    cache: Optional[Path] = typer.Option(None, "--cache", help="Cache folder (resume): one JSON record per simulated seed."),
    out: Optional[Path] = typer.Option(None, "--out", help="Write validation.json, edges.csv, seeds.csv, report.md and scatter.png into DIR (replaced as a whole)."),
    latency_model: Optional[Path] = typer.Option(None, "--latency-model", help="Latency model JSON for planning a scenario (default: the shipped SUMO calibration)."),
    compare_model: Optional[List[Path]] = typer.Option(None, "--compare-latency-model", help="A further latency model JSON whose models (plane, per type, max-of-planes) are compared on the same simulations (repeat for several; the plans are not changed)."),
    data_dir: Optional[Path] = typer.Option(None, "--data-dir", help="Folder laid out like the TransportationNetworks repository (default: $BIMODAL_DATA, cache, download)."),
    as_json: bool = typer.Option(False, "--json", help="Print the validation JSON document on stdout."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar on stderr."),
) -> None:
    """Simulate plans in SUMO on the whole network (SPEC section 10) and compare with the predictions.

    Per plan and seed: the run's health (share of f0 inserted, insertion backlog, teleports,
    trucks unfinished; a growing backlog is reported as gridlocked, never averaged); per road
    class and vehicle type bias, MAPE and R^2 of predicted vs simulated edge times; societal
    and parcel latency predicted vs simulated with 95% intervals over seeds. Finished seeds
    are cached: an interrupted run (Ctrl-C, SIGTERM) resumes from --cache.
    """
    from .validation import validate as run_validation
    from .validation.report import markdown

    plan_files = [t.lower().endswith(".json") for t in target]
    if len(target) > 1 and not all(plan_files):
        raise InputError(f"target: several targets must all be plan JSON files, got {' '.join(target)}",
                         parameter="target")
    if plan_files[0] and (gamma or drones is not None or latency_model is not None):
        raise InputError("target: --gamma, --drones/--no-drones and --latency-model make plans for a scenario; "
                         "a PLAN.json is validated as it is", parameter="target")

    with _interruptible("interrupted; finished seeds are cached, rerun the same command to resume"):
        res = run_validation(
            target if len(target) > 1 else target[0], gammas=gamma or [0.5], drones=drones, seeds=seeds,
            junctions=junctions.value, warmup_min=warmup_min, measure_min=measure_min, drain_max_min=drain_max_min,
            workers=workers, scheduler=scheduler, cache_dir=cache, out=out, latency_model=latency_model,
            data_dir=data_dir, progress=progress, compare_models=compare_model or (),
        )
    if as_json:
        sys.stdout.write(json.dumps(res.document, indent=1, allow_nan=False) + "\n")
        return
    print(markdown(res.document), end="")
    print(f"{res.n_simulated} seed(s) simulated, {res.n_cached} from the cache, {res.wall_s:.0f} s"
          + (f"; report written to {res.out}" if res.out else ""))


@app.command()
def scenarios() -> None:
    """List the built-in scenarios."""
    from .scenario import builtin_scenarios

    for name, title in builtin_scenarios().items():
        print(f"{name:18s} {title}")


@networks_app.command("list")
def networks_list() -> None:
    """List the networks in the catalogue: what each has (best-known flows, a trip table, node
    coordinates and their system and unit) and its size."""
    from rich import box
    from rich.table import Table

    from .datasets import list_datasets

    table = Table(box=box.SIMPLE_HEAD, pad_edge=False, show_edge=False)
    for col, just in (("network", "left"), ("nodes", "right"), ("links", "right"), ("zones", "right"),
                      ("flows", "left"), ("trips", "left"), ("coordinates", "left"), ("title", "left")):
        table.add_column(col, justify=just, no_wrap=col != "title")
    count = lambda v: "?" if v is None else f"{v:,}"  # noqa: E731
    for ds in list_datasets():
        table.add_row(ds.name, count(ds.n_nodes), count(ds.n_links), count(ds.n_zones),
                      "yes" if ds.has_flows else "no", "yes" if ds.has_trips else "no",
                      ds.coordinates or "none (no node file)", ds.title)
    out = Console()
    if not out.is_terminal:  # piped: wide enough not to wrap (rich assumes 80 columns)
        out = Console(width=200)
    out.print(table)
    for line in ("flows: best-known link flows (nominal-flow rules best-known-flow, flow-capacity-ratio)",
                 "trips: a trip table (nominal-flow rule user-equilibrium)",
                 "coordinates: for lengths and drone distances; without them drones are off unless [drone] "
                 "distances is given"):
        out.print(line, highlight=False, markup=False, soft_wrap=True)


@networks_app.command("fetch")
def networks_fetch(
    name: str = typer.Argument(..., help="Catalogue name, e.g. sioux-falls."),
    data_dir: Optional[Path] = typer.Option(None, "--data-dir", help="Use this folder instead of $BIMODAL_DATA."),
) -> None:
    """Download (or find) a network's files, verify their SHA-256 and print their paths."""
    from .datasets import fetch

    for role, path in fetch(name, data_dir=data_dir).items():
        print(f"{role:6s} {path}")


@import_app.command("osm")
def import_osm(
    file: Optional[Path] = typer.Argument(None, help="OSM XML (.osm), OSM PBF (.osm.pbf) or OSMnx GraphML (.graphml) file."),
    out: Optional[Path] = typer.Option(None, "--out", help="Folder to write (replaced whole; default: ./<name>-network)."),
    place: Optional[str] = typer.Option(None, "--place", help="Fetch this place's drivable network from OpenStreetMap instead (needs a network connection)."),
    name: Optional[str] = typer.Option(None, "--name", help="Network and scenario name (default: the file's stem)."),
    parcels_h: float = typer.Option(10.0, "--parcels-h", help="ASSUMED demand at every node, parcels per hour."),
    flow_share: float = typer.Option(0.3, "--flow-share", help="ASSUMED nominal flow on every link, share of its capacity."),
) -> None:
    """Build a scenario network from OpenStreetMap: GMNS node.csv, link.csv and a scenario.toml for bimodal solve."""
    from .osm import THREE_LANE_ABOVE_VEH_H, check_assumptions, check_out_dir, default_folder, read_osm, write_scenario

    target = out if out is not None else default_folder(file, place)
    check_assumptions(parcels_h, flow_share)  # before the work: bad options fail now, not after the read
    check_out_dir(target)
    net = read_osm(file, place=place, name=name)
    write_scenario(net, target, parcels_per_node_h=parcels_h, flow_share=flow_share)
    dropped = ", ".join(f"{k} x{n}" for k, n in sorted(net.tags_dropped.items(), key=lambda kv: -kv[1]))
    n3 = int(net.road_class.sum())
    print(f"read {net.source}: {net.ways_read:,} ways, {net.drivable_ways:,} drivable"
          + (f" (dropped: {dropped})" if dropped else ""))
    print(f"network: {net.n_nodes:,} nodes, {net.n_links:,} links, the largest strongly connected component "
          f"(dropped {net.dropped_nodes:,} nodes and {net.dropped_links:,} links outside it, "
          f"{net.self_loops_dropped:,} self-loops)")
    print(f"road classes: {net.n_links - n3:,} two-lane, {n3:,} three-lane (capacity above "
          f"{THREE_LANE_ABOVE_VEH_H:,.0f} veh/h is three-lane)")
    print(f"ASSUMPTION: nominal flows {100 * flow_share:g} % of capacity, demand {parcels_h:g} parcels/h at every "
          "node (OSM has neither); edit scenario.toml")
    print(f"wrote {target}/ (node.csv, link.csv, config.csv, scenario.toml); plan it: "
          f"bimodal solve {target / 'scenario.toml'}")


# typer >= 0.20 raises its vendored click's exceptions (typer._click), older typers click's
# own: catch both, found through a class typer exports
_CLICK_ERRORS = tuple({c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException"} | {click.ClickException})
_ABORTS = tuple({c for c in typer.Abort.__mro__ if c.__name__ == "Abort"} | {click.exceptions.Abort})


#: Python parameter (or scenario field) -> the flag that sets it, for error messages.
FLAGS = {
    "k": "--hubs", "candidates": "--candidates", "exhaustive_limit": "--exhaustive-limit",
    "gamma": "--gamma", "gammas": "--gamma", "sweep": "--sweep", "drones": "--drones/--no-drones",
    "budget_usd_h": "--budget", "formulation": "--formulation", "max_path_edges": "--max-path-edges",
    "k_shortest": "--k-shortest", "solver": "--solver", "latency_model": "--latency-model", "latency": "--latency",
    "fit_domain": "--fit-domain",
    "shape": "--shape",
    "data_dir": "--data-dir", "out": "--out", "out_dir": "--out", "cache_dir": "--cache", "plots_dir": "--plots",
    "flow_step_veh_h": "--flow-step", "ratios": "--ratios", "workers": "--workers", "scheduler": "--scheduler",
    "compare_models": "--compare-latency-model", "sweep_points": "--sweep-points", "seed": "--seed", "early_stop": "--early-stop/--no-early-stop",
    "road": "--road", "grid": "--grid",
    "seeds": "--seeds", "junctions": "--junctions", "warmup_min": "--warmup-min", "measure_min": "--measure-min",
    "drain_max_min": "--drain-max-min", "target": "TARGET",
    "port": "--port", "host": "--host", "render": "--render", "root": "--root", "tiles": "--tiles",
    "place": "--place", "parcels_per_node_h": "--parcels-h", "flow_share": "--flow-share",
    "place": "--place", "parcels_per_node_h": "--parcels-h", "flow_share": "--flow-share",
    "decompose": "--paths", "format": "--format",
}


def cli_message(err: BimodalError) -> str:
    """The error's message with the Python parameters it names replaced by their flags."""
    import re

    msg = str(err)
    # identifiers (with an underscore) anywhere; the error's own parameter where it is named
    # as one ("gamma is 1.5", "formulation: ..."), not where the word is plain English
    for name in sorted({n for n in re.findall(r"\b[a-z][a-z0-9]*_[a-z0-9_]+\b", msg) if n in FLAGS}, key=len,
                       reverse=True):
        msg = re.sub(rf"(?<![\w.-]){re.escape(name)}(?![\w.-])", FLAGS[name], msg)
    name = err.parameter
    if name in FLAGS:
        msg = re.sub(rf"(?<![\w.-]){re.escape(name)}(?=( is |: |\[))", FLAGS[name], msg)
    return msg


def _print_error(message: str) -> None:
    """``error: <message>`` on stderr, the message printed verbatim (no markup)."""
    from rich.text import Text

    err_console.print(Text.assemble(("error:", "bold red"), " ", message), highlight=False, soft_wrap=True)


def _print_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A Python warning as one line ``warning: <message>`` on stderr (no source line: the
    message names the file and what to change)."""
    from rich.text import Text

    err_console.print(Text.assemble(("warning:", "bold yellow"), " ", str(message)), highlight=False, soft_wrap=True)


def main(argv: Optional[List[str]] = None) -> int:
    """Console entry point: one line and an exit status for the package's own errors."""
    import warnings

    try:
        with warnings.catch_warnings():  # (restores the caller's warning display)
            warnings.showwarning = _print_warning  # one line each, like the errors
            rc = app(args=argv, standalone_mode=False, prog_name="bimodal")
    except BimodalError as err:
        _print_error(cli_message(err))
        return err.exit_code
    except _ABORTS:
        err_console.print("aborted")
        return 130
    except _CLICK_ERRORS as err:  # bad command line: one line, like the package's own errors
        ctx = getattr(err, "ctx", None)
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        _print_error(f"{err.format_message()}{hint}")
        return err.exit_code
    except BaseException as err:  # (an interrupt elsewhere, e.g. in a sweep's threads; see _interrupted)
        if not _interrupted(err):
            raise
        err_console.print("interrupted")
        return 130
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
